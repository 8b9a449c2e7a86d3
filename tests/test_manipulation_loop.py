"""The manipulation closed loop in the paper's units: loops that reach the end, the unit derived
from the paper's 22,384 sum-code bits, statistics over the chosen predictions, and a stalled loop
shown through the real table and findings path."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import _times, saved, write_recipe_file
from recipe_texts import ARM_LAYOUT, CLOSED_LOOP, dataset_table, recipe_text

from sdmtool.calibration.unit import learnt_records, sum_code_width
from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, load_dataset
from sdmtool.encoding.units import (
    FITTED_CELLS,
    PAPER_SUM_CODE_BITS,
    UNIT,
    fit_unit,
    max_bits_in_degrees,
)
from sdmtool.experiments import run_protocol
from sdmtool.experiments.manipulation import _closed_loops
from sdmtool.experiments.metrics import query_distances, query_positions
from sdmtool.experiments.setup import CaseMemory, run_records
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import recipe_from_dict

ROOT = Path(__file__).resolve().parents[1]
JOINTS = [f"j{k}" for k in range(1, 7)]


def accelerating_trajectory(frames: int = 80) -> np.ndarray:
    """Six joints whose L1 step grows from 1.9 to 8.4 degrees, a slow start as the PA10's: in whole
    degrees a radius of 10 spans five steps there; in the paper's unit (0.18 deg) under one."""
    steps = np.linspace(2.0, 8.0, frames - 1)
    direction = np.array([1.0, -0.5, 0.8, 0.3, -0.6, 0.4])
    direction /= np.abs(direction).sum()
    bend = np.array([0.2, 0.3, -0.2, 0.4, 0.1, -0.3])
    s = np.concatenate([[0.0], np.cumsum(steps)])
    return s[:, None] * direction + 20 * np.sin(s / s[-1] * np.pi)[:, None] * bend


@pytest.fixture(scope="module")
def scripted(tmp_path_factory) -> Path:
    """The trajectory learnt, replayed 0.05 deg off, and two start positions 1 deg off it."""
    j = accelerating_trajectory()
    t = _times(len(j), 125_000_000)
    runs = [Sequence("learn", {"joints": j, "log_time_ns": t, "stamp_ns": t}),
            Sequence("test", {"joints": j + 0.05, "log_time_ns": t, "stamp_ns": t}),
            Sequence("starts", {"joints": j[[3, 40]] + 1.0, "log_time_ns": t[:2], "stamp_ns": t[:2]})]
    return saved(Dataset("manipulation", runs, {"joint_names": JOINTS}), tmp_path_factory.mktemp("scripted") / "scripted")


def arm_case(path: Path, tmp_path: Path, encoding: str, override: dict | None = None, **protocol):
    raw = {"dataset": {"path": str(path), "learn": "learn", "test": ["test"]},
           "layout": {"preset": "manipulation", "override": override or {}},
           "encoding": {"name": encoding},
           "memory": {"copies": 1, "radius": 10, "spread": 5, "seed": 1},
           "protocol": {"name": "manipulation-closed-loop", **protocol}}
    return recipe_from_dict(raw, path=tmp_path / "r.toml").cases[0]


@pytest.mark.parametrize("encoding", ["arithmetic", "sum-code"])
def test_a_loop_that_stalls_in_whole_degrees_reaches_the_end_in_the_papers_unit(scripted, tmp_path, encoding):
    dataset = load_dataset(scripted)
    # The old item: distances (and sum-code bits) in whole degrees. The read-out averages the
    # items within 10 degrees, more of them behind the cue than ahead where the arm speeds up.
    old, _ = run_protocol(arm_case(scripted, tmp_path, encoding, {"joints": {"resolution": 1.0}}), dataset)
    assert old["did_not_finish"] == 1 and old["runs"][0]["steps"] == 2 * 80
    # The paper's unit: 10 units is 1.8 degrees, under the smallest step.
    new, arrays = run_protocol(arm_case(scripted, tmp_path, encoding, starts=["starts"]), dataset)
    assert new["did_not_finish"] == 0 and new["errors"] == 0 and new["unit"] == UNIT
    assert arrays["predicted_index/test"][-1] == 79 and new["starts_finished"] == new["starts"] == 2


