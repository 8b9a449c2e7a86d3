"""Numba kernels of Jaeckel's designs: masked Hamming scans on packed uint64 words.

The distance of a cue to a location with selected coordinates ``mask`` and values ``values`` is
``popcount((cue ^ values) & mask)``: the selected coordinates the cue mismatches (hyperplane:
values = mask, so the coordinates where the cue has a 0). Batched scans go tile by tile over
the locations with four cues per step, so each location's two rows are read once per batch.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from sdmtool.memory.kernels import use_threads
from sdmtool.memory.kernels.common import make_sums4, masked_xor_count
from sdmtool.memory.kernels.factory import kernel

TILE_ROWS = 32  # locations per tile: their rows stay in L1/L2 while the batch passes over them

_masked_sums4 = make_sums4("masked_sums4", masked_xor_count)


@kernel()
def _masked1(v, m, q):
    s = np.uint64(0)
    for w in range(v.shape[0]):
        s += masked_xor_count(v[w], m[w], q[w])
    return np.int64(s)


@kernel()
def _tile(values, masks, queries, out, start, stop):
    n_q = queries.shape[0]
    full = n_q - n_q % 4
    for i in range(start, stop):
        v = values[i]
        m = masks[i]
        for j in range(0, full, 4):
            d0, d1, d2, d3 = _masked_sums4(v, m, queries[j], queries[j + 1], queries[j + 2], queries[j + 3], 0)
            out[j, i] = np.int64(d0)
            out[j + 1, i] = np.int64(d1)
            out[j + 2, i] = np.int64(d2)
            out[j + 3, i] = np.int64(d3)
        for j in range(full, n_q):
            out[j, i] = _masked1(v, m, queries[j])


@kernel()
def masked_scan_many(values, masks, queries, out):
    """out[j, i] = popcount((queries[j] ^ values[i]) & masks[i]); one thread."""
    n = values.shape[0]
    for start in range(0, n, TILE_ROWS):
        _tile(values, masks, queries, out, start, min(n, start + TILE_ROWS))


@kernel(parallel=True)
def masked_scan_many_parallel(values, masks, queries, out):
    """As :func:`masked_scan_many`, tiles split over the threads."""
    n = values.shape[0]
    n_tiles = (n + TILE_ROWS - 1) // TILE_ROWS
    for t in prange(n_tiles):
        _tile(values, masks, queries, out, t * TILE_ROWS, min(n, (t + 1) * TILE_ROWS))


def masked_scan(values: np.ndarray, masks: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(n_queries, n_locations) int64 masked distances; threads for large scans (the same
    threshold as the Hamming kernels: 2 words per location and query)."""
    out = np.empty((queries.shape[0], values.shape[0]), dtype=np.int64)
    if values.shape[0] == 0 or queries.shape[0] == 0:
        return out
    scan = masked_scan_many_parallel if use_threads(2 * values.size * queries.shape[0]) else masked_scan_many
    scan(values, masks, np.ascontiguousarray(queries), out)
    return out
