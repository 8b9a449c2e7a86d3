"""The small things a newcomer trips on (issue 35), each held here:

- the run summary lists a sweep's cases as the report does, numbers by value ("spread=3" before
  "spread=10"), not as text;
- a report row's notes are one bullet each, not run together on one line;
- the run summary's radius is named the mean over runs, and a warning about one run's radius names
  the run ("radius X on run Y");
- the recipe's Karlsson check is the memory's own (`activation.karlsson_problem`), and a large
  `activation_k` gives a readable 2^k, never its dozens of digits;
- a drive's metrics hold no `motion_source`, a copy of the case's `protocol.motion` nothing read.

Breaks each was seen to catch: the summary sorting by name as text; the notes joined by spaces into
one bullet; the summary's column named plain "radius" and the warning's "radius X ... on run Y";
the recipe model's own copy of the check printing 2^k in full; `motion_source` written again.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from recipe_texts import drive_case

from sdmtool.errors import RecipeError
from sdmtool.experiments.drive import drive_summary
from sdmtool.memory import activation
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import recipe_from_dict
from sdmtool.recipe.model import MemorySpec
from sdmtool.report.labels import in_natural_order
from sdmtool.report.tables import results_table, write_tables
from sdmtool.results.files import CaseResult
from sdmtool.results.memory_warnings import memory_warnings
from sdmtool.runs import summary

# ---- the run summary's order ----------------------------------------------------------------


def _summary(monkeypatch, results: list) -> tuple[list[dict], list[str]]:
    """`summary_rows` over these results, as `sdmtool run` prints them once every case is done."""
    monkeypatch.setattr(summary, "finished_digest", lambda path: "d")
    monkeypatch.setattr(summary, "load_results", lambda paths: results)
    return summary.summary_rows([SimpleNamespace(path=f"{r.name}.json", digest="d") for r in results])


def test_the_run_summary_lists_a_sweep_in_the_numbers_order_as_the_report_does(monkeypatch):
    names = ["sweep_spread=10", "sweep_spread=2.5", "sweep_spread=20", "sweep_spread=3"]  # as text: load_results' order
    theory = {"domain": "theory", "worst_standard_errors": 1.0, "within_3_se": True}
    rows, _ = _summary(monkeypatch, [SimpleNamespace(name=n, metrics=theory) for n in names])
    listed = [row["case"] for row in rows]
    assert listed == ["sweep_spread=2.5", "sweep_spread=3", "sweep_spread=10", "sweep_spread=20"]
    assert listed == in_natural_order(names)  # the report's order


# ---- the radius, named ----------------------------------------------------------------------

def _navigation() -> dict:
    """Two test runs of a dynamic radius (12 and 30, mean 21): the first run crowded, 30 % fallbacks."""
    runs = [{"run": "t1", "frames": 50, "mean_activated": 9.0, "hard_locations": 10, "radius": 12.0},
            {"run": "t2", "frames": 50, "mean_activated": 1.0, "hard_locations": 10, "radius": 30.0}]
    return {"domain": "navigation", "radius": 21.0, "frames_read_from_nearest": 30, "runs": runs, "notes": [],
            "vector_bits": 64, "hard_locations": 10}


def test_the_summary_radius_is_the_mean_over_runs_and_a_warning_names_its_run(monkeypatch):
    rows, lines = _summary(monkeypatch, [SimpleNamespace(name="case", metrics=_navigation())])
    assert "radius" not in rows[0] and rows[0]["radius (mean over runs)"] == 21.0
    assert summary.format_rows(rows).splitlines()[0].split("  ").count("radius (mean over runs)") == 1
    fallback, crowded = memory_warnings(_navigation())
    assert "within radius 21 (mean over runs) and fell back" in fallback  # the summary's figure, said so
    assert crowded.startswith("radius 12 on run t1 activates 9 of 10 hard locations on average")  # that run's own
    assert lines == [f"warning: case: {fallback}", f"warning: case: {crowded}"]
    # One radius for every run (a fixed one): nothing to tell apart.
    fixed = _navigation()
    for run in fixed["runs"]:
        run["radius"] = 21.0
    assert "within radius 21 and fell back" in memory_warnings(fixed)[0]
    # A drive reports the mean over its drives.
    drive = {"domain": "navigation-drive", "radius": 4.0, "frames_read_from_nearest": 0, "mean_activated": 30.0,
             "hard_locations": 40, "runs": [{"frames": 40, "stop": "end of route", "radius": r} for r in (3.0, 5.0)]}
    assert memory_warnings(drive)[0].startswith("radius 4 (mean over runs) activates 30 of 40 hard locations on average")


# ---- the report's notes: one bullet each ----------------------------------------------------

def _arm_result(tmp_path: Path, encoding: str, finished: bool) -> CaseResult:
    """A Panda manipulation case (7 joints, no tool pose: the arm note), its loop stalled or not."""
    case = {"recipe": "arm", "name": f"arm_{encoding}", "encoding": {"name": encoding}, "memory": {"copies": 1},
            "layout": {"preset": "manipulation", "joints": [f"j{k}" for k in range(7)], "pose": False}}
    metrics = {"domain": "manipulation", "dist_closest": 1.0, "dist_second": 2.0, "inc_second_pct": 100.0,
               "dist_mean_all": 3.0, "inc_mean_pct": 200.0, "errors": 0.0, "radius": 5.0, "vector_bits": 64,
               "hard_locations": 40, "frames_read_from_nearest": 0, "did_not_finish": 0 if finished else 1,
               "runs": [{"run": "noisy", "steps": 10, "finished": finished}], "notes": []}
    return CaseResult({"status": "ok", "case": case, "metrics": metrics}, tmp_path / f"{case['name']}.json")


def test_each_note_of_a_report_row_is_a_bullet_of_its_own(tmp_path):
    results = [_arm_result(tmp_path, "nbc", finished=False), _arm_result(tmp_path, "sum-code", finished=True),
               _arm_result(tmp_path, "arithmetic", finished=True)]
    write_tables(results_table(results), tmp_path / "report", ["md", "csv"])
    notes = (tmp_path / "report" / "table4.md").read_text().split("Notes:\n\n")[1].splitlines()
    stalled = ("1 of 1 closed loop(s) did not reach the end of the trajectory (noisy): their errors and distances "
               "describe a loop that stalled")
    arm = "the paper's column is the PA10's (6 joints + tool pose); this arm has 7 joints, no tool pose."
    assert notes == [f"- arm manipulation arithmetic 1: {arm}",  # one note: on its row's line
                     "- arm manipulation bitwise 1:", f"  - {stalled}", f"  - {arm}",  # two notes: a bullet each
                     f"- arm manipulation sum-code 1: {arm}"]
    csv = (tmp_path / "report" / "table4.csv").read_text()
    assert f"{stalled}; {arm}" in csv  # a table cell holds them apart


# ---- Karlsson: one check, a readable number -------------------------------------------------

def test_the_recipe_checks_karlsson_with_the_memorys_check_and_a_readable_power_of_two(monkeypatch):
    with pytest.raises(ValueError) as refused:
        MemorySpec(activation="karlsson", activation_k=40, placement="uniform", n_locations=1000)
    assert "2^40 (about 1.1e12) locations per mask: expected activation_k <= 20 (2^20 = 1048576 locations), got 40" in str(refused.value)
    assert "1099511627776" not in str(refused.value)
    assert activation.power_of_two(10) == "2^10 = 1024" and activation.power_of_two(64) == "2^64 (about 1.8e19)"
    assert activation.power_of_two(5000) == "2^5000 (about 1.4e1505)"  # no float 2^5000: it would overflow
    # The model asks the memory's own check: change it, and the recipe's message changes with it.
    monkeypatch.setattr("sdmtool.recipe.model.karlsson_problem", lambda *args, **kwargs: "the memory's one check")
    with pytest.raises(ValueError, match="the memory's one check"):
        MemorySpec(activation="karlsson", activation_k=4, placement="uniform", n_locations=16)


def test_a_recipe_with_a_large_karlsson_k_is_refused_in_one_readable_line():
    doc = {"name": "r", "dataset": {"path": "nowhere"}, "layout": {"preset": "navigation"}, "encoding": {"name": "nbc"},
           "memory": {"activation": "karlsson", "activation_k": 64, "placement": "uniform", "n_locations": 1024},
           "protocol": {"name": "navigation-replay"}}
    with pytest.raises(RecipeError) as refused:
        recipe_from_dict(doc, path=Path("r.toml"))
    message = str(refused.value)
    assert 'activation "karlsson" has 2^64 (about 1.8e19) locations per mask' in message
    assert str(2 ** 64) not in message and len(message.splitlines()) == 2


# ---- the drive's metrics: no motion_source ---------------------------------------------------

def test_a_drives_metrics_hold_no_motion_source():
    case = drive_case("drive-test", {"seed": 1}, {"seed": 3, "motion": "label"})
    drives = [{"drive": "route-0", "start_set": "route", "reached_goal": True, "stop": "end of route", "steps_vs_route": 1.0,
               "mean_path_distance_cm": 1.0, "max_path_distance_cm": 2.0, "final_distance_to_goal_cm": 1.0, "errors": 0,
               "turns": 0, "frames_read_from_nearest": 0, "mean_activated": 1.0, "collided": False, "radius": 3.0}]
    route = SimpleNamespace(poses=np.zeros((10, 3)))
    metrics = drive_summary(drives, case, build_codec(case), route, SimpleNamespace(memory=None), "learn")
    assert "motion_source" not in metrics
    assert case.protocol.motion == "label"  # what it copied: the case, in every result file, says it
