"""Speed of the SDM engine beside numpy and faiss, all on the same addresses in one run.

For N = 10,000 and 100,000 hard locations and D = 41,064 and 82,024 address bits (the paper's
navigation vectors), with the radius set for about 1 % activation:
- the naive numpy baseline ``np.bitwise_count(np.bitwise_xor(A, q)).sum(1)``, single and, for
  batches, the same expression over blocks of rows against the whole batch;
- faiss ``IndexBinaryFlat``: range search and knn (k = 2), default settings and with
  ``faiss.cvar.hamming_batch_size = 32``;
- ours, under both kernel paths (vector and scalar, see sdmtool.memory.kernels) in the same
  interleaved rounds: scan only, full read (scan + accumulate of activated rows + threshold,
  bits storage), counters write and read, and the arithmetic L1 scan on uint8 x 5,120 at
  N = 10,000;
- the machine's read bandwidth and the bound it implies (address bytes per query / bandwidth):
  a 1 GiB probe at the start, and per size the time all threads take just to read the same
  address bytes, timed in the same interleaved rounds (the "bound" column).
Single queries and batches of 64 (per-query time). It prints and records the CPU, the flags the
kernel choice depends on and the path chosen; the targets use the chosen path. Figures go under
results["memory"].
"""

from __future__ import annotations

import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
from llvmlite import binding as llvm
from numba import njit, prange

from sdmtool.memory import SDM, kernels

SIZES_N = (10_000, 100_000)
SIZES_D = (41_064, 82_024)
BATCH = 64
L1_WIDTH = 5_120
# Rows per block in the batched numpy baseline: (64, 16, D / 64) uint64 temporaries, about 5 MB.
NUMPY_BLOCK_ROWS = 16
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


def cpu_description() -> dict:
    """The CPU model, LLVM's name for it, the flags the kernel choice depends on, the path."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as info:
            model = next((line.split(":", 1)[1].strip() for line in info
                          if line.startswith(("model name", "Model name"))), model)
    except OSError:
        pass
    forced = os.environ.get(kernels.PATH_VARIABLE, "").strip().lower() in kernels.PATHS
    return {"model": model, "llvm_name": llvm.get_host_cpu_name(), "machine": kernels.MACHINE,
            "flags": [f for f in kernels.RELEVANT_FEATURES if f in kernels.FEATURES],
            "kernel_path": kernels.PATH,
            "kernel_path_reason": (f"forced by {kernels.PATH_VARIABLE}" if forced else
                                   "auto: " + ("a vector popcount" if kernels.has_vector_popcount(
                                       kernels.MACHINE, kernels.FEATURES)
                                       else "no vector popcount"))}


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
               "bandwidth_bound_from_probe": packed.nbytes / bandwidth * 1e3,
               "paths_agree": paths_agree(mem, batch)}
    flat = packed.reshape(-1)
    contenders = {
        # The bound: all threads just reading these same address bytes, in the same rounds.
        "bandwidth_bound_single": (lambda: _sum_words(flat, 1 << 16), 1, True),
        "numpy_single": (lambda: np.bitwise_count(np.bitwise_xor(packed, q_packed[0])).sum(1),
                         1, False),
    }
    for path in kernels.PATHS:
        contenders.update({
            f"ours_scan_single_{path}": (on_path(path, lambda: mem.distances(single)), 1, True),
            f"ours_scan_batch_{path}": (on_path(path, lambda: mem.distances_many(batch)), BATCH,
                                        True),
            f"ours_read_single_{path}": (on_path(path, lambda: mem.read(single)), 1, True),
            f"ours_read_batch_{path}": (on_path(path, lambda: mem.read_many(batch)), BATCH, True),
        })
    contenders.update(faiss_contenders(packed.view(np.uint8), q_packed.view(np.uint8),
                                       b_packed.view(np.uint8), radius))
    figures.update(interleaved_ms(contenders, rounds=5 if n < 100_000 else 3))
    figures["bandwidth_gb_s"] = packed.nbytes / figures["bandwidth_bound_single"] / 1e6
    # The batched numpy baseline takes seconds per batch: timed on its own, fewer times.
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
        for path in kernels.PATHS:
            contenders.update({
                f"ours_counters_write_single_{path}": (
                    on_path(path, lambda: counters.write(single)), 1, True),
                f"ours_counters_read_single_{path}": (
                    on_path(path, lambda: counters.read(single)), 1, True),
                f"ours_counter_sum_only_{path}": (on_path(path, lambda: kernels.sum_counter_rows(
                    counters._data, activated, total)), 1, True),
            })
        figures.update(interleaved_ms(contenders, rounds=3))
    kernels.select(CHOSEN_PATH)
    return figures


def paths_agree(mem: SDM, batch: np.ndarray) -> bool:
    """Both kernel paths give the same distances on the benchmark's own data."""
    results = []
    for path in kernels.PATHS:
        kernels.select(path)
        results.append((mem.distances_many(batch), mem.distances(batch[0])))
    kernels.select(CHOSEN_PATH)
    return all(np.array_equal(a, b) for a, b in zip(results[0], results[1], strict=True))


