"""Baseline answers shared by the worker processes of one run.

A recipe's cases on one route all compare the same frames with the same baselines, and each
worker process keeps its answers in memory (place_recognition's cache); but every worker of a
pool computed them once for itself. On the simulated 10,000-view hall the SAD and SeqSLAM
answers take about a minute of both cores, so two workers spent a minute of the run's ten on the
same numbers. The runner names a folder of its own for the run (`share_in`); the first worker to
need an answer takes an exclusive flock on its key's lock file, computes it and writes it there
whole (atomic rename); a worker that asks meanwhile waits on the lock and reads the file. The
kernel drops a flock when its process dies, so a worker killed mid-way leaves no answer and no
lock behind: the next one computes it. Without a folder (a case run in the client, a cluster
worker on another host, where the folder does not exist) each process computes its own.
"""

from __future__ import annotations

import contextlib
import fcntl
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sdmtool.atomic import atomic_open

Answer = tuple[np.ndarray, np.ndarray]

_folder: Path | None = None


def share_in(folder: str | Path | None) -> None:
    """Share this process's baseline answers through `folder` from now on (None: keep them here)."""
    global _folder
    _folder = None if folder is None else Path(folder)


def _read(path: Path) -> Answer | None:
    try:
        with np.load(path) as z:
            return z["ranked"], z["best"]
    except (OSError, ValueError, KeyError):  # not there yet, or unreadable: compute it
        return None


def computed_once(key: str, compute: Callable[[], Answer]) -> Answer:
    """`compute()`, or the answer another process of this run already computed for `key` (a
    content hash: the same key, the same numbers)."""
    folder = _folder
    try:  # no folder here (a cluster worker on another host), or the run removed it: compute
        lock = (folder / f"{key}.lock").open("a") if folder is not None else None
    except OSError:
        lock = None
    if lock is None:
        return compute()
    file = folder / f"{key}.npz"
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or when the process dies
        if (found := _read(file)) is not None:
            return found
        ranked, best = compute()
        # A folder the run removed meanwhile gets nothing (atomic_open would make it again); a
        # full disk costs the others a recomputation only.
        if folder.is_dir():
            with contextlib.suppress(OSError), atomic_open(file) as f:
                np.savez(f, ranked=ranked, best=best)
        return ranked, best
