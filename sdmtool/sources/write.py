"""Write robot recordings from plain values: rosbag2 (MCAP storage), ROS 1 bag, plain MCAP.

Used by `sdmtool.sim` and by tests. A message is an `OutMessage`: topic, ROS 2 type name, log
time (int64 ns) and its fields as a nested dict in the message's own layout (ROS 2 field names;
missing fields take the type's defaults). Builders below make the five types the project uses.

Every writer is deterministic (times come from the messages, never the wall clock; the same
messages give the same bytes) and atomic: it writes under a temporary name beside the target and
renames at the end, so a failure leaves nothing behind. An existing target is refused unless
`overwrite=True`.
"""

from __future__ import annotations

import itertools
import os
import shutil
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from sdmtool.atomic import clear_stale, signals_held
from sdmtool.errors import RecordingError

Format = Literal["rosbag2", "rosbag1", "mcap"]
FORMATS: tuple[str, ...] = ("rosbag2", "rosbag1", "mcap")

# One typestore per ROS generation: ROS 1 headers carry `seq`, ROS 2 headers do not.
_ROS2 = get_typestore(Stores.ROS2_HUMBLE)
_ROS1 = get_typestore(Stores.ROS1_NOETIC)


@dataclass(frozen=True)
class OutMessage:
    """One message to write: topic, ROS 2 type name, log time (ns) and nested field values."""

    topic: str
    msgtype: str
    log_time_ns: int
    fields: dict[str, Any]


# ---------------------------------------------------------------- message builders


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def image_message(
    topic: str, log_time_ns: int, rgb: np.ndarray, *, stamp_ns: int | None = None,
    frame_id: str = "camera",
) -> OutMessage:
    """A `sensor_msgs/msg/Image` in rgb8 from an (H, W, 3) uint8 array."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image for {topic} must be (H, W, 3) uint8, got shape {rgb.shape}")
    height, width, _ = rgb.shape
    return OutMessage(topic, "sensor_msgs/msg/Image", int(log_time_ns), {
        "header": _header(log_time_ns if stamp_ns is None else stamp_ns, frame_id),
        "height": height, "width": width, "encoding": "rgb8", "is_bigendian": 0,
        "step": width * 3, "data": rgb.reshape(-1),
    })


def compressed_image_message(
    topic: str, log_time_ns: int, data: bytes, *, image_format: str = "jpeg",
    stamp_ns: int | None = None, frame_id: str = "camera",
) -> OutMessage:
    """A `sensor_msgs/msg/CompressedImage` holding already-encoded bytes (jpeg or png)."""
    return OutMessage(topic, "sensor_msgs/msg/CompressedImage", int(log_time_ns), {
        "header": _header(log_time_ns if stamp_ns is None else stamp_ns, frame_id),
        "format": image_format, "data": np.frombuffer(data, dtype=np.uint8),
    })


def twist_message(
    topic: str, log_time_ns: int, linear: Sequence[float], angular: Sequence[float]
) -> OutMessage:
    """A `geometry_msgs/msg/Twist` (m/s, rad/s); Twist has no header."""
    lx, ly, lz = (float(v) for v in linear)
    ax, ay, az = (float(v) for v in angular)
    return OutMessage(topic, "geometry_msgs/msg/Twist", int(log_time_ns), {
        "linear": {"x": lx, "y": ly, "z": lz}, "angular": {"x": ax, "y": ay, "z": az},
    })


def pose_stamped_message(
    topic: str, log_time_ns: int, position: Sequence[float], quaternion_xyzw: Sequence[float],
    *, stamp_ns: int | None = None, frame_id: str = "world",
) -> OutMessage:
    """A `geometry_msgs/msg/PoseStamped`: position in metres, orientation as (x, y, z, w)."""
    px, py, pz = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    return OutMessage(topic, "geometry_msgs/msg/PoseStamped", int(log_time_ns), {
        "header": _header(log_time_ns if stamp_ns is None else stamp_ns, frame_id),
        "pose": {"position": {"x": px, "y": py, "z": pz},
                 "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
    })


def joint_state_message(
    topic: str, log_time_ns: int, names: Sequence[str], positions_rad: Sequence[float], *,
    velocities: Sequence[float] | None = None, stamp_ns: int | None = None, frame_id: str = "",
) -> OutMessage:
    """A `sensor_msgs/msg/JointState` with positions in radians (the ROS convention)."""
    positions = np.asarray(positions_rad, dtype=np.float64)
    if positions.shape != (len(names),):
        raise ValueError(f"{topic}: {len(names)} joint names but positions of shape {positions.shape}")
    fields: dict[str, Any] = {
        "header": _header(log_time_ns if stamp_ns is None else stamp_ns, frame_id),
        "name": [str(n) for n in names], "position": positions,
    }
    if velocities is not None:
        fields["velocity"] = np.asarray(velocities, dtype=np.float64)
    return OutMessage(topic, "sensor_msgs/msg/JointState", int(log_time_ns), fields)


# ---------------------------------------------------------------- fields -> typed values

_BASE_DEFAULTS: dict[str, Any] = {"string": "", "bool": False, "float32": 0.0, "float64": 0.0}


def _complete(store: Typestore, msgtype: str, fields: dict[str, Any], *, where: str) -> dict:
    """The full nested dict of `msgtype` with every field present, arrays cast to their dtype.

    `serialize_cdr` does not check dtypes, so every array is cast here (a known pitfall).
    """
    _, fielddefs = store.fielddefs[msgtype]
    known = {name for name, _ in fielddefs}
    unknown = set(fields) - known
    if unknown:
        raise ValueError(f"{where}: {msgtype} has no field(s) {sorted(unknown)}")
    out: dict[str, Any] = {}
    for name, (nodetype, detail) in fielddefs:
        value = fields.get(name)
        if nodetype == Nodetype.NAME:
            out[name] = _complete(store, detail, value or {}, where=f"{where}.{name}")
        elif nodetype == Nodetype.BASE:
            basetype = detail[0]
            out[name] = _BASE_DEFAULTS.get(basetype, 0) if value is None else value
        elif nodetype in (Nodetype.SEQUENCE, Nodetype.ARRAY):
            (elem_nodetype, elem_detail), _ = detail
            if elem_nodetype != Nodetype.BASE:
                raise ValueError(f"{where}.{name}: sequences of messages are not supported")
            basetype = elem_detail[0]
            if basetype == "string":
                out[name] = [] if value is None else [str(v) for v in value]
            else:
                out[name] = np.asarray([] if value is None else value, dtype=np.dtype(basetype))
                out[name] = out[name].reshape(-1)
        else:  # pragma: no cover - the five supported types have no other node types
            raise ValueError(f"{where}.{name}: unsupported field kind {nodetype}")
    return out


def _to_object(store: Typestore, msgtype: str, complete: dict[str, Any]) -> Any:
    """Build a rosbags message object from a completed dict."""
    _, fielddefs = store.fielddefs[msgtype]
    kwargs = {}
    for name, (nodetype, detail) in fielddefs:
        value = complete[name]
        kwargs[name] = _to_object(store, detail, value) if nodetype == Nodetype.NAME else value
    return store.types[msgtype](**kwargs)


def _for_mcap_ros2(complete: dict[str, Any]) -> dict[str, Any]:
    """mcap-ros2-support's encoder wants bytes for uint8[] and lists for other arrays."""
    out: dict[str, Any] = {}
    for name, value in complete.items():
        if isinstance(value, dict):
            out[name] = _for_mcap_ros2(value)
        elif isinstance(value, np.ndarray):
            out[name] = value.tobytes() if value.dtype == np.uint8 else value.tolist()
        else:
            out[name] = value
    return out


