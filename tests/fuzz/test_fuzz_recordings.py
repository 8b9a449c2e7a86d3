"""Every shipped recording, truncated at many offsets and with bytes flipped, through `info` and
`ingest`: exit 0 or 1, one line, never a traceback, never a hang, never a half-written dataset."""

from __future__ import annotations

import os
import shutil
import time
from functools import cache
from pathlib import Path

from fuzzing import Tally, Worker, cli_rule, examples
from hypothesis import given
from hypothesis import strategies as st
from outputs import leftovers

SHIPPED = Path(__file__).parent.parent.parent / "datasets" / "recordings"
NAV = ["--kind", "navigation", "--image-topic", "/camera/image_raw/compressed"]
ARM = ["--kind", "manipulation"]
PANDA = ARM + ["--joints", ",".join(f"panda_joint{k}" for k in range(1, 8))]
RECORDINGS = [  # (recording, file inside it to damage, ingest options)
    ("navigation/lizard_learn", "lizard_learn.mcap", NAV),
    ("navigation/lizard_learn", "metadata.yaml", NAV),
    *[(f"navigation/lizard_{kind}{k}.bag", None, NAV) for kind in ("repeat", "robust") for k in range(1, 7)],
    ("navigation/lizard_other.mcap", None, NAV),
    ("manipulation/pa10_learn", "pa10_learn.mcap", ARM),
    ("manipulation/pa10_learn", "metadata.yaml", ARM),
    ("manipulation/pa10_noisy.bag", None, ARM),
    ("manipulation/pa10_starts_near.mcap", None, ARM),
    ("manipulation/pa10_starts_far.bag", None, ARM),
    ("panda/panda_learn", "panda_learn.mcap", PANDA),
    ("panda/panda_learn", "metadata.yaml", PANDA),
    ("panda/panda_noisy.bag", None, PANDA),
    ("panda/panda_starts_near.bag", None, PANDA),
    ("panda/panda_starts_far", "panda_starts_far.mcap", PANDA),
]


@cache
def original(path: Path) -> bytes:
    return path.read_bytes()


def damaged_copy(work: Path, recording: str, inner: str | None, blob: bytes) -> Path:
    """The recording under `work`, with `blob` in place of its damaged file (the rest linked)."""
    source = SHIPPED / recording
    target = work / source.name
    if inner is None:
        target.write_bytes(blob)
        return target
    target.mkdir()
    for f in source.iterdir():
        if f.name == inner:
            (target / f.name).write_bytes(blob)
        else:
            os.link(f, target / f.name)  # read only: a link saves copying megabytes per input
    return target


@st.composite
def damage(draw) -> tuple[str, str | None, list[str], str, bytes]:
    recording, inner, options = draw(st.sampled_from(RECORDINGS))
    data = original(SHIPPED / recording / inner if inner else SHIPPED / recording)
    if draw(st.booleans()):
        offset = draw(st.integers(0, len(data) - 1))
        return recording, inner, options, f"truncated at {offset} of {len(data)}", data[:offset]
    flips = draw(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(1, 255)), min_size=1, max_size=8, unique_by=lambda f: f[0]))
    blob = bytearray(data)
    for at, mask in flips:
        blob[at] ^= mask
    return recording, inner, options, f"bytes flipped at {sorted(at for at, _ in flips)}", bytes(blob)


def test_damaged_recordings_through_info_and_ingest(tmp_path, worker: Worker, tally: Tally):
    @examples(quick=60)
    @given(damage())
    def one(case) -> None:
        recording, inner, options, how, blob = case
        work = tmp_path / "work"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
        path = damaged_copy(work, recording, inner, blob)
        what = f"{recording}{'/' + inner if inner else ''} {how}"

        started = time.perf_counter()
        shown = worker.ask({"cli": ["info", str(path)]})
        tally.record("recordings: info", what, cli_rule(shown, {0, 1}), started, accepted=shown.exit == 0)

        started = time.perf_counter()
        out = work / "datasets" / "ds"
        outcome = worker.ask({"cli": ["ingest", str(path), *options, "--out", str(out)]})
        problem = cli_rule(outcome, {0, 1})
        if problem is None and outcome.exit == 0:
            loaded = worker.ask({"call": "sdmtool.dataset:load_dataset", "args": [str(out)]})
            if loaded.error_type is not None:
                problem = f"ingest said yes but the dataset does not load: {loaded.message}"
        elif problem is None and out.exists():
            problem = "ingest failed but left the output folder"
        if problem is None and (left := leftovers(work)):
            problem = f"temporary files left: {left}"
        tally.record("recordings: ingest", what, problem, started, accepted=outcome.exit == 0)

    one()
    tally.check("recordings")
