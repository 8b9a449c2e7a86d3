"""The closed-loop drive's report: how often each memory brings the robot to the goal, and how.

`drive.{md,csv,tex}`: one row per case (mode and copies): drives, goals reached with the 95 %
Wilson interval, steps against the route's, distance from the learnt path, step backs, turns,
reads from the nearest location, collisions and how the drives stopped. `drive_runs.{md,csv}`:
every drive. Figures: `drive_trajectories` (a top view of the arena per mode and copies: the
learnt route and every driven trajectory, green where it reached the goal, red where not) and
`drive_predicted_index` (the predicted index against the frame, coloured the same way).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sdmtool.recipe import PAPER_MODE
from sdmtool.report.tables import _markdown, _num, _render_plain
from sdmtool.results import CaseResult, atomic_write_bytes

DOMAIN = "navigation-drive"
_MODE_ORDER = ("bitwise", "sum-code", "arithmetic")
_REACHED, _MISSED = "tab:green", "tab:red"


def drive_results(results: list[CaseResult]) -> list[CaseResult]:
    """The successful drive cases, in mode then copies order."""
    found = [r for r in results if not r.failed and r.metrics.get("domain") == DOMAIN]
    return sorted(found, key=lambda r: (r.record["case"]["recipe"], r.metrics["predict"] != "read", _copies(r),
                                        _mode_rank(_mode(r)), r.name))


def _mode(result: CaseResult) -> str:
    name = result.record["case"]["encoding"]["name"]
    return PAPER_MODE.get(name, name)


def _copies(result: CaseResult) -> int:
    return int(result.record["case"]["memory"]["copies"])


def _row(result: CaseResult) -> tuple[str, int, str, str]:
    m = result.metrics
    return m["predict"], _copies(result), m["motion_source"], result.record["case"]["recipe"]


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 1)


def _mode_rank(mode: str) -> int:
    return _MODE_ORDER.index(mode) if mode in _MODE_ORDER else len(_MODE_ORDER)


def drive_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per drive case."""
    rows = []
    for r in drive_results(results):
        m = r.metrics
        low, high = m["success_ci95"]
        rows.append({
            "recipe": r.record["case"]["recipe"],
            "mode": _mode(r),
            "copies": _copies(r),
            "predict": m["predict"],
            "motion": m["motion_source"],
            "drives": m["drives"],
            "reached_goal": m["reached_goal"],
            "success_pct": round(100 * m["success_rate"], 1),
            "ci95_pct": f"{100 * low:.1f}-{100 * high:.1f}",
            **{f"goal_{s['name']}": f"{s['reached_goal']} of {s['drives']}" for s in m["start_sets"]},
            "steps_vs_route": round(m["steps_vs_route"], 3),
            "mean_path_distance_cm": round(m["mean_path_distance_cm"], 2),
            "max_path_distance_cm": round(m["max_path_distance_cm"], 2),
            "final_distance_to_goal_cm": round(m["final_distance_to_goal_cm"], 2),
            "step_backs_per_drive": round(m["errors"], 2),
            "turns_per_drive": round(m["turns"], 2),
            "reads_from_nearest": m["frames_read_from_nearest"],
            "mean_activated": _rounded(m.get("mean_activated")),  # absent from results of before it was kept
            "collisions": m["collisions"],
            "stopped": ", ".join(f"{reason} {count}" for reason, count in m["stops"].items() if count),
            "radius": round(m["radius"], 1),
        })
    return pd.DataFrame(rows)


