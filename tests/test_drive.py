"""The closed-loop drive: the memory steers the simulated robot (sdmtool/experiments/drive.py).

A straight corridor the loop must drive from its own start, and memories that recall the wrong
motion and must not; the view inside the loop byte for byte the recorded frame at the same pose
and seed; a whole drive repeated gives the same numbers and arrays; the protocol's recipe keys;
the report and the CLI.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from recipe_texts import drive_case

from sdmtool.cli import main
from sdmtool.dataset import Dataset, Sequence, ingest, save_dataset
from sdmtool.dataset.preprocess import Preprocessing
from sdmtool.errors import DatasetError, RecipeError
from sdmtool.experiments.drive import (
    Driving,
    LearntRoute,
    MemoryReader,
    RobotCamera,
    collides,
    distance_to_path,
    drive,
    drive_metrics,
    horizontal_shift,
    preprocess_view,
    route_from_sequence,
    run_drive,
    start_pose,
)
from sdmtool.experiments.metrics import wilson_interval
from sdmtool.experiments.setup import CaseMemory, run_records
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import recipe_from_dict
from sdmtool.recipe.model import Case, StartSet
from sdmtool.report import build_report
from sdmtool.sim import navigation as nav
from sdmtool.sim.arena import Box, Texture
from sdmtool.sim.camera import Camera
from sdmtool.sources import convert
from sdmtool.sources.read import open_recording

ROOT = Path(__file__).resolve().parents[1]
LEARN_RECORDING = ROOT / "datasets" / "recordings" / "navigation" / "lizard_learn"


def _case(**protocol) -> Case:
    return drive_case("drive-test", {"seed": 1}, {"seed": 3, **protocol})


# ---- a straight corridor in the arena ----

@functools.cache  # one corridor for all tests: read only
def _corridor_eyes() -> RobotCamera:
    """The shipped arena with a corridor of two textured walls along y = 0.4 from x = 0.3 to 1.6."""
    rng = np.random.default_rng(7)
    colours = rng.uniform(0.1, 0.9, size=(5, 3))
    walls = [Box((0.95, 0.40 + side * 0.17), (0.65, 0.02), 0.25, 0.0,
                 Texture("blocks", colours, scale=0.04, grid=rng.integers(0, 5, size=(6, 40))))
             for side in (-1, 1)]
    return RobotCamera(nav.arena_for(0).with_boxes(*walls), Camera(), nav.RunSpec("drive", noise_dn=1.0),
                       Preprocessing())


CORRIDOR_VIEWS = 20


@functools.cache
def _corridor_route(labels: bytes = b"F") -> tuple[LearntRoute, Sequence]:
    """Learn the corridor: 20 views 4.6 cm apart heading east, each item's motion `labels` (cycled)."""
    eyes = _corridor_eyes()
    x = 0.40 + nav.VIEW_SPACING * np.arange(CORRIDOR_VIEWS)
    poses = np.stack([x, np.full_like(x, 0.40), np.zeros_like(x)], axis=1)
    rng = np.random.default_rng([11, 0])
    images = np.stack([eyes.view(p, rng) for p in poses])
    motion = np.frombuffer((labels * CORRIDOR_VIEWS)[:CORRIDOR_VIEWS], np.uint8).copy()
    t = np.arange(CORRIDOR_VIEWS, dtype=np.int64) * nav.FRAME_PERIOD_NS
    pose6 = np.zeros((CORRIDOR_VIEWS, 6))
    pose6[:, :2] = poses[:, :2]
    sequence = Sequence("corridor", {"image": images, "log_time_ns": t, "stamp_ns": t, "motion": motion, "pose": pose6})
    return route_from_sequence(sequence), sequence


def _drive_corridor(route: LearntRoute, sequence: Sequence, case: Case, heading_deg: float = 0.0) -> dict:
    codec = build_codec(case)
    stored = codec.encode(run_records(sequence, 0, "navigation"))
    reader = MemoryReader(CaseMemory(case, codec, stored), codec, case.protocol.predict, case.memory.calibration_frames)
    driving = Driving.from_case(case, len(route.poses))
    start = route.poses[0] + np.array([0.0, 0.0, math.radians(heading_deg)])
    trace = drive(reader, route, _corridor_eyes(), start, driving, [5, 0, 0])
    return drive_metrics(trace, route, driving.goal_radius_m)


