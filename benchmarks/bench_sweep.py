"""The same 24-case sweep on a local process pool and on Dask, with 1 and 2 workers.

The sweep: navigation replay on an in-benchmark route of 100 frames of 80 x 64 (as the paper's),
100 queries a case, over 3 encodings x 2 copies x 4 memory seeds = 24 CPU-bound cases of about half
a second each. Numba runs one thread per case (NUMBA_NUM_THREADS=1 in every worker process) so that
workers, not kernel threads, share the cores.

Per worker count, best of REPEATS with fresh workers every time: the process pool (spawned
workers, as `sdmtool run -j N`), Dask on a LocalCluster that is already up (what a `tcp://`
cluster costs: client, dataset check, scheduling, worker start-up on first use) and the cluster's
own start-up (what `--scheduler local:N` adds once). Dask's overhead is its sweep time over the
pool's at the same worker count. Figures go under results["sweep"].
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import multiprocessing
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sdmtool.cluster import scheduler as cluster
from sdmtool.dataset import Dataset, Sequence, save_dataset
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner

FRAMES = 100
IMAGE_HW = (64, 80)
WORKER_COUNTS = (1, 2)
REPEATS = 2

RECIPE = """
name = "sweep24"
[dataset]
path = "{nav}"
learn = "learn"
test = ["t1", "t2"]
[layout]
preset = "navigation"
image_size = [80, 64]
[memory]
radius = "dynamic"
[protocol]
name = "navigation-replay"
queries = 100
seed = 1
[sweep]
"encoding.name" = ["nbc", "gray", "sum-code"]
"memory.copies" = [1, 4]
"memory.seed" = [0, 1, 2, 3]
"""


def route_dataset(folder: Path, seed: int = 0) -> Path:
    """A route whose neighbouring views are alike (a random walk of images), replayed twice with noise."""
    rng = np.random.default_rng(seed)
    base = (np.cumsum(rng.integers(-20, 21, (FRAMES, *IMAGE_HW)), axis=0) + 128).clip(0, 255)
    times = (1_700_000_000_000_000_000 + np.arange(FRAMES, dtype=np.int64) * 200_000_000).astype(np.int64)

    def run(label: str, noise: int) -> Sequence:
        image = (base + rng.integers(-noise, noise + 1, base.shape)).clip(0, 255).astype(np.uint8)
        motion = np.full(FRAMES, ord("F"), dtype=np.uint8)
        return Sequence(label, {"image": image, "log_time_ns": times, "stamp_ns": times, "motion": motion})

    save_dataset(Dataset("navigation", [run("learn", 0), run("t1", 6), run("t2", 12)]), folder)
    return folder


@contextlib.contextmanager
def process_pool(jobs: int) -> Iterator[cf.Executor]:
    """A spawned process pool at every worker count (the runner runs one job inline; here 1 means one process)."""
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


def timed_sweep(recipe_path: Path, out: Path, jobs: int, factory: runner.ExecutorFactory) -> tuple[float, float, dict]:
    """Wall seconds of the sweep, the sum of its cases' own seconds, and its metrics (timings left out)."""
    planned = runner.plan(load_recipe(recipe_path), out)
    started = time.perf_counter()
    summary = runner.run_planned(planned, jobs=jobs, executor_factory=factory, progress=False)
    seconds = time.perf_counter() - started
    if not summary.ok or len(summary.ran) != len(planned):
        raise RuntimeError(f"sweep did not finish cleanly: {summary.failed}")
    metrics, busy = {}, 0.0
    for p in planned:
        m = json.loads(p.path.read_text())["metrics"]
        busy += m.pop("seconds")
        metrics[p.case.name] = m
    return seconds, busy, metrics


