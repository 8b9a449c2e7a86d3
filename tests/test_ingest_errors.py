"""Every bad input of issue 4: exit code 1, one line naming file/topic/field, no traceback, nothing written."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_recordings import (
    JOINT_NAMES,
    Msg,
    image_fields,
    manipulation_streams,
    navigation_streams,
    pattern_frame,
    write_json_mcap,
    write_recording,
)

from sdmtool.cli import main


def run_ingest(tmp_path, paths, kind, *extra):
    """Ingest through the CLI; assert the failure contract and return the one error line."""
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    out = tmp_path / "datasets" / "ds"
    result = CliRunner().invoke(main, ["ingest", *map(str, paths), "--kind", kind, "--out", str(out), *extra])
    assert result.exit_code == 1, (result.exit_code, result.output, result.exception)
    assert "Traceback" not in result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.stderr
    assert result.stderr.rstrip("\n").splitlines()[-1] == errors[0]
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert after == before, "a failed ingest must leave nothing behind"
    return errors[0]


def _truncate(path, fraction):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


@pytest.mark.parametrize("suffix", [".bag", ".mcap", ".db3"])
def test_empty_file(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    line = run_ingest(tmp_path, [path], "navigation")
    assert f"{path}: file is empty (0 bytes)" in line


@pytest.mark.parametrize(("fmt", "fraction"), [("bag", 0.5), ("bag-lz4", 0.6), ("mcap", 0.5), ("plain-mcap", 0.7)])
def test_truncated_recording(tmp_path, fmt, fraction):
    path = write_recording(tmp_path, "cut", fmt, navigation_streams(n=6))
    _truncate(path, fraction)
    line = run_ingest(tmp_path, [path], "navigation")
    assert str(path) in line and "cannot" in line and "complete and uncorrupted" in line


def test_folder_that_is_not_a_bag(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.txt").write_text("x")
    assert f"{folder}: folder is not a bag (no metadata.yaml)" in run_ingest(tmp_path, [folder], "navigation")


def test_unknown_storage_suffix(tmp_path):
    path = tmp_path / "run.bag2"
    path.write_bytes(b"#ROSBAG V2.0\n")
    assert f"{path}: unknown storage format '.bag2'" in run_ingest(tmp_path, [path], "navigation")


def test_unknown_storage_plugin_in_metadata(tmp_path):
    path = write_recording(tmp_path, "run", "rosbag2-mcap", navigation_streams(n=2))
    meta = path / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: mcap", "storage_identifier: hdf5"))
    line = run_ingest(tmp_path, [path], "navigation")
    assert str(path) in line and "hdf5" in line


def test_unknown_serialisation_format(tmp_path):
    path = write_json_mcap(tmp_path / "json.mcap")
    line = run_ingest(tmp_path, [path], "navigation")
    assert str(path) in line and "/camera/image" in line and "json" in line


def test_missing_topic(tmp_path):
    path = write_recording(tmp_path, "run", "bag", navigation_streams(n=2))
    line = run_ingest(tmp_path, [path], "navigation", "--image-topic", "/front/image")
    assert f"{path}: topic '/front/image' is missing; topics there: /camera/image (sensor_msgs/msg/Image)" in line


def test_no_topic_of_the_needed_type(tmp_path):
    path = write_recording(tmp_path, "run", "bag", navigation_streams(n=2))
    line = run_ingest(tmp_path, [path], "manipulation")
    assert f"{path}: no joints topic (expected a topic of type sensor_msgs/msg/JointState)" in line


def test_unsupported_message_type(tmp_path):
    path = write_recording(tmp_path, "run", "mcap", navigation_streams(n=2))
    line = run_ingest(tmp_path, [path], "navigation", "--image-topic", "/cmd_vel")
    assert f"{path}, topic /cmd_vel: unsupported message type geometry_msgs/msg/Twist for image" in line


def test_unsupported_image_encoding(tmp_path):
    streams = navigation_streams(n=2)
    for m in streams["/camera/image"]:
        m.fields["encoding"] = "yuv422"
    path = write_recording(tmp_path, "run", "db3", streams)
    line = run_ingest(tmp_path, [path], "navigation")
    assert f"{path}, topic /camera/image, message 0: field encoding is 'yuv422'; expected one of mono8" in line


def test_corrupt_compressed_image(tmp_path):
    streams = navigation_streams(n=3, image_kind="jpeg")
    streams["/camera/image"][1].fields["data"] = b"\xff\xd8\xff\xe0 not really a jpeg"
    path = write_recording(tmp_path, "run", "rosbag2-sqlite3", streams)
    line = run_ingest(tmp_path, [path], "navigation")
    assert f"{path}, topic /camera/image, message 1: field data (" in line and "is not a decodable" in line


def test_image_size_changes_within_topic(tmp_path):
    streams = navigation_streams(n=3)
    t = streams["/camera/image"][2].log_time_ns
    streams["/camera/image"][2] = Msg("image", t, image_fields(t, pattern_frame(2, 12, 16), "rgb8"))
    path = write_recording(tmp_path, "run", "bag-bz2", streams)
    line = run_ingest(tmp_path, [path], "navigation")
    assert f"{path}, topic /camera/image, message 2: image size changed from 32x24 to 16x12" in line


def _shift_poses(streams, shift_ns):
    streams["/tool_pose"] = [Msg(m.kind, m.log_time_ns + shift_ns, {**m.fields, "stamp_ns": m.fields["stamp_ns"] + shift_ns}) for m in streams["/tool_pose"]]
    return streams


def test_no_overlapping_timestamps(tmp_path):
    path = write_recording(tmp_path, "arm", "mcap", _shift_poses(manipulation_streams(n=5), 100 * 10**9))
    line = run_ingest(tmp_path, [path], "manipulation")
    assert f"{path}, topic /tool_pose: no pose message within tolerance of any frame of /joint_states: time ranges do not overlap" in line


def test_offset_and_wrong_units_are_explained(tmp_path):
    path = write_recording(tmp_path, "arm", "mcap", manipulation_streams(n=5, pose_offset_ns=60_000_000))
    line = run_ingest(tmp_path, [path], "manipulation", "--tolerance", "0.03")
    assert "typical offset 60.0 ms exceeds the tolerance 30.0 ms" in line
    streams = manipulation_streams(n=5)
    for m in streams["/tool_pose"]:
        m.fields["stamp_ns"] //= 1000  # a driver that wrote microseconds into the stamp
    path = write_recording(tmp_path, "arm_us", "mcap", streams)
    assert "units look wrong" in run_ingest(tmp_path, [path], "manipulation")


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_joint_values(tmp_path, bad):
    streams = manipulation_streams(n=4)
    streams["/joint_states"][2].fields["position"][1] = bad  # reversed order: index 1 is j5
    path = write_recording(tmp_path, "arm", "bag", streams)
    line = run_ingest(tmp_path, [path], "manipulation", "--joints", ",".join(JOINT_NAMES))
    assert f"{path}, topic /joint_states, message 2: field position of joint j5 is {bad}; expected a finite number" in line


def test_joint_names_missing_from_some_messages(tmp_path):
    streams = manipulation_streams(n=4)
    f = streams["/joint_states"][3].fields
    f["name"], f["position"] = f["name"][1:], f["position"][1:]  # j6 gone
    path = write_recording(tmp_path, "arm", "rosbag2-mcap", streams)
    line = run_ingest(tmp_path, [path], "manipulation", "--joints", ",".join(JOINT_NAMES))
    assert f"{path}, topic /joint_states, message 3: field name lacks joint(s) j6" in line


def test_too_many_joints_without_a_choice(tmp_path):
    path = write_recording(tmp_path, "arm", "bag", manipulation_streams(n=3, names=[f"q{k}" for k in range(33)]))
    line = run_ingest(tmp_path, [path], "manipulation")
    assert f"{path}, topic /joint_states, message 0: field name holds 33 joints; expected 1 to 32" in line


def test_existing_output_is_refused_unless_forced(tmp_path):
    path = write_recording(tmp_path, "run", "bag", navigation_streams(n=2))
    out = tmp_path / "datasets" / "ds"
    runner = CliRunner()
    assert runner.invoke(main, ["ingest", str(path), "--kind", "navigation", "--out", str(out)]).exit_code == 0
    stamp = (out / "manifest.json").stat().st_mtime_ns
    line = run_ingest(tmp_path, [path], "navigation")
    assert f"{out}: output folder exists already; expected a new name, or pass --force" in line
    assert (out / "manifest.json").stat().st_mtime_ns == stamp
    result = runner.invoke(main, ["ingest", str(path), "--kind", "navigation", "--out", str(out), "--force", "--size", "8x8"])
    assert result.exit_code == 0
    assert json.loads((out / "manifest.json").read_text())["preprocessing"]["width"] == 8
    assert sorted(p.name for p in out.parent.iterdir()) == ["ds"]  # no temp or old folders left


def test_bad_options_are_usage_errors(tmp_path):
    path = write_recording(tmp_path, "run", "bag", navigation_streams(n=2))
    out = str(tmp_path / "ds")
    for extra, text in [(["--size", "80by64"], "--size"), (["--typestore", "ros3"], "--typestore 'ros3' is unknown"), (["--rate", "-1"], "--rate")]:
        result = CliRunner().invoke(main, ["ingest", str(path), "--kind", "navigation", "--out", out, *extra])
        assert result.exit_code == 2 and text in result.stderr
    assert not (tmp_path / "ds").exists()
