"""The ``scalar`` path (tuned on an AVX2-only AMD Zen 1).

The Hamming loops run scalar ``popcnt`` (LLVM's ctpop through :func:`scalar_only`), kept out of
LLVM's AVX2 vectorisation, which was slower on Zen 1 (256-bit operations split in two); the
batched scan compares 1 row with 4 queries per step. Bit sums are plain loops; the counter
sums and the counter write are common.py's, shared by every path (the write without the
512-bit hint).
"""

from __future__ import annotations

import numpy as np

from sdmtool.memory.kernels import drivers
from sdmtool.memory.kernels.common import (
    hamming4_words,
    make_saturating_step,
    sum_counter_rows,
    threshold_sums,
)
from sdmtool.memory.kernels.factory import kernel
from sdmtool.memory.kernels.intrinsics import popcount64, scalar_only
from sdmtool.memory.kernels.tuning import TILE_ROWS


@kernel()
def _row_hamming(a, q):
    # 4 words per step into two sums: fewer loop instructions per popcnt, shorter add chains.
    s0 = np.uint64(0)
    s1 = np.uint64(0)
    n = a.shape[0]
    full = n - n % 4
    for w in range(0, full, 4):
        s0 += popcount64(scalar_only(a[w] ^ q[w])) + popcount64(scalar_only(a[w + 1] ^ q[w + 1]))
        s1 += popcount64(scalar_only(a[w + 2] ^ q[w + 2])) + popcount64(scalar_only(a[w + 3] ^ q[w + 3]))
    for w in range(full, n):
        s0 += popcount64(a[w] ^ q[w])
    return np.int64(s0 + s1)


@kernel()
def _row_hamming4(a, q0, q1, q2, q3):
    # Each address word is loaded once for four queries; 2 words per step (more would run out
    # of the 16 general registers: 4 sums, 5 row pointers, the index).
    s0 = np.uint64(0)
    s1 = np.uint64(0)
    s2 = np.uint64(0)
    s3 = np.uint64(0)
    n = a.shape[0]
    full = n - n % 2
    for w in range(0, full, 2):
        x = a[w]
        y = a[w + 1]
        s0 += popcount64(scalar_only(x ^ q0[w])) + popcount64(scalar_only(y ^ q0[w + 1]))
        s1 += popcount64(scalar_only(x ^ q1[w])) + popcount64(scalar_only(y ^ q1[w + 1]))
        s2 += popcount64(scalar_only(x ^ q2[w])) + popcount64(scalar_only(y ^ q2[w + 1]))
        s3 += popcount64(scalar_only(x ^ q3[w])) + popcount64(scalar_only(y ^ q3[w + 1]))
    t0, t1, t2, t3 = hamming4_words(a, q0, q1, q2, q3, full)
    return np.int64(s0 + t0), np.int64(s1 + t1), np.int64(s2 + t2), np.int64(s3 + t3)


_scan_rows = drivers.make_scan_rows("scalar", _row_hamming)


@kernel()
def _hamming_tile(addresses, queries, out, start, stop):
    n_q = queries.shape[0]
    full = n_q - n_q % 4
    for i in range(start, stop):
        row = addresses[i]
        for j in range(0, full, 4):
            d0, d1, d2, d3 = _row_hamming4(row, queries[j], queries[j + 1], queries[j + 2],
                                           queries[j + 3])
            out[j, i] = d0
            out[j + 1, i] = d1
            out[j + 2, i] = d2
            out[j + 3, i] = d3
        for j in range(full, n_q):
            out[j, i] = _row_hamming(row, queries[j])


@kernel()
def _row_l1_uint8(a, q):
    total = 0
    for w in range(a.shape[0]):
        d = np.int32(a[w]) - np.int32(q[w])
        total += abs(d)
    return total


_saturating_step = make_saturating_step("scalar")


_REPLICATE = np.uint64(0x0101010101010101)
_BIT_OF_BYTE = np.uint64(0x8040201008040201)  # byte i keeps bit i
_LOW7 = np.uint64(0x7F7F7F7F7F7F7F7F)
_HIGH = np.uint64(0x8080808080808080)
_S7 = np.uint64(7)


@kernel()
def _add_packed_row(acc, row):
    # Spread the 8 bits of each byte into 8 byte lanes (bit i -> 0/1 in byte i) and add them,
    # so one uint64 add counts 8 bits; no table, so LLVM can vectorise it.
    for j in range(row.shape[0]):
        x = (np.uint64(row[j]) * _REPLICATE) & _BIT_OF_BYTE
        acc[j] += ((x + _LOW7) & _HIGH) >> _S7


@kernel()
def _flush_lanes(total, acc):
    for j in range(acc.shape[0]):
        v = acc[j]
        for i in range(8):
            total[8 * j + i] += np.int32((v >> np.uint64(8 * i)) & np.uint64(0xFF))
        acc[j] = np.uint64(0)


@kernel()
def sum_packed_bit_rows(packed, rows, total):
    """total[b] = number of rows r in rows whose packed bit b is set (little bit order).

    Eight byte-wide counters live in one uint64 per data byte; they are flushed every 255 rows
    before a lane could overflow. ``total`` has 8 * packed.shape[1] entries.
    """
    acc = np.zeros(packed.shape[1], dtype=np.uint64)
    for start in range(0, rows.shape[0], 255):
        for k in range(start, min(rows.shape[0], start + 255)):
            _add_packed_row(acc, packed[rows[k]])
        _flush_lanes(total, acc)


@kernel()
def _bits_read_out(data, rows, tie_bits, out):
    counts = np.zeros(8 * data.shape[1], dtype=np.int32)
    sum_packed_bit_rows(data, rows, counts)
    threshold_sums(counts, rows.shape[0], tie_bits, out)


KERNELS = drivers.path_kernels(
    "scalar", scan_rows=_scan_rows, hamming_tile=_hamming_tile, tile_rows=TILE_ROWS,
    row_l1_uint8=_row_l1_uint8, saturating_step=_saturating_step,
    sum_counter_rows=sum_counter_rows, sum_packed_bit_rows=sum_packed_bit_rows,
    bits_read_out=_bits_read_out)
