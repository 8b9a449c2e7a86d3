"""Navigation baselines on grey frames (DESIGN.md, "Localisation and trajectory metrics, and the
baselines"): SAD nearest neighbour, patch-normalised SAD, SeqSLAM and Hamming nearest neighbour.

Frames are (n, H, W) arrays (uint8 grey as recorded, or floats after patch normalisation,
`dataset.preprocess.patch_normalise`); the difference matrices are (n_query, n_ref), lower = more
alike. The heavy loops are numba kernels
over blocks of query x reference frames, so a 10,000 x 10,000 matrix of 80 x 64 frames needs no
intermediate bigger than the result itself.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numba import njit, prange

from sdmtool.memory import kernels
from sdmtool.memory.kernels.intrinsics import (
    popcount64,  # LLVM ctpop, as the memory's own scans count
)

# Blocks of reference frames a query block sweeps: 32 frames of 80 x 64 bytes are 160 KiB, about
# an L2 cache, so each reference block is loaded from memory once per query block, not per query.
_REF_BLOCK = 32
_QUERY_BLOCK = 32
# Query frames per call of the memory's batched L1 scan (1.3 MB of 80 x 64 frames).
_SAD_QUERY_FRAMES = 256
# SeqSLAM query blocks: the per-block score arrays stay near this many cells (float64).
_SEQ_BLOCK_CELLS = 4_000_000


# --- SAD ----------------------------------------------------------------------------------------


# reassoc lets LLVM vectorise the float64 sum (10x here); the reordering changes its last bits
# only, far below the float32 the result is stored in. Four reference frames per pass over a
# query frame, each with its own sum in the same order as one at a time (1.25x on the Zen 3,
# the same float32 results).
@njit(parallel=True, cache=True, fastmath={"reassoc", "nsz"})
def _sad_float(q, r, out):  # pragma: no cover - compiled
    nq, nr, npix = q.shape[0], r.shape[0], q.shape[1]
    n_qb = (nq + _QUERY_BLOCK - 1) // _QUERY_BLOCK
    for qb in prange(n_qb):
        q0 = qb * _QUERY_BLOCK
        q1 = min(nq, q0 + _QUERY_BLOCK)
        for r0 in range(0, nr, _REF_BLOCK):
            r1 = min(nr, r0 + _REF_BLOCK)
            fours = r1 - (r1 - r0) % 4
            for i in range(q0, q1):
                for j in range(r0, fours, 4):
                    a0 = a1 = a2 = a3 = 0.0  # float64 per pair: a 5,120-term float32 sum would lose digits
                    for k in range(npix):
                        x = np.float64(q[i, k])
                        a0 += abs(x - np.float64(r[j, k]))
                        a1 += abs(x - np.float64(r[j + 1, k]))
                        a2 += abs(x - np.float64(r[j + 2, k]))
                        a3 += abs(x - np.float64(r[j + 3, k]))
                    out[i, j] = a0
                    out[i, j + 1] = a1
                    out[i, j + 2] = a2
                    out[i, j + 3] = a3
                for j in range(fours, r1):
                    acc = 0.0
                    for k in range(npix):
                        acc += abs(np.float64(q[i, k]) - np.float64(r[j, k]))
                    out[i, j] = acc


def _flat_frames(frames: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(frames)
    if a.ndim == 2:  # one frame
        a = a[None]
    if a.ndim != 3:
        raise ValueError(f"{name} must be (n, H, W) frames, got shape {a.shape}")
    return np.ascontiguousarray(a.reshape(len(a), -1))


def sad_matrix(query: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Sum of absolute grey differences between every query and reference frame, (n_query, n_ref).

    uint8 frames give an exact int32 result (int64 when H * W * 255 would not fit in int32);
    any other dtype (patch-normalised floats) is summed in float64 per pair and returned as
    float32.
    """
    q = _flat_frames(query, "query")
    r = _flat_frames(ref, "ref")
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"query and ref frames differ in size: {query.shape[1:]} and {ref.shape[1:]}")
    if q.dtype == np.uint8 and r.dtype == np.uint8:
        dtype = np.int32 if q.shape[1] * 255 < 2**31 else np.int64
        out = np.empty((len(q), len(r)), dtype=dtype)
        # SAD on grey levels is the memory's L1 scan of uint8 rows: its batched kernel (psadbw's
        # shape, tiles of reference frames), a block of query frames at a time. 3.3x the plain
        # widening loop this file had (2,000 x 2,000 frames of 80x64 on the Zen 3).
        for s in range(0, len(q), _SAD_QUERY_FRAMES):
            kernels.l1_scan_many(r, q[s: s + _SAD_QUERY_FRAMES], out[s: s + _SAD_QUERY_FRAMES])
        return out
    out = np.empty((len(q), len(r)), dtype=np.float32)
    _sad_float(q.astype(np.float32, copy=False), r.astype(np.float32, copy=False), out)
    return out


