"""Progress bars on the long steps (issue 39): `simulate`, `ingest`, `run` and `report` each show a
bar on a terminal, and none under `--quiet` (nor when stderr is not a terminal, as in CI).

The commands run in one Python process whose stdout and stderr are a pseudo-terminal (so tqdm sees
a terminal, as a user's shell gives it); each command is fenced by markers, and its share of the
terminal's output is checked for its bar's label and rate. Break this was seen to catch: ingest's
bar passed `disable=True` always (its label never reached the terminal).
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import select
import struct
import subprocess
import sys
import termios
import textwrap
from pathlib import Path

import numpy as np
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


NAV_RECIPE = """
name = "chunks"
dataset = {{ path = "{path}", learn = "learn", test = ["t1", "t2"] }}
layout = {{ preset = "navigation", image_size = [20, 16] }}
encoding = {{ name = "{encoding}" }}
memory = {{ radius = "dynamic", placement = "reallocation", copies = 2, seed = 1 }}
protocol = {{ name = "navigation-replay", queries = 10, seed = 1, sequence = [5], baselines = ["sad"] }}
truth = {{ source = "alignment" }}
report = {{ paper = false }}
"""


@pytest.mark.parametrize("encoding", ["nbc", "arithmetic"])
def test_learning_and_reading_a_chunk_at_a_time_change_no_number_and_say_how_far(tmp_path, monkeypatch, encoding):
    from fixtures_datasets import navigation_dataset, saved

    from sdmtool.dataset import load_dataset
    from sdmtool.experiments import progress, run_protocol
    from sdmtool.recipe.load import load_recipe

    folder = saved(navigation_dataset(frames=150), tmp_path / "nav")
    recipe = tmp_path / "r.toml"
    recipe.write_text(NAV_RECIPE.format(path=folder, encoding=encoding))
    case, dataset = load_recipe(recipe).cases[0], load_dataset(folder)
    monkeypatch.setattr(progress, "CHUNK_FRAMES", 10**6)
    whole, whole_arrays = run_protocol(case, dataset)
    records: list[dict] = []
    monkeypatch.setattr(progress, "CHUNK_FRAMES", 64)
    monkeypatch.setattr(progress, "MIN_INTERVAL_S", 0.0)
    progress.report_to(records.append)
    try:
        chunked, chunked_arrays = run_protocol(case, dataset)
    finally:
        progress.report_to(None)
    assert json.dumps(chunked, sort_keys=True, default=str) == json.dumps(whole, sort_keys=True, default=str)
    assert sorted(chunked_arrays) == sorted(whole_arrays)
    assert all(np.array_equal(chunked_arrays[k], whole_arrays[k]) for k in whole_arrays)
    # 150 frames, 64 at a time: 64, 128, 150 for learning and for each test run's read.
    by_stage = {}
    for r in records:
        by_stage.setdefault(r["stage"], []).append(r["done"])
    assert by_stage == {"learn": [64, 128, 150], "read t1": [64, 128, 150], "read t2": [64, 128, 150]}
    assert all(r["total"] == 150 for r in records)


def test_a_progress_record_reads_as_frames_rate_and_time_left(tmp_path):
    from sdmtool.experiments import progress

    assert progress.describe({"stage": "read t1", "done": 3000, "total": 10000, "seconds": 60.0}) == \
        "read t1 3,000/10,000 frames, 50/s, 2:20 left"
    assert progress.describe({"stage": "learn", "done": 0, "total": 5, "seconds": 0.0}) == "learn 0/5 frames"
    target = tmp_path / "p.json"
    progress.report_to(target)
    try:
        list(progress.chunks("learn", 10, step=4))
    finally:
        progress.report_to(None)
    assert progress.read_progress(target) == {**progress.read_progress(target), "stage": "learn", "done": 10, "total": 10}
    assert progress.read_progress(tmp_path / "missing.json") is None
