"""The numba kernels against plain numpy, on random inputs (hypothesis) and edge cases.

Every test here runs under every kernel path (the ``kernel_path`` fixture in conftest.py).
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from benchmarks.bench_memory import radius_for
from sdmtool.errors import UsageError
from sdmtool.memory import SDM, kernels
from sdmtool.memory.kernels.choice import forced_path

pytestmark = pytest.mark.usefixtures("kernel_path")

def test_the_fixture_binds_the_path_it_names(kernel_path):
    assert kernels.PATH == kernel_path
    assert set(kernels.CHOICE.values()) == {kernel_path}
    for name, kernel in kernels.KERNELS[kernel_path]._asdict().items():
        assert getattr(kernels, name) is kernel
    for other in set(kernels.PATHS) - {kernel_path}:
        assert kernels.hamming_scan_many is not kernels.KERNELS[other].hamming_scan_many


@pytest.mark.parametrize("setting, expected", [
    (None, None), ("", None), ("auto", None), (" Auto ", None),
    ("vector", "vector"), (" Scalar ", "scalar"), ("avx2", "avx2"),
])
def test_the_variable_forces_a_path_or_leaves_the_choice_to_measurement(setting, expected):
    assert forced_path(setting) == expected


def test_a_bad_path_setting_names_the_variable_and_the_choices():
    with pytest.raises(UsageError, match=r"SDMTOOL_KERNELS must be auto, scalar, vector, avx2, "
                                         r"got 'fast'"):
        forced_path("fast")


def _fresh_process(setting: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, SDMTOOL_KERNELS=setting)
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env)


def test_the_variable_picks_the_path_at_import_and_a_bad_one_is_one_cli_error_line():
    forced = _fresh_process("avx2", "-c", "from sdmtool.memory import kernels; "
                                          "print(kernels.PATH, kernels.hamming_scan.__name__, "
                                          "kernels.write_counters.__name__)")
    assert forced.stdout.split() == ["avx2", "avx2_hamming_scan", "vector_write_counters"]
    bad = _fresh_process("bogus", "-c", "from sdmtool.cli import main; main()", "run",
                         "recipes/theory.toml", "--dry-run")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "error: environment variable SDMTOOL_KERNELS must be auto, scalar, vector, avx2, got "
        "'bogus'."]


@settings(max_examples=40, deadline=None)
@given(width=st.integers(1, 300), n=st.integers(1, 40), n_cues=st.integers(1, 9),
       seed=st.integers(0, 2**32 - 1))
def test_packed_hamming_equals_unpacked_count(width, n, n_cues, seed):
    mem = SDM(storage="bits", item_width=width, radius=0, n_locations=n, seed=seed)
    cues = np.random.default_rng(seed).integers(0, 2, (n_cues, width), dtype=np.uint8)
    expected = (mem.addresses_[None, :, :] != cues[:, None, :]).sum(axis=2)
    np.testing.assert_array_equal(mem.distances_many(cues), expected)
    np.testing.assert_array_equal(mem.distances(cues[0]), expected[0])


def assert_hamming_scans(addresses: np.ndarray, queries: np.ndarray, expected: np.ndarray, one: int) -> None:
    """Every Hamming scan, plain and threaded, of query `one` alone and of all the queries, gives
    `expected` (the distances numpy counts): the tests differ only in the rows they scan."""
    for scan in (kernels.hamming_scan, kernels.hamming_scan_parallel):
        out = np.empty(len(addresses), np.int64)
        scan(addresses, queries[one], out)
        np.testing.assert_array_equal(out, expected[one])
    for scan in (kernels.hamming_scan_many, kernels.hamming_scan_many_parallel):
        out = np.empty((len(queries), len(addresses)), np.int64)
        scan(addresses, queries, out)
        np.testing.assert_array_equal(out, expected)


def test_threaded_and_blocked_scans_equal_the_plain_ones():
    rng = np.random.default_rng(0)
    addresses = rng.integers(0, 2**63, (101, 9), dtype=np.uint64)
    queries = rng.integers(0, 2**63, (7, 9), dtype=np.uint64)
    expected = np.bitwise_count(addresses[None] ^ queries[:, None]).sum(axis=2)
    assert_hamming_scans(addresses, queries, expected, 2)


@settings(max_examples=25, deadline=None)
@given(width=st.integers(1, 50), n=st.integers(1, 30), seed=st.integers(0, 2**32 - 1))
def test_l1_scans_equal_numpy(width, n, seed):
    rng = np.random.default_rng(seed)
    for a, q, scans in (
        (rng.integers(0, 256, (n, width)).astype(np.uint8),
         rng.integers(0, 256, width).astype(np.uint8),
         (kernels.l1_scan_uint8, kernels.l1_scan_uint8_parallel)),
        (rng.normal(size=(n, width)), rng.normal(size=width),
         (kernels.l1_scan_float, kernels.l1_scan_float_parallel)),
    ):
        expected = np.abs(a.astype(np.float64) - q.astype(np.float64)).sum(axis=1)
        for scan in scans:
            out = np.empty(n, np.float64 if a.dtype == np.float64 else np.int64)
            scan(a, q, out)
            np.testing.assert_allclose(out, expected, rtol=1e-12)


def test_batched_l1_scans_equal_numpy_on_every_path():
    # 101 rows: three whole tiles of 32 and a short one; 7 queries.
    rng = np.random.default_rng(5)
    a = rng.integers(0, 256, (101, 37)).astype(np.uint8)
    q = rng.integers(0, 256, (7, 37)).astype(np.uint8)
    expected = np.abs(q[:, None].astype(np.int64) - a[None].astype(np.int64)).sum(axis=2)
    for path, k in kernels.KERNELS.items():
        for scan in (k.l1_scan_many_uint8, k.l1_scan_many_uint8_parallel):
            out = np.full((7, 101), -1, np.int64)
            scan(a, q, out)
            np.testing.assert_array_equal(out, expected, err_msg=path)


def test_uint8_memory_scans_a_batch_as_it_scans_each_cue():
    rng = np.random.default_rng(6)
    mem = SDM(storage="numbers", number_dtype="uint8", item_width=40, radius=40 * 60, n_locations=70, seed=2)
    cues = rng.integers(0, 256, (9, 40)).astype(np.uint8)
    batch = mem.distances_many(cues)
    np.testing.assert_array_equal(batch, np.stack([mem.distances(c) for c in cues]))
    stored = mem.packed_addresses_.astype(np.int64)
    np.testing.assert_array_equal(batch, np.abs(cues[:, None].astype(np.int64) - stored[None]).sum(axis=2))


def test_counter_sums_survive_the_int16_flush():
    rng = np.random.default_rng(1)
    counters = rng.choice(np.array([-127, 127, 5], np.int8), size=(700, 33))
    rows = rng.integers(0, 700, 600).astype(np.int64)  # > 256 rows: several flushes
    total = np.zeros(33, np.int32)
    kernels.sum_counter_rows(counters, rows, total)
    np.testing.assert_array_equal(total, counters[rows].astype(np.int64).sum(axis=0))


@settings(max_examples=25, deadline=None)
@given(width=st.integers(1, 100), n_rows=st.integers(0, 600), seed=st.integers(0, 2**32 - 1))
def test_packed_bit_sums_equal_unpacked(width, n_rows, seed):
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2, (50, width), dtype=np.uint8)
    packed = np.packbits(bits, axis=1, bitorder="little")
    rows = rng.integers(0, 50, n_rows).astype(np.int64)
    total = np.zeros(packed.shape[1] * 8, np.int32)
    kernels.sum_packed_bit_rows(packed, rows, total)
    np.testing.assert_array_equal(total[:width], bits[rows].sum(axis=0))


def test_counter_write_saturates_in_int8():
    counters = np.array([[126, -126, 0], [127, -127, 3]], np.int8)
    signs = np.array([1, -1, -1], np.int8)
    kernels.write_counters(counters, np.array([0, 1, 0], np.int64), signs, -127, 127)
    np.testing.assert_array_equal(counters, [[127, -127, -2], [127, -127, 2]])


@njit
def _popcounts(words):
    out = np.empty(words.shape[0], np.uint64)
    for i in range(words.shape[0]):
        out[i] = kernels.popcount64(words[i])
    return out


def test_intrinsic_popcount_equals_bitwise_count():
    rng = np.random.default_rng(4)
    words = np.concatenate([
        np.array([0, 2**64 - 1, 1, 2**63, 0x5555555555555555, 0xAAAAAAAAAAAAAAAA], np.uint64),
        rng.integers(0, 2**64 - 1, 200, dtype=np.uint64, endpoint=True),
    ])
    got = _popcounts(words)
    np.testing.assert_array_equal(got, np.bitwise_count(words).astype(np.uint64))
    assert got[0] == 0 and got[1] == 64


@settings(max_examples=30, deadline=None)
@given(width=st.integers(1, 11), n=st.integers(1, 70), n_q=st.integers(1, 9),
       seed=st.integers(0, 2**32 - 1))
def test_unrolled_scans_cover_every_word_and_query(width, n, n_q, seed):
    # Odd word counts and query counts not a multiple of 4 exercise the remainder loops.
    rng = np.random.default_rng(seed)
    addresses = rng.integers(0, 2**64 - 1, (n, width), dtype=np.uint64, endpoint=True)
    queries = rng.integers(0, 2**64 - 1, (n_q, width), dtype=np.uint64, endpoint=True)
    expected = np.bitwise_count(addresses[None] ^ queries[:, None]).sum(axis=2)
    for scan in (kernels.hamming_scan, kernels.hamming_scan_parallel):
        out = np.empty(n, np.int64)
        scan(addresses, queries[-1], out)
        np.testing.assert_array_equal(out, expected[-1])
    for scan in (kernels.hamming_scan_many, kernels.hamming_scan_many_parallel):
        out = np.empty((n_q, n), np.int64)
        scan(addresses, queries, out)
        np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize("n", [1, 2, 63, 64, 65, 130, 257])
@pytest.mark.parametrize("n_q", [1, 2, 3, 4, 5, 8, 11])
def test_batched_scans_cover_odd_tiles_and_query_remainders(n, n_q):
    # n around the tile sizes (odd last tiles, one row left after the row pairs); n_q not a
    # multiple of 4 (the remainder queries).
    rng = np.random.default_rng(n * 100 + n_q)
    addresses = rng.integers(0, 2**64 - 1, (n, 13), dtype=np.uint64, endpoint=True)
    queries = rng.integers(0, 2**64 - 1, (n_q, 13), dtype=np.uint64, endpoint=True)
    expected = np.bitwise_count(addresses[None] ^ queries[:, None]).sum(axis=2)
    for scan in (kernels.hamming_scan_many, kernels.hamming_scan_many_parallel):
        out = np.full((n_q, n), -1, np.int64)
        scan(addresses, queries, out)
        np.testing.assert_array_equal(out, expected)


def test_l1_uint8_scan_does_not_overflow_its_int32_partial_sums():
    # 2**23 + 2**16 bytes of |255 - 0|: above 2**31 in all, so one int32 sum would wrap.
    width = (1 << 23) + (1 << 16)
    addresses = np.full((2, width), 255, np.uint8)
    addresses[1, :50] = 0
    out = np.zeros(2, np.int64)
    for scan in (kernels.l1_scan_uint8, kernels.l1_scan_uint8_parallel):
        scan(addresses, np.zeros(width, np.uint8), out)
        np.testing.assert_array_equal(out, [255 * width, 255 * (width - 50)])


@settings(max_examples=25, deadline=None)
@given(width=st.integers(1, 80), n_rows=st.integers(0, 600), low=st.integers(-128, -1),
       seed=st.integers(0, 2**32 - 1))
def test_counter_sums_equal_numpy_for_any_row_count(width, n_rows, low, seed):
    # Row counts not a multiple of 4 (the remainder rows), above 256 (the int16 flush) and
    # counters on the lowest bound (-128: 256 of them still fit int16).
    rng = np.random.default_rng(seed)
    counters = rng.integers(low, 128, (40, width), dtype=np.int8)
    counters[0] = low
    rows = rng.integers(0, 40, n_rows).astype(np.int64)
    total = np.zeros(width, np.int32)
    kernels.sum_counter_rows(counters, rows, total)
    np.testing.assert_array_equal(total, counters[rows].astype(np.int64).sum(axis=0))


@settings(max_examples=25, deadline=None)
@given(width=st.integers(1, 100), bounds=st.tuples(st.integers(-128, -1), st.integers(1, 127)),
       seed=st.integers(0, 2**32 - 1))
def test_counter_writes_equal_a_clipped_numpy_step(width, bounds, seed):
    low, high = bounds
    rng = np.random.default_rng(seed)
    counters = rng.integers(low, high + 1, (6, width), dtype=np.int8)
    counters[0, : width // 2] = low
    counters[1, : width // 2] = high
    signs = (rng.integers(0, 2, width) * 2 - 1).astype(np.int8)
    rows = np.array([0, 1, 3, 3, 5], np.int64)  # row 3 twice: two steps
    expected = counters.astype(np.int64)
    for r in rows:
        expected[r] = np.clip(expected[r] + signs, low, high)
    kernels.write_counters(counters, rows, signs, low, high)
    np.testing.assert_array_equal(counters, expected)


@pytest.mark.parametrize("width", [1, 64, 1_000, 3_001])
def test_benchmark_radius_honours_the_activation_fraction(width):
    # Exact binomial CDF: the radius is the largest one whose CDF stays within the fraction.
    from itertools import accumulate
    from math import comb
    cdf = [c / 2**width for c in accumulate(comb(width, k) for k in range(width + 1))]
    for fraction in (0.001, 0.01, 0.1, 0.3):
        r = radius_for(width, fraction)
        assert r == sum(c <= fraction for c in cdf) - 1, fraction


@settings(max_examples=25, deadline=None)
@given(width=st.integers(1, 700), sizes=st.lists(st.integers(1, 600), min_size=1, max_size=5),
       seed=st.integers(0, 2**32 - 1))
def test_block_read_outs_equal_numpy_thresholds(width, sizes, seed):
    # Each query's rows (repeats allowed) summed and thresholded; the closest row read alone.
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2, (40, width), dtype=np.uint8)
    counters = rng.integers(-2, 3, (40, width)).astype(np.int8)
    tie_bits = rng.integers(0, 2, width, dtype=np.uint8)
    held = rng.integers(0, 40, sum(sizes)).astype(np.int64)
    n_held = np.array(sizes, np.int64)
    starts = np.concatenate([[0], np.cumsum(n_held)[:-1]]).astype(np.int64)
    packed = np.packbits(bits, axis=1, bitorder="little")
    for data, read_outs, values, offset in (
            (packed, (kernels.bits_read_outs, kernels.bits_read_outs_parallel), bits, True),
            (counters, (kernels.counters_read_outs, kernels.counters_read_outs_parallel),
             counters, False)):
        for read_out in read_outs:
            out = np.empty((len(sizes), width), np.uint8)
            closest = np.empty_like(out)
            read_out(data, held, starts, n_held, tie_bits, out, closest)
            for j, (start, size) in enumerate(zip(starts, sizes, strict=True)):
                for rows, got in ((held[start: start + size], out[j]),
                                  (held[start: start + 1], closest[j])):
                    twice = 2 * values[rows].astype(np.int64).sum(axis=0) - (
                        rows.size if offset else 0)
                    np.testing.assert_array_equal(
                        got, np.where(twice > 0, 1, np.where(twice == 0, tie_bits, 0)))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), m=st.integers(1, 6), limit=st.integers(1, 300),
       seed=st.integers(0, 2**32 - 1))
def test_block_activation_equals_numpy(n, m, limit, seed):
    # Distances with many ties (and NaNs for floats), some locations holding nothing.
    rng = np.random.default_rng(seed)
    writes = rng.integers(0, 2, n) * rng.integers(0, 3, n)
    writes[rng.integers(0, n)] = 1
    for d in (rng.integers(0, 12, (m, n)),
              np.where(rng.random((m, n)) < 0.1, np.nan, rng.integers(0, 12, (m, n)) / 2)):
        radii = rng.integers(-1, 13, m).astype(np.float64)
        for activate in (kernels.activate_many, kernels.activate_many_parallel):
            held, starts, n_held, n_active, fallback = activate(d, radii, limit, writes)
            for j in range(m):
                within = np.flatnonzero(d[j] <= radii[j])
                active = within[np.argsort(d[j, within], kind="stable")][:limit]
                expected = active[writes[active] > 0]
                assert n_active[j] == active.size
                assert fallback[j] == (expected.size == 0)
                if expected.size == 0:
                    written = np.flatnonzero(writes > 0)
                    expected = written[[np.nanargmin(d[j, written])]] if not np.all(
                        np.isnan(d[j, written])) else written[:1]
                np.testing.assert_array_equal(held[starts[j]: starts[j] + n_held[j]], expected)


@pytest.mark.parametrize("words", [1, 3, 4, 5, 60, 63, 64, 65, 68, 123, 124, 125, 128, 129, 249,
                                   642])
def test_long_rows_cross_every_byte_count_flush(words):
    # The avx2 path counts bytes over 31 vectors (124 words) before widening in single scans:
    # rows of all ones against zeros put 8 in every byte lane each vector, the most a lane can
    # take (248), and lengths around 124 words and its multiples end a chunk early, late and
    # exactly. Its batched scans add blocks of 16 vectors (64 words) in carry-save adders, then
    # the vectors and words after the last block: all ones carry into every adder, and lengths
    # around 64 words leave no block, one exactly, or one and a rest.
    rng = np.random.default_rng(words)
    addresses = np.full((5, words), 2**64 - 1, np.uint64)
    addresses[1:] = rng.integers(0, 2**64 - 1, (4, words), dtype=np.uint64, endpoint=True)
    queries = np.zeros((6, words), np.uint64)
    queries[1:] = rng.integers(0, 2**64 - 1, (5, words), dtype=np.uint64, endpoint=True)
    expected = np.bitwise_count(addresses[None] ^ queries[:, None]).sum(axis=2)
    assert expected[0, 0] == 64 * words
    assert_hamming_scans(addresses, queries, expected, 0)
