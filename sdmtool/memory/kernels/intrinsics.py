"""LLVM-level building blocks the kernels share (numba has no vector types or popcount of its own).

Each is an ``@intrinsic``: numba inlines its IR into the calling kernel, so nothing here costs a
call. The AVX2 path's popcount blocks (:func:`nibble_hamming_block`) are the one generic-IR
vector code: they compile on every target (LLVM legalises the vector types) and are what the
``avx2`` path is made of.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def popcount64(typingctx, x):
    """Set bits in one uint64: LLVM's own ``llvm.ctpop.i64`` (numba has no np.bitwise_count)."""
    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])
    return types.uint64(types.uint64), codegen


@intrinsic
def scalar_only(typingctx, x):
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
def vector_width_512(typingctx):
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
def default_vector_width(typingctx):
    """A no-op call, in place of :func:`vector_width_512` where LLVM keeps its own preference."""
    def codegen(context, builder, signature, args):
        return context.get_dummy_value()
    return types.none(), codegen


@intrinsic
def add_abs_diff(typingctx, acc, x, y):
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
def prefetch(typingctx, array, index):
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
def store_word_bits(typingctx, out, row, word):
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
def add_word_bits(typingctx, counts, row, word):
    """counts[64 * word + i] += bit i of row's uint64 number ``word`` (uint8 arrays, wrapping;
    no bounds check, as :func:`store_word_bits`)."""
    return types.none(counts, row, types.intp), _add_words_codegen


@intrinsic
def add_word_bits4(typingctx, counts, r0, r1, r2, r3, word):
    """As :func:`add_word_bits` for four rows: one load and one store of the counts serve
    four rows."""
    return types.none(counts, r0, r1, r2, r3, types.intp), _add_words_codegen




# ------------------------------------------------- the AVX2 path's popcount (nibble lookup)
# LLVM's own vectorised ctpop on <4 x i64> is a nibble lookup (vpshufb) followed, per vector,
# by vpsadbw to widen the byte counts and a 64-bit add. Counting bytes (<32 x i8> ctpop, the
# same vpshufb lookup) and adding the byte counts up for 31 vectors before widening them once
# (8 * 31 = 248 fits a byte) saves the vpsadbw and the wide add of every vector: 1.15x LLVM's
# own loop in the batched scan on the AMD EPYC (Zen 3) (docs/memory.md).

_I64 = ir.IntType(64)
_BYTES = ir.VectorType(ir.IntType(8), 32)
_WORDS = ir.VectorType(_I64, 4)
WORDS_PER_VECTOR = 4
_BYTE_SUM_VECTORS = 31  # byte counts of 31 vectors stay <= 248


def _splat(value):
    return ir.Constant(_WORDS, [value] * 4)


def _widen_byte_counts(builder, counts):
    # <32 x i8> byte counts -> <4 x i64>, each lane the sum of its 8 bytes (SWAR: once per 31
    # vectors, so its cost does not matter).
    x = builder.bitcast(counts, _WORDS)
    for shift, mask in ((8, 0x00FF00FF00FF00FF), (16, 0x0000FFFF0000FFFF), (32, 0xFFFFFFFF)):
        x = builder.add(builder.and_(x, _splat(mask)),
                        builder.and_(builder.lshr(x, _splat(shift)), _splat(mask)))
    return x


def _data_pointer(context, builder, array_type, array):
    data = context.make_array(array_type)(context, builder, array).data
    return builder.bitcast(data, _WORDS.as_pointer())


def _row_and_queries(context, builder, signature, args):
    # The row's and each query's data as <4 x i64> pointers, and the row's whole vectors.
    row = _data_pointer(context, builder, signature.args[0], args[0])
    queries = [_data_pointer(context, builder, t, a) for t, a in zip(signature.args[1:], args[1:],
                                                                      strict=True)]
    length = context.make_array(signature.args[0])(context, builder, args[0]).shape
    return row, queries, builder.sdiv(builder.extract_value(length, 0), ir.Constant(_I64, 4))


def _lane_sums(context, builder, signature, vectors):
    # Each query's <4 x i64> count summed over its lanes: one int64, or a tuple of them.
    totals = []
    for vector in vectors:
        total = builder.extract_element(vector, ir.Constant(_I64, 0))
        for lane in range(1, 4):
            total = builder.add(total, builder.extract_element(vector, ir.Constant(_I64, lane)))
        totals.append(total)
    if len(totals) == 1:
        return totals[0]
    return context.make_tuple(builder, signature.return_type, totals)


def _join(phis, first, first_block, then, then_block) -> None:
    # Each phi's two incoming values, in this order: `first` from `first_block`, `then` from
    # `then_block` (a loop's own body, or the block that skipped the loop).
    for phi, a, b in zip(phis, first, then, strict=True):
        phi.add_incoming(a, first_block)
        phi.add_incoming(b, then_block)


