"""Speed of the SDM engine beside numpy and faiss, all on the same addresses in one run.

For N = 10,000 and 100,000 hard locations and D = 41,064 and 82,024 address bits (the paper's
navigation vectors), with the radius set for about 1 % activation:
- the naive numpy baseline ``np.bitwise_count(np.bitwise_xor(A, q)).sum(1)``, single and, for
  batches, the same expression over blocks of rows against the whole batch;
- faiss ``IndexBinaryFlat``: range search and knn (k = 2), default settings and with
  ``faiss.cvar.hamming_batch_size = 32``;
- ours, under every kernel path (scalar, vector, avx2, see sdmtool.memory.kernels) and under
  "auto" (each kernel family on the path measured fastest at first use) in the same
  interleaved rounds: scan only, full read (scan + accumulate of activated rows + threshold,
  bits storage), counters write and read, and the arithmetic L1 scan on uint8 x 5,120 at
  N = 10,000;
- the machine's read bandwidth and the bound it implies (address bytes per query / bandwidth):
  a 1 GiB probe at the start, and per size the time all threads take just to read the same
  address bytes, timed in the same interleaved rounds (the "bound" column).
- the chip's own ceiling: tight xor + popcount loops over data in L1 on every thread at once
  (bytes compared per second per core, the fastest of LLVM's own vector popcount, the avx2
  path's byte counts and its carry-save adders, one row against one query, one against four
  and four against four as the batched kernels do); each batched figure is shown as a share of
  it (above 100 % the ceiling would be no ceiling, and the targets say so), each single scan as
  a share of the read bound.
Single queries and batches of 64 (per-query time). ``--quick`` (``python -m benchmarks --quick
memory``) leaves out the largest size (N = 100,000, D = 82,024), the cold start with numba's
cache empty, faiss batches with its default batch size and numpy's batch at N = 100,000, and
times fewer rounds. It prints and records the CPU, the flags the
paths' code depends on and the path each kernel family took and why; the targets use "auto"
(or the path SDMTOOL_KERNELS forces). Figures go under results["memory"].
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np
from llvmlite import binding as llvm
from numba import njit, prange

from sdmtool.memory import SDM, kernels
from sdmtool.memory.kernels import choice
from sdmtool.memory.kernels.intrinsics import (
    harley_seal_hamming4,
    nibble_hamming,
    nibble_hamming4,
    popcount64,
)
from sdmtool.memory.kernels.vector import _rows4_hamming4

SIZES_N = (10_000, 100_000)
SIZES_D = (41_064, 82_024)
SIZES = tuple((n, d) for n in SIZES_N for d in SIZES_D)
QUICK_SIZES = SIZES[:-1]  # every size the targets name but N = 100,000, D = 82,024 (1 GB)
BATCH = 64
L1_WIDTH = 5_120
# Rows per block in the batched numpy baseline: (64, 16, D / 64) uint64 temporaries, about 5 MB.
NUMPY_BLOCK_ROWS = 16
# Counters for N x D int8 are 4.1-8.2 GB at N = 100,000: left out to spare the shared machine.
COUNTERS_MAX_BYTES = 1_000_000_000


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


def cold_start_ms(numba_cache_dir: str | None = None,
                  choice_cache_dir: str | None = None) -> float:
    """A fresh interpreter's import plus first write and read on a small memory; with
    ``numba_cache_dir`` pointing at an empty folder this includes compiling the kernels, with
    ``choice_cache_dir`` an empty folder, the first-use measurement of the kernel paths."""
    code = ("import time; t = time.perf_counter(); import numpy as np; "
            "from sdmtool.memory import SDM; m = SDM(storage='counters', item_width=256, "
            "radius=100, n_locations=1000); x = np.zeros(256, np.uint8); m.write(x); m.read(x); "
            "print((time.perf_counter() - t) * 1e3)")
    env = dict(os.environ)
    if numba_cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = numba_cache_dir
    if choice_cache_dir is not None:
        env[choice.CACHE_VARIABLE] = choice_cache_dir
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env)
    return float(run.stdout.strip())


def first_use_seconds(choice_cache_dir: str) -> float:
    """Seconds the first-use measurement of the kernel paths takes in a fresh process (numba's
    cache warm, an empty choice cache)."""
    code = "from sdmtool.memory import kernels; print(kernels.decision().seconds)"
    env = dict(os.environ, **{choice.CACHE_VARIABLE: choice_cache_dir})
    env.pop(kernels.PATH_VARIABLE, None)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env)
    return float(run.stdout.strip())


def cpu_description() -> dict:
    """The CPU model, LLVM's name for it, the flags the paths depend on, each family's path."""
    decision = kernels.decision()
    return {"model": choice.cpu_model(), "llvm_name": llvm.get_host_cpu_name(),
            "machine": kernels.MACHINE,
            "flags": [f for f in kernels.RELEVANT_FEATURES if f in kernels.FEATURES],
            "kernel_setting": CHOSEN_PATH, "kernel_choice": decision.choice,
            "kernel_choice_how": decision.how, "kernel_choice_timings_ms": decision.timings_ms,
            "kernel_choice_why": [decision.why(f) for f in kernels.FAMILIES]}


# ----------------------------------------------------------------- the chip's own ceiling

@njit(cache=True)
def _llvm_xor_popcount(rows, query, times):
    # LLVM's own vectorised ctpop (vpopcntq where there is one, a nibble lookup otherwise).
    total = np.uint64(0)
    for t in range(times):
        row = rows[t % rows.shape[0]]  # a new row each time: nothing to hoist out of the loop
        for w in range(row.shape[0]):
            total += popcount64(row[w] ^ query[w])
    return total


@njit(cache=True)
def _nibble_xor_popcount(rows, query, times):
    # The avx2 path's byte counts (intrinsics.nibble_hamming).
    total = 0
    for t in range(times):
        total += nibble_hamming(rows[t % rows.shape[0]], query)
    return total


@njit(cache=True)
def _llvm_xor_popcount4(rows, queries, times):
    # One row against four queries, the batched kernels' own shape: a row load serves four
    # xor + popcount, so loads do not bound the loop.
    total = np.uint64(0)
    for t in range(times):
        row = rows[t % rows.shape[0]]
        for w in range(row.shape[0]):
            x = row[w]
            total += (popcount64(x ^ queries[0, w]) + popcount64(x ^ queries[1, w])
                      + popcount64(x ^ queries[2, w]) + popcount64(x ^ queries[3, w]))
    return total


@njit(cache=True)
def _rows4_xor_popcount4(rows, queries, times):
    # Four rows against four queries, the vector path's batched tile (vector._rows4_hamming4
    # itself): each loaded vector serves four xor + popcount. Without it the batched scans ran
    # above the "ceiling" (137 % on a Zen 5), which was no ceiling.
    total = 0
    n = rows.shape[0]
    for t in range(times):
        d = _rows4_hamming4(rows[t % n], rows[(t + 1) % n], rows[(t + 2) % n], rows[(t + 3) % n],
                            queries[0], queries[1], queries[2], queries[3])
        for v in d:
            total += v
    return total


def _four_query_loop(hamming4):
    """A tight loop of ``hamming4(row, q0, q1, q2, q3)`` (an avx2 path intrinsic) over the rows."""
    @njit
    def loop(rows, queries, times):
        total = 0
        for t in range(times):
            d0, d1, d2, d3 = hamming4(rows[t % rows.shape[0]], queries[0], queries[1],
                                      queries[2], queries[3])
            total += d0 + d1 + d2 + d3
        return total
    return loop


def _on_every_thread(loop):
    """``loop`` run by every numba thread at once, each over its own copy of the data (rows[k],
    queries[k]), on the same OpenMP threads as the kernels: cores that share a physical core or
    a power budget slow each other down, as in the scans."""
    @njit(parallel=True)
    def run_everywhere(rows, queries, times):
        totals = np.zeros(rows.shape[0], dtype=np.int64)
        for k in prange(rows.shape[0]):
            totals[k] = loop(rows[k], queries[k], times)
        return totals.sum()
    return run_everywhere


_CEILING_LOOPS = {"llvm": (_on_every_thread(_llvm_xor_popcount), 1),
                  "nibble": (_on_every_thread(_nibble_xor_popcount), 1),
                  "llvm 1x4": (_on_every_thread(_llvm_xor_popcount4), 4),
                  "llvm 4x4": (_on_every_thread(_rows4_xor_popcount4), 16),
                  "nibble 1x4": (_on_every_thread(_four_query_loop(nibble_hamming4)), 4),
                  "harley-seal 1x4": (_on_every_thread(_four_query_loop(harley_seal_hamming4)), 4)}


def xor_popcount_ceiling(repeats: int = 7) -> dict[str, float]:
    """Bytes compared per second per core by tight xor + popcount loops over data in L1
    (6 rows of 512 words and the queries: 40 KB a thread), run on every thread at once: one row
    against one query with each popcount, one row against four queries (the avx2 path's
    batched shape) with each, and four rows against four queries (the vector path's batched
    tile); best of ``repeats``. A byte compared is one row byte against one query, as in the
    batched figures; each entry's second number is the row-query pairs one step compares."""
    rng = np.random.default_rng(7)
    threads = numba.get_num_threads()
    rows = rng.integers(0, 2**63, (threads, 6, 512), dtype=np.uint64)
    queries = rng.integers(0, 2**63, (threads, 4, 512), dtype=np.uint64)
    times = 20_000
    out = {}
    for name, (loop, pairs) in _CEILING_LOOPS.items():
        q = np.ascontiguousarray(queries[:, 0]) if pairs == 1 else queries
        loop(rows, q, 10)
        best = min(_timed(lambda loop=loop, q=q: loop(rows, q, times))
                   for _ in range(repeats))
        out[name] = times * rows.shape[2] * 8 * pairs / best  # each thread did this much
    return out


