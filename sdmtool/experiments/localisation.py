"""Place-recognition ground truth and metrics (DESIGN.md, "Localisation and trajectory metrics").

Ground truth T(q) for each test (query) frame q is a sorted int64 array of the learnt (reference)
indices that show the same place; it may be empty (a frame with no true place). A match p for q
is right within tolerance K frames when |p - t| <= K for some t in T(q). The truth can be stored
compactly as CSR arrays (``indptr``, ``indices``), query q's places being
``indices[indptr[q]:indptr[q + 1]]``.

Conventions follow the VPR tutorial (Schubert et al. 2023, ``evaluation/metrics.py``) and
VPR-Bench: recall@N and the recall of a precision-recall curve count only the queries that have a
true place; a query without one whose best match is accepted counts as a false positive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sdmtool.dataset.truth import truth_file_lists
from sdmtool.errors import DatasetError, RecordingError

Truth = list[np.ndarray]

# --- the representation -------------------------------------------------------------------------


def truth_to_csr(truth: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The truth as CSR arrays (indptr of length n_query + 1, indices), both int64."""
    lengths = np.array([len(t) for t in truth], dtype=np.int64)
    indptr = np.zeros(len(truth) + 1, dtype=np.int64)
    np.cumsum(lengths, out=indptr[1:])
    parts = [np.asarray(t, dtype=np.int64).ravel() for t in truth]
    indices = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
    return indptr, indices.astype(np.int64, copy=False)


