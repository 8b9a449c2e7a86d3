"""How close our Table IV is to the paper's: one factor per numeric cell, summed up per domain.

For a cell with our value o and the paper's p the factor is max(o / p, p / o): 1 is exact, 2 means
one is twice the other. Both zero gives 1; one of them zero gives infinity (no ratio is within
reach). The cells are the six numeric columns of Table IV (distances to the closest and second
closest location, the mean to all, the two increases, errors) of every row the paper also has.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sdmtool.report.reference import METRICS

WITHIN = 2.0  # "within 2x"


def factor(ours: float, paper: float) -> float:
    """max(ours / paper, paper / ours), 1 when both are 0, inf when only one is."""
    ours, paper = abs(float(ours)), abs(float(paper))
    if ours == 0 and paper == 0:
        return 1.0
    if ours == 0 or paper == 0:
        return float("inf")
    return max(ours / paper, paper / ours)


def agreement_cells(comparison: pd.DataFrame) -> pd.DataFrame:
    """One row per numeric cell: recipe, domain, mode, copies, metric, ours, paper, factor.

    `comparison` is `tables.comparison_table` output (our metrics and `paper_<metric>` columns);
    rows the paper does not have are left out.
    """
    rows = []
    for _, row in comparison.iterrows():
        for metric in METRICS:
            paper = row.get(f"paper_{metric}")
            if paper is None or pd.isna(paper) or pd.isna(row[metric]):
                continue
            rows.append({"recipe": row["recipe"], "domain": row["domain"], "mode": row["mode"],
                         "copies": int(row["copies"]), "metric": metric, "ours": float(row[metric]),
                         "paper": float(paper), "factor": factor(row[metric], paper)})
    return pd.DataFrame(rows, columns=["recipe", "domain", "mode", "copies", "metric", "ours", "paper", "factor"])


def agreement_summary(cells: pd.DataFrame) -> pd.DataFrame:
    """Per recipe and domain, and per recipe overall: cells, median factor, cells within 2x."""
    rows = []
    for recipe, group in cells.groupby("recipe", sort=True):
        parts = [(domain, g) for domain, g in group.groupby("domain", sort=True)] + [("all", group)]
        for domain, g in parts:
            rows.append({"recipe": recipe, "domain": domain, "cells": int(len(g)),
                         "median_factor": float(np.median(g["factor"])),
                         "within_2x": int((g["factor"] <= WITHIN).sum())})
    return pd.DataFrame(rows, columns=["recipe", "domain", "cells", "median_factor", "within_2x"])
