"""Claims about how a closed-loop drive stops and moves (sdmtool/experiments/drive.py), with a
scripted memory and a camera that only counts its noise draws, so every answer is worked out by
hand: a drive cut off at exactly `max_steps` moves, the default `max_steps` (twice the route's
views), a drive that gets lost, the stop labels, and the actuator noise: its scale, its own random
stream apart from the sensor's, and a seeded drive replayed move by move from the documented rule.

Breaks each test was seen to catch (issue 25, experiments/drive.py): `max_steps` off by one; the
default `max_steps` the route's length; the "lost" and "max steps" labels swapped; the actuator
noise seeded like the sensor noise; the step noise 100x too small.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from recipe_texts import drive_case

from sdmtool.dataset.preprocess import Preprocessing
from sdmtool.experiments.drive import (
    MOVE,
    STOP,
    STOP_REASONS,
    Driving,
    LearntRoute,
    Recalled,
    drive,
    drive_metrics,
)
from sdmtool.recipe.model import Case
from sdmtool.sim import navigation as nav
from sdmtool.sim.camera import Camera

SEED = [5, 0, 1]
VIEW = np.zeros((64, 80), np.uint8)


class ScriptedReader:
    """A memory that recalls a scripted sequence of indices (the last one for ever after)."""

    def __init__(self, script: list[int], calibration_frames: int = 3) -> None:
        self.script, self.calibration_frames, self.reads = script, calibration_frames, 0

    def calibrate(self, views: np.ndarray) -> tuple[float, None]:
        assert len(views) == self.calibration_frames
        return 1.0, None

    def read(self, view: np.ndarray) -> Recalled:
        index = self.script[min(self.reads, len(self.script) - 1)]
        self.reads += 1
        return Recalled(index, ord("F"), VIEW, VIEW, False, 1)


@dataclasses.dataclass
class CountingEyes:
    """The arena and camera of the shipped recordings (the drive renders its start once), and a
    sensor that draws one normal number per view from the stream it is given and keeps it."""

    arena: object = dataclasses.field(default_factory=lambda: nav.arena_for(0))
    camera: Camera = dataclasses.field(default_factory=Camera)
    preprocessing: Preprocessing = dataclasses.field(default_factory=Preprocessing)
    focal_px: float = 100.0
    draws: list[float] = dataclasses.field(default_factory=list)

    def view(self, pose: np.ndarray, rng: np.random.Generator, radiance: np.ndarray | None = None) -> np.ndarray:
        self.draws.append(float(rng.standard_normal()))
        return VIEW


def straight_route(views: int, spacing_m: float) -> LearntRoute:
    """`views` poses heading east from the shipped route's start, `spacing_m` apart."""
    x = 0.35 + spacing_m * np.arange(views)
    return LearntRoute(np.stack([x, np.full(views, 0.40), np.zeros(views)], axis=1), np.full(views, ord("F"), np.uint8))


def driving(**changes) -> Driving:
    """The drive's defaults without the shift correction (the scripted views are blank)."""
    return dataclasses.replace(Driving(), shift_threshold_px=0, **changes)


def case_protocol(**protocol) -> Case:
    return drive_case("claims", {}, {"shift_threshold_px": 0, **protocol})


# ---------------------------------------------------------------------- how a drive stops


def test_a_drive_that_never_reaches_the_end_is_cut_off_after_exactly_max_steps_moves():
    route = straight_route(6, 0.005)
    trace = drive(ScriptedReader([1]), route, CountingEyes(), route.poses[0], driving(max_steps=4), SEED)
    assert trace.stop == "max steps"
    assert trace.actions == [MOVE] * 4 + [STOP]  # 4 moves, then the 5th view stops it
    result = drive_metrics(trace, route, 0.1)
    assert (result["stop"], result["steps"], result["frames"]) == ("max steps", 4, 5)
    assert not result["reached_goal"] and not result["collided"]


def test_the_default_max_steps_is_twice_the_routes_views():
    route = straight_route(6, 0.005)
    default = Driving.from_case(case_protocol(), len(route.poses))
    assert default.max_steps == 12
    assert Driving.from_case(case_protocol(max_steps=7), len(route.poses)).max_steps == 7
    trace = drive(ScriptedReader([2]), route, CountingEyes(), route.poses[0], default, SEED)
    result = drive_metrics(trace, route, 0.1)
    assert (result["stop"], result["steps"]) == ("max steps", 12)


