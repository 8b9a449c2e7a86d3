"""The one place that chooses which path runs each kernel family.

``SDMTOOL_KERNELS=auto`` (the default): the first use on a CPU times every candidate path of
each family on a small fixed workload and keeps the fastest; the choice is saved in the user's
cache folder (``$SDMTOOL_CACHE_DIR``, else ``$XDG_CACHE_HOME/sdmtool``, else
``~/.cache/sdmtool``), one file per CPU model, CPU features and library versions, and reused by
every later process. A cache file that cannot be read, is of another format or was made for
another CPU or versions is measured again. ``SDMTOOL_KERNELS=scalar|vector|avx2`` forces one
path for every kernel, without measuring.

Every path gives the same numbers to the last bit (integer sums, in any order), so a choice
changes only speed, never a result.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import llvmlite
import numba
import numpy as np
from llvmlite import binding as llvm
from numba.core import config as numba_config

from sdmtool.errors import UsageError

PATHS = ("scalar", "vector", "avx2")
PATH_VARIABLE = "SDMTOOL_KERNELS"
CACHE_VARIABLE = "SDMTOOL_CACHE_DIR"
CACHE_FORMAT = 2  # bump when the families, candidates or workloads change
# Each family: the kernel names one choice binds together.
FAMILIES: dict[str, tuple[str, ...]] = {
    "single scan": ("hamming_scan", "hamming_scan_parallel"),
    "batched scan": ("hamming_scan_many", "hamming_scan_many_parallel"),
    "read-out": ("sum_packed_bit_rows", "sum_counter_rows", "bits_read_outs",
                 "bits_read_outs_parallel", "counters_read_outs", "counters_read_outs_parallel"),
    "counter write": ("write_counters",),
    "L1 scan": ("l1_scan_uint8", "l1_scan_uint8_parallel", "l1_scan_many_uint8",
                "l1_scan_many_uint8_parallel"),
}
# CPU features the benchmark prints: the ones the paths' code depends on.
RELEVANT_FEATURES = ("popcnt", "avx2", "avx512f", "avx512bw", "avx512vl", "avx512vnni",
                     "avx512vpopcntdq", "avx512bitalg", "neon")
ROUNDS = 5  # timing rounds per family (the fastest round of each candidate counts)


def forced_path(setting: str | None) -> str | None:
    """The path a ``SDMTOOL_KERNELS`` value forces; None for auto (also None or "")."""
    value = (setting or "auto").strip().lower()
    if value == "auto":
        return None
    if value in PATHS:
        return value
    raise UsageError(f"environment variable {PATH_VARIABLE} must be auto, {', '.join(PATHS)}, "
                     f"got {setting!r}.")


def target_features() -> frozenset[str]:
    """The CPU features numba compiles for: the host's, or NUMBA_CPU_FEATURES where set."""
    flat = numba_config.CPU_FEATURES
    if flat is None:
        try:
            flat = llvm.get_host_cpu_features().flatten()
        except RuntimeError:  # LLVM cannot read this host's features
            flat = ""
    features = frozenset(f[1:] for f in flat.split(",") if f.startswith("+"))
    if not numba_config.ENABLE_AVX:  # NUMBA_ENABLE_AVX=0 strips them from numba's target too
        features = frozenset(f for f in features if not f.startswith("avx"))
    return features


