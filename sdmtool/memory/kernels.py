"""Numba kernels: distance scans and row updates over the hard locations, in two paths.

Which path runs is chosen once, at import, from the CPU numba compiles for (see
:func:`choose_path`); ``SDMTOOL_KERNELS=auto|vector|scalar`` overrides it. Both paths give the
same numbers to the last bit (integer sums, in any order), and both are compiled and tested on
every machine; they differ only in speed.

- ``scalar`` (tuned on an AVX2-only AMD Zen 1, kept exactly as it was there): the Hamming loops
  run scalar ``popcnt`` (LLVM's ctpop through an intrinsic), kept out of LLVM's AVX2
  vectorisation, which is slower on Zen 1 (see :func:`_scalar`);
- ``vector`` (for CPUs with a vector popcount: AVX-512 VPOPCNTDQ, NEON ``cnt``): plain loops
  that LLVM vectorises, on 512-bit registers where the CPU has them (see
  :func:`_vector_width_512`); the batched scan holds 4 queries and 2 address rows per step, the
  arithmetic L1 scan takes the shape LLVM turns into ``psadbw``, counter and bit sums add
  several rows per pass.

What made both fast (measured, not guessed; figures in docs/memory.md):
- the per-row inner loops live in their own small ``@njit`` functions; written inline in a
  ``prange`` body LLVM did not vectorise them;
- the batched scans are blocked: a tile of address rows is read once and compared with a few
  queries held in registers, so each row comes from DRAM once per batch;
- counters are summed into int16 partial sums, a few hundred rows at a time, and written
  with the saturating +-1 step kept in int8 lanes;
- threads only for large work: a parallel region costs milliseconds when the other core is busy,
  so every scan has a single-thread path chosen by :func:`use_threads`.

Everything is compiled with ``cache=True`` so a CLI call does not pay the JIT each time. The two
paths are different functions, so numba's cache never serves one path's code for the other.
"""

from __future__ import annotations

import os
import platform
from typing import NamedTuple

import numpy as np
from llvmlite import binding as llvm
from llvmlite import ir
from numba import njit, prange, types
from numba.core import config as numba_config
from numba.extending import intrinsic

from sdmtool.errors import UsageError

PATHS = ("vector", "scalar")
PATH_VARIABLE = "SDMTOOL_KERNELS"
# CPU features the benchmark prints: the ones the choice or the vector code depends on.
RELEVANT_FEATURES = ("popcnt", "avx2", "avx512f", "avx512bw", "avx512vl", "avx512vnni",
                     "avx512vpopcntdq", "avx512bitalg", "neon")

# Rows per tile in the blocked batch scans and rows summed in int16 before a flush
# (256 rows of |value| <= 127 stay below 32767).
TILE_ROWS = 32
INT16_FLUSH_ROWS = 256
# Rows per tile in the vector path's batched scans (measured: docs/memory.md).
VECTOR_TILE_ROWS = 64
# Bytes summed in int32 by the vector L1 scan before widening (255 * 2**23 < 2**31).
L1_CHUNK = 1 << 23
# Work (uint64 words or bytes scanned) above which a scan runs on all threads.
PARALLEL_MIN_WORK = 1 << 21


def use_threads(work: int) -> bool:
    """True when a scan of ``work`` words is big enough to be worth a parallel region."""
    return work >= PARALLEL_MIN_WORK


# ------------------------------------------------------------------------- which path

def target_features() -> frozenset[str]:
    """The CPU features numba compiles for: the host's, or NUMBA_CPU_FEATURES where set."""
    flat = numba_config.CPU_FEATURES
    if flat is None:
        try:
            flat = llvm.get_host_cpu_features().flatten()
        except RuntimeError:  # LLVM cannot read this host's features
            flat = ""
    features = frozenset(f[1:] for f in flat.split(",") if f.startswith("+"))
    if not numba_config.ENABLE_AVX:  # NUMBA_ENABLE_AVX=0 strips them from numba's target too
        features = frozenset(f for f in features if not f.startswith("avx"))
    return features