def on_path(path: str, call):
    """``call`` run under one kernel path (binding the path costs a dict update)."""
    def run_on_path():
        kernels.select(path)
        return call()
    return run_on_path


def numpy_batch_distances(packed: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """The naive numpy expression for a batch: blocks of rows against every query at once."""
    out = np.empty((queries.shape[0], packed.shape[0]), np.int64)
    for s in range(0, packed.shape[0], NUMPY_BLOCK_ROWS):
        block = packed[s: s + NUMPY_BLOCK_ROWS]
        out[:, s: s + NUMPY_BLOCK_ROWS] = np.bitwise_count(
            np.bitwise_xor(block[None], queries[:, None])).sum(axis=2)
    return out


def best_ms(call, per: int, repeats: int) -> float:
    """Fastest ms per item over ``repeats`` calls (for baselines too slow for every round)."""
    return min(_timed(call) for _ in range(repeats)) * 1e3 / per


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
                     radius: int, quick: bool = False) -> dict:
    """faiss IndexBinaryFlat range search and knn (k = 2), default and tuned batch size (with
    ``quick``, batches with the tuned size only: the one the targets and the table name)."""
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
        if quick and label == "default":
            continue
        contenders[f"faiss_range_batch_{label}"] = (
            with_batch_size(size, lambda: index.range_search(batch, radius + 1)), BATCH, False)
        contenders[f"faiss_knn_batch_{label}"] = (
            with_batch_size(size, lambda: index.search(batch, 2)), BATCH, False)
    return contenders


