"""How far the case this process runs has got, for the run's progress bar.

A case runs in a pool worker (or a cluster worker) that has no terminal of its own, so its long
steps (learning, reading a test run) say how far they are by writing a small JSON file that the
run's client reads when it redraws its bar (`sdmtool/runs/runner.py`): the stage, frames done and
in all, and the seconds since the stage began. Nothing is written unless the runner named a file
(`report_to`); at most one write each MIN_INTERVAL_S, and always the stage's last one.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

MIN_INTERVAL_S = 0.5
CHUNK_FRAMES = 1024  # frames learnt or read between two reports (a multiple of the scan batch, 64)

_sink: Path | Callable[[dict], None] | None = None
_last_write = 0.0


def report_to(target: str | Path | Callable[[dict], None] | None) -> None:
    """Send this process's progress to `target` from now on: a file (a pool or cluster worker's
    case), a function taking each record (a case run in the client itself), or None (nowhere)."""
    global _sink, _last_write
    _sink = target if target is None or callable(target) else Path(target)
    _last_write = 0.0


def chunks(stage: str, total: int, step: int | None = None) -> Iterator[slice]:
    """Slices of `total` frames, `step` (default CHUNK_FRAMES) at a time, each reported done when
    the next is asked for."""
    step = step or CHUNK_FRAMES
    started = time.monotonic()
    for start in range(0, total, step):
        yield slice(start, min(total, start + step))
        _report(stage, min(total, start + step), total, started, final=start + step >= total)


def _report(stage: str, done: int, total: int, started: float, *, final: bool) -> None:
    global _last_write
    if _sink is None:
        return
    now = time.monotonic()
    if not final and now - _last_write < MIN_INTERVAL_S:
        return
    _last_write = now
    record = {"stage": stage, "done": done, "total": total, "seconds": now - started}
    if callable(_sink):
        _sink(record)
        return
    text = json.dumps(record)
    tmp = _sink.with_name(_sink.name + f".{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, _sink)  # the reader sees a whole file or the previous one
    except OSError:
        pass  # progress is a courtesy: a full or vanished folder never fails the case


def read_progress(path: str | Path) -> dict | None:
    """The last progress written to `path`, or None (none yet, or unreadable)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def describe(progress: dict) -> str:
    """'read 3,072/10,000 frames, 52/s, 2:13 left' from a progress record."""
    done, total, seconds = int(progress["done"]), int(progress["total"]), float(progress["seconds"])
    rate = done / seconds if seconds > 0 else 0.0
    text = f"{progress['stage']} {done:,}/{total:,} frames"
    if rate > 0:
        left = (total - done) / rate
        text += f", {rate:,.0f}/s, {int(left // 60)}:{int(left % 60):02d} left"
    return text
