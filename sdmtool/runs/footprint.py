"""How much memory a case needs at its peak, how much the machine (or a cluster worker) has, and
how many cases fit at once.

The estimate follows what the protocols allocate (docs/reliability.md lists every term): the hard
locations (addresses, contents, write counts; Randomised Reallocation grows its arrays by 1.5x and
copies them while growing, and navigation builds the next test run's memory while the previous
one is still held), the scan buffers (a batch of SCAN_BATCH distance rows, the distance-query
block and its copies), a navigation replay's frame distances (a chunk of test frames' rows at a
time) and its scoring's (test frames x learnt frames) matrices, the encoded runs, the dataset
itself and the process (Python, numpy,
numba's compiled kernels). With Randomised Reallocation the number of hard locations is bounded
by items learnt x copies (each datum gets `copies` locations of its own), capped by
`memory.n_locations` when set; the estimate uses that bound.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sdmtool.dataset import Dataset
from sdmtool.errors import DatasetError, RecipeError, UsageError
from sdmtool.experiments.progress import CHUNK_FRAMES  # frames a navigation replay reads at once
from sdmtool.recipe.model import Case

# RSS of a worker process after importing sdmtool and compiling the kernels of a small case:
# 195 MiB measured (numba 0.6x, numpy 2.x, x86-64); rounded up.
PROCESS_BYTES = 256 * 2**20
SCAN_BATCH = 64  # sdmtool.memory.sdm.SCAN_BATCH: distance rows scanned at once
# A worker holding a case and a shard of its memory, beyond the parts below: the actors' messages
# (requests and replies, serialized and not) and heap the worker's threads keep. Measured with
# recipes/examples/sharded-needed.toml at 80,000 locations on local:2:1GiB (parts: 765 MiB a worker):
# one case peaked at 728 MiB RSS on its worker, two cases one after the other at 965 MiB; rounded up.
SHARDED_WORKER_BYTES = 256 * 2**20
_GROWTH_PEAK = 2.5  # reallocation: capacity up to 1.5x the rows, plus the old arrays while copying
_GROWN = 1.5  # reallocation: a finished memory's capacity, at most 1.5x its rows
_ACTIVATION_BYTES = 40  # per location and access: the radius test, the activated indices, their order


@dataclass(frozen=True)
class Footprint:
    """The estimated peak memory of one case, in bytes, by part, and the recipe key that drives it."""

    case: str
    parts: dict[str, int]
    lower: str
    hard_locations: int = 0
    shards: int = 1  # memory.shards
    # Where the memory may be sharded (a Hamming memory of a replay protocol): (kept, spread), the
    # bytes that stay with the case in place of its hard locations and scan buffers (the client's
    # distance rows), and those shared out over the shards (the locations, each shard's scan of a
    # block); None: it cannot be sharded.
    split: tuple[int, int] | None = None

    @property
    def total(self) -> int:
        return sum(self.parts.values())

    def on_worker(self, shards: int, workers: int) -> int:
        """The most one of `workers` workers holds when the memory is split over `shards` shards
        (shard s on worker s % workers) and the case itself runs on the same worker."""
        if shards <= 1 or self.split is None:
            return self.total
        kept, spread = self.split
        rest = self.total - self.parts.get("hard locations", 0) - self.parts.get("scan buffers", 0)
        return rest + kept + math.ceil(spread * math.ceil(shards / workers) / shards) + SHARDED_WORKER_BYTES

    def describe(self) -> str:
        big = sorted(((v, k) for k, v in self.parts.items() if v), reverse=True)[:3]
        return f"about {format_bytes(self.total)} ({', '.join(f'{k} {format_bytes(v)}' for v, k in big)})"


@dataclass(frozen=True)
class Available:
    """Memory that a new process may use: bytes, and where the figure comes from."""

    bytes: int
    source: str

    def __str__(self) -> str:
        return f"{format_bytes(self.bytes)} ({self.source})"


@dataclass
class _Parts:
    parts: dict[str, float] = field(default_factory=dict)

    def add(self, name: str, nbytes: float) -> None:
        self.parts[name] = self.parts.get(name, 0.0) + max(0.0, float(nbytes))

    def rounded(self) -> dict[str, int]:
        return {k: int(math.ceil(v)) for k, v in self.parts.items()}


def format_bytes(n: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            value = n / scale
            return f"{value:.{2 if value < 10 else 1 if value < 100 else 0}f} {unit}"
    return f"{int(n)} B"


# ------------------------------------------------------------------------------- estimates


def estimate(case: Case, dataset: Dataset | None) -> Footprint:
    """The case's estimated peak memory (see the module docstring)."""
    if case.protocol.name == "theory-activation":
        return _theory(case)
    if dataset is None:
        raise ValueError(f"case {case.name}: protocol {case.protocol.name} needs its dataset for an estimate")
    return _replay(case, dataset)


