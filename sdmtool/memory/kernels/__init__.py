"""Numba kernels: distance scans and row updates over the hard locations, in three paths.

Files: one per path (``scalar.py``, ``vector.py``, ``avx2.py``: each path's per-row code),
``drivers.py`` (the loops every path shares, made per path by kernel factories),
``common.py`` (kernels with one path: the float64 L1 scan, activation, thresholds),
``intrinsics.py`` (LLVM-level pieces), ``factory.py`` (numba's disk cache for the made kernels),
``choice.py`` (the one place that chooses: which path runs each kernel family).

Public names: the kernels (``hamming_scan``, ``hamming_scan_many``, ``bits_read_outs`` ...,
see :class:`Kernels`) are bound to the chosen path's at their first use: under
``SDMTOOL_KERNELS=auto`` (default) each family runs the path measured fastest on this CPU
(saved in the user's cache folder, see choice.py), ``scalar|vector|avx2`` forces one path for
every kernel. :func:`select` rebinds them (tests and the benchmark run every path in one
process). Every path gives the same numbers to the last bit.

Threads only for large work: a parallel region costs milliseconds when the other core is busy,
so every scan has a single-thread path chosen by :func:`use_threads`.
"""

from __future__ import annotations

import os
import platform
import sys
import threading

from sdmtool.memory.kernels import avx2, choice, scalar, vector
from sdmtool.memory.kernels.choice import (
    CACHE_VARIABLE,
    FAMILIES,
    PATH_VARIABLE,
    PATHS,
    RELEVANT_FEATURES,
    Decision,
    has_vector_popcount,
    target_features,
)
from sdmtool.memory.kernels.common import (
    activate_many,
    activate_many_parallel,
    l1_scan_float,
    l1_scan_float_parallel,
    threshold_sums,
)
from sdmtool.memory.kernels.drivers import Kernels
from sdmtool.memory.kernels.intrinsics import popcount64
from sdmtool.memory.kernels.tuning import (
    INT16_FLUSH_ROWS,
    L1_CHUNK,
    PREFETCH_WORDS,
    TILE_ROWS,
    VECTOR_TILE_ROWS,
)

__all__ = ["CACHE_VARIABLE", "FAMILIES", "INT16_FLUSH_ROWS", "KERNELS", "L1_CHUNK", "PATHS",
           "PATH_VARIABLE", "PREFETCH_WORDS", "RELEVANT_FEATURES", "TILE_ROWS",
           "VECTOR_TILE_ROWS", "Decision", "Kernels", "activate_many", "activate_many_parallel",
           "decision", "has_vector_popcount", "l1_scan_float", "l1_scan_float_parallel", "l1_scan_many",
           "popcount64", "select", "target_features", "threshold_sums", "use_threads"]

KERNELS: dict[str, Kernels] = {"scalar": scalar.KERNELS, "vector": vector.KERNELS,
                               "avx2": avx2.KERNELS}

# Work (uint64 words or bytes scanned) above which a scan runs on all threads.
PARALLEL_MIN_WORK = 1 << 21


def use_threads(work: int) -> bool:
    """True when a scan of ``work`` words is big enough to be worth a parallel region."""
    return work >= PARALLEL_MIN_WORK


def l1_scan_many(addresses, queries, out) -> None:  # noqa: ANN001 - numpy arrays of the kernels
    """out[j, i] = sum |addresses[i] - queries[j]| over uint8 rows: the batched L1 scan, on all
    threads when the batch is big enough (the memory's arithmetic scans and the SAD baseline)."""
    threads = use_threads(addresses.size * queries.shape[0] // 8)
    name = "l1_scan_many_uint8_parallel" if threads else "l1_scan_many_uint8"
    getattr(sys.modules[__name__], name)(addresses, queries, out)  # bound at first use (__getattr__)


MACHINE = platform.machine()
FEATURES = target_features()
# "auto" or the path SDMTOOL_KERNELS forces; a bad value fails here, at import.
PATH = choice.forced_path(os.environ.get(PATH_VARIABLE)) or "auto"
# family -> the path bound now (empty until the first use of a kernel).
CHOICE: dict[str, str] = {}
_DECISION: Decision | None = None
_LOCK = threading.Lock()


def decision() -> Decision:
    """How this process's auto choice was made (measured, read from the cache, or forced),
    deciding it now if no kernel was used yet."""
    global _DECISION
    with _LOCK:
        if _DECISION is None:
            _DECISION = choice.decide(KERNELS, os.environ.get(PATH_VARIABLE))
        return _DECISION


def select(path: str) -> None:
    """Bind the public kernel names: every family to one path, or ``"auto"`` to this
    process's decision (see :func:`decision`)."""
    global PATH
    if path == "auto":
        mapping = decision().choice
    elif path in KERNELS:
        mapping = dict.fromkeys(FAMILIES, path)
    else:
        raise ValueError(f"kernel path must be auto or one of {PATHS}, got {path!r}")
    for family, chosen in mapping.items():
        for name in FAMILIES[family]:
            globals()[name] = getattr(KERNELS[chosen], name)
    CHOICE.update(mapping)
    PATH = path


def __getattr__(name: str):
    # The first use of a kernel name binds them all (measuring or reading the cache once).
    if name in Kernels._fields:
        select(PATH)
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