def _loop_memory(path: Path, tmp_path: Path, encoding: str, override: dict | None = None):
    """(memory, codec, stored, test items) of an arm case, built as run_manipulation builds them."""
    case = arm_case(path, tmp_path, encoding, override)
    resolved = case.model_copy(update={"layout": case.layout.model_copy(update={"joints": JOINTS, "pose": False})})
    dataset = load_dataset(path)
    learnt = run_records(dataset.sequences[0], 0, dataset.kind)
    codec = build_codec(resolved, learnt)
    stored, test = codec.encode(learnt), codec.encode(run_records(dataset.sequences[1], 1, dataset.kind))
    memory, _, _ = CaseMemory(resolved, codec, stored[1:], stored[:-1]).for_run(test)
    return memory, codec, stored, test


def _alone(memory, codec, cue: np.ndarray, last_index: int, max_steps: int) -> list[int]:
    """One loop by single reads, the rule written out: read, feed the read-out back, stop at the end."""
    predicted = []
    for _ in range(max_steps):
        item = memory.read(cue).data
        predicted.append(int(codec.decode(item[None, :])["i"][0]))
        if predicted[-1] >= last_index:
            break
        cue = item
    return predicted


@pytest.mark.parametrize("encoding,override", [("arithmetic", {"joints": {"resolution": 1.0}}),
                                               ("sum-code", {"joints": {"resolution": 1.0}}), ("nbc", None)])
def test_loops_stepped_together_each_read_what_they_read_alone(scripted, tmp_path, encoding, override):
    # Whole degrees: some loops stall (max_steps), those started near the end finish early and
    # leave the batch, so the loops still running change from step to step.
    memory, codec, stored, test = _loop_memory(scripted, tmp_path, encoding, override)
    last, max_steps = len(stored) - 1, 100
    firsts = [test[k] for k in (0, 20, 50, 70, 76, 78)]
    together = _closed_loops(memory, codec, firsts, last, max_steps, "read")
    alone = [_alone(memory, codec, cue, last, max_steps) for cue in firsts]
    assert [list(loop["predicted"]) for loop in together] == alone
    assert len({len(p) for p in alone}) > 2  # loops of different lengths left the batch at different steps
    for loop, predicted in zip(together, alone, strict=True):
        assert loop["steps"] == len(predicted) and loop["finished"] == (predicted[-1] >= last)
        assert len(loop["cues"]) == len(predicted) - loop["finished"]


def test_the_unit_is_found_where_the_width_is_the_target():
    # Hand-computed: ranges of 10 and 5 at unit u take ceil(10 / u) + ceil(5 / u) bits, plus 4:
    # 34 bits for every u in [0.5, 10 / 19); 0.5 is the shortest decimal there.
    def width(u: float) -> int:
        return math.ceil(10 / u - 1e-9) + math.ceil(5 / u - 1e-9) + 4

    low, high, unit = fit_unit(width, target=34)
    assert low == pytest.approx(0.5, abs=1e-9) and high == pytest.approx(10 / 19, abs=1e-9) and unit == 0.5
    with pytest.raises(ValueError, match="not between"):
        fit_unit(width, target=10**6)


def test_the_unit_is_recomputed_from_the_papers_bit_count(pa10):
    records = learnt_records(str(pa10))
    # In whole degrees and millimetres the learnt trajectory is far short of 22,384 bits, and no
    # PA10 trajectory could reach them: the unit has to be finer.
    assert sum_code_width(records, 1.0) <= max_bits_in_degrees() < PAPER_SUM_CODE_BITS
    low, high, unit = fit_unit(lambda u: sum_code_width(records, u))
    assert low <= UNIT <= high and unit == UNIT
    assert sum_code_width(records, UNIT) == PAPER_SUM_CODE_BITS == 22_384
    # The fitted cell is the sum-code rows' vector bits, none of the six agreement columns.
    assert {c[3] for c in FITTED_CELLS} == {"vector_bits"} and {c[1] for c in FITTED_CELLS} == {"sum-code"}


