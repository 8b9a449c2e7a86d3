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

Beside each verdict, the margins (percent): the paper's, between its first and its second, and ours
for the same pair (the paper's first against the best of the others, negative where ours puts
another first), with a seeded bootstrap 95 % interval over the test reads (the distance queries for
the separation columns, the runs for the errors). A margin whose interval spans 0 is no evidence
either way; the strict verdict stays the count.

A side with several modes tied for the top is a tie, named as such. A finding whose paper side has
no single answer (a tie, or no change between 1 and 5 copies) has "no winner in the paper": it is
listed but not counted. Otherwise it holds when ours names the same single answer; a tie on our
side against a single winner in the paper does not hold.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np
import pandas as pd

from sdmtool.paper.reference import KEY, paper_table4

HOLDS, FAILS, NO_WINNER = "yes", "no", "no winner in the paper"
# Values this close count as equal (ties): far below any printed digit, far above float noise.
TIE_RTOL = 1e-9

SEPARATION = {
    "inc_second_pct": "best separation, closest-to-second increase (column 6)",
    "inc_mean_pct": "best separation, closest-to-mean increase (column 8)",
}
ERRORS = "most prediction errors (a loop that did not reach the end counts one more)"
COLUMNS = ["recipe", "finding", "domain", "copies", "paper", "ours", "holds", "paper_margin_pct", "our_margin_pct",
           "our_margin_ci95"]
BOOTSTRAP_SEED = 2009  # the margins' resampling: the same results give the same intervals
BOOTSTRAP_DRAWS = 1000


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
            rows.append(_verdict(recipe, finding, domain, copies, top_mode(p, column), top_mode(g, column))
                        | _margins(p, g, column, _stream(recipe, finding, domain, copies)))
        rows.append(_verdict(recipe, ERRORS, domain, copies, top_mode(p, "failures"), top_mode(g, "failures"))
                    | _margins(p, g, "failures", _stream(recipe, ERRORS, domain, copies)))
    for (recipe, domain, mode), group in unique.groupby(["recipe", "domain", "mode"]):
        mine = group.set_index("copies")["inc_second_pct"]
        ref = paper[(paper["domain"] == domain) & (paper["mode"] == mode)].set_index("copies")["inc_second_pct"]
        if not {1, 5} <= set(mine.index) or not {1, 5} <= set(ref.index):
            continue
        finding = f"5 copies lower the closest-to-second increase ({mode})"
        rows.append(_verdict(recipe, finding, domain, "1 vs 5", lowers(ref[5], ref[1]), lowers(mine[5], mine[1]))
                    | _copies_margins(ref, group.set_index("copies"), _stream(recipe, finding, domain, "1 vs 5")))
    found = pd.DataFrame(rows, columns=COLUMNS)
    margins = ["paper_margin_pct", "our_margin_pct", "our_margin_ci95"]
    found[margins] = found[margins].astype(object).where(found[margins].notna(), "-")
    return found


def _stream(*finding) -> int:
    """The finding's own resampling stream: its interval does not depend on what else is reported."""
    return zlib.crc32(repr(finding).encode())


def _value(column: str, reads: np.ndarray | None, runs: list | None, row: pd.Series) -> float:
    """A column recomputed from resampled reads (closest, second, mean rows) or runs' errors."""
    if column == "failures":
        unfinished = row.get("did_not_finish")
        return float(np.mean(runs)) + (0.0 if unfinished is None or pd.isna(unfinished) else float(unfinished))
    closest, second, mean_all = np.asarray(reads, dtype=float).mean(axis=0)
    other = second if column == "inc_second_pct" else mean_all
    return float((other - closest) / closest * 100) if closest else 0.0


def _resampler(row: pd.Series, column: str) -> Callable[[np.random.Generator], float]:
    """`column` recomputed from one resampling of the row's reads (or runs' errors) per call; the
    row's arrays are taken out of pandas once, not once per draw (a thousand draws a margin)."""
    if column == "failures":
        runs = list(row["errors_per_run"])
        return lambda rng: _value(column, None, [runs[k] for k in rng.integers(0, len(runs), len(runs))], row)
    reads = np.asarray(row["reads"], dtype=float)
    return lambda rng: _value(column, reads[rng.integers(0, len(reads), len(reads))], None, row)


