"""`sdmtool recipe new`: a commented recipe that fits its dataset (protocol from the kind, layout
from the fields, runs from the labels, the three modes with 1 and 5 copies), whose radius for the
arm is half the median step between consecutive addresses, and which runs as written."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import manipulation_dataset, navigation_dataset, saved

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence
from sdmtool.encoding.units import UNIT
from sdmtool.recipe.load import load_recipe
from sdmtool.recipe.new import median_step

T0 = 1_700_000_000_000_000_000


def seven_joint_arm(frames: int = 30, step_deg: float = 0.5) -> Dataset:
    """Seven joints, no pose, each rising `step_deg` per frame: an L1 step of 7 x step_deg."""
    joints = -20 + step_deg * np.arange(frames)[:, None] * np.ones((1, 7))
    t = (T0 + np.arange(frames, dtype=np.int64) * 100_000_000).astype(np.int64)
    runs = [Sequence(label, {"joints": joints + offset, "log_time_ns": t, "stamp_ns": t}) for label, offset in (("demo", 0.0), ("again", 0.3))]
    return Dataset("manipulation", runs)


def new(tmp_path, dataset_dir, name="mine.toml", *extra):
    out = tmp_path / "recipes" / name
    result = CliRunner().invoke(main, ["recipe", "new", "--dataset", str(dataset_dir), "--out", str(out), *extra])
    return result, out


def test_the_arithmetic_radius_is_half_the_median_step(tmp_path):
    arm = saved(seven_joint_arm(), tmp_path / "arm7")
    # 7 joints x 0.5 degrees, in the paper's unit (0.18 deg) as the run counts it
    assert median_step(seven_joint_arm(), "arithmetic") == pytest.approx(7 * 0.5 / UNIT)
    result, out = new(tmp_path, arm)
    assert result.exit_code == 0 and result.output.strip() == str(out), result.output
    raw = tomllib.loads(out.read_text())
    variants = {v["name"]: v for v in raw["variant"]}
    assert variants["arithmetic"]["memory"] == {"radius": 9.7, "spread": 4.8}  # floor(9.72, 0.1), floor(4.85, 0.1)
    assert [v["encoding"]["name"] for v in raw["variant"]] == ["nbc", "sum-code", "arithmetic"]
    for v in raw["variant"]:
        assert 0 < v["memory"]["spread"] <= v["memory"]["radius"] / 2
    assert "7 joint(s) (j1, j2, j3, j4, j5, j6, j7) -> the item fields j1..j7, degrees, no tool pose (joints only)" in out.read_text()
    recipe = load_recipe(out)  # checked against the dataset: the preset takes its seven joints
    assert sorted(c.name for c in recipe.cases) == sorted(f"{m}_copies={n}" for m in ("bitwise", "sum-code", "arithmetic") for n in (1, 5))
    case = recipe.cases[0]
    assert case.protocol.name == "manipulation-closed-loop" and len(case.layout.joints) == 7 and case.layout.pose is False
    assert case.dataset.learn == "demo" and case.dataset.test == ["again"] and recipe.name == "arm7"


def test_a_navigation_recipe_takes_the_image_size_and_the_dynamic_radius(tmp_path):
    nav = saved(navigation_dataset(size=(16, 20)), tmp_path / "my route")
    result, out = new(tmp_path, nav)
    assert result.exit_code == 0, result.output
    recipe = load_recipe(out)
    assert recipe.name == "my-route" and len(recipe.cases) == 6
    for case in recipe.cases:
        assert case.layout.preset == "navigation" and list(case.layout.image_size) == [20, 16]  # width x height
        assert case.memory.radius == "dynamic" and case.protocol.name == "navigation-replay"
        assert case.dataset.learn == "learn" and case.dataset.test == ["t1", "t2"]
        assert case.protocol.queries == 24  # fewer test frames (2 x 12) than the paper's 30
    assert sorted({(c.encoding.name, c.memory.copies) for c in recipe.cases}) == sorted(
        (m, n) for m in ("nbc", "sum-code", "arithmetic") for n in (1, 5))
    run = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert run.exit_code == 0 and "6 ran" in run.output and "warning:" not in run.output and "note:" not in run.output, run.output


def test_the_arm_recipe_runs_without_falling_back(tmp_path):
    arm = saved(manipulation_dataset(), tmp_path / "arm")
    _, out = new(tmp_path, arm)
    assert "with the tool pose" in out.read_text()
    run = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert run.exit_code == 0 and "6 ran" in run.output, run.output
    assert "fell back to the nearest location" not in run.output, run.output


def test_bad_input_is_one_line(tmp_path):
    arm = saved(seven_joint_arm(), tmp_path / "arm7")
    _, out = new(tmp_path, arm)
    again, _ = new(tmp_path, arm)
    assert again.exit_code == 2 and again.output.strip() == f"error: --out {out}: exists already; use --force to replace it"
    forced, _ = new(tmp_path, arm, "mine.toml", "--force")
    assert forced.exit_code == 0
    txt, _ = new(tmp_path, arm, "mine.txt")
    assert txt.exit_code == 2 and "expected a .toml file name" in txt.output
    missing, out = new(tmp_path, tmp_path / "nothing", "x.toml")
    assert missing.exit_code == 1 and "Traceback" not in missing.output and len(missing.output.strip().splitlines()) == 1
    assert not out.exists()


def test_the_shipped_example_with_its_own_layout_runs_without_warnings(tmp_path):
    root = Path(__file__).resolve().parents[1]
    example = tmp_path / "recipes" / "examples" / "own-dataset.toml"
    example.parent.mkdir(parents=True)
    example.write_text((root / "recipes" / "examples" / "own-dataset.toml").read_text())
    six = manipulation_dataset()  # six joints and a tool pose, as the PA10-6C the example is written for
    for seq, label in zip(six.sequences, ("pa10_learn", "pa10_noisy", "pa10_starts_near"), strict=True):
        seq.label = label
    saved(six, tmp_path / "datasets" / "pa10")
    run = CliRunner().invoke(main, ["run", str(example), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert run.exit_code == 0 and "1 ran" in run.output, run.output
    assert "warning:" not in run.output and "note:" not in run.output, run.output
