"""Sweeps on a real Dask LocalCluster (worker processes, loopback only): same results as a local
run, failures recorded, a killed worker survived, an interrupted sweep resumed, the CLI option."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_runner import RECIPE

from sdmtool.cli import main
from sdmtool.cluster import scheduler as cluster
from sdmtool.errors import UsageError
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner

distributed = pytest.importorskip("distributed")

SLOW_CASE = "arm_encoding=nbc"


@pytest.fixture(scope="module")
def scheduler_address():
    """One cluster for the module (starting one costs seconds): two single-thread worker processes.

    Saturation 1.0: a worker holds only the case it runs, so no case queues behind the slow one.
    """
    with cluster.local_cluster(2, **{"distributed.scheduler.worker-saturation": 1.0}) as lc:
        yield lc.scheduler_address


def recipe_file(folder: Path, data_dir: Path, text: str = RECIPE) -> Path:
    path = folder / "mini.toml"
    path.write_text(text.format(nav=data_dir / "nav", arm=data_dir / "arm"))
    return path


def outcomes(planned: list[runner.PlannedCase]) -> dict[str, tuple]:
    """Per case: hash, status, metrics without timings, arrays: all a run must reproduce."""
    found = {}
    for p in planned:
        record = json.loads(p.path.read_text())
        record.get("metrics", {}).pop("seconds", None)
        side = p.path.with_suffix(".npz")
        arrays = {}
        if side.exists():
            with np.load(side) as z:
                arrays = {k: z[k].tolist() for k in z.files}
        found[p.case.name] = (record["hash"], record["status"], record.get("metrics"), arrays)
    return found


@pytest.fixture(scope="module")
def local_reference(data_dir, tmp_path_factory) -> dict[str, tuple]:
    folder = tmp_path_factory.mktemp("local")
    planned = runner.plan(load_recipe(recipe_file(folder, data_dir)), folder / "results")
    assert runner.run_planned(planned, progress=False).ok
    return outcomes(planned)


class Keeping(cf.Executor):
    """Passes cases to the cluster's executor, optionally through `attempt` below, and keeps it for inspection."""

    def __init__(self, inner: cluster.DaskExecutor, folder: Path | None) -> None:
        self.inner, self.folder = inner, folder

    def submit(self, fn, /, *args, **kwargs):  # noqa: ANN001
        if self.folder is None:
            return self.inner.submit(fn, *args, **kwargs)
        return self.inner.submit(attempt, *args, str(self.folder))


def keeping(factory: runner.ExecutorFactory, seen: list, folder: Path | None = None) -> runner.ExecutorFactory:
    @contextlib.contextmanager
    def wrapped(jobs: int):
        with factory(jobs) as executor:
            seen.append(executor)
            yield Keeping(executor, folder)

    return wrapped


def attempt(payload: dict, folder: str) -> tuple:
    """Runs on a worker: logs each attempt; the first attempt of SLOW_CASE waits (up to 60 s) for `go`."""
    folder_path = Path(folder)
    name = payload["case"]["name"]
    with open(folder_path / "attempts.log", "a") as log:
        log.write(f"{name} {os.getpid()}\n")
    tries = [line.split()[0] for line in (folder_path / "attempts.log").read_text().splitlines()].count(name)
    if name == SLOW_CASE and tries == 1:
        tmp = folder_path / "started.tmp"
        tmp.write_text(str(os.getpid()))
        tmp.replace(folder_path / "started")
        deadline = time.monotonic() + 60
        while not (folder_path / "go").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
    return runner.execute_case(payload)