def _nibble_codegen(context, builder, signature, args):
    # sum over whole 4-word vectors v < len // 4 of popcount(a[v] ^ q_k[v]), one per query k.
    row, queries, n_vectors = _row_and_queries(context, builder, signature, args)
    n_queries = len(queries)
    ctpop = builder.module.declare_intrinsic("llvm.ctpop.v32i8",
                                             fnty=ir.FunctionType(_BYTES, [_BYTES]))
    entry = builder.block
    chunk = builder.append_basic_block("nibble_chunk")
    body = builder.append_basic_block("nibble_body")
    chunk_end = builder.append_basic_block("nibble_chunk_end")
    done = builder.append_basic_block("nibble_done")
    zero = ir.Constant(_I64, 0)
    no_words = ir.Constant(_WORDS, [0] * 4)
    no_bytes = ir.Constant(_BYTES, [0] * 32)
    builder.cbranch(builder.icmp_signed(">", n_vectors, zero), chunk, done)

    builder.position_at_end(chunk)  # a chunk of up to 31 vectors counted in bytes
    start = builder.phi(_I64)
    sums = [builder.phi(_WORDS) for _ in range(n_queries)]
    stop = builder.add(start, ir.Constant(_I64, _BYTE_SUM_VECTORS))
    stop = builder.select(builder.icmp_signed("<", stop, n_vectors), stop, n_vectors)
    builder.branch(body)

    builder.position_at_end(body)
    v = builder.phi(_I64)
    counts = [builder.phi(_BYTES) for _ in range(n_queries)]
    x = builder.load(builder.gep(row, [v]), align=8)
    stepped = [builder.add(c, builder.call(ctpop, [builder.bitcast(
        builder.xor(x, builder.load(builder.gep(q, [v]), align=8)), _BYTES)]))
        for c, q in zip(counts, queries, strict=True)]
    v_next = builder.add(v, ir.Constant(_I64, 1))
    builder.cbranch(builder.icmp_signed("<", v_next, stop), body, chunk_end)
    _join([v, *counts], [start, *[no_bytes] * n_queries], chunk, [v_next, *stepped], body)

    builder.position_at_end(chunk_end)
    widened = [builder.add(s, _widen_byte_counts(builder, c))
               for s, c in zip(sums, stepped, strict=True)]
    builder.cbranch(builder.icmp_signed("<", stop, n_vectors), chunk, done)
    _join([start, *sums], [zero, *[no_words] * n_queries], entry, [stop, *widened], chunk_end)

    builder.position_at_end(done)
    finals = [builder.phi(_WORDS) for _ in range(n_queries)]
    _join(finals, [no_words] * n_queries, entry, widened, chunk_end)
    return _lane_sums(context, builder, signature, finals)


def _distances_typed(codegen, row, *queries):
    # The typing of a row-against-queries intrinsic: contiguous uint64 rows in, one int64
    # distance per query out (a tuple for several); None (no match) for other arrays.
    if not all(isinstance(a, types.Array) and a.ndim == 1 and a.layout == "C"
               and a.dtype == types.uint64 for a in (row, *queries)):
        return None
    out = types.int64 if len(queries) == 1 else types.UniTuple(types.int64, len(queries))
    return out(row, *queries), codegen


@intrinsic
def nibble_hamming(typingctx, a, q):
    """Hamming distance over the whole 4-word vectors of contiguous uint64 rows ``a`` and ``q``
    (the caller adds the last ``len % 4`` words), by byte popcounts (see above)."""
    return _distances_typed(_nibble_codegen, a, q)


@intrinsic
def nibble_hamming4(typingctx, a, q0, q1, q2, q3):
    """As :func:`nibble_hamming` for one row against four queries: each row vector is loaded
    once for the four (measured: 1 row x 4 queries, 2 x 4, 4 x 2 and 1 x 8 within 2 %)."""
    return _distances_typed(_nibble_codegen, a, q0, q1, q2, q3)


# ------------------------------------------ the AVX2 path's batched popcount (Harley-Seal)
# Harley and Seal's carry-save adders (Mula, Kurz and Lemire, "Faster population counts using
# AVX2 instructions", 2018): 16 vectors of row ^ query are added bitwise into running ones,
# twos, fours and eights vectors (15 adders of 5 logic operations), and only the sixteens are
# popcounted, once per 16 vectors, instead of a nibble lookup per vector. With each row vector
# loaded once for four queries, in L1 on the AMD EPYC (Zen 3), it is 1.14x the byte counts above
# on one thread and 1.04x with both cores busy (benchmarks/bench_memory.py's ceiling loops).

_HARLEY_SEAL_BLOCK = 16  # vectors per block


def _carry_save(builder, a, x, y):
    # a + x + y bitwise: (carries, sums).
    u = builder.xor(a, x)
    return builder.or_(builder.and_(a, x), builder.and_(u, y)), builder.xor(u, y)


def _four_into_twos(builder, ones, twos, d):
    # Four vectors added into the running ones and twos: (the fours carried out, ones, twos).
    twos_a, ones = _carry_save(builder, ones, d[0], d[1])
    twos_b, ones = _carry_save(builder, ones, d[2], d[3])
    fours, twos = _carry_save(builder, twos, twos_a, twos_b)
    return fours, ones, twos


