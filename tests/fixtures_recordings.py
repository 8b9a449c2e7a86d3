"""Test recordings written in tmp_path with rosbags' writers and mcap-ros2-support.

Messages are described format-free as `Msg(kind, log_time_ns, fields)`; each writer builds the
message with the typestore of its format (ROS 1 Noetic or ROS 2 Humble) so the same stream can be
written as a ROS 1 bag, a rosbag2 folder (sqlite3 or MCAP storage), a bare .mcap / .db3 file, or a
plain MCAP from mcap-ros2-support. All log times are fixed, so files are the same run to run.
"""

from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

ROS1 = get_typestore(Stores.ROS1_NOETIC)
ROS2 = get_typestore(Stores.ROS2_HUMBLE)

FORMATS = (
    "bag",
    "bag-bz2",
    "bag-lz4",
    "rosbag2-sqlite3",
    "rosbag2-mcap",
    "mcap",
    "db3",
    "plain-mcap",
)

MSGTYPES = {
    "image": "sensor_msgs/msg/Image",
    "compressed": "sensor_msgs/msg/CompressedImage",
    "joints": "sensor_msgs/msg/JointState",
    "pose": "geometry_msgs/msg/PoseStamped",
    "odometry": "nav_msgs/msg/Odometry",
    "twist": "geometry_msgs/msg/Twist",
    "twist_stamped": "geometry_msgs/msg/TwistStamped",
    "string": "std_msgs/msg/String",
}


@dataclass
class Msg:
    """One message: its kind (a key of MSGTYPES), log time and the kind's own fields."""

    kind: str
    log_time_ns: int
    fields: dict = field(default_factory=dict)


Streams = dict[str, list[Msg]]  # topic -> messages


# ---- message builders (one per kind, typestore given) ----


def _time(ts, ns: int):
    return ts.types["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _header(ts, ns: int, frame: str = "base"):
    header = ts.types["std_msgs/msg/Header"]
    if ts is ROS1:
        return header(seq=0, stamp=_time(ts, ns), frame_id=frame)
    return header(stamp=_time(ts, ns), frame_id=frame)


def _vector3(ts, xyz):
    return ts.types["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _pose(ts, f: dict):
    types = ts.types
    point = types["geometry_msgs/msg/Point"](*map(float, f["position"]))
    qx, qy, qz, qw = map(float, f["orientation"])
    quat = types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)
    return types["geometry_msgs/msg/Pose"](position=point, orientation=quat)


def _twist(ts, f: dict):
    return ts.types["geometry_msgs/msg/Twist"](
        linear=_vector3(ts, f.get("linear", (0, 0, 0))),
        angular=_vector3(ts, f.get("angular", (0, 0, 0))),
    )


def build_image(ts, f: dict):
    return ts.types["sensor_msgs/msg/Image"](
        header=_header(ts, f["stamp_ns"]),
        height=int(f["height"]),
        width=int(f["width"]),
        encoding=f["encoding"],
        is_bigendian=int(f.get("is_bigendian", 0)),
        step=int(f["step"]),
        data=np.frombuffer(bytes(f["data"]), np.uint8).copy(),
    )


def build_compressed(ts, f: dict):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=_header(ts, f["stamp_ns"]),
        format=f["format"],
        data=np.frombuffer(bytes(f["data"]), np.uint8).copy(),
    )


def build_joints(ts, f: dict):
    names = list(f["name"])
    return ts.types["sensor_msgs/msg/JointState"](
        header=_header(ts, f["stamp_ns"]),
        name=names,
        position=np.asarray(f["position"], np.float64),
        velocity=np.zeros(0, np.float64),
        effort=np.zeros(0, np.float64),
    )


def build_pose(ts, f: dict):
    return ts.types["geometry_msgs/msg/PoseStamped"](header=_header(ts, f["stamp_ns"]), pose=_pose(ts, f))


def build_odometry(ts, f: dict):
    types = ts.types
    cov = np.zeros(36, np.float64)
    return types["nav_msgs/msg/Odometry"](
        header=_header(ts, f["stamp_ns"], "odom"),
        child_frame_id="base",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(ts, f), covariance=cov),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=_twist(ts, f), covariance=cov.copy()),
    )


def build_twist(ts, f: dict):
    return _twist(ts, f)


def build_twist_stamped(ts, f: dict):
    return ts.types["geometry_msgs/msg/TwistStamped"](header=_header(ts, f["stamp_ns"]), twist=_twist(ts, f))


def build_string(ts, f: dict):
    return ts.types["std_msgs/msg/String"](data=f.get("data", ""))


