"""The ``vector`` path (for CPUs with a vector popcount: AVX-512 VPOPCNTDQ, NEON ``cnt``).

Plain loops that LLVM vectorises, on 512-bit registers where the CPU has them (see
:func:`vector_width_512`): the batched scan holds 4 queries and 4 address rows per step, single
scans prefetch the next row, the uint8 L1 scan takes the shape LLVM turns into ``psadbw``,
counter and bit sums add several rows per pass (measurements: docs/memory.md; the counter sums
are common.py's, one kernel for every path).
"""

from __future__ import annotations

import numpy as np

from sdmtool.memory.kernels import drivers
from sdmtool.memory.kernels.common import (
    make_saturating_step,
    make_sums4,
    sum_counter_rows,
    threshold_sums,
    xor_count,
)
from sdmtool.memory.kernels.factory import kernel
from sdmtool.memory.kernels.intrinsics import (
    add_abs_diff,
    add_word_bits,
    add_word_bits4,
    popcount64,
    prefetch,
    vector_width_512,
)
from sdmtool.memory.kernels.tuning import (
    L1_CHUNK,
    PREFETCH_WORDS,
    VECTOR_TILE_ROWS,
)


@kernel()
def _row_hamming(a, q):
    vector_width_512()
    s = np.uint64(0)
    for w in range(a.shape[0]):
        s += popcount64(a[w] ^ q[w])
    return np.int64(s)


_hamming_sums4 = make_sums4("vector_hamming_sums4", xor_count, vector_width_512)


@kernel(inline="always")  # inlined where it is called: no call layer of its own
def _row_hamming4(a, q0, q1, q2, q3):
    s0, s1, s2, s3 = _hamming_sums4(a, a, q0, q1, q2, q3, 0)
    return np.int64(s0), np.int64(s1), np.int64(s2), np.int64(s3)


@kernel()
def _rows4_hamming4(a0, a1, a2, a3, q0, q1, q2, q3):
    # Four address rows against four queries: each vector loaded serves four xor + popcount +
    # add, so the L1 cache delivers 8 loads per 16 (24 of the 32 vector registers in use).
    vector_width_512()
    s00 = s01 = s02 = s03 = np.uint64(0)
    s10 = s11 = s12 = s13 = np.uint64(0)
    s20 = s21 = s22 = s23 = np.uint64(0)
    s30 = s31 = s32 = s33 = np.uint64(0)
    for w in range(a0.shape[0]):
        x0 = a0[w]
        x1 = a1[w]
        x2 = a2[w]
        x3 = a3[w]
        u0 = q0[w]
        u1 = q1[w]
        u2 = q2[w]
        u3 = q3[w]
        s00 += popcount64(x0 ^ u0)
        s01 += popcount64(x0 ^ u1)
        s02 += popcount64(x0 ^ u2)
        s03 += popcount64(x0 ^ u3)
        s10 += popcount64(x1 ^ u0)
        s11 += popcount64(x1 ^ u1)
        s12 += popcount64(x1 ^ u2)
        s13 += popcount64(x1 ^ u3)
        s20 += popcount64(x2 ^ u0)
        s21 += popcount64(x2 ^ u1)
        s22 += popcount64(x2 ^ u2)
        s23 += popcount64(x2 ^ u3)
        s30 += popcount64(x3 ^ u0)
        s31 += popcount64(x3 ^ u1)
        s32 += popcount64(x3 ^ u2)
        s33 += popcount64(x3 ^ u3)
    return (np.int64(s00), np.int64(s01), np.int64(s02), np.int64(s03),
            np.int64(s10), np.int64(s11), np.int64(s12), np.int64(s13),
            np.int64(s20), np.int64(s21), np.int64(s22), np.int64(s23),
            np.int64(s30), np.int64(s31), np.int64(s32), np.int64(s33))


@kernel()
def _prefetch_words(row, start, stop):
    for w in range(start, stop, 8):  # one request per 64-byte line
        prefetch(row, w)


@kernel()
def _scan_rows(addresses, query, out, start, stop):
    # A single query streams the rows from DRAM; the hardware prefetcher alone left the scan at
    # 1.35-1.45x the read-only bound. Each PREFETCH_WORDS words of row i are compared after
    # asking for the same words of row i + 1, so the requests run just ahead of the loads
    # (1.21-1.28x with 256 words; 64 was worse than nothing, 128 and 512 a little slower; a
    # whole row asked for at once was 1.3x at D = 41,064, no better than nothing at D = 82,024:
    # docs/memory.md).
    n = addresses.shape[0]
    words = addresses.shape[1]
    for i in range(start, stop):
        total = 0
        for w in range(0, words, PREFETCH_WORDS):
            end = min(words, w + PREFETCH_WORDS)
            if i + 1 < n:
                _prefetch_words(addresses[i + 1], w, end)
            total += _row_hamming(addresses[i, w:end], query[w:end])
        out[i] = total


_query_tile = drivers.make_query_tile("vector", _row_hamming, _row_hamming4)


