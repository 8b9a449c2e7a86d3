"""Kernels every path shares: the float64 L1 scan, thresholds, activation, bit unpacking, the
int8 counter sums; and the loops made per distance or vector width (``make_sums4``: the 4-query
word sums of Hamming's and Jaeckel's distances; ``make_saturating_step``: the counter write).

The float64 L1 scan has one path: summed in order, so every machine gives the same rounding (a
vectorised sum would reorder the additions and change the last bits). Activation works on
distances already computed, so it does not depend on how they were counted.

Reading a block of queries at once (sdm.SDM.read / read_many): activation, then the read-out of
the activated locations that hold data (drivers.make_read_outs). Per query in Python this cost
as much as a third of the batched scan (np.flatnonzero, argsort, a kernel call and temporaries
per query, one thread); here a whole block goes through one call, on all threads for large
blocks.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from sdmtool.memory.kernels.factory import kernel
from sdmtool.memory.kernels.intrinsics import (
    default_vector_width,
    popcount64,
    store_word_bits,
    vector_width_512,
)
from sdmtool.memory.kernels.tuning import INT16_FLUSH_ROWS


def make_sums4(name: str, word_count, width_hint=default_vector_width):
    """``sums4(a, b, q0, q1, q2, q3, start)``: for four queries q_k, the uint64 sums over words
    w >= start of ``word_count(a[w], b[w], q_k[w])``. Each word of a row (and of its companion
    ``b``: a mask, or the row again) is loaded once for the four queries. ``width_hint``: a
    no-op call that may set the loop's vector width (:func:`vector_width_512`)."""
    @kernel(name)
    def sums4(a, b, q0, q1, q2, q3, start):
        width_hint()
        s0 = s1 = s2 = s3 = np.uint64(0)
        for w in range(start, a.shape[0]):
            x = a[w]
            y = b[w]
            s0 += word_count(x, y, q0[w])
            s1 += word_count(x, y, q1[w])
            s2 += word_count(x, y, q2[w])
            s3 += word_count(x, y, q3[w])
        return s0, s1, s2, s3

    return sums4


@kernel()
def xor_count(x, _same, q):
    """Hamming's word distance (the second word is the row's own, unused)."""
    return popcount64(x ^ q)


@kernel()
def masked_xor_count(values, mask, q):
    """The selected coordinates where ``q`` differs from ``values``: Jaeckel's distance."""
    return popcount64((q ^ values) & mask)


_hamming_sums4 = make_sums4("hamming_sums4", xor_count)


@kernel(inline="always")  # inlined where it is called: no call layer of its own
def hamming4_words(a, q0, q1, q2, q3, start):
    """The Hamming distances of a[start:] to q0[start:] ... q3[start:] (uint64 sums): the words
    a path's 4-query row function leaves after its last whole step (from 0: the whole row)."""
    return _hamming_sums4(a, a, q0, q1, q2, q3, start)


@kernel()
def _add_int8_row(acc, row):
    vector_width_512()
    for j in range(row.shape[0]):
        acc[j] += row[j]


@kernel()
def _add_int8_rows4(acc, r0, r1, r2, r3):
    # Four rows per pass over the int16 sums: a quarter of the loads and stores of acc.
    vector_width_512()
    for j in range(acc.shape[0]):
        acc[j] += (np.int16(r0[j]) + np.int16(r1[j])) + (np.int16(r2[j]) + np.int16(r3[j]))


@kernel()
def _flush_int16(total, acc):
    vector_width_512()
    for j in range(acc.shape[0]):
        total[j] += acc[j]
        acc[j] = 0


@kernel()
def sum_counter_rows(counters, rows, total):
    """total[j] = sum of counters[r, j] over r in rows (int8 in, int16 partial sums, int32 out).

    One kernel for every path: LLVM vectorises these loops for any CPU (the 512-bit hint is a
    no-op where vectors are narrower), and no path needs a popcount here."""
    acc = np.zeros(counters.shape[1], dtype=np.int16)
    n = rows.shape[0]
    for start in range(0, n, INT16_FLUSH_ROWS):
        stop = min(n, start + INT16_FLUSH_ROWS)
        k = start
        while k + 4 <= stop:
            _add_int8_rows4(acc, counters[rows[k]], counters[rows[k + 1]],
                            counters[rows[k + 2]], counters[rows[k + 3]])
            k += 4
        for r in range(k, stop):
            _add_int8_row(acc, counters[rows[r]])
        _flush_int16(total, acc)


def make_saturating_step(path: str, width_hint=default_vector_width):
    """``step(row, signs, low, high)``: row[j] += signs[j] (+-1), kept within [low, high].
    ``width_hint``: as for :func:`make_sums4`."""
    @kernel(f"{path}_saturating_step")
    def saturating_step(row, signs, low, high):
        # int8 lanes throughout (5x faster than widening to int16 and clamping): the step is
        # +-1, so saturating means keeping the value when it already sits on the bound it moves
        # toward.
        width_hint()
        for j in range(row.shape[0]):
            v = row[j]
            s = signs[j]
            stepped = np.int8(v + s)
            keep = (s > 0 and v >= high) or (s < 0 and v <= low)
            row[j] = v if keep else stepped

    return saturating_step


@kernel()
def _row_l1_float(a, q):
    total = 0.0
    for w in range(a.shape[0]):
        total += abs(a[w] - q[w])
    return total


