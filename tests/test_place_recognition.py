"""Ground truth and baselines beside the SDM's navigation reads, end to end: a `[truth]` recipe
scores the memory's reads, its sequence read and the baselines on the same frames; the report
shows them, and a recipe of one's own route (report.paper = false) gets no Table IV."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import navigation_dataset, saved, write_recipe_file

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, load_dataset
from sdmtool.experiments.place_recognition import sdm_ranking
from sdmtool.results.files import load_results

RECIPE = """
name = "places"
[dataset]
path = "{path}"
learn = "learn"
test = ["t1", "t2"]
[layout]
preset = "navigation"
image_size = [20, 16]
[encoding]
name = "{encoding}"
[memory]
placement = "reallocation"
copies = 1
seed = 1
[protocol]
name = "navigation-replay"
queries = 6
sequence = [3]
baselines = ["sad", "patch-sad", "seqslam-10", "code-nn"]
[truth]
source = "{source}"
metres = 0.05
frames = {frames}
[report]
paper = false
"""


def with_poses(dataset: Dataset, shift: int = 0) -> Dataset:
    """Poses along a straight line, 0.1 m apart; the test runs' frame i stands where learnt frame
    i + shift stood (shift 0: the same places)."""
    out = []
    for k, seq in enumerate(dataset.sequences):
        n = len(seq)
        pose = np.zeros((n, 6))
        pose[:, 0] = 0.1 * (np.arange(n) + (shift if k else 0))
        out.append(Sequence(seq.label, {**seq.fields, "pose": pose}))
    return Dataset(dataset.kind, out)


def test_sdm_ranking_puts_the_read_first_then_nearest_places_once() -> None:
    # Four locations: two copies of place 0, then places 1 and 2.
    places = np.array([0, 0, 1, 2])
    distances = np.array([[1, 2, 3, 0], [5, 1, 0, 9]])
    ranked = sdm_ranking(distances, places, first=np.array([2, 1]), n=4)
    # Row 0: the read says 2; nearest locations 3 (place 2, seen), 0 and 1 (place 0), 2 (place 1).
    # Row 1: the read says 1; nearest 2 (place 1, seen), 1 and 0 (place 0), 3 (place 2).
    assert ranked.tolist() == [[2, 0, 1, -1], [1, 0, 2, -1]]
    # Never-written locations (-1) never enter the ranking.
    assert sdm_ranking(distances, np.array([0, -1, -1, 2]), first=np.array([0, 0]), n=3).tolist() == [[0, 2, -1], [0, 2, -1]]


def test_sdm_ranking_breaks_ties_by_lower_index_as_a_full_stable_sort_does() -> None:
    # Distances of 0, 1 or 2 over 3,000 locations (ten copies of 300 places): most ranks are ties,
    # and a partition on the values alone picks among them by numpy's SIMD path, which differs
    # between CPUs (recall@10 moved in the third decimal from an AVX-512 CPU to an AVX2 one).
    places = np.arange(3000) % 300
    distances = np.random.default_rng(0).integers(0, 3, size=(40, 3000))
    ranked = sdm_ranking(distances, places, first=np.full(40, -1), n=10)
    for row, got in zip(distances, ranked, strict=True):
        expected = list(dict.fromkeys(places[np.argsort(row, kind="stable")].tolist()))[:9]
        assert got.tolist() == [-1, *expected]
    # Never-written locations sort after every written one, also among integer distances.
    assert sdm_ranking(np.array([[0, 0, 5]]), np.array([-1, 1, 2]), first=np.array([2]), n=3).tolist() == [[2, 1, -1]]


@pytest.fixture()
def route(tmp_path: Path) -> Path:
    return saved(with_poses(navigation_dataset(frames=14, seed=3)), tmp_path / "route")


def _run(tmp_path: Path, recipe_text: str) -> dict:
    recipe = write_recipe_file(tmp_path, recipe_text)
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "--quiet"])
    assert result.exit_code == 0, result.output
    [path] = sorted((tmp_path / "results" / "places").glob("*.json"))
    return json.loads(path.read_text())


def test_every_method_is_scored_against_the_truth_as_an_independent_count(tmp_path: Path, route: Path) -> None:
    record = _run(tmp_path, RECIPE.format(path=route, encoding="sum-code", source="poses", frames=0))
    loc = record["metrics"]["localisation"]
    assert set(loc["methods"]) == {"sdm", "sdm-closest", "sequence-3", "sad", "patch-sad", "seqslam-10", "code-nn"}
    # The poses put test frame i at learnt frame i (0.05 m tolerance): recall@1 of the read is the
    # share of frames whose predicted index is i, counted here from the saved predictions.
    [result] = load_results([tmp_path / "results" / "places"])
    a = result.arrays()
    predicted = np.concatenate([a["predicted_index/t1"], a["predicted_index/t2"]])
    expected = np.mean(predicted == np.concatenate([np.arange(14), np.arange(14)]))
    assert loc["methods"]["sdm"]["recall@1"] == pytest.approx(expected)
    # SAD nearest neighbour, by plain numpy on the dataset's frames.
    ds = load_dataset(route)
    learnt = ds.sequences[0].fields["image"].astype(np.int64)
    hits = []
    for seq in ds.sequences[1:]:
        d = np.abs(seq.fields["image"].astype(np.int64)[:, None] - learnt[None]).sum(axis=(2, 3))
        hits += list(np.argmin(d, axis=1) == np.arange(len(seq)))
    assert loc["methods"]["sad"]["recall@1"] == pytest.approx(np.mean(hits))
    assert loc["methods"]["sad"]["n_queries"] == 28
    assert loc["tolerance_frames"] == 0
    # Per run, and the precision-recall curves of each method for the figure.
    assert set(loc["per_run"]) == {"t1", "t2"}
    assert "pr_recall/sequence-3" in a and "pr_precision/sad" in a


def test_a_tolerance_counts_matches_within_k_frames(tmp_path: Path) -> None:
    # Test frames stand one learnt frame further on: with K = 0 a right answer is i + 1, and a
    # read of i is wrong; with K = 1 it is right.
    route = saved(with_poses(navigation_dataset(frames=14, seed=3), shift=1), tmp_path / "route")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    strict = _run(tmp_path / "a", RECIPE.format(path=route, encoding="nbc", source="poses", frames=0))
    loose = _run(tmp_path / "b", RECIPE.format(path=route, encoding="nbc", source="poses", frames=1))
    s, lo = strict["metrics"]["localisation"]["methods"], loose["metrics"]["localisation"]["methods"]
    # The frames are the same views as learnt frames i (not i + 1): SAD finds i, wrong at K = 0.
    assert s["sad"]["recall@1"] < 0.2
    assert lo["sad"]["recall@1"] > 0.8
    assert lo["sad"]["chance"] == pytest.approx(3 / 14)


def test_the_report_shows_the_methods_and_no_table_iv_for_a_users_recipe(tmp_path: Path, route: Path) -> None:
    _run(tmp_path, RECIPE.format(path=route, encoding="nbc", source="alignment", frames=0))
    out = tmp_path / "report"
    result = CliRunner().invoke(main, ["report", str(tmp_path / "results" / "places"), "--out", str(out), "--format", "md,csv"])
    assert result.exit_code == 0, result.output
    names = {p.name for p in out.iterdir()}
    assert "localisation.md" in names and "localisation_pr_1.png" in names
    assert "results.md" in names  # the recipe's own figures
    assert not names & {"table4.md", "findings.md", "agreement.md"}  # nothing set beside the paper
    table = (out / "localisation.md").read_text()
    for row in ("SDM read (bitwise, 1 copy)", "SDM closest location (bitwise, 1 copy)",
                "SDM sequence read, 3 frames (bitwise, 1 copy)", "nearest neighbour, SAD", "SeqSLAM, 10 frames",
                "nearest neighbour on the memory's codes (bitwise)"):
        assert row in table


@pytest.mark.parametrize(("change", "expected"), [
    ('[truth]\nsource = "poses"', "truth.source: \"poses\" needs the dataset's pose field"),
    ('baselines = ["sad"]', "expected a [truth] table"),
    ('sequence = [0]', "protocol.sequence: expected lengths from 1 to 1000"),
])
def test_truth_recipe_errors_are_one_line_exit_2(tmp_path: Path, change: str, expected: str) -> None:
    no_poses = saved(navigation_dataset(frames=8), tmp_path / "plain")
    text = f"""name = "places"
[dataset]
path = "{no_poses}"
learn = "learn"
[layout]
preset = "navigation"
image_size = [20, 16]
[encoding]
name = "nbc"
[protocol]
name = "navigation-replay"
{change if not change.startswith("[") else ""}
{change if change.startswith("[") else ""}
"""
    recipe = write_recipe_file(tmp_path, text)
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results")])
    assert result.exit_code == 2, result.output
    assert expected in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "results" / "places").exists()