# ---------------------------------------------------------------- writers


def _check_message(msg: OutMessage) -> None:
    if msg.msgtype not in _ROS2.fielddefs:
        raise ValueError(f"{msg.topic}: unknown message type {msg.msgtype}")
    if not 0 <= msg.log_time_ns < 2**63:
        raise ValueError(f"{msg.topic}: log time {msg.log_time_ns} ns is not a valid int64 time")


def _ordered(messages: Iterable[OutMessage]) -> list[OutMessage]:
    # Readers expect log-time order; the stable sort keeps the caller's order for equal times.
    msgs = list(messages)
    for msg in msgs:
        _check_message(msg)
    return sorted(msgs, key=lambda m: m.log_time_ns)


def _in_order(messages: Iterator[OutMessage]) -> Iterator[OutMessage]:
    """The messages one at a time, checked as `_ordered` checks them, and refused where a log time
    goes back: a stream is written as it comes, so it cannot be sorted."""
    last = -1
    for msg in messages:
        _check_message(msg)
        if msg.log_time_ns < last:
            raise ValueError(f"{msg.topic}: log time {msg.log_time_ns} ns comes after {last} ns in a presorted stream")
        last = msg.log_time_ns
        yield msg


def _write_rosbag2(target: Path, msgs: Iterable[OutMessage], compress: bool) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

    writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:  # zstd inside the MCAP chunks: a plain, widely readable MCAP file
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with writer:
        connections: dict[str, Any] = {}
        for msg in msgs:
            if msg.topic not in connections:
                connections[msg.topic] = writer.add_connection(msg.topic, msg.msgtype, typestore=_ROS2)
            full = _complete(_ROS2, msg.msgtype, msg.fields, where=msg.topic)
            data = _ROS2.serialize_cdr(_to_object(_ROS2, msg.msgtype, full), msg.msgtype)
            writer.write(connections[msg.topic], msg.log_time_ns, data)


