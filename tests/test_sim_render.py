"""The arena camera: real pinhole geometry, repeatable views, similarity falling with distance."""

import numpy as np
import pytest

from sdmtool.sim.arena import ARENA_X, ARENA_Y, Arena, Cylinder, Texture, WallPanel, clearance
from sdmtool.sim.camera import Camera, render
from sdmtool.sim.navigation import (
    LEARN_ROUTE,
    N_VIEWS,
    OCCLUDER,
    OTHER_ROUTE,
    REPEAT_NOISE_DN,
    RUNS,
    VIEW_SPACING,
    RunSpec,
    apply_sensor,
    arena_for,
)


@pytest.fixture(scope="module")
def arena():
    return arena_for(0)


def _grey(img):
    return img.mean(axis=2)


def test_same_pose_renders_identically_twice(arena):
    cam = Camera()
    a = render(arena, cam, 1.0, 0.5, 0.3)
    b = render(arena_for(0), Camera(), 1.0, 0.5, 0.3)
    assert a.shape == (cam.height, cam.width, 3)
    assert np.array_equal(a, b)


def test_neighbouring_route_views_are_more_alike_than_distant_ones(arena):
    cam = Camera()
    steps = [1, 2, 4, 8, 16]  # 4.6 cm to 74 cm along the route
    starts = range(0, 10)
    views = {}
    for i in set(s + k for s in starts for k in [0, *steps]):
        x, y, th = LEARN_ROUTE.at(np.array(i * VIEW_SPACING))
        views[i] = _grey(render(arena, cam, float(x), float(y), float(th)))
    mean_dist = [np.mean([np.abs(views[s] - views[s + k]).mean() for s in starts]) for k in steps]
    assert all(a < b for a, b in zip(mean_dist, mean_dist[1:], strict=False)), mean_dist


def test_a_small_sideways_offset_changes_the_view_less_than_driving_on():
    arena = arena_for(3)
    cam = Camera()
    x, y, th = (float(v) for v in LEARN_ROUTE.at(np.array(0.6)))
    base = _grey(render(arena, cam, x, y, th))
    side = _grey(render(arena, cam, x - 0.03 * np.sin(th), y + 0.03 * np.cos(th), th))
    x2, y2, th2 = (float(v) for v in LEARN_ROUTE.at(np.array(1.1)))
    ahead = _grey(render(arena, cam, x2, y2, th2))
    assert 0 < np.abs(base - side).mean() < np.abs(base - ahead).mean()


def _test_arena(cylinder):
    """Plain grey walls and floor and one red cylinder: its image position is easy to predict."""
    grey = Texture("plain", np.array([[0.5, 0.5, 0.5]]))
    panels = tuple(WallPanel(w, 0.0, grey) for w in range(4))
    floor = np.full((int(ARENA_Y / 0.003), int(ARENA_X / 0.003), 3), 0.5, np.float32)
    return Arena(floor, panels, (), (cylinder,), grey, grey)


def test_pinhole_projection_puts_an_object_where_geometry_says():
    # A red cylinder 1.2 m ahead and 0.2 m to the left of a camera looking along +x.
    cam = Camera(pitch_deg=0.0)
    cyl = Cylinder((0.3 + cam.forward_offset + 1.2, 1.1 + 0.2), 0.05, 0.6,
                   Texture("plain", np.array([[0.9, 0.05, 0.05]])))
    img = render(_test_arena(cyl), cam, 0.3, 1.1, 0.0)
    red = (img[:, :, 0] > 0.5) & (img[:, :, 1] < 0.2)
    cols = np.flatnonzero(red.any(axis=0))
    f, cx = cam.focal_px, (cam.width - 1) / 2
    # Left of the optical axis by f * 0.2 / 1.2 px; the silhouette's half width is close to
    # f * r / d (tangent lines of a circle at distance d).
    assert cols.mean() == pytest.approx(cx - f * 0.2 / 1.2, abs=1.0)
    assert len(cols) == pytest.approx(2 * f * 0.05 / np.hypot(1.2, 0.2), abs=2.0)
    # Its foot on the floor (z = 0) lies mount_height below the horizon at distance 1.2 m.
    rows = np.flatnonzero(red.any(axis=1))
    cy = (cam.height - 1) / 2
    assert rows.max() == pytest.approx(cy + f * cam.mount_height / (1.2 - 0.05), abs=2.0)