def has_vector_popcount(machine: str, features: frozenset[str]) -> bool:
    """True where one instruction counts the bits of several 64-bit words at once."""
    if machine.lower() in ("x86_64", "amd64"):
        return "avx512vpopcntdq" in features
    if machine.lower() in ("aarch64", "arm64"):
        return "neon" in features
    return False


def choose_path(setting: str | None, machine: str, features: frozenset[str]) -> str:
    """The kernel path for a ``SDMTOOL_KERNELS`` value (None or "" mean auto).

    auto: ``vector`` where the CPU has a vector popcount, else ``scalar`` (on AVX2-only x86-64,
    such as AMD Zen 1 to 3, scalar ``popcnt`` beats LLVM's AVX2 popcount; measured on Zen 1).
    """
    value = (setting or "auto").strip().lower()
    if value == "auto":
        return "vector" if has_vector_popcount(machine, features) else "scalar"
    if value in PATHS:
        return value
    raise UsageError(f"environment variable {PATH_VARIABLE} must be auto, vector or scalar, "
                     f"got {setting!r}.")


# ------------------------------------------------------------------------- intrinsics

@intrinsic
def popcount64(typingctx, x):
    """Set bits in one uint64: LLVM's own ``llvm.ctpop.i64`` (numba has no np.bitwise_count)."""
    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])
    return types.uint64(types.uint64), codegen


@intrinsic
def _scalar(typingctx, x):
    """``x`` unchanged, passed through an empty asm statement the optimiser cannot see into.

    It keeps the Hamming loops scalar: left alone, LLVM vectorises ctpop with AVX2 byte
    shuffles (vpshufb + vpsadbw), which on Zen 1 (256-bit operations split in two) runs at about
    one word per cycle; scalar ``popcnt`` on the four integer pipes does 1.2-1.3 words per cycle.
    """
    def codegen(context, builder, signature, args):
        fn_type = ir.FunctionType(ir.IntType(64), [ir.IntType(64)])
        return builder.asm(fn_type, "", "=r,0", [args[0]], side_effect=False)
    return types.uint64(types.uint64), codegen


@intrinsic
def _vector_width_512(typingctx):
    """Let LLVM vectorise the calling function on 512-bit registers (a no-op call).

    On AVX-512 CPUs LLVM prefers 256-bit vectors (older Xeons lowered their clock for 512-bit
    work); on the Sapphire Rapids Xeon the batched scans run about 20 % faster with 512. The
    function attribute ``"prefer-vector-width"="512"`` says so for this one function, unlike
    NUMBA_CPU_FEATURES, which would change every numba function in the process and must be set
    before numba is imported. CPUs with narrower vectors ignore it. llvmlite's attribute set only
    takes names it knows, so the string attribute goes into the underlying set.
    """
    def codegen(context, builder, signature, args):
        set.add(builder.function.attributes, '"prefer-vector-width"="512"')
        return context.get_dummy_value()
    return types.none(), codegen


@intrinsic
def _add_abs_diff(typingctx, acc, x, y):
    """``acc + |x - y|`` for uint8 ``x``, ``y`` in int32: the shape LLVM's x86 backend turns
    into ``psadbw`` (numba's own int32 arithmetic would widen to int64 and lose it)."""
    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        total, a, b = args
        d = builder.sub(builder.zext(a, i32), builder.zext(b, i32))
        negative = builder.icmp_signed("<", d, ir.Constant(i32, 0))
        return builder.add(total, builder.select(negative, builder.neg(d), d))
    return types.int32(types.int32, types.uint8, types.uint8), codegen


# ------------------------------------------------------------- scalar path (Zen 1, AVX2)