@pytest.mark.parametrize("motion", ["pose-change", "label"])
def test_the_loop_drives_a_straight_corridor_from_its_own_start(motion):
    route, sequence = _corridor_route()
    result = _drive_corridor(route, sequence, _case(motion=motion))
    assert result["reached_goal"], result
    assert result["stop"] == "end of route" and not result["collided"]
    assert CORRIDOR_VIEWS - 1 - 3 <= result["steps"] <= CORRIDOR_VIEWS - 1 + 3
    assert result["max_path_distance_cm"] < 5.0


def test_a_memory_that_recalls_the_wrong_motion_does_not_reach_the_goal():
    # Items that say "back" where the robot drove forward: it backs off the route, out of the corridor.
    route, sequence = _corridor_route(labels=b"B")
    result = _drive_corridor(route, sequence, _case(motion="label"))
    assert not result["reached_goal"]
    assert result["stop"] in ("collision", "max steps", "lost")
    # And pose changes that lead the other way: the learnt views, but a pose track running west.
    backwards = LearntRoute(route.poses[::-1].copy(), route.labels)
    result = _drive_corridor(backwards, sequence, _case(motion="pose-change"))
    assert not result["reached_goal"]


@pytest.mark.parametrize("heading_deg", [8.0, -8.0])
def test_the_shift_correction_turns_a_misaligned_start_back_into_the_corridor(heading_deg):
    # Reading the closest location: the read-out of a radius calibrated off the route mixes views.
    route, sequence = _corridor_route()
    corrected = _drive_corridor(route, sequence, _case(predict="closest"), heading_deg)
    assert corrected["reached_goal"] and corrected["turns"] >= 1, corrected
    uncorrected = _drive_corridor(route, sequence, _case(predict="closest", shift_threshold_px=0), heading_deg)
    assert not uncorrected["reached_goal"] and uncorrected["turns"] == 0


# ---- the view inside the loop is the recorded frame ----

def test_the_loop_sees_the_recorded_frame_at_the_same_pose_and_seed(tmp_path):
    """The learning run of the shipped recordings (seed 0): the loop's camera at the recorded poses,
    with the recording's sensor stream, gives the raw rgb8 frames byte for byte, and through the
    JPEG and ingest's preprocessing the ingested frames byte for byte."""
    rng, _, _, poses = nav._views(nav.RUNS[0], 0, 0, nav.N_VIEWS)  # the stream simulate_run's sensor uses
    with open_recording(LEARN_RECORDING) as rec:
        raw = [convert.image_array(m.msg)[0] for m in itertools.islice(rec.messages([nav.IMAGE_TOPIC]), 3)]
    dataset = ingest([LEARN_RECORDING], kind="navigation", image_topic=nav.COMPRESSED_TOPIC, out=tmp_path / "ds")
    eyes = RobotCamera(nav.arena_for(0), Camera(), nav.RUNS[0], Preprocessing())
    for k in range(3):
        image = eyes.image(poses[k], rng)
        assert image.dtype == np.uint8 and np.array_equal(image, raw[k]), k
        view = preprocess_view(image, eyes.preprocessing)
        assert np.array_equal(view, dataset.sequences[0].fields["image"][k]), k


def test_a_drive_refuses_a_dataset_from_another_arena(learn_dataset):
    with pytest.raises(DatasetError, match="world_seed"):
        run_drive(_case(world_seed=1, max_steps=2), learn_dataset)


def test_a_drive_needs_the_learning_runs_pose_track(learn_dataset):
    fields = {k: v for k, v in learn_dataset.sequences[0].fields.items() if k != "pose"}
    bare = Dataset("navigation", [Sequence("lizard_learn", fields)], learn_dataset.manifest)
    with pytest.raises(DatasetError, match="no pose track"):
        run_drive(_case(max_steps=2), bare)


# ---- a whole drive, twice ----

@pytest.fixture(scope="module")
def learn_dataset(tmp_path_factory) -> Dataset:
    """The shipped learning run, ingested as `make reproduce` does (JPEG topic, pose track)."""
    out = tmp_path_factory.mktemp("lizard") / "ds"
    return ingest([LEARN_RECORDING], kind="navigation", image_topic=nav.COMPRESSED_TOPIC, out=out)


