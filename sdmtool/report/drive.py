"""The closed-loop drive's report: how often each memory brings the robot to the goal, and how.

`drive.{md,csv,tex}`, the main table: one row per case (mode and copies): drives, goals reached
with the 95 % Wilson interval, steps against the route's, distance from the learnt path, step
backs and how the drives stopped, then the notes (memory warnings). `drive_detail.{md,csv,tex}`:
goals per start set, the furthest off path, where the drives ended, turns, reads from the nearest
location, locations activated, collisions, radius. `drive_runs.{md,csv}`: every drive. Figures:
`drive_trajectories` (a top view of the arena per mode and copies: the learnt route and every
driven trajectory, green where it reached the goal, red where not, its start marked by start set)
and `drive_predicted_index` (the predicted index against the frame, coloured the same way).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sdmtool.atomic import atomic_write_bytes
from sdmtool.paper.reference import PAPER_MODE
from sdmtool.report.tables import _markdown, _num, _render_plain
from sdmtool.results.files import CaseResult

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
    return result.metrics["predict"], _copies(result), loop_text(result.record["case"]["protocol"]), result.record["case"]["recipe"]


def loop_text(protocol: dict) -> str:
    """How the robot executes what it recalls, in words: the motion, the size of a label's step and
    the actuator noise (a recipe that varies them, recipes/step_backs.toml, tells its rows apart by it)."""
    if protocol["motion"] == "label":
        motion = f"label, {_num(100 * protocol['label_step_m'])} cm or {_num(protocol['label_turn_deg'])} deg a step"
    else:
        motion = "pose change"
    return (f"{motion}; noise {_num(100 * protocol['step_noise'])} % of a move, "
            f"{_num(protocol['turn_noise_deg'])} deg of heading")


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 1)


def _mode_rank(mode: str) -> int:
    return _MODE_ORDER.index(mode) if mode in _MODE_ORDER else len(_MODE_ORDER)


# How a loop stopped, in words that say what happened: "end of route" is the predicted index
# reaching the route's last view, which is not the robot arriving (that is "reached the goal").
STOPPED = {"end of route": "index at last view", "lost": "lost (index off the route)", "collision": "collision",
           "max steps": "out of steps"}


def _stopped(stops: dict[str, int]) -> str:
    return ", ".join(f"{STOPPED.get(reason, reason)} {count}" for reason, count in stops.items() if count)


def _key(r: CaseResult) -> dict:
    m = r.metrics
    return {"recipe": r.record["case"]["recipe"], "mode": _mode(r), "copies": _copies(r), "predict": m["predict"],
            "loop": loop_text(r.record["case"]["protocol"]), "drives": m["drives"]}


def drive_table(results: list[CaseResult]) -> pd.DataFrame:
    """The main table, one row per drive case: how often it reached the goal (with the Wilson
    interval), its steps against the route's, how far off the path, step backs, how it stopped."""
    rows = []
    for r in drive_results(results):
        m = r.metrics
        low, high = m["success_ci95"]
        rows.append({
            **_key(r),
            "reached_goal": m["reached_goal"],
            "success_pct": round(100 * m["success_rate"], 1),
            "ci95_pct": f"{100 * low:.1f}-{100 * high:.1f}",
            "steps_vs_route": round(m["steps_vs_route"], 3),
            "mean_path_distance_cm": round(m["mean_path_distance_cm"], 2),
            "grabs_per_drive": round(float(np.mean([d["frames"] for d in m["runs"]])), 1),
            "step_backs_per_drive": round(m["errors"], 2),
            "stopped": _stopped(m["stops"]),
        })
    return pd.DataFrame(rows)