def bench_size(n: int, width: int, bandwidth: float, quick: bool = False) -> dict:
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
               "bandwidth_bound_from_probe": packed.nbytes / bandwidth * 1e3,
               "paths_agree": paths_agree(mem, batch)}
    flat = packed.reshape(-1)
    contenders = {
        # The bound: all threads just reading these same address bytes, in the same rounds.
        "bandwidth_bound_single": (lambda: _sum_words(flat, 1 << 16), 1, True),
        "numpy_single": (lambda: np.bitwise_count(np.bitwise_xor(packed, q_packed[0])).sum(1),
                         1, False),
    }
    for path in TIMED_PATHS:
        contenders.update({
            f"ours_scan_single_{path}": (on_path(path, lambda: mem.distances(single)), 1, True),
            f"ours_scan_batch_{path}": (on_path(path, lambda: mem.distances_many(batch)), BATCH,
                                        True),
            f"ours_read_single_{path}": (on_path(path, lambda: mem.read(single)), 1, True),
            f"ours_read_batch_{path}": (on_path(path, lambda: mem.read_many(batch)), BATCH, True),
        })
    contenders.update(faiss_contenders(packed.view(np.uint8), q_packed.view(np.uint8),
                                       b_packed.view(np.uint8), radius, quick))
    figures.update(interleaved_ms(contenders, rounds=(2 if n >= 100_000 else 3) if quick else 5 if n < 100_000 else 3))
    figures["bandwidth_gb_s"] = packed.nbytes / figures["bandwidth_bound_single"] / 1e6
    # The batched numpy baseline takes seconds per batch: timed on its own, fewer times (and
    # left out of a quick run at N = 100,000, where one batch of 64 takes tens of seconds).
    if not (quick and n >= 100_000):
        figures["numpy_batch"] = best_ms(lambda: numpy_batch_distances(packed, b_packed), BATCH,
                                         repeats=2 if n < 100_000 else 1)

    if n * width <= COUNTERS_MAX_BYTES:
        counters = SDM(storage="counters", item_width=width, radius=radius, n_locations=n,
                       seed=2)
        counters.write_many(items[:20])
        activated = counters.activate(single)[0]
        total = np.zeros(width, np.int32)
        contenders = {"numpy_counter_sum": (
            lambda: counters._data[activated].sum(axis=0, dtype=np.int32), 1, False)}
        for path in TIMED_PATHS:
            contenders.update({
                f"ours_counters_write_single_{path}": (
                    on_path(path, lambda: counters.write(single)), 1, True),
                f"ours_counters_read_single_{path}": (
                    on_path(path, lambda: counters.read(single)), 1, True),
                f"ours_counter_sum_only_{path}": (on_path(path, lambda: kernels.sum_counter_rows(
                    counters._data, activated, total)), 1, True),
            })
        figures.update(interleaved_ms(contenders, rounds=2 if quick else 3))
    kernels.select(CHOSEN_PATH)
    return figures


