"""Ingest round trips: recordings written in tmp_path -> dataset -> compared with what was written."""

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_recordings import (
    FORMATS,
    JOINT_NAMES,
    T0,
    Msg,
    joint_angles_deg,
    manipulation_streams,
    navigation_streams,
    pattern_frame,
    tool_poses,
    write_recording,
)
from rosbags.rosbag1 import Reader as Ros1Reader

from sdmtool.cli import main
from sdmtool.dataset import ingest, load_dataset


def expected_frame(i: int, size=None, equalise=True) -> np.ndarray:
    # size None: ingest's default, which keeps the fixture's 32x24 frames as they are (they fit
    # within 80x64 and are never enlarged)
    grey = cv2.cvtColor(pattern_frame(i), cv2.COLOR_RGB2GRAY)
    small = grey if size is None else cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    return cv2.equalizeHist(small) if equalise else small


@pytest.mark.parametrize("fmt", FORMATS)
def test_navigation_round_trip(tmp_path, fmt):
    path = write_recording(tmp_path, "run1", fmt, navigation_streams(n=6))
    lines = []
    ds = ingest([path], kind="navigation", out=tmp_path / "ds", notify=lines.append)
    assert ds.kind == "navigation" and [s.label for s in ds.sequences] == ["run1"]
    f = ds.sequences[0].fields
    np.testing.assert_array_equal(f["image"], np.stack([expected_frame(i) for i in range(6)]))
    assert f["stamp_ns"].tolist() == [T0 + i * 100_000_000 for i in range(6)]
    assert f["log_time_ns"].tolist() == f["stamp_ns"].tolist()
    assert bytes(f["motion"]) == b"FLRBSF"
    assert f["i"].tolist() == list(range(6)) and set(f["seq_id"].tolist()) == {0}
    np.testing.assert_allclose(f["pose"][:, 0], 0.1 * np.arange(6))
    np.testing.assert_allclose(f["pose"][:, 5], np.degrees(0.1 * np.arange(6)))
    assert any("motion /cmd_vel -> /camera/image: matched 6 of 6 (max dt 1.0 ms" in line for line in lines)
    assert any("pose /ground_truth -> /camera/image: matched 6 of 6 (max dt 2.0 ms" in line for line in lines)
    loaded = load_dataset(tmp_path / "ds")
    assert loaded.sha256 == ds.sha256
    np.testing.assert_array_equal(loaded.sequences[0].fields["image"], f["image"])


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("pose_kind", ["pose", "odometry"])
def test_manipulation_round_trip(tmp_path, fmt, pose_kind):
    path = write_recording(tmp_path, "arm", fmt, manipulation_streams(n=10, pose_kind=pose_kind))
    ds = ingest([path], kind="manipulation", joints=JOINT_NAMES)
    f = ds.sequences[0].fields
    np.testing.assert_allclose(f["joints"], joint_angles_deg(10), atol=1e-9)
    xyz, rpy = tool_poses(10)
    np.testing.assert_allclose(f["pose"][:, :3], xyz, atol=1e-12)
    np.testing.assert_allclose(f["pose"][:, 3:], rpy, atol=1e-9)
    assert f["joints"].dtype == np.float64 and f["joints"].shape == (10, 6)
    assert f["stamp_ns"].tolist() == [T0 + i * 125_000_000 for i in range(10)]


def test_joint_order_defaults_to_the_message_order(tmp_path):
    path = write_recording(tmp_path, "arm", "mcap", manipulation_streams(n=4))
    ds = ingest([path], kind="manipulation")
    np.testing.assert_allclose(ds.sequences[0].fields["joints"], joint_angles_deg(4)[:, ::-1], atol=1e-9)
    assert ds.manifest["sequences"][0]["joint_names"] == JOINT_NAMES[::-1]


@pytest.mark.parametrize("image_kind", ["png", "jpeg"])
def test_compressed_camera(tmp_path, image_kind):
    path = write_recording(tmp_path, "run", "rosbag2-mcap", navigation_streams(n=4, image_kind=image_kind))
    ds = ingest([path], kind="navigation", equalise=False)
    images = ds.sequences[0].fields["image"].astype(int)
    expected = np.stack([expected_frame(i, equalise=False) for i in range(4)]).astype(int)
    diff = np.abs(images - expected)
    # png is lossless (rounding of the grey weights only); jpeg is lossy at the pattern's wrap edges
    assert diff.max() <= 1 if image_kind == "png" else diff.mean() < 2