def test_a_whole_drive_is_deterministic(learn_dataset):
    case = _case(start_sets=[{"name": "near", "lateral_m": 0.02, "heading_deg": 3.0, "drives": 2}], max_steps=12)
    first, arrays_1 = run_drive(case, learn_dataset)
    second, arrays_2 = run_drive(case, learn_dataset)
    assert first == second
    assert sorted(arrays_1) == sorted(arrays_2)
    assert all(np.array_equal(arrays_1[k], arrays_2[k]) for k in arrays_1)
    # The two drives of the set start apart and see their own noise.
    assert first["runs"][0]["lateral_m"] != first["runs"][1]["lateral_m"]
    views = arrays_1["drive/near-0/view"]
    assert views.dtype == np.uint8 and views.shape[1:] == (64, 80)
    steps = len(arrays_1["drive/near-0/predicted_index"])
    assert arrays_1["drive/near-0/pose"].shape == (steps, 3) and arrays_1["drive/near-0/final_pose"].shape == (3,)
    # Another protocol seed: other starts.
    other, _ = run_drive(_case(**{**case.protocol.model_dump(exclude={"name", "seed"}), "seed": 4}), learn_dataset)
    assert other["runs"][0]["lateral_m"] != first["runs"][0]["lateral_m"]


# ---- pieces, against hand-computed answers ----

def test_pose_change_is_in_the_robot_frame():
    route = LearntRoute(np.array([[1.0, 1.0, math.pi / 2], [1.0, 2.0, math.pi]]), np.array([ord("L")] * 2, np.uint8))
    forward, left, turn = route.pose_change(0)
    assert forward == pytest.approx(1.0) and left == pytest.approx(0.0) and turn == pytest.approx(math.pi / 2)


def test_start_offsets_lie_within_the_set_sizes_in_the_start_frame():
    origin = np.array([1.0, 1.0, math.pi / 2])  # facing north: "left" is west
    sizes = StartSet(name="s", lateral_m=0.05, along_m=0.02, heading_deg=4.0)
    pose, offsets = start_pose(origin, sizes, np.random.default_rng(0))
    assert abs(offsets["lateral_m"]) <= 0.05 and abs(offsets["along_m"]) <= 0.02 and abs(offsets["heading_deg"]) <= 4.0
    assert pose[0] == pytest.approx(1.0 - offsets["lateral_m"])
    assert pose[1] == pytest.approx(1.0 + offsets["along_m"])
    assert pose[2] == pytest.approx(math.pi / 2 + math.radians(offsets["heading_deg"]))
    own, zero = start_pose(origin, StartSet(), np.random.default_rng(0))
    assert np.array_equal(own, origin) and not any(zero.values())


def test_horizontal_shift_finds_a_known_shift_and_the_sign_of_a_turn():
    rng = np.random.default_rng(1)
    stored = rng.integers(0, 256, size=(64, 80), dtype=np.uint8)
    moved = np.roll(stored, 3, axis=1)  # content 3 px to the right
    assert horizontal_shift(moved, stored, 20) == 3
    assert horizontal_shift(np.roll(stored, -4, axis=1), stored, 20) == -4
    # Turned left by 5 degrees, the scene moves right by about f tan(5 deg) = 6 px of the 80-wide view.
    eyes = RobotCamera(nav.arena_for(0), Camera(), nav.RunSpec("drive", noise_dn=0.0), Preprocessing())
    straight = eyes.view(np.array([0.8, 0.4, 0.0]), np.random.default_rng(0))
    turned = eyes.view(np.array([0.8, 0.4, math.radians(5)]), np.random.default_rng(0))
    expected = eyes.focal_px * math.tan(math.radians(5))
    assert abs(horizontal_shift(turned, straight, 20) - expected) <= 1.0


def test_distance_to_path_and_collisions():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    points = np.array([[0.5, 0.2], [1.3, 0.5], [-0.3, -0.4], [2.0, 2.0]])
    assert distance_to_path(points, path) == pytest.approx([0.2, 0.3, 0.5, math.hypot(1.0, 1.0)])
    arena = nav.arena_for(0)
    assert collides(arena, np.array([0.03, 1.0, 0.0]), 0.06)  # against the west wall
    assert collides(arena, np.array([-0.1, 1.0, 0.0]), 0.06)  # off the paper
    assert collides(arena, np.array([1.30, 1.05, 0.0]), 0.06)  # a cylinder at (1.30, 0.95), radius 0.08
    assert not collides(arena, np.array([0.35, 0.40, 0.0]), 0.06)  # the route's start


