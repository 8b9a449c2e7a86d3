"""Real SIGINT and SIGTERM sent to real `sdmtool` processes in the middle of ingest, simulate, run
and report: one line, exit 128 + signal, no temporary file or folder left, nothing half-written,
the previous outputs as they were. `pause_driver.py` stops each command at a known point first."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import process
from pathlib import Path

import pytest
from click.testing import CliRunner
from outputs import finished_report, finished_run, leftovers, snapshot
from recipe_texts import arm_text
from test_runner import write_recipe

from sdmtool.cli import main
from sdmtool.dataset import load_dataset
from sdmtool.runs.runner import local_executor

DRIVER = Path(__file__).parent / "pause_driver.py"
RECORDINGS = Path(__file__).parent.parent / "datasets" / "recordings" / "manipulation"
SIGNALS = pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])


def interrupted(tmp_path: Path, target: str, when: str, nth: int, args: list[str], signum: int) -> subprocess.CompletedProcess:
    """Start the command, wait until it pauses at `target`, send `signum`, collect the outcome."""
    marker = tmp_path / "paused"
    marker.unlink(missing_ok=True)
    proc = subprocess.Popen([sys.executable, str(DRIVER), target, when, str(nth), str(marker), "--", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not marker.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the command ended before it paused at {target}: {proc.returncode}\n{out}\n{err}")
        assert time.monotonic() < deadline, "the command never paused"
        time.sleep(0.05)
    os.kill(proc.pid, signum)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGUSR1)  # pause_driver's faulthandler: every thread's stack to stderr
        time.sleep(1)
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"the command had not ended 60 s after {signal.Signals(signum).name}; its stacks:\n{err[-6000:]}")
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    done.pid = proc.pid
    return done


def group_ends(pgid: int, timeout: float = 10.0) -> bool:
    """True once no process of the command's own process group (its pool workers) is left."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def assert_stopped(done: subprocess.CompletedProcess, signum: int) -> None:
    name = signal.Signals(signum).name
    assert done.returncode == 128 + signum, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert errors == [f"error: stopped by {name}; nothing half-written is left (what was finished is kept)"], done.stderr


@SIGNALS
def test_ingest(tmp_path, signum):
    out = tmp_path / "datasets" / "arm"
    inputs = [str(RECORDINGS / "pa10_learn"), str(RECORDINGS / "pa10_noisy.bag")]
    first = CliRunner().invoke(main, ["ingest", inputs[0], "--kind", "manipulation", "--out", str(out)])
    assert first.exit_code == 0, first.output
    before = snapshot(out)
    # Paused with the new arrays written in full in the temporary folder, before the swap.
    done = interrupted(tmp_path, "os:fsync", "after", 1, ["ingest", *inputs, "--kind", "manipulation", "--out", str(out), "--force"], signum)
    assert_stopped(done, signum)
    assert leftovers(tmp_path) == [] and sorted(p.name for p in out.parent.iterdir()) == ["arm"]
    assert snapshot(out) == before and len(load_dataset(out).sequences) == 1


@SIGNALS
def test_simulate(tmp_path, signum):
    out = tmp_path / "recordings"
    assert CliRunner().invoke(main, ["simulate", "manipulation", "--out", str(out)]).exit_code == 0
    before = snapshot(out)
    # Paused in the middle of writing the first recording into its staging folder.
    done = interrupted(tmp_path, "sdmtool.sources.write:_complete", "before", 20, ["simulate", "manipulation", "--out", str(out), "--seed", "1", "--force"], signum)
    assert_stopped(done, signum)
    assert leftovers(tmp_path) == [] and snapshot(out) == before


@SIGNALS
def test_run_while_a_result_is_being_written(tmp_path, data_dir, signum):
    recipe, out = finished_run(tmp_path, data_dir)
    before = snapshot(out)
    # Paused with the first case's arrays and JSON staged under temporary names, before the renames.
    done = interrupted(tmp_path, "os:fsync", "after", 2, ["run", str(recipe), "--out", str(out), "-q", "-j", "1", "--force"], signum)
    assert_stopped(done, signum)
    assert leftovers(tmp_path) == [] and snapshot(out) == before


@SIGNALS
def test_run_while_a_case_computes_then_resume(tmp_path, data_dir, signum):
    recipe = write_recipe(tmp_path, data_dir)
    out = tmp_path / "results"
    done = interrupted(tmp_path, "sdmtool.runs.runner:_execute", "before", 2, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"], signum)
    assert_stopped(done, signum)
    assert leftovers(tmp_path) == [] and len(list(out.rglob("*.json"))) == 1  # the finished case is kept
    again = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"])
    assert again.exit_code == 0 and "3 ran, 1 already done" in again.output


@SIGNALS
def test_report(tmp_path, data_dir, signum):
    results, reports = finished_report(tmp_path, data_dir)
    before = snapshot(reports)
    # Paused with the third report file staged under a temporary name.
    done = interrupted(tmp_path, "os:fsync", "after", 3, ["report", str(results), "--out", str(reports), "--no-plots"], signum)
    assert_stopped(done, signum)
    assert leftovers(tmp_path) == [] and snapshot(reports) == before


# One hard location of counters: every recall returns the same item, whose index never reaches the
# trajectory's end, so each closed loop runs (practically) for ever.
FOREVER = arm_text("forever", 'storage = "counters"\nplacement = "uniform"\nn_locations = 1\nradius = 0',
                   "max_steps = 1000000000", tail='[sweep]\n"memory.seed" = [1, 2]\n')


def test_run_on_a_process_pool_stops_its_workers_at_once(tmp_path, data_dir):
    recipe = write_recipe(tmp_path, data_dir, FOREVER, "forever.toml")
    # Paused in the client on its third wait for results: both workers are busy with endless cases.
    done = interrupted(tmp_path, "concurrent.futures:wait", "before", 3, ["run", str(recipe), "--out", str(tmp_path / "r"), "-q", "-j", "2"], signal.SIGTERM)
    try:
        assert_stopped(done, signal.SIGTERM)
        assert group_ends(done.pid), "a pool worker outlived the run"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(done.pid, signal.SIGKILL)
    assert leftovers(tmp_path) == []


def test_a_signal_during_a_held_section_lands_when_it_ends(sigint_raises):
    from sdmtool.atomic import signals_held

    steps = []
    with pytest.raises(KeyboardInterrupt):
        with signals_held():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # Python would run the handler here, were it not held
            steps.append("the clean-up finished")
        steps.append("never: the interrupt comes first")
    assert steps == ["the clean-up finished"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is back


def test_a_stopped_pool_leaves_no_thread_for_the_exit_hook_to_wake():
    # Left running after the stop, the pool's manager thread closes its wake-up pipe while
    # Python's exit hook writes to it: now and then the stopped run printed an OSError traceback.
    with pytest.raises(KeyboardInterrupt), local_executor(2) as pool:
        pool.submit(time.sleep, 60)
        raise KeyboardInterrupt
    assert [t.name for t in process._threads_wakeups if t.is_alive()] == []