def bench_l1(n: int = 10_000, width: int = L1_WIDTH) -> dict:
    rng = np.random.default_rng(3)
    mem = SDM(storage="numbers", number_dtype="uint8", item_width=width, radius=width * 80,
              n_locations=n, seed=3)
    single = rng.integers(0, 256, width).astype(np.uint8)
    batch = rng.integers(0, 256, (BATCH, width)).astype(np.uint8)
    stored = mem.packed_addresses_
    contenders = {"numpy_l1_single": (lambda: np.abs(stored.astype(np.int16) - single).sum(1), 1,
                                      False)}
    for path in kernels.PATHS:
        contenders[f"ours_l1_single_{path}"] = (on_path(path, lambda: mem.distances(single)), 1,
                                                True)
        contenders[f"ours_l1_batch_{path}"] = (on_path(path, lambda: mem.distances_many(batch)),
                                               BATCH, True)
    figures = interleaved_ms(contenders, rounds=3)
    kernels.select(CHOSEN_PATH)
    return figures


def _ratio(a: float, b: float) -> float:
    return a / b if b else float("nan")


CHOSEN_PATH = kernels.PATH
GAINS = (("scan", "ours_scan_single"), ("scan b64", "ours_scan_batch"),
         ("read", "ours_read_single"), ("read b64", "ours_read_batch"),
         ("counter sum", "ours_counter_sum_only"), ("counters write", "ours_counters_write_single"))


def run(results: dict) -> None:
    started = time.perf_counter()
    cpu = cpu_description()
    print(f"CPU: {cpu['model']} (LLVM: {cpu['llvm_name']}, {cpu['machine']}, "
          f"{os.cpu_count()} CPUs); flags: {' '.join(cpu['flags']) or 'none of interest'}")
    print(f"kernel path: {cpu['kernel_path']} ({cpu['kernel_path_reason']}); both paths are "
          f"timed below, the targets use {cpu['kernel_path']}")
    bandwidth = measure_bandwidth()
    with tempfile.TemporaryDirectory() as empty_cache:
        compile_ms = cold_start_ms(empty_cache)
    figures: dict = {"cpu": cpu, "bandwidth_gb_s": bandwidth / 1e9,
                     "cold_start_ms": cold_start_ms(), "cold_start_compile_ms": compile_ms,
                     "sizes": {}}
    print(f"read bandwidth {bandwidth / 1e9:.1f} GB/s; cold start (import + first write and "
          f"read): {figures['cold_start_ms']:.0f} ms with numba's cache, {compile_ms:.0f} ms "
          f"compiling")
    header = (f"{'N':>7} {'D':>6} {'r':>6} {'act%':>5} | {'numpy':>7} {'np b':>7} "
              f"{'faiss rng':>9} {'faiss knn':>9} {'f rng b':>7} {'f rngb32':>8} "
              f"{'f knnb32':>8} | {'path':>6} {'scan':>6} {'scan b':>6} {'read':>6} "
              f"{'read b':>6} {'bound':>6} | {'cnt wr':>6} {'cnt rd':>6} {'cnt sum':>7} "
              f"{'np sum':>6}")
    print("times in ms per query (b = batch of 64, per query)")
    print(header)
    for n in SIZES_N:
        for width in SIZES_D:
            f = bench_size(n, width, bandwidth)
            figures["sizes"][f"N{n}_D{width}"] = f

            def cell(key, w=6, f=f):
                return f"{f[key]:>{w}.2f}" if key in f else f"{'-':>{w}}"

            for i, path in enumerate(kernels.PATHS):
                left = (f"{n:>7} {width:>6} {f['radius']:>6} {100 * f['activated_fraction']:>5.2f} | "
                        f"{cell('numpy_single', 7)} {cell('numpy_batch', 7)} "
                        f"{cell('faiss_range_single_default', 9)} "
                        f"{cell('faiss_knn_single_default', 9)} "
                        f"{cell('faiss_range_batch_default', 7)} "
                        f"{cell('faiss_range_batch_tuned', 8)} {cell('faiss_knn_batch_tuned', 8)}")
                if i:
                    left = " " * len(left)
                mark = "*" if path == CHOSEN_PATH else " "
                print(f"{left} | {mark + path:>6} {cell(f'ours_scan_single_{path}')} "
                      f"{cell(f'ours_scan_batch_{path}')} {cell(f'ours_read_single_{path}')} "
                      f"{cell(f'ours_read_batch_{path}')} "
                      f"{cell('bandwidth_bound_single') if not i else ' ' * 6} | "
                      f"{cell(f'ours_counters_write_single_{path}')} "
                      f"{cell(f'ours_counters_read_single_{path}')} "
                      f"{cell(f'ours_counter_sum_only_{path}', 7)} "
                      f"{cell('numpy_counter_sum') if not i else ' ' * 6}", flush=True)
    print("* = the path chosen for this CPU; bound = all threads only reading the same address "
          "bytes, in the same rounds: "
          + ", ".join(f"{k} {f['bandwidth_gb_s']:.1f} GB/s" for k, f in figures["sizes"].items()))
    print("both paths give the same distances: "
          + ("yes" if all(f["paths_agree"] for f in figures["sizes"].values()) else "NO"))
    figures["l1"] = bench_l1()
    l1 = figures["l1"]
    print(f"L1 scan uint8 x {L1_WIDTH}, N = 10,000 (ms per query): numpy "
          f"{l1['numpy_l1_single']:.2f}; "
          + "; ".join(f"{path}: single {l1[f'ours_l1_single_{path}']:.2f}, batch "
                      f"{l1[f'ours_l1_batch_{path}']:.2f}" for path in kernels.PATHS))
    figures["path_gains"] = path_gains(figures)
    print("vector path / scalar path, x faster in this run (worst and best size): "
          + "; ".join(f"{name} {lo:.2f}-{hi:.2f}" for name, (lo, hi)
                      in figures["path_gains"].items()))
    figures["targets"] = targets(figures["sizes"], CHOSEN_PATH)
    print(f"targets on this CPU ({cpu['model']}, {CHOSEN_PATH} path; ratios from this run):")
    for name, (value, goal, met) in figures["targets"].items():
        print(f"  {name:<62} {value:8.2f}  (target {goal}) {'met' if met else 'MISSED'}")
    figures["seconds"] = time.perf_counter() - started
    print(f"bench_memory took {figures['seconds']:.0f} s")
    results["memory"] = figures


