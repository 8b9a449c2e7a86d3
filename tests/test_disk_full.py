"""A write that fails (a full disk, a read-only folder) in ingest, run and report, and in the shared
atomic writer that `export` will use: one line, exit 1, the previous outputs intact, no temporary
file left. The failure is injected at the writer (`faults.py`), so it holds when tests run as root."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from faults import failing_writes
from outputs import finished_report, finished_run, leftovers, snapshot

from sdmtool.atomic import atomic_open, atomic_write_bytes, write_together
from sdmtool.cli import main
from sdmtool.dataset import load_dataset
from sdmtool.errors import ResultsError

RECORDINGS = Path(__file__).parent.parent / "datasets" / "recordings" / "manipulation"
FAULTS = pytest.mark.parametrize(
    "error, says", [(errno.ENOSPC, "No space left on device"), (errno.EROFS, "Read-only file system")], ids=["ENOSPC", "EROFS"]
)


def one_error(output: str) -> str:
    assert "Traceback" not in output
    errors = [line for line in output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, output
    return errors[0]


@FAULTS
def test_ingest(tmp_path, monkeypatch, error, says):
    out = tmp_path / "datasets" / "arm"
    cli = CliRunner()
    assert cli.invoke(main, ["ingest", str(RECORDINGS / "pa10_learn"), "--kind", "manipulation", "--out", str(out)]).exit_code == 0
    before = snapshot(out)
    failing_writes(monkeypatch, tmp_path / "datasets", error, after_bytes=1000)
    result = cli.invoke(main, ["ingest", str(RECORDINGS / "pa10_noisy.bag"), "--kind", "manipulation", "--out", str(out), "--force"])
    assert result.exit_code == 1
    assert says in one_error(result.output) and str(out) in one_error(result.output)
    monkeypatch.undo()
    assert snapshot(out) == before and load_dataset(out).sequences[0].label == "pa10_learn"
    assert leftovers(tmp_path) == [] and [p.name for p in out.parent.iterdir()] == ["arm"]


@FAULTS
def test_run(tmp_path, data_dir, monkeypatch, error, says):
    recipe, out = finished_run(tmp_path, data_dir)
    cli = CliRunner()
    before = snapshot(out)
    failing_writes(monkeypatch, out, error, after_bytes=100)
    result = cli.invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1", "--force"])
    assert result.exit_code == 1
    assert says in one_error(result.output) and "cannot write there" in one_error(result.output)
    monkeypatch.undo()
    assert snapshot(out) == before and leftovers(tmp_path) == []
    again = cli.invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1"])
    assert "0 ran, 4 already done" in again.output  # the previous results are whole and still count


@FAULTS
def test_report(tmp_path, data_dir, monkeypatch, error, says):
    results, reports = finished_report(tmp_path, data_dir)
    before = snapshot(reports)
    failing_writes(monkeypatch, reports.parent, error, after_bytes=10)  # the report is staged beside its folder
    result = CliRunner().invoke(main, ["report", str(results), "--out", str(reports), "--no-plots"])
    assert result.exit_code == 1 and says in one_error(result.output)
    monkeypatch.undo()
    assert snapshot(reports) == before and leftovers(tmp_path) == []


@FAULTS
def test_the_shared_atomic_writer_keeps_the_previous_file(tmp_path, monkeypatch, error, says):
    target = tmp_path / "out" / "replay.mcap"
    atomic_write_bytes(target, b"previous")
    failing_writes(monkeypatch, tmp_path / "out", error, after_bytes=4)
    with pytest.raises(ResultsError, match=rf"^{target}: cannot write there \({says}\); the previous file, if any, is unchanged$"):
        atomic_write_bytes(target, b"a longer new content")
    with pytest.raises(OSError):
        write_together([(tmp_path / "out" / "a.npz", b"x" * 3), (target, b"new JSON")])
    monkeypatch.undo()
    assert target.read_bytes() == b"previous" and sorted(p.name for p in target.parent.iterdir()) == ["replay.mcap"]


def test_the_atomic_writer_on_every_kind_of_failure(tmp_path, monkeypatch):
    target = tmp_path / "file.bin"
    target.write_bytes(b"old")
    # The block itself raises, or is interrupted: nothing changes, no temporary file is left.
    for stop in (ValueError("the caller's own failure"), KeyboardInterrupt()):
        with pytest.raises(type(stop)), atomic_open(target) as f:
            f.write(b"half")
            raise stop
    # The flush to disk fails (a full disk may say so only here), then the rename fails.
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    with pytest.raises(OSError, match="No space"), atomic_open(target) as f:
        f.write(b"new")
    monkeypatch.setattr(os, "fsync", real_fsync)
    monkeypatch.setattr(os, "replace", lambda a, b: (_ for _ in ()).throw(OSError(errno.EXDEV, "Invalid cross-device link")))
    with pytest.raises(OSError, match="cross-device"), atomic_open(target) as f:
        f.write(b"new")
    monkeypatch.setattr(os, "replace", real_replace)
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["file.bin"]
    with atomic_open(target) as f:
        f.write(b"new")
    assert target.read_bytes() == b"new"


def test_several_files_change_together_or_not_at_all(tmp_path, monkeypatch):
    a, b = tmp_path / "case.npz", tmp_path / "case.json"
    write_together([(a, b"arrays 1"), (b, b"json 1")])
    real_fsync = os.fsync
    calls = []

    def second_fails(fd):
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", second_fails)
    with pytest.raises(OSError):
        write_together([(a, b"arrays 2"), (b, b"json 2")])  # the arrays were staged in full, the JSON not
    monkeypatch.undo()
    assert (a.read_bytes(), b.read_bytes()) == (b"arrays 1", b"json 1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["case.json", "case.npz"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders; the injected failures above cover it")
def test_a_really_read_only_results_folder(tmp_path, data_dir):
    recipe, out = finished_run(tmp_path, data_dir)
    before = snapshot(out)
    for folder in [out, *out.iterdir()]:
        folder.chmod(0o555)
    try:
        result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(out), "-q", "-j", "1", "--force"])
    finally:
        for folder in [out, *out.iterdir()]:
            folder.chmod(0o755)
    assert result.exit_code == 1 and "Permission denied" in one_error(result.output)
    assert snapshot(out) == before


def test_saved_memories_keep_the_previous_file_when_the_disk_is_full(tmp_path, monkeypatch):
    from sdmtool.memory import SDM

    path = tmp_path / "m" / "memory.sdm"
    memory = SDM(storage="bits", item_width=64, radius=3, placement="reallocation")
    memory.write(np.ones(64, dtype=np.uint8))
    memory.save(path)
    before = path.read_bytes()
    memory.write(np.zeros(64, dtype=np.uint8))
    failing_writes(monkeypatch, path.parent, errno.ENOSPC, after_bytes=20)
    with pytest.raises(OSError, match="No space left"):
        memory.save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before and [p.name for p in path.parent.iterdir()] == ["memory.sdm"]
