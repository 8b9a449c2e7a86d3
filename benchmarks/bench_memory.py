"""Speed of the SDM engine beside numpy and faiss, all on the same addresses in one run.

For N = 10,000 and 100,000 hard locations and D = 41,064 and 82,024 address bits (the paper's
navigation vectors), with the radius set for about 1 % activation:
- the naive numpy baseline ``np.bitwise_count(np.bitwise_xor(A, q)).sum(1)``;
- faiss ``IndexBinaryFlat``: range search and knn (k = 2), default settings and with
  ``faiss.cvar.hamming_batch_size = 32``;
- ours: scan only, full read (scan + accumulate of activated rows + threshold, bits storage),
  counters write and read, and the arithmetic L1 scan on uint8 x 5,120 at N = 10,000;
- the machine's read bandwidth and the bound it implies (address bytes per query / bandwidth):
  a 1 GiB probe at the start, and per size the time all threads take just to read the same
  address bytes, timed in the same interleaved rounds (the "bound" column).
Single queries and batches of 64 (per-query time). Figures go under results["memory"].
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from numba import njit, prange

from sdmtool.memory import SDM, kernels

SIZES_N = (10_000, 100_000)
SIZES_D = (41_064, 82_024)
BATCH = 64
L1_WIDTH = 5_120
# Counters for N x D int8 are 8.2 GB at N = 100,000, D = 82,024: left out to spare the machine.
COUNTERS_MAX_BYTES = 5_000_000_000


@njit(cache=True)
def _sum_chunk(a):
    total = np.uint64(0)
    for i in range(a.shape[0]):
        total += a[i]
    return total


@njit(cache=True, parallel=True)
def _sum_words(a, chunk):
    # Each thread sums whole chunks in a separate (vectorised) function, like the scans do.
    n_chunks = a.shape[0] // chunk
    partial = np.zeros(n_chunks, dtype=np.uint64)
    for c in prange(n_chunks):
        partial[c] = _sum_chunk(a[c * chunk: (c + 1) * chunk])
    return partial.sum()


def measure_bandwidth() -> float:
    """Read bandwidth in bytes/s: all threads summing a 1 GiB array (best of 10)."""
    words = np.ones(1 << 27, dtype=np.uint64)
    chunk = 1 << 16
    _sum_words(words[: 4 * chunk], chunk)
    best = min(_timed(lambda: _sum_words(words, chunk)) for _ in range(10))
    return words.nbytes / best


def _timed(call) -> float:
    start = time.perf_counter()
    call()
    return time.perf_counter() - start


def radius_for(width: int, fraction: float = 0.01) -> int:
    """Largest radius whose Binomial(width, 1/2) CDF stays at or below ``fraction`` (so a random
    cue activates about that fraction of uniform random hard locations); -1 if none does."""
    log_total = width * math.log(2)
    cdf = 0.0
    for r in range(width + 1):
        cdf += math.exp(math.lgamma(width + 1) - math.lgamma(r + 1) - math.lgamma(width - r + 1)
                        - log_total)
        if cdf > fraction:
            return r - 1
    return width


def cold_start_ms(numba_cache_dir: str | None = None) -> float:
    """A fresh interpreter's import plus first write and read on a small memory; with
    ``numba_cache_dir`` pointing at an empty folder this includes compiling the kernels."""
    code = ("import time; t = time.perf_counter(); import numpy as np; "
            "from sdmtool.memory import SDM; m = SDM(storage='counters', item_width=256, "
            "radius=100, n_locations=1000); x = np.zeros(256, np.uint8); m.write(x); m.read(x); "
            "print((time.perf_counter() - t) * 1e3)")
    env = dict(os.environ)
    if numba_cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = numba_cache_dir
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env)
    return float(run.stdout.strip())


def interleaved_ms(contenders: dict, rounds: int) -> dict[str, float]:
    """Fastest ms per item for each contender, timed in interleaved rounds.

    ``contenders``: name -> (call, items per call, needs a warm-up call). On a shared machine a
    burst of other work then hits every contender alike, and the minimum over rounds drops it.
    Single queries (1 item) run three times per round.
    """
    for call, _, warm in contenders.values():
        if warm:
            call()  # JIT, caches, page faults
    best = dict.fromkeys(contenders, math.inf)
    for _ in range(rounds):
        for name, (call, per, _) in contenders.items():
            for _ in range(3 if per == 1 else 1):
                best[name] = min(best[name], _timed(call) * 1e3 / per)
    return best


def faiss_contenders(codes: np.ndarray, single: np.ndarray, batch: np.ndarray,
                     radius: int) -> dict:
    """faiss IndexBinaryFlat range search and knn (k = 2), default and tuned batch size."""
    import faiss

    index = faiss.IndexBinaryFlat(codes.shape[1] * 8)
    index.add(codes)
    default_batch = faiss.cvar.hamming_batch_size

    def with_batch_size(size, call):
        def timed_call():
            faiss.cvar.hamming_batch_size = size
            call()
            faiss.cvar.hamming_batch_size = default_batch
        return timed_call

    contenders = {}
    # faiss' range search keeps distances < radius, ours <= radius. No JIT: no warm-up.
    for label, size in (("default", default_batch), ("tuned", 32)):
        contenders[f"faiss_range_single_{label}"] = (
            with_batch_size(size, lambda: index.range_search(single, radius + 1)), 1, False)
        contenders[f"faiss_knn_single_{label}"] = (
            with_batch_size(size, lambda: index.search(single, 2)), 1, False)
        contenders[f"faiss_range_batch_{label}"] = (
            with_batch_size(size, lambda: index.range_search(batch, radius + 1)), BATCH, False)
        contenders[f"faiss_knn_batch_{label}"] = (
            with_batch_size(size, lambda: index.search(batch, 2)), BATCH, False)
    return contenders


def bench_size(n: int, width: int, bandwidth: float) -> dict:
    radius = radius_for(width)
    rng = np.random.default_rng(n + width)
    mem = SDM(storage="bits", item_width=width, radius=radius, n_locations=n, seed=1)
    items = rng.integers(0, 2, (BATCH, width), dtype=np.uint8)
    mem.write_many(items)  # about half the locations hold data, as after learning a route
    single = rng.integers(0, 2, width, dtype=np.uint8)
    batch = rng.integers(0, 2, (BATCH, width), dtype=np.uint8)
    packed = mem.packed_addresses_
    q_packed = mem._addresses_of(single[None, :])
    b_packed = mem._addresses_of(batch)
    figures = {"radius": radius, "address_mb": packed.nbytes / 1e6,
               "activated_fraction": float(np.mean(mem.distances(single) <= radius)),
               "bandwidth_bound_from_probe": packed.nbytes / bandwidth * 1e3}
    flat = packed.reshape(-1)
    contenders = {
        # The bound: all threads just reading these same address bytes, in the same rounds.
        "bandwidth_bound_single": (lambda: _sum_words(flat, 1 << 16), 1, True),
        "numpy_single": (lambda: np.bitwise_count(np.bitwise_xor(packed, q_packed[0])).sum(1),
                         1, False),
        "ours_scan_single": (lambda: mem.distances(single), 1, True),
        "ours_scan_batch": (lambda: mem.distances_many(batch), BATCH, True),
        "ours_read_single": (lambda: mem.read(single), 1, True),
        "ours_read_batch": (lambda: mem.read_many(batch), BATCH, True),
    }
    contenders.update(faiss_contenders(packed.view(np.uint8), q_packed.view(np.uint8),
                                       b_packed.view(np.uint8), radius))
    figures.update(interleaved_ms(contenders, rounds=5 if n < 100_000 else 3))
    figures["bandwidth_gb_s"] = packed.nbytes / figures["bandwidth_bound_single"] / 1e6

    if n * width <= COUNTERS_MAX_BYTES:
        counters = SDM(storage="counters", item_width=width, radius=radius, n_locations=n,
                       seed=2)
        counters.write_many(items[:20])
        activated = counters.activate(single)[0]
        total = np.zeros(width, np.int32)
        figures.update(interleaved_ms({
            "ours_counters_write_single": (lambda: counters.write(single), 1, True),
            "ours_counters_read_single": (lambda: counters.read(single), 1, True),
            "ours_counter_sum_only": (
                lambda: kernels.sum_counter_rows(counters._data, activated, total), 1, True),
            "numpy_counter_sum": (
                lambda: counters._data[activated].sum(axis=0, dtype=np.int32), 1, False),
        }, rounds=3))
    return figures


def bench_l1(n: int = 10_000, width: int = L1_WIDTH) -> dict:
    rng = np.random.default_rng(3)
    mem = SDM(storage="numbers", number_dtype="uint8", item_width=width, radius=width * 80,
              n_locations=n, seed=3)
    single = rng.integers(0, 256, width).astype(np.uint8)
    batch = rng.integers(0, 256, (BATCH, width)).astype(np.uint8)
    stored = mem.packed_addresses_
    return interleaved_ms({
        "ours_l1_single": (lambda: mem.distances(single), 1, True),
        "ours_l1_batch": (lambda: mem.distances_many(batch), BATCH, True),
        "numpy_l1_single": (lambda: np.abs(stored.astype(np.int16) - single).sum(1), 1, False),
    }, rounds=3)


def _ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


def run(results: dict) -> None:
    started = time.perf_counter()
    bandwidth = measure_bandwidth()
    with tempfile.TemporaryDirectory() as empty_cache:
        compile_ms = cold_start_ms(empty_cache)
    figures: dict = {"bandwidth_gb_s": bandwidth / 1e9, "cold_start_ms": cold_start_ms(),
                     "cold_start_compile_ms": compile_ms, "sizes": {}}
    print(f"read bandwidth {bandwidth / 1e9:.1f} GB/s; cold start (import + first write and "
          f"read): {figures['cold_start_ms']:.0f} ms with numba's cache, {compile_ms:.0f} ms "
          f"compiling")
    header = (f"{'N':>7} {'D':>6} {'r':>6} {'act%':>5} | {'numpy':>7} {'faiss rng':>9} "
              f"{'faiss knn':>9} {'f rng b':>7} {'f rngb32':>8} {'f knnb32':>8} | "
              f"{'scan':>6} {'scan b':>6} {'read':>6} {'read b':>6} {'bound':>6} | "
              f"{'cnt wr':>6} {'cnt rd':>6} {'cnt sum':>7} {'np sum':>6}")
    print("times in ms per query (b = batch of 64, per query)")
    print(header)
    for n in SIZES_N:
        for width in SIZES_D:
            f = bench_size(n, width, bandwidth)
            figures["sizes"][f"N{n}_D{width}"] = f

            def cell(key, w=6, f=f):
                return f"{f[key]:>{w}.2f}" if key in f else f"{'-':>{w}}"

            print(f"{n:>7} {width:>6} {f['radius']:>6} {100 * f['activated_fraction']:>5.2f} | "
                  f"{cell('numpy_single', 7)} {cell('faiss_range_single_default', 9)} "
                  f"{cell('faiss_knn_single_default', 9)} {cell('faiss_range_batch_default', 7)} "
                  f"{cell('faiss_range_batch_tuned', 8)} {cell('faiss_knn_batch_tuned', 8)} | "
                  f"{cell('ours_scan_single')} {cell('ours_scan_batch')} "
                  f"{cell('ours_read_single')} {cell('ours_read_batch')} "
                  f"{cell('bandwidth_bound_single')} | {cell('ours_counters_write_single')} "
                  f"{cell('ours_counters_read_single')} {cell('ours_counter_sum_only', 7)} "
                  f"{cell('numpy_counter_sum')}", flush=True)
    print("bound = all threads only reading the same address bytes, in the same rounds: "
          + ", ".join(f"{k} {f['bandwidth_gb_s']:.1f} GB/s" for k, f in figures["sizes"].items()))
    figures["l1"] = bench_l1()
    l1 = figures["l1"]
    print(f"L1 scan uint8 x {L1_WIDTH}, N = 10,000: single {l1['ours_l1_single']:.2f} ms, "
          f"batch {l1['ours_l1_batch']:.2f} ms/query, numpy {l1['numpy_l1_single']:.2f} ms")
    figures["targets"] = targets(figures["sizes"])
    print("targets (ratios from this run):")
    for name, (value, goal, met) in figures["targets"].items():
        print(f"  {name:<58} {value:8.2f}  (target {goal}) {'met' if met else 'MISSED'}")
    figures["seconds"] = time.perf_counter() - started
    print(f"bench_memory took {figures['seconds']:.0f} s")
    results["memory"] = figures


def targets(sizes: dict) -> dict:
    """Each target as (measured, goal, met); worst case over the sizes where it applies."""
    def worst(key_fn):
        return min(key_fn(f) for f in sizes.values())

    single_vs_faiss = worst(lambda f: _ratio(min(f["faiss_range_single_default"],
                                                 f["faiss_knn_single_default"]),
                                             f["ours_scan_single"]))
    batch_vs_faiss = worst(lambda f: _ratio(min(f["faiss_range_batch_tuned"],
                                                f["faiss_knn_batch_tuned"]),
                                            f["ours_read_batch"]))
    vs_numpy_single = worst(lambda f: _ratio(f["numpy_single"], f["ours_scan_single"]))
    vs_numpy_batch = worst(lambda f: _ratio(f["numpy_single"], f["ours_scan_batch"]))
    big = {k: f for k, f in sizes.items() if k.startswith("N100000")}
    bound = max(_ratio(f["ours_scan_single"], f["bandwidth_bound_single"]) for f in big.values())
    out = {
        "single scan vs best faiss single (x faster, worst size)": (single_vs_faiss, ">= 1.0",
                                                                    single_vs_faiss >= 1.0),
        "batched read vs tuned faiss batch (x faster, worst size)": (batch_vs_faiss, ">= 1.5",
                                                                     batch_vs_faiss >= 1.5),
        "single scan vs numpy (x faster, worst size)": (vs_numpy_single, ">= 20",
                                                        vs_numpy_single >= 20),
        "batched scan vs numpy (x faster, worst size)": (vs_numpy_batch, ">= 20",
                                                         vs_numpy_batch >= 20),
        "N=100k single scan / bandwidth bound (worst D)": (bound, "<= 1.3", bound <= 1.3),
    }
    for key, f in big.items():
        single_rate = 1e3 / f["ours_read_single"]
        batch_rate = 1e3 / f["ours_read_batch"]
        out[f"{key} whole reads per second, single"] = (single_rate, ">= 40", single_rate >= 40)
        out[f"{key} whole reads per second, batch of 64"] = (batch_rate, ">= 180",
                                                             batch_rate >= 180)
    return out
