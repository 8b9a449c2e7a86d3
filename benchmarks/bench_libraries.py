"""Our SDM beside other SDM libraries at the paper's navigation size, in one run.

N = 10,000 hard locations, D = 41,064 address and data bits, radius for about 1 % activation,
20 items written, then reads: one cue at a time, and batches of 64 where a library takes a
batch. Every library runs Kanerva's counter model its own way (its own data types and
activation rule), so this compares the speed of a whole read, not identical numbers:
- ours: ``SDM(storage="counters")`` (int8 counters) and ``storage="bits"``, ``read_many``;
- numpy naive: packed addresses, ``np.bitwise_count`` distances (for a batch, blocks of
  rows against the whole batch), int8 counter sums;
- sdmlib (0/1 uint8 addresses, numpy), kanervasdm (C++, ``std::vector<int>`` rows), Brogliato's
  ``sdm`` (C, its thread scanner), torchhd ``SparseDistributed`` (float32 keys, a matmul per
  batch).
The libraries are the optional extra ``compare`` (``pip install -e '.[compare]'``, after torch's
CPU build for torchhd; Brogliato's ``sdm`` needs OpenCL and libbsd headers, see pyproject.toml);
one that is missing is skipped with a line saying how to install it.
Figures go under results["libraries"].
"""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from benchmarks.bench_memory import numpy_batch_distances, radius_for
from sdmtool.memory import SDM

N = 10_000
D = 41_064
BATCH = 64
WRITES = 20
ROUNDS = 3


def _best_ms(call, per: int, rounds: int = ROUNDS) -> float:
    call()  # JIT, caches, page faults
    best = math.inf
    for _ in range(rounds):
        start = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - start)
    return best * 1e3 / per


def _ours(storage: str, radius: int, items, cues) -> dict:
    mem = SDM(storage=storage, item_width=D, radius=radius, n_locations=N, seed=1)
    mem.write_many(items)
    return {"single": _best_ms(lambda: mem.read(cues[0]), 1),
            "batch": _best_ms(lambda: mem.read_many(cues), BATCH)}


def ours_counters(radius, items, cues):
    return _ours("counters", radius, items, cues)


def ours_bits(radius, items, cues):
    return _ours("bits", radius, items, cues)