def one_config(recipe_path: Path, out: Path, n: int, kind: str) -> dict:
    """One sweep on fresh workers: a spawned pool, or a LocalCluster started for it."""
    if kind == "pool":
        wall, busy, metrics = timed_sweep(recipe_path, out, n, process_pool)
        return {"wall": wall, "busy": busy, "metrics": metrics, "start": 0.0}
    started = time.perf_counter()
    with cluster.local_cluster(n) as lc:  # what `--scheduler local:N` starts
        start = time.perf_counter() - started
        factory = cluster.dask_executor_factory(lc.scheduler_address, runner.plan(load_recipe(recipe_path), out))
        wall, busy, metrics = timed_sweep(recipe_path, out, n, factory)
    return {"wall": wall, "busy": busy, "metrics": metrics, "start": start}


def run(results: dict) -> None:
    saved_threads = os.environ.get("NUMBA_NUM_THREADS")
    os.environ["NUMBA_NUM_THREADS"] = "1"  # inherited by every spawned worker process
    figures: dict = {"cases": 24, "frames": FRAMES, "image": f"{IMAGE_HW[1]}x{IMAGE_HW[0]}",
                     "cpus": os.cpu_count(), "repeats": REPEATS}
    same = True
    try:
        with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
            root = Path(tmp)
            recipe_path = root / "sweep24.toml"
            recipe_path.write_text(RECIPE.format(nav=route_dataset(root / "nav")))
            best: dict[tuple[int, str], dict] = {}
            reference = None
            for n in WORKER_COUNTS:
                for r in range(REPEATS):  # pool and Dask alternate, so both see the same machine load
                    for kind in ("pool", "dask"):
                        got = one_config(recipe_path, root / f"{kind}{n}-{r}", n, kind)
                        reference = reference or got["metrics"]
                        same = same and got["metrics"] == reference
                        if (n, kind) not in best or got["wall"] < best[n, kind]["wall"]:
                            best[n, kind] = got
            for n in WORKER_COUNTS:
                pool, dask = best[n, "pool"], best[n, "dask"]
                figures[f"workers_{n}"] = {
                    "pool_s": round(pool["wall"], 2),
                    "dask_s": round(dask["wall"], 2),
                    "dask_overhead_x": round(dask["wall"] / pool["wall"], 3),
                    "dask_cluster_start_s": round(dask["start"], 2),
                    "pool_case_s_mean": round(pool["busy"] / figures["cases"], 3),
                    "dask_case_s_mean": round(dask["busy"] / figures["cases"], 3),
                    # Wall time a worker spent outside cases (start-up, transfers, scheduling): the
                    # framework's own cost, which other users' load on the cores inflates far less.
                    "pool_idle_s": round(pool["wall"] - pool["busy"] / n, 2),
                    "dask_idle_s": round(dask["wall"] - dask["busy"] / n, 2),
                }
    finally:
        if saved_threads is None:
            os.environ.pop("NUMBA_NUM_THREADS", None)
        else:
            os.environ["NUMBA_NUM_THREADS"] = saved_threads
    one, two = figures["workers_1"], figures["workers_2"]
    figures["speedup_pool"] = round(one["pool_s"] / two["pool_s"], 2)
    figures["speedup_dask"] = round(one["dask_s"] / two["dask_s"], 2)
    figures["same_numbers"] = same
    results["sweep"] = figures

    print(f"{figures['cases']} cases (navigation replay, {FRAMES} frames of {figures['image']}), "
          f"{figures['cpus']} CPUs, best of {REPEATS}, fresh workers each time")
    print(f"{'workers':>7} {'pool s':>8} {'dask s':>8} {'dask/pool':>10} {'cluster start s':>16} "
          f"{'case s pool/dask':>17} {'idle s pool/dask':>17}")
    for n in WORKER_COUNTS:
        f = figures[f"workers_{n}"]
        print(f"{n:>7} {f['pool_s']:>8.2f} {f['dask_s']:>8.2f} {f['dask_overhead_x']:>10.3f} {f['dask_cluster_start_s']:>16.2f} "
              f"{f['pool_case_s_mean']:>8.2f}/{f['dask_case_s_mean']:<8.2f} {f['pool_idle_s']:>8.2f}/{f['dask_idle_s']:<8.2f}")
    print(f"speed-up 1 -> 2 workers: pool {figures['speedup_pool']:.2f}x, dask {figures['speedup_dask']:.2f}x; "
          f"same numbers everywhere: {same}")
