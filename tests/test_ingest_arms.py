"""Manipulation ingest for any arm: 1 to 32 joints chosen by name or taken in message order, the tool
pose optional, one joint order and one item shape for every recording of a dataset."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_recordings import joint_angles_deg, manipulation_streams, write_recording
from test_ingest_errors import run_ingest

from sdmtool.cli import main
from sdmtool.dataset import ingest, load_dataset

ARM7 = [f"panda_joint{k}" for k in range(1, 8)]
FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


def joints_only(n: int = 6, names=ARM7) -> dict:
    streams = manipulation_streams(n=n, names=names)
    del streams["/tool_pose"]
    return streams


@pytest.mark.parametrize("fmt", ["bag", "rosbag2-mcap"])
def test_seven_joints_without_a_pose_topic_make_a_joints_only_dataset(tmp_path, fmt):
    path = write_recording(tmp_path, "demo", fmt, joints_only())
    out = tmp_path / "ds"
    result = CliRunner().invoke(main, ["ingest", str(path), "--kind", "manipulation", "--out", str(out), "--joints", ",".join(ARM7)])
    assert result.exit_code == 0, result.output
    only = [line for line in result.stderr.splitlines() if "joints only" in line]
    assert only == [f"dataset has joints only (no pose topic in {path}): items hold 7 joints, seq_id and i"]
    ds = load_dataset(out)
    fields = ds.sequences[0].fields
    assert sorted(fields) == ["i", "joints", "log_time_ns", "seq_id", "stamp_ns"]
    np.testing.assert_allclose(fields["joints"], joint_angles_deg(6, 7), atol=1e-9)  # degrees, in --joints order
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["joint_names"] == ARM7 and manifest["units"]["joints"] == "degrees"
    assert manifest["preprocessing"] == {"joints": "radians -> degrees"}


def test_without_joints_option_every_joint_in_message_order(tmp_path):
    # the fixture writes names in reverse order: message order is 7..1
    ds = ingest([write_recording(tmp_path, "demo", "bag", joints_only())], kind="manipulation")
    assert ds.manifest["joint_names"] == ARM7[::-1]
    np.testing.assert_allclose(ds.sequences[0].fields["joints"], joint_angles_deg(6, 7)[:, ::-1], atol=1e-9)


def test_joints_option_picks_the_arm_out_of_arm_and_fingers(tmp_path):
    path = write_recording(tmp_path, "demo", "rosbag2-mcap", joints_only(names=[*ARM7, *FINGERS]))
    ds = ingest([path], kind="manipulation", joints=ARM7)
    assert ds.sequences[0].fields["joints"].shape == (6, 7)
    np.testing.assert_allclose(ds.sequences[0].fields["joints"], joint_angles_deg(6, 9)[:, :7], atol=1e-9)


def test_later_recordings_follow_the_first_recordings_joint_order(tmp_path):
    first = write_recording(tmp_path, "a", "bag", joints_only())
    streams = joints_only()
    for m in streams["/joint_states"]:  # the same joints, listed in another order
        order = np.argsort(m.fields["name"])[::-1]
        m.fields["name"] = [m.fields["name"][k] for k in order]
        m.fields["position"] = m.fields["position"][order]
    second = write_recording(tmp_path, "b", "mcap", streams)
    ds = ingest([first, second], kind="manipulation")
    np.testing.assert_allclose(ds.sequences[1].fields["joints"], ds.sequences[0].fields["joints"], atol=1e-9)
    assert [s["joint_names"] for s in ds.manifest["sequences"]] == [ARM7[::-1], ARM7[::-1]]


def test_pose_topic_none_drops_the_pose(tmp_path):
    path = write_recording(tmp_path, "arm", "bag", manipulation_streams(n=4))
    notes = []
    ds = ingest([path], kind="manipulation", pose_topic="none", notify=notes.append)
    assert "pose" not in ds.sequences[0].fields
    assert "dataset has joints only (--pose-topic none): items hold 6 joints, seq_id and i" in notes
    with_pose = ingest([path], kind="manipulation")
    assert with_pose.sequences[0].fields["pose"].shape == (4, 6)


def test_one_joint_is_enough(tmp_path):
    ds = ingest([write_recording(tmp_path, "arm", "bag", joints_only(names=["slide"]))], kind="manipulation")
    assert ds.sequences[0].fields["joints"].shape == (6, 1) and ds.manifest["joint_names"] == ["slide"]


# ---- errors: exit code, one line naming the file / topic / field, nothing written ----


def test_a_recording_without_the_pose_the_first_had_is_refused(tmp_path):
    with_pose = write_recording(tmp_path, "a", "bag", manipulation_streams(n=4))
    without = write_recording(tmp_path, "b", "bag", joints_only(4, names=["j1", "j2", "j3", "j4", "j5", "j6"]))
    line = run_ingest(tmp_path, [with_pose, without], "manipulation")
    assert line == (
        f"error: {without}: no pose topic, but the first recording has one (/tool_pose); "
        "expected a pose topic in every recording, or --pose-topic none for joints only"
    )
    line = run_ingest(tmp_path, [without, with_pose], "manipulation")
    assert line == f"error: {with_pose}, topic /tool_pose: a tool pose, but the first recording has none; pass --pose-topic none to ingest joints only"


def test_a_later_recording_lacking_a_joint_is_refused(tmp_path):
    first = write_recording(tmp_path, "a", "bag", joints_only())
    second = write_recording(tmp_path, "b", "bag", joints_only(names=ARM7[:6]))
    line = run_ingest(tmp_path, [first, second], "manipulation")
    assert f"error: {second}, topic /joint_states, message 0: field name lacks joint(s) panda_joint7" in line


def test_repeated_joint_names_in_messages_are_refused(tmp_path):
    path = write_recording(tmp_path, "arm", "bag", joints_only(names=["a", "b", "a"]))
    line = run_ingest(tmp_path, [path], "manipulation")
    assert line == f"error: {path}, topic /joint_states, message 0: field name repeats joint(s) a; expected each joint once"


@pytest.mark.parametrize(
    ("joints", "message"),
    [
        (",".join(f"q{k}" for k in range(33)), "--joints names 33 joint(s); expected 1 to 32, comma-separated"),
        ("a,,b", "--joints 'a,,b' has an empty name; expected names separated by single commas"),
        ("a,b,a", "--joints names a more than once; expected each joint once"),
    ],
)
def test_bad_joints_option_is_a_usage_error(tmp_path, joints, message):
    path = write_recording(tmp_path, "arm", "bag", joints_only())
    out = tmp_path / "ds"
    result = CliRunner().invoke(main, ["ingest", str(path), "--kind", "manipulation", "--out", str(out), "--joints", joints])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert result.stderr.strip() == f"error: {message}"
    assert not out.exists()
