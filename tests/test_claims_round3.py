"""Figures a report, a recipe or a warning publishes, each stated as its rule on a small
hand-computed case (issue 40), read where possible from the published text or file: the radius
`recipe new` writes, the run the crowding warning quotes, the partial-cue verdict, the family
report's activated per read and outcome (rules written in its notes and docs/memory.md), the
findings' noise flag and errors interval, the learnt-item statistics of the closed loop.

Breaks each test was seen to catch (made by hand, one at a time, then undone):
- recipe/new.py, `_round_radius`: the arithmetic radius rounded to 0.1 instead of floored
  (test_the_arithmetic_radius_is_floored_below_half_the_median_step, and the jump test);
- recipe/new.py, `median_step`: the mean step instead of the median
  (test_one_jump_in_the_learning_run_does_not_move_the_radius);
- results/memory_warnings.py: the first crowded run quoted, or the one with most locations
  activated, instead of the worst share (test_the_crowding_warning_quotes_the_worst_run,
  test_the_run_summary_prints_the_worst_run);
- experiments/theory.py: a trial that fell back to the nearest location counted as retrieved
  (test_a_cue_rescued_by_the_nearest_location_is_not_retrieved);
- report/family.py: activated per read a plain mean over runs, or the manipulation result's own
  plain mean (test_activated_per_read_is_weighted_by_each_runs_reads); "reached the end" when
  any loop did (test_a_family_row_reached_the_end_only_when_every_loop_did);
- report/findings.py: an interval ending exactly at 0 (either end) not within the noise
  (test_an_interval_that_ends_exactly_at_0_is_within_the_noise, and at the upper end
  test_a_finding_lost_by_a_margin_whose_interval_ends_at_0_reads_as_within_the_noise); the
  errors interval without the unfinished loops (test_the_errors_interval_counts_the_loops_that_did_not_finish);
- experiments/manipulation.py: the learnt items taken at the query positions instead of the
  predicted indices (test_the_learnt_item_statistics_take_the_item_of_each_predicted_index).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from sdmtool.dataset import Dataset, Sequence, load_dataset, save_dataset
from sdmtool.encoding.units import UNIT
from sdmtool.experiments.manipulation import run_manipulation
from sdmtool.experiments.setup import CaseMemory, case_codec
from sdmtool.experiments.theory import partial_cue_check
from sdmtool.recipe.load import recipe_from_dict
from sdmtool.recipe.new import median_step, recipe_for_dataset
from sdmtool.report.family import family_table, write_family_report, write_theory_report
from sdmtool.report.findings import COLUMNS, ERRORS, findings, within_noise
from sdmtool.report.tables import _render_findings
from sdmtool.results.files import CaseResult
from sdmtool.results.memory_warnings import case_notes, memory_warnings

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000


# --- recipe new: the radius of a manipulation recipe -------------------------------------------

def one_joint_arm(steps_deg: list[float]) -> Dataset:
    """One joint (no tool pose) moving by `steps_deg` frame after frame; a replay 0.3 deg off."""
    joint = -20 + np.concatenate([[0.0], np.cumsum(steps_deg)])[:, None]
    t = (T0 + np.arange(len(joint), dtype=np.int64) * 100_000_000).astype(np.int64)
    runs = [Sequence(label, {"joints": joint + offset, "log_time_ns": t, "stamp_ns": t}) for label, offset in (("demo", 0.0), ("again", 0.3))]
    return Dataset("manipulation", runs)


def written_variants(dataset: Dataset, folder: Path) -> tuple[dict[str, dict], str]:
    """The variants of the recipe `recipe new` writes for `dataset` (by name), and its text."""
    text = recipe_for_dataset(save_dataset(dataset, folder / "arm"), folder / "arm.toml")
    return {v["name"]: v for v in tomllib.loads(text)["variant"]}, text


def published_steps(text: str) -> dict[str, float]:
    """The 'median step' each variant's comment publishes, by variant name."""
    steps, name = {}, None
    for line in text.splitlines():
        if line.startswith("name = ") and name is not None:
            name = tomllib.loads(line)["name"]
        elif line == "[[variant]]":
            name = ""
        elif line.startswith("memory = ") and name:
            steps[name] = float(line.split("# median step ")[1])
    return steps


