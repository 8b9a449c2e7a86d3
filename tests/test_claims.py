"""The layer that turns numbers into claims: the dynamic radius, closed-loop error counting, the
findings' verdicts and the agreement figure, each against answers worked out by hand.

Each test here was checked to fail when the code is broken the way a reviewer broke it: the radius
without its factor or calibrated on the whole run, prediction errors hard-coded to 0, ties resolved
to one mode, the wrong increase column, every finding "holding".
"""

import io
import json
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest
from fixtures_datasets import write_recipe_file
from recipe_texts import arm_text, nav_text

from sdmtool.dataset import load_dataset
from sdmtool.experiments import manipulation
from sdmtool.experiments.setup import CaseMemory, run_records
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import load_recipe
from sdmtool.report.agreement import agreement_cells, agreement_summary, factor
from sdmtool.report.findings import ERRORS, NO_WINNER, SEPARATION, count_holding, findings
from sdmtool.runs import runner

NAV = nav_text("dyn", 'copies = 1\nspread = 0\nradius = "dynamic"\nradius_factor = 1.5\ncalibration_frames = 3\n{extra}')


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) Hamming distances of 0/1 rows, by numpy alone."""
    return (a[:, None, :] != b[None, :, :]).sum(axis=2)


def run_nav(tmp_path, data_dir, extra: str = ""):
    path = write_recipe_file(tmp_path, NAV.format(nav=data_dir / "nav", extra=extra))
    recipe = load_recipe(path)
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    case = recipe.cases[0]
    codec = build_codec(case)
    dataset = load_dataset(data_dir / "nav")
    images = [codec.encode(run_records(s, k, "navigation"))[:, codec.address_selection] for k, s in enumerate(dataset.sequences)]
    return metrics, images, case, codec


@pytest.mark.parametrize("extra", ["", 'learn_radius = "read"'])
def test_dynamic_radius_is_the_factor_times_the_noise_of_the_first_frames(tmp_path, data_dir, extra):
    # Reallocation with spread 0: the hard locations are exactly the learnt views (after learning
    # with learning radius 0; before learning, for the "read" path, at the data's own addresses).
    # So by hand: the noise of a test run is the mean, over its first 3 frames, of the Hamming
    # distance to the closest learnt view, and the radius is 1.5 times that.
    metrics, images, _, _ = run_nav(tmp_path, data_dir, extra)
    learnt = images[0]
    for run, test in zip(metrics["runs"], images[1:], strict=True):
        noise = hamming(test[:3], learnt).min(axis=1).mean()
        assert run["noise"] == pytest.approx(noise)
        assert run["radius"] == pytest.approx(1.5 * noise)
        whole = hamming(test, learnt).min(axis=1).mean()
        assert not np.isclose(whole, noise)  # the test can tell the first frames from the whole run


def test_dynamic_radius_with_copies_is_measured_against_the_learnt_locations(tmp_path, data_dir):
    # Three copies 40 bits from each view: the closest hard location is a copy, not the view, so the
    # noise must be measured after learning, against the memory's own locations.
    text = NAV.replace("copies = 1\nspread = 0", "copies = 3\nspread = 40")
    path = write_recipe_file(tmp_path, text.format(nav=data_dir / "nav", extra=""))
    recipe = load_recipe(path)
    (p,) = runner.plan(recipe, tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    case = recipe.cases[0]
    codec = build_codec(case)
    dataset = load_dataset(data_dir / "nav")
    learnt = codec.encode(run_records(dataset.sequences[0], 0, "navigation"))
    memory = CaseMemory(case, codec, learnt)._learnt
    assert memory.n_locations_ == 3 * len(learnt)  # views x copies
    hard = memory.addresses_
    views = learnt[:, codec.address_selection]
    for run, seq in zip(metrics["runs"], dataset.sequences[1:], strict=True):
        test = codec.encode(run_records(seq, 1, "navigation"))[:, codec.address_selection]
        noise = hamming(test[:3], hard).min(axis=1).mean()
        assert run["noise"] == pytest.approx(noise) and run["radius"] == pytest.approx(1.5 * noise)
        assert not np.isclose(noise, hamming(test[:3], views).min(axis=1).mean())


def test_uniform_placement_measures_the_noise_against_its_locations(tmp_path, data_dir):
    extra = 'placement = "uniform"\nn_locations = 150'
    metrics, images, case, codec = run_nav(tmp_path, data_dir, extra)
    memory = CaseMemory(case, codec, np.zeros((0, codec.width), np.uint8))._learnt
    hard = memory.addresses_  # the same seeded uniform locations, before any write
    for run, test in zip(metrics["runs"], images[1:], strict=True):
        noise = hamming(test[:3], hard).min(axis=1).mean()
        assert run["noise"] == pytest.approx(noise) and run["radius"] == pytest.approx(1.5 * noise)


# ----------------------------------------------------------------------- closed-loop counting


@dataclass
class _Recall:
    data: np.ndarray
    closest: np.ndarray
    fallback: bool = False
    n_activated: int = 1


class ScriptedMemory:
    """A memory whose read-outs carry a scripted sequence of predicted indices."""

    def __init__(self, codec, script: list[int]):
        self.codec, self.script, self.reads = codec, script, 0
        self.n_locations_ = len(script)

    def read(self, cue):
        index = self.script[min(self.reads, len(self.script) - 1)]
        self.reads += 1
        item = self.codec.encode(_arm_record(index))[0]
        return _Recall(item, item)

    def read_many(self, cues):
        return [self.read(cue) for cue in cues]

    def distances_many(self, cues):
        return np.ones((len(cues), 2))


def _arm_record(index: int) -> dict[str, np.ndarray]:
    record = {f"j{k}": np.array([float(index + k)]) for k in range(1, 7)}
    record.update({n: np.array([0.0]) for n in ("x", "y", "z", "roll", "pitch", "yaw")})
    record.update(seq_id=np.array([0], np.int32), i=np.array([index], np.int32))
    return record


ARM = arm_text("loop", "copies = 1\nradius = 1", "queries = 5\nmax_steps = 12", "arithmetic")


def _scripted_run(tmp_path, data_dir, monkeypatch, script):
    recipe = load_recipe(write_recipe_file(tmp_path, ARM.format(arm=data_dir / "arm")))
    case = recipe.cases[0]
    codec = build_codec(case)
    memory = ScriptedMemory(codec, script)
    monkeypatch.setattr(CaseMemory, "for_run", lambda self, test: (memory, 1.0, None))
    return manipulation.run_manipulation(case, load_dataset(data_dir / "arm"))


def test_closed_loop_counts_every_step_back(tmp_path, data_dir, monkeypatch):
    # 40 learnt items (last index 39): 1 2 3 2 3 4 1 2 1 39 steps back three times (3 -> 2,
    # 4 -> 1, 2 -> 1) and reaches the end.
    metrics, arrays = _scripted_run(tmp_path, data_dir, monkeypatch, [1, 2, 3, 2, 3, 4, 1, 2, 1, 39])
    assert metrics["errors"] == 3 and metrics["errors_per_run"] == [3]
    assert metrics["did_not_finish"] == 0 and metrics["runs"][0]["finished"]
    np.testing.assert_array_equal(arrays["predicted_index/noisy"], [1, 2, 3, 2, 3, 4, 1, 2, 1, 39])


def test_a_stalled_loop_is_counted_as_not_reaching_the_end(tmp_path, data_dir, monkeypatch):
    # The read-out never moves past 5: no step back, but the loop stops at max_steps (12) short of
    # the end, which the metrics must say (errors alone would read as a perfect run).
    metrics, _ = _scripted_run(tmp_path, data_dir, monkeypatch, [3, 4, 5])
    assert metrics["errors"] == 0 and metrics["did_not_finish"] == 1
    assert metrics["runs"][0]["steps"] == 12 and not metrics["runs"][0]["finished"]


# ------------------------------------------------------------------------------- findings

PAPER = pd.DataFrame(
    [
        # domain, mode, copies, inc_second_pct, inc_mean_pct, errors
        ("navigation", "arithmetic", 1, 50.0, 800.0, 13.0),
        ("navigation", "bitwise", 1, 40.0, 40.0, 15.0),
        ("navigation", "sum-code", 1, 60.0, 700.0, 14.0),
        ("navigation", "arithmetic", 5, 0.5, 300.0, 15.0),
        ("navigation", "bitwise", 5, 2.0, 30.0, 15.0),
        ("navigation", "sum-code", 5, 6.0, 310.0, 15.0),
    ],
    columns=["domain", "mode", "copies", "inc_second_pct", "inc_mean_pct", "errors"],
).set_index(["domain", "mode", "copies"])


def ours(rows) -> pd.DataFrame:
    frame = pd.DataFrame(rows, columns=["mode", "copies", "inc_second_pct", "inc_mean_pct", "errors"])
    return frame.assign(recipe="r", domain="navigation")


def verdict(found: pd.DataFrame, finding: str, copies) -> tuple[str, str, str]:
    row = found[(found["finding"] == finding) & (found["copies"] == copies)].iloc[0]
    return row["paper"], row["ours"], row["holds"]


def test_findings_verdicts_for_a_win_a_loss_and_ties():
    found = findings(ours([
        ("arithmetic", 1, 55.0, 900.0, 2.0),  # column 6: sum-code wins in the paper, arithmetic here
        ("bitwise", 1, 10.0, 50.0, 9.0),     # errors: bitwise most in both (a clear win)
        ("sum-code", 1, 20.0, 900.0, 3.0),   # column 8: the paper's arithmetic, here a tie
        ("arithmetic", 5, 0.1, 200.0, 4.0),
        ("bitwise", 5, 1.0, 20.0, 4.0),      # errors: the paper's three-way tie, here a tie too
        ("sum-code", 5, 9.0, 100.0, 4.0),
    ]), PAPER)
    assert verdict(found, SEPARATION["inc_second_pct"], 1) == ("sum-code", "arithmetic", "no")
    assert verdict(found, SEPARATION["inc_mean_pct"], 1) == ("arithmetic", "tie: arithmetic, sum-code", "no")
    assert verdict(found, ERRORS, 1) == ("bitwise", "bitwise", "yes")
    assert verdict(found, ERRORS, 5) == ("tie: arithmetic, bitwise, sum-code", "tie: arithmetic, bitwise, sum-code", NO_WINNER)
    assert verdict(found, SEPARATION["inc_second_pct"], 5) == ("sum-code", "sum-code", "yes")
    assert verdict(found, SEPARATION["inc_mean_pct"], 5) == ("sum-code", "arithmetic", "no")
    # 5 copies lower the closest-to-second increase: arithmetic 55 -> 0.1 yes (paper 50 -> 0.5 yes);
    # sum-code 20 -> 9 yes (paper yes); bitwise 10 -> 1 yes (paper 40 -> 2 yes).
    copies = found[found["copies"] == "1 vs 5"]
    assert list(copies["holds"]) == ["yes", "yes", "yes"]
    # 9 findings, one without a winner in the paper: 8 counted, of which 5 hold.
    assert len(found) == 9 and count_holding(found) == (5, 8)


def test_a_loop_that_did_not_reach_the_end_counts_as_an_error_in_the_finding():
    frame = ours([("arithmetic", 1, 1.0, 1.0, 2.0), ("bitwise", 1, 1.0, 1.0, 2.5), ("sum-code", 1, 1.0, 1.0, 0.0)])
    frame["did_not_finish"] = [1, 0, 0]  # arithmetic stalled: 2 + 1 beats bitwise's 2.5
    row = findings(frame, PAPER.loc[(slice(None), slice(None), [1]), :])
    assert verdict(row, ERRORS, 1)[1] == "arithmetic"


# ------------------------------------------------------------------------------ agreement

HAND = """recipe,domain,mode,copies,dist_closest,paper_dist_closest,dist_second,paper_dist_second,inc_second_pct,paper_inc_second_pct,dist_mean_all,paper_dist_mean_all,inc_mean_pct,paper_inc_mean_pct,errors,paper_errors
r,navigation,bitwise,1,100,50,300,300,25,100,1000,1500,0,0,4,0
r,manipulation,bitwise,1,10,10,20,10,100,300,50,25,1,4,7,7
"""


def test_agreement_factors_medians_and_cells_within_2x_against_a_hand_made_table():
    cells = agreement_cells(pd.read_csv(io.StringIO(HAND)))
    # navigation: 2, 1, 4, 1.5, 1 (both 0), inf (one 0); manipulation: 1, 2, 3, 2, 4, 1
    nav = cells[cells["domain"] == "navigation"]["factor"].tolist()
    arm = cells[cells["domain"] == "manipulation"]["factor"].tolist()
    assert nav == [2.0, 1.0, 4.0, 1.5, 1.0, float("inf")]
    assert arm == [1.0, 2.0, 3.0, 2.0, 4.0, 1.0]
    summary = agreement_summary(cells).set_index("domain")
    assert summary.loc["navigation", "median_factor"] == pytest.approx(1.75)
    assert summary.loc["manipulation", "median_factor"] == pytest.approx(2.0)
    assert summary.loc["all", "median_factor"] == pytest.approx(2.0)
    assert summary.loc["navigation", "within_2x"] == 4 and summary.loc["manipulation", "within_2x"] == 4
    assert summary.loc["all", "within_2x"] == 8 and summary.loc["all", "cells"] == 12
    assert factor(0, 0) == 1.0 and factor(3, 0) == float("inf") and factor(2, 8) == 4.0


# ------------------------------------------------------------------- defaults and notes

DEFAULTS = nav_text("defaults", "copies = {copies}", "queries = {queries}")


@pytest.mark.parametrize("copies", [1, 5])
def test_default_memory_holds_views_times_copies_locations(tmp_path, data_dir, copies):
    # Recipe defaults: reallocation, learning radius 0, dynamic reading radius. Every learnt view
    # (12) gets `copies` locations of its own, whatever the test runs are.
    path = write_recipe_file(tmp_path, DEFAULTS.format(nav=data_dir / "nav", copies=copies, queries=10))
    (p,) = runner.plan(load_recipe(path), tmp_path / "r")
    metrics, _ = runner.execute_case(p.payload())
    assert [r["hard_locations"] for r in metrics["runs"]] == [12 * copies, 12 * copies]
    assert metrics["notes"] == []


def test_more_queries_than_frames_is_said_in_the_result_and_the_report(tmp_path, data_dir):
    from click.testing import CliRunner

    from sdmtool.cli import main

    path = write_recipe_file(tmp_path, DEFAULTS.format(nav=data_dir / "nav", copies=1, queries=100))
    cli = CliRunner()
    run = cli.invoke(main, ["run", str(path), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert run.exit_code == 0, run.output
    assert "note: defaults: protocol.queries asks for 100 queries but there are only 24 test frames" in run.output
    (p,) = runner.plan(load_recipe(path), tmp_path / "r")
    metrics = json.loads(p.path.read_text())["metrics"]
    assert metrics["queries"] == 24 and metrics["queries_requested"] == 100
    (note,) = metrics["notes"]
    assert "asks for 100 queries but there are only 24 test frames" in note
    report = cli.invoke(main, ["report", str(tmp_path / "r"), "--out", str(tmp_path / "rep"), "--format", "md", "--no-plots"])
    assert report.exit_code == 0
    assert "asks for 100 queries but there are only 24 test frames" in (tmp_path / "rep" / "table4.md").read_text()