# --- SeqSLAM ------------------------------------------------------------------------------------


def _enhance_rows(D: np.ndarray, window: int) -> np.ndarray:
    """OpenSeqSLAM's local contrast enhancement along the learnt axis of each row:
    (D[q, r] - mean) / std over D[q, r - window//2 .. r + window//2] (clipped at the route's
    ends), std with ddof = 1 as MATLAB's ``std``; where that std is 0 the value is 0."""
    n_q, n_r = D.shape
    half = window // 2
    # Sums over the window through cumulative sums: O(n_q n_r) whatever the window.
    c1 = np.zeros((n_q, n_r + 1))
    c2 = np.zeros((n_q, n_r + 1))
    np.cumsum(D, axis=1, out=c1[:, 1:])
    np.cumsum(D * D, axis=1, out=c2[:, 1:])
    lo = np.maximum(np.arange(n_r) - half, 0)
    hi = np.minimum(np.arange(n_r) + half + 1, n_r)
    count = (hi - lo).astype(np.float64)
    s1 = c1[:, hi] - c1[:, lo]
    s2 = c2[:, hi] - c2[:, lo]
    mean = s1 / count
    with np.errstate(invalid="ignore", divide="ignore"):
        var = np.maximum(s2 - s1 * mean, 0.0) / (count - 1)
        std = np.sqrt(var)
        # Relative cut: the cumulative sums leave rounding of order eps * |D|^2 in flat windows.
        scale = np.maximum(np.abs(mean), 1.0)
        flat = (count < 2) | (std <= 1e-9 * scale)
        return np.where(flat, 0.0, (D - mean) / np.where(flat, 1.0, std))


def seqslam_velocities(ds: int, v_min: float, v_max: float, n_velocities: int | None) -> np.ndarray:
    """OpenSeqSLAM's velocity set: whole moves over the sequence, ``move_min:move_max`` with
    move = v * ds (0.8, 0.9, ..., 1.2 for ds = 10; 13 velocities for ds = 30); with
    ``n_velocities`` instead ``n_velocities`` values evenly spaced from v_min to v_max."""
    if n_velocities is not None:
        if n_velocities < 1:
            raise ValueError(f"n_velocities must be >= 1, got {n_velocities}")
        return np.linspace(v_min, v_max, n_velocities)
    moves = np.arange(v_min * ds, v_max * ds + 1e-9, 1.0)
    return moves / ds


def seqslam(
    D: np.ndarray,
    *,
    window: int = 10,
    ds: int = 10,
    v_min: float = 0.8,
    v_max: float = 1.2,
    n_velocities: int | None = None,
    return_scores: bool = False,
) -> tuple[np.ndarray, ...]:
    """Causal SeqSLAM on a difference matrix D (n_query, n_ref), lower = more alike.

    Each row is contrast-enhanced over ``window`` learnt frames (:func:`_enhance_rows`); then the
    sequence score of (q, r) is the smallest, over the velocities v, mean of the enhanced D along
    (q - k, r - floor(v k)), k = 0 .. ds - 1, so only the current and past test frames count.
    For q < ds - 1 the line has the q + 1 test frames available. A line that would need a learnt
    frame before the first (r < floor(v (length - 1))) is no candidate: every score is then a mean
    of the same number of terms, so short lines near the route's start cannot win on noise; a
    (q, r) with no candidate velocity scores inf. Returns (best index int64, its score
    float64), plus the (n_query, n_ref) float64 score matrix when ``return_scores`` (rank it with
    :func:`ranked_from_matrix` for top-N). Ties go to the lower reference index.

    Departures from OpenSeqSLAM: its line has ds + 1 points centred on q (k = -ds/2 .. ds/2), so
    it uses future test frames (here: ds points ending at q, as DESIGN.md asks); it also shifts
    DD by its global minimum, which changes no argmin.
    """
    d = _checked_seqslam(D, window, ds, v_min, v_max)
    n_q, n_r = d.shape
    best = np.empty(n_q, dtype=np.int64)
    best_score = np.empty(n_q, dtype=np.float64)
    scores = np.empty((n_q, n_r), dtype=np.float64) if return_scores else None
    for q0, q1, block_best in _seqslam_blocks(d, window, ds, v_min, v_max, n_velocities):
        best[q0:q1] = np.argmin(block_best, axis=1)
        best_score[q0:q1] = block_best[np.arange(q1 - q0), best[q0:q1]]
        if scores is not None:
            scores[q0:q1] = block_best
    return (best, best_score, scores) if return_scores else (best, best_score)


