"""How close our Table IV is to the paper's: one factor per numeric cell, summed up per domain.

For a cell with our value o and the paper's p the factor is max(o / p, p / o): 1 is exact, 2 means
one is twice the other. Both zero gives 1; one of them zero gives infinity (no ratio is within
reach). The cells are the six numeric columns of Table IV (distances to the closest and second
closest location, the mean to all, the two increases, errors) of every row the paper also has.

A cell whose figure a calibration fitted (`FITTED`, by `make calibrate`: docs/simulation.md) is
reported apart: the summaries (median, cells within 2x) are over the predicted cells only, the
fitted cells are counted beside them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sdmtool.paper.reference import METRICS
from sdmtool.report.labels import by_label

WITHIN = 2.0  # "within 2x"
# The cells a calibration fits to the paper (sdmtool/calibration/simulator.py, TESTBEDS): recipe, domain,
# mode, copies, metric. Every other cell is a prediction.
FITTED = frozenset({
    ("table4", "navigation", "bitwise", 1, "inc_mean_pct"),  # the paper testbed's camera range
    ("replay", "navigation", "bitwise", 1, "dist_closest"),  # the arena's repeat runs' sensor noise
})


def factor(ours: float, paper: float) -> float:
    """max(ours / paper, paper / ours), 1 when both are 0, inf when only one is."""
    ours, paper = abs(float(ours)), abs(float(paper))
    if ours == 0 and paper == 0:
        return 1.0
    if ours == 0 or paper == 0:
        return float("inf")
    return max(ours / paper, paper / ours)


def agreement_cells(comparison: pd.DataFrame) -> pd.DataFrame:
    """One row per numeric cell: recipe, domain, mode, copies, metric, ours, paper, factor, fitted.

    `comparison` is `tables.comparison_table` output (our metrics and `paper_<metric>` columns);
    rows the paper does not have are left out. `fitted`: the cell is one of FITTED.
    """
    rows = []
    for _, row in comparison.iterrows():
        for metric in METRICS:
            paper = row.get(f"paper_{metric}")
            if paper is None or pd.isna(paper) or pd.isna(row[metric]):
                continue
            rows.append({"recipe": row["recipe"], "domain": row["domain"], "mode": row["mode"],
                         "copies": int(row["copies"]), "metric": metric, "ours": float(row[metric]),
                         "paper": float(paper), "factor": factor(row[metric], paper),
                         "fitted": (row["recipe"], row["domain"], row["mode"], int(row["copies"]), metric) in FITTED})
    return pd.DataFrame(rows, columns=["recipe", "domain", "mode", "copies", "metric", "ours", "paper", "factor", "fitted"])


def agreement_summary(cells: pd.DataFrame) -> pd.DataFrame:
    """Per recipe and domain, and per recipe overall, over the predicted cells: cells, median
    factor, cells within 2x; and the fitted cells left out of them (`fitted`)."""
    rows = []
    fitted = cells["fitted"] if "fitted" in cells else pd.Series(False, index=cells.index)
    for recipe, group in by_label(cells):
        parts = [(domain, g) for domain, g in group.groupby("domain", sort=True)] + [("all", group)]
        for domain, g in parts:
            predicted = g[~fitted.loc[g.index].astype(bool)]
            rows.append({"recipe": recipe, "domain": domain, "cells": int(len(predicted)),
                         "median_factor": float(np.median(predicted["factor"])) if len(predicted) else float("nan"),
                         "within_2x": int((predicted["factor"] <= WITHIN).sum()),
                         "fitted": int(len(g) - len(predicted))})
    return pd.DataFrame(rows, columns=["recipe", "domain", "cells", "median_factor", "within_2x", "fitted"])
