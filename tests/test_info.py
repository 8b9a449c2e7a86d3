"""`sdmtool info`: counts and spans from each container's index (the same as a full pass), what the
first message of image and joint topics says, a full pass on request or without an index, and a
recording of services only."""

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_recordings import (
    FORMATS,
    ROS2,
    T0,
    manipulation_streams,
    navigation_streams,
    write_recording,
    write_split_rosbag2,
)

from sdmtool.cli import main
from sdmtool.sources import open_recording
from sdmtool.sources.index import read_index

SRV_DEFINITION = """================================================================================
SRV: example_interfaces/srv/AddTwoInts
int64 a
int64 b
---
int64 sum
"""


def streams_of_every_kind() -> dict:
    streams = navigation_streams(n=7)
    compressed = navigation_streams(n=5, image_kind="jpeg")["/camera/image"]
    return {**streams, "/camera/compressed": compressed, **manipulation_streams(n=9)}


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_index_gives_what_a_full_pass_counts(tmp_path, fmt):
    path = write_recording(tmp_path, "run", fmt, streams_of_every_kind())
    index = read_index(path)
    assert index is not None, "every fixture format has an index"
    indexed = index.topics
    with open_recording(path) as rec:
        assert indexed == rec.summaries()
        assert index.details == rec.first_message_details(index.details) and len(index.details) == 3
    counts = {s.name: s.count for s in indexed}
    assert counts == {"/camera/image": 7, "/cmd_vel": 7, "/ground_truth": 7, "/camera/compressed": 5, "/joint_states": 9, "/tool_pose": 9}
    image = next(s for s in indexed if s.name == "/camera/image")
    assert (image.start_ns, image.end_ns) == (T0, T0 + 6 * 100_000_000)


@pytest.mark.parametrize("fmt", ["bag", "bag-bz2", "bag-lz4"])
def test_ros1_bags_with_unsorted_chunks_are_indexed_like_sorted_ones(tmp_path, fmt):
    # about one message per chunk, written in a random order: chunk time ranges overlap and go back
    path = write_recording(tmp_path, "unsorted", fmt, streams_of_every_kind(), chunk_threshold=256, shuffle=3)
    index = read_index(path)
    with open_recording(path) as rec:
        assert len(rec.reader.readers[0].chunks) > 20
        assert index.topics == rec.summaries()
        assert index.details == rec.first_message_details(index.details)


def test_split_rosbag2_index_covers_every_storage_file(tmp_path):
    parts = [navigation_streams(n=3), {k: [m.__class__(m.kind, m.log_time_ns + 10**9, m.fields) for m in v] for k, v in navigation_streams(n=4).items()}]
    path = write_split_rosbag2(tmp_path, "split", parts)
    indexed = read_index(path).topics
    with open_recording(path) as rec:
        assert indexed == rec.summaries()
    assert {s.name: s.count for s in indexed}["/camera/image"] == 7


@pytest.mark.parametrize(("fmt", "kind"), [("bag", "ros1"), ("rosbag2-mcap", "ros2"), ("plain-mcap", "ros2"), ("db3", "ros2")])
def test_info_names_image_size_encoding_and_joint_names(tmp_path, fmt, kind):
    path = write_recording(tmp_path, "run", fmt, streams_of_every_kind())
    result = CliRunner().invoke(main, ["info", str(path)])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == f"{path}: {kind} recording, 6 topic(s) (from the index)"
    row = {line.split()[0]: line for line in lines[2:]}
    assert row["/camera/image"].endswith("rgb8 32x24")
    assert row["/camera/compressed"].endswith("bgr8; jpeg compressed bgr8 32x24")
    assert row["/joint_states"].endswith("6 joint(s): j6, j5, j4, j3, j2, j1")
    assert row["/cmd_vel"].split()[-1] == "0.600"  # no detail for a Twist: the duration ends the row
    scanned = CliRunner().invoke(main, ["info", str(path), "--scan"])
    assert scanned.stdout.splitlines()[0] == f"{path}: {kind} recording, 6 topic(s) (full pass)"
    assert scanned.stdout.splitlines()[1:] == lines[1:]  # the same figures either way