def test_the_arithmetic_radius_is_floored_below_half_the_median_step(tmp_path):
    # Every step 1.65 deg = 9.1667 units of 0.18 deg; half of it 4.583. Floored to 0.1: 4.5 (rounded,
    # 4.6 would pass half the step, and a cue would reach the next item); the spread floor(2.25) = 2.2.
    assert UNIT == 0.18
    variants, text = written_variants(one_joint_arm([1.65] * 9), tmp_path)
    arithmetic = variants["arithmetic"]
    assert arithmetic["encoding"] == {"name": "arithmetic"}
    assert arithmetic["memory"] == {"radius": 4.5, "spread": 2.2}
    assert "radius = 4.5, spread = 2.2 }   # median step 9.16667" in text
    # the rule in every mode, against the step the recipe itself publishes beside each radius
    steps = published_steps(text)
    assert sorted(steps) == ["arithmetic", "bitwise", "sum-code"]
    for name, step in steps.items():
        memory = variants[name]["memory"]
        assert memory["radius"] <= step / 2 and 0 < memory["spread"] <= memory["radius"] / 2, (name, step, memory)


def test_one_jump_in_the_learning_run_does_not_move_the_radius(tmp_path):
    # Eight steps of 1.65 deg (9.17 units) and one jump of 18 deg (100 units): the median step is
    # 9.17 units (the mean, 19.3, would give radius 9.6). In sum-code a step is the whole units
    # crossed: 9 or 10 (the positions 0, 9.17, 18.3, ... units floored), and the jump 100; median 9.
    arm = one_joint_arm([1.65] * 4 + [18.0] + [1.65] * 4)
    variants, text = written_variants(arm, tmp_path)
    assert variants["arithmetic"]["memory"] == {"radius": 4.5, "spread": 2.2}
    assert variants["sum-code"]["memory"] == {"radius": 4, "spread": 2}
    assert published_steps(text)["arithmetic"] == pytest.approx(9.16667) and published_steps(text)["sum-code"] == 9
    assert median_step(arm, "arithmetic") == pytest.approx(1.65 / 0.18) and median_step(arm, "sum-code") == 9.0
    # the same radius as without the jump, in every mode whose step the jump does not change
    plain, _ = written_variants(one_joint_arm([1.65] * 8), tmp_path / "plain")
    assert variants["arithmetic"] == plain["arithmetic"] and variants["sum-code"] == plain["sum-code"]


# --- the crowding warning ----------------------------------------------------------------------

def crowded_case() -> dict:
    """Three test runs, all crowded: t1 60 % (first), t2 70 % (most locations), t3 90 % (the worst)."""
    runs = [{"run": "t1", "frames": 10, "mean_activated": 6.0, "hard_locations": 10, "radius": 12.0},
            {"run": "t2", "frames": 10, "mean_activated": 70.0, "hard_locations": 100, "radius": 14.0},
            {"run": "t3", "frames": 10, "mean_activated": 9.0, "hard_locations": 10, "radius": 16.0},
            {"run": "t4", "frames": 10, "mean_activated": 1.0, "hard_locations": 10, "radius": 18.0}]
    return {"domain": "navigation", "radius": 12.0, "frames_read_from_nearest": 0, "runs": runs, "notes": []}


WORST = "radius 16 on run t3 activates 9 of 10 hard locations on average (90 %, more than half): every read blends most of the memory"


def test_the_crowding_warning_quotes_the_worst_run():
    assert memory_warnings(crowded_case()) == [WORST]
    assert case_notes(crowded_case()) == [WORST]  # the report's notes