def test_size_and_no_equalise(tmp_path):
    path = write_recording(tmp_path, "run", "bag", navigation_streams(n=3))
    ds = ingest([path], kind="navigation", size=(16, 12), equalise=False)
    np.testing.assert_array_equal(ds.sequences[0].fields["image"], np.stack([expected_frame(i, (16, 12), False) for i in range(3)]))
    assert ds.manifest["preprocessing"]["width"] == 16 and ds.manifest["preprocessing"]["equalise"] is False


def _with(streams, topic, kind, make):
    return {**{k: v for k, v in streams.items() if k != "/cmd_vel"}, topic: [Msg(kind, m.log_time_ns, make(m)) for m in streams["/cmd_vel"]]}


@pytest.mark.parametrize("kind", ["twist_stamped", "odometry"])
def test_motion_from_twist_stamped_and_odometry(tmp_path, kind):
    base = navigation_streams(n=5)
    streams = _with(base, "/vel", kind, lambda m: {**m.fields, "stamp_ns": m.log_time_ns, "position": (0, 0, 0), "orientation": (0, 0, 0, 1)})
    if kind == "odometry":
        del streams["/ground_truth"]  # else Odometry is a second pose candidate
    path = write_recording(tmp_path, "run", "mcap", streams)
    ds = ingest([path], kind="navigation")
    assert bytes(ds.sequences[0].fields["motion"]) == b"FLRBS"


def test_motion_from_pose_track_then_unknown(tmp_path):
    streams = navigation_streams(n=5)
    del streams["/cmd_vel"]
    path = write_recording(tmp_path, "run", "mcap", streams)
    lines = []
    ds = ingest([path], kind="navigation", notify=lines.append)
    # 1 m/s forward and 1 rad/s turn: turning wins
    assert bytes(ds.sequences[0].fields["motion"]) == b"LLLLL"
    assert any("motion labels from pose track on /ground_truth" in line for line in lines)
    ds = ingest([path], kind="navigation", pose_topic="none")
    assert bytes(ds.sequences[0].fields["motion"]) == b"UUUUU" and "pose" not in ds.sequences[0].fields


def test_ambiguous_topics_list_candidates_and_explicit_choice_works(tmp_path):
    streams = navigation_streams(n=3)
    streams["/camera/compressed"] = navigation_streams(n=3, image_kind="png")["/camera/image"]
    path = write_recording(tmp_path, "run", "bag", streams)
    with pytest.raises(Exception, match=r"2 candidate image topics \(/camera/compressed \(sensor_msgs/msg/CompressedImage\), /camera/image \(sensor_msgs/msg/Image\)\); choose one with --image-topic"):
        ingest([path], kind="navigation")
    ds = ingest([path], kind="navigation", image_topic="camera/image")  # no leading slash
    assert ds.manifest["sequences"][0]["topics"]["image"]["name"] == "/camera/image"


def test_out_of_order_and_duplicate_stamps_are_sorted_and_dropped_with_counts(tmp_path):
    streams = manipulation_streams(n=6)
    joints = streams["/joint_states"]
    stamps = [0, 2, 1, 3, 3, 5]  # one step back, one repeat
    streams["/joint_states"] = [Msg("joints", T0 + k * 1000, {**m.fields, "stamp_ns": T0 + s * 125_000_000}) for k, (m, s) in enumerate(zip(joints, stamps, strict=True))]
    path = write_recording(tmp_path, "arm", "db3", streams)
    lines = []
    ds = ingest([path], kind="manipulation", joints=JOINT_NAMES, notify=lines.append)
    f = ds.sequences[0].fields
    assert f["stamp_ns"].tolist() == [T0 + s * 125_000_000 for s in (0, 1, 2, 3, 5)]
    np.testing.assert_allclose(f["joints"], joint_angles_deg(6)[[0, 2, 1, 3, 5]], atol=1e-9)
    assert "warning: " + ds.manifest["warnings"][0] in lines
    assert any("1 message(s) out of order by header stamp; sorted" in w for w in ds.manifest["warnings"])
    assert any("1 duplicate header stamp(s); dropped, first kept" in w for w in ds.manifest["warnings"])


