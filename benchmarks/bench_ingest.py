"""Ingest speed: frames per second of a whole `ingest` against rosbags' own read + deserialise.

Same recording, same topics, same run: a navigation rosbag2+MCAP recording of 400 rgb8 320x256
frames with a Twist per frame (the simulator's shape). Target: ingest >= 0.8x the bare read.
Fair and stable on a shared machine: one untimed warm-up of each (imports, OS file cache), then
both timed alternately, REPEATS times, and the medians compared. The same frames as jpeg
CompressedImage messages are measured too, the way most cameras are logged (no target: decoding
the jpeg costs several times the read).
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
N_FRAMES = 400
REPEATS = 7
TARGET = 0.8


def _recording(folder: Path, kind: str) -> Path:
    """400 frames of 320x256 with a Twist each; raw rgb8 noise, or smooth jpeg-compressed scenes."""
    sys.path.insert(0, str(ROOT / "tests"))
    import cv2
    import numpy as np
    from fixtures_recordings import T0, Msg, compressed_fields, image_fields, write_recording

    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (256, 320, 3), dtype=np.uint8)
    smooth = cv2.GaussianBlur(base, (0, 0), 6)
    camera, motion = [], []
    for i in range(N_FRAMES):
        t = T0 + i * 100_000_000
        if kind == "raw":
            camera.append(Msg("image", t, image_fields(t, np.roll(base, i, axis=1), "rgb8")))
        else:
            camera.append(Msg("compressed", t, compressed_fields(t, np.ascontiguousarray(np.roll(smooth, i, axis=1)), "jpeg")))
        motion.append(Msg("twist", t + 1_000_000, {"linear": (0.2, 0, 0), "angular": (0, 0, 0.05 * (i % 3 - 1))}))
    return write_recording(folder, f"bench_{kind}", "rosbag2-mcap", {"/camera/image": camera, "/cmd_vel": motion})


def _bare_read(path: Path) -> int:
    from rosbags.highlevel import AnyReader

    frames = 0
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/camera/image", "/cmd_vel")]
        for conn, _t, raw in reader.messages(conns):
            reader.deserialize(raw, conn.msgtype)
            frames += conn.topic == "/camera/image"
    return frames


def _timed(fn) -> tuple[float, float]:
    """Wall and CPU seconds (all threads) of one call."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def _compare(folder: Path, kind: str) -> dict:
    """Medians of the bare read and of a whole ingest of one recording, timed alternately."""
    from sdmtool.dataset import ingest

    path = _recording(folder, kind)
    outs = iter(range(10**6))

    def one_ingest() -> None:
        assert ingest([path], kind="navigation", out=folder / f"{kind}{next(outs)}").n_frames == N_FRAMES

    def one_read() -> None:
        assert _bare_read(path) == N_FRAMES

    one_read()  # warm-up, untimed: the file is in the OS cache for both
    one_ingest()
    read, whole = [], []
    for _ in range(REPEATS):  # alternate, so machine noise hits both alike
        read.append(_timed(one_read))
        whole.append(_timed(one_ingest))
    read_s, read_cpu = (statistics.median(x) for x in zip(*read, strict=True))
    ingest_s, ingest_cpu = (statistics.median(x) for x in zip(*whole, strict=True))
    return {
        "read_deserialise_fps": N_FRAMES / read_s,
        "ingest_fps": N_FRAMES / ingest_s,
        "ratio": read_s / ingest_s,
        "read_s": read_s,
        "ingest_s": ingest_s,
        "read_cpu_s": read_cpu,
        "ingest_cpu_s": ingest_cpu,
        "bytes": sum(f.stat().st_size for f in path.rglob("*") if f.is_file()),
    }


def run(results: dict) -> None:
    from sdmtool.sources.read import source_sha256

    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        raw = _compare(Path(tmp), "raw")
        hash_s = statistics.median(_timed(lambda: source_sha256(Path(tmp) / "bench_raw"))[0] for _ in range(REPEATS))
        jpeg = _compare(Path(tmp), "jpeg")
    print(f"{'what':<46} {'frames/s':>10} {'median s':>10} {'CPU s':>8}")
    for label, r in (("rgb8", raw), ("jpeg", jpeg)):
        print(f"{label + ': rosbags read + deserialise':<46} {r['read_deserialise_fps']:>10.0f} {r['read_s']:>10.3f} {r['read_cpu_s']:>8.3f}")
        print(f"{label + ': sdmtool ingest (grey, 80x64, eq, save)':<46} {r['ingest_fps']:>10.0f} {r['ingest_s']:>10.3f} {r['ingest_cpu_s']:>8.3f}")
    print(f"sha256 of the rgb8 source alone ({raw['bytes'] / 1e6:.0f} MB): {hash_s:.3f} s (in ingest, a worker thread hashes beside the decoding)")
    print(f"ratio rgb8 {raw['ratio']:.2f}x (target >= {TARGET}x), jpeg {jpeg['ratio']:.2f}x; {N_FRAMES} frames of 320x256, median of {REPEATS}")
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.1f} at the start (ingest needs free cores for its threads)")
    results["ingest"] = {
        "frames": N_FRAMES,
        "frame": "rgb8 320x256",
        **raw,
        "source_sha256_s": hash_s,
        "repeats": REPEATS,
        "load_average": load,
        "target_ratio": TARGET,
        "jpeg": jpeg,
    }
