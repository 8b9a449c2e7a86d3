"""Table IV's navigation rows from autonomous runs (protocol `navigation-autonomous`), the paper
testbed, and the calibration that fits the simulation (sdmtool/experiments/drive.py,
sdmtool/sim/navigation.py, sdmtool/calibration/simulator.py).

A short straight corridor where one corrupted view makes exactly one step back and the run counts
it; Table IV's aggregation over runs; the paper testbed's views more alike than the arena's; the
calibration's bisection on known functions, the value it lands on, and the case it fits.
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path

import numpy as np
import pytest

from sdmtool.calibration import simulator as calibrate
from sdmtool.dataset import Sequence
from sdmtool.dataset.preprocess import Preprocessing
from sdmtool.experiments.drive import (
    Drives,
    Driving,
    MemoryReader,
    RobotCamera,
    Trace,
    autonomous_metrics,
    drive,
    drive_metrics,
    route_from_sequence,
)
from sdmtool.experiments.setup import CaseMemory, run_records
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import load_recipe
from sdmtool.recipe.model import Case
from sdmtool.report.agreement import FITTED, agreement_cells, agreement_summary
from sdmtool.sim import navigation as nav
from sdmtool.sim.arena import Box, Texture
from sdmtool.sim.camera import Camera, render

ROOT = Path(__file__).resolve().parents[1]
VIEWS = 6


def _case(**protocol) -> Case:
    return Case.model_validate({
        "recipe": "autonomous-test", "name": "case",
        "dataset": {"path": "unused", "learn": 0},
        "layout": {"preset": "navigation"},
        "encoding": {"name": "nbc"},
        "memory": {"copies": 1, "radius": "dynamic", "seed": 1},
        "protocol": {"name": "navigation-autonomous", "predict": "closest", "seed": 3, "step_noise": 0.0,
                     "turn_noise_deg": 0.0, **protocol},
    })


class CorruptedEyes:
    """The robot's camera, except that grab `at` (counted after the standing calibration views)
    shows `picture` instead: a view corrupted to look like another place."""

    def __init__(self, eyes: RobotCamera, at: int | None, picture: np.ndarray | None) -> None:
        self.eyes, self.at, self.picture, self.grabs = eyes, at, picture, 0
        self.arena, self.camera, self.preprocessing = eyes.arena, eyes.camera, eyes.preprocessing

    @property
    def focal_px(self) -> float:
        return self.eyes.focal_px

    def view(self, pose, rng, radiance=None):
        seen = self.eyes.view(pose, rng, radiance)
        if radiance is None:  # a grab on the way, not a standing calibration view
            self.grabs += 1
            if self.grabs == self.at:
                return self.picture
        return seen


@functools.cache
def _corridor():
    """A straight corridor of two textured walls, VIEWS learnt views 4.6 cm apart heading east."""
    rng = np.random.default_rng(7)
    colours = rng.uniform(0.1, 0.9, size=(5, 3))
    walls = [Box((0.95, 0.40 + side * 0.17), (0.65, 0.02), 0.25, 0.0,
                 Texture("blocks", colours, scale=0.04, grid=rng.integers(0, 5, size=(6, 40))))
             for side in (-1, 1)]
    eyes = RobotCamera(nav.arena_for(0).with_boxes(*walls), Camera(), nav.RunSpec("drive", noise_dn=1.0), Preprocessing())
    x = 0.40 + nav.VIEW_SPACING * np.arange(VIEWS)
    poses = np.stack([x, np.full_like(x, 0.40), np.zeros_like(x)], axis=1)
    images = np.stack([eyes.view(p, np.random.default_rng([11, k])) for k, p in enumerate(poses)])
    t = np.arange(VIEWS, dtype=np.int64) * nav.FRAME_PERIOD_NS
    pose6 = np.zeros((VIEWS, 6))
    pose6[:, :2] = poses[:, :2]
    sequence = Sequence("corridor", {"image": images, "log_time_ns": t, "stamp_ns": t,
                                     "motion": np.full(VIEWS, ord("F"), np.uint8), "pose": pose6})
    return eyes, sequence


def _run(at: int | None) -> tuple[Trace, dict]:
    eyes, sequence = _corridor()
    route = route_from_sequence(sequence)
    case = _case()
    codec = build_codec(case)
    reader = MemoryReader(CaseMemory(case, codec, codec.encode(run_records(sequence, 0, "navigation"))), codec,
                          "closest", case.memory.calibration_frames)
    # The corrupted grab shows the learnt view of index 1 with the sensor's noise on it again.
    picture = np.clip(sequence.fields["image"][1].astype(int)
                      + np.random.default_rng(2).integers(-2, 3, sequence.fields["image"][1].shape), 0, 255).astype(np.uint8)
    trace = drive(reader, route, CorruptedEyes(eyes, at, picture), route.poses[0], Driving.from_case(case, VIEWS), [5, 0, 0])
    return trace, drive_metrics(trace, route, 0.10)


def test_a_clean_run_down_the_corridor_makes_no_step_back():
    trace, metrics = _run(None)
    assert trace.predicted == list(range(VIEWS))
    assert metrics["errors"] == 0 and metrics["reached_goal"]


def test_one_corrupted_view_makes_exactly_one_step_back_and_it_is_counted():
    # Grab 3 (the robot at view 3) shows view 1: the closest location names index 1, one step back;
    # the robot then makes view 1's move from where it is, and the next grab names view 4.
    trace, metrics = _run(3)
    assert trace.predicted == [0, 1, 2, 1, 4, 5]
    assert metrics["errors"] == 1
    assert metrics["reached_goal"]


def test_table_iv_errors_average_the_runs_step_backs_and_distances_are_spread_over_all_grabs():
    clean, clean_metrics = _run(None)
    glitch, glitch_metrics = _run(3)
    _, sequence = _corridor()
    case = _case()
    codec = build_codec(case)
    reader = MemoryReader(CaseMemory(case, codec, codec.encode(run_records(sequence, 0, "navigation"))), codec, "closest", 5)
    reader.calibrate(np.stack([sequence.fields["image"][0]] * 5))
    made = Drives([clean_metrics, glitch_metrics], [clean, glitch], {}, codec, route_from_sequence(sequence), reader, "corridor")
    metrics, picked = autonomous_metrics(made, queries=4, dynamic=True)
    assert metrics["errors"] == 0.5 and metrics["errors_per_run"] == [0, 1]
    grabs = np.concatenate([np.asarray(clean.distances), np.asarray(glitch.distances)])
    expected = grabs[np.unique(np.linspace(0, len(grabs) - 1, 4).round().astype(int))]
    np.testing.assert_array_equal(picked, expected)
    assert metrics["dist_closest"] == pytest.approx(expected[:, 0].mean())
    assert metrics["dist_mean_all"] == pytest.approx(expected[:, 2].mean())
    assert metrics["success_rate"] == 1.0 and metrics["domain"] == "navigation"


# ---- the paper testbed ----

def _closest_and_mean(testbed: str, views: int = 8) -> tuple[float, float]:
    """Over `views` learnt positions along the route: each view with fresh noise against all views
    of another noise draw, in bits (natural binary code): mean closest, mean to all."""
    arena = nav.arena_for(0, testbed)
    spec = nav.testbed_runs(testbed)[0]
    camera = Camera()
    s = np.linspace(0.0, nav.LEARN_ROUTE.length, views)
    x, y, th = nav.LEARN_ROUTE.at(s)
    radiance = [render(arena, camera, *p) for p in zip(x, y, th, strict=True)]
    pre = Preprocessing()
    from sdmtool.experiments.drive import preprocess_view

    def views_with(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        frames = np.stack([preprocess_view(nav.apply_sensor(r, spec, rng), pre) for r in radiance])
        return np.unpackbits(frames.reshape(views, -1), axis=1)

    a, b = views_with(1), views_with(2)
    d = (a[:, None, :] != b[None, :, :]).sum(axis=2).astype(float)
    return float(d.min(axis=1).mean()), float(d.mean())


def test_the_paper_testbeds_views_are_more_alike_than_the_arenas():
    arena_closest, arena_mean = _closest_and_mean("arena")
    paper_closest, paper_mean = _closest_and_mean("paper")
    # Closest-to-mean increase: how far the route's other views lie beyond a view's own noise.
    arena_increase = (arena_mean - arena_closest) / arena_closest
    paper_increase = (paper_mean - paper_closest) / paper_closest
    assert paper_increase < 0.75 * arena_increase, (arena_closest, arena_mean, paper_closest, paper_mean)


def test_the_paper_testbed_records_the_learning_and_repeat_runs_with_its_camera():
    runs = nav.testbed_runs("paper")
    assert [r.name for r in runs] == ["learn"] + [f"repeat{k}" for k in range(1, nav.N_REPEATS + 1)]
    assert all(r.contrast == nav.PAPER_CONTRAST for r in runs)
    assert nav.testbed_runs("arena") == nav.RUNS
    assert not nav.arena_for(0, "paper").boxes and not nav.arena_for(0, "paper").cylinders
    assert nav.arena_for(0, "arena").boxes
    with pytest.raises(ValueError, match="testbed must be one of arena, paper"):
        nav.arena_for(0, "lab")


# ---- the calibration ----

def _quiet(x: float, value: float) -> None:
    pass


def test_bisect_finds_the_crossing_of_a_known_increasing_function_on_its_grid():
    best, tried = calibrate.bisect(lambda x: x * x, 2.0, 0.0, 4.0, 0.01, _quiet)
    assert best == pytest.approx(1.41)  # sqrt(2) = 1.414: 1.41 ** 2 = 1.9881 is closer than 1.42 ** 2
    assert all(abs(x / 0.01 - round(x / 0.01)) < 1e-9 for x in tried)  # every value tried on the grid
    assert len(tried) <= 12  # a bisection, not a scan: 2 ends + log2(400) steps


def test_bisect_lands_on_the_closest_value_it_tried_not_on_the_last_bracket():
    # A jittery increasing function (as JPEG, rounding and the drives make the figure): the line
    # 6000 + 690 x crosses 6653 at 0.946, but at 0.97 the jitter puts it 0.4 from the target; the
    # bisection tries 0.97 on its way and ends on the bracket [0.94, 0.95], 2.5 and 4.4 away.
    def f(x: float) -> float:
        return 6653.4 if round(x, 2) == 0.97 else 6000 + 690 * x

    best, tried = calibrate.bisect(f, 6653.0, 0.5, 4.0, 0.01, _quiet)
    assert {0.94, 0.95, 0.97} <= set(tried)
    assert best == 0.97 and tried[best] == 6653.4


def test_bisect_refuses_a_target_outside_the_range():
    with pytest.raises(SystemExit, match="not between"):
        calibrate.bisect(lambda x: x, 10.0, 0.0, 4.0, 0.01, _quiet)


def test_the_calibrated_case_is_the_bitwise_one_copy_navigation_cell(tmp_path):
    for recipe in ("recipes/replay.toml", "recipes/table4.toml"):
        case = calibrate.calibrated_case(str(ROOT / recipe))
        assert case.encoding.name == "nbc" and case.memory.copies == 1 and case.layout.preset == "navigation"
    with pytest.raises(SystemExit, match="not the bitwise one-copy case"):
        calibrate.calibrated_case(str(ROOT / "recipes/replay.toml"), "navigation-5copies_encoding=nbc")
    # What the agreement counts as fitted is what the calibration fits: recipe, row and figure,
    # and the calibration's target is the paper's figure in that cell.
    from sdmtool.paper.reference import paper_table4

    paper = paper_table4()
    for testbed, (recipe, _, target, *_rest) in calibrate.TESTBEDS.items():
        name = load_recipe(str(ROOT / recipe)).name
        fitted = [cell for cell in FITTED if cell[0] == name]
        assert len(fitted) == 1 and fitted[0][1:4] == ("navigation", "bitwise", 1), testbed
        assert paper.loc[("navigation", "bitwise", 1), fitted[0][4]] == pytest.approx(target), testbed


@pytest.mark.parametrize("testbed", sorted(calibrate.TESTBEDS))
def test_the_calibration_reruns_from_the_command_and_lands_within_2_percent(testbed, capsys, monkeypatch):
    # The whole path the calibration fits through (render, sensor, JPEG, ingest, the recipe's
    # case), at the shipped value: about 10 s of CPU each.
    monkeypatch.chdir(ROOT)
    assert calibrate.main(["--testbed", testbed, "--check"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    value, target = float(re.search(r" ([0-9.]+), target ", line).group(1)), calibrate.TESTBEDS[testbed][2]
    assert abs(value - target) / target <= calibrate.CHECK_TOLERANCE, line


def test_the_calibration_check_fails_when_the_shipped_value_is_off(capsys):
    assert calibrate._check(lambda x: 100.0 * x, 1.0, 101.9, "noise", "figure") == 0
    assert calibrate._check(lambda x: 100.0 * x, 1.0, 102.1, "noise", "figure") == 1
    assert "more than 2 % off" in capsys.readouterr().err


def test_the_agreement_headline_is_over_predicted_cells_and_counts_the_fitted_apart():
    import pandas as pd

    row = {"recipe": "table4", "domain": "navigation", "mode": "bitwise", "copies": 1,
           "dist_closest": 100.0, "paper_dist_closest": 100.0, "inc_mean_pct": 10.0, "paper_inc_mean_pct": 100.0,
           "errors": 3.0, "paper_errors": 2.0}
    cells = agreement_cells(pd.DataFrame([row]))
    assert cells.set_index("metric")["fitted"].to_dict() == {"dist_closest": False, "inc_mean_pct": True, "errors": False}
    summary = agreement_summary(cells).set_index("domain")
    # Predicted: factors 1 and 1.5; the fitted cell (factor 10) is out of the median and the count.
    assert summary.loc["navigation", "cells"] == 2 and summary.loc["navigation", "fitted"] == 1
    assert summary.loc["navigation", "median_factor"] == pytest.approx(1.25)
    assert summary.loc["navigation", "within_2x"] == 2


def test_the_drives_sensor_sees_the_paper_testbeds_camera():
    from sdmtool.experiments.drive import _eyes

    class Manifest:
        manifest = {"preprocessing": {"width": 80, "height": 64, "equalise": True}}

    eyes = _eyes(_case(testbed="paper"), Manifest())
    assert eyes.sensor.contrast == nav.PAPER_CONTRAST and not eyes.arena.boxes
    assert _eyes(_case(), Manifest()).sensor.contrast == 1.0
    assert math.isclose(eyes.focal_px, Camera().focal_px / 3)


def test_simulate_writes_the_paper_testbeds_runs_byte_identically_and_the_cli_checks_its_options(tmp_path):
    from click.testing import CliRunner

    from sdmtool.cli import main
    from sdmtool.errors import RecordingError
    from sdmtool.sim.recordings import simulate_navigation

    small = Camera(width=48, height=40)
    first = simulate_navigation(tmp_path / "a", 0, camera=small, views=3, testbed="paper")
    again = simulate_navigation(tmp_path / "b", 0, camera=small, views=3, testbed="paper")
    names = sorted(p.name for p in first)
    assert names == sorted(["contact_learn.png", "lizard_learn"] + [f"lizard_repeat{k}.bag" for k in range(1, 7)])

    def content(paths):
        return {p.name: sorted(f.read_bytes() for f in ([p] if p.is_file() else sorted(p.iterdir()))) for p in paths}

    assert content(first) == content(again)
    with pytest.raises(RecordingError, match="testbed must be one of arena, paper"):
        simulate_navigation(tmp_path / "c", 0, testbed="lab")
    result = CliRunner().invoke(main, ["simulate", "manipulation", "--testbed", "paper", "--out", str(tmp_path / "d")])
    assert result.exit_code == 2 and "--testbed applies to the navigation domain" in result.output
    assert not (tmp_path / "d").exists()
