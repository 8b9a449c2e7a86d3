"""`make reproduce` builds every report in a staging folder and swaps the finished tree into
reports/ at the end (issue 35): stopped part way, by a failed report or by Ctrl-C, it leaves the
shipped reports/ as they were; the next whole run replaces them, keeping reports/README.md.

The Makefile's own rules run here, in a copy of the repository's layout, with SDM pointed at a
fake sdmtool (a shell script) that writes one file per report, fails at one, or waits at one to be
interrupted; a second or so per run.

Break this was seen to catch: the reproduce target removing reports/ before it runs anything (the
`find reports ... -exec rm -rf` it had), and the report rules writing into reports/ directly.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The Makefile's own list of reports, beside `main` (read from it: a report added there is tested too).
REPORTS = next(line.split(":=", 1)[1].split() for line in (ROOT / "Makefile").read_text().splitlines()
               if line.startswith("REPORTS :="))
REPORTS = [name for name in REPORTS if name != "main"]
MAIN = "results/table4 results/table4_arena results/replay results/robustness"

# `report RESULTS... --out DIR`: DIR/report.md naming its results; it fails (exit 1) at the report of
# results/$FAIL_AT, or touches $WAITING and sleeps at the report of results/$WAIT_AT. Anything else
# (simulate, ingest, run) succeeds and writes nothing.
FAKE = r"""#!/bin/sh
[ "$1" = report ] || exit 0
shift
out=""; inputs=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift ;;
    --format) shift ;;
    *) inputs="$inputs $1" ;;
  esac
  shift
done
case "$inputs " in *" results/$FAIL_AT "*) echo "fake sdmtool: the report of $FAIL_AT fails" >&2; exit 1 ;; esac
case "$inputs " in *" results/$WAIT_AT "*) touch "$WAITING"; sleep 30 ;; esac
mkdir -p "$out" && echo "new:$inputs" > "$out/report.md"
"""

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs GNU make")


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    """The Makefile in a tree of its own: an environment that counts as built, the shipped reports."""
    tree = tmp_path / "repo"
    tree.mkdir()
    shutil.copy(ROOT / "Makefile", tree / "Makefile")
    for name in ("pyproject.toml", "constraints.txt"):
        (tree / name).write_text("")
    stamp = tree / ".venv" / ".installed"
    stamp.parent.mkdir()
    stamp.write_text("")
    later = time.time() + 60
    os.utime(stamp, (later, later))  # newer than its prerequisites: `venv` has nothing to do
    fake = tmp_path / "sdmtool"
    fake.write_text(FAKE)
    fake.chmod(0o755)
    reports = tree / "reports"
    (reports / "panda").mkdir(parents=True)
    (reports / "README.md").write_text("the shipped README\n")
    (reports / "table4.md").write_text("shipped table4\n")
    (reports / "panda" / "table4.md").write_text("shipped panda\n")
    return tree


def tree_of(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def reproduce(tree: Path, *, wait: bool = False, **env: str) -> subprocess.Popen:
    clean = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL", "MAKEOVERRIDES")}
    clean.update(env, WAITING=str(tree.parent / "waiting"))
    command = ["make", "--no-print-directory", "reproduce", f"SDM={tree.parent / 'sdmtool'}", "REPRODUCE_JOBS=2"]
    # SIGINT as a terminal's foreground job has it: a shell ignores it in what it starts in the
    # background (`... &`), and make keeps an inherited ignore, so a suite started that way never
    # saw make stop.
    return subprocess.Popen(command, cwd=tree, env=clean, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, preexec_fn=_default_sigint)


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def finished(process: subprocess.Popen) -> tuple[int, str]:
    output, _ = process.communicate(timeout=60)
    return process.returncode, output


def test_a_report_that_fails_part_way_leaves_the_shipped_reports_then_a_whole_run_replaces_them(checkout):
    shipped = tree_of(checkout / "reports")
    code, output = finished(reproduce(checkout, FAIL_AT="panda"))
    assert code != 0 and "the report of panda fails" in output, output
    assert tree_of(checkout / "reports") == shipped  # nothing removed, nothing half-written
    assert (checkout / ".reproduce" / "reports" / "drive" / "report.md").is_file()  # it had got part way

    code, output = finished(reproduce(checkout))
    assert code == 0, output
    assert tree_of(checkout / "reports") == {
        "README.md": b"the shipped README\n",  # kept
        "report.md": f"new: {MAIN}\n".encode(),  # `main`: reports/ itself
        **{f"{name}/report.md": f"new: results/{name}\n".encode() for name in REPORTS},
    }
    assert not (checkout / ".reproduce").exists()  # the staging folder and the previous reports are gone


def test_ctrl_c_part_way_leaves_the_shipped_reports(checkout):
    shipped = tree_of(checkout / "reports")
    process = reproduce(checkout, WAIT_AT="family")
    waiting = checkout.parent / "waiting"
    deadline = time.monotonic() + 30
    while not waiting.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert waiting.exists(), process.communicate()[0]
    os.killpg(process.pid, signal.SIGINT)  # what Ctrl-C sends the terminal's foreground group
    code, output = finished(process)
    assert code != 0, output
    assert tree_of(checkout / "reports") == shipped