@kernel()
def l1_scan_float(addresses, query, out):
    """out[i] = sum |addresses[i] - query| over float64 rows (one thread).

    One path only: summed in order, so every machine gives the same rounding (a vectorised
    sum would reorder the additions and change the last bits).
    """
    for i in range(addresses.shape[0]):
        out[i] = _row_l1_float(addresses[i], query)


@kernel(parallel=True)
def l1_scan_float_parallel(addresses, query, out):
    for i in prange(addresses.shape[0]):
        out[i] = _row_l1_float(addresses[i], query)


@kernel()
def threshold_sums(sums, n_rows, tie_bits, out):
    """out[j] = 1 where 2 * sums[j] > n_rows, 0 where below, tie_bits[j] where equal.

    Bits pass column counts and the number of rows (more than half -> 1); counters pass their
    column sums with n_rows = 0 (the sign).
    """
    n = np.int32(n_rows)
    for j in range(out.shape[0]):
        v = np.int32(2) * sums[j] - n
        out[j] = np.uint8(v > 0) | (np.uint8(v == 0) & tie_bits[j])  # branch-free: vectorises


@kernel()
def _count_within(d, radius, writes):
    # (locations within the radius, slots the query needs: those of them that hold data, or 1
    # for the fallback row).
    n_in = 0
    n_held = 0
    for i in range(d.shape[0]):
        inside = d[i] <= radius
        n_in += inside
        n_held += inside & (writes[i] > 0)
    return n_in, max(n_held, 1)


@kernel()
def _activate_one(d, radius, n_in, limit, writes, held):
    """One query: the first ``limit`` of its ``n_in`` locations within ``radius``, nearest
    first (ties: lower index first), that hold data go to ``held``; none: the nearest location
    that holds data (ties: lower index). Returns (number held, number activated, fallback)."""
    n = d.shape[0]
    within = np.empty(n_in, dtype=np.int64)
    k = 0
    for i in range(n):
        if d[i] <= radius:
            within[k] = i
            k += 1
    order = np.argsort(d[within], kind="mergesort")  # stable: equal distances by index
    n_active = min(n_in, limit)
    n_held = 0
    for o in range(n_active):
        i = within[order[o]]
        if writes[i] > 0:
            held[n_held] = i
            n_held += 1
    if n_held:
        return n_held, n_active, False
    best = -1
    for i in range(n):
        # NaN distances lose against any number (as in np.partition).
        if writes[i] > 0 and (best < 0 or d[i] < d[best] or (d[best] != d[best]
                                                               and d[i] == d[i])):
            best = i
    held[0] = best
    return 1, n_active, True


@kernel()
def _activation_outputs(starts):
    # held (room for all queries, from the slot offsets ``starts``), n_held, n_active, fallback.
    m = starts.shape[0] - 1
    return (np.empty(starts[m], dtype=np.int64), np.empty(m, dtype=np.int64),
            np.empty(m, dtype=np.int64), np.empty(m, dtype=np.bool_))


@kernel()
def activate_many(d, radii, limit, writes):
    """Activation for each row j of the (m, n) distance block ``d``: within ``radii[j]``, at
    most ``limit`` of them. The caller makes sure some location holds data.

    Returns (held, starts, n_held, n_active, fallback): query j's locations that hold data are
    ``held[starts[j]: starts[j] + n_held[j]]`` (see :func:`_activate_one`)."""
    m = d.shape[0]
    n_in = np.empty(m, dtype=np.int64)
    starts = np.zeros(m + 1, dtype=np.int64)
    for j in range(m):
        n_in[j], room = _count_within(d[j], radii[j], writes)
        starts[j + 1] = starts[j] + room
    held, n_held, n_active, fallback = _activation_outputs(starts)
    for j in range(m):
        n_held[j], n_active[j], fallback[j] = _activate_one(
            d[j], radii[j], n_in[j], limit, writes, held[starts[j]: starts[j + 1]])
    return held, starts[:m], n_held, n_active, fallback


@kernel(parallel=True)
def activate_many_parallel(d, radii, limit, writes):
    """As :func:`activate_many`, queries split over the threads."""
    m = d.shape[0]
    n_in = np.empty(m, dtype=np.int64)
    room = np.empty(m, dtype=np.int64)
    for j in prange(m):
        n_in[j], room[j] = _count_within(d[j], radii[j], writes)
    starts = np.zeros(m + 1, dtype=np.int64)
    starts[1:] = np.cumsum(room)
    held, n_held, n_active, fallback = _activation_outputs(starts)
    for j in prange(m):
        n_held[j], n_active[j], fallback[j] = _activate_one(
            d[j], radii[j], n_in[j], limit, writes, held[starts[j]: starts[j + 1]])
    return held, starts[:m], n_held, n_active, fallback


@kernel()
def unpack_bits(packed_row, out):
    # out[b] = bit b of the packed row (little bit order), out.shape[0] bits: 64 at a time,
    # the rest bit by bit.
    n_words = min(out.shape[0] // 64, packed_row.shape[0] // 8)
    for w in range(n_words):
        store_word_bits(out, packed_row, w)
    for b in range(64 * n_words, out.shape[0]):
        out[b] = (packed_row[b >> 3] >> np.uint8(b & 7)) & np.uint8(1)
