"""The warnings when the memory is not doing its job: each fires on metrics (hand-made, then from
real runs) that provoke it, at its threshold and not below, in the run summary and the report's
notes; and none fires where the memory does its job.

Issue 36, warnings that tell the truth: no radius warning where the read-out never uses the radius
(`protocol.predict = "closest"`); advice only where measured on the run (the closest location's
recall@1 against the read's), and following it removes the warning without a worse recall; a
nearly constant predicted index and an index the learning run does not have are flagged.

Breaks each new test was seen to catch (made by hand, one at a time, then undone), in
results/memory_warnings.py unless named:
- the radius warnings kept for predict = "closest" (test_no_radius_warning_where_the_read_out_is_the_closest_location,
  test_autonomous_runs_record_their_read_out, test_following_the_advice_removes_the_warning_and_keeps_the_recall);
  experiments/navigation.py without its "predict" (the last one);
- the advice given whenever truth exists, or the fallback warning saying "the radius is too small"
  again (test_advice_only_where_measured_to_help);
- `>=` made `>` in the constant share, the distinct tenth made a hundredth, the minimum run
  length dropped (test_a_nearly_constant_index_is_flagged_at_its_thresholds);
- in experiments/navigation.py, `predicted_index_stats`: `p >= learnt` made `p > learnt`
  (test_an_unlearnt_index_is_flagged), only `p < 0` counted (that one and
  test_a_real_blended_read_decodes_an_unlearnt_index, test_drives_record_their_predicted_indices);
- the summary's recall@1 column left out, runs/summary.py (test_following_the_advice_...).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import navigation_dataset, saved
from recipe_texts import CLOSED_LOOP, arm_variant, nav_variant, variants_text
from test_runner import RECIPE, write_recipe

from sdmtool.cli import main
from sdmtool.experiments.drive import LearntRoute, Trace, autonomous_metrics, drive_metrics
from sdmtool.experiments.navigation import predicted_index_stats
from sdmtool.results.files import load_results
from sdmtool.results.memory_warnings import case_notes, memory_warnings


def navigation(fallbacks: int, activated: float = 3.0, locations: int = 10) -> dict:
    runs = [{"run": "t1", "frames": 50, "mean_activated": activated, "hard_locations": locations, "radius": 12.0},
            {"run": "t2", "frames": 50, "mean_activated": 1.0, "hard_locations": locations, "radius": 30.0}]
    return {"domain": "navigation", "radius": 12.0, "frames_read_from_nearest": fallbacks, "runs": runs, "notes": []}


def test_the_fallback_warning_fires_above_a_fifth_of_the_reads():
    assert memory_warnings(navigation(20)) == []  # 20 of 100 reads: exactly the limit
    assert memory_warnings(navigation(21)) == [
        "21 of 100 reads (21 %) found no location holding data within radius 12 (mean over runs) and fell back to the nearest location: "
        "those reads are the nearest location's alone, not a read within the radius"]


def test_the_activation_warning_fires_above_half_the_locations():
    assert memory_warnings(navigation(0, activated=5.0)) == []
    assert memory_warnings(navigation(0, activated=5.5)) == [
        "radius 12 on run t1 activates 6 of 10 hard locations on average (55 %, more than half): every read blends most of the memory"]


def test_autonomous_runs_share_the_cases_memory_size():
    # Table IV's autonomous drives record no memory size of their own and name the drive, not a run.
    runs = [{"drive": "route-0", "frames": 50, "mean_activated": 5.5, "radius": 12.0},
            {"drive": "route-1", "frames": 50, "mean_activated": 1.0, "radius": 12.0}]
    metrics = {"domain": "navigation", "radius": 12.0, "hard_locations": 10, "frames_read_from_nearest": 0, "runs": runs}
    assert memory_warnings(metrics) == [
        "radius 12 on run route-0 activates 6 of 10 hard locations on average (55 %, more than half): every read blends most of the memory"]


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
    # The large radius blends all 12 views into one answer: the same index on every frame.
    assert any(w.startswith("warning: large: the predicted index is nearly constant on 2 of 2 run(s)")
               and "on 12 of 12 frames (100 %)" in w for w in warnings), run.output
    assert len(warnings) == 4, warnings
    header, *rows = [line for line in run.output.splitlines() if line.startswith(("warn ", "!"))]
    assert header.split()[0] == "warn" and len(rows) == 3  # every case is marked
    assert "0 of 1" in next(line for line in run.output.splitlines() if " stall " in f" {line} ")
    report = cli.invoke(main, ["report", str(tmp_path / "r" / "bad"), "--out", str(tmp_path / "rep"), "--no-plots"])
    assert report.exit_code == 0, report.output
    notes = (tmp_path / "rep" / "table4.md").read_text().split("Notes:")[1]
    assert "fell back to the nearest location" in notes and "more than half" in notes and "did not reach the end" in notes
    assert "nearly constant" in notes
    # No truth in this recipe: nothing measured, so no advice, and never a larger radius.
    assert "protocol.predict" not in run.output and "larger" not in run.output and "too small" not in run.output


def test_no_warning_where_the_memory_does_its_job(tmp_path, data_dir):
    # The mini recipe's bitwise cases: a dynamic radius for the views, the arm's loop finishes.
    good = RECIPE.replace('"encoding.name" = ["nbc", "arithmetic"]', '"encoding.name" = ["nbc"]')
    recipe = write_recipe(tmp_path, data_dir, good, "good.toml")
    run = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert run.exit_code == 0 and "warning:" not in run.output and "warn " not in run.output, run.output


# --- issue 36: the radius only where it is used, advice only where measured ----------------------

def with_truth(read: float | None, closest: float | None, tolerance: int = 0) -> dict:
    """Navigation metrics whose read crowds the memory, scored against a ground truth."""
    metrics = navigation(0, activated=9.0)
    methods = {"sdm": {"recall@1": read}}
    if closest is not None:
        methods["sdm-closest"] = {"recall@1": closest}
    metrics["localisation"] = {"methods": methods, "tolerance_frames": tolerance}
    return metrics


CROWDED = "radius 12 on run t1 activates 9 of 10 hard locations on average (90 %, more than half): every read blends most of the memory"


def test_no_radius_warning_where_the_read_out_is_the_closest_location():
    # Fallbacks and crowding both past their limits: warned for the read, silent for "closest".
    metrics = navigation(60, activated=9.0)
    assert len(memory_warnings(metrics)) == 2
    assert len(memory_warnings({**metrics, "predict": "read"})) == 2
    assert memory_warnings({**metrics, "predict": "closest"}) == []
    drive = {"domain": "navigation-drive", "radius": 5.0, "frames_read_from_nearest": 30, "mean_activated": 30.0,
             "hard_locations": 40, "runs": [{"frames": 40, "stop": "end of route"}]}
    assert len(memory_warnings({**drive, "predict": "read"})) == 2
    assert memory_warnings({**drive, "predict": "closest"}) == []


def test_advice_only_where_measured_to_help():
    advice = ("the closest location alone localises better on this run: recall@1 0.97 against the read's 0.36 "
              "(ground truth, within 2 frames); protocol.predict = \"read\" -> \"closest\" reads it, and the radius "
              "then no longer reaches the answer")
    assert memory_warnings(with_truth(0.36, 0.97, tolerance=2)) == [CROWDED, advice]
    # The read localises as well or better, or there is no truth to measure by: the warning alone.
    assert memory_warnings(with_truth(0.97, 0.97)) == [CROWDED]
    assert memory_warnings(with_truth(0.97, 0.36)) == [CROWDED]
    assert memory_warnings(with_truth(None, 0.97)) == [CROWDED]
    assert memory_warnings(navigation(0, activated=9.0)) == [CROWDED]
    # No radius warning, no advice even where the closest location does better.
    assert memory_warnings(with_truth(0.36, 0.97) | {"runs": navigation(0)["runs"]}) == []
    # Never a larger (or smaller) radius, measured or not.
    for metrics in (with_truth(0.36, 0.97), navigation(60, activated=9.0)):
        assert not any("larger" in w or "too small" in w or "too large" in w for w in memory_warnings(metrics))


def replay(**run: object) -> dict:
    """Navigation metrics of one test run of `frames` reads of a 100-frame route (defaults: all well)."""
    fields = {"run": "t1", "frames": 100, "errors": 0, "mean_activated": 1.0, "hard_locations": 100, "radius": 1.0,
              "predicted_mode": 0, "predicted_share_of_mode": 0.01, "distinct_predicted": 100, "unlearnt_predictions": 0,
              "predicted_range": [0, 99]} | run
    return {"domain": "navigation", "radius": 1.0, "items_learnt": 100, "frames_read_from_nearest": 0, "runs": [fields]}


def test_a_nearly_constant_index_is_flagged_at_its_thresholds():
    assert memory_warnings(replay()) == []
    # One index on half the frames: flagged; on 49 of 100: not.
    assert memory_warnings(replay(predicted_share_of_mode=0.49, predicted_mode=7, distinct_predicted=40)) == []
    assert memory_warnings(replay(predicted_share_of_mode=0.5, predicted_mode=7, distinct_predicted=40, errors=3)) == [
        "the predicted index is nearly constant on 1 of 1 run(s): index 7 on 50 of 100 frames (50 %) of run t1, "
        "40 distinct index(es) in all; its 3 step back(s) say nothing of its accuracy"]
    # A tenth as many distinct indices as min(frames, learnt) = 100: flagged; 11: not.
    assert memory_warnings(replay(predicted_share_of_mode=0.2, distinct_predicted=11)) == []
    assert len(memory_warnings(replay(predicted_share_of_mode=0.2, distinct_predicted=10))) == 1
    # The corridor of the issue: index 0 on all 111 frames, 0 step backs.
    assert memory_warnings(replay(frames=111, predicted_share_of_mode=1.0, distinct_predicted=1, predicted_range=[0, 0]))[0].startswith(
        "the predicted index is nearly constant on 1 of 1 run(s): index 0 on 111 of 111 frames (100 %) of run t1, 1 distinct")
    # Too short a run, or too short a route, to tell.
    assert memory_warnings(replay(frames=9, predicted_share_of_mode=1.0, distinct_predicted=1)) == []
    assert memory_warnings(replay(predicted_share_of_mode=1.0, distinct_predicted=1) | {"items_learnt": 2}) == []
    # A result written before these were recorded: nothing said.
    old = replay()
    for key in ("predicted_mode", "predicted_share_of_mode", "distinct_predicted", "unlearnt_predictions", "predicted_range"):
        del old["runs"][0][key]
    assert memory_warnings(old) == []


def test_an_unlearnt_index_is_flagged():
    # The outdoor route of the issue: a blended bitwise read decodes 503 from 500 learnt frames.
    metrics = replay(unlearnt_predictions=3, predicted_range=[0, 503]) | {"items_learnt": 500}
    assert memory_warnings(metrics) == [
        "3 of 100 reads (3 %) decoded an index the learning run does not have (it has 500 frames, 0 to 499; "
        "run t1 read 503): such a read names no learnt frame"]
    # The stats a run records: 500 is the first index a 500-frame route does not have, -1 another.
    stats = predicted_index_stats(np.array([0, 1, 499, 500, 503, -1, 1]), 500)
    assert stats == {"predicted_mode": 1, "predicted_share_of_mode": 2 / 7, "distinct_predicted": 6,
                     "unlearnt_predictions": 3, "predicted_range": [-1, 503]}


def test_drives_record_their_predicted_indices():
    # A scripted drive of 12 grabs that reads index 2 on 11 of them and then 9 (the route has 5 views).
    route = LearntRoute(np.column_stack([np.arange(5) * 0.05 + 0.4, np.full(5, 0.4), np.zeros(5)]), np.full(5, ord("F"), np.uint8))
    trace = Trace(poses=[route.poses[0]] * 12, predicted=[2] * 11 + [9], from_nearest=[False] * 12, activated=[1] * 12,
                  distances=[np.zeros(3)] * 12, actions=[ord("T")] * 11 + [ord("S")], final_pose=route.poses[0],
                  stop="lost", radius=1.0)
    run = {"drive": "route-0", **drive_metrics(trace, route, 0.1)}
    assert (run["predicted_mode"], run["distinct_predicted"], run["unlearnt_predictions"]) == (2, 2, 1)
    metrics = {"domain": "navigation-drive", "radius": 1.0, "frames_read_from_nearest": 0, "mean_activated": 1.0,
               "hard_locations": 5, "items_learnt": 5, "predict": "read", "runs": [run]}
    found = memory_warnings(metrics)
    assert found[0].startswith("the predicted index is nearly constant on 1 of 1 run(s): index 2 on 11 of 12 frames (92 %) of run route-0")
    assert found[1] == ("1 of 12 reads (8 %) decoded an index the learning run does not have (it has 5 frames, 0 to 4; "
                        "run route-0 read 9): such a read names no learnt frame")
    assert found[2].startswith("1 of 1 drive(s) stopped before")


def test_autonomous_runs_record_their_read_out():
    # Table IV's autonomous rows: a read-out of the closest location says nothing about the radius,
    # though every grab fell back to the nearest location.
    route = LearntRoute(np.zeros((5, 3)), np.full(5, ord("F"), np.uint8))
    drives = [{"errors": 0, "frames": 5, "turns": 0, "radius": 3.0, "frames_read_from_nearest": 5, "reached_goal": True,
               "drive": "route-0", "mean_activated": 0.0, "predicted_share_of_mode": 0.2, "distinct_predicted": 5,
               "unlearnt_predictions": 0}]
    traces = [SimpleNamespace(distances=[np.ones(3)] * 5)]
    for source, predict, warned in (("closest", "closest", 0), ("data", "read", 1)):
        made = SimpleNamespace(traces=traces, drives=drives, reader=SimpleNamespace(source=source, memory=None),
                               codec=SimpleNamespace(address_selection=np.arange(4), storage_kind="bits", width=8),
                               route=route, learn_label="learn")
        metrics, _ = autonomous_metrics(made, queries=3, dynamic=True)
        assert metrics["predict"] == predict
        assert len([w for w in memory_warnings(metrics) if "fell back" in w]) == warned


TRUTH_RECIPE = """
name = "advice"
[dataset]
path = "{nav}"
learn = "learn"
test = ["t1", "t2"]
[layout]
preset = "navigation"
image_size = [20, 16]
[encoding]
name = "nbc"
[memory]
copies = 1
seed = 1
[protocol]
name = "navigation-replay"
queries = 6
[truth]
source = "alignment"
[sweep]
"memory.radius" = {radii}
"protocol.predict" = ["read", "closest"]
"""


def _run_truth(tmp_path: Path, frames: int, radii: str) -> tuple[dict[tuple[float, str], dict], str]:
    """Run TRUTH_RECIPE on the in-test route of `frames` views (test frame i shows learnt frame i);
    the metrics by (radius, predict), and the run's output."""
    nav = saved(navigation_dataset(frames=frames, seed=3), tmp_path / "nav")
    recipe = tmp_path / "advice.toml"
    recipe.write_text(TRUTH_RECIPE.format(nav=nav, radii=radii))
    run = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert run.exit_code == 0, run.output
    results = load_results([tmp_path / "r" / "advice"])
    return {(r.record["case"]["memory"]["radius"], r.metrics["predict"]): r.metrics for r in results}, run.output


