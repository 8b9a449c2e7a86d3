"""One memory larger than a worker: learnt and read on a two-worker local Dask cluster, beside one
process at the largest size that fits a worker, and a memory-mapped memory of the full size on
one process: `python -m benchmarks shards` (issue 23).

The memory: single bits (bitwise mode), D = 41,064 address bits (the paper's navigation vector,
the whole item addresses), Randomised Reallocation with learning radius 0 and one copy, so each
write is an append (no scan: see SDM._appends); N random items learnt, N locations (the cap,
reserved up front so no array is ever copied while growing). The read cues are stored items
with 200 bits flipped. 10,277 bytes a location (5,136
address, 5,133 data, 8 write count): 1,000,000 locations are 10.3 GB.

- cluster: `sdmtool.cluster.local_cluster(2, memory_limit=LIMIT)`, one single-thread worker
  process per core (NUMBA_NUM_THREADS=1 in each), the memory in 2 shards (one per worker, as
  Dask actors); LIMIT (7 GiB; Dask's nanny stops a worker at 0.95 of it) is below the memory's
  size, so it fits the cluster but no single worker.
- single: `SDM` in this process (numba's threads on every core) at the largest N whose
  locations and read buffers fit what one worker may use, rounded down to 10,000.
- memmap: `ShardedSDM(shards=1, folder=...)` in this process, its arrays memory-mapped files in
  a temporary folder, at the full N (the page cache holds what RAM allows: on this machine all
  of it, so its reads are warm).

Per memory: writes/s (the median over chunks of GEN items, and over the whole learning with the
last queued appends sent and, memory-mapped, the pages written to the files: "overall"; drawing
the random items is not timed), reads/s per block of 64 cues (median of READ_BLOCKS blocks; the cues are
stored items, the radius 2,000 activates each cue's own location), and locations scanned per
second (reads/s x N), which compares memories of different sizes. The cluster's and the memmap
memory's read-outs of the same cues are compared (they must be the same, bit for bit).

``--quick``: N = 100,000 (1.03 GB) with LIMIT 900 MiB. Figures go under results["shards"].
"""

from __future__ import annotations

import contextlib
import pickle
import statistics
import tempfile
import time
from collections.abc import Iterator

import numpy as np

from benchmarks.bench_memory import cpu_description
from sdmtool.memory import SDM
from sdmtool.memory.sdm import SCAN_BATCH
from sdmtool.memory.sharded import ShardedSDM
from sdmtool.runs import footprint

WIDTH = 41_064
FULL = (1_000_000, 7 * 2**30)  # locations, per-worker memory limit
QUICK = (100_000, 900 * 2**20)
GEN = 4096  # items generated (and timed) at a time
READ_BLOCKS = 7
ANATOMY_ROUNDS = 1
RADIUS = 2_000  # a cue's own location is near 411 + NOISE bits away (the spread); random ones near 20,532
NOISE = 200
SEED = 5


def parameters(n: int) -> dict:
    return dict(storage="bits", item_width=WIDTH, radius=RADIUS, learn_radius=0, copies=1,
                placement="reallocation", n_locations=n, seed=SEED)


def location_bytes() -> int:
    """A location's bytes in memory (footprint's accounting): address, data and write count."""
    return footprint._row_bytes("bits", WIDTH, WIDTH, 1)


