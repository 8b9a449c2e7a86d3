"""Saved memories (`SDM.save` / `SDM.load`) and result files (JSON and its arrays), truncated or with
bytes flipped: refused with one line, never read as if they were whole."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from fixtures_datasets import manipulation_dataset, navigation_dataset, saved
from fuzzing import Tally, Worker, cli_rule, examples, refused_rule
from hypothesis import given
from hypothesis import strategies as st
from test_runner import write_recipe

from sdmtool.memory import SDM
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner


def _memories(folder: Path) -> list[Path]:
    """One memory of each storage kind and placement, with some data written."""
    rng = np.random.default_rng(0)
    bits = rng.integers(0, 2, (20, 96), dtype=np.uint8)
    made = {
        "bits-uniform": SDM(storage="bits", item_width=96, radius=40, placement="uniform", n_locations=50, seed=1),
        "counters-reallocation": SDM(storage="counters", item_width=96, address_selection=np.arange(64), radius=10, copies=3, placement="reallocation"),
        "numbers-float": SDM(storage="numbers", item_width=12, radius=5.0, placement="reallocation", number_dtype="float64", alpha=0.5, spread=1.0),
        "numbers-uint8": SDM(storage="numbers", item_width=40, radius=30.0, placement="uniform", n_locations=30, number_dtype="uint8"),
    }
    paths = []
    for name, memory in made.items():
        items = rng.uniform(0, 9, (20, memory.item_width)) if memory.storage == "numbers" and name.endswith("float") else (
            rng.integers(0, 256, (20, memory.item_width)) if memory.storage == "numbers" else bits)
        memory.write_many(items)
        paths.append(folder / f"{name}.sdm")
        memory.save(paths[-1])
        SDM.load(paths[-1])  # whole files load
    return paths


@pytest.fixture(scope="module")
def saved_files(tmp_path_factory) -> dict[str, list[Path]]:
    root = tmp_path_factory.mktemp("fuzz-saved")
    saved(navigation_dataset(), root / "nav")
    saved(manipulation_dataset(), root / "arm")
    planned = runner.plan(load_recipe(write_recipe(root, root)), root / "results")
    assert runner.run_planned(planned, progress=False, available=None).ok
    return {"memory": _memories(root), "json": [p.path for p in planned], "npz": [p.path.with_suffix(".npz") for p in planned]}


@st.composite
def damaged(draw, files: list[Path]) -> tuple[Path, str, bytes]:
    source = draw(st.sampled_from(files))
    data = source.read_bytes()
    if draw(st.booleans()):
        offset = draw(st.integers(0, len(data) - 1))
        return source, f"{source.name} truncated at {offset} of {len(data)}", data[:offset]
    blob = bytearray(data)
    flips = draw(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(1, 255)), min_size=1, max_size=4, unique_by=lambda f: f[0]))
    for at, mask in flips:
        blob[at] ^= mask
    return source, f"{source.name} bytes flipped at {sorted(at for at, _ in flips)}", bytes(blob)


def test_damaged_memories_are_refused(tmp_path, saved_files, worker: Worker, tally: Tally):
    @examples(quick=40)
    @given(damaged(saved_files["memory"]))
    def one(case) -> None:
        _, what, blob = case
        path = tmp_path / "memory.sdm"
        path.write_bytes(blob)
        started = time.perf_counter()
        outcome = worker.ask({"call": "sdmtool.memory:SDM.load", "args": [str(path)]})
        tally.record("memories: SDM.load", what, refused_rule(outcome, "sdmtool.errors.MemoryFileError"), started)

    one()
    tally.check("memories")


def test_damaged_result_files_are_refused(tmp_path, saved_files, worker: Worker, tally: Tally):
    @examples(quick=30)
    @given(damaged(saved_files["json"]))
    def one(case) -> None:
        source, what, blob = case
        folder = tmp_path / "results"
        folder.mkdir(exist_ok=True)
        path = folder / source.name
        path.write_bytes(blob)
        (folder / source.with_suffix(".npz").name).write_bytes(source.with_suffix(".npz").read_bytes())
        out = tmp_path / "report"
        started = time.perf_counter()
        outcome = worker.ask({"cli": ["report", str(path), "--out", str(out), "--no-plots"]})
        problem = cli_rule(outcome, {1})  # every damaged result is refused, in one line
        if problem is None and out.exists():
            problem = "a refused report wrote files"
        tally.record("results: report", what, problem, started)

    one()
    tally.check("results: report")


def test_damaged_result_arrays_are_refused(tmp_path, saved_files, worker: Worker, tally: Tally):
    @examples(quick=30)
    @given(damaged(saved_files["npz"]))
    def one(case) -> None:
        source, what, blob = case
        folder = tmp_path / "results"
        folder.mkdir(exist_ok=True)
        json_path = folder / source.with_suffix(".json").name
        json_path.write_bytes(source.with_suffix(".json").read_bytes())
        (folder / source.name).write_bytes(blob)
        started = time.perf_counter()
        outcome = worker.ask({"call": "fuzzing:arrays_of", "args": [str(json_path)]})
        tally.record("results: arrays", what, refused_rule(outcome, "sdmtool.errors.ResultsError"), started)

    one()
    tally.check("results: arrays")
