"""The drive report: a short main table (success with its interval, steps, off path, step backs,
how the drives stopped, in words that say what happened), the details apart, the memory warnings as
notes, and each start set with its own marker in the trajectory plot."""

from __future__ import annotations

from pathlib import Path

from sdmtool.report.drive import (
    STOPPED,
    drive_detail_table,
    drive_table,
    start_marker,
    write_drive_report,
)
from sdmtool.results.files import CaseResult


def drive_case(stops: list[str]) -> CaseResult:
    runs = [{"drive": f"route-{k}", "start_set": "route" if k < 2 else "far", "stop": stop, "reached_goal": stop == "end of route",
             "frames": 10, "lateral_m": 0.0, "along_m": 0.0, "heading_deg": 0.0, "steps": 9, "route_steps": 9, "turns": 1,
             "final_distance_to_goal_cm": 2.0, "mean_path_distance_cm": 1.0, "max_path_distance_cm": 3.0, "errors": 0,
             "frames_read_from_nearest": 0, "mean_activated": 2.0, "radius": 5.0} for k, stop in enumerate(stops)]
    reached = sum(r["reached_goal"] for r in runs)
    metrics = {
        "domain": "navigation-drive", "drives": len(runs), "reached_goal": reached, "success_rate": reached / len(runs),
        "success_ci95": [0.3, 0.9], "steps_vs_route": 1.0, "mean_path_distance_cm": 1.0, "max_path_distance_cm": 3.0,
        "final_distance_to_goal_cm": 2.0, "errors": 0.25, "turns": 1.0, "frames_read_from_nearest": 0, "mean_activated": 2.0,
        "collisions": 0, "stops": {s: stops.count(s) for s in STOPPED}, "radius": 5.0,
        "predict": "read", "route_views": 10, "hard_locations": 40,
        "start_sets": [{"name": "route", "drives": 2, "reached_goal": 2, "lateral_m": 0, "along_m": 0, "heading_deg": 0},
                       {"name": "far", "drives": 2, "reached_goal": reached - 2, "lateral_m": 0.05, "along_m": 0, "heading_deg": 0}],
        "runs": runs,
    }
    protocol = {"motion": "pose-change", "label_step_m": 0.046, "label_turn_deg": 5.28, "step_noise": 0.02, "turn_noise_deg": 0.3}
    record = {"status": "ok", "case": {"recipe": "drive", "name": "nbc", "encoding": {"name": "nbc"}, "memory": {"copies": 1},
                                       "protocol": protocol},
              "metrics": metrics}
    return CaseResult(record, Path("nbc.json"))


def test_the_main_table_is_short_and_says_how_the_drives_stopped():
    table = drive_table([drive_case(["end of route", "end of route", "end of route", "lost"])])
    assert list(table.columns) == ["recipe", "mode", "copies", "predict", "loop", "drives", "reached_goal", "success_pct",
                                   "ci95_pct", "steps_vs_route", "mean_path_distance_cm", "grabs_per_drive",
                                   "step_backs_per_drive", "stopped"]
    row = table.iloc[0]
    assert row["reached_goal"] == 3 and row["success_pct"] == 75.0 and row["ci95_pct"] == "30.0-90.0"
    assert row["loop"] == "pose change; noise 2 % of a move, 0.30 deg of heading" and row["grabs_per_drive"] == 10
    assert row["stopped"] == "index at last view 3, lost (index off the route) 1"
    detail = drive_detail_table([drive_case(["end of route"] * 3 + ["collision"])]).iloc[0]
    assert detail["goal_route"] == "2 of 2" and detail["goal_far"] == "1 of 2" and "stopped" not in detail


def test_the_report_files_and_their_notes(tmp_path):
    written = write_drive_report([drive_case(["end of route", "end of route", "max steps", "lost"])], tmp_path, ["md", "csv"], plots=False)
    assert sorted(p.name for p in written) == sorted(f"{s}.{f}" for s in ("drive", "drive_detail", "drive_runs") for f in ("md", "csv"))
    text = (tmp_path / "drive.md").read_text()
    assert ("| Mode | Copies | Index from | Motion and actuator noise | Drives | Reached the goal | Success % | "
            "95 % interval (Wilson) |") in text
    assert "| bitwise | 1 | read | pose change; noise 2 % of a move, 0.30 deg of heading | 4 | 2 | 50 | 30.0-90.0 |" in text
    assert ("- nbc (bitwise, 1 cop., read): 2 of 4 drive(s) stopped before the predicted index reached the route's last view "
            "(1 by max steps, 1 by lost)") in text
    assert "Goal from far" in (tmp_path / "drive_detail.md").read_text()
    assert "out of steps" in (tmp_path / "drive_runs.csv").read_text()


def test_each_start_set_has_its_own_marker():
    sets = ["route", "small", "large"]
    assert len({start_marker(sets, n) for n in sets}) == 3
    assert start_marker(sets, "small") == start_marker(["route", "small"], "small")


def test_the_trajectory_plot_marks_each_start_by_its_set():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sdmtool.report.drive import plot_trajectories

    case = drive_case(["end of route", "end of route", "lost", "lost"])
    arrays = {"world/size": np.array([2.0, 1.0]), "world/boxes": np.zeros((0, 4, 2)), "world/cylinders": np.zeros((0, 3)),
              "learnt/pose": np.array([[0.1, 0.1, 0.0], [1.0, 0.5, 0.0]])}
    for k, d in enumerate(case.metrics["runs"]):
        arrays[f"drive/{d['drive']}/pose"] = np.array([[0.1 + 0.01 * k, 0.1, 0.0], [0.5, 0.3, 0.0]])
        arrays[f"drive/{d['drive']}/final_pose"] = np.array([0.9, 0.5, 0.0])
    fig, ax = plt.subplots()
    plot_trajectories(ax, arrays, case.metrics["runs"], "t", ["route", "far"])
    starts = [(round(float(line.get_xdata()[0]), 6), line.get_marker()) for line in ax.lines if line.get_markerfacecolor() == "none"]
    plt.close(fig)
    assert starts == [(0.1, "o"), (0.11, "o"), (0.12, "^"), (0.13, "^")]