def numpy_naive(radius, items, cues):
    rng = np.random.default_rng(1)
    addresses = rng.integers(0, 2**63, (N, (D + 63) // 64), dtype=np.uint64, endpoint=True)
    counters = np.zeros((N, D), np.int8)

    def pack_many(bits):  # 0/1 rows -> uint64 words, zero-padded
        packed = np.packbits(bits, axis=1, bitorder="little")
        words = np.zeros((bits.shape[0], addresses.shape[1] * 8), np.uint8)
        words[:, : packed.shape[1]] = packed
        return words.view(np.uint64)

    def pack(bits):
        return pack_many(bits[None])[0]

    def activated(bits):
        return np.flatnonzero(np.bitwise_count(addresses ^ pack(bits)).sum(1) <= radius)

    for item in items:
        rows = activated(item)
        counters[rows] += (item.astype(np.int8) * 2 - 1)

    def read_out(rows):
        return (counters[rows].sum(axis=0, dtype=np.int32) > 0).astype(np.uint8)

    def read_many(cues):
        distances = numpy_batch_distances(addresses, pack_many(cues))
        return [read_out(np.flatnonzero(d <= radius)) for d in distances]

    return {"single": _best_ms(lambda: read_out(activated(cues[0])), 1),
            "batch": _best_ms(lambda: read_many(cues), BATCH, rounds=1)}


def sdmlib(radius, items, cues):
    import sdmlib as lib

    mem = lib.Memory(N=D, M=N, U=D, d=radius + 1, seed=1)  # it activates d_i < d
    for item in items:
        mem.write(item, item.astype(np.int8))  # its -1 + 2 * w needs a signed w
    return {"single": _best_ms(lambda: mem.read(cues[0]), 1, rounds=2)}


def kanervasdm(radius, items, cues):
    import kanerva_sdm as lib

    mem = lib.KanervaSDM(address_dimension=D, memory_dimension=D, num_locations=N,
                         hamming_threshold=radius, random_seed=1)
    for item in items:
        as_list = item.tolist()
        mem.write(as_list, as_list)
    cue = cues[0].tolist()
    return {"single": _best_ms(lambda: mem.read(cue), 1, rounds=2)}


def brogliato_sdm(radius, items, cues):
    import sdm as lib

    def bitstring(bits):
        return lib.Bitstring.init_hex(D, np.packbits(bits).tobytes().hex().encode())

    space = lib.AddressSpace.init_random(D, N)
    counter = lib.Counter.init_zero(D, N)
    mem = lib.SDM(space, counter, radius, lib.SDM_SCANNER_THREAD, thread_count=2)
    for item in items:
        mem.write(bitstring(item), bitstring(item))
    cue = bitstring(cues[0])
    return {"single": _best_ms(lambda: mem.read(cue), 1, rounds=2)}


def torchhd(radius, items, cues):
    import torch
    import torchhd as lib
    from scipy.stats import binom

    mem = lib.memory.SparseDistributed(N, D, D, p=float(binom.cdf(radius, D, 0.5)))

    def bipolar(bits):
        return torch.from_numpy(1 - 2 * bits.astype(np.float32))

    with torch.no_grad():
        mem.write(bipolar(items), bipolar(items))
        single, batch = bipolar(cues[:1]), bipolar(cues)
        return {"single": _best_ms(lambda: mem.read(single), 1),
                "batch": _best_ms(lambda: mem.read(batch), BATCH)}


LIBRARIES = {"ours (counters)": ours_counters, "ours (bits)": ours_bits,
             "numpy naive": numpy_naive, "sdmlib": sdmlib, "kanervasdm": kanervasdm,
             "sdm (Brogliato)": brogliato_sdm, "torchhd": torchhd}
COMPARE = "pip install -e '.[compare]'"
INSTALL_HINTS = {"sdm (Brogliato)": "apt-get install ocl-icd-opencl-dev opencl-headers "
                                    "libbsd-dev; pip install sdm",
                 "torchhd": f"pip install torch==2.13.0 (a CPU build), then {COMPARE}"}


def run(results: dict) -> None:
    started = time.perf_counter()
    radius = radius_for(D)
    rng = np.random.default_rng(5)
    items = rng.integers(0, 2, (WRITES, D), dtype=np.uint8)
    cues = rng.integers(0, 2, (BATCH, D), dtype=np.uint8)
    figures: dict = {"N": N, "D": D, "radius": radius, "libraries": {}, "skipped": {}}
    print(f"whole reads, N = {N:,}, D = {D:,}, radius {radius} (about 1 % activation), "
          f"{WRITES} items written; ms per read (batch = per read in batches of {BATCH})")
    for name, bench in LIBRARIES.items():
        try:
            f = bench(radius, items, cues)
        except ImportError as exc:
            figures["skipped"][name] = str(exc)
            print(f"  {name:<16} skipped: not installed ({exc.name or exc}); "
                  f"{INSTALL_HINTS.get(name, COMPARE)}")
            continue
        gc.collect()  # some hold gigabytes (int or float rows): free them before the next
        figures["libraries"][name] = f
        best = min(f.values())
        print(f"  {name:<16} single {f['single']:9.2f}  batch "
              + (f"{f['batch']:9.2f}" if "batch" in f else f"{'-':>9}")
              + f"  -> {1e3 / best:8.1f} reads/s", flush=True)
    others = {k: min(f.values()) for k, f in figures["libraries"].items()
              if not k.startswith("ours")}
    ours = figures["libraries"]["ours (counters)"]["batch"]
    if others:
        fastest = min(others, key=others.get)
        ratio = others[fastest] / ours
        figures["batched_counters_vs_fastest_other"] = (fastest, ratio)
        print(f"ours (counters, batched) vs the fastest other ({fastest}): {ratio:.1f}x "
              f"(target >= 10) {'met' if ratio >= 10 else 'MISSED'}")
    figures["seconds"] = time.perf_counter() - started
    print(f"bench_libraries took {figures['seconds']:.0f} s")
    results["libraries"] = figures