def single_size(limit: int, n: int) -> int:
    """The largest N (a multiple of 10,000, at most `n`) whose locations and read buffers fit
    what one worker with this limit may use (0.95 of it), beside the process itself."""
    per = location_bytes() + 8 * 2 * SCAN_BATCH + footprint._ACTIVATION_BYTES
    fits = (int(0.95 * limit) - footprint.PROCESS_BYTES) // per
    return max(10_000, min(n, fits // 10_000 * 10_000))


def _packed_chunk(lo: int, seed: int = SEED) -> np.ndarray:
    """Items lo .. lo + GEN - 1, packed (drawn as bytes: the same items for every memory)."""
    rng = np.random.default_rng([seed, lo])
    return np.frombuffer(rng.bytes(GEN * ((WIDTH + 7) // 8)), dtype=np.uint8).reshape(GEN, -1)


def items(n: int) -> Iterator[np.ndarray]:
    """Random items 0 .. n - 1, GEN at a time, as 0/1 bytes."""
    for lo in range(0, n, GEN):
        yield np.unpackbits(_packed_chunk(lo)[: n - lo], axis=1, count=WIDTH, bitorder="little")


def read_cues(n: int) -> np.ndarray:
    """READ_BLOCKS x 64 stored items spread evenly over the learning, each with NOISE bits
    flipped (so its distance to its own location depends on where that location was put)."""
    picks = np.linspace(0, n - 1, READ_BLOCKS * SCAN_BATCH).astype(int)
    chunks = {lo: _packed_chunk(lo) for lo in sorted({int(p) - int(p) % GEN for p in picks})}
    rows = np.stack([chunks[p - p % GEN][p % GEN] for p in picks.tolist()])
    cues = np.unpackbits(rows, axis=1, count=WIDTH, bitorder="little")
    rng = np.random.default_rng([SEED, n])
    for cue in cues:
        cue[rng.choice(WIDTH, size=NOISE, replace=False)] ^= 1
    return cues


def machine() -> dict:
    """/proc/cpuinfo's family, model and name, the CPU count and the load when the run started
    (the machine may be shared: the load says how much other work it had)."""
    import os

    found: dict = {"cpus": os.cpu_count(), "load_1_5_15": list(os.getloadavg())}
    try:
        for line in open("/proc/cpuinfo"):
            key, _, value = line.partition(":")
            key = key.strip()
            if key in ("cpu family", "model", "model name") and key not in found:
                found[key] = value.strip()
    except OSError:
        pass
    return found


def learn(memory, n: int) -> dict:
    """Write items 0..n-1; the write rate per chunk (median) and over the whole learning."""
    rates, writing, started = [], 0.0, time.perf_counter()
    for chunk in items(n):
        t = time.perf_counter()
        memory.write_many(chunk)
        writing += time.perf_counter() - t
        rates.append(chunk.shape[0] / (time.perf_counter() - t))
    t = time.perf_counter()
    flush = getattr(memory, "flush", None)
    if flush is not None:
        flush()  # the last queued appends sent (and a memory-mapped memory's pages written)
    flushing = time.perf_counter() - t
    return {"writes_per_s_median": statistics.median(rates),
            "writes_per_s_overall": n / (writing + flushing), "flush_s": flushing,
            "learn_s": time.perf_counter() - started}


def read(memory, cues: np.ndarray, n: int) -> tuple[dict, list]:
    """Blocks of 64 reads: reads/s per block (median) and locations scanned per second."""
    memory.read_many(cues[:1])  # compile and warm
    rates, recalls = [], []
    for b in range(READ_BLOCKS):
        block = cues[b * SCAN_BATCH: (b + 1) * SCAN_BATCH]
        t = time.perf_counter()
        recalls.extend(memory.read_many(block))
        rates.append(block.shape[0] / (time.perf_counter() - t))
    median = statistics.median(rates)
    activated = float(np.mean([r.n_activated for r in recalls]))
    return {"reads_per_s_block": rates, "reads_per_s_median": median,
            "locations_scanned_per_s": median * n, "mean_activated": activated}, recalls


def anatomy(memory: ShardedSDM, block: np.ndarray) -> dict:
    """One block of reads taken apart: the bytes sent to each shard (the queries' stored
    addresses) and each shard's reply (pickled, as Dask sends it), the time until every shard
    answered and the client's reduce (median of ANATOMY_ROUNDS rounds)."""
    addresses = memory._memory._addresses_of(block)
    waits, reduces = [], []
    for _ in range(ANATOMY_ROUNDS):
        t = time.perf_counter()
        replies = memory._all("read", addresses, float(memory.radius), what="reading")
        waits.append(time.perf_counter() - t)
        t = time.perf_counter()
        memory._reduce(replies, addresses.shape[0])
        reduces.append(time.perf_counter() - t)
    return {"queries": int(addresses.shape[0]), "sent_to_each_shard_bytes": int(addresses.nbytes),
            "reply_bytes": [len(pickle.dumps(r, protocol=5)) for r in replies],
            "shards_answer_ms": 1e3 * statistics.median(waits),
            "client_reduce_ms": 1e3 * statistics.median(reduces)}


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.data, y.data) and np.array_equal(x.indices, y.indices)
        and x.closest_index == y.closest_index and x.closest_distance == y.closest_distance
        for x, y in zip(a, b, strict=True))


@contextlib.contextmanager
def _cluster(limit: int) -> Iterator:
    from distributed import Client

    from sdmtool.cluster import scheduler as cluster

    # Set in each worker process as it starts (before numba is imported there). Not pre-spawn:
    # the nanny would write that into this process's own environment for good, and numba here
    # then refuses every later compile ("Cannot set NUMBA_NUM_THREADS to a different value").
    one_thread = {"distributed.nanny.environ.NUMBA_NUM_THREADS": "1"}
    with cluster.local_cluster(2, memory_limit=limit, **one_thread) as lc, Client(lc) as client:  # actors find their client as the default
        client.wait_for_workers(2, timeout=60)
        yield client


def _keep(figures: dict, path) -> None:
    """The figures so far, written after each memory (a run stopped early keeps what it measured)."""
    if path is not None:
        import json
        from pathlib import Path

        tmp = Path(path).with_suffix(".tmp")
        tmp.write_text(json.dumps(figures, indent=2, default=float))
        tmp.replace(path)


def measure(n: int, limit: int, single_n: int | None = None, partial=None) -> dict:
    """The three memories (see the module docstring); `single_n`: the single process's N
    (default: the largest that fits a worker); `partial`: a file for the figures so far."""
    from sdmtool.cluster.scheduler import worker_memory

    single_n = single_size(limit, n) if single_n is None else single_n
    cues = read_cues(n)
    figures: dict = {"n": n, "width": WIDTH, "location_bytes": location_bytes(),
                     "memory_bytes": n * location_bytes(), "limit_bytes": limit, "single_n": single_n}

    with _cluster(limit) as client:
        workers = worker_memory(client)
        figures["worker_may_use_bytes"] = min(w.bytes for w in workers)
        memory = ShardedSDM(shards=2, client=client, **parameters(n))
        memory.reserve(n)
        f = learn(memory, n)
        shards = memory.shard_sizes_
        r, cluster_recalls = read(memory, cues, n)
        figures["cluster"] = {**f, **r, "shard_sizes": shards,
                              "worker_rss_bytes": sorted(client.run(_rss).values()),
                              "block": anatomy(memory, cues[:SCAN_BATCH])}
        memory.close()
        del memory
    _keep(figures, partial)

    single = SDM(**parameters(single_n))
    single.reserve(single_n)
    f = learn(single, single_n)
    r, _ = read(single, read_cues(single_n), single_n)
    figures["single"] = {**f, **r}
    del single
    _keep(figures, partial)

    with tempfile.TemporaryDirectory(prefix="sdmtool-bench-shards-") as folder:
        mapped = ShardedSDM(shards=1, folder=folder, **parameters(n))
        mapped.reserve(n)
        f = learn(mapped, n)
        r, mapped_recalls = read(mapped, cues, n)
        figures["memmap"] = {**f, **r}
        figures["cluster_equals_memmap"] = _same(cluster_recalls, mapped_recalls)
        mapped.close()
        del mapped
    c, s, m = figures["cluster"], figures["single"], figures["memmap"]
    figures["ratios"] = {
        "cluster_vs_single_reads_per_s": c["reads_per_s_median"] / s["reads_per_s_median"],
        "cluster_vs_single_locations_scanned_per_s": c["locations_scanned_per_s"] / s["locations_scanned_per_s"],
        "memmap_vs_cluster_reads_per_s": m["reads_per_s_median"] / c["reads_per_s_median"],
        "cluster_vs_single_writes_per_s": c["writes_per_s_median"] / s["writes_per_s_median"],
    }
    return figures


def _rss() -> int:
    import psutil

    return psutil.Process().memory_info().rss


def run(results: dict) -> None:
    quick = results.get("options", {}).get("quick", False)
    cpu = {**cpu_description(), "proc_cpuinfo": machine()}
    n, limit = QUICK if quick else FULL
    info = cpu["proc_cpuinfo"]
    print(f"CPU: {info.get('model name', cpu['model'])} (family {info.get('cpu family')}, model {info.get('model')}), "
          f"{info['cpus']} CPUs, load {', '.join(f'{x:.2f}' for x in info['load_1_5_15'])} (1, 5, 15 min) at the start")
    print(f"memory: N = {n:,} locations x D = {WIDTH:,} bits, {n * location_bytes() / 1e9:.2f} GB; "
          f"per-worker limit {footprint.format_bytes(limit)}{' (quick)' if quick else ''}")
    from pathlib import Path

    partial = Path(__file__).resolve().parent / "results" / "shards-partial.json"
    partial.parent.mkdir(exist_ok=True)
    figures = measure(n, limit, partial=partial)
    figures["cpu"] = cpu
    print(f"{'memory':<34} {'N':>10} {'writes/s':>10} {'(overall)':>10} {'reads/s':>9} {'loc. scanned/s':>15} {'activated':>10}")
    for key, label in (("cluster", "2 workers, 2 shards (actors)"), ("single", "1 process, largest that fits"),
                       ("memmap", "1 process, memory-mapped")):
        f = figures[key]
        size = figures["single_n"] if key == "single" else n
        print(f"{label:<34} {size:>10,} {f['writes_per_s_median']:>10,.0f} {f['writes_per_s_overall']:>10,.0f} {f['reads_per_s_median']:>9.2f} "
              f"{f['locations_scanned_per_s']:>15.3g} {f['mean_activated']:>10.1f}")
    print(f"workers' RSS after reading: {', '.join(footprint.format_bytes(b) for b in figures['cluster']['worker_rss_bytes'])} "
          f"(each may use {footprint.format_bytes(figures['worker_may_use_bytes'])}); "
          f"cluster and memory-mapped read-outs the same: {figures['cluster_equals_memmap']}")
    block = figures["cluster"]["block"]
    print(f"one block of {block['queries']} reads on the cluster: {block['sent_to_each_shard_bytes']:,} bytes to each shard, "
          f"replies {', '.join(f'{b:,}' for b in block['reply_bytes'])} bytes; every shard answered after "
          f"{block['shards_answer_ms']:.0f} ms, the client's reduce took {block['client_reduce_ms']:.1f} ms")
    print("ratios: " + ", ".join(f"{k} {v:.2f}" for k, v in figures["ratios"].items()))
    results["shards"] = figures
