"""The ``avx2`` path: the vector path with a popcount of its own for the Hamming scans.

For x86-64 CPUs without VPOPCNTDQ (AVX2 only: AMD Zen 1 to 3, Intel Haswell to Comet Lake).
LLVM's vectorised ctpop there is a nibble lookup widened with vpsadbw at every vector; the scans
here count bytes over 31 vectors before widening (:func:`nibble_hamming`) in single scans, and
add 16 vectors at a time in carry-save adders (:func:`harley_seal_hamming4`, 1 row x 4 queries
per step) in batched scans. The other kernels (counters, bit read-outs, the L1 scan) are the
vector path's own: LLVM's AVX2 code for them has no popcount to replace. Generic LLVM IR, so it compiles and
gives the same distances on every CPU; it is fast where vpshufb is.
"""

from __future__ import annotations

import numpy as np

from sdmtool.memory.kernels import drivers, vector
from sdmtool.memory.kernels.common import hamming4_words
from sdmtool.memory.kernels.factory import kernel
from sdmtool.memory.kernels.intrinsics import (
    WORDS_PER_VECTOR,
    harley_seal_hamming4,
    nibble_hamming,
    popcount64,
)
from sdmtool.memory.kernels.tuning import VECTOR_TILE_ROWS


@kernel()
def _row_hamming(a, q):
    total = nibble_hamming(a, q)
    for w in range(a.shape[0] - a.shape[0] % WORDS_PER_VECTOR, a.shape[0]):
        total += np.int64(popcount64(a[w] ^ q[w]))  # the words after the last whole vector
    return total


@kernel()
def _row_hamming4(a, q0, q1, q2, q3):
    d0, d1, d2, d3 = harley_seal_hamming4(a, q0, q1, q2, q3)
    # The words after the last whole vector.
    t0, t1, t2, t3 = hamming4_words(a, q0, q1, q2, q3, a.shape[0] - a.shape[0] % WORDS_PER_VECTOR)
    return d0 + np.int64(t0), d1 + np.int64(t1), d2 + np.int64(t2), d3 + np.int64(t3)


_scan_rows = drivers.make_scan_rows("avx2", _row_hamming)
_hamming_tile = drivers.make_query_tile("avx2", _row_hamming, _row_hamming4)

KERNELS = vector.KERNELS._replace(
    **dict(zip(("hamming_scan", "hamming_scan_parallel"),
               drivers.make_single_scan("avx2", _scan_rows), strict=True)),
    **dict(zip(("hamming_scan_many", "hamming_scan_many_parallel"),
               drivers.make_batched_scan("avx2", _hamming_tile, VECTOR_TILE_ROWS), strict=True)))