def drive_detail_table(results: list[CaseResult]) -> pd.DataFrame:
    """The rest, one row per drive case: goals per start set, the furthest off path, where the drives
    ended, turns, the memory's reads (from the nearest location, locations activated), collisions."""
    rows = []
    for r in drive_results(results):
        m = r.metrics
        rows.append({
            **_key(r),
            **{f"goal_{s['name']}": f"{s['reached_goal']} of {s['drives']}" for s in m["start_sets"]},
            "max_path_distance_cm": round(m["max_path_distance_cm"], 2),
            "final_distance_to_goal_cm": round(m["final_distance_to_goal_cm"], 2),
            "turns_per_drive": round(m["turns"], 2),
            "reads_from_nearest": m["frames_read_from_nearest"],
            "mean_activated": _rounded(m.get("mean_activated")),  # absent from results of before it was kept
            "collisions": m["collisions"],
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
                "heading_deg": round(d["heading_deg"], 2), "reached_goal": d["reached_goal"], "stopped": STOPPED.get(d["stop"], d["stop"]),
                "steps": d["steps"], "route_steps": d["route_steps"], "turns": d["turns"],
                "final_distance_to_goal_cm": round(d["final_distance_to_goal_cm"], 2),
                "mean_path_distance_cm": round(d["mean_path_distance_cm"], 2),
                "max_path_distance_cm": round(d["max_path_distance_cm"], 2),
                "step_backs": d["errors"], "reads_from_nearest": d["frames_read_from_nearest"],
                "mean_activated": _rounded(d.get("mean_activated")),
                "frames": d["frames"], "radius": round(d["radius"], 1),
            })
    return pd.DataFrame(rows)


