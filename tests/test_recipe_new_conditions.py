"""`recipe new` then `run`, with no edits, on navigation recordings of the kinds issue 36 lists, made
by the simulator: a second traversal under other conditions, a test traversal at another speed
(its frames between the learnt views), frames of another aspect, and a dataset with a run of
another route. Each gives no warning, its default read localises at least as well as SAD nearest
neighbour on the raw frames, and where the light changes its choice of patch normalisation, made
by the ground truth, lets the memory's sequence read reach 0.9 of SeqSLAM's recall."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.dataset import ingest
from sdmtool.recipe.new import sequence_velocity_range
from sdmtool.sim import conditions
from sdmtool.sim.camera import Camera
from sdmtool.sim.route_pairs import make_pair, write_pair

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "datasets" / "recordings"


def _faster(out: Path) -> list[Path]:
    # The learnt route retraced at 1.5 times the speed from half a view on: another frame rate.
    pair = make_pair(2, "same")
    spec = replace(conditions.same_spec("arena_fast"), speed_factor=1.5, start_m=0.023)
    test = replace(pair.test, spec=spec, frames=35)
    return write_pair(replace(pair, test=test, condition="fast"), out, Camera(width=120, height=96))[:2]


def _wide(out: Path) -> list[Path]:
    # A 2:1 camera (96 x 48): ingest keeps its aspect (80 x 40) and says so.
    return write_pair(make_pair(3, "same"), out, Camera(width=96, height=48))[:2]


CASES = {
    "other": lambda out: [SHIPPED / "conditions" / "arena_learn.mcap", SHIPPED / "conditions" / "arena_other.mcap"],
    "fast": _faster,
    "wide": _wide,
    "three": lambda out: [SHIPPED / "navigation" / "lizard_learn", SHIPPED / "navigation" / "lizard_repeat1.bag",
                          SHIPPED / "navigation" / "lizard_other.mcap"],
}


def recipe_new_then_run(tmp_path: Path, kind: str, recordings: list[Path]) -> tuple[str, str, list[dict]]:
    """Ingest, `recipe new`, `run` with no edits and no warning: (recipe text, recipe new's output,
    the six case records)."""
    cli = CliRunner()
    ingest([str(p) for p in recordings], kind="navigation", out=tmp_path / kind, image_topic="/camera/image_raw/compressed")
    recipe = tmp_path / f"{kind}.toml"
    made = cli.invoke(main, ["recipe", "new", "--dataset", str(tmp_path / kind), "--out", str(recipe)])
    assert made.exit_code == 0, made.output
    run = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert run.exit_code == 0, run.output
    assert "warning:" not in run.output, run.output
    records = [json.loads(p.read_text()) for p in sorted((tmp_path / "results" / kind).glob("*.json"))]
    assert len(records) == 6  # three modes, 1 and 5 copies
    return recipe.read_text(), made.output, records


@pytest.mark.parametrize("kind", list(CASES))
def test_recipe_new_then_run_localises_with_no_misleading_warning(tmp_path, kind):
    text, made_output, records = recipe_new_then_run(tmp_path, kind, CASES[kind](tmp_path / "rec"))
    for record in records:
        methods = record["metrics"]["localisation"]["methods"]
        recall = {name: m["recall@1"] for name, m in methods.items()}
        # The default read is the closest location's; it never does worse than raw-pixel SAD.
        assert record["case"]["protocol"]["predict"] == "closest"
        assert recall["sdm"] >= recall["sad"] - 0.03, (record["case"]["name"], recall)
        if kind == "other":
            assert recall["sequence-10"] >= 0.9 * recall["seqslam-10"], (record["case"]["name"], recall)
            assert recall["sdm"] > recall["sad"] + 0.1
    if kind == "other":  # another light: the truth chose patch-normalised addresses
        assert "patch_normalise = 8" in text and "By ground truth" in text
    else:
        assert "patch_normalise = 0" in text
    if kind == "three":  # a run of another route: said, and its frames have no true place
        assert "every run but the learning run is a test run (2 here)" in made_output
        assert all(r["metrics"]["localisation"]["methods"]["sdm"]["n_with_truth"] == 55 for r in records)
    if kind == "wide":  # ingest kept the 2:1 camera's aspect by itself: nothing to advise
        assert "# Grey frames of 80 x 40 pixels" in text and "aspect kept." in text
        assert "ingest again with --size" not in text
    # The sequence methods follow the test run's measured speed: 1.3x (other) and 1.5x (fast) the learnt.
    velocities = {"other": [0.8, 1.5], "fast": [0.8, 1.7]}.get(kind, [0.8, 1.2])
    assert all(r["case"]["protocol"]["velocities"] == velocities for r in records), (kind, [r["case"]["protocol"].get("velocities") for r in records])
    assert ("velocities = " in text) == (kind in ("other", "fast"))


def test_the_speed_range_covers_every_test_runs_measured_speed():
    assert sequence_velocity_range([]) == (0.8, 1.2) == sequence_velocity_range([0.95, 1.0])
    assert sequence_velocity_range([1.3]) == (0.8, 1.5)
    assert sequence_velocity_range([1.36, 0.55]) == (0.4, 1.6)  # outward to 0.1 on both sides
    assert sequence_velocity_range([0.05]) == (0.1, 1.2) and sequence_velocity_range([1.06]) == (0.8, 1.3)
    assert sequence_velocity_range([1.0002]) == (0.8, 1.2)  # jitter in the poses is no other speed
