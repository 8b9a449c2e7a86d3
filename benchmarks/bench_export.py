"""Export time per case against the case's own run time, both measured in this run.

Two cases on in-benchmark datasets (tests/fixtures_datasets.py): navigation replay of a 55-view
route of 80 x 64 views (the paper's size) over two test runs, natural binary, one copy, dynamic
radius; manipulation closed loop on a 256-step trajectory (the paper's length) from a noisy run and
from the 256 frames of a start run. Per case, after one untimed warm-up (numba compiles, imports):
its run time (the `seconds` its result records, best of REPEATS) and its export to MCAP (best of
REPEATS), and their ratio. Figures go under results["export"].
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from sdmtool.export import export_results
from sdmtool.recipe.load import load_recipe
from sdmtool.results.files import load_results
from sdmtool.runs import runner

ROOT = Path(__file__).resolve().parent.parent
REPEATS = 3

RECIPE = """
name = "bench_export"
[memory]
seed = 1
[protocol]
queries = 30
seed = 1
[encoding]
name = "nbc"
[[variant]]
name = "navigation"
dataset = {{ path = "{nav}", learn = "learn", test = ["t1", "t2"] }}
layout = {{ preset = "navigation" }}
memory = {{ copies = 1, radius = "dynamic" }}
protocol = {{ name = "navigation-replay" }}
[[variant]]
name = "manipulation"
dataset = {{ path = "{arm}", learn = "learn", test = ["noisy"] }}
layout = {{ preset = "manipulation" }}
memory = {{ copies = 1, radius = 10 }}
protocol = {{ name = "manipulation-closed-loop", starts = ["start-near"] }}
"""


def _datasets(root: Path) -> tuple[Path, Path]:
    sys.path.insert(0, str(ROOT / "tests"))
    from fixtures_datasets import manipulation_dataset, navigation_dataset, saved

    return saved(navigation_dataset(frames=55, size=(64, 80)), root / "nav"), saved(manipulation_dataset(frames=256), root / "arm")


def run(results: dict) -> None:
    figures: dict = {"repeats": REPEATS}
    with tempfile.TemporaryDirectory(prefix="bench_export_") as tmp:
        root = Path(tmp)
        nav, arm = _datasets(root)
        recipe = root / "bench_export.toml"
        recipe.write_text(RECIPE.format(nav=nav, arm=arm))
        planned = runner.plan(load_recipe(recipe), root / "results")
        run_s = {p.case.name: float("inf") for p in planned}
        for _ in range(REPEATS + 1):  # the first is the warm-up
            runner.run_planned(planned, force=True, progress=False)
            for p in planned:
                (result,) = load_results([p.path])
                run_s[p.case.name] = min(run_s[p.case.name], result.metrics["seconds"])
        print(f"{'case':<14} {'run s':>8} {'export s':>9} {'export/run':>11} {'file MB':>8}")
        for p in planned:
            name = p.case.name
            out = root / "out" / f"{name}.mcap"
            best = float("inf")
            for k in range(REPEATS + 1):
                started = time.perf_counter()
                export_results([p.path], out, force=True)
                if k:
                    best = min(best, time.perf_counter() - started)
            size_mb = out.stat().st_size / 1e6
            figures[name] = {"run_s": round(run_s[name], 4), "export_s": round(best, 4),
                             "export_over_run_x": round(best / run_s[name], 3), "file_mb": round(size_mb, 3)}
            print(f"{name:<14} {run_s[name]:>8.3f} {best:>9.3f} {best / run_s[name]:>11.2f} {size_mb:>8.2f}")
    results["export"] = figures
