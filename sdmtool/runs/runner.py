"""Run a recipe's cases: plan them, skip those already done, execute the rest through any
`concurrent.futures` executor, and write each result atomically as it arrives.

Cases are independent, so the executor is the only thing that changes between running in this
process, on a local process pool, or on a cluster. `execute_case` is a plain top-level function
over plain data, so it pickles to any worker.

Before anything runs, each case's estimated peak memory (`sdmtool.runs.footprint`) is checked against
the memory available, and the local pool runs only as many cases at once as fit. Each case is
claimed (`sdmtool.runs.runlock`) just before it is submitted: a second run on the same --out computes
only cases no one holds, waits for those another run holds, and takes over the claims of runs that
were killed. A failed case is one line in the tool's words; its exception goes to its result file.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import shutil
import signal
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from sdmtool.atomic import signals_held
from sdmtool.dataset import Dataset, load_dataset
from sdmtool.dataset.store import MANIFEST
from sdmtool.errors import RecipeError, ResultsError, SdmtoolError
from sdmtool.experiments import progress, shared_answers
from sdmtool.recipe.check import check_runs
from sdmtool.recipe.model import Case, Recipe
from sdmtool.results.files import (
    finished_digest,
    package_versions,
    read_result,
    result_digest,
    result_path,
    write_result,
)
from sdmtool.runs import footprint, runlock
from sdmtool.runs.failures import case_message, exception_record, keep_traceback


@dataclass(frozen=True)
class PlannedCase:
    case: Case
    dataset_path: str | None
    dataset_sha256: str | None
    digest: str
    path: Path

    def payload(self) -> dict[str, Any]:
        """What a worker needs: plain data only."""
        return {"case": self.case.canonical(), "dataset_path": self.dataset_path, "dataset_sha256": self.dataset_sha256}


@dataclass
class RunSummary:
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # case name -> one line for the user
    elsewhere: list[str] = field(default_factory=list)  # finished by another run on the same --out
    results: dict[str, dict] = field(default_factory=dict)  # case name -> result record

    @property
    def ok(self) -> bool:
        return not self.failed


def plan(recipe: Recipe, out_dir: Path) -> list[PlannedCase]:
    """Resolve every case: its dataset (loaded once here, to check it and take its hash), the runs it
    names (a missing dataset or run is a recipe problem, reported for all cases at once), its result path."""
    planned: list[PlannedCase] = []
    problems: dict[str, list[str]] = {}  # problem -> the cases it appears in
    for case in recipe.cases:
        ds_path = sha = None
        if case.dataset is not None:
            try:
                ds_path = str(recipe.dataset_path(case))
                found = (Path(ds_path) / MANIFEST).is_file()
            except (OSError, ValueError) as exc:  # a NUL byte, a name too long for the filesystem
                problems.setdefault(f"dataset.path: {case.dataset.path[:80]!r} is not a usable path ({exc})", []).append(case.name)
                continue
            if not found:
                problems.setdefault(f"dataset.path: no dataset at {ds_path}; expected a folder written by `sdmtool ingest`", []).append(case.name)
                continue
            sha = dataset_sha256(ds_path)
            for line in check_runs(cached_dataset(ds_path).outline(), case.dataset, case.protocol):
                problems.setdefault(line, []).append(case.name)
        digest = result_digest(case, sha)
        planned.append(PlannedCase(case, ds_path, sha, digest, result_path(out_dir, recipe.name, case.name)))
    if problems:
        lines = [f"{line} (in case {', '.join(names)})" for line, names in problems.items()]
        raise RecipeError(f"{recipe.path}: {len(lines)} problem(s) with the datasets the recipe names\n  " + "\n  ".join(lines))
    return planned


_DATASETS: dict[str, tuple[Dataset, str]] = {}  # path -> (dataset, its content sha256)


def cached_dataset(path: str) -> Dataset:
    """Each process (the client, or a worker) reads a dataset once, however many cases use it."""
    if path not in _DATASETS:
        dataset = load_dataset(path)
        _DATASETS[path] = (dataset, dataset.sha256)
    return _DATASETS[path][0]


def dataset_sha256(path: str) -> str:
    """The content hash of the cached dataset at `path`, computed once per process."""
    cached_dataset(path)
    return _DATASETS[path][1]


def remember_dataset(path: str, dataset: Dataset) -> None:
    """Serve `dataset` for cases naming `path` (a worker given the dataset rather than the file)."""
    _DATASETS[path] = (dataset, dataset.sha256)


def forget_dataset(path: str) -> None:
    _DATASETS.pop(path, None)


def execute_case(payload: dict[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Run one case; return its metrics (with timings) and its arrays. Raises on failure, with the
    traceback text attached to the exception (it reaches the client from any worker)."""
    try:
        return _execute(payload)
    except Exception as exc:
        keep_traceback(exc)
        raise