def has_vector_popcount(machine: str, features: frozenset[str]) -> bool:
    """True where one instruction counts the bits of several 64-bit words at once."""
    if machine.lower() in ("x86_64", "amd64"):
        return "avx512vpopcntdq" in features
    if machine.lower() in ("aarch64", "arm64"):
        return "neon" in features
    return False


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo where there is one)."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith(("model name", "Model name")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def kernel_sources_digest(folder: Path | None = None) -> str:
    """The kernels' source files, by content: an edited kernel is measured again (a checkout
    with other file times is not; that is the package's version to a user)."""
    digest = hashlib.sha256()
    for path in sorted((folder or Path(__file__).parent).glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def cpu_key() -> dict:
    """What a measured choice holds for: this CPU, the kernels' source and the libraries that
    compiled it."""
    from sdmtool import __version__

    return {"format": CACHE_FORMAT, "cpu": cpu_model(), "llvm_cpu": llvm.get_host_cpu_name(),
            "machine": platform.machine(), "features": sorted(target_features()),
            "kernels": kernel_sources_digest(),
            "versions": {"sdmtool": __version__, "numba": numba.__version__,
                         "llvmlite": llvmlite.__version__, "numpy": np.__version__,
                         "python": platform.python_version()}}


def cache_folder() -> Path:
    """Where measured choices are kept (XDG cache convention, relocatable)."""
    if os.environ.get(CACHE_VARIABLE):
        return Path(os.environ[CACHE_VARIABLE])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "sdmtool"


def cache_file(key: dict, folder: Path | None = None) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return (folder or cache_folder()) / f"kernels-{digest}.json"


@dataclass
class Decision:
    """Which path runs each family, and why."""

    choice: dict[str, str]
    how: str  # "measured", "cache" or "forced by SDMTOOL_KERNELS"
    timings_ms: dict[str, dict[str, float]] = field(default_factory=dict)
    file: str | None = None
    seconds: float = 0.0

    def why(self, family: str) -> str:
        """One line: the path a family took and why."""
        path = self.choice[family]
        if self.how.startswith("forced"):
            return f"{family}: {path} ({self.how})"
        times = sorted(self.timings_ms.get(family, {}).items(), key=lambda kv: kv[1])
        measured = ", ".join(f"{p} {ms:.3f} ms" for p, ms in times) or "one candidate"
        source = "measured now" if self.how == "measured" else f"measured before, from {self.file}"
        return f"{family}: {path}, the fastest ({measured}; {source})"


def candidates(kernels: Mapping[str, tuple], family: str) -> list[str]:
    """The paths with code of their own for a family (a path that reuses another's is not
    timed twice)."""
    seen: dict[int, str] = {}
    for path in PATHS:
        first = getattr(kernels[path], FAMILIES[family][0])
        seen.setdefault(id(first), path)
    return list(seen.values())


def read_cache(path: Path, key: dict, kernels: Mapping[str, tuple]) -> Decision | None:
    """The decision saved at ``path``, or None when missing, corrupt, old or for another key."""
    try:
        saved = json.loads(path.read_text())
        if saved["key"] != key:
            return None
        choice = saved["choice"]
        if set(choice) != set(FAMILIES) or any(
                choice[f] not in candidates(kernels, f) for f in FAMILIES):
            return None
        timings = {f: {p: float(ms) for p, ms in t.items()} for f, t in saved["timings_ms"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return Decision(dict(choice), "cache", timings, str(path))


def write_cache(path: Path, key: dict, decision: Decision) -> bool:
    """Save a decision (temporary name, then rename); False where the folder is not writable."""
    record = {"key": key, "choice": decision.choice, "timings_ms": decision.timings_ms,
              "seconds": decision.seconds}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp",
                                         delete=False) as tmp:
            json.dump(record, tmp, indent=1, sort_keys=True)
        os.replace(tmp.name, path)
    except OSError:
        return False
    return True


def _workloads(kernels: Mapping[str, tuple]) -> dict[str, Callable[[str], Callable[[], None]]]:
    """Per family: path -> a call of that path's kernel on a small fixed workload (seeded;
    single-thread kernels; sizes of the navigation image, 41,064 bits = 642 words)."""
    rng = np.random.default_rng(0)
    words = 642
    # A single scan streams its rows from memory: 42 MB, more than the caches hold (filled by
    # a multiplicative hash: random enough for a popcount, and ten times faster to make).
    big = (np.arange(8192 * words, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15)).reshape(
        8192, words)
    tile = big[:256]
    queries = rng.integers(0, 2**63, (64, words), dtype=np.uint64)
    distances = np.empty((64, 8192), np.int64)
    packed = rng.integers(0, 256, (256, 8 * words), dtype=np.uint8)
    counters = rng.integers(-5, 6, (256, 8 * words * 8), dtype=np.int8)
    n_held = np.full(16, 40, np.int64)
    starts = np.arange(16, dtype=np.int64) * 40
    held = rng.integers(0, 256, 16 * 40).astype(np.int64)
    tie_bits = rng.integers(0, 2, 64 * words, dtype=np.uint8)
    bits_out = np.empty((16, 64 * words), np.uint8)
    counters_out = np.empty((4, 64 * words), np.uint8)
    write_rows = np.arange(64, dtype=np.int64)
    signs = (rng.integers(0, 2, 64 * words) * 2 - 1).astype(np.int8)
    pixels = rng.integers(0, 256, (2000, 5120), dtype=np.uint8)
    l1_out = np.empty(2000, np.int64)

    def read_out(k):
        k.bits_read_outs(packed, held, starts, n_held, tie_bits, bits_out, bits_out)
        k.counters_read_outs(counters, held, starts[:4], n_held[:4], tie_bits, counters_out,
                             counters_out)

    calls = {
        "single scan": lambda k: k.hamming_scan(big, queries[0], distances[0]),
        "batched scan": lambda k: k.hamming_scan_many(tile, queries, distances[:, :256]),
        "read-out": read_out,
        "counter write": lambda k: k.write_counters(counters, write_rows, signs, -127, 127),
        "L1 scan": lambda k: k.l1_scan_uint8(pixels, pixels[0], l1_out),
    }
    return {family: (lambda path, call=call: (lambda: call(kernels[path])))
            for family, call in calls.items()}


def measure(kernels: Mapping[str, tuple]) -> Decision:
    """Time each family's candidates in interleaved rounds; the fastest round counts."""
    started = time.perf_counter()
    timings: dict[str, dict[str, float]] = {}
    for family, make in _workloads(kernels).items():
        calls = {path: make(path) for path in candidates(kernels, family)}
        if len(calls) == 1:
            timings[family] = {}
            continue
        for call in calls.values():
            call()  # compile or load from numba's cache, warm the caches
        best = dict.fromkeys(calls, float("inf"))
        for _ in range(ROUNDS):
            for path, call in calls.items():
                t = time.perf_counter()
                call()
                best[path] = min(best[path], (time.perf_counter() - t) * 1e3)
        timings[family] = best
    choice = {f: (min(t, key=t.get) if t else candidates(kernels, f)[0])
              for f, t in timings.items()}
    return Decision(choice, "measured", timings, seconds=time.perf_counter() - started)


def decide(kernels: Mapping[str, tuple], setting: str | None) -> Decision:
    """The decision for this process: forced, read from the cache, or measured (and saved)."""
    forced = forced_path(setting)
    if forced is not None:
        return Decision(dict.fromkeys(FAMILIES, forced), f"forced by {PATH_VARIABLE}")
    key = cpu_key()
    path = cache_file(key)
    found = read_cache(path, key, kernels)
    if found is not None:
        return found
    decision = measure(kernels)
    if write_cache(path, key, decision):
        decision.file = str(path)
    return decision