def test_following_the_advice_removes_the_warning_and_keeps_the_recall(tmp_path):
    # 14 views: radius 1400 activates every location, so every read blends the whole route into one
    # index; radius 0 activates none, every read falls back to the nearest location.
    by_case, output = _run_truth(tmp_path, 14, "[0, 1400]")
    crowded, followed = by_case[1400, "read"], by_case[1400, "closest"]
    warned = memory_warnings(crowded)
    assert any("more than half" in w for w in warned) and any("nearly constant" in w for w in warned)
    read, closest = (crowded["localisation"]["methods"][m]["recall@1"] for m in ("sdm", "sdm-closest"))
    assert closest > read
    assert (f"the closest location alone localises better on this run: recall@1 {closest:.2f} against the read's {read:.2f} "
            "(ground truth, within 0 frames); protocol.predict = \"read\" -> \"closest\"") in " ".join(warned)
    # Rerun with the advice: no warning at all, and the recall it promised, measured on the rerun.
    assert memory_warnings(followed) == []
    assert followed["localisation"]["methods"]["sdm"]["recall@1"] == pytest.approx(closest)
    assert followed["localisation"]["methods"]["sdm"]["recall@1"] >= read
    assert followed["runs"][0]["mean_activated"] / followed["runs"][0]["hard_locations"] > 0.5  # the radius did not change
    # Radius 0: every read fell back and equals the closest location: warned, but nothing to advise.
    small = memory_warnings(by_case[0, "read"])
    assert len(small) == 1 and "fell back" in small[0]
    assert memory_warnings(by_case[0, "closest"]) == []
    # The run's summary: recall@1 beside the step backs, and the warnings of the read cases only.
    assert "recall@1" in output.splitlines()[1]
    lines = [line for line in output.splitlines() if line.startswith("warning:")]
    assert lines and all("predict=read" in line.split(": ")[1] for line in lines), lines


