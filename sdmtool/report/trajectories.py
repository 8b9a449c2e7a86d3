"""The manipulation closed loop beside the movement baselines (issue 37, docs/trajectories.md):
one table with, per arm and start kind, the SDM's loops (per mode and copies) and DMP, ProMP and
GMR from the same starts, scored against the learnt trajectory in joint degrees; and a trajectory
overlay per arm (the learnt trajectory, the SDM's loops and the baselines, two joints).

A baseline depends on the demonstration and the starts alone, not on the memory: the same in every
case of an arm, so it is listed once per arm and start kind.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sdmtool.paper.reference import PAPER_MODE
from sdmtool.report.table_files import markdown_table, write_table_files
from sdmtool.results.files import CaseResult

METHOD_NAMES = {"dmp": "DMP", "promp": "ProMP", "gmr": "GMR"}
ALL_STARTS = "all starts"


def with_trajectories(results: list[CaseResult]) -> list[CaseResult]:
    return [r for r in results if not r.failed and r.metrics.get("trajectory_baselines")]


def arm_of(r: CaseResult) -> str:
    """The arm a case ran on: its dataset folder's name (cases of one arm share the baselines)."""
    return Path(r.record["case"]["dataset"]["path"]).name


def _sdm_label(r: CaseResult) -> str:
    case = r.record["case"]
    encoding = case["encoding"]["name"]
    copies = int(case["memory"]["copies"])
    read = ", closest location" if case["protocol"].get("predict") == "closest" else ""
    return f"SDM ({PAPER_MODE.get(encoding, encoding)}, {copies} cop{'y' if copies == 1 else 'ies'}{read})"


def _label(method: str, r: CaseResult) -> str:
    return _sdm_label(r) if method == "sdm" else METHOD_NAMES.get(method, method)


def trajectory_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per (arm, start kind, method): starts that reach the end, the mean DTW per learnt
    step, the mean discrete Fréchet distance and the mean and largest final error."""
    rows, seen = [], set()
    for r in with_trajectories(results):
        tb = r.metrics["trajectory_baselines"]
        steps = int(tb["learnt_steps"])
        for method, m in tb["methods"].items():
            label = _label(method, r)
            for kind, s in [*m["by_run"].items(), (ALL_STARTS, m["pooled"])]:
                key = (arm_of(r), kind, label)
                if key in seen:
                    continue
                seen.add(key)
                rows.append({
                    "_order": (list(m["by_run"]).index(kind) if kind in m["by_run"] else len(m["by_run"]),
                               -1 if method == "sdm" else tb["baselines"].index(method), len(rows)),
                    "arm": arm_of(r), "starts": kind, "method": label,
                    "reaches end": f"{s['reached']}/{s['starts']}",
                    "DTW / learnt step (deg)": s["dtw_deg"] / steps,
                    "Fréchet (deg)": s["frechet_deg"],
                    "final error (deg)": s["final_error_deg"],
                    "largest final error (deg)": s["max_final_error_deg"],
                    "start offset (deg)": s["start_offset_deg"],
                    "largest step (deg)": s["largest_step_deg"],
                    "tolerance (deg)": float(tb["tolerance_deg"]),
                    "learnt steps": steps,
                })
    if not rows:
        return pd.DataFrame()
    # Per arm: the test runs, then the starts in the recipe's order, then all pooled; in each,
    # the SDM's cases in the results' order, then the baselines in the recipe's order.
    rows.sort(key=lambda row: (row["arm"], row["_order"]))
    return pd.DataFrame(rows).drop(columns=["_order"])


def _render(frame: pd.DataFrame, fmt: str) -> str:
    if fmt == "csv":
        return frame.to_csv(index=False, float_format="%.6g")
    shown = frame.copy()
    for col in ("DTW / learnt step (deg)", "Fréchet (deg)", "final error (deg)", "largest final error (deg)",
                "start offset (deg)", "largest step (deg)"):
        shown[col] = shown[col].map(lambda v: f"{v:.2f}")
    if fmt == "md":
        tolerance = ", ".join(sorted({f"{v:g}" for v in frame["tolerance (deg)"]}))
        shown = shown.drop(columns=["tolerance (deg)", "learnt steps"])
        note = (f"Against the learnt trajectory, in joint degrees (Euclidean over the joints). Reaches end: the last "
                f"point within {tolerance} deg of the last learnt joint state. DTW: the warping path's summed cost over "
                f"the learnt steps. Start offset: the start's distance to the learnt start, a floor under the Fréchet "
                f"distance. Largest step: the largest joint-space step of a trajectory. Means over the starts.\n\n")
        return note + markdown_table(shown)
    return shown.to_latex(index=False)


def write_trajectory_report(results: list[CaseResult], out_dir: Path, formats: list[str], *, plots: bool) -> list[Path]:
    """`trajectories.<fmt>` and, with plots, `trajectories_<arm>.png/.pdf` per arm."""
    table = trajectory_table(results)
    if table.empty:
        return []
    written = write_table_files(table, "trajectories", _render, out_dir, formats)
    if plots:
        written += _overlay_figures(with_trajectories(results), out_dir)
    return written


def _overlay_figures(results: list[CaseResult], out_dir: Path) -> list[Path]:
    """Per arm: rows are the first two starts that kept their trajectories (the test run's, then
    the near starts' first), columns the two joints that move most in the demonstration."""
    from sdmtool.report.plots import plt, save_figure

    by_arm: dict[str, list[CaseResult]] = {}
    for r in results:
        by_arm.setdefault(arm_of(r), []).append(r)
    written = []
    for arm, group in sorted(by_arm.items()):
        first = group[0].arrays()
        learnt = np.asarray(first["learnt_joints"], dtype=np.float64)
        joints = sorted(np.argsort(np.ptp(learnt, axis=0))[-2:].tolist())
        starts = list(dict.fromkeys(k.split("/", 2)[2] for k in first if k.startswith("trajectory/sdm/")))[:2]
        fig, axes = plt.subplots(len(starts), len(joints), figsize=(9, 3.2 * len(starts)), layout="constrained",
                                 squeeze=False)
        for row, start in enumerate(starts):
            for col, j in enumerate(joints):
                ax = axes[row][col]
                ax.plot(learnt[:, j], color="0.6", lw=3, label="learnt")
                for r in group:
                    path = r.arrays().get(f"trajectory/sdm/{start}")
                    if path is not None:
                        ax.plot(path[:, j], lw=1, label=_sdm_label(r))
                for method in group[0].metrics["trajectory_baselines"]["baselines"]:
                    path = first.get(f"trajectory/{method}/{start}")
                    if path is not None:
                        ax.plot(path[:, j], lw=1.2, ls="--", label=METHOD_NAMES.get(method, method))
                ax.set_title(f"{arm}, from {start}: joint {j + 1}", fontsize=9)
                ax.set_xlabel("step")
                ax.set_ylabel("deg")
        axes[0][-1].legend(fontsize=6, loc="best")
        written += save_figure(fig, out_dir / f"trajectories_{arm}")
    return written
