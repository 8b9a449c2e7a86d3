"""Place recognition beside every navigation result that has a ground truth: one table with the
methods as rows (the SDM's reads per mode and copies, the plain baselines) and the field's metrics
as columns, and a precision-recall figure per route (docs/localisation.md).

A baseline that does not depend on the memory (SAD, patch-normalised SAD, SeqSLAM) gives the same
answer in every case of a route, so it is listed once per route; the nearest neighbour on the
memory's own codes once per encoding.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from sdmtool.experiments.metrics import wilson_interval
from sdmtool.paper.reference import PAPER_MODE
from sdmtool.report.table_files import markdown_table, write_table_files
from sdmtool.results.files import CaseResult

SDM_METHODS = ("sdm", "sdm-closest", "sequence-10", "sequence-30")
METHOD_NAMES = {
    "sdm": "SDM read",
    "sdm-closest": "SDM closest location",
    "sad": "nearest neighbour, SAD",
    "patch-sad": "nearest neighbour, patch-normalised SAD",
    "seqslam-10": "SeqSLAM, 10 frames",
    "seqslam-30": "SeqSLAM, 30 frames",
    "code-nn": "nearest neighbour on the memory's codes",
}
COLUMNS = ["recall@1", "recall@1 95% interval", "recall@5", "recall@10", "auc", "recall_at_100_precision"]


def with_truth(results: list[CaseResult]) -> list[CaseResult]:
    return [r for r in results if not r.failed and r.metrics.get("localisation")]


def route_of(r: CaseResult) -> str:
    """The route a case read: its dataset and test runs (cases of one route share the baselines)."""
    case = r.record["case"]
    runs = [run["run"] for run in r.metrics["runs"]]
    name = Path(case["dataset"]["path"]).name
    return f"{name}: {runs[0]}" if len(runs) == 1 else f"{name}: {runs[0]} .. {runs[-1]} ({len(runs)} runs)"


def _method_label(method: str, r: CaseResult) -> tuple[str, bool]:
    """(row label, whether the row depends on the case's memory or encoding)."""
    case = r.record["case"]
    encoding = case["encoding"]["name"]
    mode = PAPER_MODE.get(encoding, encoding)
    patch = (case.get("layout") or {}).get("patch_normalise")
    if patch:  # the memory's address, hence its reads and codes, are of patch-normalised frames
        mode = f"{mode}, patch-normalised {patch}"
    if method in SDM_METHODS or method.startswith("sequence-"):
        copies = int(case["memory"]["copies"])
        name = METHOD_NAMES.get(method, f"SDM sequence read, {method.split('-')[-1]} frames")
        return f"{name} ({mode}, {copies} cop{'y' if copies == 1 else 'ies'})", True
    if method == "code-nn":
        return f"{METHOD_NAMES[method]} ({mode})", True
    return METHOD_NAMES.get(method, method), False


def localisation_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per (route, method): recall@1 with its Wilson interval, @5, @10, the PR curve's
    area and the recall at 100 % precision, the tolerance and chance."""
    rows, seen = [], set()
    for r in with_truth(results):
        loc = r.metrics["localisation"]
        route = route_of(r)
        for method, m in loc["methods"].items():
            label, _ = _method_label(method, r)
            if (route, label) in seen:
                continue
            seen.add((route, label))
            n = int(m["n_with_truth"])
            r1 = m["recall@1"]
            low, high = wilson_interval(round(r1 * n), n) if r1 is not None else (None, None)
            rows.append({
                "route": route,
                "method": label,
                "recall@1": r1,
                "recall@1 95% interval": f"{low:.3f} - {high:.3f}" if low is not None else "",
                "recall@5": m["recall@5"],
                "recall@10": m["recall@10"],
                "auc": m["auc"],
                "recall_at_100_precision": m["recall_at_100_precision"],
                "tolerance (frames)": int(loc["tolerance_frames"]),
                "chance": m["chance"],
                "test frames": int(m["n_queries"]),
            })
    return pd.DataFrame(rows)


def _render(frame: pd.DataFrame, fmt: str) -> str:
    shown = frame.copy()
    for col in ("recall@1", "recall@5", "recall@10", "auc", "recall_at_100_precision", "chance"):
        shown[col] = shown[col].map(lambda v: "" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.3f}")
    if fmt == "csv":
        return frame.to_csv(index=False, float_format="%.6g")
    if fmt == "md":
        return markdown_table(shown)
    return shown.to_latex(index=False)


def write_localisation_report(results: list[CaseResult], out_dir: Path, formats: list[str], *, plots: bool) -> list[Path]:
    """`localisation.<fmt>` and, with plots, `localisation_pr_<k>.png` per route."""
    table = localisation_table(results)
    if table.empty:
        return []
    written = write_table_files(table, "localisation", _render, out_dir, formats)
    if plots:
        written += _pr_figures(with_truth(results), out_dir)
    return written


LEGEND_ROWS = 24  # methods per legend column of a precision-recall figure


def _pr_figures(results: list[CaseResult], out_dir: Path) -> list[Path]:
    from sdmtool.report.plots import plt, save_figure

    by_route: dict[str, list[CaseResult]] = {}
    for r in results:
        by_route.setdefault(route_of(r), []).append(r)
    written = []
    for k, (route, group) in enumerate(sorted(by_route.items()), start=1):
        fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
        drawn = set()
        for r in group:
            a = r.arrays()
            for method in r.metrics["localisation"]["methods"]:
                label, _ = _method_label(method, r)
                if label in drawn or f"pr_recall/{method}" not in a:
                    continue
                drawn.add(label)
                ax.plot(a[f"pr_recall/{method}"], a[f"pr_precision/{method}"], lw=1.2, label=label,
                        ls="-" if method.startswith(("sdm", "sequence")) else "--")
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"Precision-recall: {route}", fontsize=9)
        # Beside the axes, not over the curves: a column per LEGEND_ROWS methods, the figure
        # widened to hold them (a recipe of 12 cases draws over 30 curves).
        columns = max(1, -(-len(drawn) // LEGEND_ROWS))
        fig.set_size_inches(4.8 + 3.3 * columns, 4.5)
        fig.legend(fontsize=6, loc="outside right upper", ncols=columns, frameon=False)
        written += save_figure(fig, out_dir / f"localisation_pr_{k}")
    return written
