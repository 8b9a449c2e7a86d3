"""The paper's qualitative findings from Table IV, as the paper shows them and as ours do.

The paper draws three kinds of conclusion from its Table IV, and each is checked per group of rows:

- separation: "a measure of the increases, in percentage, which somehow expresses how successful
  the system is in separating the desired datum from the pool of information in the SDM (columns
  6 and 8)". Both columns are findings of their own: for each domain and number of copies, which
  mode has the largest closest-to-second increase (column 6), and which the largest
  closest-to-mean increase (column 8);
- errors: for each domain and number of copies, which mode makes the most prediction errors (a
  closed loop that did not reach the end of the trajectory counts as one more error);
- copies: for each domain and mode, whether storing 5 copies instead of 1 lowers the
  closest-to-second increase ("distribution of the data is enforced").

A side with several modes tied for the top is a tie, named as such. A finding whose paper side has
no single answer (a tie, or no change between 1 and 5 copies) has "no winner in the paper": it is
listed but not counted. Otherwise it holds when ours names the same single answer; a tie on our
side against a single winner in the paper does not hold.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from sdmtool.report.reference import KEY, paper_table4

HOLDS, FAILS, NO_WINNER = "yes", "no", "no winner in the paper"
# Values this close count as equal (ties): far below any printed digit, far above float noise.
TIE_RTOL = 1e-9

SEPARATION = {
    "inc_second_pct": "best separation, closest-to-second increase (column 6)",
    "inc_mean_pct": "best separation, closest-to-mean increase (column 8)",
}
ERRORS = "most prediction errors (a loop that did not reach the end counts one more)"
COLUMNS = ["recipe", "finding", "domain", "copies", "paper", "ours", "holds"]


def findings(ours: pd.DataFrame, paper: pd.DataFrame | None = None) -> pd.DataFrame:
    """Every finding the rows support, one row each (COLUMNS).

    ours: one row per (recipe, domain, mode, copies) with the Table IV metrics (as
    `tables.results_table` gives), optionally `did_not_finish`; paper: the paper's Table IV indexed
    by (domain, mode, copies) (default: the shipped one).
    """
    paper = (paper_table4() if paper is None else paper).reset_index()
    paper = paper.assign(failures=paper["errors"])
    unfinished = ours["did_not_finish"].fillna(0) if "did_not_finish" in ours else 0
    ours = ours.assign(failures=ours["errors"] + unfinished)
    rows = []
    # A finding compares rows of one recipe, and only where each (domain, mode, copies) appears once
    # (a radius sweep has no single answer).
    unique = ours.groupby("recipe").filter(lambda g: not g.duplicated(KEY).any())
    for (recipe, domain, copies), group in unique.groupby(["recipe", "domain", "copies"]):
        ref = paper[(paper["domain"] == domain) & (paper["copies"] == copies)]
        modes = set(group["mode"]) & set(ref["mode"])
        if len(modes) < 2:
            continue
        g, p = group[group["mode"].isin(modes)], ref[ref["mode"].isin(modes)]
        for column, finding in SEPARATION.items():
            rows.append(_verdict(recipe, finding, domain, copies, top_mode(p, column), top_mode(g, column)))
        rows.append(_verdict(recipe, ERRORS, domain, copies, top_mode(p, "failures"), top_mode(g, "failures")))
    for (recipe, domain, mode), group in unique.groupby(["recipe", "domain", "mode"]):
        mine = group.set_index("copies")["inc_second_pct"]
        ref = paper[(paper["domain"] == domain) & (paper["mode"] == mode)].set_index("copies")["inc_second_pct"]
        if not {1, 5} <= set(mine.index) or not {1, 5} <= set(ref.index):
            continue
        finding = f"5 copies lower the closest-to-second increase ({mode})"
        rows.append(_verdict(recipe, finding, domain, "1 vs 5", lowers(ref[5], ref[1]), lowers(mine[5], mine[1])))
    return pd.DataFrame(rows, columns=COLUMNS)


def top_mode(frame: pd.DataFrame, column: str) -> str:
    """The mode with the largest value in `column`, or "tie: a, b" when several share the top."""
    values = frame[column].astype(float).to_numpy()
    best = values.max()
    winners = sorted(frame["mode"].to_numpy()[np.isclose(values, best, rtol=TIE_RTOL, atol=0.0)])
    return "tie: " + ", ".join(winners) if len(winners) > 1 else winners[0]


def lowers(five: float, one: float) -> str:
    """Whether the 5-copy value is lower than the 1-copy one ("no change" when equal)."""
    if np.isclose(five, one, rtol=TIE_RTOL, atol=0.0):
        return "no change"
    return "yes" if five < one else "no"


def _single(answer: str) -> bool:
    return not answer.startswith("tie:") and answer != "no change"


def _verdict(recipe: str, finding: str, domain: str, copies, paper: str, ours: str) -> dict:
    if not _single(paper):
        holds = NO_WINNER
    else:
        holds = HOLDS if ours == paper else FAILS
    return {"recipe": recipe, "finding": finding, "domain": domain, "copies": copies,
            "paper": paper, "ours": ours, "holds": holds}


def count_holding(found: pd.DataFrame) -> tuple[int, int]:
    """(findings that hold, findings with a winner in the paper)."""
    counted = found[found["holds"] != NO_WINNER]
    return int((counted["holds"] == HOLDS).sum()), int(len(counted))
