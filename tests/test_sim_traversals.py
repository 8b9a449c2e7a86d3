"""Traversal pairs (`sdmtool simulate navigation --conditions/--frames`): the other-conditions route,
the long serpentine routes, frame-by-frame writing, and the CLI's happy and error paths."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.dataset import ingest, load_dataset
from sdmtool.errors import RecordingError
from sdmtool.sim import conditions, navigation
from sdmtool.sim.camera import Camera, render
from sdmtool.sim.long_route import (
    LANE_LENGTH,
    LANE_WIDTH,
    PARTITION_HEIGHT,
    WANDER_MAX,
    lanes_for,
    make_hall,
    route_length,
    serpentine,
)
from sdmtool.sim.recordings import simulate_traversals
from sdmtool.sim.route_pairs import make_pair, write_pair
from sdmtool.sim.traversal import frame_poses
from sdmtool.sources.write import OutMessage, twist_message, write_recording

SMALL = Camera(width=48, height=40)


def _ingested(tmp_path, paths, name="ds"):
    return ingest([str(p) for p in paths], kind="navigation", out=tmp_path / name, size=(24, 20))


def test_other_conditions_pair_is_written_with_true_poses_and_read_back(tmp_path):
    paths = simulate_traversals(tmp_path / "rec", 3, condition="other", camera=SMALL)
    assert [p.name for p in paths] == ["arena_learn.mcap", "arena_other.mcap", "arena_learn.png", "arena_other.png"]
    ds = _ingested(tmp_path, paths[:2])
    learn, other = ds.sequences
    # 55 learnt views as the shipped learning run; the faster test run grabs fewer on the same stretch.
    assert len(learn) == navigation.N_VIEWS
    assert len(other) == int(np.floor((navigation.LEARN_ROUTE.length - conditions.OTHER_START_M - 0.005)
                                      / (navigation.VIEW_SPACING * conditions.OTHER_SPEED))) + 1
    assert "pose" in learn.fields and "pose" in other.fields
    # The test run starts a third of a view spacing on, a centimetre and a half to the side.
    start = np.hypot(*(other.fields["pose"][0, :2] - learn.fields["pose"][0, :2]))
    assert start == pytest.approx(np.hypot(conditions.OTHER_START_M, conditions.OTHER_LATERAL_M), abs=0.003)


def test_other_conditions_change_the_views_more_than_a_repeat_does(tmp_path):
    same = _ingested(tmp_path, simulate_traversals(tmp_path / "s", 3, condition="same", camera=SMALL)[:2], "ds_s")
    other = _ingested(tmp_path, simulate_traversals(tmp_path / "o", 3, condition="other", camera=SMALL)[:2], "ds_o")
    learn = same.sequences[0].fields["image"].astype(np.int32)
    assert np.array_equal(learn, other.sequences[0].fields["image"])  # the learning run is the same
    repeat = np.abs(same.sequences[1].fields["image"][:10].astype(np.int32) - learn[:10]).mean()
    # Another season and light seen from (about) the same places: far more change than a repeat's.
    other_first = other.sequences[1].fields["image"][:10].astype(np.int32)
    assert np.abs(other_first - learn[:10]).mean() > 2 * repeat


def test_the_season_keeps_the_geometry_and_changes_the_textures():
    arena = navigation.arena_for(0)
    autumn = conditions.season_arena(arena, 0)
    assert [b.centre for b in autumn.boxes] == [b.centre for b in arena.boxes]
    assert [(p.wall, p.start) for p in autumn.panels] == [(p.wall, p.start) for p in arena.panels]
    assert autumn.floor.shape == arena.floor.shape and not np.array_equal(autumn.floor, arena.floor)
    assert not np.allclose(autumn.panels[0].texture.colours, arena.panels[0].texture.colours)


def test_the_other_light_darkens_and_shades_the_view():
    arena, camera = navigation.arena_for(0), SMALL
    x, y, yaw = 1.0, 0.4, 0.0
    learnt = render(arena, camera, x, y, yaw)
    other = render(arena, camera, x, y, yaw, conditions.other_light(arena.size, 0))
    assert other.shape == learnt.shape
    assert other.mean() < learnt.mean()
    assert np.abs(other - learnt).mean() > 0.02


def test_the_serpentine_is_long_enough_continuous_and_inside_its_hall():
    for frames in (10, 300, 2000):
        length = route_length(frames)
        lanes = lanes_for(length)
        route = serpentine(lanes)
        assert route.length >= length
        assert lanes == 1 or serpentine(lanes - 1).length < length  # the fewest aisles that do
        step = np.hypot(*np.diff(route.xy, axis=0).T)
        assert step.max() < 0.011  # no jump between samples
        assert np.abs(np.diff(np.unwrap(route.heading))).max() < 0.03
    hall = make_hall(0, route_length(300))
    x, y = hall.route.xy.T
    assert x.min() > 0.2 and y.min() > 0.2 and x.max() < hall.arena.size[0] - 0.2 and y.max() < hall.arena.size[1] - 0.2
    assert hall.arena.size[0] == pytest.approx(LANE_LENGTH + 2 * (0.4 + 0.4))


def test_the_halls_route_wanders_inside_its_aisles_smoothly_and_clear_of_every_landmark():
    hall = make_hall(2, route_length(700))
    route = hall.route
    straight = np.unwrap(route.heading)
    step = np.hypot(*np.diff(route.xy, axis=0).T)
    assert step.max() < 0.016 and np.allclose(np.diff(route.s), step, rtol=1e-4)  # s is the arc length (chords on the turns)
    assert np.abs(route.curvature(route.s)).max() < 1 / (LANE_WIDTH / 2) + 0.1  # no bend tighter than the turns
    assert np.abs(np.diff(straight)).max() < 0.03
    # Along the aisles (x between the turns) the line leaves the centre line, by at most WANDER_MAX.
    a = 0.8
    in_aisle = (route.xy[:, 0] > a + 0.01) & (route.xy[:, 0] < a + LANE_LENGTH - 0.01)
    lane = np.floor(route.xy[in_aisle, 1] / LANE_WIDTH)
    offset = route.xy[in_aisle, 1] - (lane + 0.5) * LANE_WIDTH
    assert 0.03 < np.abs(offset).max() <= WANDER_MAX + 1e-9
    for j in np.unique(lane):
        assert np.ptp(offset[lane == j]) > 0.02, f"aisle {j} does not wander"
    # Landmarks on both sides of every aisle, each against a row, none within 0.1 m of the route.
    partitions = [b for b in hall.arena.boxes if b.half[1] == 0.02]
    landmarks = [b for b in hall.arena.boxes if b.half[1] != 0.02]
    assert {round(b.height, 3) for b in partitions} and min(b.height for b in partitions) >= PARTITION_HEIGHT[0]
    sides = {(int(np.floor(b.centre[1] / LANE_WIDTH)), b.centre[1] % LANE_WIDTH < LANE_WIDTH / 2) for b in landmarks}
    n_lanes = int(round(hall.arena.size[1] / LANE_WIDTH))
    assert sides == {(j, south) for j in range(n_lanes) for south in (True, False)}
    for b in landmarks:
        dx = np.maximum(np.abs(route.xy[:, 0] - b.centre[0]) - b.half[0], 0.0)
        dy = np.maximum(np.abs(route.xy[:, 1] - b.centre[1]) - b.half[1], 0.0)
        assert np.hypot(dx, dy).min() > 0.1


def test_another_season_keeps_the_halls_shapes_and_changes_its_textures():
    hall = make_hall(0, route_length(100))
    other = conditions.season_arena(hall.arena, 0)
    shapes = lambda arena: [(b.centre, b.half, b.height) for b in arena.boxes]  # noqa: E731
    assert shapes(other) == shapes(hall.arena)
    assert all(not np.array_equal(b.texture.colours, c.texture.colours) for b, c in zip(hall.arena.boxes, other.boxes, strict=True))


def test_culling_the_hall_changes_no_pixel():
    # Hall.view keeps only the partitions that can be seen: its renders must equal the full hall's.
    hall = make_hall(1, route_length(600))
    camera = Camera(width=64, height=48)
    for s in np.linspace(0.0, hall.route.length, 9):
        x, y, yaw = (float(v[0]) for v in hall.route.at(np.array([s])))
        culled = hall.view(x, y, yaw)
        assert len(culled.boxes) < len(hall.arena.boxes)
        assert np.array_equal(render(culled, camera, x, y, yaw), render(hall.arena, camera, x, y, yaw))


def test_a_long_route_pair_has_as_many_views_as_asked_and_poses_along_the_serpentine(tmp_path):
    pair = make_pair(0, "same", frames=120)
    times, poses = frame_poses(pair.learn)
    assert len(times) == 120 == pair.test.n_frames
    along = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert np.median(along) == pytest.approx(navigation.VIEW_SPACING, rel=0.02)
    paths = write_pair(pair, tmp_path, SMALL)
    ds = _ingested(tmp_path, paths[:2])
    assert [len(s) for s in ds.sequences] == [120, 120]
    assert np.allclose(ds.sequences[0].fields["pose"][:, :2], poses[:, :2], atol=0.003)  # the 10 Hz pose nearest each frame


def test_same_seed_same_bytes(tmp_path):
    a = simulate_traversals(tmp_path / "a", 5, condition="other", frames=30, camera=SMALL)
    b = simulate_traversals(tmp_path / "b", 5, condition="other", frames=30, camera=SMALL)
    assert [p.read_bytes() for p in a] == [p.read_bytes() for p in b]
    c = simulate_traversals(tmp_path / "c", 6, condition="other", frames=30, camera=SMALL)
    assert a[0].read_bytes() != c[0].read_bytes()


def test_a_presorted_stream_that_goes_back_in_time_is_refused_and_leaves_nothing(tmp_path):
    msgs = [twist_message("/cmd_vel", t, (0.1, 0, 0), (0, 0, 0)) for t in (2, 1)]
    with pytest.raises(ValueError, match="comes after"):
        write_recording(tmp_path / "x.mcap", iter(msgs), fmt="mcap", presorted=True)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RecordingError, match="no messages"):
        write_recording(tmp_path / "y.mcap", iter(list[OutMessage]()), fmt="mcap", presorted=True)


def test_existing_files_are_refused(tmp_path):
    simulate_traversals(tmp_path, 0, condition="same", frames=12, camera=SMALL)
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        simulate_traversals(tmp_path, 0, condition="same", frames=12, camera=SMALL)
    with pytest.raises(RecordingError, match="frames must be at least"):
        simulate_traversals(tmp_path / "short", 0, frames=3)


def test_cli_writes_a_pair_and_refuses_bad_options(tmp_path):
    runner = CliRunner()
    out = tmp_path / "rec"
    ok = runner.invoke(main, ["simulate", "navigation", "--frames", "12", "--camera", "48x40", "--out", str(out)])
    assert ok.exit_code == 0, ok.output
    assert ok.output.split() == [str(out / n) for n in ("hall12_learn.mcap", "hall12_same.mcap", "hall12_learn.png", "hall12_same.png")]
    _ingested(tmp_path, [out / "hall12_learn.mcap", out / "hall12_same.mcap"])
    assert [len(s) for s in load_dataset(tmp_path / "ds").sequences] == [12, 12]
    for args, expected in (
        (["--conditions", "other", "--testbed", "paper"], "give one or the other"),
        (["--camera", "48x40"], "--camera applies to a traversal pair"),
        (["--conditions", "other", "--camera", "big"], "--camera: size 'big' is not WIDTHxHEIGHT"),
        (["--frames", "5"], "5 is not in the range x>=10"),
    ):
        bad = runner.invoke(main, ["simulate", "navigation", "--out", str(tmp_path / "bad"), *args])
        assert bad.exit_code == 2, (args, bad.output)
        assert expected in bad.output, (args, bad.output)
    arm = runner.invoke(main, ["simulate", "manipulation", "--frames", "20", "--out", str(tmp_path / "arm")])
    assert arm.exit_code == 2 and "--frames applies to the navigation domain" in arm.output