def _row_bytes(storage: str, address_width: int, item_width: int, number_itemsize: int) -> int:
    """Bytes per hard location: address row, contents row and write count, as the SDM stores them."""
    if storage == "numbers":
        return address_width * number_itemsize + item_width * number_itemsize + 8
    contents = (item_width + 7) // 8 if storage == "bits" else item_width  # bits packed, int8 counters
    return (address_width + 63) // 64 * 8 + contents + 8


def _replay(case: Case, dataset: Dataset) -> Footprint:
    """Navigation replay and manipulation closed loop: one learning run, test (and start) runs."""
    from sdmtool.dataset.runs import run_index
    from sdmtool.experiments.setup import pick_runs
    from sdmtool.recipe.case_layout import build_codec

    codec = build_codec(case)
    m, proto = case.memory, case.protocol
    try:
        learn, tests = pick_runs(dataset, case)
    except DatasetError:  # no test run: the case fails when it runs; its learning run still counts
        learn, tests = run_index(dataset, case.dataset.learn, "dataset.learn"), []
    extra = [run_index(dataset, r, "protocol.starts") for r in proto.starts]
    extra += [run_index(dataset, r, "protocol.unknown") for r in proto.unknown]
    frames = [len(s.fields["log_time_ns"]) for s in dataset.sequences]
    items = frames[learn]
    itemsize = np.dtype(codec.number_dtype).itemsize if codec.number_dtype is not None else 1
    width, address_width = int(codec.width), len(codec.address_selection)
    row = _row_bytes(case.storage, address_width, width, itemsize)

    if m.placement == "uniform":
        n = int(m.n_locations or 0)
        peak, held, lower = n, n, f"memory.n_locations (now {n})"
    else:
        n = items * m.copies if m.n_locations is None else min(items * m.copies, m.n_locations)
        peak, held = _GROWTH_PEAK * n, _GROWN * n
        lower = f"memory.copies (now {m.copies}) or cap memory.n_locations"
    # Navigation builds the next test run's memory while the previous one is still referenced.
    alive_before = held if case.protocol.name == "navigation-replay" and len(tests) > 1 else 0

    parts = _Parts()
    parts.add("hard locations", row * (peak + alive_before))
    queries = min(proto.queries, sum(frames[t] for t in tests))
    # Distance rows held at once: a batch and the next one (reads; uniform writes), the distance
    # queries with their float64 and partitioned copies, the calibration frames; 8 bytes each.
    rows_at_once = max(2 * SCAN_BATCH, 3 * queries, 2 * m.calibration_frames)
    parts.add("scan buffers", n * (8 * rows_at_once + _ACTIVATION_BYTES))
    # Navigation reads a chunk of frames at a time: each chunk's distances to every location
    # (8 bytes each) and the float64 copies its reads and distance statistics take of its rows
    # (counted as one more chunk). With a [truth], the scoring's (test frames x
    # learnt frames) float64 matrices: the baselines' difference matrix and the sequence read's
    # votes, one at a time, each with a copy while it is ranked.
    matrix = 0
    if case.protocol.name == "navigation-replay" and tests:
        longest = max(frames[t] for t in tests)
        matrix = 2 * 8 * n * min(CHUNK_FRAMES, longest)
        parts.add("frame distances", matrix)
        if case.truth is not None and (proto.baselines or proto.sequence):
            parts.add("scoring", 2 * 8 * longest * items)
    if case.storage == "numbers":
        # A numbers write blends every row it writes in float64 (old rows, difference, scaled, sum):
        # with learning radius 0 those are the datum's `copies` locations; a learning radius above 0
        # (or the reading radius, dynamic over uniform locations) may take in every row.
        written = min(m.copies, n) if m.learn_radius == 0 else n
        parts.add("scan buffers", 4 * written * width * 8)
    # Encoded runs (vectors of `width` elements) with the encoder's temporaries and the recalls.
    encoded = items + sum(frames[t] for t in {*tests, *extra})
    parts.add("encoded runs", 4 * encoded * width * itemsize)
    parts.add("dataset", sum(a.nbytes for s in dataset.sequences for a in s.fields.values()))
    parts.add("process", PROCESS_BYTES)
    split = None
    if m.activation == "hamming":
        # Sharded: the client keeps the distance queries' and calibration rows, the placement's
        # owner table and (numbers) the written rows; the shards hold the locations and scan
        # their share of each block (a batch and the next one).
        kept = n * (8 * max(3 * queries, 2 * m.calibration_frames) + 4 + _ACTIVATION_BYTES) + matrix
        kept += parts.parts.get("scan buffers", 0.0) - n * (8 * rows_at_once + _ACTIVATION_BYTES)
        spread = row * (peak + alive_before) + n * (8 * 2 * SCAN_BATCH + _ACTIVATION_BYTES)
        split = (int(math.ceil(kept)), int(math.ceil(spread)))
    return _dominant(case, parts, lower, n, m.shards, split)