def test_resampling_keeps_the_nearest_frame_per_tick(tmp_path):
    path = write_recording(tmp_path, "arm", "bag", manipulation_streams(n=12))  # 8 Hz
    lines = []
    ds = ingest([path], kind="manipulation", rate_hz=4.0, notify=lines.append)
    f = ds.sequences[0].fields
    assert f["stamp_ns"].tolist() == [T0 + k * 250_000_000 for k in range(6)]
    assert f["i"].tolist() == list(range(6))
    assert any("resampled to 4 Hz (nearest frame to each tick): kept 6 of 12 frames" in line for line in lines)


def test_unmatched_poses_are_reported_and_dropped(tmp_path):
    streams = manipulation_streams(n=6)
    streams["/tool_pose"] = streams["/tool_pose"][:3]
    path = write_recording(tmp_path, "arm", "mcap", streams)
    lines = []
    ds = ingest([path], kind="manipulation", tolerance_s=0.05, notify=lines.append)
    assert len(ds.sequences[0]) == 3
    assert any("matched 3 of 6 (max dt 3.0 ms" in line for line in lines)
    assert any("3 joint state(s) without a tool pose within tolerance; dropped" in line for line in lines)


def test_several_recordings_become_sequences_in_input_order(tmp_path):
    a = write_recording(tmp_path, "learn", "bag", navigation_streams(n=3))
    b = write_recording(tmp_path, "replay", "rosbag2-sqlite3", navigation_streams(n=4))
    ds = ingest([a, b], kind="navigation")
    assert [s.label for s in ds.sequences] == ["learn", "replay"]
    assert [len(s) for s in ds.sequences] == [3, 4]
    assert ds.sequences[1].fields["seq_id"].tolist() == [1] * 4
    ds = ingest([a, b], kind="navigation", labels=["one", "two"])
    assert [s.label for s in ds.sequences] == ["one", "two"]


def test_cli_ingest_and_info(tmp_path):
    path = write_recording(tmp_path, "run", "rosbag2-mcap", navigation_streams(n=4))
    out = tmp_path / "datasets" / "nav"
    result = CliRunner().invoke(main, ["ingest", str(path), "--kind", "navigation", "--out", str(out), "--size", "40x32"])
    assert result.exit_code == 0, result.output
    assert "matched 4 of 4" in result.stderr
    assert f"{out}: navigation dataset, 1 sequence(s), 4 frames" in result.stdout
    assert load_dataset(out).sequences[0].fields["image"].shape == (4, 32, 40)
    result = CliRunner().invoke(main, ["info", str(path), str(out)])
    assert result.exit_code == 0
    assert "/camera/image" in result.stdout and "sensor_msgs/msg/Image" in result.stdout and "10.00" in result.stdout
    assert "run: 4 frames: image uint8[4, 32, 40]" in result.stdout
    assert f"source {path}" in result.stdout


@pytest.mark.parametrize("fmt", ["bag", "bag-bz2", "bag-lz4"])
def test_ros1_bag_with_unsorted_chunks(tmp_path, fmt):
    streams = navigation_streams(n=12)
    plain = ingest([write_recording(tmp_path, "sorted", fmt, streams)], kind="navigation")
    # one message or so per chunk, written in a random order: chunk time ranges overlap and go back
    shuffled = write_recording(tmp_path, "unsorted", fmt, streams, chunk_threshold=256, shuffle=3)
    with Ros1Reader(shuffled) as reader:
        starts = [c.start_time for c in reader.chunk_infos]
    assert len(starts) > 12 and bool(np.any(np.diff(starts) < 0))  # really unsorted chunks
    ds = ingest([shuffled], kind="navigation")
    for name, values in plain.sequences[0].fields.items():
        np.testing.assert_array_equal(ds.sequences[0].fields[name], values)
    assert not ds.manifest["warnings"]  # log-time order is restored by the reader, nothing to sort
