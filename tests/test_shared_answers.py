"""Baseline answers shared by the workers of one run (experiments/shared_answers.py): computed by
one process, read by the others, the same numbers; and the runner gives its pool workers a folder
for them and removes it at the end."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import time
from pathlib import Path

import numpy as np
import pytest
from fixtures_datasets import navigation_dataset, saved, write_recipe_file
from test_baseline_cache import RECIPE, _runs, _same, with_poses

from sdmtool.experiments import place_recognition as pr
from sdmtool.experiments import shared_answers
from sdmtool.recipe.load import load_recipe
from sdmtool.runs import runner

METHODS = ("sad", "patch-sad", "seqslam-10", "code-nn")


@pytest.fixture(autouse=True)
def nothing_shared():
    pr.clear_baseline_cache()
    yield
    shared_answers.share_in(None)
    pr.clear_baseline_cache()


def test_a_second_process_reads_the_answers_the_first_computed(tmp_path: Path, monkeypatch) -> None:
    learnt, test, codes_l, codes_t = _runs(0)
    fresh = {m: pr.baseline_answers(m, learnt, test, codes_l, codes_t, False) for m in METHODS}
    calls = [0]
    sad = pr.sad_matrix

    def counted(*args, **kwargs):
        calls[0] += 1
        return sad(*args, **kwargs)

    monkeypatch.setattr(pr, "sad_matrix", counted)
    shared_answers.share_in(tmp_path)
    first = pr.route_baselines(METHODS, learnt, test, codes_l, codes_t, False)
    assert calls[0] == 2  # the SAD and the patch-normalised SAD
    assert len(list(tmp_path.glob("*.npz"))) == len(METHODS)
    pr.clear_baseline_cache()  # as a fresh worker process: nothing in memory
    second = pr.route_baselines(METHODS, learnt, test, codes_l, codes_t, False)
    assert calls[0] == 2  # every answer read from the folder
    _same(first, fresh)
    _same(second, fresh)
    # Without the folder a fresh process computes its own.
    shared_answers.share_in(None)
    pr.clear_baseline_cache()
    _same(pr.route_baselines(METHODS, learnt, test, codes_l, codes_t, False), fresh)
    assert calls[0] == 4


def _slow_answer(folder: str, log: str) -> list:
    """In a worker process: the answer for one key, computed slowly (each computation logged)."""
    shared_answers.share_in(folder)

    def compute():
        with open(log, "a") as f:
            f.write("computed\n")
        time.sleep(0.5)  # the other process asks meanwhile
        return np.arange(6).reshape(2, 3), np.array([0.5, 1.5])

    ranked, best = shared_answers.computed_once("key", compute)
    return [ranked.tolist(), best.tolist()]


def test_two_processes_asking_at_once_compute_it_once(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    folder = tmp_path / "shared"
    folder.mkdir()
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        answers = pool.starmap(_slow_answer, [(str(folder), str(log))] * 2)
    assert log.read_text().splitlines() == ["computed"]
    assert answers[0] == answers[1] == [[[0, 1, 2], [3, 4, 5]], [0.5, 1.5]]


def test_a_missing_or_damaged_folder_entry_is_computed(tmp_path: Path) -> None:
    def compute():
        return np.array([[1]]), np.array([2.0])

    shared_answers.share_in(tmp_path / "gone")  # a cluster worker on another host: no such folder
    assert shared_answers.computed_once("k", compute)[1].tolist() == [2.0]
    assert not (tmp_path / "gone").exists()
    shared_answers.share_in(tmp_path)
    (tmp_path / "k.npz").write_bytes(b"half a file")
    assert shared_answers.computed_once("k", compute)[0].tolist() == [[1]]
    with np.load(tmp_path / "k.npz") as z:  # written whole this time
        assert z["best"].tolist() == [2.0]


def test_the_runner_gives_pool_workers_a_folder_and_removes_it(tmp_path: Path) -> None:
    route = saved(with_poses(navigation_dataset(frames=14, seed=3)), tmp_path / "route")
    recipe = load_recipe(write_recipe_file(tmp_path, RECIPE.format(path=route)))
    planned = runner.plan(recipe, tmp_path / "results")
    seen = []

    class Recording(cf.Executor):  # a pool to the runner; the cases run here, one at a time
        def submit(self, fn, payload):
            pr.clear_baseline_cache()  # each case as if in a worker of its own
            future: cf.Future = cf.Future()
            future.set_result(fn(payload))
            folder = payload["shared_folder"]
            seen.append((folder, sorted(p.name for p in Path(folder).glob("*.npz"))))
            return future

    @contextlib.contextmanager
    def pool(workers: int):
        yield Recording()

    summary = runner.run_planned(planned, executor_factory=pool, progress=False)
    assert summary.ok and len(summary.ran) == 2
    (folder,) = {f for f, _ in seen}
    assert len(seen[0][1]) == 2 * len(METHODS)  # two test runs, every method's answer
    assert seen[1][1] == seen[0][1]  # the second case read them
    assert not Path(folder).exists()  # removed with the run
    # The cases' numbers are those of a run in one process.
    pr.clear_baseline_cache()
    inline = runner.run_planned(runner.plan(recipe, tmp_path / "inline"), jobs=1, progress=False)
    for name, record in summary.results.items():
        assert record["metrics"]["localisation"] == inline.results[name]["metrics"]["localisation"]