def test_a_real_blended_read_decodes_an_unlearnt_index(tmp_path):
    # 20 views (0 to 19): radius 1100 blends a few neighbouring views bit by bit (ties by the
    # memory's tie bits), and a blend can name a view the route does not have (27 here).
    by_case, _ = _run_truth(tmp_path, 20, "[1100]")
    metrics = by_case[1100, "read"]
    unlearnt = sum(r["unlearnt_predictions"] for r in metrics["runs"])
    assert unlearnt > 0 and max(r["predicted_range"][1] for r in metrics["runs"]) >= 20
    assert any(w.startswith(f"{unlearnt} of 40 reads") and "decoded an index the learning run does not have (it has 20 frames, 0 to 19"
               in w for w in memory_warnings(metrics))
    # The closest location holds a learnt view: it never decodes one the route does not have.
    assert all(r["unlearnt_predictions"] == 0 for r in by_case[1100, "closest"]["runs"])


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


def test_a_closed_loop_read_from_the_closest_location_gets_no_radius_warning(tmp_path, data_dir):
    # Radius 0: every closed-loop read of the arm falls back to the nearest location. Read "read",
    # that is warned; read "closest", the read-out never uses the radius, and the metrics say so.
    text = variants_text(
        "arm",
        arm_variant("summed", None, "radius = 0", CLOSED_LOOP),
        arm_variant("closest", None, "radius = 0", f'{CLOSED_LOOP}, predict = "closest"'),
        shared='[encoding]\nname = "nbc"',
    )
    recipe = write_recipe(tmp_path, data_dir, text, "arm.toml")
    run = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1"])
    assert run.exit_code == 0, run.output
    by_case = {r.name: r.metrics for r in load_results([tmp_path / "r" / "arm"])}
    assert by_case["summed"]["predict"] == "read" and by_case["closest"]["predict"] == "closest"
    assert by_case["closest"]["frames_read_from_nearest"] > 0
    assert any("fell back to the nearest location" in w for w in memory_warnings(by_case["summed"]))
    assert not any("fell back" in w for w in memory_warnings(by_case["closest"]))


