"""The drivers every path shares, made per path by kernel factories.

A driver walks rows, tiles or queries and calls its path's per-row function; only that function
differs between paths. Each ``make_*`` returns kernels compiled for one path under names of
their own (``scalar_hamming_scan`` ...), each cached on disk (see factory.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from sdmtool.memory.kernels.common import threshold_sums, unpack_bits
from sdmtool.memory.kernels.factory import kernel
from sdmtool.memory.kernels.tuning import TILE_ROWS


class Kernels(NamedTuple):
    """One path's kernels, under the names the rest of the package calls."""

    hamming_scan: object
    hamming_scan_parallel: object
    hamming_scan_many: object
    hamming_scan_many_parallel: object
    l1_scan_uint8: object
    l1_scan_uint8_parallel: object
    l1_scan_many_uint8: object
    l1_scan_many_uint8_parallel: object
    sum_counter_rows: object
    write_counters: object
    sum_packed_bit_rows: object
    bits_read_outs: object
    bits_read_outs_parallel: object
    counters_read_outs: object
    counters_read_outs_parallel: object


def make_scan_rows(path: str, row_hamming):
    """``scan_rows(addresses, query, out, start, stop)``: out[i] = ``row_hamming`` of row i."""
    @kernel(f"{path}_scan_rows")
    def scan_rows(addresses, query, out, start, stop):
        for i in range(start, stop):
            out[i] = row_hamming(addresses[i], query)

    return scan_rows


def make_query_tile(path: str, row_hamming, row_hamming4):
    """``tile(addresses, queries, out, start, stop)``: out[j, i] for rows start to stop, queries
    outermost (four queries stay in L1 while the tile's rows stream past from L2), 1 row x 4
    queries per step by ``row_hamming4``, the queries left over by ``row_hamming``."""
    @kernel(f"{path}_query_tile")
    def query_tile(addresses, queries, out, start, stop):
        n_q = queries.shape[0]
        full_q = n_q - n_q % 4
        for j in range(0, full_q, 4):
            q0 = queries[j]
            q1 = queries[j + 1]
            q2 = queries[j + 2]
            q3 = queries[j + 3]
            for i in range(start, stop):
                d0, d1, d2, d3 = row_hamming4(addresses[i], q0, q1, q2, q3)
                out[j, i] = d0
                out[j + 1, i] = d1
                out[j + 2, i] = d2
                out[j + 3, i] = d3
        for j in range(full_q, n_q):
            for i in range(start, stop):
                out[j, i] = row_hamming(addresses[i], queries[j])

    return query_tile


def _tiled(path: str, name: str, tile, tile_rows: int) -> tuple:
    """A serial and a parallel kernel that run ``tile(addresses, q, out, start, stop)`` over
    tiles of ``tile_rows`` rows, in order or split over the threads."""
    @kernel(f"{path}_{name}")
    def serial(addresses, q, out):
        n = addresses.shape[0]
        for start in range(0, n, tile_rows):
            tile(addresses, q, out, start, min(n, start + tile_rows))

    @kernel(f"{path}_{name}_parallel", parallel=True)
    def parallel(addresses, q, out):
        n = addresses.shape[0]
        n_tiles = (n + tile_rows - 1) // tile_rows
        for t in prange(n_tiles):
            tile(addresses, q, out, t * tile_rows, min(n, (t + 1) * tile_rows))

    return serial, parallel


def make_single_scan(path: str, scan_rows) -> tuple:
    """Single-query Hamming scans from ``scan_rows(addresses, query, out, start, stop)``:
    out[i] = Hamming distance between packed rows addresses[i] and query."""
    return _tiled(path, "hamming_scan", scan_rows, TILE_ROWS)


def make_batched_scan(path: str, hamming_tile, tile_rows: int) -> tuple:
    """Blocked scans out[j, i] = distance of queries[j] to addresses[i], tile by tile, from
    ``hamming_tile(addresses, queries, out, start, stop)``: each tile of address rows is read
    from memory once per batch."""
    return _tiled(path, "hamming_scan_many", hamming_tile, tile_rows)