@kernel()
def _hamming_tile(addresses, queries, out, start, stop):
    # Queries outermost: four queries stay in L1 while the tile's rows stream past from L2, four
    # at a time; the tile itself came from DRAM once.
    n_q = queries.shape[0]
    full_q = n_q - n_q % 4
    full_stop = stop - (stop - start) % 4
    for j in range(0, full_q, 4):
        q0 = queries[j]
        q1 = queries[j + 1]
        q2 = queries[j + 2]
        q3 = queries[j + 3]
        for i in range(start, full_stop, 4):
            d = _rows4_hamming4(addresses[i], addresses[i + 1], addresses[i + 2],
                                       addresses[i + 3], q0, q1, q2, q3)
            for r in range(4):
                out[j, i + r] = d[4 * r]
                out[j + 1, i + r] = d[4 * r + 1]
                out[j + 2, i + r] = d[4 * r + 2]
                out[j + 3, i + r] = d[4 * r + 3]
    # The queries left over against the 4-row blocks, then every query against the rows left.
    _query_tile(addresses, queries[full_q:], out[full_q:], start, full_stop)
    _query_tile(addresses, queries, out, full_stop, stop)


@kernel()
def _l1_uint8_chunk(a, q):
    vector_width_512()
    total = np.int32(0)
    for w in range(a.shape[0]):
        total = add_abs_diff(total, a[w], q[w])
    return total


@kernel()
def _row_l1_uint8(a, q):
    # int32 sums (what psadbw needs) over chunks short enough never to overflow.
    total = 0
    n = a.shape[0]
    for start in range(0, n, L1_CHUNK):
        stop = min(n, start + L1_CHUNK)
        total += _l1_uint8_chunk(a[start:stop], q[start:stop])
    return total


_saturating_step = make_saturating_step("vector", vector_width_512)


@kernel()
def _aligned_zeros(n):
    # uint8 zeros starting on a 64-byte boundary: each 512-bit store then stays in one cache
    # line (split stores made the bit counting 35 % slower).
    buffer = np.zeros(n + 64, dtype=np.uint8)
    start = (-buffer.ctypes.data) % 64
    return buffer[start: start + n]


@kernel()
def _add_tail_bits(counts, row, first_byte):
    # The bytes after the last whole uint64 of a row, bit by bit.
    for m in range(first_byte, row.shape[0]):
        x = row[m]
        for i in range(8):
            counts[8 * m + i] += (x >> np.uint8(i)) & np.uint8(1)


@kernel()
def _count_bit_rows(packed, rows, counts):
    """counts[b] += number of rows r in rows (at most 255) whose packed bit b is set; uint8
    counts in bit order, 8 * packed.shape[1] of them: each 64 bits of a row become 64 byte
    lanes of 0/1 added to the counts, four rows per pass (asking for the next rows ahead with
    :func:`_prefetch_words` made it slower)."""
    n_words = packed.shape[1] // 8
    n = rows.shape[0]
    full = n - n % 4
    for k in range(0, full, 4):
        r0 = packed[rows[k]]
        r1 = packed[rows[k + 1]]
        r2 = packed[rows[k + 2]]
        r3 = packed[rows[k + 3]]
        for w in range(n_words):
            add_word_bits4(counts, r0, r1, r2, r3, w)
    for k in range(full, n):
        row = packed[rows[k]]
        for w in range(n_words):
            add_word_bits(counts, row, w)
    for k in range(n):
        _add_tail_bits(counts, packed[rows[k]], 8 * n_words)


@kernel()
def sum_packed_bit_rows(packed, rows, total):
    """total[b] = number of rows r in rows whose packed bit b is set (little bit order).

    uint8 counts in bit order (see :func:`_count_bit_rows`), added to ``total`` every
    255 rows before a count could overflow. ``total`` has 8 * packed.shape[1] entries.
    """
    counts = _aligned_zeros(8 * packed.shape[1])
    for start in range(0, rows.shape[0], 255):
        _count_bit_rows(packed, rows[start: start + 255], counts)
        for b in range(counts.shape[0]):
            total[b] += counts[b]
            counts[b] = 0


@kernel()
def _bits_read_out(data, rows, tie_bits, out):
    # Up to 255 rows: the uint8 counts are thresholded as they are (2 c > n is c > n // 2,
    # 2 c == n is n even and c == n // 2), no int32 sums.
    n = rows.shape[0]
    if n > 255:
        counts = np.zeros(8 * data.shape[1], dtype=np.int32)
        sum_packed_bit_rows(data, rows, counts)
        threshold_sums(counts, n, tie_bits, out)
        return
    counts8 = _aligned_zeros(8 * data.shape[1])
    _count_bit_rows(data, rows, counts8)
    half = np.uint8(n // 2)
    even = np.uint8(1 - n % 2)
    for b in range(out.shape[0]):
        c = counts8[b]
        out[b] = (c > half) | ((c == half) & (even & tie_bits[b]) != 0)


KERNELS = drivers.path_kernels(
    "vector", scan_rows=_scan_rows, hamming_tile=_hamming_tile, tile_rows=VECTOR_TILE_ROWS,
    row_l1_uint8=_row_l1_uint8, saturating_step=_saturating_step,
    sum_counter_rows=sum_counter_rows, sum_packed_bit_rows=sum_packed_bit_rows,
    bits_read_out=_bits_read_out)
