"""Progress bars on the long steps (issue 39): `simulate`, `ingest`, `run` and `report` each show a
bar on a terminal, and none under `--quiet` (nor when stderr is not a terminal, as in CI).

The commands run in one Python process whose stdout and stderr are a pseudo-terminal (so tqdm sees
a terminal, as a user's shell gives it); each command is fenced by markers, and its share of the
terminal's output is checked for its bar's label and rate. Break this was seen to catch: ingest's
bar passed `disable=True` always (its label never reached the terminal).
"""

from __future__ import annotations

import fcntl
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="needs a pseudo-terminal")

SCRIPT = textwrap.dedent("""
    import sys
    from sdmtool.cli import main
    out = sys.argv[1]
    recipe = out + "/r.toml"
    open(recipe, "w").write('''name = "bars"
    dataset = { path = "ds", learn = "hall12_learn", test = ["hall12_same"] }
    layout = { preset = "navigation", image_size = [24, 20] }
    encoding = { name = "nbc" }
    memory = { radius = "dynamic", seed = 1 }
    protocol = { name = "navigation-replay", queries = 5, seed = 1 }
    report = { paper = false }
    ''')
    quiet = ["-q"] if sys.argv[2] == "quiet" else []
    commands = {
        "simulate": ["simulate", "navigation", "--frames", "12", "--camera", "24x20", "--out", out + "/rec", *quiet],
        "ingest": ["ingest", out + "/rec/hall12_learn.mcap", out + "/rec/hall12_same.mcap", "--kind", "navigation",
                   "--size", "24x20", "--out", out + "/ds", *quiet],
        "run": ["run", recipe, "--out", out + "/results", *quiet],
        "report": ["report", out + "/results/bars", "--out", out + "/report", "--no-plots", *quiet],
    }
    for name, args in commands.items():
        print("@@start " + name, flush=True)
        main(args, standalone_mode=False)
        sys.stderr.flush()
        print("@@end " + name, flush=True)
""")
# What each bar shows on the terminal: its label, then tqdm's counts (the rate once it has one).
LABELS = {"simulate": "simulate hall12_learn.mcap:", "ingest": "ingest hall12_learn.mcap:", "run": "cases:", "report": "report:"}


def _on_a_terminal(tmp_path: Path, mode: str) -> dict[str, str]:
    """Each command's terminal output, the commands run in one process on a pseudo-terminal."""
    out = tmp_path / mode
    out.mkdir()
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))  # a terminal of 160 columns
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "TQDM_DISABLE")}
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(out), mode], stdin=slave, stdout=slave, stderr=slave,
                            env=env, close_fds=True)
    os.close(slave)
    chunks = []
    while True:
        ready, _, _ = select.select([master], [], [], 120)
        if not ready:
            proc.kill()
            break
        try:
            data = os.read(master, 65536)
        except OSError:  # the other end closed: the process is done
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert proc.wait(timeout=60) == 0, b"".join(chunks).decode(errors="replace")[-3000:]
    text = b"".join(chunks).decode(errors="replace")
    return {name: text.split(f"@@start {name}", 1)[1].split(f"@@end {name}", 1)[0] for name in LABELS}


def test_each_long_step_shows_a_bar_on_a_terminal_and_none_under_quiet(tmp_path):
    shown = _on_a_terminal(tmp_path, "bars")
    for name, label in LABELS.items():
        assert label in shown[name], (name, shown[name][-500:])
        assert "%|" in shown[name], (name, shown[name][-500:])  # tqdm's bar itself
    assert "frame/s" in shown["simulate"] or "s/frame" in shown["simulate"]
    assert "msg/s" in shown["ingest"] or "s/msg" in shown["ingest"]
    quiet = _on_a_terminal(tmp_path, "quiet")
    for name, label in LABELS.items():
        assert label not in quiet[name] and "%|" not in quiet[name], (name, quiet[name][-500:])