def _margin_pct(first: float, second: float) -> float:
    """How far `first` leads `second`, in percent of the larger magnitude (0 when both are 0)."""
    scale = max(abs(first), abs(second))
    return 0.0 if scale == 0 else (first - second) / scale * 100


def _can_resample(frame: pd.DataFrame, column: str) -> bool:
    need = "errors_per_run" if column == "failures" else "reads"
    return need in frame and all(isinstance(v, (list, np.ndarray)) and len(v) for v in frame[need])


def _margins(paper: pd.DataFrame, ours: pd.DataFrame, column: str, index: int) -> dict:
    """The paper's margin between its first and second mode in `column`, ours between the paper's
    first and the best of our others, with a bootstrap 95 % interval (None where the results
    hold no reads)."""
    values = paper.set_index("mode")[column].astype(float).sort_values(ascending=False)
    first = values.index[0]
    out = {"paper_margin_pct": round(_margin_pct(values.iloc[0], values.iloc[1]), 2),
           "our_margin_pct": None, "our_margin_ci95": None}
    mine = ours.set_index("mode")
    if first not in mine.index:
        return out
    rows = {m: mine.loc[m] for m in mine.index}

    def margin(value: Callable[[str], float]) -> float:
        return _margin_pct(value(first), max(value(m) for m in rows if m != first))
    out["our_margin_pct"] = round(margin(lambda m: float(rows[m][column])), 2)
    if _can_resample(ours, column):
        rng = np.random.default_rng([BOOTSTRAP_SEED, index])
        draw = {m: _resampler(row, column) for m, row in rows.items()}
        draws = [margin(lambda m: draw[m](rng)) for _ in range(BOOTSTRAP_DRAWS)]
        low, high = np.percentile(draws, [2.5, 97.5])
        out["our_margin_ci95"] = f"[{low:.2f}, {high:.2f}]"
    return out


def _copies_margins(paper: pd.Series, ours: pd.DataFrame, index: int) -> dict:
    """1 copy's closest-to-second increase above 5 copies' (`paper`: by copies), the paper's and
    ours (with its interval)."""
    column = "inc_second_pct"
    out = {"paper_margin_pct": round(_margin_pct(float(paper[1]), float(paper[5])), 2),
           "our_margin_pct": round(_margin_pct(float(ours.loc[1, column]), float(ours.loc[5, column])), 2),
           "our_margin_ci95": None}
    if _can_resample(ours, column):
        rng = np.random.default_rng([BOOTSTRAP_SEED, index])
        one, five = _resampler(ours.loc[1], column), _resampler(ours.loc[5], column)
        draws = [_margin_pct(one(rng), five(rng)) for _ in range(BOOTSTRAP_DRAWS)]
        low, high = np.percentile(draws, [2.5, 97.5])
        out["our_margin_ci95"] = f"[{low:.2f}, {high:.2f}]"
    return out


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


def _interval(text: str) -> tuple[float, float] | None:
    if not isinstance(text, str) or not text.startswith("["):
        return None
    low, high = (float(x) for x in text.strip("[]").split(","))
    return low, high


def within_noise(found: pd.DataFrame) -> pd.DataFrame:
    """The findings that do not hold although our margin's bootstrap interval spans 0: the test
    reads cannot tell the paper's first from our first, so the verdict is not evidence against it."""
    # A degenerate interval ([0, 0]: every resample a tie) is a measured tie, not noise.
    spans = found["our_margin_ci95"].map(lambda t: (iv := _interval(t)) is not None and iv[0] < iv[1] and iv[0] <= 0 <= iv[1])
    return found[(found["holds"] == FAILS) & spans]


def count_holding(found: pd.DataFrame) -> tuple[int, int]:
    """(findings that hold, findings with a winner in the paper)."""
    counted = found[found["holds"] != NO_WINNER]
    return int((counted["holds"] == HOLDS).sum()), int(len(counted))