def drive_runs_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per drive of every case."""
    rows = []
    for r in drive_results(results):
        for d in r.metrics["runs"]:
            rows.append({
                "mode": _mode(r), "copies": _copies(r), "drive": d["drive"],
                "lateral_cm": round(100 * d["lateral_m"], 2), "along_cm": round(100 * d["along_m"], 2),
                "heading_deg": round(d["heading_deg"], 2), "reached_goal": d["reached_goal"], "stop": d["stop"],
                "steps": d["steps"], "route_steps": d["route_steps"], "turns": d["turns"],
                "final_distance_to_goal_cm": round(d["final_distance_to_goal_cm"], 2),
                "mean_path_distance_cm": round(d["mean_path_distance_cm"], 2),
                "max_path_distance_cm": round(d["max_path_distance_cm"], 2),
                "step_backs": d["errors"], "reads_from_nearest": d["frames_read_from_nearest"],
                "mean_activated": _rounded(d.get("mean_activated")),
                "frames": d["frames"], "radius": round(d["radius"], 1),
            })
    return pd.DataFrame(rows)


_SUMMARY_HEADERS = {
    "mode": "Mode", "copies": "Copies", "predict": "Index from", "motion": "Motion", "drives": "Drives", "reached_goal": "Reached goal",
    "success_pct": "Success %", "ci95_pct": "95 % CI (Wilson)", "steps_vs_route": "Steps / route",
    "mean_path_distance_cm": "Mean off path (cm)", "max_path_distance_cm": "Max off path (cm)",
    "final_distance_to_goal_cm": "End to goal (cm)", "step_backs_per_drive": "Step backs / drive",
    "turns_per_drive": "Turns / drive", "reads_from_nearest": "Reads from nearest", "mean_activated": "Activated (mean)", "collisions": "Collisions",
    "stopped": "Stopped by", "radius": "Radius (mean)",
}


def start_sets_text(metrics: dict) -> str:
    """E.g. 'route (the route's own start; 2 drives), small (up to 2 cm sideways, 2 cm along, 3 deg; 4 drives)'."""
    parts = []
    for size in metrics["start_sets"]:
        offsets = [f"{_num(100 * size['lateral_m'])} cm sideways" if size["lateral_m"] else "",
                   f"{_num(100 * size['along_m'])} cm along" if size["along_m"] else "",
                   f"{_num(size['heading_deg'])} deg" if size["heading_deg"] else ""]
        shown = ", ".join(o for o in offsets if o)
        where = f"up to {shown}" if shown else "the route's own start"
        parts.append(f"{size['name']} ({where}; {size['drives']} drive{'s' if size['drives'] > 1 else ''})")
    return ", ".join(parts)


def _render_summary(parts: tuple[pd.DataFrame, dict[str, str]], fmt: str) -> str:
    frame, sets = parts
    if fmt != "md":
        return _render_plain(frame, fmt)
    lines = ["# Closed-loop drive: does the memory bring the robot to the goal?", ""]
    for recipe, group in frame.groupby("recipe", sort=True):
        group = group.dropna(axis=1, how="all")  # another recipe's start sets
        by_set = [c for c in group.columns if c.startswith("goal_")]
        columns = [c for c in _SUMMARY_HEADERS if c in group.columns]
        columns = columns[:columns.index("ci95_pct") + 1] + by_set + columns[columns.index("ci95_pct") + 1:]
        headers = [_SUMMARY_HEADERS.get(c, f"Goal from {c.removeprefix('goal_')}") for c in columns]
        body = [[_num(v) if not isinstance(v, str) else v for v in row] for row in group[columns].itertuples(index=False)]
        lines += [f"## {recipe}", "", f"Start sets: {sets[recipe]}.", "", _markdown(headers, body)]
    lines += ["Success: the loop stopped at the route's last view within the goal radius of it. The interval is "
              "the Wilson score interval over the case's drives. Distances off path: from each pose a view was "
              "grabbed at (and the final one) to the learnt route's polyline, averaged per drive, then over "
              "the drives. Step backs: the predicted index falling back (the paper's prediction error). Activated: the "
              "locations within the reading radius per read (reads from nearest: none held data). The loop, its "
              "noise and stopping rules: docs/simulation.md, \"The closed-loop drive\".", ""]
    return "\n".join(lines)


def write_drive_report(results: list[CaseResult], out_dir: Path, formats: list[str], *, plots: bool) -> list[Path]:
    """The drive tables in each format and, with `plots`, the two figures; returns the files written."""
    summary, runs = drive_table(results), drive_runs_table(results)
    sets = {r.record["case"]["recipe"]: start_sets_text(r.metrics) for r in drive_results(results)}
    written = []
    for fmt in formats:
        for stem, frame, render in (("drive", (summary, sets), _render_summary), ("drive_runs", runs, _render_plain)):
            path = out_dir / f"{stem}.{fmt}"
            atomic_write_bytes(path, render(frame, fmt).encode())
            written.append(path)
    if plots:
        written += write_drive_figures(drive_results(results), out_dir)
    return written