def _harley_seal_block(builder, ctpop, state, d):
    # One block of 16 vectors into a query's (ones, twos, fours, eights, sixteens' popcount).
    ones, twos, fours, eights, total = state
    b = builder
    fours_a, ones, twos = _four_into_twos(b, ones, twos, d[0:4])
    fours_b, ones, twos = _four_into_twos(b, ones, twos, d[4:8])
    eights_a, fours = _carry_save(b, fours, fours_a, fours_b)
    fours_a, ones, twos = _four_into_twos(b, ones, twos, d[8:12])
    fours_b, ones, twos = _four_into_twos(b, ones, twos, d[12:16])
    eights_b, fours = _carry_save(b, fours, fours_a, fours_b)
    sixteens, eights = _carry_save(b, eights, eights_a, eights_b)
    return [ones, twos, fours, eights, b.add(total, b.call(ctpop, [sixteens]))]


def _harley_seal_codegen(context, builder, signature, args):
    # sum over whole 4-word vectors v < len // 4 of popcount(a[v] ^ q_k[v]), one per query k:
    # whole blocks of 16 vectors by carry-save adders, the vectors after them one by one.
    row, queries, n_vectors = _row_and_queries(context, builder, signature, args)
    n_queries = len(queries)
    n_blocks = builder.sdiv(n_vectors, ir.Constant(_I64, _HARLEY_SEAL_BLOCK))
    ctpop = builder.module.declare_intrinsic("llvm.ctpop.v4i64",
                                             fnty=ir.FunctionType(_WORDS, [_WORDS]))
    zero = ir.Constant(_I64, 0)
    one = ir.Constant(_I64, 1)
    no_words = ir.Constant(_WORDS, [0] * 4)
    entry = builder.block
    blocks = builder.append_basic_block("harley_seal_blocks")
    blocks_done = builder.append_basic_block("harley_seal_blocks_done")
    rest = builder.append_basic_block("harley_seal_rest")
    done = builder.append_basic_block("harley_seal_done")
    builder.cbranch(builder.icmp_signed(">", n_blocks, zero), blocks, blocks_done)

    builder.position_at_end(blocks)
    block = builder.phi(_I64)
    states = [[builder.phi(_WORDS) for _ in range(5)] for _ in range(n_queries)]
    first = builder.mul(block, ir.Constant(_I64, _HARLEY_SEAL_BLOCK))
    at = [builder.add(first, ir.Constant(_I64, i)) for i in range(_HARLEY_SEAL_BLOCK)]
    rows = [builder.load(builder.gep(row, [v]), align=8) for v in at]
    stepped = [_harley_seal_block(builder, ctpop, state, [
        builder.xor(x, builder.load(builder.gep(q, [v]), align=8)) for x, v in zip(rows, at,
                                                                                 strict=True)])
        for state, q in zip(states, queries, strict=True)]
    block_next = builder.add(block, one)
    builder.cbranch(builder.icmp_signed("<", block_next, n_blocks), blocks, blocks_done)
    _join([block], [zero], entry, [block_next], blocks)
    for state, new in zip(states, stepped, strict=True):
        _join(state, [no_words] * 5, entry, new, blocks)

    builder.position_at_end(blocks_done)  # each query's count so far, weighted 16, 8, 4, 2, 1
    ends = [[builder.phi(_WORDS) for _ in range(5)] for _ in range(n_queries)]
    counted = []
    for end, new in zip(ends, stepped, strict=True):
        _join(end, [no_words] * 5, entry, new, blocks)
        ones, twos, fours, eights, total = end
        count = builder.shl(total, ir.Constant(_WORDS, [4] * 4))
        for shift, bits in ((3, eights), (2, fours), (1, twos), (0, ones)):
            count = builder.add(count, builder.shl(builder.call(ctpop, [bits]),
                                                   ir.Constant(_WORDS, [shift] * 4)))
        counted.append(count)
    rest_start = builder.mul(n_blocks, ir.Constant(_I64, _HARLEY_SEAL_BLOCK))
    builder.cbranch(builder.icmp_signed("<", rest_start, n_vectors), rest, done)

    builder.position_at_end(rest)  # fewer than 16 vectors, one ctpop each
    v = builder.phi(_I64)
    sums = [builder.phi(_WORDS) for _ in range(n_queries)]
    x = builder.load(builder.gep(row, [v]), align=8)
    added = [builder.add(s, builder.call(ctpop, [builder.xor(x, builder.load(
        builder.gep(q, [v]), align=8))])) for s, q in zip(sums, queries, strict=True)]
    v_next = builder.add(v, one)
    builder.cbranch(builder.icmp_signed("<", v_next, n_vectors), rest, done)
    _join([v, *sums], [rest_start, *counted], blocks_done, [v_next, *added], rest)

    builder.position_at_end(done)
    finals = [builder.phi(_WORDS) for _ in range(n_queries)]
    _join(finals, counted, blocks_done, added, rest)
    return _lane_sums(context, builder, signature, finals)


@intrinsic
def harley_seal_hamming4(typingctx, a, q0, q1, q2, q3):
    """As :func:`nibble_hamming4`, by carry-save adders (see above)."""
    return _distances_typed(_harley_seal_codegen, a, q0, q1, q2, q3)
