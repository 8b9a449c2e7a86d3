"""Run a sweep's cases on a Dask cluster: the runner's executor, backed by dask.distributed.

`--scheduler` is either `tcp://HOST:PORT` (an existing scheduler, started with `dask scheduler`)
or `local:N` (an in-process LocalCluster of N worker processes on loopback, for trying it out;
`local:N:SIZE`, e.g. `local:2:600MiB`, gives each of them that memory limit).
The client plans, skips finished cases and writes every result; workers only compute.

How datasets reach the workers, once per worker process, never once per case (the rule):
- shared: when every connected worker reads, at the same absolute path, a dataset whose manifest
  carries the hash the client planned with, each worker reads that file on its first case using it;
- upload: otherwise the client sends its own copy, in memory, to every worker (a worker plugin, so
  a worker that restarts or joins later gets it too), and takes it back off when the sweep ends.
The rule is decided per dataset when the sweep starts, from the workers connected then.
Results always come back to the client, which writes them; workers need no access to the results.

Before any case is submitted, each worker's memory limit (or, without one, the memory its host has
available) must hold as many of the largest cases as the worker runs at once (`sdmtool.runs.footprint`).
A case whose memory fits the cluster but not one worker runs sharded: left at `memory.shards = 1`
it gets the fewest shards that fit (one per worker at most), and the client says so; one that fits
nowhere is refused before anything is submitted, naming the recipe key to change.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import json
import logging
import pickle
import re
import threading
import traceback
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from sdmtool.errors import UsageError
from sdmtool.runs import footprint, runner

try:
    from distributed import WorkerPlugin as _WorkerPlugin
except ImportError:  # Dask is optional: `_client` says how to install it when it is asked for
    _WorkerPlugin = object

CONNECT_TIMEOUT_S = 5.0
WORKER_WAIT_S = 30.0
DatasetRoute = Literal["shared", "upload"]

_TCP = re.compile(r"^tcp://(?P<host>[A-Za-z0-9.\-]+|\[[0-9A-Fa-f:]+\]):(?P<port>\d{1,5})$")
_LOCAL = re.compile(r"^local:(?P<n>\d+)(?::(?P<limit>[0-9.]+\s*[A-Za-z]*))?$")


@dataclass(frozen=True)
class Scheduler:
    """Where cases go: an existing scheduler's address, or a number of local worker processes."""

    address: str | None = None
    local_workers: int | None = None
    memory_limit: int | None = None  # local workers: bytes each may use (None: Dask's share of the host)

    def __str__(self) -> str:
        if self.address:
            return self.address
        return f"local:{self.local_workers}" + (f":{self.memory_limit}B" if self.memory_limit else "")


def parse_scheduler(text: str) -> Scheduler:
    """`tcp://HOST:PORT`, `local:N` or `local:N:SIZE`; anything else is a UsageError naming the option."""
    text = text.strip()
    if m := _TCP.match(text):
        if not 1 <= int(m["port"]) <= 65535:
            raise UsageError(f"--scheduler {text}: port must be 1 to 65535")
        return Scheduler(address=text)
    if m := _LOCAL.match(text):
        if int(m["n"]) < 1:
            raise UsageError(f"--scheduler {text}: local needs at least 1 worker (local:N)")
        limit = None
        if m["limit"] is not None:
            limit = _parse_size(m["limit"])
            if limit is None or limit < 64 * 2**20:
                raise UsageError(f"--scheduler {text}: the memory limit per worker must be a size of at least 64MiB (local:N:SIZE, e.g. local:2:4GiB)")
        return Scheduler(local_workers=int(m["n"]), memory_limit=limit)
    raise UsageError(f"--scheduler {text!r}: expected tcp://HOST:PORT (a running `dask scheduler`), local:N or local:N:SIZE")


_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
          "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def _parse_size(text: str) -> int | None:
    """Bytes in `600MiB`, `4GB`, `1.5GiB` (binary and decimal units), else None."""
    m = re.fullmatch(r"(?P<value>\d+(?:\.\d+)?)\s*(?P<unit>[A-Za-z]*)", text.strip())
    if m is None or m["unit"].lower() not in _UNITS:
        return None
    return int(float(m["value"]) * _UNITS[m["unit"].lower()])


def choose_routes(wanted: dict[str, str], seen: dict[str, dict[str, str | None]]) -> dict[str, DatasetRoute]:
    """The rule above, as a pure function.

    `wanted`: dataset path -> content sha256 the client planned with; `seen`: worker -> (path ->
    the content sha256 in the manifest that worker reads at that path, None if it reads none).
    """
    routes: dict[str, DatasetRoute] = {}
    for path, sha in wanted.items():
        everywhere = bool(seen) and all(view.get(path) == sha for view in seen.values())
        routes[path] = "shared" if everywhere else "upload"
    return routes


