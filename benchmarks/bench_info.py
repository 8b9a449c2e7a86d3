"""`sdmtool info` from the recording's index against a full pass (`--scan`), in the same run.

The same 26,600 small messages (20,000 JointState at 200 Hz and 6,600 Twist at 66 Hz, the shape of
the 3.7 MB bag of issue 12) as a ROS 1 bag (lz4 chunks), a rosbag2 folder (MCAP storage, zstd) and
a plain MCAP (mcap-ros2-support, zstd). Each is timed as the command runs (in process, output
included), one untimed warm-up each, then index and full pass alternately, REPEATS times; the
medians are compared. Target: the index at least 10x faster than the full pass.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
N_JOINT_STATES, N_TWISTS = 20_000, 6_600
REPEATS = 5
TARGET = 10.0
FORMATS = {"ROS 1 bag (lz4)": "bag-lz4", "rosbag2 folder (MCAP)": "rosbag2-mcap", "plain MCAP": "plain-mcap"}


def _streams() -> dict:
    sys.path.insert(0, str(ROOT / "tests"))
    import numpy as np
    from fixtures_recordings import T0, Msg

    names = [f"panda_joint{k}" for k in range(1, 8)]
    joints = [
        Msg("joints", T0 + k * 5_000_000, {"stamp_ns": T0 + k * 5_000_000, "name": names, "position": np.full(7, 1e-4 * k)})
        for k in range(N_JOINT_STATES)
    ]
    twists = [Msg("twist", T0 + k * 15_151_515, {"linear": (0.1, 0, 0), "angular": (0, 0, 0.01)}) for k in range(N_TWISTS)]
    return {"/joint_states": joints, "/cmd_vel": twists}


def _timed(args: list[str]) -> float:
    from click.testing import CliRunner

    from sdmtool.cli import main

    t0 = time.perf_counter()
    result = CliRunner().invoke(main, args)
    seconds = time.perf_counter() - t0
    assert result.exit_code == 0, result.output
    return seconds


def _compare(path: Path) -> dict:
    index_args, scan_args = ["info", str(path)], ["info", "--scan", str(path)]
    _timed(index_args), _timed(scan_args)  # warm-up: imports and the OS file cache
    index, scan = [], []
    for _ in range(REPEATS):
        index.append(_timed(index_args))
        scan.append(_timed(scan_args))
    index_s, scan_s = statistics.median(index), statistics.median(scan)
    size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size
    return {"index_s": index_s, "scan_s": scan_s, "ratio": scan_s / index_s, "bytes": size}


def _cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown CPU"
    return next((line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")), "unknown CPU")


def run(results: dict) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    from fixtures_recordings import write_recording

    streams = _streams()
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, fmt in FORMATS.items():
            path = write_recording(Path(tmp), fmt.replace("-", "_"), fmt, streams)
            figures[label] = _compare(path)
    messages = N_JOINT_STATES + N_TWISTS
    print(f"{'recording':<24} {'MB':>5} {'index s':>8} {'--scan s':>9} {'ratio':>7}")
    for label, f in figures.items():
        print(f"{label:<24} {f['bytes'] / 1e6:>5.2f} {f['index_s']:>8.3f} {f['scan_s']:>9.3f} {f['ratio']:>6.1f}x")
    worst = min(f["ratio"] for f in figures.values())
    print(f"{messages:,} messages each, median of {REPEATS}; worst ratio {worst:.1f}x (target >= {TARGET:g}x); CPU {_cpu()}")
    results["info"] = {"messages": messages, "repeats": REPEATS, "target_ratio": TARGET, "cpu": _cpu(), **figures}