def _theory(case: Case) -> Footprint:
    """Theory check: per address width D, N uniform bit locations scanned by `queries` cues."""
    p = case.protocol
    n, q = p.n_locations, p.queries
    hard = [_row_bytes("bits", d, d, 1) * n for d in p.dimensions]
    # the distance blocks and their concatenation (int64), the comparison with a radius, the cues
    scan = [2 * 8 * q * n + q * n + q * d for d in p.dimensions]
    # The previous width's memory and distances are still held while the next ones are made.
    two = sorted(range(len(hard)), key=lambda i: hard[i] + scan[i], reverse=True)[:2]
    parts = _Parts()
    parts.add("hard locations", sum(hard[i] for i in two))
    parts.add("scan buffers", sum(scan[i] for i in two))
    parts.add("process", PROCESS_BYTES)
    return _dominant(case, parts, f"protocol.n_locations (now {n}) or protocol.dimensions", n)


def _dominant(case: Case, parts: _Parts, memory_key: str, n: int, shards: int = 1,
              split: tuple[int, int] | None = None) -> Footprint:
    """Name the recipe key to lower: the memory's size when locations and scans dominate, else the data."""
    rounded = parts.rounded()
    memory = rounded.get("hard locations", 0) + rounded.get("scan buffers", 0)
    data = rounded.get("encoded runs", 0) + rounded.get("dataset", 0)
    if memory >= data:
        lower = memory_key
    else:
        lower = "the dataset's runs (fewer or shorter ones)" + (", or layout.image_size" if case.layout and case.layout.preset == "navigation" else "")
    return Footprint(case.name, rounded, lower, int(n), shards, split)


# ------------------------------------------------------------------------------- available


def available_memory() -> Available | None:
    """What a new process may use: MemAvailable, or less where a cgroup limit leaves less.

    None where neither can be read (not Linux): then nothing is checked.
    """
    found = []
    mem = _meminfo_available()
    if mem is not None:
        found.append(Available(mem, "MemAvailable"))
    cg = _cgroup_available()
    if cg is not None:
        found.append(Available(cg, "cgroup memory limit"))
    if not found:
        try:
            return Available(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "free physical memory")
        except (ValueError, OSError, AttributeError):
            return None
    return min(found, key=lambda a: a.bytes)


def _meminfo_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


_NO_LIMIT = 2**60  # cgroup v1 writes a huge number for "no limit"


def _cgroup_available(root: Path = Path("/sys/fs/cgroup"), proc: Path = Path("/proc/self/cgroup")) -> int | None:
    """The least room left under any memory limit of this process's cgroups (v1 or v2), their
    reclaimable page cache counted as free; None without a limit."""
    try:
        lines = proc.read_text().splitlines()
    except OSError:
        return None
    best = None
    for line in lines:
        hierarchy, _, rest = line.partition(":")
        controllers, _, path = rest.partition(":")
        if hierarchy == "0" and controllers == "":
            base = root if (root / "cgroup.controllers").exists() else root / "unified"
            names = ("memory.max", "memory.current", "inactive_file")
        elif "memory" in controllers.split(","):
            base = root / "memory"
            names = ("memory.limit_in_bytes", "memory.usage_in_bytes", "total_inactive_file")
        else:
            continue
        for folder in _cgroup_folders(base, path):
            room = _room(folder, *names)
            if room is not None and (best is None or room < best):
                best = room
    return best


def _cgroup_folders(base: Path, path: str) -> list[Path]:
    """The process's cgroup folder and its ancestors (limits of a parent apply too). Inside a
    container the process's path may not exist under the mount; its root is then the cgroup."""
    here = base / path.lstrip("/")
    if not here.is_dir():
        return [base] if base.is_dir() else []
    folders = [here]
    while here != base and base in here.parents:
        here = here.parent
        folders.append(here)
    return folders


def _room(folder: Path, limit_name: str, usage_name: str, inactive_name: str) -> int | None:
    try:
        text = (folder / limit_name).read_text().strip()
        if text == "max" or int(text) >= _NO_LIMIT:
            return None
        limit = int(text)
        usage = int((folder / usage_name).read_text().strip())
    except (OSError, ValueError):
        return None
    inactive = 0
    try:
        for line in (folder / "memory.stat").read_text().splitlines():
            key, _, value = line.partition(" ")
            if key == inactive_name:
                inactive = int(value)
    except (OSError, ValueError):
        pass
    return max(0, limit - max(0, usage - inactive))