def test_a_closed_loop_that_stops_says_where_and_why():
    from sdmtool.experiments.manipulation import stop_reason

    assert stop_reason([0, 1, 2, 9], [False] * 4, True) == "end of trajectory"
    stuck = [0, 1, 2, 3] + [4] * 30
    assert stop_reason(stuck, [False] * 34, False) == "stuck at index 4 (the same item recalled again from step 4 on)"
    cycle = [0, 1] + [5, 6, 7] * 12
    assert stop_reason(cycle, [False] * 38, False) == "a cycle of 3 reads over indices 5, 6, 7"
    moving = list(range(40))
    assert stop_reason(moving, [False] * 40, False) == "still moving at index 39 when the steps ran out"
    nearest = stop_reason(stuck, [False] * 29 + [True] * 5, False)
    assert nearest.endswith("; 5 of its last 20 reads found no location holding data within the radius")
    # The warning names each loop's reason, the first three spelt out.
    runs = [{"run": f"r{k}", "steps": 40, "finished": False, "stop": f"why {k}"} for k in range(5)]
    [warning] = memory_warnings({"domain": "manipulation", "radius": 5.0, "frames_read_from_nearest": 0, "runs": runs})
    assert "(r0: why 0; r1: why 1; r2: why 2; and 2 more)" in warning
    starts = {"domain": "manipulation", "radius": 5.0, "frames_read_from_nearest": 0, "runs": [], "starts": 2,
              "starts_stalled": ["near#1"], "convergence": [{"start": "near#0", "stop": "end of trajectory"},
                                                            {"start": "near#1", "stop": "a cycle of 2 reads over indices 3, 4"}]}
    assert memory_warnings(starts) == ["1 of 2 start position(s) did not reach the end of the trajectory "
                                       "(near#1: a cycle of 2 reads over indices 3, 4)"]