@njit(cache=True)
def _row_hamming(a, q):
    # 4 words per step into two sums: fewer loop instructions per popcnt, shorter add chains.
    s0 = np.uint64(0)
    s1 = np.uint64(0)
    n = a.shape[0]
    full = n - n % 4
    for w in range(0, full, 4):
        s0 += popcount64(_scalar(a[w] ^ q[w])) + popcount64(_scalar(a[w + 1] ^ q[w + 1]))
        s1 += popcount64(_scalar(a[w + 2] ^ q[w + 2])) + popcount64(_scalar(a[w + 3] ^ q[w + 3]))
    for w in range(full, n):
        s0 += popcount64(a[w] ^ q[w])
    return np.int64(s0 + s1)


@njit(cache=True)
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
        s0 += popcount64(_scalar(x ^ q0[w])) + popcount64(_scalar(y ^ q0[w + 1]))
        s1 += popcount64(_scalar(x ^ q1[w])) + popcount64(_scalar(y ^ q1[w + 1]))
        s2 += popcount64(_scalar(x ^ q2[w])) + popcount64(_scalar(y ^ q2[w + 1]))
        s3 += popcount64(_scalar(x ^ q3[w])) + popcount64(_scalar(y ^ q3[w + 1]))
    for w in range(full, n):
        x = a[w]
        s0 += popcount64(x ^ q0[w])
        s1 += popcount64(x ^ q1[w])
        s2 += popcount64(x ^ q2[w])
        s3 += popcount64(x ^ q3[w])
    return np.int64(s0), np.int64(s1), np.int64(s2), np.int64(s3)


@njit(cache=True)
def scalar_hamming_scan(addresses, query, out):
    """out[i] = Hamming distance between packed rows addresses[i] and query (one thread)."""
    for i in range(addresses.shape[0]):
        out[i] = _row_hamming(addresses[i], query)


@njit(cache=True, parallel=True)
def scalar_hamming_scan_parallel(addresses, query, out):
    """As :func:`scalar_hamming_scan`, rows split over the threads in tiles."""
    n = addresses.shape[0]
    n_tiles = (n + TILE_ROWS - 1) // TILE_ROWS
    for t in prange(n_tiles):
        for i in range(t * TILE_ROWS, min(n, (t + 1) * TILE_ROWS)):
            out[i] = _row_hamming(addresses[i], query)


@njit(cache=True)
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


@njit(cache=True)
def scalar_hamming_scan_many(addresses, queries, out):
    """out[j, i] = Hamming distance of queries[j] to addresses[i]; blocked, one thread."""
    n = addresses.shape[0]
    for start in range(0, n, TILE_ROWS):
        _hamming_tile(addresses, queries, out, start, min(n, start + TILE_ROWS))


@njit(cache=True, parallel=True)
def scalar_hamming_scan_many_parallel(addresses, queries, out):
    """As :func:`scalar_hamming_scan_many`, tiles split over the threads."""
    n = addresses.shape[0]
    n_tiles = (n + TILE_ROWS - 1) // TILE_ROWS
    for t in prange(n_tiles):
        _hamming_tile(addresses, queries, out, t * TILE_ROWS, min(n, (t + 1) * TILE_ROWS))


@njit(cache=True)
def _row_l1_uint8(a, q):
    total = 0
    for w in range(a.shape[0]):
        d = np.int32(a[w]) - np.int32(q[w])
        total += abs(d)
    return total


@njit(cache=True)
def scalar_l1_scan_uint8(addresses, query, out):
    """out[i] = sum |addresses[i] - query| over uint8 rows (one thread)."""
    for i in range(addresses.shape[0]):
        out[i] = _row_l1_uint8(addresses[i], query)


@njit(cache=True, parallel=True)
def scalar_l1_scan_uint8_parallel(addresses, query, out):
    for i in prange(addresses.shape[0]):
        out[i] = _row_l1_uint8(addresses[i], query)


@njit(cache=True)
def _add_int8_row(acc, row):
    for j in range(row.shape[0]):
        acc[j] += row[j]


@njit(cache=True)
def _flush_int16(total, acc):
    for j in range(acc.shape[0]):
        total[j] += acc[j]
        acc[j] = 0


