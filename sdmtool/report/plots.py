"""Figures in the paper's style, drawn on the Agg backend (never a window) from result files.

Each `plot_*` draws on the Axes it is given, so a notebook can compose them; `write_figures` lays
them out and saves PNG and PDF with fixed metadata, so reruns give identical files.
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - the backend must be chosen first
import numpy as np  # noqa: E402

from sdmtool.atomic import atomic_write_bytes  # noqa: E402
from sdmtool.experiments.metrics import step_back_positions  # noqa: E402
from sdmtool.paper.reference import PAPER_MODE  # noqa: E402
from sdmtool.report.tables import main_table  # noqa: E402
from sdmtool.results.files import CaseResult  # noqa: E402

_PDF_METADATA = {"CreationDate": None, "ModDate": None, "Producer": None}
_PNG_METADATA = {"Software": None}
_DPI = 120


def _mode(result: CaseResult) -> str:
    name = result.record["case"]["encoding"]["name"]
    return f"{PAPER_MODE.get(name, name)}, {result.record['case']['memory']['copies']} cop."


def plot_joints(ax, learnt: np.ndarray, recalled: np.ndarray, predicted: np.ndarray, title: str, names: list[str] | None = None) -> None:
    """Fig. 4 style: the learnt joint angles over the trajectory (lines, labelled with the dataset's
    joint names), and the joints the closed loop recalled (dots), each drawn at the sequence index it predicted."""
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = list(names or ())
    for k in range(learnt.shape[1]):
        label = names[k] if k < len(names) else f"j{k + 1}"
        ax.plot(learnt[:, k], color=colours[k % len(colours)], lw=1.2, label=label)
        if len(recalled):
            shown = np.clip(recalled[:, k], -300, 300)  # read-outs of mixed bit patterns can be wild
            ax.plot(predicted, shown, color=colours[k % len(colours)], lw=0, marker=".", ms=2.5)
    ax.set(title=title, xlabel="Progress [samples]", ylabel="Angle [deg]")


def plot_predicted_index(ax, runs: dict[str, np.ndarray], title: str, xlabel: str = "test frame") -> None:
    """Predicted sequence index against frame (or grab) for each test run (or drive); step backs
    marked with a cross."""
    for label, predicted in runs.items():
        frames = np.arange(len(predicted))
        (line,) = ax.plot(frames, predicted, lw=1, label=label)
        back = step_back_positions(predicted)
        ax.plot(back, predicted[back], "x", color=line.get_color(), ms=5)
    ax.set(title=title, xlabel=xlabel, ylabel="predicted index i")


def predicted_index_runs(arrays: dict[str, np.ndarray], metrics: dict) -> tuple[dict[str, np.ndarray], str]:
    """A navigation result's predicted indices by run, and what one step is: the replayed test
    runs' frames, or, for autonomous runs, each drive's grabs in the order the result lists its
    drives (`metrics["runs"]`, as the drive report reads them)."""
    replayed = {k.split("/", 1)[1]: v for k, v in sorted(arrays.items()) if k.startswith("predicted_index/")}
    if replayed:
        return replayed, "test frame"
    return {d["drive"]: arrays[f"drive/{d['drive']}/predicted_index"] for d in metrics.get("runs", [])}, "grab"


def _legend(ax, **options) -> None:
    """A legend where the axes have labelled lines (none, and no warning, where they have none)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**options)


def plot_distance_distribution(ax, distances: np.ndarray, title: str) -> None:
    """Distributions of the per-query distances to the closest, the second closest and all locations."""
    for column, label in enumerate(("closest", "second closest", "mean of all")):
        values = distances[:, column]
        values = values[np.isfinite(values)]
        if values.size:
            # Values equal but for float rounding (distances in a fractional unit) make one bin:
            # numpy cannot cut a range of 1e-15 into 20.
            flat = np.ptp(values) <= 1e-9 * max(1.0, float(np.abs(values).max()))
            ax.hist(values, bins=1 if flat else 20, alpha=0.55, label=label)
    ax.set(title=title, xlabel="distance", ylabel="queries")


def plot_table1(ax, matrix: np.ndarray, bits: int, title: str) -> None:
    """The paper's Table I: Hamming distances between all `bits`-bit numbers."""
    labels = [format(v, f"0{bits}b") for v in range(2**bits)]
    ax.imshow(matrix, cmap="Greys", vmin=0, vmax=bits)
    for i in range(len(labels)):
        for j in range(len(labels)):
            ax.text(j, i, int(matrix[i, j]), ha="center", va="center", color="tab:red", fontsize=8)
    ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_title(title)


def plot_convergence(ax, starts: dict[str, np.ndarray], trajectory_length: int, title: str) -> None:
    """Closed loop from perturbed or arbitrary starts: the predicted index step by step.

    Keys are "<run>#<k>"; the starts of one run share a colour and one legend entry.
    """
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    runs = list(dict.fromkeys(key.split("#", 1)[0] for key in starts))
    for key, predicted in starts.items():
        run = key.split("#", 1)[0]
        first = key == next(k for k in starts if k.split("#", 1)[0] == run)
        colour = colours[runs.index(run) % len(colours)]
        ax.plot(np.arange(len(predicted)), predicted, marker=".", ms=3, lw=1, color=colour, label=run if first else None)
    ax.axhline(trajectory_length - 1, color="grey", lw=0.8, ls="--")
    ax.set(title=title, xlabel="closed-loop step", ylabel="predicted index i")


