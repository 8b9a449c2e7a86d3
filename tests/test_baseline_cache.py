"""The baselines' per-process cache (experiments/place_recognition.py, `route_baselines`): the cases
of one route share the baselines' answers, the same numbers as computed afresh, and the key is the
content compared, so another dataset (or other codes for code-nn) never reuses an answer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import navigation_dataset, saved, write_recipe_file

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence
from sdmtool.experiments import place_recognition as pr

METHODS = ("sad", "patch-sad", "seqslam-10", "seqslam-30", "code-nn")

RECIPE = """
name = "cached"
[dataset]
path = "{path}"
learn = "learn"
test = ["t1", "t2"]
[layout]
preset = "navigation"
image_size = [20, 16]
[encoding]
name = "nbc"
[sweep]
"memory.copies" = [1, 3]
[memory]
seed = 1
[protocol]
name = "navigation-replay"
queries = 6
predict = "closest"
sequence = [3]
baselines = ["sad", "patch-sad", "seqslam-10", "code-nn"]
[truth]
source = "poses"
metres = 0.05
[report]
paper = false
"""


def with_poses(dataset: Dataset) -> Dataset:
    out = []
    for seq in dataset.sequences:
        pose = np.zeros((len(seq), 6))
        pose[:, 0] = 0.1 * np.arange(len(seq))
        out.append(Sequence(seq.label, {**seq.fields, "pose": pose}))
    return Dataset(dataset.kind, out)


@pytest.fixture(autouse=True)
def empty_cache():
    pr.clear_baseline_cache()
    yield
    pr.clear_baseline_cache()


@pytest.fixture()
def computed(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the difference matrices route_baselines computes (every baseline needs one)."""
    calls = [0]
    sad, hamming = pr.sad_matrix, pr.hamming_matrix

    def counted(fn):
        def wrapper(*args, **kwargs):
            calls[0] += 1
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(pr, "sad_matrix", counted(sad))
    monkeypatch.setattr(pr, "hamming_matrix", counted(hamming))
    return calls


def _runs(seed: int) -> tuple[Sequence, Sequence, np.ndarray, np.ndarray]:
    ds = navigation_dataset(frames=40, seed=seed)
    learnt, test = ds.sequences[0], ds.sequences[1]
    rng = np.random.default_rng(seed)
    return learnt, test, rng.integers(0, 2, (40, 96), dtype=np.uint8), rng.integers(0, 2, (40, 96), dtype=np.uint8)


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for method in a:
        for x, y in zip(a[method], b[method], strict=True):
            assert x.dtype == y.dtype and np.array_equal(x, y), method


def test_cached_answers_are_the_fresh_ones_and_computed_once(computed: list[int]) -> None:
    learnt, test, codes_l, codes_t = _runs(0)
    fresh = {m: pr.baseline_answers(m, learnt, test, codes_l, codes_t, False) for m in METHODS}
    computed[0] = 0
    first = pr.route_baselines(METHODS, learnt, test, codes_l, codes_t, False)
    # One SAD, one patch-normalised SAD for patch-sad and both SeqSLAMs, one Hamming matrix.
    assert computed[0] == 3
    _same(first, fresh)
    again = pr.route_baselines(METHODS, learnt, test, codes_l, codes_t, False)
    assert computed[0] == 3  # all five from the cache
    _same(again, fresh)
    # A caller changing its answer changes no cached one.
    again["sad"][0][:] = -7
    _same(pr.route_baselines(["sad"], learnt, test, codes_l, codes_t, False), {"sad": fresh["sad"]})


def test_another_dataset_or_other_codes_are_computed_afresh(computed: list[int]) -> None:
    learnt, test, codes_l, codes_t = _runs(0)
    pr.route_baselines(METHODS, learnt, test, codes_l, codes_t, False)
    before = computed[0]
    # One pixel of one test frame changed: every image baseline is computed again, and right.
    image = test.fields["image"].copy()
    image[5, 3, 4] ^= 1
    other = Sequence(test.label, {**test.fields, "image": image})
    got = pr.route_baselines(["sad", "seqslam-10"], learnt, other, codes_l, codes_t, False)
    assert computed[0] == before + 2
    _same(got, {m: pr.baseline_answers(m, learnt, other, codes_l, codes_t, False) for m in ("sad", "seqslam-10")})
    # The same frames with other codes: code-nn is computed again, the image baselines are not.
    before = computed[0]
    flipped = codes_t.copy()
    flipped[0, 0] ^= 1
    got = pr.route_baselines(["sad", "code-nn"], learnt, test, codes_l, flipped, False)
    assert computed[0] == before + 1
    _same(got, {m: pr.baseline_answers(m, learnt, test, codes_l, flipped, False) for m in ("sad", "code-nn")})
    # Numbers (arithmetic) codes key apart from the bits codes of the same values.
    got = pr.route_baselines(["code-nn"], learnt, test, codes_l, codes_t, True)
    _same(got, {"code-nn": pr.baseline_answers("code-nn", learnt, test, codes_l, codes_t, True)})


def test_two_cases_on_one_route_give_the_uncached_baseline_numbers(tmp_path: Path, computed: list[int]) -> None:
    # Two cases (copies 1 and 3) run in this process one after the other: the second takes the
    # baselines from the cache, and its numbers are those of the first and of a run without it.
    route = saved(with_poses(navigation_dataset(frames=14, seed=3)), tmp_path / "route")
    recipe = write_recipe_file(tmp_path, RECIPE.format(path=route))

    def baselines(out: str) -> list[dict]:
        result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / out), "--quiet", "-j", "1"])
        assert result.exit_code == 0, result.output
        records = [json.loads(p.read_text())["metrics"]["localisation"]
                   for p in sorted((tmp_path / out / "cached").glob("*.json"))]
        assert len(records) == 2
        return [{k: v for k, v in r["methods"].items() if k in METHODS} | {"per_run": {
            run: {k: v for k, v in m.items() if k in METHODS} for run, m in r["per_run"].items()}}
            for r in records]

    cached = baselines("cached")
    assert computed[0] == 2 * 3  # two test runs, three matrices each: once for both cases
    assert cached[0] == cached[1]
    pr.clear_baseline_cache()
    # Without the cache: each case computes its own (the cache emptied before every case).
    original = pr.route_baselines

    def uncached(*args, **kwargs):
        pr.clear_baseline_cache()
        return original(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pr, "route_baselines", uncached)
        fresh = baselines("fresh")
    assert computed[0] == 2 * 3 + 2 * 2 * 3
    assert fresh == cached