@njit(cache=True)
def scalar_sum_counter_rows(counters, rows, total):
    """total[j] = sum of counters[r, j] over r in rows (int8 in, int16 partial sums, int32 out)."""
    acc = np.zeros(counters.shape[1], dtype=np.int16)
    for start in range(0, rows.shape[0], INT16_FLUSH_ROWS):
        for k in range(start, min(rows.shape[0], start + INT16_FLUSH_ROWS)):
            _add_int8_row(acc, counters[rows[k]])
        _flush_int16(total, acc)


@njit(cache=True)
def _saturating_step(row, signs, low, high):
    # int8 lanes throughout (5x faster than widening to int16 and clamping): the step is +-1,
    # so saturating means keeping the value when it already sits on the bound it moves toward.
    for j in range(row.shape[0]):
        v = row[j]
        s = signs[j]
        stepped = np.int8(v + s)
        keep = (s > 0 and v >= high) or (s < 0 and v <= low)
        row[j] = v if keep else stepped


@njit(cache=True)
def scalar_write_counters(counters, rows, signs, low, high):
    """counters[r] += signs (each +1 or -1), saturating to [low, high], for r in rows."""
    low8 = np.int8(low)
    high8 = np.int8(high)
    for k in range(rows.shape[0]):
        _saturating_step(counters[rows[k]], signs, low8, high8)


_REPLICATE = np.uint64(0x0101010101010101)
_BIT_OF_BYTE = np.uint64(0x8040201008040201)  # byte i keeps bit i
_LOW7 = np.uint64(0x7F7F7F7F7F7F7F7F)
_HIGH = np.uint64(0x8080808080808080)
_S7 = np.uint64(7)


@njit(cache=True)
def _add_packed_row(acc, row):
    # Spread the 8 bits of each byte into 8 byte lanes (bit i -> 0/1 in byte i) and add them,
    # so one uint64 add counts 8 bits; no table, so LLVM can vectorise it.
    for j in range(row.shape[0]):
        x = (np.uint64(row[j]) * _REPLICATE) & _BIT_OF_BYTE
        acc[j] += ((x + _LOW7) & _HIGH) >> _S7


@njit(cache=True)
def _flush_lanes(total, acc):
    for j in range(acc.shape[0]):
        v = acc[j]
        for i in range(8):
            total[8 * j + i] += np.int32((v >> np.uint64(8 * i)) & np.uint64(0xFF))
        acc[j] = np.uint64(0)


@njit(cache=True)
def scalar_sum_packed_bit_rows(packed, rows, total):
    """total[b] = number of rows r in rows whose packed bit b is set (little bit order).

    Eight byte-wide counters live in one uint64 per data byte; they are flushed every 255 rows
    before a lane could overflow. ``total`` has 8 * packed.shape[1] entries.
    """
    acc = np.zeros(packed.shape[1], dtype=np.uint64)
    for start in range(0, rows.shape[0], 255):
        for k in range(start, min(rows.shape[0], start + 255)):
            _add_packed_row(acc, packed[rows[k]])
        _flush_lanes(total, acc)


# -------------------------------------------------- vector path (AVX-512 VPOPCNTDQ, NEON)

@njit(cache=True)
def _vector_row_hamming(a, q):
    _vector_width_512()
    s = np.uint64(0)
    for w in range(a.shape[0]):
        s += popcount64(a[w] ^ q[w])
    return np.int64(s)


@njit(cache=True)
def _vector_row_hamming4(a, q0, q1, q2, q3):
    _vector_width_512()
    s0 = np.uint64(0)
    s1 = np.uint64(0)
    s2 = np.uint64(0)
    s3 = np.uint64(0)
    for w in range(a.shape[0]):
        x = a[w]
        s0 += popcount64(x ^ q0[w])
        s1 += popcount64(x ^ q1[w])
        s2 += popcount64(x ^ q2[w])
        s3 += popcount64(x ^ q3[w])
    return np.int64(s0), np.int64(s1), np.int64(s2), np.int64(s3)


