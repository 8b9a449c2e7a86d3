"""Time per read of each activation design (the SDM family), kept out of reports/ because
timings differ run to run: `python -m benchmarks family`.

Counters memory, uniform locations, D = 41,064 address bits (the paper's navigation vector),
N = 10,000, 20 random items written; single reads and batches of 64 (per read), median of
rounds interleaved over the designs so they see the same machine load; once per kernel path
(auto, then every path forced): the masked scan of Jaeckel's designs has one path, their
activation and read-out go through the path's kernels as Kanerva's design does. Radii: Hamming 20,219
(about 0.1 % of the locations), Jaeckel's designs their own rule (radius 0; selected coordinates
k = 10, hyperplane k = 3 on cues with 10 % ones, so about 0.1 % fire for each); Karlsson's masks
k = 10 at radius 0 with 10,240 locations (10 whole masks: exactly 10 fire).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from benchmarks.bench_memory import cpu_description
from sdmtool.memory import SDM, kernels

WIDTH, LOCATIONS, ITEMS, BATCH, ROUNDS = 41_064, 10_000, 20, 64, 5
DESIGNS = (("hamming", None, 20_219), ("selected-coordinates", 10, 0), ("hyperplane", 3, 0), ("karlsson", 10, 0))


def _cues(rng: np.random.Generator, design: str, n: int) -> np.ndarray:
    if design == "hyperplane":  # Jaeckel's sparse addresses: 10 % ones
        return (rng.random((n, WIDTH)) < 0.1).astype(np.uint8)
    return rng.integers(0, 2, (n, WIDTH), dtype=np.uint8)


def _time_designs(memories: dict, cues: dict) -> dict:
    """Median ms per read of each design: single reads and per read of a batch of 64."""
    for design, _, _ in DESIGNS:
        memories[design].read_many(cues[design])  # compile this path's kernels
    single = {d: [] for d, _, _ in DESIGNS}
    batched = {d: [] for d, _, _ in DESIGNS}
    for _ in range(ROUNDS):
        for design, _, _ in DESIGNS:
            memory, batch = memories[design], cues[design]
            start = time.perf_counter()
            memory.read(batch[0])
            single[design].append((time.perf_counter() - start) * 1e3)
            start = time.perf_counter()
            memory.read_many(batch)
            batched[design].append((time.perf_counter() - start) * 1e3 / BATCH)
    return {d: {"single_ms": statistics.median(single[d]), "batch64_ms": statistics.median(batched[d])}
            for d, _, _ in DESIGNS}


def run(results: dict) -> None:
    cpu = cpu_description()
    print(f"CPU: {cpu['model']} ({cpu['machine']}, auto choice {cpu['kernel_choice']})")
    rng = np.random.default_rng(0)
    memories, cues = {}, {}
    for design, k, radius in DESIGNS:
        memory = SDM(storage="counters", item_width=WIDTH, radius=radius, learn_radius=None,
                     n_locations=10 * 2 ** k if design == "karlsson" else LOCATIONS,
                     placement="uniform", seed=1, activation=design,
                     activation_k=k)
        memory.write_many(_cues(rng, design, ITEMS))
        memories[design], cues[design] = memory, _cues(rng, design, BATCH)
    activated = {d: float(np.mean([r.n_activated for r in memories[d].read_many(cues[d])]))
                 for d, _, _ in DESIGNS}
    before, figures = kernels.PATH, {}
    try:
        for path in ("auto", *kernels.PATHS):
            kernels.select(path)
            figures[path] = _time_designs(memories, cues)
    finally:
        kernels.select(before)
    print(f"N = {LOCATIONS:,}, D = {WIDTH:,}, ms per read (median of {ROUNDS} rounds)")
    print(f"{'path':<8} {'design':<22} {'single':>8} {'batch 64':>9} {'activated':>10}")
    for path, per_design in figures.items():
        for design, f in per_design.items():
            f["mean_activated"] = activated[design]
            print(f"{path:<8} {design:<22} {f['single_ms']:>8.2f} {f['batch64_ms']:>9.3f} {activated[design]:>10.1f}")
    results["family"] = {"cpu": cpu, "locations": LOCATIONS, "width": WIDTH, "paths": figures}