def test_the_run_summary_prints_the_worst_run(monkeypatch):
    # The published line of `sdmtool run`: summary_rows over a finished result with these metrics.
    from sdmtool.runs import summary

    result = SimpleNamespace(name="crowded", metrics=crowded_case())
    monkeypatch.setattr(summary, "finished_digest", lambda path: "d")
    monkeypatch.setattr(summary, "load_results", lambda paths: [result])
    rows, lines = summary.summary_rows([SimpleNamespace(path="x.json", digest="d")])
    assert lines == [f"warning: crowded: {WORST}"] and rows[0]["warn"] == "!"


# --- theory: the paper's 20 %-of-the-bits claim --------------------------------------------------

def partial_case(radii: list[int]):
    """The partial-cue check at a tiny size: 64 bits, 10 uniform locations, one stored item."""
    theory = SimpleNamespace(width=64, partial_locations=[10], partial_radii=radii, partial_items=[1],
                             partial_trials=5, known_share=0.2, iterations=3)
    return SimpleNamespace(protocol=SimpleNamespace(theory=theory, seed=1))


def test_a_cue_rescued_by_the_nearest_location_is_not_retrieved(tmp_path):
    # Radius 0: no location lies within 0 bits of a cue (10 of 2^64 addresses), so every read falls
    # back to the nearest location holding data, the one the single item was written to, and returns
    # the item exactly: every final read is the datum (distance 0), yet none was retrieved from the
    # cue. Radius 64: every location fires, the item's counters alone hold data: retrieved, 5 of 5.
    rows = partial_cue_check(partial_case([0, 64]))
    by_radius = {row["radius"]: row for row in rows}
    rescued, reached = by_radius[0], by_radius[64]
    assert rescued["mean_final_distance"] == 0.0 and rescued["reads_from_nearest"] == 5
    assert rescued["retrieved"] == 0.0 and rescued["holds"] is False
    assert reached["reads_from_nearest"] == 0 and reached["retrieved"] == 1.0 and reached["holds"] is True
    # the published count: reports/theory/theory_partial_cue.md
    result = CaseResult({"status": "ok", "case": {"name": "theory"}, "metrics": {"domain": "theory", "partial_cue": rows}},
                        tmp_path / "theory.json")
    write_theory_report([result], tmp_path / "report", ["md", "csv"])
    assert "Holds at 1 of 2 points." in (tmp_path / "report" / "theory_partial_cue.md").read_text()
    table = pd.read_csv(tmp_path / "report" / "theory_partial_cue.csv")
    assert table["holds"].tolist() == [False, True] and table["retrieved"].tolist() == [0.0, 1.0]


# --- the family report: activated per read, and "reached the end" --------------------------------

def family_result(tmp_path: Path, name: str, domain: str, runs: list[dict], **metrics) -> CaseResult:
    """A finished family case of hand-made metrics (the keys family_table reads)."""
    base = {"domain": domain, "errors": 0.0, "radius": 10.0, "dist_closest": 1.0, "dist_second": 2.0,
            "inc_second_pct": 100.0, "dist_mean_all": 4.0, "inc_mean_pct": 300.0, "queries": 5,
            "hard_locations": 40, "frames_read_from_nearest": 0, "address_width": 64, "runs": runs}
    if domain == "manipulation":
        base |= {"items_learnt": 41, "starts_finished": 1, "starts": 2}
    case = {"name": name, "report": {"table": "family"}, "encoding": {"name": "nbc"},
            "memory": {"copies": 1, "placement": "reallocation", "learn_radius": 0.0}}
    return CaseResult({"status": "ok", "case": case, "metrics": base | metrics}, tmp_path / f"{name}.json")