@njit(cache=True)
def _vector_rows4_hamming4(a0, a1, a2, a3, q0, q1, q2, q3):
    # Four address rows against four queries: each vector loaded serves four xor + popcount +
    # add, so the L1 cache delivers 8 loads per 16 (24 of the 32 vector registers in use).
    _vector_width_512()
    s00 = np.uint64(0)
    s01 = np.uint64(0)
    s02 = np.uint64(0)
    s03 = np.uint64(0)
    s10 = np.uint64(0)
    s11 = np.uint64(0)
    s12 = np.uint64(0)
    s13 = np.uint64(0)
    s20 = np.uint64(0)
    s21 = np.uint64(0)
    s22 = np.uint64(0)
    s23 = np.uint64(0)
    s30 = np.uint64(0)
    s31 = np.uint64(0)
    s32 = np.uint64(0)
    s33 = np.uint64(0)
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


@njit(cache=True)
def vector_hamming_scan(addresses, query, out):
    """out[i] = Hamming distance between packed rows addresses[i] and query (one thread)."""
    for i in range(addresses.shape[0]):
        out[i] = _vector_row_hamming(addresses[i], query)


@njit(cache=True, parallel=True)
def vector_hamming_scan_parallel(addresses, query, out):
    """As :func:`vector_hamming_scan`, rows split over the threads in tiles."""
    n = addresses.shape[0]
    n_tiles = (n + TILE_ROWS - 1) // TILE_ROWS
    for t in prange(n_tiles):
        for i in range(t * TILE_ROWS, min(n, (t + 1) * TILE_ROWS)):
            out[i] = _vector_row_hamming(addresses[i], query)


@njit(cache=True)
def _vector_hamming_tile(addresses, queries, out, start, stop):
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
            d = _vector_rows4_hamming4(addresses[i], addresses[i + 1], addresses[i + 2],
                                       addresses[i + 3], q0, q1, q2, q3)
            for r in range(4):
                out[j, i + r] = d[4 * r]
                out[j + 1, i + r] = d[4 * r + 1]
                out[j + 2, i + r] = d[4 * r + 2]
                out[j + 3, i + r] = d[4 * r + 3]
        for i in range(full_stop, stop):
            d0, d1, d2, d3 = _vector_row_hamming4(addresses[i], q0, q1, q2, q3)
            out[j, i] = d0
            out[j + 1, i] = d1
            out[j + 2, i] = d2
            out[j + 3, i] = d3
    for j in range(full_q, n_q):
        for i in range(start, stop):
            out[j, i] = _vector_row_hamming(addresses[i], queries[j])


@njit(cache=True)
def vector_hamming_scan_many(addresses, queries, out):
    """out[j, i] = Hamming distance of queries[j] to addresses[i]; blocked, one thread."""
    n = addresses.shape[0]
    for start in range(0, n, VECTOR_TILE_ROWS):
        _vector_hamming_tile(addresses, queries, out, start, min(n, start + VECTOR_TILE_ROWS))


@njit(cache=True, parallel=True)
def vector_hamming_scan_many_parallel(addresses, queries, out):
    """As :func:`vector_hamming_scan_many`, tiles split over the threads."""
    n = addresses.shape[0]
    n_tiles = (n + VECTOR_TILE_ROWS - 1) // VECTOR_TILE_ROWS
    for t in prange(n_tiles):
        _vector_hamming_tile(addresses, queries, out, t * VECTOR_TILE_ROWS,
                             min(n, (t + 1) * VECTOR_TILE_ROWS))


@njit(cache=True)
def _vector_l1_uint8_chunk(a, q):
    _vector_width_512()
    total = np.int32(0)
    for w in range(a.shape[0]):
        total = _add_abs_diff(total, a[w], q[w])
    return total


@njit(cache=True)
def _vector_row_l1_uint8(a, q):
    # int32 sums (what psadbw needs) over chunks short enough never to overflow.
    total = 0
    n = a.shape[0]
    for start in range(0, n, L1_CHUNK):
        stop = min(n, start + L1_CHUNK)
        total += _vector_l1_uint8_chunk(a[start:stop], q[start:stop])
    return total


