"""`layout.patch_normalise`: the navigation image addresses the memory patch-normalised (SeqSLAM's
frames, as grey levels), so a change of the light's level and contrast leaves the address alone;
and on the shipped other-conditions route the memory's own sequence read then localises at least
0.9 as well as SeqSLAM (issue 38's figure), far better than its single-frame read."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import navigation_dataset, saved, write_recipe_file

from sdmtool.cli import main
from sdmtool.dataset import ingest
from sdmtool.dataset.preprocess import PATCH_GREY_SCALE, patch_normalised_grey
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import load_recipe

ROOT = Path(__file__).resolve().parents[1]
CONDITIONS = ROOT / "datasets" / "recordings" / "conditions"

RECIPE = """
name = "patched"
[dataset]
path = "{path}"
learn = "arena_learn"
test = ["arena_other"]
[layout]
preset = "navigation"
image_size = [{width}, {height}]
patch_normalise = {patch}
[encoding]
name = "{encoding}"
[memory]
placement = "reallocation"
copies = 1
seed = 1
[protocol]
name = "navigation-replay"
queries = 10
sequence = [10]
baselines = ["seqslam-10"]
[truth]
source = "poses"
metres = 0.1
degrees = 30
[report]
paper = false
"""


def test_patch_normalised_grey_by_hand():
    # One 2 x 2 patch of 0, 0, 10, 10: mean 5, sd 5, so z = -1, -1, 1, 1 -> 128 -/+ 40.
    frame = np.array([[[0, 10], [0, 10]]], dtype=np.uint8)
    assert patch_normalised_grey(frame, patch=2).tolist() == [[[88, 168], [88, 168]]]
    assert PATCH_GREY_SCALE == 40.0
    # Far outside +-3.2 sd is clipped to the byte; a flat patch is mid grey.
    spike = np.zeros((1, 8, 8), np.uint8)
    spike[0, 0, 0] = 255
    assert patch_normalised_grey(spike)[0, 0, 0] == 255
    assert patch_normalised_grey(np.full((1, 8, 8), 7, np.uint8)).tolist() == [[[128] * 8] * 8]


def _case(tmp_path: Path, patch: int, encoding: str = "sum-code"):
    dataset = tmp_path / "tiny"
    if not dataset.exists():
        saved(navigation_dataset(frames=12, size=(16, 16)), dataset)
    text = RECIPE.format(path=dataset, width=16, height=16, patch=patch, encoding=encoding).replace(
        '"arena_learn"', '"learn"').replace('["arena_other"]', '["t1"]').replace('source = "poses"', 'source = "alignment"')
    return load_recipe(write_recipe_file(tmp_path, text, f"{encoding}{patch}.toml")).cases[0]


@pytest.mark.parametrize("encoding", ["nbc", "sum-code", "arithmetic"])
def test_a_change_of_light_level_and_contrast_leaves_the_patched_address_alone(tmp_path, encoding):
    rng = np.random.default_rng(0)
    frame = rng.integers(40, 200, size=(1, 16, 16)).astype(np.float64)
    darker = np.round(0.6 * frame + 20).astype(np.uint8)  # another exposure: gain and offset
    records = {"seq_id": np.zeros(1, np.uint32), "i": np.zeros(1, np.uint32), "timestamp": np.zeros(1, np.uint32),
               "motion": np.full(1, ord("F"), np.uint8)}
    plain, patched = build_codec(_case(tmp_path, 0, encoding)), build_codec(_case(tmp_path, 8, encoding))
    items = {name: [codec.encode({**records, "image": img}) for img in (frame.astype(np.uint8), darker)]
             for name, codec in (("plain", plain), ("patched", patched))}
    address = patched.address_selection

    def differ(a: np.ndarray, b: np.ndarray) -> int:  # the memory's metric: Hamming, or L1 over numbers
        return int(np.abs(a[0, address].astype(np.int64) - b[0, address].astype(np.int64)).sum())

    seen = {name: [codec.decode(item)["image"][0].astype(int) for item in items[name]]
            for name, codec in (("plain", plain), ("patched", patched))}
    # As stored, the image moves by tens of grey levels; patch-normalised, by a level or two of
    # rounding (the darker frame's own rounding to bytes), and far fewer address elements change.
    assert np.abs(seen["plain"][0] - seen["plain"][1]).mean() > 20
    assert np.abs(seen["patched"][0] - seen["patched"][1]).mean() < 2
    assert differ(*items["patched"]) < 0.3 * differ(*items["plain"])
    # Decoding gives the patch-normalised image back (sum-code's levels are coarser than a byte's).
    if encoding != "sum-code":
        assert np.array_equal(patched.decode(items["patched"][0])["image"][0],
                              patch_normalised_grey(frame.astype(np.uint8))[0])


def test_the_default_leaves_every_existing_hash_and_patching_makes_another_case(tmp_path, monkeypatch):
    import sdmtool.recipe.model as model_module

    hashed: list[dict] = []
    dumps = model_module.json.dumps
    monkeypatch.setattr(model_module.json, "dumps", lambda doc, **kw: hashed.append(doc) or dumps(doc, **kw))
    plain, patched = _case(tmp_path, 0), _case(tmp_path, 8)
    hashed.clear()  # loading a recipe dumps other documents too
    assert plain.digest() != patched.digest()
    # patch_normalise = 0 (the frames as stored, as before the key) hashes no key: no result reruns.
    assert "patch_normalise" not in hashed[0]["layout"] and hashed[1]["layout"]["patch_normalise"] == 8


def test_patch_normalise_is_a_navigation_key(tmp_path):
    text = RECIPE.format(path=tmp_path, width=16, height=16, patch=8, encoding="nbc").replace(
        'preset = "navigation"', 'preset = "manipulation"').replace("image_size = [16, 16]\n", "")
    result = CliRunner().invoke(main, ["run", str(write_recipe_file(tmp_path, text)), "--dry-run"])
    assert result.exit_code == 2
    assert "patch_normalise" in result.output and "navigation preset only" in result.output
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def conditions_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("conditions") / "ds"
    ingest([str(CONDITIONS / "arena_learn.mcap"), str(CONDITIONS / "arena_other.mcap")], kind="navigation", out=out)
    return out


def _recall(tmp_path: Path, dataset: Path, patch: int) -> dict[str, float]:
    text = RECIPE.format(path=dataset, width=80, height=64, patch=patch, encoding="sum-code")
    result = CliRunner().invoke(main, ["run", str(write_recipe_file(tmp_path, text, f"p{patch}.toml")),
                                       "--out", str(tmp_path / f"results{patch}"), "--quiet"])
    assert result.exit_code == 0, result.output
    [path] = (tmp_path / f"results{patch}" / "patched").glob("*.json")
    methods = json.loads(path.read_text())["metrics"]["localisation"]["methods"]
    return {name: m["recall@1"] for name, m in methods.items()}


def test_on_the_other_conditions_route_the_patched_sequence_read_matches_seqslam(tmp_path, conditions_dataset):
    plain, patched = _recall(tmp_path, conditions_dataset, 0), _recall(tmp_path, conditions_dataset, 8)
    assert plain["seqslam-10"] == patched["seqslam-10"]  # the baseline reads the frames as stored
    # As stored, another light and season keep the memory well below sequence matching ...
    assert plain["sequence-10"] < 0.9 * plain["seqslam-10"]
    # ... patch-normalised, its own sequence read reaches 0.9 of SeqSLAM's, its closest location
    # gains, and both stay far above the single-frame summed read.
    assert patched["sequence-10"] >= 0.9 * patched["seqslam-10"]
    assert patched["sdm-closest"] > plain["sdm-closest"]
    assert patched["sequence-10"] > 2 * patched["sdm"]
    # The report tells the two memories apart: the patch-normalised one has rows of its own.
    report = CliRunner().invoke(main, ["report", str(tmp_path / "results0" / "patched"), str(tmp_path / "results8" / "patched"),
                                       "--out", str(tmp_path / "report"), "--no-plots"])
    assert report.exit_code == 0, report.output
    table = (tmp_path / "report" / "localisation.md").read_text()
    assert "SDM sequence read, 10 frames (sum-code, patch-normalised 8, 1 copy)" in table
    assert "SDM sequence read, 10 frames (sum-code, 1 copy)" in table