def family_results(tmp_path: Path, second_finished: bool = False) -> list[CaseResult]:
    # Navigation: 10 frames activating 2 locations each, 30 frames activating 6: 200 / 40 = 5 per
    # read (a plain mean over the two runs: 4). Manipulation: 10 steps of 3, 30 steps of 7: 240 / 40
    # = 6 per read (the plain mean, 5, is what the result's own mean_activated holds).
    nav = family_result(tmp_path, "nav", "navigation", [
        {"run": "t1", "frames": 10, "mean_activated": 2.0}, {"run": "t2", "frames": 30, "mean_activated": 6.0}])
    arm = family_result(tmp_path, "arm", "manipulation", [
        {"run": "a", "steps": 10, "mean_activated": 3.0, "finished": True},
        {"run": "b", "steps": 30, "mean_activated": 7.0, "finished": second_finished}], mean_activated=5.0)
    return [nav, arm]


def test_activated_per_read_is_weighted_by_each_runs_reads(tmp_path):
    table = family_table(family_results(tmp_path)).set_index("domain")
    assert table.loc["navigation", "mean_activated"] == pytest.approx(5.0)
    assert table.loc["manipulation", "mean_activated"] == pytest.approx(6.0)
    # published: family.csv and the headline of family.md
    write_family_report(family_results(tmp_path), tmp_path / "report", ["md", "csv"])
    csv = pd.read_csv(tmp_path / "report" / "family.csv").set_index("domain")
    assert csv.loc["navigation", "mean_activated"] == pytest.approx(5.0) and csv.loc["manipulation", "mean_activated"] == pytest.approx(6.0)
    md = (tmp_path / "report" / "family.md").read_text()
    assert "40 locations, 5.0 activated per read" in md and "40 locations, 6.0 activated per read" in md
    # a result without the loops' own counts keeps its case figure
    old = family_result(tmp_path, "old", "manipulation", [{"run": "a", "steps": 10, "finished": True}], mean_activated=2.5)
    assert family_table([old])["mean_activated"].tolist() == [2.5]


def test_a_family_row_reached_the_end_only_when_every_loop_did(tmp_path):
    stalled = family_table(family_results(tmp_path, second_finished=False)).set_index("domain").loc["manipulation"]
    assert stalled["outcome"] == "0 errors, 20 steps of 40, did not reach the end; starts 1/2 finished"
    both = family_table(family_results(tmp_path, second_finished=True)).set_index("domain").loc["manipulation"]
    assert both["outcome"] == "0 errors, 20 steps of 40, reached the end; starts 1/2 finished"
    write_family_report(family_results(tmp_path), tmp_path / "report", ["md"])
    assert "did not reach the end" in (tmp_path / "report" / "family.md").read_text()


FAMILY_NOTES = ("Activated per read (mean_activated): the locations a read activates, over every read of the case's test "
                "runs (each run weighted by its frames, or its closed-loop steps: a longer run counts for more). A "
                "manipulation outcome \"reached the end\" only when every test run's closed loop reached the trajectory's "
                "last item; one loop that stopped short makes it \"did not reach\" (the extra starts are counted beside it).")


def test_the_family_reports_notes_state_both_rules_and_the_shipped_report_has_them(tmp_path):
    write_family_report(family_results(tmp_path), tmp_path / "report", ["md"])
    written = (tmp_path / "report" / "family.md").read_text().split("\n\n")
    assert FAMILY_NOTES in written[1]
    shipped = (ROOT / "reports" / "family" / "family.md").read_text().split("\n\n")
    assert shipped[1] == written[1]  # the shipped report's notes are the code's, word for word
    docs = " ".join((ROOT / "docs" / "memory.md").read_text().split())
    assert "each run weighted by its frames (navigation) or its closed-loop steps (manipulation)" in docs
    assert "says \"reached the end\" only when every test run's closed loop reached the trajectory's last item" in docs


# --- findings: within the noise, and the errors margin -------------------------------------------

def found_frame(rows: list[tuple[str, str]]) -> pd.DataFrame:
    """Findings rows (holds, our interval) of one recipe, the other columns filled in."""
    return pd.DataFrame([{"recipe": "r", "finding": f"f{k}", "domain": "navigation", "copies": 1, "paper": "sum-code",
                          "ours": "bitwise", "holds": holds, "paper_margin_pct": 10.0, "our_margin_pct": -1.0,
                          "our_margin_ci95": ci} for k, (holds, ci) in enumerate(rows)], columns=COLUMNS)


