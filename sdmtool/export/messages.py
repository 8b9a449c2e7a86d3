"""The messages an export writes: Foxglove's well-known schemas (protobuf, from
`foxglove-schemas-protobuf`) for images and the 3D scene, and JSON messages with a JSON schema for
the numbers that Foxglove's Plot and Raw Message panels read.

Everything here is a plain function from numbers to one message; no file is touched.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import Message

WORLD_FRAME = "world"


@dataclass(frozen=True)
class JsonKind:
    """A JSON message type: its schema name and the JSON-schema properties of its fields."""

    name: str
    properties: dict[str, Any]

    def schema(self) -> bytes:
        body = {"title": self.name, "type": "object", "properties": self.properties}
        return json.dumps(body, sort_keys=True, separators=(",", ":")).encode()


class JsonMessage(NamedTuple):
    kind: JsonKind
    value: dict[str, Any]

    def encode(self) -> bytes:
        return json.dumps(_finite(self.value), separators=(",", ":"), allow_nan=False).encode()


class Out(NamedTuple):
    """One message to write: its topic, log time (the timeline Foxglove plays) and publish time (ns)."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    message: Message | JsonMessage


INTEGER = {"type": "integer"}
NUMBER = {"type": ["number", "null"]}  # null where a value is undefined (NaN)


def object_of(names: list[str], kind: dict[str, Any]) -> dict[str, Any]:
    """A nested JSON object with one field of `kind` per name (e.g. joints by name)."""
    return {"type": "object", "properties": dict.fromkeys(names, kind)}


def _finite(value: Any) -> Any:
    """NaN and infinities are not JSON: they become null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def grey_image(view: np.ndarray, stamp_ns: int, frame_id: str) -> RawImage:
    """A (H, W) uint8 view as a mono8 foxglove.RawImage."""
    view = np.ascontiguousarray(view, dtype=np.uint8)
    height, width = view.shape
    msg = RawImage(frame_id=frame_id, width=width, height=height, encoding="mono8", step=width, data=view.tobytes())
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    return msg


def _planar_pose(pose: Pose, x: float, y: float, yaw: float) -> Pose:
    pose.position.x, pose.position.y, pose.position.z = float(x), float(y), 0.0
    pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return pose


def pose_in_frame(x: float, y: float, yaw: float, stamp_ns: int) -> PoseInFrame:
    """A robot pose on the floor (x, y in m, yaw in rad about z) in the world frame."""
    msg = PoseInFrame(frame_id=WORLD_FRAME)
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    _planar_pose(msg.pose, x, y, yaw)
    return msg


def poses_in_frame(poses: np.ndarray, stamp_ns: int) -> PosesInFrame:
    """(n, 3) x, y, yaw poses, e.g. a learnt route, in the world frame."""
    msg = PosesInFrame(frame_id=WORLD_FRAME)
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    for x, y, yaw in np.asarray(poses, dtype=np.float64):
        _planar_pose(msg.poses.add(), x, y, yaw)
    return msg


def frame_transform(child: str, x: float, y: float, yaw: float, stamp_ns: int) -> FrameTransform:
    """The world -> `child` transform of a robot at (x, y, yaw), so panels can follow it."""
    msg = FrameTransform(parent_frame_id=WORLD_FRAME, child_frame_id=child)
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    msg.translation.x, msg.translation.y = float(x), float(y)
    msg.rotation.z, msg.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return msg