BUILDERS: dict[str, Callable] = {
    "image": build_image,
    "compressed": build_compressed,
    "joints": build_joints,
    "pose": build_pose,
    "odometry": build_odometry,
    "twist": build_twist,
    "twist_stamped": build_twist_stamped,
    "string": build_string,
}


# ---- writers, one per format ----


def _ordered(streams: Streams) -> list[tuple[str, Msg]]:
    """Messages of all topics in log-time order (ties keep topic order), as a recorder writes them."""
    items = [(topic, m) for topic, msgs in streams.items() for m in msgs]
    return sorted(items, key=lambda item: item[1].log_time_ns)


def _write_ros1(path: Path, streams: Streams, compression: str | None, chunk_threshold: int | None, shuffle: int | None = None) -> None:
    """A ROS 1 bag; with `shuffle` (a seed) the messages are written in a random order, so that with
    a small `chunk_threshold` the chunks' time ranges overlap and are out of order (unsorted chunks)."""
    writer = Writer1(path)
    if compression:
        writer.set_compression(Writer1.CompressionFormat[compression.upper()])
    if chunk_threshold:
        writer.chunk_threshold = chunk_threshold
    with writer:
        conns = {}
        for topic, msgs in streams.items():
            conns[topic] = writer.add_connection(topic, MSGTYPES[msgs[0].kind], typestore=ROS1)
        ordered = _ordered(streams)
        if shuffle is not None:
            ordered = [ordered[k] for k in np.random.default_rng(shuffle).permutation(len(ordered))]
        for topic, m in ordered:
            raw = ROS1.serialize_ros1(BUILDERS[m.kind](ROS1, m.fields), MSGTYPES[m.kind])
            writer.write(conns[topic], m.log_time_ns, raw)


