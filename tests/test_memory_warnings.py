"""The warnings when the memory is not doing its job: each fires on metrics (hand-made, then from
real runs) that provoke it, at its threshold and not below, in the run summary and the report's
notes; and none fires where the memory does its job."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from recipe_texts import CLOSED_LOOP, arm_variant, nav_variant, variants_text
from test_runner import RECIPE, write_recipe

from sdmtool.cli import main
from sdmtool.results.memory_warnings import case_notes, memory_warnings


def navigation(fallbacks: int, activated: float = 3.0, locations: int = 10) -> dict:
    runs = [{"run": "t1", "frames": 50, "mean_activated": activated, "hard_locations": locations, "radius": 12.0},
            {"run": "t2", "frames": 50, "mean_activated": 1.0, "hard_locations": locations, "radius": 30.0}]
    return {"domain": "navigation", "radius": 12.0, "frames_read_from_nearest": fallbacks, "runs": runs, "notes": []}


def test_the_fallback_warning_fires_above_a_fifth_of_the_reads():
    assert memory_warnings(navigation(20)) == []  # 20 of 100 reads: exactly the limit
    assert memory_warnings(navigation(21)) == [
        "21 of 100 reads (21 %) found no location holding data within radius 12 and fell back to the nearest location: "
        "the radius is too small for these data"]


def test_the_activation_warning_fires_above_half_the_locations():
    assert memory_warnings(navigation(0, activated=5.0)) == []
    assert memory_warnings(navigation(0, activated=5.5)) == [
        "radius 12 activates 6 of 10 hard locations on average on run t1 (55 %, more than half): every read blends most of the memory"]


def test_autonomous_runs_share_the_cases_memory_size():
    # Table IV's autonomous drives record no memory size of their own and name the drive, not a run.
    runs = [{"drive": "route-0", "frames": 50, "mean_activated": 5.5, "radius": 12.0},
            {"drive": "route-1", "frames": 50, "mean_activated": 1.0, "radius": 12.0}]
    metrics = {"domain": "navigation", "radius": 12.0, "hard_locations": 10, "frames_read_from_nearest": 0, "runs": runs}
    assert memory_warnings(metrics) == [
        "radius 12 activates 6 of 10 hard locations on average on run route-0 (55 %, more than half): every read blends most of the memory"]


def test_a_stalled_closed_loop_is_named():
    runs = [{"run": "noisy", "steps": 10, "finished": False}, {"run": "clean", "steps": 10, "finished": True}]
    metrics = {"domain": "manipulation", "radius": 5.0, "frames_read_from_nearest": 0, "runs": runs, "notes": ["a note"]}
    assert memory_warnings(metrics) == ["1 of 2 closed loop(s) did not reach the end of the trajectory (noisy): "
                                        "their errors and distances describe a loop that stalled"]
    assert case_notes(metrics)[0] == "a note" and len(case_notes(metrics)) == 2
    runs[0]["finished"] = True
    assert memory_warnings(metrics) == []


def test_a_drive_that_stops_short_is_named():
    runs = [{"frames": 40, "stop": "end of route"}, {"frames": 40, "stop": "collision"}, {"frames": 40, "stop": "max steps"}]
    metrics = {"domain": "navigation-drive", "radius": 5.0, "frames_read_from_nearest": 0, "runs": runs,
               "mean_activated": 2.0, "hard_locations": 40}
    assert memory_warnings(metrics) == ["2 of 3 drive(s) stopped before the predicted index reached the route's last view "
                                        "(1 by collision, 1 by max steps)"]


# A radius too small, one too large, and one location of counters whose loop never reaches the end.
BAD = variants_text(
    "bad",
    nav_variant("small", None, "radius = 0"),
    nav_variant("large", None, "radius = 100000"),
    arm_variant("stall", None, 'storage = "counters", placement = "uniform", n_locations = 1, radius = 100000',
                f"{CLOSED_LOOP}, max_steps = 20"),
    shared='[encoding]\nname = "nbc"',
)


def test_each_warning_fires_in_the_run_summary_and_the_report_notes(tmp_path, data_dir):
    cli = CliRunner()
    recipe = write_recipe(tmp_path, data_dir, BAD, "bad.toml")
    run = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert run.exit_code == 0, run.output
    warnings = [line for line in run.output.splitlines() if line.startswith("warning:")]
    assert any(w.startswith("warning: small: ") and "fell back to the nearest location" in w for w in warnings), run.output
    assert any(w.startswith("warning: large: ") and "more than half" in w for w in warnings), run.output
    assert any(w.startswith("warning: stall: 1 of 1 closed loop(s) did not reach the end") for w in warnings), run.output
    assert len(warnings) == 3, warnings
    header, *rows = [line for line in run.output.splitlines() if line.startswith(("warn ", "!"))]
    assert header.split()[0] == "warn" and len(rows) == 3  # every case is marked
    assert "0 of 1" in next(line for line in run.output.splitlines() if " stall " in f" {line} ")
    report = cli.invoke(main, ["report", str(tmp_path / "r" / "bad"), "--out", str(tmp_path / "rep"), "--no-plots"])
    assert report.exit_code == 0, report.output
    notes = (tmp_path / "rep" / "table4.md").read_text().split("Notes:")[1]
    assert "fell back to the nearest location" in notes and "more than half" in notes and "did not reach the end" in notes


def test_no_warning_where_the_memory_does_its_job(tmp_path, data_dir):
    # The mini recipe's bitwise cases: a dynamic radius for the views, the arm's loop finishes.
    good = RECIPE.replace('"encoding.name" = ["nbc", "arithmetic"]', '"encoding.name" = ["nbc"]')
    recipe = write_recipe(tmp_path, data_dir, good, "good.toml")
    run = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert run.exit_code == 0 and "warning:" not in run.output and "warn " not in run.output, run.output


ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ["navigation.toml", "manipulation.toml", "examples/own-dataset.toml", "table4.toml", "panda.toml"]
PANDA_JOINTS = ",".join(f"panda_joint{k}" for k in range(1, 8))


@pytest.mark.slow
def test_the_shipped_recipes_warn_only_where_the_memory_fails(tmp_path, monkeypatch):
    # The shipped recordings ingested as the README says, the shipped recipes beside them. About 30 s.
    rec = ROOT / "datasets" / "recordings"
    nav = [rec / "navigation" / n for n in ("lizard_learn", *(f"lizard_repeat{k}.bag" for k in range(1, 7)), "lizard_other.mcap")]
    arm = [rec / "manipulation" / n for n in ("pa10_learn", "pa10_noisy.bag", "pa10_starts_near.mcap", "pa10_starts_far.bag")]
    panda = [rec / "panda" / n for n in ("panda_learn", "panda_noisy.bag", "panda_starts_near.bag", "panda_starts_far")]
    monkeypatch.chdir(tmp_path)
    cli = CliRunner()
    for inputs, name, extra in ((nav, "lizard", ["--kind", "navigation", "--image-topic", "/camera/image_raw/compressed"]),
                                (arm, "pa10", ["--kind", "manipulation"]),
                                (panda, "panda", ["--kind", "manipulation", "--joints", PANDA_JOINTS])):
        done = cli.invoke(main, ["ingest", *map(str, inputs), *extra, "--out", f"datasets/{name}"])
        assert done.exit_code == 0, done.output
    for recipe in SHIPPED:
        (tmp_path / "recipes" / recipe).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / "recipes" / recipe, tmp_path / "recipes" / recipe)
    quiet = [f"recipes/{r}" for r in SHIPPED[:3]]
    # the memory does its job: the one-case recipes and the example, and Table IV's 5-copy bitwise arm row
    for recipe, cases in [*((r, []) for r in quiet), ("recipes/table4.toml", ["--case", "manipulation-5copies_encoding=nbc"])]:
        run = cli.invoke(main, ["run", recipe, "--out", "results", "-j", "1", *cases])
        assert run.exit_code == 0 and "warning:" not in run.output, run.output
    # it does not: the Panda's summed arithmetic read-out stalls (README, Results; panda_closest reaches the end)
    stalled = cli.invoke(main, ["run", "recipes/panda.toml", "--out", "results", "-j", "1", "--case", "panda-1copy_encoding=arithmetic"])
    assert stalled.exit_code == 0, stalled.output
    assert "warning: panda-1copy_encoding=arithmetic: 1 of 1 closed loop(s) did not reach the end" in stalled.output
    assert "warning: panda-1copy_encoding=arithmetic: 5 of 16 start position(s) did not reach the end" in stalled.output
    report = cli.invoke(main, ["report", "results/navigation", "--out", "rep", "--no-plots"])
    assert report.exit_code == 0 and "fell back" not in (tmp_path / "rep" / "table4.md").read_text()
