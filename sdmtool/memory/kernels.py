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
# Words a vector single-query scan compares per step, after asking for those of the next row.
PREFETCH_WORDS = 256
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


@intrinsic
def _prefetch(typingctx, array, index):
    """Ask for the cache line holding ``array[index]`` (1-D) ahead of use: LLVM's
    ``llvm.prefetch`` (read, keep in all levels). A hint only: it never faults."""
    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = builder.module.declare_intrinsic(
            "llvm.prefetch", fnty=ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]))
        address = builder.bitcast(builder.gep(data, [args[1]]), i8p)
        builder.call(fn, [address, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()
    return types.none(array, types.intp), codegen


def _bits_as_bytes(context, builder, row_type, row, word):
    # The 64 bits of the little-endian uint64 at bytes 8 * word of a uint8 row, as 64 bytes of
    # 0/1 (bit i -> byte i): on AVX-512 one kmovq and one vpmovm2b.
    data = context.make_array(row_type)(context, builder, row).data
    i64 = ir.IntType(64)
    start = builder.gep(data, [builder.mul(word, ir.Constant(i64, 8))])
    bits = builder.load(builder.bitcast(start, i64.as_pointer()), align=1)
    mask = builder.bitcast(bits, ir.VectorType(ir.IntType(1), 64))
    return builder.zext(mask, ir.VectorType(ir.IntType(8), 64))


def _bytes_at(context, builder, array_type, array, word):
    # Pointer to the 64 bytes array[64 * word:] as one <64 x i8> vector.
    data = context.make_array(array_type)(context, builder, array).data
    start = builder.gep(data, [builder.mul(word, ir.Constant(ir.IntType(64), 64))])
    return builder.bitcast(start, ir.VectorType(ir.IntType(8), 64).as_pointer())


@intrinsic
def _store_word_bits(typingctx, out, row, word):
    """out[64 * word + i] = bit i of row's uint64 number ``word`` (uint8 arrays, no bounds
    check: the caller keeps 64 * word + 64 <= out.shape[0] and 8 * word + 8 <= row.shape[0])."""
    def codegen(context, builder, signature, args):
        out_type, row_type, _ = signature.args
        value = _bits_as_bytes(context, builder, row_type, args[1], args[2])
        builder.store(value, _bytes_at(context, builder, out_type, args[0], args[2]), align=1)
        return context.get_dummy_value()
    return types.none(out, row, types.intp), codegen


def _add_words_codegen(context, builder, signature, args):
    # counts[64 * word:][:64] += the bits of each row's uint64 number ``word`` (see below).
    counts_type, row_type = signature.args[0], signature.args[1]
    word = args[-1]
    target = _bytes_at(context, builder, counts_type, args[0], word)
    total = builder.load(target, align=1)
    for row in args[1:-1]:
        total = builder.add(total, _bits_as_bytes(context, builder, row_type, row, word))
    builder.store(total, target, align=1)
    return context.get_dummy_value()


@intrinsic
def _add_word_bits(typingctx, counts, row, word):
    """counts[64 * word + i] += bit i of row's uint64 number ``word`` (uint8 arrays, wrapping;
    no bounds check, as :func:`_store_word_bits`)."""
    return types.none(counts, row, types.intp), _add_words_codegen


@intrinsic
def _add_word_bits4(typingctx, counts, r0, r1, r2, r3, word):
    """As :func:`_add_word_bits` for four rows: one load and one store of the counts serve
    four rows."""
    return types.none(counts, r0, r1, r2, r3, types.intp), _add_words_codegen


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
def _prefetch_words(row, start, stop):
    for w in range(start, stop, 8):  # one request per 64-byte line
        _prefetch(row, w)


@njit(cache=True)
def _vector_scan_rows(addresses, query, out, start, stop):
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
            total += _vector_row_hamming(addresses[i, w:end], query[w:end])
        out[i] = total


@njit(cache=True)
def vector_hamming_scan(addresses, query, out):
    """out[i] = Hamming distance between packed rows addresses[i] and query (one thread)."""
    _vector_scan_rows(addresses, query, out, 0, addresses.shape[0])


@njit(cache=True, parallel=True)
def vector_hamming_scan_parallel(addresses, query, out):
    """As :func:`vector_hamming_scan`, rows split over the threads in tiles."""
    n = addresses.shape[0]
    n_tiles = (n + TILE_ROWS - 1) // TILE_ROWS
    for t in prange(n_tiles):
        _vector_scan_rows(addresses, query, out, t * TILE_ROWS, min(n, (t + 1) * TILE_ROWS))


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
def _aligned_zeros(n):
    # uint8 zeros starting on a 64-byte boundary: each 512-bit store then stays in one cache
    # line (split stores made the bit counting 35 % slower).
    buffer = np.zeros(n + 64, dtype=np.uint8)
    start = (-buffer.ctypes.data) % 64
    return buffer[start: start + n]


@njit(cache=True)
def _add_tail_bits(counts, row, first_byte):
    # The bytes after the last whole uint64 of a row, bit by bit.
    for m in range(first_byte, row.shape[0]):
        x = row[m]
        for i in range(8):
            counts[8 * m + i] += (x >> np.uint8(i)) & np.uint8(1)


@njit(cache=True)
def _vector_count_bit_rows(packed, rows, counts):
    """counts[b] += number of rows r in rows (at most 255) whose packed bit b is set; uint8
    counts in bit order, 8 * packed.shape[1] of them: each 64 bits of a row become 64 byte
    lanes of 0/1 added to the counts, four rows per pass (asking for the next rows ahead with
    :func:`_prefetch_row` made it slower)."""
    n_words = packed.shape[1] // 8
    n = rows.shape[0]
    full = n - n % 4
    for k in range(0, full, 4):
        r0 = packed[rows[k]]
        r1 = packed[rows[k + 1]]
        r2 = packed[rows[k + 2]]
        r3 = packed[rows[k + 3]]
        for w in range(n_words):
            _add_word_bits4(counts, r0, r1, r2, r3, w)
    for k in range(full, n):
        row = packed[rows[k]]
        for w in range(n_words):
            _add_word_bits(counts, row, w)
    for k in range(n):
        _add_tail_bits(counts, packed[rows[k]], 8 * n_words)


@njit(cache=True)
def vector_sum_packed_bit_rows(packed, rows, total):
    """total[b] = number of rows r in rows whose packed bit b is set (little bit order).

    uint8 counts in bit order (see :func:`_vector_count_bit_rows`), added to ``total`` every
    255 rows before a count could overflow. ``total`` has 8 * packed.shape[1] entries.
    """
    counts = _aligned_zeros(8 * packed.shape[1])
    for start in range(0, rows.shape[0], 255):
        _vector_count_bit_rows(packed, rows[start: start + 255], counts)
        for b in range(counts.shape[0]):
            total[b] += counts[b]
            counts[b] = 0


@njit(cache=True)
def _vector_bits_read_out(data, rows, tie_bits, out):
    # Up to 255 rows: the uint8 counts are thresholded as they are (2 c > n is c > n // 2,
    # 2 c == n is n even and c == n // 2), no int32 sums.
    n = rows.shape[0]
    if n > 255:
        counts = np.zeros(8 * data.shape[1], dtype=np.int32)
        vector_sum_packed_bit_rows(data, rows, counts)
        threshold_sums(counts, n, tie_bits, out)
        return
    counts8 = _aligned_zeros(8 * data.shape[1])
    _vector_count_bit_rows(data, rows, counts8)
    half = np.uint8(n // 2)
    even = np.uint8(1 - n % 2)
    for b in range(out.shape[0]):
        c = counts8[b]
        out[b] = (c > half) | ((c == half) & (even & tie_bits[b]) != 0)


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


# ----------------------------------------------------- reading a block of queries at once
# A read (sdm.SDM.read / read_many) after the scan: activation, then the read-out of the
# activated locations that hold data. Per query in Python this cost as much as a third of the
# batched scan (np.flatnonzero, argsort, a kernel call and temporaries per query, one thread);
# here a whole block of queries goes through one call, on all threads for large blocks.

@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _activation_outputs(starts):
    # held (room for all queries, from the slot offsets ``starts``), n_held, n_active, fallback.
    m = starts.shape[0] - 1
    return (np.empty(starts[m], dtype=np.int64), np.empty(m, dtype=np.int64),
            np.empty(m, dtype=np.int64), np.empty(m, dtype=np.bool_))


@njit(cache=True)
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


@njit(cache=True, parallel=True)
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


@njit(cache=True)
def _unpack_bits(packed_row, out):
    # out[b] = bit b of the packed row (little bit order), out.shape[0] bits: 64 at a time,
    # the rest bit by bit.
    n_words = min(out.shape[0] // 64, packed_row.shape[0] // 8)
    for w in range(n_words):
        _store_word_bits(out, packed_row, w)
    for b in range(64 * n_words, out.shape[0]):
        out[b] = (packed_row[b >> 3] >> np.uint8(b & 7)) & np.uint8(1)


@njit(cache=True)
def _bits_read_out(data, rows, vector, tie_bits, out):
    # More than half the rows hold 1 -> 1, exactly half -> the tie bit; one row: its bits.
    if rows.shape[0] == 1:
        _unpack_bits(data[rows[0]], out)
        return
    if vector:
        _vector_bits_read_out(data, rows, tie_bits, out)
        return
    counts = np.zeros(8 * data.shape[1], dtype=np.int32)
    scalar_sum_packed_bit_rows(data, rows, counts)
    threshold_sums(counts, rows.shape[0], tie_bits, out)


@njit(cache=True)
def _counters_read_out(data, rows, vector, tie_bits, out):
    # The sign of the column sums, the tie bit where a sum is 0.
    counts = np.zeros(data.shape[1], dtype=np.int32)
    if vector:
        vector_sum_counter_rows(data, rows, counts)
    else:
        scalar_sum_counter_rows(data, rows, counts)
    threshold_sums(counts, 0, tie_bits, out)


@njit(cache=True)
def bits_read_outs(data, held, starts, n_held, vector, tie_bits, data_out, closest_out):
    """For each query j of an :func:`activate_many` result: data_out[j] read from all its rows,
    closest_out[j] from its first (nearest) row; packed bit rows. ``vector``: which path's
    sum kernel."""
    for j in range(data_out.shape[0]):
        rows = held[starts[j]: starts[j] + n_held[j]]
        _bits_read_out(data, rows, vector, tie_bits, data_out[j])
        _unpack_bits(data[rows[0]], closest_out[j])


@njit(cache=True, parallel=True)
def bits_read_outs_parallel(data, held, starts, n_held, vector, tie_bits, data_out,
                            closest_out):
    """As :func:`bits_read_outs`, queries split over the threads."""
    for j in prange(data_out.shape[0]):
        rows = held[starts[j]: starts[j] + n_held[j]]
        _bits_read_out(data, rows, vector, tie_bits, data_out[j])
        _unpack_bits(data[rows[0]], closest_out[j])


@njit(cache=True)
def counters_read_outs(data, held, starts, n_held, vector, tie_bits, data_out, closest_out):
    """As :func:`bits_read_outs`, for int8 counter rows."""
    for j in range(data_out.shape[0]):
        rows = held[starts[j]: starts[j] + n_held[j]]
        _counters_read_out(data, rows, vector, tie_bits, data_out[j])
        _counters_read_out(data, rows[:1], vector, tie_bits, closest_out[j])


@njit(cache=True, parallel=True)
def counters_read_outs_parallel(data, held, starts, n_held, vector, tie_bits, data_out,
                                closest_out):
    """As :func:`counters_read_outs`, queries split over the threads."""
    for j in prange(data_out.shape[0]):
        rows = held[starts[j]: starts[j] + n_held[j]]
        _counters_read_out(data, rows, vector, tie_bits, data_out[j])
        _counters_read_out(data, rows[:1], vector, tie_bits, closest_out[j])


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