def test_an_interval_that_ends_exactly_at_0_is_within_the_noise():
    found = found_frame([("no", "[-3.00, 0.00]"), ("no", "[0.00, 4.00]"), ("no", "[-3.00, 2.00]"),
                         ("no", "[0.00, 0.00]"), ("no", "[-3.00, -0.01]"), ("yes", "[-3.00, 0.00]"), ("no", "-")])
    assert within_noise(found)["finding"].tolist() == ["f0", "f1", "f2"]


PAPER_ERRORS = pd.DataFrame(
    [("manipulation", "arithmetic", 1, 10.0, 100.0, 15.0), ("manipulation", "bitwise", 1, 20.0, 90.0, 14.0),
     ("manipulation", "sum-code", 1, 30.0, 80.0, 13.0)],
    columns=["domain", "mode", "copies", "inc_second_pct", "inc_mean_pct", "errors"]).set_index(["domain", "mode", "copies"])


def arm_row(mode: str, errors_per_run: list[float], did_not_finish: int = 0) -> dict:
    return {"recipe": "r", "domain": "manipulation", "mode": mode, "copies": 1, "inc_second_pct": 10.0,
            "inc_mean_pct": 100.0, "errors": float(np.mean(errors_per_run)), "errors_per_run": errors_per_run,
            "did_not_finish": did_not_finish}


def test_a_finding_lost_by_a_margin_whose_interval_ends_at_0_reads_as_within_the_noise():
    # The paper: arithmetic makes the most errors. Ours: arithmetic 5/6 per run (runs 1 1 1 1 1 0)
    # against bitwise 1 (every run): margin (5/6 - 1) / 1 = -16.67 %, so the finding is lost. A
    # resample of arithmetic's runs never exceeds 1 and equals it a third of the time ((5/6)^6):
    # the interval's upper end is exactly 0, and the loss is within the noise.
    found = findings(pd.DataFrame([arm_row("arithmetic", [1, 1, 1, 1, 1, 0]), arm_row("bitwise", [1] * 6),
                                   arm_row("sum-code", [0] * 6)]), PAPER_ERRORS)
    errors = found.set_index("finding").loc[ERRORS]
    assert errors["holds"] == "no" and errors["our_margin_pct"] == pytest.approx(-16.67)
    assert errors["our_margin_ci95"].endswith(", 0.00]") and not errors["our_margin_ci95"].startswith("[0.00")
    assert ERRORS in within_noise(found)["finding"].tolist()
    # published: the findings.md line
    text = _render_findings((found, pd.DataFrame()), "md")
    assert (f"- not held, within the noise: {ERRORS}, manipulation, copies 1: the paper's arithmetic leads by 6.67 %, "
            f"ours -16.67 % with 95 % interval {errors['our_margin_ci95']}, which spans 0") in text


def test_the_errors_interval_counts_the_loops_that_did_not_finish():
    # The paper: arithmetic makes the most errors. Ours: arithmetic 0 errors in each of 4 runs, one
    # loop that did not finish: 1; bitwise 2 per run: 2; sum-code 0. Margin (1 - 2) / 2 = -50 %, and
    # every resample of runs that all agree gives the same: the interval [-50, -50] (without the
    # unfinished loop, -100).
    found = findings(pd.DataFrame([arm_row("arithmetic", [0] * 4, did_not_finish=1), arm_row("bitwise", [2] * 4),
                                   arm_row("sum-code", [0] * 4)]), PAPER_ERRORS)
    errors = found.set_index("finding").loc[ERRORS]
    assert errors["ours"] == "bitwise" and errors["our_margin_pct"] == pytest.approx(-50.0)
    assert errors["our_margin_ci95"] == "[-50.00, -50.00]"
    text = _render_findings((found, pd.DataFrame()), "md")
    assert "| -50.0 | [-50.00, -50.00] |" in text