def _write_rosbag1(target: Path, msgs: Iterable[OutMessage], compress: bool) -> None:
    from rosbags.rosbag1 import Writer

    writer = Writer(target)
    if compress:
        writer.set_compression(Writer.CompressionFormat.LZ4)
    with writer:
        connections: dict[str, Any] = {}
        seq: dict[str, int] = {}
        for msg in msgs:
            if msg.topic not in connections:
                connections[msg.topic] = writer.add_connection(msg.topic, msg.msgtype, typestore=_ROS1)
                seq[msg.topic] = 0
            fields = msg.fields
            if "header" in fields:  # ROS 1 headers count messages per topic
                fields = {**fields, "header": {**fields["header"], "seq": seq[msg.topic]}}
            seq[msg.topic] += 1
            full = _complete(_ROS1, msg.msgtype, fields, where=msg.topic)
            data = _ROS1.serialize_ros1(_to_object(_ROS1, msg.msgtype, full), msg.msgtype)
            writer.write(connections[msg.topic], msg.log_time_ns, data)


def _write_mcap(target: Path, msgs: Iterable[OutMessage], compress: bool) -> None:
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    compression = CompressionType.ZSTD if compress else CompressionType.NONE
    with target.open("xb") as stream:
        writer = Writer(stream, compression=compression)
        schemas: dict[str, Any] = {}
        for number, msg in enumerate(msgs):
            if msg.msgtype not in schemas:
                msgdef, _ = _ROS2.generate_msgdef(msg.msgtype, ros_version=2)
                schemas[msg.msgtype] = writer.register_msgdef(msg.msgtype, msgdef)
            full = _complete(_ROS2, msg.msgtype, msg.fields, where=msg.topic)
            # log_time and publish_time always given: otherwise the writer reads the wall clock.
            writer.write_message(msg.topic, schemas[msg.msgtype], _for_mcap_ros2(full),
                                 log_time=msg.log_time_ns, publish_time=msg.log_time_ns,
                                 sequence=number)
        writer.finish()


_WRITERS = {"rosbag2": _write_rosbag2, "rosbag1": _write_rosbag1, "mcap": _write_mcap}


def write_recording(
    path: Path | str, messages: Iterable[OutMessage], *, fmt: Format, overwrite: bool = False,
    compress: bool = True, presorted: bool = False,
) -> Path:
    """Write `messages` as one recording at `path` and return the path.

    fmt: "rosbag2" (a folder with metadata.yaml and `<name>.mcap`, MCAP storage, zstd chunks),
    "rosbag1" (a `.bag` file, lz4 chunks) or "mcap" (a plain ROS 2 MCAP written with
    mcap-ros2-support, zstd chunks). `compress=False` writes uncompressed chunks.
    `presorted=True`: `messages` come in log-time order already (a ValueError where one goes back)
    and are written one at a time as the iterable yields them, never all held at once: for long
    recordings rendered frame by frame.
    """
    if fmt not in _WRITERS:
        raise RecordingError(f"recording format {fmt!r} for {path} is not one of {', '.join(FORMATS)}")
    path = Path(path)
    if path.exists() and not overwrite:
        raise RecordingError(f"{path} exists already; refusing to overwrite it (use --force)")
    msgs: Iterable[OutMessage]
    if presorted:
        stream = iter(messages)
        first = next(stream, None)
        if first is None:
            raise RecordingError(f"{path}: no messages to write")
        msgs = _in_order(itertools.chain([first], stream))
    else:
        msgs = _ordered(messages)
        if not msgs:
            raise RecordingError(f"{path}: no messages to write")
    # The temporary folder sits beside the target so the final rename stays on one filesystem;
    # inside it the recording already has its final name (rosbag2 names its storage file after it).
    clear_stale(path)  # what a writer killed outright (kill -9) left beside it
    staging = path.parent / f".{path.name}.tmp-{os.getpid()}"
    old = staging / f"{path.name}.old"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir()
        try:
            built = staging / path.name
            _WRITERS[fmt](built, msgs, compress)
            with signals_held():  # an interrupt waits for the swap
                if path.exists():  # overwrite: move the old one aside first, drop it after the swap
                    path.rename(old)
                built.rename(path)
        except BaseException:
            with signals_held():
                if old.exists() and not path.exists():  # the swap failed: put the old recording back
                    old.rename(path)
            raise
        finally:
            with signals_held():  # and the clean-up is never cut short
                shutil.rmtree(staging, ignore_errors=True)
    except OSError as err:
        raise RecordingError(f"{path}: cannot write there ({err.strerror or err})") from None
    return path
