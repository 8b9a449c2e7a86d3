"""Research-size routes (issue 39): the whole job, recording to report, against the route's length.

For each route length N (500, 1,000 and 2,000 frames; with ``--full`` or SDMTOOL_BENCH_FULL=1
also 5,000 and 10,000, SDMTOOL_BENCH_FULL=5000 up to 5,000; ``--quick``: 500 and 1,000) four
stages run as `sdmtool` commands, each in its own process: simulate (a learning and a test
traversal of one route, same conditions, camera 80x64), ingest, run (three modes x copies 1 and 5,
predict closest, sequence [10], baselines sad and seqslam-10, truth from the poses) and report.
Per stage: wall seconds, CPU seconds (user + system, all threads and worker processes) and the
peak RSS of its largest process (os.wait4's rusage), then per stage the exponent b of a
least-squares fit of log(time) = a + b log(N).

Why the run's exponent should be about 2: every one of the N test frames is read against every
hard location (N learnt frames x copies), and the baselines compare every test frame with every
learnt one: N x N distances, whose cost dominates as N grows (learning, encoding and scoring grow
as N). Simulate and ingest render and decode each frame once: about 1. Below a few thousand
frames the run's fixed costs (process start, loading the compiled kernels, each case's set-up)
and its terms in N still weigh, and its fitted exponent comes out nearer 1: fit the larger sizes
(``--full``) for the N x N part. Figures go under results["scale"].
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES = (500, 1_000, 2_000)
FULL_SIZES = (500, 1_000, 2_000, 5_000, 10_000)
QUICK_SIZES = (500, 1_000)
CAMERA = (80, 64)
STAGES = ("simulate", "ingest", "run", "report")
FULL_ENV = "SDMTOOL_BENCH_FULL"

RECIPE = """
name = "{name}"
[dataset]
path = "{dataset}"
learn = "{name}_learn"
test = ["{name}_same"]
[layout]
preset = "navigation"
image_size = [{width}, {height}]
[sweep]
"encoding.name" = ["nbc", "sum-code", "arithmetic"]
"memory.copies" = [1, 5]
[memory]
seed = 1
[protocol]
name = "navigation-replay"
queries = 30
seed = 1
predict = "closest"
sequence = [10]
baselines = ["sad", "seqslam-10"]
[truth]
source = "poses"
metres = 0.1
degrees = 30
[report]
paper = false
"""


def sdmtool(*args: str) -> list[str]:
    """The command line of `sdmtool ARGS` with this interpreter (no PATH needed)."""
    return [sys.executable, "-c", "import sys; from sdmtool.cli import main; sys.exit(main())", *args]


def timed(cmd: list[str], log: Path) -> dict:
    """Run one stage; its wall and CPU seconds and the peak RSS (MiB) of its largest process."""
    started = time.perf_counter()
    with log.open("ab") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - started
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        tail = log.read_text(errors="replace").splitlines()[-5:]
        raise RuntimeError(f"{' '.join(cmd[3:])} exited {proc.returncode}: " + " | ".join(tail))
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
            "peak_rss_mib": usage.ru_maxrss / 1024}  # Linux: ru_maxrss in KiB


def one_route(root: Path, frames: int, camera: tuple[int, int] = CAMERA) -> dict:
    """Simulate, ingest, run and report one route of `frames` frames; the figures of each stage."""
    width, height = camera
    name = f"hall{frames}"
    rec, ds, res, rep = root / "recordings", root / "dataset", root / "results", root / "report"
    log = root / "log.txt"
    figures: dict = {"frames": frames}
    figures["simulate"] = timed(sdmtool("simulate", "navigation", "--frames", str(frames), "--conditions", "same",
                                        "--camera", f"{width}x{height}", "--out", str(rec)), log)
    figures["ingest"] = timed(sdmtool("ingest", str(rec / f"{name}_learn.mcap"), str(rec / f"{name}_same.mcap"),
                                      "--kind", "navigation", "--size", f"{width}x{height}", "--out", str(ds)), log)
    recipe = root / f"{name}.toml"
    recipe.write_text(RECIPE.format(name=name, dataset=ds, width=width, height=height))
    figures["run"] = timed(sdmtool("run", str(recipe), "--out", str(res), "-q"), log)
    figures["report"] = timed(sdmtool("report", str(res / name), "--out", str(rep)), log)
    cases = [json.loads(p.read_text()) for p in sorted((res / name).glob("*.json"))]
    figures["cases"] = len(cases)
    # The cases' own seconds (inside the protocol), beside the stage's wall time.
    figures["case_s"] = {c["case"]["name"]: c["metrics"].get("seconds") for c in cases}
    figures["test_frames"] = _test_frames(cases)
    return figures


def _test_frames(cases: list[dict]) -> int | None:
    for c in cases:
        runs = c.get("metrics", {}).get("runs") or []
        if runs:
            return int(sum(r["frames"] for r in runs))
    return None


def exponent(frames: list[int], seconds: list[float]) -> float | None:
    """b of the least-squares fit log(seconds) = a + b log(frames); None with fewer than 2 sizes."""
    if len(frames) < 2 or min(seconds) <= 0:
        return None
    return float(np.polyfit(np.log(frames), np.log(seconds), 1)[0])


def measure(sizes: tuple[int, ...], camera: tuple[int, int] = CAMERA, keep: Path | None = None) -> dict:
    """Every route of `sizes`, then the exponent per stage (wall and CPU seconds)."""
    routes = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        for frames in sizes:
            root = Path(tmp) / f"n{frames}"
            root.mkdir()
            started = time.perf_counter()
            route = one_route(root, frames, camera)
            route["total_wall_s"] = time.perf_counter() - started
            routes.append(route)
            print(f"  {frames} frames: " + ", ".join(f"{s} {route[s]['wall_s']:.1f} s" for s in STAGES), flush=True)
            if keep is not None:
                shutil.copytree(root, keep / root.name, dirs_exist_ok=True)
    n = [r["frames"] for r in routes]
    fits = {s: {"wall": exponent(n, [r[s]["wall_s"] for r in routes]),
                "cpu": exponent(n, [r[s]["cpu_s"] for r in routes])} for s in STAGES}
    fits["total"] = {"wall": exponent(n, [r["total_wall_s"] for r in routes]), "cpu": None}
    return {"camera": f"{camera[0]}x{camera[1]}", "cpus": os.cpu_count(), "routes": routes, "exponents": fits}


def table(figures: dict) -> str:
    """The printed table: one row per route and stage, then the fitted exponents."""
    lines = [f"{'frames':>7} {'stage':<9} {'wall s':>9} {'cpu s':>9} {'peak RSS MiB':>13}"]
    for r in figures["routes"]:
        for s in STAGES:
            f = r[s]
            lines.append(f"{r['frames']:>7} {s:<9} {f['wall_s']:>9.1f} {f['cpu_s']:>9.1f} {f['peak_rss_mib']:>13.0f}")
        lines.append(f"{r['frames']:>7} {'total':<9} {r['total_wall_s']:>9.1f}")
    lines.append("exponent of time against route length (least squares, log-log):")
    for s, fit in figures["exponents"].items():
        wall = "-" if fit["wall"] is None else f"{fit['wall']:.2f}"
        cpu = "-" if fit["cpu"] is None else f"{fit['cpu']:.2f}"
        lines.append(f"  {s:<9} wall {wall:>5}  cpu {cpu:>5}")
    return "\n".join(lines)


def chosen_sizes(full: bool, quick: bool, env: str) -> tuple[int, ...]:
    """The route lengths: --full or SDMTOOL_BENCH_FULL=1 every size, =N those up to N frames."""
    env = env.strip()
    if env.isdigit() and int(env) > 1:
        return tuple(n for n in FULL_SIZES if n <= int(env)) or SIZES[:1]
    if full or env not in ("", "0"):
        return FULL_SIZES
    return QUICK_SIZES if quick else SIZES


def run(results: dict) -> None:
    options = results.get("options", {})
    sizes = chosen_sizes(bool(options.get("full")), bool(options.get("quick")), os.environ.get(FULL_ENV, ""))
    print(f"routes of {', '.join(f'{n:,}' for n in sizes)} frames, camera {CAMERA[0]}x{CAMERA[1]}, "
          f"6 cases each (3 modes x copies 1, 5), {os.cpu_count()} CPUs", flush=True)
    figures = measure(sizes)
    figures["sizes"] = list(sizes)
    results["scale"] = figures
    print(table(figures))
    if not all(math.isfinite(r["total_wall_s"]) for r in figures["routes"]):
        raise RuntimeError("a route did not finish")
