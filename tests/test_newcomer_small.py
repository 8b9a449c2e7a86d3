"""Small things a newcomer meets: what `kill -9` in ingest or simulate leaves is removed by the
next run (and a previous copy it had moved aside is put back), the top-level help shows every
command whole, the topic options say what they do, and the dry run's big numbers have no exponent, and the long commands show progress on a terminal."""

from __future__ import annotations

import io
import os
import signal
import sys
from pathlib import Path

from click.testing import CliRunner
from outputs import finished_report, leftovers, snapshot
from test_interrupts import interrupted

from sdmtool.atomic import clear_stale
from sdmtool.cli import main
from sdmtool.dataset import load_dataset
from sdmtool.export import export_results
from sdmtool.report import build_report
from sdmtool.runs.summary import format_rows
from sdmtool.sim import navigation
from sdmtool.sim.camera import Camera
from sdmtool.sim.recordings import simulate_navigation

RECORDINGS = Path(__file__).parent.parent / "datasets" / "recordings" / "manipulation"


def test_kill_9_during_ingest_leaves_staging_that_the_next_ingest_removes(tmp_path):
    out = tmp_path / "datasets" / "arm"
    inputs = [str(RECORDINGS / "pa10_learn"), str(RECORDINGS / "pa10_noisy.bag")]
    done = interrupted(tmp_path, "os:fsync", "after", 1, ["ingest", *inputs, "--kind", "manipulation", "--out", str(out)], signal.SIGKILL)
    assert done.returncode == -signal.SIGKILL
    assert (out.parent / f".arm.tmp-{done.pid}").is_dir() and not out.exists()
    again = CliRunner().invoke(main, ["ingest", *inputs, "--kind", "manipulation", "--out", str(out)])
    assert again.exit_code == 0, again.output
    assert leftovers(tmp_path) == [] and sorted(p.name for p in out.parent.iterdir()) == ["arm"]
    assert len(load_dataset(out).sequences) == 2


def test_kill_9_during_simulate_leaves_staging_that_the_next_simulate_removes(tmp_path):
    out = tmp_path / "recordings"
    done = interrupted(tmp_path, "sdmtool.sources.write:_complete", "before", 20, ["simulate", "manipulation", "--out", str(out)], signal.SIGKILL)
    assert done.returncode == -signal.SIGKILL
    assert leftovers(tmp_path) != []
    again = CliRunner().invoke(main, ["simulate", "manipulation", "--out", str(out)])
    assert again.exit_code == 0, again.output
    assert leftovers(tmp_path) == []


def test_a_previous_copy_moved_aside_is_put_back(tmp_path):
    """Killed between the two renames of a swap: the target is gone, the old copy waits beside it."""
    target = tmp_path / "arm"
    dead = _dead_pid()
    old = tmp_path / f".arm.old-{dead}"
    old.mkdir()
    (old / "manifest.json").write_text("{}")
    staging = tmp_path / f".arm.tmp-{dead}"
    staging.mkdir()
    (staging / "half").write_text("x")
    mine = tmp_path / f".arm.tmp-{os.getpid()}"  # a live writer's (this process): left alone
    mine.mkdir()
    clear_stale(target)
    assert snapshot(target) == {"manifest.json": b"{}"} and not old.exists() and not staging.exists() and mine.exists()


def _dead_pid() -> int:
    """A pid no process has: a child that has ended and been reaped."""
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)
    return pid


def test_the_top_level_help_shows_every_command_whole():
    text = CliRunner().invoke(main, ["--help"], terminal_width=80).output
    commands = text.split("Commands:")[1].strip().splitlines()
    assert [line.split()[0] for line in commands] == ["export", "info", "ingest", "recipe", "report", "run", "simulate"]
    assert all(line.rstrip().endswith(".") and not line.rstrip().endswith("...") for line in commands)


def test_the_topic_options_have_help():
    text = CliRunner().invoke(main, ["ingest", "--help"], terminal_width=200).output
    image = next(line for line in text.splitlines() if "--image-topic" in line)
    joint = next(line for line in text.splitlines() if "--joint-topic" in line)
    assert "Image or CompressedImage topic" in image and "JointState topic" in joint


def test_big_numbers_are_whole_not_exponents():
    assert format_rows([{"case": "huge", "footprint_mb": 1.856e8}]).splitlines()[1].split() == ["huge", "185600000"]


class Terminal(io.StringIO):
    """A stderr that says it is a terminal, where the progress bars show (they stay off elsewhere)."""

    def isatty(self) -> bool:
        return True


def test_the_long_commands_show_progress_on_a_terminal_only(tmp_path, data_dir, monkeypatch, capsys):
    small = Camera(width=32, height=24)
    results, _ = finished_report(tmp_path, data_dir)
    simulate_navigation(tmp_path / "quiet", 0, camera=small, views=3)
    build_report([results], tmp_path / "quiet-rep", ["md"], plots=False)
    assert capsys.readouterr().err == ""  # stderr is no terminal here: no bar
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    simulate_navigation(tmp_path / "nav", 0, camera=small, views=3)
    assert f"simulate:   0%|          | 0/{len(navigation.RUNS)} [" in terminal.getvalue()
    build_report([results], tmp_path / "rep", ["md"], plots=False)
    assert "report:   0%|          | 0/5 [" in terminal.getvalue()
    export_results([results], tmp_path / "exports")
    assert "export:   0%|" in terminal.getvalue()