@njit(cache=True)
def vector_l1_scan_uint8(addresses, query, out):
    """out[i] = sum |addresses[i] - query| over uint8 rows (one thread)."""
    for i in range(addresses.shape[0]):
        out[i] = _vector_row_l1_uint8(addresses[i], query)


@njit(cache=True, parallel=True)
def vector_l1_scan_uint8_parallel(addresses, query, out):
    for i in prange(addresses.shape[0]):
        out[i] = _vector_row_l1_uint8(addresses[i], query)


@njit(cache=True)
def _vector_add_int8_row(acc, row):
    _vector_width_512()
    for j in range(row.shape[0]):
        acc[j] += row[j]


@njit(cache=True)
def _vector_add_int8_rows4(acc, r0, r1, r2, r3):
    # Four rows per pass over the int16 sums: a quarter of the loads and stores of acc.
    _vector_width_512()
    for j in range(acc.shape[0]):
        acc[j] += (np.int16(r0[j]) + np.int16(r1[j])) + (np.int16(r2[j]) + np.int16(r3[j]))


@njit(cache=True)
def _vector_flush_int16(total, acc):
    _vector_width_512()
    for j in range(acc.shape[0]):
        total[j] += acc[j]
        acc[j] = 0


@njit(cache=True)
def vector_sum_counter_rows(counters, rows, total):
    """total[j] = sum of counters[r, j] over r in rows (int8 in, int16 partial sums, int32 out)."""
    acc = np.zeros(counters.shape[1], dtype=np.int16)
    n = rows.shape[0]
    for start in range(0, n, INT16_FLUSH_ROWS):
        stop = min(n, start + INT16_FLUSH_ROWS)
        k = start
        while k + 4 <= stop:
            _vector_add_int8_rows4(acc, counters[rows[k]], counters[rows[k + 1]],
                                   counters[rows[k + 2]], counters[rows[k + 3]])
            k += 4
        for r in range(k, stop):
            _vector_add_int8_row(acc, counters[rows[r]])
        _vector_flush_int16(total, acc)


@njit(cache=True)
def _vector_saturating_step(row, signs, low, high):
    _vector_width_512()
    for j in range(row.shape[0]):
        v = row[j]
        s = signs[j]
        stepped = np.int8(v + s)
        keep = (s > 0 and v >= high) or (s < 0 and v <= low)
        row[j] = v if keep else stepped


@njit(cache=True)
def vector_write_counters(counters, rows, signs, low, high):
    """counters[r] += signs (each +1 or -1), saturating to [low, high], for r in rows."""
    low8 = np.int8(low)
    high8 = np.int8(high)
    for k in range(rows.shape[0]):
        _vector_saturating_step(counters[rows[k]], signs, low8, high8)


@njit(cache=True)
def _vector_add_bit_planes(planes, row):
    # planes[i, m] counts bit i of byte m: a shift, a mask and a byte add per bit, 64 bytes per
    # 512-bit operation, no multiply (the scalar path spreads each byte with a 64-bit multiply).
    _vector_width_512()
    p0 = planes[0]
    p1 = planes[1]
    p2 = planes[2]
    p3 = planes[3]
    p4 = planes[4]
    p5 = planes[5]
    p6 = planes[6]
    p7 = planes[7]
    one = np.uint8(1)
    for m in range(row.shape[0]):
        x = row[m]
        p0[m] += x & one
        p1[m] += (x >> np.uint8(1)) & one
        p2[m] += (x >> np.uint8(2)) & one
        p3[m] += (x >> np.uint8(3)) & one
        p4[m] += (x >> np.uint8(4)) & one
        p5[m] += (x >> np.uint8(5)) & one
        p6[m] += (x >> np.uint8(6)) & one
        p7[m] += x >> np.uint8(7)


