"""The figure of the theory report's sequence check (experiments/theory.py, ``sequence``): the
k-fold sequence read's accuracy against k, the theory's line beside the measured points with their
95 % Wilson intervals. Its table is written with the other checks' (report/family.py).

Reads result rows only, so the figure is the same bytes for the same results.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

FIGURE_STEM = "theory_sequence"
# The route's parameters: one curve per set of them (a sweep may hold several).
ROUTE_KEYS = ["places", "width", "radius", "cue_bits", "copies", "spread"]


def route_label(route: dict) -> str:
    """The route's parameters in a few words, for the figure's legend."""
    return (f"{route['places']} places, D = {route['width']}, r = {route['radius']}, "
            f"cue {route['cue_bits']} bits off, {route['copies']} copies {route['spread']} bits apart")


def write_sequence_figure(frame: pd.DataFrame, out_dir: Path) -> list[Path]:
    """``theory_sequence.png`` and ``.pdf`` from the check's rows (nothing when there are none)."""
    if frame.empty:
        return []
    from sdmtool.report.plots import plt, save_figure  # matplotlib only when a figure is drawn

    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    groups = frame.groupby(ROUTE_KEYS, sort=True)
    for number, (values, rows) in enumerate(groups):
        colour = f"C{number % 10}"
        rows = rows.sort_values("length")
        k = rows["length"].to_numpy()
        predicted = rows["predicted_accuracy"].to_numpy()
        margin = rows["tolerance"].to_numpy()  # the band each row is judged against
        label = route_label(dict(zip(ROUTE_KEYS, values, strict=True)))
        ax.fill_between(k, np.clip(predicted - margin, 0, 1), np.clip(predicted + margin, 0, 1),
                        color=colour, alpha=0.15, lw=0)
        ax.plot(k, predicted, color=colour, lw=1.4, label=f"theory: {label}")
        measured = rows["measured_accuracy"].to_numpy()
        err = np.vstack([measured - rows["measured_low"].to_numpy(), rows["measured_high"].to_numpy() - measured])
        ax.errorbar(k, measured, yerr=np.maximum(err, 0), fmt="o", ms=3.5, color=colour, ecolor=colour,
                    elinewidth=0.8, capsize=2, label="measured (95 % Wilson interval)")
        failed = ~rows["within_tolerance"].to_numpy(dtype=bool)
        if failed.any():
            ax.plot(k[failed], measured[failed], "x", color="crimson", ms=8, mew=1.5, label="outside tolerance")
    ax.set_xlabel("sequence length k (frames)")
    ax.set_ylabel("accuracy: the right place wins")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0, float(frame["length"].max()) + 1)
    ax.set_title("The k-fold sequence read (velocity 1) against Kanerva's noise model\n"
                 "band: each row's tolerance, 0.01 + 3 standard errors", fontsize=8)
    ax.legend(fontsize=6, loc="lower right")
    return save_figure(fig, out_dir / FIGURE_STEM)