def plot_trajectories(ax, arrays: dict[str, np.ndarray], runs: list[dict], title: str) -> None:
    """Top view: the arena, its objects, the learnt route and each drive's path (final pose included)."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    width, height = arrays["world/size"]
    ax.add_patch(Rectangle((0, 0), width, height, fill=False, lw=1.2, color="black"))
    for corners in arrays["world/boxes"]:
        ax.add_patch(Polygon(corners, closed=True, color="0.55"))
    for x, y, radius in arrays["world/cylinders"]:
        ax.add_patch(Circle((x, y), radius, color="0.55"))
    learnt = arrays["learnt/pose"]
    ax.plot(learnt[:, 0], learnt[:, 1], color="black", lw=2.5, alpha=0.35, label="learnt route")
    for d in runs:
        path = np.vstack([arrays[f"drive/{d['drive']}/pose"][:, :2], arrays[f"drive/{d['drive']}/final_pose"][None, :2]])
        colour = _REACHED if d["reached_goal"] else _MISSED
        ax.plot(path[:, 0], path[:, 1], color=colour, lw=0.8, alpha=0.8)
        ax.plot(path[-1, 0], path[-1, 1], marker="x" if d["stop"] == "collision" else ".", color=colour, ms=5)
    ax.plot(learnt[-1, 0], learnt[-1, 1], marker="*", color="black", ms=10, lw=0, label="goal")
    ax.set(title=title, xlabel="x [m]", ylabel="y [m]", xlim=(0, width), ylim=(0, height), aspect="equal")


def plot_drive_index(ax, arrays: dict[str, np.ndarray], runs: list[dict], route_views: int, title: str) -> None:
    """The predicted index against the frame for each drive, green where it reached the goal."""
    for d in runs:
        predicted = arrays[f"drive/{d['drive']}/predicted_index"]
        shown = np.clip(predicted, -1, route_views)  # an index past the route (lost) is drawn at its edge
        ax.plot(np.arange(len(shown)), shown, lw=0.8, alpha=0.8, color=_REACHED if d["reached_goal"] else _MISSED)
    ax.axhline(route_views - 1, color="grey", lw=0.8, ls="--")
    ax.set(title=title, xlabel="frame", ylabel="predicted index i", ylim=(-2, route_views + 1))


def write_drive_figures(results: list[CaseResult], out_dir: Path) -> list[Path]:
    """Trajectories and predicted index, one panel per mode (columns) and read-out and copies (rows)."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from sdmtool.report.plots import save_figure

    if not results:
        return []
    modes = sorted({_mode(r) for r in results}, key=_mode_rank)
    rows = sorted({_row(r) for r in results}, key=lambda row: (row[0] != "read", row))  # the SDM's read-out first
    written = []
    for stem, size in (("drive_trajectories", (5.2, 4.2)), ("drive_predicted_index", (5.0, 3.4))):
        fig, axes = plt.subplots(len(rows), len(modes), figsize=(size[0] * len(modes), size[1] * len(rows)),
                                 squeeze=False, layout="constrained")
        for ax in axes.flat:
            ax.set_visible(False)
        for r in results:
            ax = axes[rows.index(_row(r))][modes.index(_mode(r))]
            ax.set_visible(True)
            m = r.metrics
            motion = "" if m["motion_source"] == "pose-change" else f", {m['motion_source']}"
            title = f"{_mode(r)}, {_copies(r)} cop., {m['predict']}{motion}: {m['reached_goal']} of {m['drives']} reached"
            if stem == "drive_trajectories":
                plot_trajectories(ax, r.arrays(), m["runs"], title)
            else:
                plot_drive_index(ax, r.arrays(), m["runs"], int(m["route_views"]), title)
        legend = [Line2D([], [], color=_REACHED, label="reached the goal"), Line2D([], [], color=_MISSED, label="did not")]
        if stem == "drive_trajectories":
            legend.append(Line2D([], [], color="black", lw=2.5, alpha=0.35, label="learnt route"))
        fig.legend(handles=legend, loc="outside lower center", ncols=len(legend), fontsize=8)
        written += save_figure(fig, out_dir / stem)
    return written