def _joint_mcap(path: Path, *, chunk_size: int | None) -> Path:
    """A ROS 2 MCAP of two JointState topics: unchunked (no chunk or message indexes in its
    summary) when chunk_size is None, else in many small chunks."""
    from mcap.writer import Writer

    from sdmtool.sources.write import _ROS2, _complete, _to_object, joint_state_message

    with path.open("wb") as f:
        writer = Writer(f, use_chunking=chunk_size is not None, chunk_size=chunk_size or 1024)
        writer.start(profile="ros2", library="test")
        text, _ = ROS2.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)
        schema = writer.register_schema("sensor_msgs/msg/JointState", "ros2msg", text.encode())
        channels = {topic: writer.register_channel(topic, "cdr", schema) for topic in ("/joint_states", "/gripper")}
        for k in range(40):
            topic = "/gripper" if k % 3 == 0 else "/joint_states"
            msg = joint_state_message(topic, T0 + k * 10**8, ["a", "b"], np.radians([k, -k]))
            full = _complete(_ROS2, msg.msgtype, msg.fields, where=msg.topic)
            data = _ROS2.serialize_cdr(_to_object(_ROS2, msg.msgtype, full), msg.msgtype)
            writer.add_message(channels[topic], log_time=msg.log_time_ns, publish_time=msg.log_time_ns, data=data)
        writer.finish()
    return path


def test_an_mcap_in_many_chunks_is_indexed_over_all_of_them(tmp_path):
    from mcap.reader import make_reader

    path = _joint_mcap(tmp_path / "chunks.mcap", chunk_size=300)
    with path.open("rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) > 5
    indexed = read_index(path).topics
    with open_recording(path) as rec:
        assert indexed == rec.summaries()
    assert [(s.name, s.count, s.start_ns, s.end_ns) for s in indexed] == [
        ("/gripper", 14, T0, T0 + 39 * 10**8), ("/joint_states", 26, T0 + 10**8, T0 + 38 * 10**8)]


def test_a_recording_without_an_index_gets_a_full_pass(tmp_path):
    path = _joint_mcap(tmp_path / "stream.mcap", chunk_size=None)
    assert read_index(path) is None
    result = CliRunner().invoke(main, ["info", str(path)])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == f"{path}: ros2 recording, 2 topic(s) (full pass: the recording has no index)"
    assert lines[3].split()[:3] == ["/joint_states", "sensor_msgs/msg/JointState", "26"] and lines[3].endswith("2 joint(s): a, b")


def _service_bag(path: Path, with_topic: bool = False) -> Path:
    """A rosbag2 MCAP as `ros2 bag record --services` writes it: the service's raw definition as schema."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/add_two_ints/_service_event", "example_interfaces/srv/AddTwoInts_Event", msgdef=SRV_DEFINITION, rihs01="RIHS01_" + "0" * 64)
        for k in range(3):
            writer.write(conn, T0 + k, bytes(48))
        if with_topic:
            text = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=ROS2)
            writer.write(text, T0 + 5, ROS2.serialize_cdr(ROS2.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    return path


def test_a_recording_of_services_only_says_so(tmp_path):
    folder = _service_bag(tmp_path / "services")
    for path in (folder, folder / "services.mcap"):
        result = CliRunner().invoke(main, ["info", str(path)])
        assert result.exit_code == 0, result.output
        assert result.stdout.splitlines() == [
            f"{path}: ros2 recording with services only, no topics; 1 service(s):",
            "  /add_two_ints (example_interfaces/srv/AddTwoInts): 3 event(s)",
        ]


def test_ingest_of_services_only_is_one_line(tmp_path):
    from test_ingest_errors import run_ingest

    folder = _service_bag(tmp_path / "services")
    line = run_ingest(tmp_path, [folder], "manipulation")
    assert line == f"error: {folder}: holds services only, no topics (1 service(s): /add_two_ints (example_interfaces/srv/AddTwoInts)); expected a recording with topics"


def test_services_beside_topics_are_listed_from_the_index_and_named_in_a_full_pass_error(tmp_path):
    folder = _service_bag(tmp_path / "mixed", with_topic=True)
    result = CliRunner().invoke(main, ["info", str(folder)])
    assert result.exit_code == 0, result.output
    rows = [line.split()[:3] for line in result.stdout.splitlines()[2:]]
    assert rows == [["/add_two_ints/_service_event", "example_interfaces/srv/AddTwoInts_Event", "3"], ["/chatter", "std_msgs/msg/String", "1"]]
    # the full pass needs rosbags to parse every type definition, and it cannot parse a service's
    result = CliRunner().invoke(main, ["info", "--scan", str(folder)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert result.stderr.startswith(f"error: {folder}: cannot open the recording")
    assert "its service channel(s) /add_two_ints/_service_event carry definitions rosbags cannot read" in result.stderr


def test_a_bad_typestore_is_refused_even_where_the_index_needs_none(tmp_path):
    path = write_recording(tmp_path, "run", "bag", navigation_streams(n=2))
    result = CliRunner().invoke(main, ["info", str(path), "--typestore", "ros3"])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert result.stderr.startswith("error: --typestore 'ros3' is unknown; expected one of ")