def test_wilson_interval_matches_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(7, 12) == pytest.approx((0.3195, 0.8067), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


# ---- recipe keys ----

def _recipe(protocol: dict) -> dict:
    return {"name": "d", "dataset": {"path": "x"}, "layout": {"preset": "navigation"}, "encoding": {"name": "nbc"},
            "protocol": protocol}


def test_drive_keys_are_validated_and_kept_to_the_drive():
    ok = recipe_from_dict(_recipe({"name": "navigation-closed-loop",
                                   "start_sets": [{"name": "a"}, {"name": "b", "lateral_m": 0.02, "drives": 3}]}), path=Path("d.toml"))
    assert [(s.name, s.drives) for s in ok.cases[0].protocol.start_sets] == [("a", 1), ("b", 3)]
    problems = [
        ({"name": "navigation-replay", "goal_radius_m": 0.2}, "only protocols \"navigation-closed-loop\" and \"navigation-autonomous\" read this key"),
        ({"name": "navigation-closed-loop", "start_sets": [{"name": "a"}, {"name": "a"}]}, "'a' more than once"),
        ({"name": "navigation-closed-loop", "start_sets": [{"lateral": 0.1}]}, "did you mean 'lateral_m'"),
        ({"name": "navigation-closed-loop", "motion": "teleport"}, "protocol.motion: expected one of"),
        ({"name": "navigation-closed-loop", "step_noise": -0.1}, "protocol.step_noise: expected a number >= 0"),
    ]
    # A worker validates the case again from its full dump, drive keys at their defaults included.
    replay = recipe_from_dict(_recipe({"name": "navigation-replay"}), path=Path("d.toml")).cases[0]
    for case in (replay, ok.cases[0]):
        assert Case.model_validate(case.canonical()) == case
    for protocol, message in problems:
        with pytest.raises(RecipeError, match=message.replace("(", r"\(")):
            recipe_from_dict(_recipe(protocol), path=Path("d.toml"))


# ---- CLI and report ----

DRIVE_RECIPE = """
name = "drive"
[dataset]
path = "{dataset}"
[layout]
preset = "navigation"
[encoding]
name = "nbc"
[memory]
radius = "dynamic"
[protocol]
name = "navigation-closed-loop"
max_steps = 6
start_sets = [{{name = "route"}}]
"""


def test_cli_runs_a_drive_and_reports_it(tmp_path, learn_dataset):
    dataset = save_dataset(learn_dataset, tmp_path / "lizard")
    recipe = tmp_path / "drive.toml"
    recipe.write_text(DRIVE_RECIPE.format(dataset=dataset))
    runner = CliRunner()
    ran = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "--jobs", "1", "--quiet"])
    assert ran.exit_code == 0, ran.output
    assert "reached_goal" in ran.output
    written, failed = build_report([tmp_path / "results" / "drive"], tmp_path / "report", ["md", "csv"])
    names = {p.name for p in written}
    assert {"drive.md", "drive.csv", "drive_runs.csv", "drive_trajectories.png", "drive_predicted_index.png"} <= names
    assert not failed
    text = (tmp_path / "report" / "drive.md").read_text()
    assert "| bitwise | 1 | read | pose change; noise 2 % of a move, 0.30 deg of heading | 1 |" in text and "Start sets: route (the route's own start; 1 drive)" in text
    # The same result exports to Foxglove: the route once, per frame a pose, a transform, a view and a step.
    (result,) = (tmp_path / "results" / "drive").glob("*.json")
    exported = runner.invoke(main, ["export", str(result), "--out", str(tmp_path / "drive.mcap")])
    assert exported.exit_code == 0, exported.output
    with open(tmp_path / "drive.mcap", "rb") as f:
        counts = Counter(channel.topic for _, channel, _ in make_reader(f).iter_messages())
    frames = len(np.load(result.with_suffix(".npz"))["drive/route-0/pose"])
    assert counts["/drive/route"] == 1
    assert {topic: n for topic, n in counts.items() if topic != "/drive/route"} == {
        f"/drive/route-0/{what}": frames for what in ("pose", "tf", "view", "step")}
    # A recipe problem: exit code 2, one message naming the key.
    recipe.write_text(DRIVE_RECIPE.format(dataset=dataset).replace("max_steps = 6", "max_steps = 0"))
    bad = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results")])
    assert bad.exit_code == 2 and "protocol.max_steps" in bad.output