def _execute(payload: dict[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    # Imported here so a worker pays for the protocols it runs, and import cycles stay away.
    from sdmtool.experiments import run_protocol

    case = Case.model_validate(payload["case"])
    dataset = None
    if payload["dataset_path"] is not None:
        path, expected = payload["dataset_path"], payload["dataset_sha256"]
        if path in _DATASETS and dataset_sha256(path) != expected:
            forget_dataset(path)  # a long-lived worker holds an older copy: read the file again
        dataset = cached_dataset(path)
        if (have := dataset_sha256(path)) != expected:
            raise SdmtoolError(
                f"{path}: dataset changed since the run was planned "
                f"(sha256 {have[:12]}, expected {expected[:12]}); run the command again"
            )
    started = time.perf_counter()
    from sdmtool.memory.sharded import shards_released

    sink = payload.get("progress_file")  # where learning and reading say how far they are
    if sink is not None:
        progress.report_to(sink)
    shared_answers.share_in(payload.get("shared_folder"))  # the baselines the run's workers share
    try:
        with shards_released():  # a sharded memory's shards on the cluster free their arrays at the end
            metrics, arrays = run_protocol(case, dataset)
    finally:
        shared_answers.share_in(None)
        if sink is not None:
            progress.report_to(None)
    metrics["seconds"] = time.perf_counter() - started
    return metrics, arrays


def estimate(p: PlannedCase) -> footprint.Footprint:
    """The case's estimated peak memory."""
    return footprint.estimate(p.case, cached_dataset(p.dataset_path) if p.dataset_path else None)


ExecutorFactory = Callable[[int], contextlib.AbstractContextManager[cf.Executor]]
# An executor may also offer `running_count() -> int` (cases executing now, e.g. as a cluster's
# scheduler sees them); without it the progress bar shows min(workers, cases not yet done).
_PROGRESS_REFRESH_S = 1.0
_HELD_POLL_S = 1.0  # how often a run looks again at cases another run holds


def _ignore_interrupts() -> None:
    """Pool workers leave Ctrl-C to the client, which stops them; no traceback from each worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextlib.contextmanager
def local_executor(jobs: int) -> Iterator[cf.Executor]:
    """One job: run in this process (no pickling, no start-up); more: a process pool.

    When the run stops early (an interrupt, a failed write) the pool's workers are stopped at once
    rather than waited for: they compute only, the client writes every result.
    """
    if jobs <= 1:
        yield _InlineExecutor()
        return
    # spawn: workers start clean (no forked numba or OpenCV thread state).
    pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_ignore_interrupts)
    try:
        yield pool
    except BaseException:
        for process in list(getattr(pool, "_processes", {}).values()):  # no public way before Python 3.14
            with contextlib.suppress(Exception):
                process.terminate()
        # Wait for the pool's manager thread, which ends as soon as it sees its workers gone: left
        # running (wait=False), it closes its wake-up pipe while the interpreter's exit hook writes
        # to it, and the exit prints an OSError traceback (CPython issue 83279's race).
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


class _InlineExecutor(cf.Executor):
    def submit(self, fn, /, *args, **kwargs):  # noqa: ANN001 - mirrors Executor.submit
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - the runner records every failure; interrupts go up
            future.set_exception(exc)
        return future


def pending(planned: list[PlannedCase], *, force: bool = False) -> list[PlannedCase]:
    """The cases a run would compute: all with `force`, else those without a finished result."""
    return [p for p in planned if force or finished_digest(p.path) != p.digest]


def run_planned(
    planned: list[PlannedCase],
    *,
    jobs: int | None = 1,
    executor_factory: ExecutorFactory | None = None,
    force: bool = False,
    progress: bool = True,
    notify: Callable[[str], None] | None = None,
    available: footprint.Available | None | Literal["measure"] = "measure",
) -> RunSummary:
    """Execute the cases whose result is missing or stale; write each result as it arrives.

    Without `executor_factory`, cases run here (one job) or on a local process pool; the cases'
    footprints are checked first against the memory `available` (measured unless given; None
    skips the check), and `jobs=None` runs as many at once as fit. With a factory (a cluster),
    every case is handed to it at once (it gets `jobs`, None: the number of cases) and it checks
    its workers' memory itself. `notify` gets one-line notes: a damaged result computed again,
    another run holding cases, a stale claim taken over.
    """
    started_ns = time.time_ns()  # results written from now on by another run count as its work
    summary = RunSummary()
    todo = pending(planned, force=force)
    names = {p.case.name for p in todo}
    summary.skipped = [p.case.name for p in planned if p.case.name not in names]
    notify = notify or (lambda _text: None)
    for p in todo:
        if not force and (problem := _damaged(p.path)):
            notify(f"note: {problem}; computing case {p.case.name} again")
    if not todo:
        return summary
    if executor_factory is None:
        workers, _ = fitting_jobs(todo, jobs, available)
        executor_factory, in_flight = local_executor, workers
    else:  # the factory's executor queues what its workers cannot take yet
        workers, in_flight = min(jobs or len(todo), len(todo)), len(todo)
    sweep = _Sweep(todo, workers, in_flight, force, started_ns, notify, summary, progress)
    try:
        with executor_factory(workers) as executor:
            sweep.drive(executor)
    finally:
        sweep.close()
    return summary


def fitting_jobs(
    planned: list[PlannedCase], jobs: int | None, available: footprint.Available | None | Literal["measure"] = "measure"
) -> tuple[int, footprint.Available | None]:
    """How many of these cases run at once on this machine (`jobs`, or as many as fit), and the
    memory that was checked; a case (or `jobs` cases) too big for it is an error saying what to lower."""
    if available == "measure":
        available = footprint.available_memory()
    sizes = [estimate(p) for p in planned]
    return footprint.fitting_jobs(sizes, available, os.cpu_count() or 1, jobs), available


def _damaged(path: Path) -> str | None:
    """Why the result file at `path` cannot be used, if there is one and it is broken."""
    if not path.exists():
        return None
    try:
        read_result(path)
    except ResultsError as exc:
        return str(exc)
    return None


class _Sweep:
    """One run's cases in flight: up to `in_flight` claimed cases submitted at a time (as many as
    the pool has workers, so a case is claimed only when it can start); cases another run holds
    wait their turn (and count as done when that run writes them)."""

    def __init__(self, todo: list[PlannedCase], workers: int, in_flight: int, force: bool, started_ns: int,
                 notify: Callable[[str], None], summary: RunSummary, progress: bool) -> None:
        self.queue = collections.deque(todo)
        self.workers, self.in_flight, self.force, self.notify, self.summary = workers, in_flight, force, notify, summary
        self.started_ns = started_ns
        self.versions = package_versions()
        self.claims: dict[str, runlock.Claim] = {}
        self.futures: dict[cf.Future, PlannedCase] = {}
        self.told: set[tuple[int | None, str]] = set()
        self.progress = progress
        self.bar = tqdm(total=len(todo), desc="cases", unit="case", disable=None if progress else True, leave=False)
        # Where the running cases say how far they are (experiments/progress.py), and where the
        # workers share their baseline answers (experiments/shared_answers.py), set up by drive.
        self.progress_dir: Path | None = None
        self.shared_dir: Path | None = None

    def drive(self, executor: cf.Executor) -> None:
        if not isinstance(executor, _InlineExecutor):  # one process has its own cache already
            self.shared_dir = Path(tempfile.mkdtemp(prefix="sdmtool-shared-"))
        if not self.bar.disable:
            if isinstance(executor, _InlineExecutor):
                # A case run here blocks the loop below: its progress goes straight to the bar.
                progress.report_to(lambda record: self.bar.set_postfix({"now": progress.describe(record)}))
            else:  # workers write files that the loop below reads
                self.progress_dir = Path(tempfile.mkdtemp(prefix="sdmtool-progress-"))
        while self.queue or self.futures:
            self._submit_more(executor)
            if not self.futures:
                if self.queue:
                    time.sleep(_HELD_POLL_S)  # every case left is held by another run
                continue
            # Wake now and then even when nothing finished: the running count moves, and Ctrl-C lands.
            done, _ = cf.wait(self.futures, timeout=_PROGRESS_REFRESH_S, return_when=cf.FIRST_COMPLETED)
            for future in done:
                p = self.futures.pop(future)
                _record(p, future, self.versions, self.summary)
                self.claims.pop(p.case.name).release()
                self.bar.update(1)
            if self.progress:
                postfix = {"running": _running(executor, self.workers, len(self.futures)), "failed": len(self.summary.failed)}
                if (now := self._slowest()) is not None:
                    postfix["now"] = now
                self.bar.set_postfix(postfix)

    def _progress_file(self, p: PlannedCase) -> str | None:
        return None if self.progress_dir is None else str(self.progress_dir / f"{p.digest[:16]}.json")

    def _slowest(self) -> str | None:
        """The running case furthest from done, as its own progress file says: 'case: read ...'."""
        if self.progress_dir is None:
            return None
        found = [(p, record) for p in self.futures.values()
                 if (record := progress.read_progress(self._progress_file(p))) is not None and record["total"]]
        if not found:
            return None
        p, record = min(found, key=lambda pr: pr[1]["done"] / pr[1]["total"])
        return f"{p.case.name}: {progress.describe(record)}"

    def _submit_more(self, executor: cf.Executor) -> None:
        held = []
        while self.queue and len(self.futures) < self.in_flight:
            p = self.queue.popleft()
            if self._done_elsewhere(p):
                continue
            with signals_held():  # a claim taken is always a claim kept track of (and released)
                got = runlock.try_claim(p.path)
                if isinstance(got, runlock.Claim):
                    self.claims[p.case.name] = got
            if isinstance(got, runlock.Holder):
                if (got.pid, got.host) not in self.told:  # once per other run
                    self.told.add((got.pid, got.host))
                    self.notify(f"note: {got.who()} is computing cases in {p.path.parent} too (case {p.case.name} first); "
                                "this run computes the others and waits for its cases")
                held.append(p)
                continue
            if got.stale is not None:
                self.notify(f"note: case {p.case.name}: taking over the claim left by {got.stale}, which is no longer running")
            if self._done_elsewhere(p):  # finished by another run just before we claimed it
                self.claims.pop(p.case.name).release()
                continue
            shared = None if self.shared_dir is None else str(self.shared_dir)
            payload = {**p.payload(), "progress_file": self._progress_file(p), "shared_folder": shared}
            self.futures[executor.submit(execute_case, payload)] = p
        self.queue.extend(held)

    def _done_elsewhere(self, p: PlannedCase) -> bool:
        """True (and noted) when another run has written this case's result since this run began
        (or, without --force, a whole successful one at any time)."""
        try:
            record = read_result(p.path)
            fresh = p.path.stat().st_mtime_ns >= self.started_ns
        except (ResultsError, OSError):
            return False
        if record.get("hash") != p.digest or not (fresh or (not self.force and record.get("status") == "ok")):
            return False
        if record.get("status") == "ok":
            if finished_digest(p.path) != p.digest:  # its arrays are missing or damaged
                return False
            self.summary.elsewhere.append(p.case.name)
        else:
            self.summary.failed[p.case.name] = f"{record.get('error', 'failed')} (in another run)"
        self.bar.update(1)
        return True

    def close(self) -> None:
        for claim in self.claims.values():
            claim.release()
        self.claims.clear()
        self.bar.close()
        for folder in (self.progress_dir, self.shared_dir):
            if folder is not None:
                shutil.rmtree(folder, ignore_errors=True)
        progress.report_to(None)


def _running(executor: cf.Executor, workers: int, pending_count: int) -> int:
    count = getattr(executor, "running_count", None)
    return count() if callable(count) else min(workers, pending_count)


def _record(p: PlannedCase, future: cf.Future, versions: dict[str, str], summary: RunSummary) -> None:
    """Write one case's result (or its failure) atomically and note it in the summary."""
    record = {
        "case": p.case.canonical(),
        "hash": p.digest,
        "dataset": {"path": p.dataset_path, "sha256": p.dataset_sha256},
        "versions": versions,
    }
    try:
        metrics, arrays = future.result()
    except Exception as exc:  # noqa: BLE001 - one failing case must not stop the others
        message = case_message(exc, p.case.name, p.path)
        record.update(status="failed", error=message, exception=exception_record(exc))
        write_result(p.path, record, {})
        summary.failed[p.case.name] = message
    else:
        record.update(status="ok", metrics=metrics)
        write_result(p.path, record, arrays)
        summary.ran.append(p.case.name)
        summary.results[p.case.name] = record


def describe(planned: list[PlannedCase]) -> list[dict[str, Any]]:
    """What `--dry-run` prints: per case its vector and address bits, items and its estimated peak memory."""
    from sdmtool.dataset.runs import run_index
    from sdmtool.experiments.setup import case_codec, vector_bits

    rows = []
    for p in planned:
        case = p.case
        row: dict[str, Any] = {"case": case.name, "protocol": case.protocol.name}
        size = estimate(p)
        if case.encoding is not None and p.dataset_path is not None:
            dataset = cached_dataset(p.dataset_path)
            codec = case_codec(case, dataset)  # the manipulation item over its learnt ranges, as the run
            learn = dataset.sequences[run_index(dataset, case.dataset.learn, "dataset.learn")]
            address_bits = len(codec.address_selection) * (1 if codec.storage_kind == "bits" else np.dtype(codec.number_dtype).itemsize * 8)
            row.update(
                encoding=case.encoding.name,
                storage=case.storage,
                copies=case.memory.copies,
                radius=case.memory.radius,
                vector_bits=vector_bits(codec),
                address_bits=int(address_bits),
                items=len(learn.fields["log_time_ns"]),
            )
        row.update(hard_locations=size.hard_locations, footprint_mb=round(size.total / 1e6, 1))  # estimated peak, MB
        rows.append(row)
    return rows
