"""`sdmtool recipe new`: a commented recipe that fits its dataset (protocol from the kind, layout
from the fields, runs from the labels or chosen with --learn / --test, the three modes with 1 and 5
copies), whose radius for the arm is half the median step between consecutive addresses with the
copies inside it, whose navigation read is the closest location's, scored against the runs' poses
where they have them, and which runs as written."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import manipulation_dataset, navigation_dataset, saved

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, load_dataset
from sdmtool.encoding.units import UNIT
from sdmtool.errors import UsageError
from sdmtool.recipe.load import load_recipe
from sdmtool.recipe.new import (
    _round_spread,
    choose_runs,
    median_step,
    new_recipe,
    view_distinctness,
)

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
    assert result.exit_code == 0 and result.stdout.strip() == str(out), result.output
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


def test_a_navigation_recipe_takes_the_image_size_and_answers_with_the_closest_location(tmp_path):
    nav = saved(navigation_dataset(size=(16, 20)), tmp_path / "my route")
    result, out = new(tmp_path, nav)
    assert result.exit_code == 0, result.output
    recipe = load_recipe(out)
    assert recipe.name == "my-route" and len(recipe.cases) == 6
    for case in recipe.cases:
        assert case.layout.preset == "navigation" and list(case.layout.image_size) == [20, 16]  # width x height
        assert case.memory.radius == "dynamic" and case.protocol.name == "navigation-replay"
        assert case.protocol.predict == "closest" and case.report.paper is False
        assert case.truth is None and case.protocol.baselines == [] and case.protocol.sequence == []  # no poses here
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


# --- runs chosen on purpose (--learn / --test) -------------------------------------------------

def test_learn_and_test_choose_the_runs_and_the_output_says_which_is_which(tmp_path):
    nav = saved(navigation_dataset(), tmp_path / "route")
    result, out = new(tmp_path, nav, "mine.toml", "--learn", "t1", "--test", "t2", "--test", "learn")
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == str(out)  # stdout: the path alone, for scripts
    assert 'Learning run "t1" (12 frames): chosen with --learn.' in result.stderr
    assert 'Test run(s) "t2" (12 frames), "learn" (12 frames): chosen with --test.' in result.stderr
    text = out.read_text()
    assert '# Learning run "t1" (12 frames): chosen with --learn.' in text
    recipe = load_recipe(out)  # loads and validates against the dataset
    assert {(c.dataset.learn, tuple(c.dataset.test)) for c in recipe.cases} == {("t1", ("t2", "learn"))}
    dry = CliRunner().invoke(main, ["run", str(out), "--dry-run"])
    assert dry.exit_code == 0, dry.output
    # only --test: the first run still learns
    only, out2 = new(tmp_path, nav, "only.toml", "--test", "t2")
    assert only.exit_code == 0 and tomllib.loads(out2.read_text())["dataset"] == {"path": "../route", "learn": "learn", "test": ["t2"]}


@pytest.mark.parametrize("extra, says", [
    (["--learn", "nope"], '--learn "nope": the dataset has no run of that label; its runs are "learn", "t1", "t2"'),
    (["--test", "t1", "--test", "t9"], '--test "t9": the dataset has no run of that label; its runs are "learn", "t1", "t2"'),
    (["--test", "t1", "--test", "t1"], '--test "t1": named more than once; expected each test run once'),
])
def test_an_unknown_run_is_one_line_naming_the_runs_there_are(tmp_path, extra, says):
    nav = saved(navigation_dataset(), tmp_path / "route")
    result, out = new(tmp_path, nav, "mine.toml", *extra)
    assert result.exit_code == 2 and result.output.strip() == f"error: {says}", result.output
    assert not out.exists()
    with pytest.raises(UsageError, match="no run of that label|more than once"):
        choose_runs(load_dataset(nav), extra[1] if extra[0] == "--learn" else None, extra[1::2] if extra[0] == "--test" else None)


def test_without_choices_three_runs_are_said_to_be_one_learning_and_two_test_runs(tmp_path):
    nav = saved(navigation_dataset(), tmp_path / "route")
    result, out = new(tmp_path, nav)
    assert result.exit_code == 0, result.output
    said = ('Test runs "t1" (12 frames), "t2" (12 frames): every run but the learning run is a test run (2 here);'
            " to replay only some, name them with --test LABEL, once per run.")
    first = 'Learning run "learn" (12 frames): the dataset\'s first run; choose another with --learn LABEL.'
    for where in (result.stderr, out.read_text()):
        assert first in where and said in where
    # the library says the same
    learn, tests, lines = choose_runs(load_dataset(nav), None, None)
    assert (learn, tests) == ("learn", ["t1", "t2"]) and lines == [first, said]
    two = Dataset("navigation", navigation_dataset().sequences[:2])
    assert choose_runs(two, None, None)[2][1] == 'Test run "t1" (12 frames): the dataset\'s other run.'


# --- navigation: the read-out, the truth, the frames -------------------------------------------

def with_poses(dataset: Dataset, spacing: float = 0.1) -> Dataset:
    """Poses along a straight line, `spacing` m apart, every run at the same places."""
    runs = []
    for seq in dataset.sequences:
        pose = np.zeros((len(seq), 6))
        pose[:, 0] = spacing * np.arange(len(seq))
        runs.append(Sequence(seq.label, {**seq.fields, "pose": pose}))
    return Dataset(dataset.kind, runs)


def test_with_poses_the_recipe_scores_recall_beside_the_baselines(tmp_path):
    nav = saved(with_poses(navigation_dataset(), spacing=0.046), tmp_path / "posed")
    result, out = new(tmp_path, nav)
    assert result.exit_code == 0, result.output
    raw = tomllib.loads(out.read_text())
    # 2 x the median spacing 0.046 m = 0.092 m; the heading tolerance the read-out was measured with
    assert raw["truth"] == {"source": "poses", "metres": 0.092, "degrees": 30}
    assert raw["protocol"]["predict"] == "closest" and raw["report"] == {"paper": False}
    assert raw["protocol"]["baselines"] == ["sad", "patch-sad", "seqslam-10", "code-nn"] and raw["protocol"]["sequence"] == [10]
    assert "Truth: poses, within 0.092 m (2 x the learning run's median spacing 0.046 m) and 30 deg" in result.stderr
    assert "0.358 (bitwise), 0.591 (sum-code), 0.724 (arithmetic)" in out.read_text()  # why closest
    recipe = load_recipe(out)
    assert all(c.truth is not None and c.truth.source == "poses" for c in recipe.cases)
    assert CliRunner().invoke(main, ["run", str(out), "--dry-run"]).exit_code == 0
    run = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "results"), "-q", "-j", "1"])
    assert run.exit_code == 0 and "6 ran" in run.output and "recall@1" in run.output, run.output
    assert "warning:" not in run.output, run.output
    # the rule through the library: spacing 0.1 m -> 0.2 m; a shorter test run shortens the sequence read
    short = with_poses(navigation_dataset(), spacing=0.1)
    short.sequences[2] = Sequence("t2", {k: v[:6] for k, v in short.sequences[2].fields.items()})
    text = new_recipe(saved(short, tmp_path / "short"), tmp_path / "short.toml").text
    assert tomllib.loads(text)["truth"]["metres"] == 0.2 and tomllib.loads(text)["protocol"]["sequence"] == [6]


def test_without_truth_the_recipe_says_recall_cannot_be_scored_and_how_to_add_it(tmp_path):
    nav = saved(navigation_dataset(), tmp_path / "route")
    result, out = new(tmp_path, nav)
    text = out.read_text()
    assert "truth" not in tomllib.loads(text) and "baselines" not in tomllib.loads(text)["protocol"]
    assert "# No ground truth: the runs have no pose field and no truth field." in text
    assert "# Recall cannot be scored" in text and '#   source = "alignment"' in text
    assert "Truth: none (the runs have no pose field and no truth field): recall cannot be scored" in result.stderr
    # still: a pose field that never moves is no truth either
    still = saved(with_poses(navigation_dataset(), spacing=0.0), tmp_path / "still")
    assert "# No ground truth: the learning run's poses do not move." in new_recipe(still, tmp_path / "s.toml").text


def test_a_benchmark_ingest_is_scored_against_its_own_truth_field(tmp_path):
    ref, query = navigation_dataset().sequences[:2]
    truth = np.stack([np.arange(12), np.minimum(np.arange(12) + 1, 11)], axis=1).astype(np.int64)
    note = {"sequences": [{"label": "reference"}, {"label": "query", "truth": {"reference": "reference"}}]}  # as ingest writes it
    bench = Dataset("navigation", [Sequence("reference", ref.fields), Sequence("query", {**query.fields, "truth": truth})], manifest=note)
    folder = saved(bench, tmp_path / "bench")
    result, out = new(tmp_path, folder)
    assert result.exit_code == 0, result.output
    raw = tomllib.loads(out.read_text())
    assert raw["truth"] == {"source": "dataset"} and raw["dataset"]["learn"] == "reference"
    run = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "results"), "-q", "-j", "1", "--case", "encoding=nbc*"])
    assert run.exit_code == 0 and "recall@1" in run.output, run.output
    # the runs the other way round: the truth indexes the reference, and the recipe says how to use it
    swapped = new_recipe(folder, tmp_path / "swapped.toml", learn="query", tests=["reference"]).text
    assert "truth" not in tomllib.loads(swapped)
    assert ("# No ground truth: the truth field of run(s) \"query\" indexes run \"reference\"; "
            "to score it, choose --learn reference --test query.") in swapped


def test_view_distinctness_is_counted_by_hand():
    # One-pixel frames 0, 10, 20, 100: every nearest other frame is adjacent; adjacent / median
    # distance 10/20, 10/10, 10/20, 80/90 -> median (0.5 + 0.889) / 2.
    d = view_distinctness(np.array([0, 10, 20, 100], dtype=np.uint8).reshape(4, 1, 1))
    assert d.frames == 4 and d.adjacent_nearest == 1.0 and d.adjacent_ratio == pytest.approx((0.5 + 80 / 90) / 2)
    # 0, 50, 1: frames 0 and 2 are each other's nearest, not adjacent; frame 1 is adjacent to both
    d = view_distinctness(np.array([0, 50, 1], dtype=np.uint8).reshape(3, 1, 1))
    assert d.adjacent_nearest == pytest.approx(1 / 3)
    assert view_distinctness(np.zeros((2, 1, 1), np.uint8)) is None


def lit_route() -> Dataset:
    """A walk of views under a light that jumps frame by frame, not equalised: as stored, SAD finds
    frames of the same brightness, not the neighbours; patch-normalised or equalised, the neighbours."""
    rng = np.random.default_rng(1)
    walk = (np.cumsum(rng.integers(-6, 7, (24, 16, 20)), axis=0) + 128).clip(40, 215)
    light = rng.choice([-35, 0, 35], size=(24, 1, 1))
    frames = (walk + light).clip(0, 255).astype(np.uint8)
    runs = [Sequence(s.label, {**s.fields, "image": frames}) for s in navigation_dataset(frames=24).sequences]
    return Dataset("navigation", runs, manifest={"preprocessing": {"equalise": False}})


def test_patch_normalisation_is_chosen_by_how_distinct_it_makes_the_views(tmp_path):
    result, out = new(tmp_path, saved(lit_route(), tmp_path / "lit"))
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert tomllib.loads(text)["layout"]["patch_normalise"] == 8
    assert "#   as stored: nearest is adjacent for 50 %" in text  # half the nearest views are a far one of the same light
    assert "#   patch-normalised (8x8 patches, layout.patch_normalise = 8): nearest is adjacent for 100 %" in text
    assert "#   equalised per frame (cv2.equalizeHist): nearest is adjacent for 100 %" in text
    assert "# Choice: patch_normalise = 8 (patch-normalised views more distinct than as stored)" in text
    assert "Frames: 20x16, layout.patch_normalise = 8" in result.stderr
    recipe = load_recipe(out)
    assert {c.layout.patch_normalise for c in recipe.cases} == {8}
    run = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "results"), "-q", "-j", "1", "--case", "encoding=nbc_copies=1"])
    assert run.exit_code == 0 and "1 ran" in run.output and "warning:" not in run.output, run.output
    # the fixture's walk under a steady light: neither helps, the frames stay as they are
    steady = Dataset("navigation", navigation_dataset().sequences, manifest={"preprocessing": {"equalise": False}})
    text = new_recipe(saved(steady, tmp_path / "steady"), tmp_path / "s.toml").text
    assert tomllib.loads(text)["layout"]["patch_normalise"] == 0
    assert "the frames are not equalised, and equalising would not make the views more distinct" in text
    # frames equalised at ingest: the unequalised ones are gone, the recipe says how to compare
    done = Dataset("navigation", navigation_dataset().sequences, manifest={"preprocessing": {"equalise": True}})
    assert "ingest again with --no-equalise and write the recipe again" in new_recipe(saved(done, tmp_path / "done"), tmp_path / "d.toml").text


def test_without_patch_normalisation_equalisation_is_advised_by_measure(tmp_path, monkeypatch):
    # Without the step the recipe could choose, only a new ingest can change the frames: it says which.
    from sdmtool.dataset import preprocess

    monkeypatch.delattr(preprocess, "patch_normalised_grey", raising=False)
    text = new_recipe(saved(lit_route(), tmp_path / "lit"), tmp_path / "lit.toml").text
    assert "patch_normalise" not in tomllib.loads(text)["layout"]
    assert ("# Choice: the frames as stored; the frames are not equalised, and equalised views are more distinct:"
            " ingest again without --no-equalise.") in text


def test_a_stretched_aspect_is_said_with_the_size_that_keeps_it(tmp_path):
    base = navigation_dataset()
    entries = [{"label": s.label, "frame_preprocessing": {"from": [64, 32], "from_aspect": "2:1", "to": [20, 16],
                                                          "to_aspect": "5:4", "aspect": "changed", "equalised": True}}
               for s in base.sequences]
    ds = Dataset("navigation", base.sequences, manifest={"sequences": entries})
    text = new_recipe(saved(ds, tmp_path / "wide"), tmp_path / "w.toml").text
    assert "# Ingest made them from the camera's 64x32 (2:1) frames: aspect changed." in text
    assert "# To keep the camera's aspect, ingest again with --size 20x10." in text
    assert tomllib.loads(text)["layout"]["image_size"] == [20, 16]  # the recipe reads the frames as stored


# --- arms: the copies inside the radius --------------------------------------------------------

def one_joint_arm(step_deg: float, frames: int = 21) -> Dataset:
    """One joint moving `step_deg` a frame (0.5 deg: 2.8 units of 0.18 deg, 2 or 3 sum-code bits)."""
    joint = -20 + step_deg * np.arange(frames)[:, None]
    t = (T0 + np.arange(frames, dtype=np.int64) * 100_000_000).astype(np.int64)
    return Dataset("manipulation", [Sequence(label, {"joints": joint + offset, "log_time_ns": t, "stamp_ns": t})
                                    for label, offset in (("demo", 0.0), ("again", 0.3))])


def test_the_copies_lie_inside_the_radius_never_at_it(tmp_path):
    arm = saved(one_joint_arm(0.5), tmp_path / "arm1")
    result, out = new(tmp_path, arm)
    assert result.exit_code == 0, result.output
    raw = tomllib.loads(out.read_text())
    variants = {v["name"]: v["memory"] for v in raw["variant"]}
    assert variants["sum-code"] == {"radius": 1, "spread": 0}  # median step 3 bits: half 1.5 -> 1; half of 1 -> 0
    assert variants["arithmetic"] == {"radius": 1.3, "spread": 0.6}
    for memory in variants.values():
        assert 0 <= memory["spread"] < memory["radius"], memory
    assert "# Radius 1 bit: half of it rounds down to spread 0, the copies on their datum's address" in out.read_text()
    assert raw["report"] == {"paper": False}
    load_recipe(out)
    # the sum-code loop, with its copies inside the radius, reaches the end reading its own locations
    run = CliRunner().invoke(main, ["run", str(out), "--out", str(tmp_path / "results"), "-q", "-j", "1", "--case", "sum-code*"])
    assert run.exit_code == 0 and "2 ran" in run.output, run.output
    assert "warning:" not in run.output and "fell back" not in run.output, run.output


def test_the_spread_rounds_down_below_the_radius():
    assert [_round_spread(r, "nbc") for r in (1, 2, 3, 10, 13)] == [0, 1, 1, 5, 6]
    assert [_round_spread(r, "arithmetic") for r in (0.1, 0.2, 0.3, 4.5, 9.7)] == [0, 0.1, 0.1, 2.2, 4.8]
    for r in range(1, 200):
        assert 0 <= _round_spread(r, "sum-code") < r and 0 <= _round_spread(r / 10, "arithmetic") < r / 10