def wait_for(check, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not check():
        assert time.monotonic() < deadline, "timed out waiting"
        time.sleep(0.05)


def both_workers(address: str) -> None:
    """Wait until the module's two workers are connected: a worker killed by an earlier test is
    restarted by its nanny, and until it rejoins the scheduler knows one worker."""
    from distributed import Client

    with Client(address, timeout=30) as client:
        client.wait_for_workers(2, timeout=60)


def test_parse_scheduler():
    assert cluster.parse_scheduler("tcp://10.0.0.5:8786") == cluster.Scheduler(address="tcp://10.0.0.5:8786")
    assert cluster.parse_scheduler("tcp://head-node.lab:8786").address == "tcp://head-node.lab:8786"
    assert cluster.parse_scheduler("local:3") == cluster.Scheduler(local_workers=3)
    for bad, says in [("10.0.0.5:8786", "expected tcp://HOST:PORT"), ("tcp://host", "expected tcp://HOST:PORT"),
                      ("local:0", "at least 1 worker"), ("tcp://h:70000", "port must be 1 to 65535"), ("local:x", "or local:N")]:
        with pytest.raises(UsageError, match=says):
            cluster.parse_scheduler(bad)


def test_dataset_route_rule():
    wanted = {"/data/nav": "aaa", "/data/arm": "bbb"}
    every = {"w1": {"/data/nav": "aaa", "/data/arm": "bbb"}, "w2": {"/data/nav": "aaa", "/data/arm": "bbb"}}
    assert cluster.choose_routes(wanted, every) == {"/data/nav": "shared", "/data/arm": "shared"}
    # One worker cannot read arm, another reads a different nav at the same path: both uploaded.
    mixed = {"w1": {"/data/nav": "aaa", "/data/arm": None}, "w2": {"/data/nav": "zzz", "/data/arm": "bbb"}}
    assert cluster.choose_routes(wanted, mixed) == {"/data/nav": "upload", "/data/arm": "upload"}
    assert cluster.choose_routes(wanted, {}) == {"/data/nav": "upload", "/data/arm": "upload"}


def test_cluster_run_equals_local_run_and_reads_shared_datasets(tmp_path, data_dir, scheduler_address, local_reference):
    planned = runner.plan(load_recipe(recipe_file(tmp_path, data_dir)), tmp_path / "results")
    seen: list = []
    factory = keeping(cluster.dask_executor_factory(scheduler_address, planned), seen)
    summary = runner.run_planned(planned, executor_factory=factory, progress=False)
    assert summary.ok and sorted(summary.ran) == sorted(local_reference)
    assert outcomes(planned) == local_reference
    assert seen[0].routes == {str(data_dir / "nav"): "shared", str(data_dir / "arm"): "shared"}


def test_datasets_are_uploaded_when_workers_cannot_read_the_path(tmp_path, data_dir, scheduler_address, local_reference):
    copy = tmp_path / "copy"
    shutil.copytree(data_dir, copy)
    planned = runner.plan(load_recipe(recipe_file(tmp_path, copy)), tmp_path / "results")
    shutil.rmtree(copy)  # the client holds the datasets in memory; no worker can read them from disk now
    seen: list = []
    factory = keeping(cluster.dask_executor_factory(scheduler_address, planned), seen)
    summary = runner.run_planned(planned, executor_factory=factory, progress=False)
    assert summary.ok, summary.failed
    assert seen[0].routes == {str(copy / "nav"): "upload", str(copy / "arm"): "upload"}
    # Same numbers as the local run; only the recorded dataset path differs (the hashes do not).
    assert {name: o[1:] for name, o in outcomes(planned).items()} == {name: o[1:] for name, o in local_reference.items()}
    # The upload is taken back off the workers when the sweep ends.
    with distributed.Client(scheduler_address, set_as_default=False) as client:
        held = client.run(lambda: sorted(runner._DATASETS))
    assert all(str(copy / "nav") not in paths for paths in held.values())


def test_unreachable_scheduler_is_a_usage_error_quickly(tmp_path, data_dir):
    planned = runner.plan(load_recipe(recipe_file(tmp_path, data_dir)), tmp_path / "results")
    factory = cluster.dask_executor_factory("tcp://127.0.0.1:9", planned, connect_timeout=0.5)
    with pytest.raises(UsageError, match=r"tcp://127.0.0.1:9: no Dask scheduler answered within 0.5 s"):
        runner.run_planned(planned, executor_factory=factory, progress=False)
    assert not any(p.path.exists() for p in planned)


# The arm cases ask for a field the manipulation records do not carry: they fail on the worker.
# j1 declared within +-1 degree: the recipe check (manifests only) passes it, encoding the joints fails
_NARROW = ", ".join(['{{ name = "j1", dtype = "float64", range = [-1, 1], role = "address" }}']
                    + [f'{{{{ name = "j{k}", dtype = "float64", role = "address" }}}}' for k in range(2, 7)]
                    + ['{{ name = "i", dtype = "int32" }}'])
FAILING_ARM = RECIPE.replace('layout = {{ preset = "manipulation" }}', f"layout = {{{{ fields = [{_NARROW}] }}}}")


def test_cli_failing_case_is_recorded_and_the_rest_finish(tmp_path, data_dir, scheduler_address):
    text = FAILING_ARM
    result = CliRunner().invoke(main, ["run", str(recipe_file(tmp_path, data_dir, text)), "--out", str(tmp_path / "r"),
                                       "-q", "--scheduler", scheduler_address])
    assert result.exit_code == 1, result.output
    assert "2 ran, 0 already done, 2 failed" in result.output
    assert "error: case arm_encoding=nbc: field 'j1' must lie in [-1.0, 1.0]" in result.output
    failed = json.loads((tmp_path / "r" / "mini" / "arm_encoding=nbc.json").read_text())
    assert failed["status"] == "failed" and "'j1' must lie in" in failed["error"]
    assert "in encode" in failed["exception"]["traceback"]  # the worker's traceback, kept in the file
    assert json.loads((tmp_path / "r" / "mini" / "nav_encoding=nbc.json").read_text())["status"] == "ok"


def test_cli_local_cluster_happy_path(tmp_path, data_dir, local_reference):
    recipe = recipe_file(tmp_path, data_dir)
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "r"), "--scheduler", "local:2"])
    assert result.exit_code == 0, result.output
    assert "mini: 4 ran, 0 already done, 0 failed" in result.output and "dist_closest" in result.output
    assert "cases:" not in result.output  # not a terminal: no progress bar (tests/test_progress_bars.py shows one)
    assert outcomes(runner.plan(load_recipe(recipe), tmp_path / "r")) == local_reference