def _write_ros2(path: Path, streams: Streams, plugin: StoragePlugin) -> None:
    with Writer2(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for topic, msgs in streams.items():
            conns[topic] = writer.add_connection(topic, MSGTYPES[msgs[0].kind], typestore=ROS2)
        for topic, m in _ordered(streams):
            raw = ROS2.serialize_cdr(BUILDERS[m.kind](ROS2, m.fields), MSGTYPES[m.kind])
            writer.write(conns[topic], m.log_time_ns, raw)


def _bare(path: Path, streams: Streams, plugin: StoragePlugin, suffix: str) -> None:
    """A bare storage file: write a rosbag2 folder beside it and keep only its storage file."""
    folder = path.with_name(path.stem + "_folder")
    _write_ros2(folder, streams, plugin)
    (folder / f"{folder.name}{suffix}").rename(path)
    shutil.rmtree(folder)


def _to_plain(obj):
    """rosbags message -> nested dict / lists for mcap-ros2-support's encoder."""
    if hasattr(obj, "__dataclass_fields__"):
        return {k: _to_plain(getattr(obj, k)) for k in obj.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(obj, np.ndarray):
        return obj.tobytes() if obj.dtype == np.uint8 else obj.tolist()
    if isinstance(obj, list):
        return [_to_plain(x) for x in obj]
    return obj


def _write_plain_mcap(path: Path, streams: Streams) -> None:
    from mcap_ros2.writer import Writer as McapRos2Writer

    tmp = path.with_name(path.name + ".part")
    with tmp.open("wb") as f:
        writer = McapRos2Writer(f)
        schemas = {}
        for msgs in streams.values():
            msgtype = MSGTYPES[msgs[0].kind]
            if msgtype not in schemas:
                text, _ = ROS2.generate_msgdef(msgtype, ros_version=2)
                schemas[msgtype] = writer.register_msgdef(msgtype, text)
        for topic, m in _ordered(streams):
            msgtype = MSGTYPES[m.kind]
            message = _to_plain(BUILDERS[m.kind](ROS2, m.fields))
            writer.write_message(topic, schemas[msgtype], message, log_time=m.log_time_ns, publish_time=m.log_time_ns)
        writer.finish()
    tmp.rename(path)


SUFFIX = {
    "bag": ".bag",
    "bag-bz2": ".bag",
    "bag-lz4": ".bag",
    "rosbag2-sqlite3": "",
    "rosbag2-mcap": "",
    "mcap": ".mcap",
    "db3": ".db3",
    "plain-mcap": ".mcap",
}


def write_recording(
    folder: Path, name: str, fmt: str, streams: Streams, *, chunk_threshold: int | None = None, shuffle: int | None = None
) -> Path:
    """Write `streams` as a recording of format `fmt` (one of FORMATS) in `folder`; returns its path.
    `chunk_threshold` and `shuffle` (see _write_ros1) apply to the ROS 1 formats."""
    path = folder / f"{name}{SUFFIX[fmt]}"
    match fmt:
        case "bag":
            _write_ros1(path, streams, None, chunk_threshold, shuffle)
        case "bag-bz2":
            _write_ros1(path, streams, "bz2", chunk_threshold, shuffle)
        case "bag-lz4":
            _write_ros1(path, streams, "lz4", chunk_threshold, shuffle)
        case "rosbag2-sqlite3":
            _write_ros2(path, streams, StoragePlugin.SQLITE3)
        case "rosbag2-mcap":
            _write_ros2(path, streams, StoragePlugin.MCAP)
        case "mcap":
            _bare(path, streams, StoragePlugin.MCAP, ".mcap")
        case "db3":
            _bare(path, streams, StoragePlugin.SQLITE3, ".db3")
        case "plain-mcap":
            _write_plain_mcap(path, streams)
        case _:
            raise ValueError(f"unknown fixture format {fmt!r}")
    return path


def write_split_rosbag2(folder: Path, name: str, parts: list[Streams]) -> Path:
    """A rosbag2 MCAP folder whose messages are split over several storage files."""
    import yaml  # ruamel-free: metadata.yaml is plain YAML

    path = folder / name
    path.mkdir()
    files, metas = [], []
    for k, streams in enumerate(parts):
        part = folder / f"{name}_part{k}"
        _write_ros2(part, streams, StoragePlugin.MCAP)
        target = f"{name}_{k}.mcap"
        (part / f"{part.name}.mcap").rename(path / target)
        metas.append(yaml.safe_load((part / "metadata.yaml").read_text()))
        files.append(target)
        shutil.rmtree(part)
    meta = metas[0]
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = files
    info["message_count"] = sum(m["rosbag2_bagfile_information"]["message_count"] for m in metas)
    starts = [m["rosbag2_bagfile_information"]["starting_time"]["nanoseconds_since_epoch"] for m in metas]
    ends = [
        m["rosbag2_bagfile_information"]["starting_time"]["nanoseconds_since_epoch"]
        + m["rosbag2_bagfile_information"]["duration"]["nanoseconds"]
        for m in metas
    ]
    info["starting_time"]["nanoseconds_since_epoch"] = min(starts)
    info["duration"]["nanoseconds"] = max(ends) - min(starts)
    counts: dict[str, int] = {}
    for m in metas:
        for t in m["rosbag2_bagfile_information"]["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] = counts.get(t["topic_metadata"]["name"], 0) + t["message_count"]
    for t in info["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    info["files"] = [
        {
            "path": f,
            "starting_time": {"nanoseconds_since_epoch": s},
            "duration": {"nanoseconds": e - s},
            "message_count": m["rosbag2_bagfile_information"]["message_count"],
        }
        for f, s, e, m in zip(files, starts, ends, metas, strict=True)
    ]
    (path / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return path


def strip_type_definitions(db3_or_folder: Path) -> None:
    """Remove the embedded message definitions of a sqlite3 rosbag2 (a bag that carries none)."""
    db = db3_or_folder if db3_or_folder.suffix == ".db3" else next(db3_or_folder.glob("*.db3"))
    with sqlite3.connect(db) as conn:
        conn.execute("DELETE FROM message_definitions")


# ---- message streams with known content ----

T0 = 1_700_000_000_000_000_000  # fixed start of every fixture recording (ns)
JOINT_NAMES = ["j1", "j2", "j3", "j4", "j5", "j6"]


def pattern_frame(i: int, height: int = 24, width: int = 32) -> np.ndarray:
    """An RGB frame that differs from frame to frame (a moving gradient), uint8 (h, w, 3)."""
    y, x = np.mgrid[0:height, 0:width]
    r = (x * 255 // max(width - 1, 1) + 7 * i) % 256
    g = (y * 255 // max(height - 1, 1) + 13 * i) % 256
    b = ((x + y) * 5 + 29 * i) % 256
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def image_fields(stamp_ns: int, array: np.ndarray, encoding: str, *, pad: int = 0, bigendian: bool = False) -> dict:
    """Fields of a sensor_msgs/Image holding `array` (h, w[, c]) with `pad` bytes after each row."""
    arr = np.ascontiguousarray(array)
    if arr.dtype.itemsize > 1:
        arr = arr.astype(arr.dtype.newbyteorder(">" if bigendian else "<"))
    h, w = arr.shape[:2]
    rows = arr.reshape(h, -1).view(np.uint8)
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    return {
        "stamp_ns": stamp_ns,
        "height": h,
        "width": w,
        "encoding": encoding,
        "is_bigendian": int(bigendian),
        "step": rows.shape[1],
        "data": rows.tobytes(),
    }


def compressed_fields(stamp_ns: int, bgr: np.ndarray, fmt: str) -> dict:
    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", bgr)
    assert ok
    return {"stamp_ns": stamp_ns, "format": f"bgr8; {fmt} compressed bgr8", "data": buf.tobytes()}


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) for the ZYX (yaw, pitch, roll) convention used by ROS tf; angles in radians."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def navigation_streams(n: int = 8, period_ns: int = 100_000_000, *, image_kind: str = "image") -> Streams:
    """Camera frames (rgb8 test pattern, or jpeg/png compressed), a Twist command per frame and a pose track.

    Commands cycle forward, left, right, back, stop so every motion label appears.
    """
    commands = [((0.3, 0, 0), (0, 0, 0)), ((0.1, 0, 0), (0, 0, 0.5)), ((0.1, 0, 0), (0, 0, -0.5)), ((-0.2, 0, 0), (0, 0, 0)), ((0, 0, 0), (0, 0, 0))]
    camera, motion, pose = [], [], []
    for i in range(n):
        t = T0 + i * period_ns
        rgb = pattern_frame(i)
        if image_kind == "image":
            camera.append(Msg("image", t, image_fields(t, rgb, "rgb8")))
        else:
            camera.append(Msg("compressed", t, compressed_fields(t, rgb[..., ::-1], image_kind)))
        lin, ang = commands[i % len(commands)]
        motion.append(Msg("twist", t + 1_000_000, {"linear": lin, "angular": ang}))
        q = quaternion_from_rpy(0.0, 0.0, 0.1 * i)
        pose.append(Msg("pose", t + 2_000_000, {"stamp_ns": t + 2_000_000, "position": (0.1 * i, 0.0, 0.0), "orientation": q}))
    return {"/camera/image": camera, "/cmd_vel": motion, "/ground_truth": pose}


def joint_angles_deg(n: int, joints: int = 6) -> np.ndarray:
    """A smooth trajectory in degrees, (n, joints)."""
    t = np.arange(n, dtype=np.float64)
    return np.stack([10 * (k + 1) * np.sin(0.1 * t + k) for k in range(joints)], axis=1)


def tool_poses(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n, 3) metres and roll, pitch, yaw (n, 3) degrees, kept away from gimbal lock."""
    t = np.arange(n, dtype=np.float64)
    xyz = np.stack([0.5 + 0.01 * t, -0.2 + 0.02 * t, 0.8 - 0.005 * t], axis=1)
    rpy = np.stack([20 * np.sin(0.2 * t), 30 * np.cos(0.1 * t), -170 + 15 * t], axis=1)
    rpy[:, 2] = (rpy[:, 2] + 180) % 360 - 180
    return xyz, rpy


def manipulation_streams(
    n: int = 12,
    period_ns: int = 125_000_000,
    *,
    pose_kind: str = "pose",
    names: Iterable[str] = JOINT_NAMES,
    pose_offset_ns: int = 3_000_000,
) -> Streams:
    """JointState (radians, reversed name order to test selection) and tool poses 3 ms later;
    as many joints as names (`joint_angles_deg` columns in name order)."""
    names = list(names)
    deg = joint_angles_deg(n, len(names))
    xyz, rpy = tool_poses(n)
    joints, poses = [], []
    for i in range(n):
        t = T0 + i * period_ns
        # store in reverse name order: ingest must select by name, not position
        joints.append(Msg("joints", t, {"stamp_ns": t, "name": names[::-1], "position": np.radians(deg[i][::-1])}))
        q = quaternion_from_rpy(*np.radians(rpy[i]))
        tp = t + pose_offset_ns
        poses.append(Msg(pose_kind, tp, {"stamp_ns": tp, "position": xyz[i], "orientation": q}))
    return {"/joint_states": joints, "/tool_pose": poses}


def write_json_mcap(path: Path, topic: str = "/camera/image") -> Path:
    """A ROS 2 MCAP whose one channel is JSON-encoded: a serialisation format we must refuse."""
    import json

    from mcap.writer import Writer

    with path.open("wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="test")
        text, _ = ROS2.generate_msgdef("sensor_msgs/msg/Image", ros_version=2)
        schema = writer.register_schema("sensor_msgs/msg/Image", "ros2msg", text.encode())
        channel = writer.register_channel(topic, "json", schema)
        writer.add_message(channel, log_time=1, publish_time=1, data=json.dumps({"height": 1}).encode())
        writer.finish()
    return path
