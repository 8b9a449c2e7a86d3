"""The sequence read's cost beside SeqSLAM's (issue 38): milliseconds per test frame.

A route of N learnt frames and N test frames (80 x 64 grey, a random walk of images so that
neighbouring views are alike; the test frames the same with noise), as a navigation replay
scores it:

- **the memory's scan**: every test frame's Hamming distance to every hard location (N locations
  of 40,960-bit addresses, one copy; `SDM.distances_many`), which the single-frame read needs
  anyway and the sequence read shares;
- **the sequence read's own step** on those distances: each frame's 3 nearest locations vote for
  their places, and the votes of the last k frames are summed along the velocities 0.8 to 1.2
  (`place_recognition._nearest_parts`, `_sequence_votes`, `_sequence_read`, as the replay runs
  them; k = 10 and 30);
- **SeqSLAM**: the patch-normalised SAD matrix (test frames x learnt frames), then its causal
  search over ds = 10 and 30 frames (`seqslam_ranked`);
- **the SAD baseline's matrix** on the grey uint8 frames themselves (`sad_matrix`), the other
  N x N cost a replay with baselines pays.

Each figure is the median of `ROUNDS` timings of the whole route, divided by its test frames; the
ratios compare like with like in one run. Both sequence methods are O(frames x places x velocities
x k) per route; SeqSLAM's difference matrix and the memory's scan are the costs they start from.
"""

from __future__ import annotations

import time

import numpy as np

SIZES = (500, 2_000)
QUICK_SIZES = (500,)
ROUNDS = 3
FRAME = (64, 80)


def _route(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.integers(-6, 7, (n, *FRAME)), axis=0, dtype=np.int64) + 128
    learnt = np.clip(walk, 0, 255).astype(np.uint8)
    test = np.clip(walk + rng.integers(-20, 21, walk.shape), 0, 255).astype(np.uint8)
    return learnt, test


def _median_seconds(fn, rounds: int = ROUNDS) -> float:
    times = []
    for _ in range(rounds):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return float(np.median(times))


def measure(n: int) -> dict:
    """Milliseconds per test frame of each step on a route of `n` learnt and `n` test frames."""
    from sdmtool.dataset.preprocess import patch_normalise
    from sdmtool.experiments.baselines import sad_matrix, seqslam_ranked
    from sdmtool.experiments.place_recognition import (
        TOP_N,
        _nearest_parts,
        _sequence_read,
        _sequence_votes,
    )
    from sdmtool.experiments.sequence_read import DEFAULT_VELOCITIES
    from sdmtool.memory import SDM

    learnt, test = _route(n)
    # Bit addresses of the frames' natural binary (80 x 64 x 8 = 40,960 bits), one location a learnt frame.
    bits = lambda frames: np.unpackbits(frames.reshape(len(frames), -1), axis=1)  # noqa: E731
    memory = SDM(storage="bits", item_width=bits(learnt[:1]).shape[1], radius=0.0, learn_radius=0.0,
                 copies=1, placement="reallocation", seed=1)
    memory.write_many(bits(learnt))
    cues = bits(test)
    distances = memory.distances_many(cues)
    places = np.arange(n, dtype=np.int64)  # location k holds learnt place k
    scan = _median_seconds(lambda: memory.distances_many(cues))
    patched = sad_matrix(patch_normalise(test), patch_normalise(learnt))
    figures = {"frames": n, "memory_scan_ms": 1e3 * scan / n,
               "patch_sad_matrix_ms": 1e3 * _median_seconds(
                   lambda: sad_matrix(patch_normalise(test), patch_normalise(learnt))) / n,
               "sad_matrix_ms": 1e3 * _median_seconds(lambda: sad_matrix(test, learnt)) / n}
    for k in (10, 30):
        figures[f"sequence_{k}_ms"] = 1e3 * _median_seconds(
            lambda k=k: _sequence_read(_sequence_votes([_nearest_parts(distances, places, 1, 0)], places, n, n), k, n,
                                       DEFAULT_VELOCITIES)) / n
        figures[f"seqslam_{k}_ms"] = 1e3 * _median_seconds(
            lambda k=k: seqslam_ranked(patched, min(TOP_N, n), ds=k)) / n
    return figures


def table(rows: list[dict]) -> str:
    head = ("| frames | memory scan | sequence read 10 (its own step) | sequence read 30 | patch-SAD matrix | "
            "SeqSLAM 10 (search) | SeqSLAM 30 | memory total 10 / SeqSLAM total 10 | SAD matrix (uint8) |")
    lines = [head, "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        ours = r["memory_scan_ms"] + r["sequence_10_ms"]
        theirs = r["patch_sad_matrix_ms"] + r["seqslam_10_ms"]
        lines.append(f"| {r['frames']:,} | {r['memory_scan_ms']:.3f} | {r['sequence_10_ms']:.3f} | "
                     f"{r['sequence_30_ms']:.3f} | {r['patch_sad_matrix_ms']:.3f} | {r['seqslam_10_ms']:.3f} | "
                     f"{r['seqslam_30_ms']:.3f} | {ours / theirs:.2f} | {r['sad_matrix_ms']:.3f} |")
    return "\n".join(lines)


def run(results: dict) -> None:
    sizes = QUICK_SIZES if results.get("options", {}).get("quick") else SIZES
    rows = [measure(n) for n in sizes]
    print("milliseconds per test frame (medians of 3 rounds of the whole route):")
    print(table(rows))
    results["sequence"] = rows