_HEADERS = {
    "mode": "Mode", "copies": "Copies", "predict": "Index from", "loop": "Motion and actuator noise", "drives": "Drives",
    "reached_goal": "Reached the goal", "success_pct": "Success %", "ci95_pct": "95 % interval (Wilson)",
    "steps_vs_route": "Steps / route's", "mean_path_distance_cm": "Mean off path (cm)",
    "grabs_per_drive": "Grabs / drive", "step_backs_per_drive": "Step backs / drive", "stopped": "How the drives stopped",
    "max_path_distance_cm": "Max off path (cm)", "final_distance_to_goal_cm": "Ended from goal (cm)",
    "turns_per_drive": "Turns / drive", "reads_from_nearest": "Reads from nearest", "mean_activated": "Activated (mean)",
    "collisions": "Collisions", "radius": "Radius (mean)",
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


def _markdown_rows(group: pd.DataFrame) -> str:
    group = group.drop(columns="recipe").dropna(axis=1, how="all")  # another recipe's start sets
    headers = [_HEADERS.get(c, f"Goal from {c.removeprefix('goal_')}") for c in group.columns]
    return _markdown(headers, [[_num(v) if not isinstance(v, str) else v for v in row] for row in group.itertuples(index=False)])


def _render_summary(parts: tuple[pd.DataFrame, dict[str, str], dict[str, list[str]]], fmt: str) -> str:
    """drive.md: per recipe its start sets, the main table and the notes (memory warnings)."""
    frame, sets, notes = parts
    if fmt != "md":
        return _render_plain(frame.drop(columns="recipe"), fmt)
    lines = ["# Closed-loop drive: does the memory bring the robot to the goal?", ""]
    for recipe, group in frame.groupby("recipe", sort=True):
        lines += [f"## {recipe}", "", f"Start sets: {sets[recipe]}.", "", _markdown_rows(group)]
        if notes.get(recipe):
            lines += ["Notes:", "", *(f"- {line}" for line in notes[recipe]), ""]
    lines += ["Reached the goal: the loop stopped with the predicted index at the route's last view and the robot "
              "within the goal radius of that view's pose (an index at the last view alone is not arriving). The "
              "interval is the Wilson score interval over the case's drives. Steps / route's: steps driven over the "
              "route's. Off path: from each pose a view was grabbed at (and the final one) to the learnt route's "
              "polyline, averaged per drive, then over the drives. Grabs: the views the memory read per drive, each a "
              "prediction (moves, corrective turns and the last one). Step backs: the predicted index falling back (the "
              "paper's prediction error). How the drives stopped: index at last view, lost (the index named no view "
              "of the route), collision, or out of steps (max_steps). The rest per case: drive_detail.md; every "
              "drive: drive_runs.csv. The loop, its noise and stopping rules: docs/simulation.md, \"The closed-loop "
              "drive\".", ""]
    return "\n".join(lines)


def _render_detail(frame: pd.DataFrame, fmt: str) -> str:
    if fmt != "md":
        return _render_plain(frame.drop(columns="recipe"), fmt)
    lines = ["# Closed-loop drive: the details", ""]
    for recipe, group in frame.groupby("recipe", sort=True):
        lines += [f"## {recipe}", "", _markdown_rows(group)]
    lines += ["Goal from a set: the drives from that start set that reached the goal. Ended from goal: the final "
              "pose's distance to the goal. Activated: the locations within the reading radius per read (reads from "
              "nearest: none held data, the nearest location was read).", ""]
    return "\n".join(lines)


def write_drive_report(results: list[CaseResult], out_dir: Path, formats: list[str], *, plots: bool) -> list[Path]:
    """The drive tables in each format and, with `plots`, the two figures; returns the files written."""
    from sdmtool.results.memory_warnings import case_notes

    found = drive_results(results)
    sets = {r.record["case"]["recipe"]: start_sets_text(r.metrics) for r in found}
    notes: dict[str, list[str]] = {}
    for r in found:
        notes.setdefault(r.record["case"]["recipe"], []).extend(
            f"{r.name} ({_mode(r)}, {_copies(r)} cop., {r.metrics['predict']}): {line}" for line in case_notes(r.metrics))
    tables = (("drive", (drive_table(results), sets, notes), _render_summary),
              ("drive_detail", drive_detail_table(results), _render_detail),
              ("drive_runs", drive_runs_table(results), _render_plain))
    written = []
    for fmt in formats:
        for stem, frame, render in tables:
            path = out_dir / f"{stem}.{fmt}"
            atomic_write_bytes(path, render(frame, fmt).encode())
            written.append(path)
    if plots:
        written += write_drive_figures(found, out_dir)
    return written


_START_MARKERS = ("o", "^", "s", "D", "v", "P", "X", "h")


def start_marker(start_sets: list[str], name: str) -> str:
    """The marker of a start set's starts in the trajectory plot, by the set's place in the recipe."""
    return _START_MARKERS[start_sets.index(name) % len(_START_MARKERS)] if name in start_sets else "o"


def plot_trajectories(ax, arrays: dict[str, np.ndarray], runs: list[dict], title: str, start_sets: list[str] | None = None) -> None:
    """Top view: the arena, its objects, the learnt route and each drive's path (final pose included),
    its start marked with its start set's marker (hollow, in the drive's colour)."""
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
        ax.plot(path[0, 0], path[0, 1], marker=start_marker(start_sets or [], d.get("start_set", "")), color=colour,
                ms=6, mfc="none", lw=0)
    ax.plot(learnt[-1, 0], learnt[-1, 1], marker="*", color="black", ms=10, lw=0, label="goal")
    ax.set_title(title, fontsize=9)
    ax.set(xlabel="x [m]", ylabel="y [m]", xlim=(0, width), ylim=(0, height), aspect="equal")


def plot_drive_index(ax, arrays: dict[str, np.ndarray], runs: list[dict], route_views: int, title: str) -> None:
    """The predicted index against the frame for each drive, green where it reached the goal."""
    for d in runs:
        predicted = arrays[f"drive/{d['drive']}/predicted_index"]
        shown = np.clip(predicted, -1, route_views)  # an index past the route (lost) is drawn at its edge
        ax.plot(np.arange(len(shown)), shown, lw=0.8, alpha=0.8, color=_REACHED if d["reached_goal"] else _MISSED)
    ax.axhline(route_views - 1, color="grey", lw=0.8, ls="--")
    ax.set_title(title, fontsize=9)
    ax.set(xlabel="frame", ylabel="predicted index i", ylim=(-2, route_views + 1))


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
            loop = loop_text(r.record["case"]["protocol"]).replace("; ", ";\n")
            title = f"{_mode(r)}, {_copies(r)} cop., {m['predict']}: {m['reached_goal']} of {m['drives']} reached\n{loop}"
            if stem == "drive_trajectories":
                plot_trajectories(ax, r.arrays(), m["runs"], title, [st["name"] for st in m["start_sets"]])
            else:
                plot_drive_index(ax, r.arrays(), m["runs"], int(m["route_views"]), title)
        legend = [Line2D([], [], color=_REACHED, label="reached the goal"), Line2D([], [], color=_MISSED, label="did not")]
        if stem == "drive_trajectories":
            legend.append(Line2D([], [], color="black", lw=2.5, alpha=0.35, label="learnt route"))
            names = list(dict.fromkeys(st["name"] for r in results for st in r.metrics["start_sets"]))
            legend += [Line2D([], [], color="black", marker=start_marker(names, n), mfc="none", lw=0, label=f"start: {n}") for n in names]
        fig.legend(handles=legend, loc="outside lower center", ncols=len(legend), fontsize=8)
        written += save_figure(fig, out_dir / stem)
    return written