def test_moving_closer_makes_the_object_bigger():
    cam = Camera(pitch_deg=0.0)
    cyl = Cylinder((2.0, 1.1), 0.05, 0.6, Texture("plain", np.array([[0.9, 0.05, 0.05]])))
    arena = _test_arena(cyl)
    widths = []
    for x in (0.3, 0.8, 1.3):
        img = render(arena, cam, x, 1.1, 0.0)
        widths.append(int(((img[:, :, 0] > 0.5) & (img[:, :, 1] < 0.2)).any(axis=0).sum()))
    assert widths[0] < widths[1] < widths[2]


def test_routes_keep_clear_of_walls_and_objects(arena):
    assert LEARN_ROUTE.length / (N_VIEWS - 1) == pytest.approx(VIEW_SPACING)
    assert clearance(arena, LEARN_ROUTE.xy) > 0.15
    assert clearance(arena, OTHER_ROUTE.xy) > 0.15
    assert clearance(arena.with_boxes(OCCLUDER), LEARN_ROUTE.xy) > 0.1
    # the occluder stands close enough to the route to be in view
    assert clearance(arena.with_boxes(OCCLUDER), LEARN_ROUTE.xy) < clearance(arena, LEARN_ROUTE.xy)


def test_sensor_model_brightness_contrast_and_noise():
    flat = np.full((64, 80, 3), 0.5, np.float32)
    rng = np.random.default_rng(1)
    clean = apply_sensor(flat, RunSpec("x", noise_dn=0.0), rng).astype(float)
    # vignetting darkens the corners, the centre stays at mid grey
    assert clean[32, 40].mean() == pytest.approx(127.5, abs=1.0)
    assert clean[0, 0].mean() < clean[32, 40].mean()
    brighter = apply_sensor(flat, RunSpec("x", noise_dn=0.0, brightness=0.1), rng).astype(float)
    assert (brighter - clean)[20:44, 30:50].mean() == pytest.approx(25.5, abs=1.0)
    noisy = apply_sensor(flat, RunSpec("x", noise_dn=3.0), rng).astype(float)
    assert (noisy - clean)[16:48, 20:60].std() == pytest.approx(3.0, rel=0.1)


def test_paper_like_runs_differ_from_learning_by_drift_and_noise_only():
    repeats = [r for r in RUNS if r.name.startswith("repeat")]
    assert [r.name for r in repeats] == [f"repeat{k}" for k in range(1, 7)]
    for r in repeats:
        assert r == RunSpec(r.name, lateral_drift_m=0.001, heading_drift_deg=0.1, noise_dn=REPEAT_NOISE_DN)
    # Added after the older runs, so those keep their random streams (and shipped bytes).
    assert [r.name for r in RUNS[:8]] == ["learn", *(f"robust{k}" for k in range(1, 7)), "other"]


def test_robustness_runs_differ_from_learning_in_the_ways_the_issue_lists():
    tests = [r for r in RUNS if r.name.startswith("robust")]
    assert len(tests) >= 6
    assert any(r.occluder for r in tests)
    assert any(r.blur_px > 0 for r in tests)
    assert any(r.brightness != 0 or r.contrast != 1 for r in tests)
    assert all(r.noise_dn > RUNS[0].noise_dn for r in tests)
    offsets = [max(abs(r.lateral_m), abs(r.lateral_drift_m)) for r in tests]
    assert all(o <= 0.05 for o in offsets) and sum(o > 0 for o in offsets) >= 5
    assert any(r.route == "other" for r in RUNS)