# ------------------------------------------------------------------------------------ fitting


def _largest_together(footprints: list[Footprint], count: int) -> int:
    return sum(sorted((f.total for f in footprints), reverse=True)[:count])


def too_big(footprints: list[Footprint], room: int, where: str, fix: str = "") -> RecipeError | None:
    """A RecipeError naming every case that cannot run even alone within `room` bytes, else None."""
    over = [f for f in footprints if f.total > room]
    if not over:
        return None
    lines = [f"case {f.case} needs {f.describe()} but {where}; lower {f.lower}{fix}" for f in over]
    if len(lines) == 1:
        return RecipeError(lines[0])
    return RecipeError(f"{len(lines)} cases do not fit in memory\n  " + "\n  ".join(lines))


def fitting_jobs(footprints: list[Footprint], available: Available | None, cpus: int, jobs: int | None = None) -> int:
    """How many cases to run at once: `jobs` if the largest that many fit together, else an error;
    with no `jobs`, as many as fit (at most `cpus` and the number of cases, at least 1).

    A case too big to run even alone is a RecipeError naming it, its footprint, what is available
    and what to lower; `jobs` too high is a UsageError saying how many fit.
    """
    n = len(footprints)
    if available is None or n == 0:
        return max(1, min(jobs or cpus, max(n, 1)))
    if (err := too_big(footprints, available.bytes, f"{available} is available")) is not None:
        raise err
    fit = max(k for k in range(1, n + 1) if _largest_together(footprints, k) <= available.bytes)
    if jobs is None:
        return max(1, min(fit, cpus, n))
    if jobs > fit:
        need = _largest_together(footprints, min(jobs, n))
        raise UsageError(
            f"--jobs {jobs}: the {min(jobs, n)} largest cases at once need about {format_bytes(need)} "
            f"but {available} is available; lower --jobs to {fit} (or leave it out: it defaults to what fits)"
        )
    return jobs


@dataclass(frozen=True)
class WorkerMemory:
    """A cluster worker: its name, how many cases it runs at once, and the bytes it may use."""

    name: str
    threads: int
    bytes: int
    source: str


def check_workers(footprints: list[Footprint], workers: list[WorkerMemory]) -> dict[str, int]:
    """Every worker must hold its share of the largest case, and of as many of the largest as it
    runs at once. Returns the shards each case runs with where that differs from its
    `memory.shards`: a case left at 1 that fits the cluster but no single worker gets the fewest
    shards that fit (at most one per worker).

    A case that fits nowhere is a RecipeError naming the recipe key to change: `memory.shards` when
    more shards would fit, else what to lower (or workers with more memory)."""
    if not workers or not footprints:
        return {}
    least = min(workers, key=lambda w: w.bytes)
    count = len(workers)
    where = f"worker {least.name} may use {format_bytes(least.bytes)} ({least.source})"
    fix = ", or start workers with more memory (dask worker --memory-limit)"
    chosen: dict[str, int] = {}
    problems = []
    for f in footprints:
        if f.on_worker(f.shards, count) <= least.bytes:
            continue
        fits = [s for s in range(max(2, f.shards + 1), count + 1) if f.on_worker(s, count) <= least.bytes]
        if fits and f.shards == 1:
            chosen[f.case] = fits[0]
        elif fits:
            problems.append(f"case {f.case} split over memory.shards = {f.shards} needs about {format_bytes(f.on_worker(f.shards, count))} "
                            f"on one worker but {where}; raise memory.shards to {fits[0]}")
        elif f.split is None or count == 1:
            problems.append(f"case {f.case} needs {f.describe()} but {where}; lower {f.lower}{fix}")
        else:
            problems.append(f"case {f.case} needs {f.describe()}, and split over all {count} workers (memory.shards = {count}) "
                            f"about {format_bytes(f.on_worker(count, count))} on each, but {where}; lower {f.lower}, "
                            "or add workers or memory (dask worker --memory-limit)")
    if problems:
        raise RecipeError(problems[0] if len(problems) == 1 else f"{len(problems)} cases do not fit in memory\n  " + "\n  ".join(problems))
    needs = [f.on_worker(chosen.get(f.case, f.shards), count) for f in footprints]
    for w in workers:
        together = min(w.threads, len(footprints))
        if together > 1 and (need := sum(sorted(needs, reverse=True)[:together])) > w.bytes:
            raise RecipeError(
                f"worker {w.name} runs {w.threads} cases at once and the {together} largest need about "
                f"{format_bytes(need)}, but it may use {format_bytes(w.bytes)} ({w.source}); start workers "
                "with fewer threads (dask worker --nthreads 1) or more memory (--memory-limit)"
            )
    return chosen