def test_a_recall_that_names_no_view_of_the_route_gets_the_drive_lost():
    route = straight_route(6, 0.005)  # views 0..5
    for beyond in (9, -1):
        trace = drive(ScriptedReader([0, 1, beyond]), route, CountingEyes(), route.poses[0], driving(max_steps=50), SEED)
        result = drive_metrics(trace, route, 0.1)
        assert (result["stop"], result["steps"], result["frames"]) == ("lost", 2, 3), beyond
    # The route's last view ends it, at the goal: the third label the loop itself gives.
    trace = drive(ScriptedReader([0, 5]), route, CountingEyes(), route.poses[0], driving(max_steps=50, step_noise=0.0, turn_noise_deg=0.0), SEED)
    assert drive_metrics(trace, route, 0.1)["stop"] == "end of route"
    assert set(STOP_REASONS) == {"end of route", "lost", "collision", "max steps"}


# ------------------------------------------------------------------------- actuator noise


def replayed(route: LearntRoute, script: list[int], moves: int, step_noise: float, turn_noise_deg: float) -> np.ndarray:
    """The poses a drive must visit, by the documented rule: each move is the learnt pose change
    of the recalled view, its length scaled by 1 + N(0, step_noise) and its heading change off by
    N(0, turn_noise_deg), two draws a move from the actuators' stream, numpy.random.default_rng([*seed, 1])."""
    rng = np.random.default_rng([*SEED, 1])
    pose = route.poses[0].copy()
    poses = [pose]
    for k in range(moves):
        forward, left, turn = route.pose_change(script[k])
        scale = 1.0 + step_noise * rng.standard_normal()
        slip = math.radians(turn_noise_deg) * rng.standard_normal()
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = np.array([pose[0] + scale * (c * forward - s * left), pose[1] + scale * (s * forward + c * left), pose[2] + turn + slip])
        poses.append(pose)
    return np.array(poses)


def test_a_seeded_drive_moves_as_the_documented_noise_rule_says():
    # A route with a bend (pose changes left and turning), noise large enough to see.
    yaw = np.radians([0.0, 0.0, 10.0, 20.0, 20.0, 20.0])
    x = 0.35 + 0.02 * np.cumsum(np.r_[0.0, np.cos(yaw[:-1])])
    y = 0.40 + 0.02 * np.cumsum(np.r_[0.0, np.sin(yaw[:-1])])
    route = LearntRoute(np.stack([x, y, yaw], axis=1), np.full(6, ord("F"), np.uint8))
    script = [0, 1, 2, 3, 4, 5]
    trace = drive(ScriptedReader(script), route, CountingEyes(), route.poses[0], driving(step_noise=0.1, turn_noise_deg=2.0), SEED)
    assert trace.stop == "end of route" and trace.actions == [MOVE] * 5 + [STOP]
    expected = replayed(route, script, 5, 0.1, 2.0)
    np.testing.assert_allclose(np.asarray(trace.poses), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trace.final_pose, expected[-1], rtol=0, atol=1e-12)
    # The same seed, the same drive; another seed, another one.
    again = drive(ScriptedReader(script), route, CountingEyes(), route.poses[0], driving(step_noise=0.1, turn_noise_deg=2.0), SEED)
    assert np.array_equal(np.asarray(again.poses), np.asarray(trace.poses))
    other = drive(ScriptedReader(script), route, CountingEyes(), route.poses[0], driving(step_noise=0.1, turn_noise_deg=2.0), [5, 0, 2])
    assert not np.allclose(np.asarray(other.poses)[1:], np.asarray(trace.poses)[1:])


def test_actuator_noise_has_its_scale_and_a_stream_apart_from_the_sensors():
    # 200 moves of 0.5 mm (10 cm in all, clear of every obstacle): the length ratios of the moves
    # are 1 + N(0, 0.05), the heading slips N(0, 1 deg); neither draws the sensor's numbers.
    route = straight_route(3, 0.0005)
    eyes = CountingEyes()
    steps = driving(max_steps=200, step_noise=0.05, turn_noise_deg=1.0)
    trace = drive(ScriptedReader([0]), route, eyes, route.poses[0], steps, SEED)
    assert trace.stop == "max steps"
    poses = np.vstack([np.asarray(trace.poses), trace.final_pose[None]])
    moved = np.diff(poses, axis=0)[:200]
    ratio = np.hypot(moved[:, 0], moved[:, 1]) / 0.0005
    slip = np.degrees(moved[:, 2])
    assert ratio.mean() == pytest.approx(1.0, abs=0.02)
    assert 0.8 * 0.05 < ratio.std() < 1.2 * 0.05
    assert 0.8 < slip.std() < 1.2
    # The normal numbers behind the moves, against those the sensor drew (3 calibration views, then
    # one a move): had both streams one seed, the first move would repeat the first view's draw.
    step_draws = (ratio - 1.0) / 0.05
    sensor = np.array(eyes.draws)
    assert len(sensor) == 3 + 200
    assert not np.any(np.isclose(step_draws[:, None], sensor[None, :], rtol=0, atol=1e-9))