@pytest.mark.parametrize("address, says", [
    ("localhost:8786", "expected tcp://HOST:PORT"),
    ("local:0", "local needs at least 1 worker"),
])
def test_cli_bad_scheduler_is_exit_2_in_one_line(tmp_path, data_dir, address, says):
    result = CliRunner().invoke(main, ["run", str(recipe_file(tmp_path, data_dir)), "--out", str(tmp_path / "r"), "--scheduler", address])
    assert result.exit_code == 2
    assert result.output.strip().count("\n") == 0 and says in result.output and result.output.startswith("error: --scheduler")
    assert not (tmp_path / "r").exists()


def test_cli_jobs_with_scheduler_is_a_usage_error(tmp_path, data_dir):
    result = CliRunner().invoke(main, ["run", str(recipe_file(tmp_path, data_dir)), "-j", "2", "--scheduler", "local:2"])
    assert result.exit_code == 2 and "--jobs does not apply with --scheduler" in result.output


def test_killed_worker_mid_case_is_rerun_elsewhere(tmp_path, data_dir, scheduler_address, local_reference):
    planned = runner.plan(load_recipe(recipe_file(tmp_path, data_dir)), tmp_path / "results")
    killed: list[int] = []

    def kill_when_started():
        wait_for(lambda: (tmp_path / "started").exists())
        pid = int((tmp_path / "started").read_text())
        os.kill(pid, signal.SIGKILL)  # the worker process, in the middle of SLOW_CASE
        killed.append(pid)

    killer = threading.Thread(target=kill_when_started, daemon=True)
    killer.start()
    factory = keeping(cluster.dask_executor_factory(scheduler_address, planned), [], folder=tmp_path)
    summary = runner.run_planned(planned, executor_factory=factory, progress=False)
    killer.join(timeout=5)
    assert killed, "the slow case never started"
    assert summary.ok, summary.failed
    assert sorted(summary.ran) == sorted(local_reference)  # each case once, none missing
    assert outcomes(planned) == local_reference
    tries = [line.split() for line in (tmp_path / "attempts.log").read_text().splitlines()]
    slow = [pid for name, pid in tries if name == SLOW_CASE]
    assert len(slow) == 2 and int(slow[0]) == killed[0] and slow[1] != slow[0]