def truth_from_csr(indptr: np.ndarray, indices: np.ndarray) -> Truth:
    """The per-query list back from CSR arrays (each entry sorted and unique, int64)."""
    indptr = np.asarray(indptr, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if indptr.ndim != 1 or len(indptr) == 0 or indptr[0] != 0 or np.any(np.diff(indptr) < 0):
        raise ValueError("indptr must be a non-decreasing 1-D array starting at 0")
    if indptr[-1] != len(indices):
        raise ValueError(f"indptr must end at len(indices) = {len(indices)}, got {indptr[-1]}")
    return [np.unique(indices[a:b]) for a, b in zip(indptr[:-1], indptr[1:], strict=True)]


def _checked_truth(truth: Sequence[np.ndarray]) -> Truth:
    # Callers may pass lists or unsorted arrays; the metrics rely on sorted unique int64.
    rows = [np.asarray(t, dtype=np.int64).ravel() for t in truth]
    # The truth builders already give sorted unique rows: check them all in one pass, and sort
    # only those that are not (np.unique per row cost more than the metrics on long routes).
    lengths = np.array([len(r) for r in rows], dtype=np.int64)
    if lengths.sum() < 2:
        return [np.unique(r) for r in rows]
    flat = np.concatenate(rows)
    rising = np.diff(flat) > 0
    starts = np.cumsum(lengths)[:-1]  # index of each row's first entry in flat
    rising[starts[(starts > 0) & (starts < len(flat))] - 1] = True  # across rows: no order needed
    if rising.all():
        return rows
    ends = np.cumsum(lengths)
    bad = np.zeros(len(rows), dtype=bool)
    wrong = np.flatnonzero(~rising) + 1  # flat index of an entry not above the one before it
    bad[np.searchsorted(ends, wrong, side="right")] = True
    return [np.unique(r) if b else r for r, b in zip(rows, bad, strict=True)]


# --- truth builders -----------------------------------------------------------------------------


def truth_by_alignment(n_query: int, n_ref: int, *, frames: int) -> Truth:
    """Frame i of the test run shows learnt frames i - K .. i + K, clipped to the route."""
    if n_query < 0 or n_ref < 0 or frames < 0:
        raise ValueError(f"n_query, n_ref and frames must be >= 0, got {n_query}, {n_ref}, {frames}")
    return [np.arange(max(0, i - frames), min(n_ref, i + frames + 1), dtype=np.int64)
            for i in range(n_query)]


def truth_from_file(path: str | Path, n_query: int, n_ref: int) -> Truth:
    """Read ground truth in the common place-recognition layouts, with the benchmark ingest's own
    reader (`sdmtool/dataset/truth.py`):

    - ``.npy``: an object array of (query, [reference indices]) rows (1-D of pairs, or 2 columns),
      as VPR-Bench ships; or a boolean (n_query, n_ref) matrix, True where the frames match.
      Object arrays are read with an unpickler that loads numpy arrays and nothing else.
    - ``.csv``: one row per query, ``query,references``, references separated by spaces or
      semicolons (empty for a query with no true place); an optional header line, blank lines
      and ``#`` comments are skipped.

    Queries the file does not name have no true place. Bad files raise DatasetError naming the
    file and what was expected.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"ground truth file {path} does not exist or is not a file")
    if path.suffix.lower() not in (".npy", ".csv"):
        raise DatasetError(f"ground truth file {path} must end in .npy or .csv, "
                           f"got {path.suffix or 'no suffix'!r}")
    try:
        lists, _ = truth_file_lists(path, n_query, n_ref, "test frames", "learnt frames")
    except RecordingError as err:
        raise DatasetError(str(err)) from None
    empty = np.zeros(0, dtype=np.int64)
    return [empty.copy() if t is None else t for t in lists]


# --- metrics ------------------------------------------------------------------------------------


def is_right(matches: np.ndarray, truth: Sequence[np.ndarray], *, frames: int) -> np.ndarray:
    """Boolean array shaped like ``matches`` ((n_query,) or (n_query, k)): True where the match is
    within ``frames`` of a true place of its query (row)."""
    m = np.asarray(matches)
    if m.ndim not in (1, 2) or len(m) != len(truth):
        raise ValueError(f"matches must be (n_query,) or (n_query, k) with n_query = {len(truth)}, "
                         f"got shape {m.shape}")
    if frames < 0:
        raise ValueError(f"frames must be >= 0, got {frames}")
    m2 = m.reshape(len(m), -1).astype(np.int64)
    indptr, indices = truth_to_csr(_checked_truth(truth))
    if len(indices) == 0 or m2.size == 0:
        return np.zeros(m.shape, dtype=bool)
    # One searchsorted for all queries: each query's truth and matches are moved into a disjoint
    # band of the integer line (width `span`), so the globally sorted keys never mix queries.
    lo = min(int(indices.min()), int(m2.min()))
    hi = max(int(indices.max()), int(m2.max()))
    span = hi - lo + 2 * frames + 1
    shift = frames - lo
    owner = np.repeat(np.arange(len(truth), dtype=np.int64), np.diff(indptr))
    keys = owner * span + indices + shift  # sorted: by query, then by index
    base = (np.arange(len(m2), dtype=np.int64) * span)[:, None] + m2 + shift
    pos = np.searchsorted(keys, base - frames, side="left")
    inside = pos < len(keys)
    found = np.zeros(m2.shape, dtype=bool)
    found[inside] = keys[pos[inside]] <= base[inside] + frames
    return found.reshape(m.shape)


def recall_at(ranked: np.ndarray, truth: Sequence[np.ndarray], *, n: int, frames: int) -> float:
    """recall@n: the share of queries with a true place whose n best candidates hold a right one.

    The denominator is the number of queries with a non-empty T(q) (queries without a true place
    are left out, as in the VPR tutorial's ``recallAtK`` and VPR-Bench); NaN when there are none.
    ``ranked`` is (n_query, >= n) candidate indices, best first.
    """
    r = np.asarray(ranked)
    if r.ndim != 2 or len(r) != len(truth):
        raise ValueError(f"ranked must be (n_query, k) with n_query = {len(truth)}, got {r.shape}")
    if not 1 <= n <= r.shape[1]:
        raise ValueError(f"n must be 1 to {r.shape[1]} (the candidates given), got {n}")
    has = np.array([len(t) > 0 for t in truth], dtype=bool)
    if not has.any():
        return math.nan
    hit = is_right(r[:, :n], truth, frames=frames).any(axis=1)
    return float(hit[has].sum() / has.sum())


def precision_recall(
    best: np.ndarray,
    score: np.ndarray,
    truth: Sequence[np.ndarray],
    *,
    frames: int,
    lower_is_better: bool = True,
    return_thresholds: bool = False,
) -> tuple[np.ndarray, ...]:
    """Precision and recall of the best match per query, one point per distinct score.

    The thresholds run from the most confident score to the least; at each, every query whose
    score is at least as confident is accepted (tied scores enter together). precision = right
    accepted / accepted; recall = right accepted / queries with any true place (NaN if none). A
    query without a true place is always wrong when accepted. Returns (precision, recall), plus the
    thresholds when ``return_thresholds``; recall is non-decreasing along the arrays.
    """
    b = np.asarray(best).ravel()
    s = np.asarray(score, dtype=np.float64).ravel()
    if len(b) != len(truth) or len(s) != len(truth):
        raise ValueError(f"best and score need one entry per query ({len(truth)}), "
                         f"got {len(b)} and {len(s)}")
    if np.isnan(s).any():
        raise ValueError("score must not contain NaN")
    right = is_right(b, truth, frames=frames)
    n_true = sum(len(t) > 0 for t in truth)
    key = s if lower_is_better else -s
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    tp = np.cumsum(right[order])
    # The last position of each run of equal scores: one curve point per distinct threshold.
    last = np.flatnonzero(np.append(sorted_key[1:] != sorted_key[:-1], True))
    accepted = last + 1
    precision = tp[last] / accepted
    recall = tp[last] / n_true if n_true else np.full(len(last), math.nan)
    if return_thresholds:
        thresholds = sorted_key[last] if lower_is_better else -sorted_key[last]
        return precision, recall, thresholds
    return precision, recall


def pr_auc(precision: np.ndarray, recall: np.ndarray) -> float:
    """Area under the precision-recall curve by the trapezoid rule.

    The curve is anchored at (recall 0, precision 1), as the VPR tutorial's ``createPR`` does:
    when the most confident match is wrong the first point is already at recall 0, so the anchor
    adds no area; when it is right the area starts flat at precision 1.
    """
    p = np.asarray(precision, dtype=np.float64).ravel()
    r = np.asarray(recall, dtype=np.float64).ravel()
    if len(p) != len(r):
        raise ValueError(f"precision and recall must have the same length, got {len(p)} and {len(r)}")
    if len(r) == 0 or np.isnan(r).any():
        return math.nan
    if np.any(np.diff(r) < 0):
        raise ValueError("recall must be non-decreasing along the curve (as precision_recall gives)")
    p = np.concatenate(([1.0], p))
    r = np.concatenate(([0.0], r))
    return float(np.sum((r[1:] - r[:-1]) * (p[1:] + p[:-1]) / 2.0))


def recall_at_full_precision(precision: np.ndarray, recall: np.ndarray) -> float:
    """The largest recall reached with precision exactly 1.0 (0 when even the most confident
    match is wrong); NaN when recall is undefined (no query has a true place)."""
    p = np.asarray(precision, dtype=np.float64).ravel()
    r = np.asarray(recall, dtype=np.float64).ravel()
    if len(r) and np.isnan(r).any():
        return math.nan
    full = p == 1.0  # exact: right / accepted is 1.0 only when they are equal
    return float(r[full].max()) if full.any() else 0.0


def chance_recall(n_ref: int, frames: int) -> float:
    """recall@1 of a random guess at tolerance K on a route of n_ref frames: about (2K + 1) / n_ref
    (capped at 1; edge frames have fewer neighbours, so this slightly overstates it)."""
    if n_ref <= 0 or frames < 0:
        raise ValueError(f"n_ref must be > 0 and frames >= 0, got {n_ref} and {frames}")
    return min(1.0, (2 * frames + 1) / n_ref)


def localisation_metrics(
    ranked: np.ndarray,
    score: np.ndarray,
    truth: Sequence[np.ndarray],
    *,
    frames: int,
    n_ref: int | None = None,
) -> dict[str, float | int]:
    """The headline figures as a plain dict.

    ``ranked``: (n_query, k) candidates best first; ``score``: the best candidate's score per
    query (lower is more confident). ``n_ref`` (for the chance figure) defaults to k, i.e. a full
    ranking. recall@N with N > k is the recall over all k candidates when k == n_ref (the ranking
    is complete), NaN otherwise.
    """
    r = np.asarray(ranked)
    if r.ndim != 2 or r.shape[1] == 0:
        raise ValueError(f"ranked must be (n_query, k) with k >= 1, got shape {r.shape}")
    n_ref = r.shape[1] if n_ref is None else n_ref
    precision, recall = precision_recall(r[:, 0], score, truth, frames=frames)
    out: dict[str, float | int] = {}
    for n in (1, 5, 10):
        if n <= r.shape[1]:
            out[f"recall@{n}"] = recall_at(r, truth, n=n, frames=frames)
        elif r.shape[1] == n_ref:
            out[f"recall@{n}"] = recall_at(r, truth, n=r.shape[1], frames=frames)
        else:
            out[f"recall@{n}"] = math.nan
    out["auc"] = pr_auc(precision, recall)
    out["recall_at_100_precision"] = recall_at_full_precision(precision, recall)
    out["chance"] = chance_recall(n_ref, frames)
    out["n_queries"] = len(truth)
    out["n_with_truth"] = int(sum(len(t) > 0 for t in truth))
    out["frames"] = frames
    return out