def paths_agree(mem: SDM, batch: np.ndarray) -> bool:
    """Every kernel path gives the same distances on the benchmark's own data."""
    results = []
    for path in kernels.PATHS:
        kernels.select(path)
        results.append((mem.distances_many(batch), mem.distances(batch[0])))
    kernels.select(CHOSEN_PATH)
    return all(np.array_equal(a, b) for r in results[1:] for a, b in zip(results[0], r, strict=True))


def bench_l1(n: int = 10_000, width: int = L1_WIDTH) -> dict:
    rng = np.random.default_rng(3)
    mem = SDM(storage="numbers", number_dtype="uint8", item_width=width, radius=width * 80,
              n_locations=n, seed=3)
    single = rng.integers(0, 256, width).astype(np.uint8)
    batch = rng.integers(0, 256, (BATCH, width)).astype(np.uint8)
    stored = mem.packed_addresses_
    contenders = {"numpy_l1_single": (lambda: np.abs(stored.astype(np.int16) - single).sum(1), 1,
                                      False)}
    for path in TIMED_PATHS:
        contenders[f"ours_l1_single_{path}"] = (on_path(path, lambda: mem.distances(single)), 1,
                                                True)
        contenders[f"ours_l1_batch_{path}"] = (on_path(path, lambda: mem.distances_many(batch)),
                                               BATCH, True)
    figures = interleaved_ms(contenders, rounds=3)
    kernels.select(CHOSEN_PATH)
    return figures