def make_l1_scan(path: str, row_l1_uint8) -> tuple:
    """out[i] = sum |addresses[i] - query| over uint8 rows, one thread and all threads; and the
    batched scans out[j, i] for queries[j], tile by tile (each tile of rows read from memory
    once per batch, as the Hamming scans do: a single scan streams the whole memory per query)."""
    @kernel(f"{path}_l1_scan_uint8")
    def l1_scan_uint8(addresses, query, out):
        for i in range(addresses.shape[0]):
            out[i] = row_l1_uint8(addresses[i], query)

    @kernel(f"{path}_l1_scan_uint8_parallel", parallel=True)
    def l1_scan_uint8_parallel(addresses, query, out):
        for i in prange(addresses.shape[0]):
            out[i] = row_l1_uint8(addresses[i], query)

    @kernel(f"{path}_l1_tile")
    def l1_tile(addresses, queries, out, start, stop):
        # Queries outermost: the tile's rows stay in L2 while each query passes them.
        for j in range(queries.shape[0]):
            for i in range(start, stop):
                out[j, i] = row_l1_uint8(addresses[i], queries[j])

    return (l1_scan_uint8, l1_scan_uint8_parallel,
            *_tiled(path, "l1_scan_many_uint8", l1_tile, TILE_ROWS))


def make_counter_write(path: str, saturating_step):
    """counters[r] += signs (each +1 or -1), saturating to [low, high], for r in rows."""
    @kernel(f"{path}_write_counters")
    def write_counters(counters, rows, signs, low, high):
        low8 = np.int8(low)
        high8 = np.int8(high)
        for k in range(rows.shape[0]):
            saturating_step(counters[rows[k]], signs, low8, high8)

    return write_counters


def make_read_outs(path: str, bits_read_out, sum_counter_rows) -> tuple:
    """Read-outs of a block of queries (an activate_many result): for each query j,
    data_out[j] from all its held rows and closest_out[j] from its first (nearest) one; bits
    (packed rows: more than half hold 1 -> 1) and counters (int8 rows: the sign of the sums),
    a sum of 0 or exactly half -> the tie bit."""
    @kernel(f"{path}_bits_read_out")
    def read_bits(data, rows, tie_bits, out):
        if rows.shape[0] == 1:  # one row: its bits
            unpack_bits(data[rows[0]], out)
        else:
            bits_read_out(data, rows, tie_bits, out)

    @kernel(f"{path}_counters_read_out")
    def read_counters(data, rows, tie_bits, out):
        counts = np.zeros(data.shape[1], dtype=np.int32)
        sum_counter_rows(data, rows, counts)
        threshold_sums(counts, 0, tie_bits, out)

    @kernel(f"{path}_bits_read_outs")
    def bits_read_outs(data, held, starts, n_held, tie_bits, data_out, closest_out):
        for j in range(data_out.shape[0]):
            rows = held[starts[j]: starts[j] + n_held[j]]
            read_bits(data, rows, tie_bits, data_out[j])
            unpack_bits(data[rows[0]], closest_out[j])

    @kernel(f"{path}_bits_read_outs_parallel", parallel=True)
    def bits_read_outs_parallel(data, held, starts, n_held, tie_bits, data_out, closest_out):
        for j in prange(data_out.shape[0]):
            rows = held[starts[j]: starts[j] + n_held[j]]
            read_bits(data, rows, tie_bits, data_out[j])
            unpack_bits(data[rows[0]], closest_out[j])

    @kernel(f"{path}_counters_read_outs")
    def counters_read_outs(data, held, starts, n_held, tie_bits, data_out, closest_out):
        for j in range(data_out.shape[0]):
            rows = held[starts[j]: starts[j] + n_held[j]]
            read_counters(data, rows, tie_bits, data_out[j])
            read_counters(data, rows[:1], tie_bits, closest_out[j])

    @kernel(f"{path}_counters_read_outs_parallel", parallel=True)
    def counters_read_outs_parallel(data, held, starts, n_held, tie_bits, data_out,
                                    closest_out):
        for j in prange(data_out.shape[0]):
            rows = held[starts[j]: starts[j] + n_held[j]]
            read_counters(data, rows, tie_bits, data_out[j])
            read_counters(data, rows[:1], tie_bits, closest_out[j])

    return bits_read_outs, bits_read_outs_parallel, counters_read_outs, counters_read_outs_parallel


def path_kernels(path: str, *, scan_rows, hamming_tile, tile_rows: int, row_l1_uint8,
                 saturating_step, sum_counter_rows, sum_packed_bit_rows,
                 bits_read_out) -> Kernels:
    """A path's whole kernel set from its per-row functions."""
    return Kernels(*make_single_scan(path, scan_rows),
                   *make_batched_scan(path, hamming_tile, tile_rows),
                   *make_l1_scan(path, row_l1_uint8),
                   sum_counter_rows, make_counter_write(path, saturating_step),
                   sum_packed_bit_rows,
                   *make_read_outs(path, bits_read_out, sum_counter_rows))