def path_gains(figures: dict) -> dict:
    """Scalar time / vector time for each measure: (lowest, highest) over the sizes."""
    gains = {}
    for name, key in GAINS:
        ratios = [_ratio(f[f"{key}_scalar"], f[f"{key}_vector"])
                  for f in figures["sizes"].values() if f"{key}_vector" in f]
        if ratios:
            gains[name] = (min(ratios), max(ratios))
    l1 = figures["l1"]
    gains["L1 uint8 scan"] = tuple(
        sorted(_ratio(l1[f"ours_l1_{k}_scalar"], l1[f"ours_l1_{k}_vector"])
               for k in ("single", "batch")))
    return gains


def targets(sizes: dict, path: str) -> dict:
    """Each target as (measured, goal, met); worst case over the sizes where it applies."""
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
    vs_numpy_single = worst(lambda f: _ratio(f["numpy_single"], ours(f, "scan_single")))
    vs_numpy_batch = worst(lambda f: _ratio(f["numpy_batch"], ours(f, "scan_batch")))
    big = [k for k in sizes if k.startswith("N100000")]
    bound = max((_ratio(ours(sizes[k], "scan_single"), sizes[k]["bandwidth_bound_single"])
                 for k in big), default=float("nan"))
    out = {
        "single scan vs best faiss single (x faster, worst size)": (single_vs_faiss, ">= 1.5",
                                                                    single_vs_faiss >= 1.5),
        "batched read vs faiss knn, batch size 32 (x faster, worst size)": (
            batch_vs_faiss, ">= 2", batch_vs_faiss >= 2),
        "single scan vs numpy single (x faster, worst size)": (vs_numpy_single, ">= 20",
                                                               vs_numpy_single >= 20),
        "batched scan vs numpy batched (x faster, worst size)": (vs_numpy_batch, ">= 20",
                                                                 vs_numpy_batch >= 20),
        "N=100k single scan / bandwidth bound (worst D)": (bound, "<= 1.3", bound <= 1.3),
    }
    key = "N100000_D41064"
    if key in sizes:
        rate = 1e3 / ours(sizes[key], "read_batch")
        out[f"{key} whole reads per second, batch of 64"] = (rate, ">= 200", rate >= 200)
    return out