def test_interrupted_sweep_resumes_without_recomputing(tmp_path, data_dir, scheduler_address, local_reference, sigint_raises):
    planned = runner.plan(load_recipe(recipe_file(tmp_path, data_dir)), tmp_path / "results")
    others = [p for p in planned if p.case.name != SLOW_CASE]
    seen: list = []
    running: list[int] = []

    def interrupt_when_others_done():
        wait_for(lambda: all(p.path.exists() for p in others))
        running.append(seen[0].running_count())  # what the progress bar shows: the slow case alone
        os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C does to the client

    threading.Thread(target=interrupt_when_others_done, daemon=True).start()
    factory = keeping(cluster.dask_executor_factory(scheduler_address, planned), seen, folder=tmp_path)
    try:
        with pytest.raises(KeyboardInterrupt):
            runner.run_planned(planned, executor_factory=factory, progress=False)
    finally:
        (tmp_path / "go").write_text("")  # let the orphaned slow case end on its worker
    slow = next(p for p in planned if p.case.name == SLOW_CASE)
    assert not slow.path.exists() and running == [1]
    written = {p.path: p.path.stat().st_mtime_ns for p in others}

    again = runner.run_planned(planned, executor_factory=cluster.dask_executor_factory(scheduler_address, planned), progress=False)
    assert again.ran == [SLOW_CASE] and sorted(again.skipped) == sorted(p.case.name for p in others)
    assert {p.path: p.path.stat().st_mtime_ns for p in others} == written
    assert outcomes(planned) == local_reference


class _FakeTask:
    def __init__(self, outcome):
        self.outcome = outcome

    def add_done_callback(self, callback):
        callback(self)

    def result(self):
        if isinstance(self.outcome, BaseException):
            raise self.outcome
        return self.outcome


class _FakeClient:
    """Hands out tasks whose outcomes are scripted: an exception is the cluster's, a tuple the case's."""

    def __init__(self, outcomes):
        self.outcomes, self.submitted = list(outcomes), 0

    def submit(self, fn, *args, pure=True, **kwargs):
        assert fn is cluster._captured and pure is False
        self.submitted += 1
        return _FakeTask(self.outcomes.pop(0))


def test_a_result_lost_by_the_cluster_is_resubmitted_but_a_case_error_is_not():
    lost_then_ok = _FakeClient([OSError("worker gone before the result was fetched"), (True, 42)])
    future = cluster.DaskExecutor(lost_then_ok, {}).submit(len, "x")
    assert future.result() == 42 and lost_then_ok.submitted == 2
    case_error = _FakeClient([(False, ValueError("bad case"))])
    future = cluster.DaskExecutor(case_error, {}).submit(len, "x")
    with pytest.raises(ValueError, match="bad case"):
        future.result()
    assert case_error.submitted == 1
    always_lost = _FakeClient([OSError("gone")] * (cluster.DaskExecutor.RESUBMITS + 1))
    with pytest.raises(OSError):
        cluster.DaskExecutor(always_lost, {}).submit(len, "x").result()
    assert always_lost.submitted == cluster.DaskExecutor.RESUBMITS + 1


def test_captured_returns_case_errors_as_values():
    assert cluster._captured(len, "abc") == (True, 3)
    ok, exc = cluster._captured(int, "not a number")
    assert ok is False and isinstance(exc, ValueError)


def test_workers_memory_limits_are_checked_before_anything_is_submitted(tmp_path, data_dir, scheduler_address, monkeypatch):
    from sdmtool.errors import RecipeError
    from sdmtool.runs import footprint

    planned = runner.plan(load_recipe(recipe_file(tmp_path, data_dir)), tmp_path / "results")
    both_workers(scheduler_address)
    line = cluster.check_memory(scheduler_address, planned)
    assert line.startswith("memory: 2 worker(s), the smallest may use ") and "x 0.95); every case fits" in line
    huge = footprint.Footprint("nav_encoding=nbc", {"hard locations": 2**50}, "memory.n_locations (now 9)")
    monkeypatch.setattr(runner, "estimate", lambda p: huge)
    with pytest.raises(RecipeError, match=r"case nav_encoding=nbc needs about 1024 TiB .* but worker \S+ may use .*its memory limit"):
        runner.run_planned(planned, executor_factory=cluster.dask_executor_factory(scheduler_address, planned), progress=False)
    assert not any(p.path.exists() for p in planned)  # refused before any case ran