def _manifest_hashes(paths: list[str]) -> dict[str, str | None]:
    """Runs on each worker: the content hash each dataset manifest claims, or None if unreadable."""
    from sdmtool.dataset.store import MANIFEST

    found: dict[str, str | None] = {}
    for path in paths:
        try:
            found[path] = json.loads((Path(path) / MANIFEST).read_text()).get("content_sha256")
        except (OSError, ValueError):
            found[path] = None
    return found


def _worker_versions() -> str:
    import sdmtool

    return sdmtool.__version__


class DatasetUpload(_WorkerPlugin):
    """A Dask worker plugin that hands the client's datasets to each worker process, in memory."""

    def __init__(self, datasets: dict[str, Any]) -> None:
        self.datasets = datasets  # path -> sdmtool.dataset.Dataset

    def setup(self, worker: Any) -> None:
        for path, dataset in self.datasets.items():
            runner.remember_dataset(path, dataset)

    def teardown(self, worker: Any) -> None:
        for path in self.datasets:
            runner.forget_dataset(path)


class DaskExecutor(cf.Executor):
    """A concurrent.futures executor on a Dask client that can also say how many cases run now.

    A case's own exception comes back as a value (see `_captured`), so any exception the client
    sees while collecting a result is the cluster's: a worker that died after finishing the case
    but before its result was fetched, a lost connection. Such cases are resubmitted (up to
    `RESUBMITS` times); a worker that dies mid-case is handled by the scheduler, which reruns
    its tasks elsewhere. A failing case is recorded, never retried.

    Cases whose memory is sharded (memory.shards above 1, given or chosen) run one at a time: each
    puts a shard on every worker, and its task leaves the worker's thread pool while its shards
    are made (sdmtool.memory.sharded.shard_client), so nothing else would stop several of them
    from filling the workers' memory at once. Unsharded cases run beside them as before.
    """

    RESUBMITS = 3

    def __init__(self, client: Any, routes: dict[str, DatasetRoute], shards: dict[str, int] | None = None) -> None:
        self.client = client
        self.routes = routes
        self.shards = shards or {}  # case name -> the shards its memory runs with (footprint.check_workers)
        self._tasks: set[Any] = set()
        self._lock = threading.Lock()
        self._closed = False
        self._sharded_busy = False
        self._sharded_waiting: collections.deque = collections.deque()

    def submit(self, fn: Any, /, *args: Any, **kwargs: Any) -> cf.Future:
        if args and isinstance(args[0], dict) and (shards := self.shards.get(args[0].get("case", {}).get("name"))):
            # A case that fits the cluster but no worker runs sharded (its hash leaves shards out).
            payload = {**args[0], "case": {**args[0]["case"], "memory": {**args[0]["case"]["memory"], "shards": shards}}}
            args = (payload, *args[1:])
        outer: cf.Future = cf.Future()
        if args and isinstance(args[0], dict) and args[0].get("case", {}).get("memory", {}).get("shards", 1) > 1:
            with self._lock:
                if self._sharded_busy:
                    self._sharded_waiting.append((outer, fn, args, kwargs))
                    return outer
                self._sharded_busy = True
            outer.add_done_callback(self._next_sharded)
        self._launch(outer, fn, args, kwargs, tries=0)
        return outer

    def _next_sharded(self, _done: cf.Future) -> None:
        """A sharded case has finished (or failed): start the next one waiting."""
        with self._lock:
            following = self._sharded_waiting.popleft() if self._sharded_waiting and not self._closed else None
            self._sharded_busy = following is not None
        if following is not None:
            outer, fn, args, kwargs = following
            outer.add_done_callback(self._next_sharded)
            self._launch(outer, fn, args, kwargs, tries=0)

    def _launch(self, outer: cf.Future, fn: Any, args: tuple, kwargs: dict, tries: int) -> None:
        with self._lock:
            if self._closed:
                outer.cancel()
                return
            task = self.client.submit(_captured, fn, *args, pure=False, **kwargs)
            self._tasks.add(task)
        # Dask runs done-callbacks in a thread of their own, so collecting the result here is fine.
        task.add_done_callback(lambda done: self._settle(done, outer, fn, args, kwargs, tries))

    def _settle(self, task: Any, outer: cf.Future, fn: Any, args: tuple, kwargs: dict, tries: int) -> None:
        with self._lock:
            self._tasks.discard(task)
        if outer.done():
            return
        try:
            ok, value = task.result()
        except BaseException as exc:  # noqa: BLE001 - the cluster lost the task or its result
            if tries < self.RESUBMITS and not self._closed:
                self._launch(outer, fn, args, kwargs, tries + 1)
            elif not outer.done():
                outer.set_exception(exc if isinstance(exc, Exception) else RuntimeError(str(exc) or type(exc).__name__))
            return
        if ok:
            outer.set_result(value)
        else:
            outer.set_exception(value)

    def running_count(self) -> int:
        """Tasks executing on the workers now (a worker runs at most one per thread)."""
        try:
            processing = self.client.processing()
            threads = self.client.nthreads()
        except Exception:  # noqa: BLE001 - progress must never stop a sweep
            return 0
        return sum(min(len(keys), threads.get(worker, len(keys))) for worker, keys in processing.items())

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop: cases not yet finished are cancelled (finished ones are already on disk)."""
        with self._lock:
            self._closed = True
            left = list(self._tasks)
            waiting = [entry[0] for entry in self._sharded_waiting]
            self._sharded_waiting.clear()
        for outer in waiting:
            outer.cancel()
        if left:
            with contextlib.suppress(Exception):
                self.client.cancel(left)


def _captured(fn: Any, *args: Any, **kwargs: Any) -> tuple[bool, Any]:
    """Runs on a worker: (True, result), or (False, the case's exception) so it reaches the client as a value."""
    try:
        return True, fn(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - every case failure is reported, none retried
        try:
            pickle.dumps(exc)
        except Exception:  # noqa: BLE001 - an exception that cannot travel goes back as its text
            exc = RuntimeError("".join(traceback.format_exception_only(exc)).strip())
        return False, exc


def dask_executor_factory(
    scheduler: Scheduler | str,
    planned: list[runner.PlannedCase],
    *,
    datasets: Literal["auto", "shared", "upload"] = "auto",
    connect_timeout: float = CONNECT_TIMEOUT_S,
    notify: Any = None,
) -> runner.ExecutorFactory:
    """An executor factory for `runner.run_planned` that runs the planned cases on `scheduler`.

    `datasets` forces a route for every dataset; "auto" applies the rule in the module docstring.
    The `jobs` the runner passes is ignored: the cluster's workers decide how many cases run at once.
    `notify` gets a line for each case whose memory the cluster shards (it fits no single worker).
    """
    spec = parse_scheduler(scheduler) if isinstance(scheduler, str) else scheduler
    wanted = {p.dataset_path: p.dataset_sha256 for p in planned if p.dataset_path is not None}

    @contextlib.contextmanager
    def factory(jobs: int) -> Iterator[DaskExecutor]:
        with _client(spec, connect_timeout) as client:
            routes, shards = _prepare_datasets(client, wanted, datasets, runner.pending(planned))
            for line in shard_notes(shards, planned):
                (notify or (lambda _text: None))(line)
            executor = DaskExecutor(client, routes, shards)
            try:
                yield executor
            finally:
                # Interrupted: cancel what is left rather than wait for it; finished cases are on disk.
                executor.shutdown(wait=False)
                if "upload" in routes.values():
                    with contextlib.suppress(Exception):
                        client.unregister_worker_plugin(_plugin_name(wanted))

    return factory


def worker_memory(client: Any) -> list[footprint.WorkerMemory]:
    """Each connected worker's threads and the bytes it may use: its memory limit up to the fraction
    at which Dask's nanny stops it, or what its host has available when it has no limit."""
    import dask

    _wait_for_workers(client)
    terminate = dask.config.get("distributed.worker.memory.terminate", 0.95) or 1.0
    found = []
    hosts = None
    for address, info in sorted(client.scheduler_info(n_workers=-1)["workers"].items()):
        name, threads, limit = str(info.get("name", address)), int(info.get("nthreads", 1)), info.get("memory_limit")
        if limit:
            found.append(footprint.WorkerMemory(name, threads, int(limit * terminate), f"its memory limit {footprint.format_bytes(limit)} x {terminate:g}"))
            continue
        hosts = hosts if hosts is not None else client.run(footprint.available_memory)
        available = hosts.get(address)
        if available is not None:
            found.append(footprint.WorkerMemory(name, threads, available.bytes, f"no limit; its host has {available}"))
    return found


def _check_workers(client: Any, planned: list[runner.PlannedCase]) -> tuple[list[footprint.WorkerMemory], dict[str, int]]:
    workers = worker_memory(client)
    return workers, footprint.check_workers([runner.estimate(p) for p in planned], workers)


def shard_notes(shards: dict[str, int], planned: list[runner.PlannedCase]) -> list[str]:
    """One line per case the cluster shards because it fits no single worker."""
    return [f"note: case {p.case.name} fits no single worker: its memory runs split over {shards[p.case.name]} shards "
            f"on the cluster's workers (memory.shards = {shards[p.case.name]}; the same results)"
            for p in planned if p.case.name in shards]


def check_memory(scheduler: Scheduler | str, planned: list[runner.PlannedCase], connect_timeout: float = CONNECT_TIMEOUT_S) -> str:
    """For `--dry-run --scheduler`: check the cases against the workers' memory; a line saying so."""
    spec = parse_scheduler(scheduler) if isinstance(scheduler, str) else scheduler
    with _client(spec, connect_timeout) as client:
        workers, shards = _check_workers(client, planned)
    least = min(workers, key=lambda w: w.bytes, default=None)
    if least is None:
        return "memory: no worker says how much memory it may use; nothing checked"
    line = f"memory: {len(workers)} worker(s), the smallest may use {footprint.format_bytes(least.bytes)} ({least.source}); every case fits"
    return "\n".join([line + (" (sharded where noted)" if shards else ""), *shard_notes(shards, planned)])


# Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 in its workers (and in the process that starts
# them) to hand memory back sooner; it makes our many large numpy temporaries page-fault again
# and again: about 1.4x the CPU time per case, measured. Our own clusters leave it unset.
_WORKER_ENV = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


# With a memory limit, a worker's nanny still stops it at the terminate fraction, but it neither
# spills nor pauses: a case's arrays and a memory's shards are not Dask-managed data (nothing to
# spill), and a paused worker would stop answering the shards' calls in the middle of a case.
_LIMITED = {"distributed.worker.memory.target": False, "distributed.worker.memory.spill": False,
            "distributed.worker.memory.pause": False}


@contextlib.contextmanager
def local_cluster(n_workers: int, memory_limit: int | None = None, **config: Any) -> Iterator[Any]:
    """A LocalCluster of single-thread worker processes (cases are CPU-bound), on loopback only
    (its HTTP port too, any free one); `memory_limit`: the bytes each worker may use (None:
    Dask's default, the host's memory shared out); `config` adds Dask settings for its scheduler."""
    import dask
    from distributed import LocalCluster

    limited = {} if memory_limit is None else {"memory_limit": int(memory_limit)}
    with dask.config.set({**_WORKER_ENV, **(_LIMITED if memory_limit else {}), **config}), LocalCluster(
        n_workers=n_workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.ERROR,
        **limited,
    ) as cluster:
        yield cluster


@contextlib.contextmanager
def _client(spec: Scheduler, connect_timeout: float) -> Iterator[Any]:
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--scheduler needs Dask: pip install 'sdmtool[cluster]'") from None
    if spec.local_workers is not None:
        with local_cluster(spec.local_workers, spec.memory_limit) as cluster, Client(cluster, set_as_default=False) as client:
            yield client
        return
    try:
        client = Client(spec.address, timeout=connect_timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        detail = "" if reason.startswith("Timed out") else f" ({reason})"
        raise UsageError(
            f"--scheduler {spec.address}: no Dask scheduler answered within {connect_timeout:g} s{detail}; "
            "start one with `dask scheduler` and check the host and port"
        ) from None
    with client:
        yield client


def _prepare_datasets(client: Any, wanted: dict[str, str], forced: str, todo: list[runner.PlannedCase]) -> tuple[dict[str, DatasetRoute], dict[str, int]]:
    """Check the workers run our sdmtool and have the memory for the cases `todo` (and which of
    them must run sharded), pick each dataset's route and upload where needed."""
    from sdmtool import __version__

    _wait_for_workers(client)
    try:
        versions = client.run(_worker_versions)
    except Exception as exc:  # noqa: BLE001 - one clear sentence instead of a Dask traceback
        raise UsageError(
            f"--scheduler: the cluster's workers cannot run sdmtool cases ({type(exc).__name__}: {exc}); "
            "start `dask worker` where sdmtool is installed"
        ) from None
    if others := {w: v for w, v in versions.items() if v != __version__}:
        worker, version = next(iter(others.items()))
        raise UsageError(f"--scheduler: worker {worker} runs sdmtool {version}, this client {__version__}; install the same version")
    _, shards = _check_workers(client, todo)
    if forced == "auto":
        routes = choose_routes(wanted, client.run(_manifest_hashes, list(wanted)))
    else:
        routes = dict.fromkeys(wanted, forced)
    uploads = {path: runner.cached_dataset(path) for path, route in routes.items() if route == "upload"}
    if uploads:
        client.register_plugin(DatasetUpload(uploads), name=_plugin_name(wanted))
    return routes, shards


def _wait_for_workers(client: Any) -> None:
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except (TimeoutError, OSError):
        raise UsageError(f"--scheduler: no worker joined the scheduler within {WORKER_WAIT_S:g} s; start `dask worker SCHEDULER_ADDRESS` on the hosts") from None


def _plugin_name(wanted: dict[str, str]) -> str:
    return "sdmtool-datasets-" + "-".join(sorted(sha[:8] for sha in wanted.values()))
