"""`make bench`: run every benchmarks/bench_*.py in one process and save the figures together.

Each module's `run(results)` prints its own table and stores its figures under its own key, so
ratios within one run compare like with like on the same (shared, noisy) machine.

Usage: ``python -m benchmarks [--quick] [--full] [name ...]`` (names: ``memory`` or
``bench_memory`` ...; none: all but those in ON_REQUEST, which run only when named: ``shards``
needs about 11 GB of RAM and 10 GB of disk for 20 minutes, ``scale`` runs whole jobs for several
minutes). ``--quick`` asks each module for a shorter run (fewer sizes or rounds, see each module),
``--full`` for its long one (``scale``: routes of 5,000 and 10,000 frames too); modules read them
from ``results["options"]``.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ON_REQUEST = {"bench_shards", "bench_scale"}  # run only when named
FLAGS = ("--quick", "--full")


def parse(argv: list[str]) -> tuple[bool, list[str]]:
    """(quick, the modules to run, in name order); ValueError names an unknown benchmark."""
    quick = "--quick" in argv
    asked = {a for a in argv if a not in FLAGS}
    names = sorted(p.stem for p in HERE.glob("bench_*.py"))
    unknown = sorted(a for a in asked if a not in names and f"bench_{a}" not in names)
    if unknown:
        raise ValueError(f"unknown benchmark {unknown[0]!r}; choose from "
                         f"{', '.join(n.removeprefix('bench_') for n in names)} (or --quick, --full)")
    if not asked:
        return quick, [n for n in names if n not in ON_REQUEST]
    return quick, [n for n in names if n in asked or n.removeprefix("bench_") in asked]


def main(argv: list[str]) -> int:
    try:
        quick, names = parse(argv)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    results: dict = {
        "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "options": {"quick": quick, "full": "--full" in argv},
    }
    for name in names:
        module = importlib.import_module(f"benchmarks.{name}")
        print(f"\n== {name} ==", flush=True)
        module.run(results)
    out = HERE / "results" / "latest.json"
    out.parent.mkdir(exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=2, default=float))
    tmp.replace(out)
    print(f"\nfigures written to {out.relative_to(HERE.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