def test_a_real_stalled_loop_records_its_reason(tmp_path, data_dir):
    # One location of counters: every read recalls the same blend, so the loop is stuck.
    recipe = write_recipe(tmp_path, data_dir, BAD, "bad.toml")
    run = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "1", "--case", "stall"])
    assert run.exit_code == 0, run.output
    [stall] = [r for r in load_results([tmp_path / "r" / "bad"]) if r.name == "stall"]
    [loop] = stall.metrics["runs"]
    assert not loop["finished"] and loop["stop"].startswith("stuck at index ")
    assert f"(noisy: {loop['stop']})" in run.output


def localised(read: float | None, sad: float, code: float | None = None, n: int = 2_307) -> dict:
    """Replay metrics with ground truth: the read's, SAD's and (optionally) code-nn's recall@1 on n frames."""
    methods = {"sad": {"recall@1": sad, "n_with_truth": n}}
    if read is not None:
        methods["sdm"] = {"recall@1": read, "n_with_truth": n}
    if code is not None:
        methods["code-nn"] = {"recall@1": code, "n_with_truth": n}
    return replay() | {"predict": "closest", "localisation": {"methods": methods, "tolerance_frames": 0}}


def test_a_read_worse_than_nearest_neighbour_on_the_raw_frames_is_flagged():
    # Measured (issue 36, not a test: too long): a 3,000-view hall replayed at 16 x 12 pixels, bitwise
    # mode, 2,307 test frames: the read 0.006, its code's own nearest neighbour 0.008, SAD 0.044.
    found = memory_warnings(localised(0.006, 0.044, code=0.008))
    assert found == ["the memory's read localises worse than nearest neighbour on the raw frames (SAD): recall@1 0.006 "
                     "against SAD's 0.044 (ground truth, 2307 frames, the 95 % intervals apart); the code's own nearest "
                     "neighbour (code-nn, no memory) reaches 0.008: the encoding loses what the frames hold, not the memory"]
    # The code holds it, the memory does not: said without blaming the encoding.
    assert memory_warnings(localised(0.006, 0.044, code=0.050)) == [found[0].split("; the code")[0]]
    # Within chance of SAD (the 40 x 30 figures of the same route: 0.049 against 0.060), better, few frames, no truth: nothing.
    assert memory_warnings(localised(0.049, 0.060)) == []
    assert memory_warnings(localised(0.20, 0.19)) == []
    assert memory_warnings(localised(0.0, 0.10, n=20)) == []
    assert memory_warnings(localised(None, 0.5)) == [] == memory_warnings(replay())