def save_figure(fig, stem: Path) -> list[Path]:
    """PNG and PDF with fixed metadata (identical bytes on rerun), written atomically. Every figure
    is laid out by constrained layout, which keeps titles and legends inside it, so no tight
    bounding box is needed: that would draw each figure once more per format (a third of a report's time).

    Left to savefig, a figure with a layout engine is drawn twice per format: once, rendering
    nothing, only to run the engine, then for real. For the PNG the engine is run here, at the
    PNG's resolution as savefig would, and the figure drawn once: the same bytes in about a
    tenth less of the figures' time. The PDF is laid out by savefig at its own 72 dpi as before
    (with the PNG's layout its text would move, and an equal-aspect grid's titles clip)."""
    engine = fig.get_layout_engine()
    written = []
    for fmt, metadata in (("png", _PNG_METADATA), ("pdf", _PDF_METADATA)):
        if engine is not None and fmt == "png":
            dpi = fig.dpi
            fig.set_dpi(_DPI)
            engine.execute(fig)
            fig.set_dpi(dpi)
            with matplotlib.rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
                fig.set_layout_engine(None)  # none: savefig draws once, in the positions just computed
        elif engine is not None:
            fig.set_layout_engine(engine)
        buffer = io.BytesIO()
        fig.savefig(buffer, format=fmt, dpi=_DPI, metadata=metadata)
        path = stem.with_suffix(f".{fmt}")
        atomic_write_bytes(path, buffer.getvalue())
        written.append(path)
    plt.close(fig)
    return written


def _grid(count: int, width: float = 5.0, height: float = 3.6):
    cols = min(3, max(count, 1))
    rows = -(-max(count, 1) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False, layout="constrained")
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, list(axes.flat)


def write_figures(results: list[CaseResult], out_dir: Path) -> list[Path]:
    """Every figure the results support, per main table (`report.table` of each recipe: the
    table4 rows' figures keep plain names, another table's get its name as a prefix, e.g.
    robustness_navigation_distances.png); returns the files written."""
    by_table: dict[str, list[CaseResult]] = {}
    for r in results:
        if not r.failed:
            by_table.setdefault(main_table(r), []).append(r)
    written: list[Path] = []
    for table, group in sorted(by_table.items()):
        written += _table_figures(group, out_dir, "" if table == "table4" else f"{table}_")
    return written


def _table_figures(ok: list[CaseResult], out_dir: Path, prefix: str) -> list[Path]:
    written: list[Path] = []
    manipulation = [r for r in ok if r.metrics.get("domain") == "manipulation"]
    navigation = [r for r in ok if r.metrics.get("domain") == "navigation"]

    if manipulation:
        fig, axes = _grid(len(manipulation), 6.0, 4.0)
        for ax, r in zip(axes, manipulation, strict=False):
            a = r.arrays()
            run = next((k.split("/", 1)[1] for k in sorted(a) if k.startswith("recalled_joints/")), None)
            recalled = a[f"recalled_joints/{run}"] if run else np.zeros((0, a["learnt_joints"].shape[1]))
            predicted = a[f"predicted_index/{run}"] if run else np.zeros(0)
            names = (r.record["case"].get("layout") or {}).get("joints")  # the dataset's, filled in by the recipe check
            plot_joints(ax, a["learnt_joints"], recalled, predicted, f"{_mode(r)}: learnt (lines), recalled (dots)", names)
        _legend(axes[0], fontsize=7, loc="best")
        written += save_figure(fig, out_dir / f"{prefix}manipulation_joints")

        with_starts = [r for r in manipulation if r.metrics.get("convergence")]
        if with_starts:
            fig, axes = _grid(len(with_starts))
            for ax, r in zip(axes, with_starts, strict=False):
                a = r.arrays()
                starts = {k.split("/", 1)[1]: v for k, v in sorted(a.items()) if k.startswith("start_predicted_index/")}
                plot_convergence(ax, starts, int(r.metrics["items_learnt"]), f"{_mode(r)}: closed loop from other starts")
            _legend(axes[0], fontsize=7)
            written += save_figure(fig, out_dir / f"{prefix}manipulation_convergence")

    if navigation:
        fig, axes = _grid(len(navigation))
        for ax, r in zip(axes, navigation, strict=False):
            runs, step = predicted_index_runs(r.arrays(), r.metrics)
            plot_predicted_index(ax, runs, f"{_mode(r)}: {r.metrics['errors']:.1f} errors/run", step)
        _legend(axes[0], fontsize=7)
        written += save_figure(fig, out_dir / f"{prefix}navigation_predicted_index")

    for domain, group in (("manipulation", manipulation), ("navigation", navigation)):
        if group:
            fig, axes = _grid(len(group))
            for ax, r in zip(axes, group, strict=False):
                plot_distance_distribution(ax, r.arrays()["query_distances"], f"{domain}, {_mode(r)}")
            _legend(axes[0], fontsize=7)
            written += save_figure(fig, out_dir / f"{prefix}{domain}_distances")
    return written


def write_table1_figure(out_dir: Path) -> list[Path]:
    """The paper's Table I as a figure, with our undesirable-transition counts in the titles."""
    from sdmtool.encoding.transitions import table_one

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), layout="constrained")
    for ax, code in zip(axes, ("nbc", "gray", "optimised"), strict=True):
        matrix, count = table_one(code, bits=3)
        plot_table1(ax, matrix, 3, f"{code}: {count} undesirable transitions")
    return save_figure(fig, out_dir / "table1_hamming")