@njit(cache=True)
def _vector_flush_bit_planes(total, planes):
    for m in range(planes.shape[1]):
        for i in range(8):
            total[8 * m + i] += np.int32(planes[i, m])
    planes[:] = 0


@njit(cache=True)
def vector_sum_packed_bit_rows(packed, rows, total):
    """total[b] = number of rows r in rows whose packed bit b is set (little bit order).

    Eight planes of byte-wide counters, flushed every 255 rows before a count could overflow.
    ``total`` has 8 * packed.shape[1] entries.
    """
    planes = np.zeros((8, packed.shape[1]), dtype=np.uint8)
    for start in range(0, rows.shape[0], 255):
        for k in range(start, min(rows.shape[0], start + 255)):
            _vector_add_bit_planes(planes, packed[rows[k]])
        _vector_flush_bit_planes(total, planes)


# --------------------------------------------------------------------- both paths alike

@njit(cache=True)
def _row_l1_float(a, q):
    total = 0.0
    for w in range(a.shape[0]):
        total += abs(a[w] - q[w])
    return total


@njit(cache=True)
def l1_scan_float(addresses, query, out):
    """out[i] = sum |addresses[i] - query| over float64 rows (one thread).

    One path only: summed in order, so every machine gives the same rounding (a vectorised
    sum would reorder the additions and change the last bits).
    """
    for i in range(addresses.shape[0]):
        out[i] = _row_l1_float(addresses[i], query)


@njit(cache=True, parallel=True)
def l1_scan_float_parallel(addresses, query, out):
    for i in prange(addresses.shape[0]):
        out[i] = _row_l1_float(addresses[i], query)


@njit(cache=True)
def threshold_sums(sums, n_rows, tie_bits, out):
    """out[j] = 1 where 2 * sums[j] > n_rows, 0 where below, tie_bits[j] where equal.

    Bits pass column counts and the number of rows (more than half -> 1); counters pass their
    column sums with n_rows = 0 (the sign).
    """
    n = np.int32(n_rows)
    for j in range(out.shape[0]):
        v = np.int32(2) * sums[j] - n
        out[j] = np.uint8(v > 0) | (np.uint8(v == 0) & tie_bits[j])  # branch-free: vectorises


# ------------------------------------------------------------------------- dispatch

class Kernels(NamedTuple):
    """One path's kernels, under the names the rest of the package calls."""

    hamming_scan: object
    hamming_scan_parallel: object
    hamming_scan_many: object
    hamming_scan_many_parallel: object
    l1_scan_uint8: object
    l1_scan_uint8_parallel: object
    sum_counter_rows: object
    write_counters: object
    sum_packed_bit_rows: object


KERNELS = {
    "scalar": Kernels(scalar_hamming_scan, scalar_hamming_scan_parallel,
                      scalar_hamming_scan_many, scalar_hamming_scan_many_parallel,
                      scalar_l1_scan_uint8, scalar_l1_scan_uint8_parallel,
                      scalar_sum_counter_rows, scalar_write_counters,
                      scalar_sum_packed_bit_rows),
    "vector": Kernels(vector_hamming_scan, vector_hamming_scan_parallel,
                      vector_hamming_scan_many, vector_hamming_scan_many_parallel,
                      vector_l1_scan_uint8, vector_l1_scan_uint8_parallel,
                      vector_sum_counter_rows, vector_write_counters,
                      vector_sum_packed_bit_rows),
}


def select(path: str) -> None:
    """Bind this module's public kernel names (``hamming_scan`` ...) to one path's kernels.

    Done once at import; tests and the benchmark call it to run both paths in one process.
    """
    global PATH
    if path not in KERNELS:
        raise ValueError(f"kernel path must be one of {PATHS}, got {path!r}")
    globals().update(KERNELS[path]._asdict())
    PATH = path


MACHINE = platform.machine()
FEATURES = target_features()
PATH = choose_path(os.environ.get(PATH_VARIABLE), MACHINE, FEATURES)
select(PATH)