def _ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


CHOSEN_PATH = kernels.PATH  # "auto", or the path SDMTOOL_KERNELS forces
TIMED_PATHS = (*kernels.PATHS, "auto")


def batch_share_of_ceiling(f: dict, key: str, width: int, n: int, ceiling: float) -> float:
    """Bytes compared per second per core by a batched figure, as a share of the ceiling."""
    words = -(-width // 64)
    threads = numba.get_num_threads() if kernels.use_threads(n * words * BATCH) else 1
    return n * words * 8 / (f[key] / 1e3) / threads / ceiling


def run(results: dict) -> None:
    started = time.perf_counter()
    quick = results.get("options", {}).get("quick", False)
    cpu = cpu_description()
    print(f"CPU: {cpu['model']} (LLVM: {cpu['llvm_name']}, {cpu['machine']}, "
          f"{os.cpu_count()} CPUs); flags: {' '.join(cpu['flags']) or 'none of interest'}")
    print(f"kernel paths (SDMTOOL_KERNELS={CHOSEN_PATH}; every path is timed below, the targets "
          f"use auto):")
    for line in cpu["kernel_choice_why"]:
        print(f"  {line}")
    bandwidth = measure_bandwidth()
    ceiling = xor_popcount_ceiling()
    best_ceiling = max(ceiling.values())
    with (tempfile.TemporaryDirectory() as empty_numba, tempfile.TemporaryDirectory() as choices,
          tempfile.TemporaryDirectory() as warm_up):
        # A first measurement compiles (or loads) every candidate of every family into numba's
        # cache; the second, with a choice cache empty again, is the one a user's first use pays.
        first_use_warming = first_use_seconds(warm_up)
        first_use = first_use_seconds(choices)
        cold = sorted(cold_start_ms(choice_cache_dir=choices) for _ in range(5))
        compile_ms = math.nan if quick else cold_start_ms(empty_numba, choices)
    figures: dict = {"cpu": cpu, "bandwidth_gb_s": bandwidth / 1e9,
                     "ceiling_gb_s_per_core": {k: v / 1e9 for k, v in ceiling.items()},
                     "first_use_measurement_s": first_use,
                     "first_use_measurement_filling_numba_cache_s": first_use_warming,
                     "cold_start_ms": cold[2],
                     "cold_start_runs_ms": cold, "cold_start_compile_ms": compile_ms,
                     "quick": quick, "sizes": {}}
    print(f"read bandwidth {bandwidth / 1e9:.1f} GB/s; xor + popcount ceiling, in L1, every "
          f"core busy, GB/s per core: "
          + ", ".join(f"{v / 1e9:.1f} ({k})" for k, v in ceiling.items())
          + " (llvm: LLVM's popcount, nibble: the avx2 path's byte counts, harley-seal: its "
            "carry-save adders; 1x4: one row against four queries, 4x4: four rows against four, "
            "the vector path's tile)")
    print(f"first-use measurement of the kernel paths: {first_use:.2f} s with numba's cache "
          f"warm ({first_use_warming:.2f} s the first time, compiling or loading every "
          f"candidate); cold start (import + "
          f"first write and read, both caches warm): {cold[2]:.0f} ms (median of 5: "
          f"{', '.join(f'{c:.0f}' for c in cold)})"
          + ("" if quick else f", {compile_ms:.0f} ms compiling"))
    header = (f"{'N':>7} {'D':>6} {'r':>6} {'act%':>5} | {'numpy':>7} {'np b':>7} "
              f"{'faiss rng':>9} {'faiss knn':>9} {'f rngb32':>8} {'f knnb32':>8} | "
              f"{'path':>7} {'scan':>6} {'scan b':>6} {'read':>6} {'read b':>6} {'bound':>6} "
              f"{'bw%':>4} {'ceil%':>5} | {'cnt wr':>6} {'cnt rd':>6} {'cnt sum':>7}")
    print("times in ms per query (b = batch of 64, per query); bw% = read bound / single scan; "
          "ceil% = batched scan's bytes per second per core / the ceiling measured above")
    print(header)
    for n, width in QUICK_SIZES if quick else SIZES:
        f = bench_size(n, width, bandwidth, quick)
        figures["sizes"][f"N{n}_D{width}"] = f
        for path in TIMED_PATHS:
            f[f"ceiling_share_scan_batch_{path}"] = batch_share_of_ceiling(
                f, f"ours_scan_batch_{path}", width, n, best_ceiling)
            f[f"bound_share_scan_single_{path}"] = _ratio(
                f["bandwidth_bound_single"], f[f"ours_scan_single_{path}"])

        def cell(key, w=6, f=f, digits=2):
            return f"{f[key]:>{w}.{digits}f}" if key in f else f"{'-':>{w}}"

        for i, path in enumerate(TIMED_PATHS):
            left = (f"{n:>7} {width:>6} {f['radius']:>6} {100 * f['activated_fraction']:>5.2f} | "
                    f"{cell('numpy_single', 7)} {cell('numpy_batch', 7)} "
                    f"{cell('faiss_range_single_default', 9)} "
                    f"{cell('faiss_knn_single_default', 9)} "
                    f"{cell('faiss_range_batch_tuned', 8)} {cell('faiss_knn_batch_tuned', 8)}")
            if i:
                left = " " * len(left)
            print(f"{left} | {path:>7} {cell(f'ours_scan_single_{path}')} "
                  f"{cell(f'ours_scan_batch_{path}')} {cell(f'ours_read_single_{path}')} "
                  f"{cell(f'ours_read_batch_{path}')} "
                  f"{cell('bandwidth_bound_single') if not i else ' ' * 6} "
                  f"{100 * f[f'bound_share_scan_single_{path}']:>4.0f} "
                  f"{100 * f[f'ceiling_share_scan_batch_{path}']:>5.0f} | "
                  f"{cell(f'ours_counters_write_single_{path}')} "
                  f"{cell(f'ours_counters_read_single_{path}')} "
                  f"{cell(f'ours_counter_sum_only_{path}', 7)}", flush=True)
    print("bound = all threads only reading the same address bytes, in the same rounds: "
          + ", ".join(f"{k} {f['bandwidth_gb_s']:.1f} GB/s" for k, f in figures["sizes"].items()))
    print("every path gives the same distances: "
          + ("yes" if all(f["paths_agree"] for f in figures["sizes"].values()) else "NO"))
    # The ceiling again, now that the machine has warmed to the work: each loop's best of the two
    # measurements is the ceiling the targets use (on a shared machine a ceiling taken once, under
    # load, read below the scans it bounds: 108 % once on the Zen 5).
    again = xor_popcount_ceiling()
    ceiling = {k: max(v, again[k]) for k, v in ceiling.items()}
    best_ceiling = max(ceiling.values())
    figures["ceiling_gb_s_per_core"] = {k: v / 1e9 for k, v in ceiling.items()}
    figures["ceiling_gb_s_per_core_at_the_end"] = {k: v / 1e9 for k, v in again.items()}
    for (n, width), f in zip(QUICK_SIZES if quick else SIZES, figures["sizes"].values(), strict=True):
        for path in TIMED_PATHS:
            f[f"ceiling_share_scan_batch_{path}"] = batch_share_of_ceiling(
                f, f"ours_scan_batch_{path}", width, n, best_ceiling)
    print("the ceiling again at the end, GB/s per core: "
          + ", ".join(f"{v / 1e9:.1f} ({k})" for k, v in again.items())
          + f"; the targets' ceiling is each loop's best of the two, {best_ceiling / 1e9:.1f}; batched "
            "scans' shares of it, lowest to highest over paths and sizes: "
          + f"{100 * min(ceiling_shares(figures['sizes'])):.0f} to {100 * max(ceiling_shares(figures['sizes'])):.0f} %")
    figures["l1"] = bench_l1()
    l1 = figures["l1"]
    print(f"L1 scan uint8 x {L1_WIDTH}, N = 10,000 (ms per query): numpy "
          f"{l1['numpy_l1_single']:.2f}; "
          + "; ".join(f"{path}: single {l1[f'ours_l1_single_{path}']:.2f}, batch "
                      f"{l1[f'ours_l1_batch_{path}']:.2f}" for path in TIMED_PATHS))
    figures["targets"] = targets(figures)
    print(f"targets on this CPU ({cpu['model']}, auto; ratios from this run, worst size"
          f"{', quick: N = 100,000, D = 82,024 left out' if quick else ''}):")
    for name, (value, goal, met) in figures["targets"].items():
        print(f"  {name:<66} {value:8.2f}  (target {goal}) {'met' if met else 'MISSED'}")
    figures["seconds"] = time.perf_counter() - started
    print(f"bench_memory took {figures['seconds']:.0f} s")
    results["memory"] = figures


def ceiling_shares(sizes: dict) -> list[float]:
    """Every path's batched-scan share of the ceiling, over every size."""
    return [v for f in sizes.values() for k, v in f.items() if k.startswith("ceiling_share_scan_batch_")]


def targets(figures: dict, path: str = "auto") -> dict:
    """Each target as (measured, goal, met); worst case over the sizes where it applies."""
    sizes = figures["sizes"]

    def worst(key_fn, keys=sizes):
        return min(key_fn(sizes[k]) for k in keys)

    def ours(f, what):
        return f[f"ours_{what}_{path}"]

    single_vs_faiss = worst(lambda f: _ratio(min(f["faiss_range_single_default"],
                                                 f["faiss_knn_single_default"],
                                                 f["faiss_range_single_tuned"],
                                                 f["faiss_knn_single_tuned"]),
                                             ours(f, "scan_single")))
    batch_vs_faiss = worst(lambda f: _ratio(f["faiss_knn_batch_tuned"], ours(f, "read_batch")))
    ceiling_share = worst(lambda f: f[f"ceiling_share_scan_batch_{path}"])
    ceiling_top = max(ceiling_shares(sizes))  # every path's, not only auto's
    vpopcnt = "avx512vpopcntdq" in kernels.FEATURES
    rate_goal = 300 if vpopcnt else 100
    out = {
        "batched whole reads vs faiss knn, hamming_batch_size 32 (x faster)": (
            batch_vs_faiss, ">= 2.5", batch_vs_faiss >= 2.5),
        "single scans vs faiss's best single (x faster)": (single_vs_faiss, ">= 1.5",
                                                            single_vs_faiss >= 1.5),
        "batched scans, share of the xor + popcount ceiling": (ceiling_share, ">= 0.6",
                                                              ceiling_share >= 0.6),
        # Above 1 the ceiling would be no ceiling (a loop faster than the best one measured on
        # L1-resident data): said as missed, never as met.
        "highest share of the ceiling, any path's batched scans (above 1: no ceiling)": (
            ceiling_top, "<= 1.0", ceiling_top <= 1.0),
        "cold start with the caches warm, ms (median of 5)": (
            figures["cold_start_ms"], "< 1000", figures["cold_start_ms"] < 1000),
        "first-use measurement of the kernel paths, s": (
            figures["first_use_measurement_s"], "< 2", figures["first_use_measurement_s"] < 2),
    }
    key = "N100000_D41064"
    if key in sizes:
        rate = 1e3 / ours(sizes[key], "read_batch")
        out[f"{key} whole reads per second, batch of 64"] = (rate, f">= {rate_goal}",
                                                              rate >= rate_goal)
    return out