# --- manipulation: the learnt items of the predicted index ---------------------------------------

@dataclass
class _Recall:
    data: np.ndarray
    closest: np.ndarray
    fallback: bool = False
    n_activated: int = 1


class JointMemory:
    """A memory whose read-outs carry a scripted predicted index (joint 100 + index, not the learnt
    joint), and whose distances from an item to its three locations are its joint j1, j1 + 1, j1 + 2."""

    def __init__(self, codec, script: list[int]):
        self.codec, self.script, self.reads, self.n_locations_ = codec, script, 0, 3

    def read_many(self, cues):
        out = []
        for _ in cues:
            index = self.script[min(self.reads, len(self.script) - 1)]
            self.reads += 1
            record = {"j1": np.array([100.0 + index]), "seq_id": np.array([0], np.int32), "i": np.array([index], np.int32)}
            item = self.codec.encode(record)[0]
            out.append(_Recall(item, item))
        return out

    def distances_many(self, items):
        j1 = np.asarray(self.codec.decode(np.asarray(items))["j1"], dtype=np.float64).reshape(-1, 1)
        return j1 + np.arange(3.0)


def test_the_learnt_item_statistics_take_the_item_of_each_predicted_index(tmp_path, monkeypatch):
    # Learnt: one joint at 2k degrees, k = 0..19 (last index 19). The loop predicts 10 11 12 5 6 7 8
    # then 19: seven predictions presented; 3 queries take positions 0, 3, 6, predicted indices 10,
    # 5, 8. Their learnt items: joints 20, 10, 16, closest distance 46 / 3 (by query position, items
    # 0, 3, 6: 6); the recalled items: joints 110, 105, 108, closest 323 / 3.
    joint = (2.0 * np.arange(20))[:, None]
    t = (T0 + np.arange(20, dtype=np.int64) * 100_000_000).astype(np.int64)
    dataset = Dataset("manipulation", [Sequence("learn", {"joints": joint, "log_time_ns": t, "stamp_ns": t}),
                                       Sequence("test", {"joints": joint + 0.5, "log_time_ns": t, "stamp_ns": t})])
    path = save_dataset(dataset, tmp_path / "arm")
    raw = {"dataset": {"path": str(path), "learn": "learn", "test": ["test"]}, "layout": {"preset": "manipulation"},
           "encoding": {"name": "arithmetic"}, "memory": {"copies": 1, "radius": 1, "seed": 1},
           "protocol": {"name": "manipulation-closed-loop", "queries": 3, "max_steps": 12}}
    case = recipe_from_dict(raw, path=tmp_path / "r.toml").cases[0]
    dataset = load_dataset(path)
    memory = JointMemory(case_codec(case, dataset), [10, 11, 12, 5, 6, 7, 8, 19])
    monkeypatch.setattr(CaseMemory, "for_run", lambda self, test: (memory, 1.0, None))
    metrics, arrays = run_manipulation(case, dataset)
    np.testing.assert_array_equal(arrays["predicted_index/test"], [10, 11, 12, 5, 6, 7, 8, 19])
    assert metrics["learnt_items"]["dist_closest"] == pytest.approx(46 / 3)
    assert metrics["learnt_items"]["dist_second"] == pytest.approx(49 / 3)
    assert metrics["learnt_items"]["queries"] == 3
    assert metrics["dist_closest"] == pytest.approx(323 / 3) and metrics["queries"] == 3


def test_the_run_summary_counts_the_loops_that_reached_the_end():
    # The same fact as the family row's outcome, as `sdmtool run` prints it for a manipulation case.
    from sdmtool.runs.summary import reached_end

    metrics = {"runs": [{"finished": True}, {"finished": False}], "did_not_finish": 1, "starts": 2, "starts_finished": 1}
    assert reached_end(metrics) == "1 of 2, starts 1 of 2"
    assert reached_end({"runs": [{"finished": True}], "did_not_finish": 0}) == "1 of 1"
