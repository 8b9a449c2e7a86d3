"""Two runs on the same --out: a case is computed once; a case another run holds is waited for; the
claim a killed run left behind is taken over with a message naming its pid and host."""

from __future__ import annotations

import collections
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

from test_runner import RECIPE, write_recipe

from sdmtool.recipe.load import load_recipe
from sdmtool.results.files import read_result
from sdmtool.runs import runlock, runner

SWEEP = RECIPE.replace('"encoding.name" = ["nbc", "arithmetic"]', '"encoding.name" = ["nbc", "arithmetic"]\n"memory.seed" = [1, 2, 3]')


def counting(monkeypatch, pause_s: float = 0.0) -> collections.Counter:
    """Count the cases computed in this process (inline runs), each taking at least `pause_s`."""
    computed: collections.Counter = collections.Counter()
    lock = threading.Lock()
    real = runner.execute_case

    def execute(payload):
        with lock:
            computed[payload["case"]["name"]] += 1
        time.sleep(pause_s)
        return real(payload)

    monkeypatch.setattr(runner, "execute_case", execute)
    return computed


def test_claims_exclude_each_other_and_are_removed_on_release(tmp_path):
    result = tmp_path / "r" / "case.json"
    first = runlock.try_claim(result)
    assert isinstance(first, runlock.Claim) and first.stale is None
    assert json.loads(runlock.lock_path(result).read_text())["pid"] == os.getpid()
    second = runlock.try_claim(result)  # another open file description: flock says no
    assert isinstance(second, runlock.Holder) and second.pid == os.getpid() and second.host == socket.gethostname()
    first.release()
    assert not runlock.lock_path(result).exists()
    third = runlock.try_claim(result)
    assert isinstance(third, runlock.Claim) and third.stale is None
    third.release()


def test_two_runs_at_once_compute_each_case_once(tmp_path, data_dir, monkeypatch):
    computed = counting(monkeypatch, pause_s=0.2)
    planned = runner.plan(load_recipe(write_recipe(tmp_path, data_dir, SWEEP)), tmp_path / "out")
    summaries = {}

    def one_run(name: str) -> None:
        summaries[name] = runner.run_planned(planned, progress=False, available=None)

    threads = [threading.Thread(target=one_run, args=(n,)) for n in ("a", "b")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    names = sorted(p.case.name for p in planned)
    assert sorted(computed) == names and set(computed.values()) == {1}  # every case, each once
    a, b = summaries["a"], summaries["b"]
    assert a.ok and b.ok and sorted(a.ran + b.ran) == names
    # What one run computed, the other counted as done elsewhere (or found done when it started).
    assert sorted(a.elsewhere + a.skipped) == sorted(b.ran) and sorted(b.elsewhere + b.skipped) == sorted(a.ran)
    assert all(read_result(p.path)["status"] == "ok" for p in planned)
    assert not list((tmp_path / "out").rglob(".*.lock"))


def test_a_held_case_is_waited_for_and_not_computed_again(tmp_path, data_dir, monkeypatch):
    computed = counting(monkeypatch)
    planned = runner.plan(load_recipe(write_recipe(tmp_path, data_dir)), tmp_path / "out")
    held_case = planned[0]
    claim = runlock.try_claim(held_case.path)  # "another run" holds the first case
    notes: list[str] = []
    outcome = {}
    run = threading.Thread(target=lambda: outcome.update(s=runner.run_planned(planned, progress=False, notify=notes.append, available=None)))
    run.start()
    deadline = time.monotonic() + 60
    while sum(computed.values()) < len(planned) - 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert run.is_alive() and held_case.case.name not in computed  # the others are done; it waits
    # The holder finishes the case (as the other run would) and lets go.
    metrics, arrays = runner.execute_case(held_case.payload())
    computed[held_case.case.name] -= 1  # that was the other run's computation, not this one's
    from concurrent.futures import Future

    done: Future = Future()
    done.set_result((metrics, arrays))
    runner._record(held_case, done, {}, runner.RunSummary())
    claim.release()
    run.join(timeout=60)
    summary = outcome["s"]
    assert summary.ok and summary.elsewhere == [held_case.case.name]
    assert computed[held_case.case.name] == 0
    assert notes == [f"note: run pid {os.getpid()} on {socket.gethostname()} is computing cases in {held_case.path.parent} too "
                     f"(case {held_case.case.name} first); this run computes the others and waits for its cases"]


def test_a_released_claim_without_a_result_is_computed_by_the_waiting_run(tmp_path, data_dir, monkeypatch):
    computed = counting(monkeypatch)
    planned = runner.plan(load_recipe(write_recipe(tmp_path, data_dir)), tmp_path / "out")
    claim = runlock.try_claim(planned[0].path)  # a run that is stopped (Ctrl-C) before it writes
    threading.Timer(1.0, claim.release).start()
    summary = runner.run_planned(planned, progress=False, available=None)
    assert summary.ok and sorted(summary.ran) == sorted(p.case.name for p in planned)
    assert set(computed.values()) == {1}


HOLD = """
import sys, time
from pathlib import Path
from sdmtool.runs import runlock
claim = runlock.try_claim(Path(sys.argv[1]))
print("held", flush=True)
time.sleep(120)
"""


def test_a_killed_runs_claim_is_taken_over_with_its_pid_and_host(tmp_path, data_dir, monkeypatch):
    computed = counting(monkeypatch)
    planned = runner.plan(load_recipe(write_recipe(tmp_path, data_dir)), tmp_path / "out")
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(planned[0].path)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    os.kill(holder.pid, signal.SIGKILL)  # kill -9: no cleanup; the lock file stays behind
    holder.wait(timeout=10)
    assert runlock.lock_path(planned[0].path).exists()
    notes: list[str] = []
    summary = runner.run_planned(planned, progress=False, notify=notes.append, available=None)
    assert summary.ok and computed[planned[0].case.name] == 1
    assert any(f"taking over the claim left by run pid {holder.pid} on {socket.gethostname()}" in n and "no longer running" in n for n in notes)
    assert not runlock.lock_path(planned[0].path).exists()


def test_two_sdmtool_processes_on_the_same_out(tmp_path, data_dir):
    recipe = write_recipe(tmp_path, data_dir, SWEEP)
    out = tmp_path / "out"
    command = [sys.executable, "-c", "from sdmtool.cli import main; main()", "run", str(recipe), "--out", str(out), "-q", "-j", "1"]
    runs = [subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [r.communicate(timeout=300) for r in runs]
    assert [r.returncode for r in runs] == [0, 0], outputs
    ran = [int(stdout.split(": ", 1)[1].split(" ran")[0]) for stdout, _ in outputs]
    assert sum(ran) == 12  # each of the twelve cases computed by exactly one of the two
    assert not list(out.rglob(".*.lock"))