def seqslam_ranked(
    D: np.ndarray,
    n: int,
    *,
    window: int = 10,
    ds: int = 10,
    v_min: float = 0.8,
    v_max: float = 1.2,
    n_velocities: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ranked_from_matrix` of :func:`seqslam`'s score matrix, a (q, r) with no candidate line
    (inf) ranked last as the largest float64: the same (ranked, best score) without the
    (n_query, n_ref) float64 matrices (ranked block by block of queries)."""
    d = _checked_seqslam(D, window, ds, v_min, v_max)
    if not 1 <= n <= d.shape[1]:
        raise ValueError(f"n must be 1 to n_ref = {d.shape[1]}, got {n}")
    ranked = np.empty((d.shape[0], n), dtype=np.int64)
    best = np.empty(d.shape[0], dtype=np.float64)
    big = np.finfo(np.float64).max
    for q0, q1, block_best in _seqslam_blocks(d, window, ds, v_min, v_max, n_velocities):
        ranked[q0:q1], best[q0:q1] = ranked_from_matrix(np.where(np.isfinite(block_best), block_best, big), n)
    return ranked, best


def _checked_seqslam(D: np.ndarray, window: int, ds: int, v_min: float, v_max: float) -> np.ndarray:
    """D as an array (its own dtype: blocks are made float64 one at a time), or ValueError."""
    d = np.asarray(D)
    if d.ndim != 2 or 0 in d.shape:
        raise ValueError(f"D must be a non-empty (n_query, n_ref) matrix, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError("D must be finite")
    if window < 1 or ds < 1 or not 0 <= v_min <= v_max:
        raise ValueError(f"need window >= 1, ds >= 1 and 0 <= v_min <= v_max, got window={window}, "
                         f"ds={ds}, v_min={v_min}, v_max={v_max}")
    return d


def _seqslam_blocks(d: np.ndarray, window: int, ds: int, v_min: float, v_max: float,
                    n_velocities: int | None) -> Iterator[tuple[int, int, np.ndarray]]:
    """(q0, q1, the score rows q0 .. q1 - 1) of causal SeqSLAM on a checked D, one block of
    queries at a time.

    Each block enhances only its own rows and the ds - 1 before them (the contrast enhancement is
    per row, so the values are those of the whole matrix) and converts D to float64 block by
    block: a 10,000 x 10,000 route holds no full-size float64 copy of D."""
    n_q, n_r = d.shape
    velocities = seqslam_velocities(ds, v_min, v_max, n_velocities)
    ks = np.arange(ds)
    # offsets[v, k] = floor(v k): non-decreasing in k, which makes the valid terms a prefix.
    offsets = np.floor(velocities[:, None] * ks[None, :] + 1e-9).astype(np.int64)
    block = max(1, _SEQ_BLOCK_CELLS // n_r)
    r_idx = np.arange(n_r)
    # Per velocity: terms with offset <= r, the same for every block.
    reaches = [np.searchsorted(offsets[v], r_idx, side="right") for v in range(len(velocities))]
    for q0 in range(0, n_q, block):
        q1 = min(n_q, q0 + block)
        h0 = max(0, q0 - (ds - 1))  # the earliest row a line of this block reaches back to
        enhanced = _enhance_rows(np.asarray(d[h0:q1], dtype=np.float64), window)
        q_idx = np.arange(q0, q1)
        block_best = np.full((q1 - q0, n_r), np.inf)
        for v in range(len(velocities)):
            total = np.zeros((q1 - q0, n_r))
            for k in range(ds):
                o = offsets[v, k]
                if k > q1 - 1 or o >= n_r:
                    break  # no query of the block reaches this far back (offsets only grow)
                # total[q, r] += E[q - k, r - o] where both exist (lines left are masked below).
                qa = max(q0, k)
                total[qa - q0:, o:] += enhanced[qa - k - h0:q1 - k - h0, :n_r - o]
            # Each line has min(q + 1, ds) terms; one that would need a learnt frame before the
            # first (offsets[v, length - 1] > r) is no candidate, as OpenSeqSLAM's inf row.
            length = np.minimum(q_idx + 1, ds)
            inside = reaches[v][None, :] >= length[:, None]
            mean = np.where(inside, total / length[:, None], np.inf)
            np.minimum(block_best, mean, out=block_best)
        yield q0, q1, block_best


# --- Hamming ------------------------------------------------------------------------------------


@njit(parallel=True, cache=True)
def _hamming(q, r, out):  # pragma: no cover - compiled
    nq, nr, nw = q.shape[0], r.shape[0], q.shape[1]
    n_qb = (nq + _QUERY_BLOCK - 1) // _QUERY_BLOCK
    for qb in prange(n_qb):
        q0 = qb * _QUERY_BLOCK
        q1 = min(nq, q0 + _QUERY_BLOCK)
        for r0 in range(0, nr, _REF_BLOCK):
            r1 = min(nr, r0 + _REF_BLOCK)
            for i in range(q0, q1):
                for j in range(r0, r1):
                    acc = np.uint64(0)
                    for w in range(nw):
                        acc += popcount64(q[i, w] ^ r[j, w])
                    out[i, j] = acc


def _as_words(codes: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(codes)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be (n, words) packed codes, got shape {a.shape}")
    if a.dtype == np.uint64:
        return np.ascontiguousarray(a)
    if a.dtype == np.uint8:  # packed bytes: zero-pad to whole words, which adds no differences
        pad = (-a.shape[1]) % 8
        a = np.pad(a, ((0, 0), (0, pad))) if pad else a
        return np.ascontiguousarray(a).view(np.uint64)
    raise ValueError(f"{name} must be packed uint64 or uint8 codes, got {a.dtype}")


def hamming_matrix(query_packed: np.ndarray, ref_packed: np.ndarray) -> np.ndarray:
    """Exact Hamming distances between packed codes (uint64 words or uint8 bytes, as
    ``np.packbits`` gives), (n_query, n_ref) int32 (int64 past 2**31 - 1 bits)."""
    q = _as_words(query_packed, "query_packed")
    r = _as_words(ref_packed, "ref_packed")
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"query and ref codes differ in length: {q.shape[1]} and {r.shape[1]} words")
    dtype = np.int32 if q.shape[1] * 64 < 2**31 else np.int64
    out = np.empty((len(q), len(r)), dtype=dtype)
    _hamming(q, r, out)
    return out


# --- ranking ------------------------------------------------------------------------------------


def ranked_from_matrix(D: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The n best (lowest) reference indices per query, best first, ties broken by the lower
    index; returns (ranked (n_query, n) int64, best score per query as D's dtype)."""
    d = np.asarray(D)
    if d.ndim != 2 or d.shape[1] == 0:
        raise ValueError(f"D must be (n_query, n_ref) with n_ref >= 1, got shape {d.shape}")
    if not 1 <= n <= d.shape[1]:
        raise ValueError(f"n must be 1 to n_ref = {d.shape[1]}, got {n}")
    if d.dtype.kind == "f" and np.isnan(d).any():
        raise ValueError("D must not contain NaN")
    n_q = len(d)
    if n == d.shape[1]:
        ranked = np.argsort(d, axis=1, kind="stable").astype(np.int64)
        return ranked, d[np.arange(n_q), ranked[:, 0]]
    # The n-th smallest value per row; take every index strictly below it and, of those equal to
    # it, the lowest-indexed ones to fill n. Selected indices come out ascending per row, so a
    # stable sort by value then breaks ties by the lower index.
    kth = np.partition(d, n - 1, axis=1)[:, n - 1 : n]
    less = d < kth
    equal = d == kth
    need = n - less.sum(axis=1, keepdims=True)
    chosen = less | (equal & (np.cumsum(equal, axis=1) <= need))
    cols = np.nonzero(chosen)[1].reshape(n_q, n)
    vals = np.take_along_axis(d, cols, axis=1)
    order = np.argsort(vals, axis=1, kind="stable")
    ranked = np.take_along_axis(cols, order, axis=1).astype(np.int64)
    return ranked, d[np.arange(n_q), ranked[:, 0]]