def test_statistics_are_over_the_chosen_query_positions(scripted, tmp_path):
    case = arm_case(scripted, tmp_path, "arithmetic", queries=7)
    dataset = load_dataset(scripted)
    metrics, arrays = run_protocol(case, dataset)
    # Replay the loop with the same memory: its fed-back predictions, at evenly spaced positions.
    memory, codec, stored, test = _loop_memory(scripted, tmp_path, "arithmetic")
    (loop,) = _closed_loops(memory, codec, [test[0]], len(stored) - 1, 160, "read")
    cues = loop["cues"]
    chosen = query_positions(len(cues), 7)
    assert len(cues) > 70 and list(chosen) != list(range(7))
    expected = query_distances(memory.distances_many(cues[chosen]))
    np.testing.assert_array_equal(arrays["query_distances"], expected)
    assert metrics["dist_mean_all"] == pytest.approx(expected[:, 2].mean())


def test_a_stalled_loop_shows_in_table_iv_and_the_findings(scripted, tmp_path):
    text = recipe_text(
        "stall", dataset_table(str(scripted), '["test"]'),
        f"{ARM_LAYOUT}\noverride.joints = {{ resolution = 1.0 }}   # whole degrees: arithmetic and sum-code stall",
        None, "copies = 1\nradius = 10\nspread = 5\nseed = 1", f'{CLOSED_LOOP}\nstarts = ["starts"]\nqueries = 10',
        '[sweep]\n"encoding.name" = ["nbc", "sum-code", "arithmetic"]\n')
    recipe = write_recipe_file(tmp_path, text, "stall.toml")
    runner = CliRunner()
    result = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert result.exit_code == 0, result.output
    # The terminal summary: each case's line says how many of its loops reached the last item.
    lines = {word: line for line in result.output.splitlines() for word in line.split()[:2]}
    assert "reached_end" in lines["case"]
    assert lines["encoding=arithmetic"].rstrip().endswith("0 of 1, starts 1 of 2")
    assert lines["encoding=nbc"].rstrip().endswith("1 of 1, starts 2 of 2")
    # ... and where and why each loop that stopped short stopped (issue 36).
    assert ("warning: encoding=arithmetic: 1 of 2 start position(s) did not reach the end of the trajectory "
            "(starts#0: stuck at index 9 (the same item recalled again from step 3 on))") in result.output
    result = runner.invoke(main, ["report", str(tmp_path / "results" / "stall"), "--out", str(tmp_path / "reports"), "--format", "md,csv"])
    assert result.exit_code == 0, result.output
    with open(tmp_path / "reports" / "table4.csv") as f:
        rows = {r["mode"]: r for r in csv.DictReader(f)}
    assert {m: rows[m]["did_not_finish"] for m in rows} == {"arithmetic": "1", "bitwise": "0", "sum-code": "1"}
    assert rows["bitwise"]["starts_reached_end"] == "2 of 2"
    assert rows["arithmetic"]["starts_reached_end"] == "1 of 2 (stalled: starts#0)"  # the slow start; #1 joins later
    table = (tmp_path / "reports" / "table4.md").read_text()
    assert "Did not reach the end" in table and "Starts that reached the end" in table
    # A loop that did not reach the end counts one more error: arithmetic and sum-code lead.
    with open(tmp_path / "reports" / "findings.csv") as f:
        errors = [r for r in csv.DictReader(f) if r["finding"].startswith("most prediction errors")]
    assert [r["ours"] for r in errors] == ["tie: arithmetic, sum-code"]


def test_a_non_pa10_arm_says_its_paper_column_is_the_pa10s(scripted, tmp_path):
    from sdmtool.report.tables import _arm_note

    assert _arm_note({"layout": {"preset": "manipulation", "joints": JOINTS, "pose": True}}, {"domain": "manipulation"}) == []
    note = _arm_note({"layout": {"preset": "manipulation", "joints": [*JOINTS, "j7"], "pose": False}}, {"domain": "manipulation"})
    assert note == ["the paper's column is the PA10's (6 joints + tool pose); this arm has 7 joints, no tool pose."]
