"""Decoded ROS messages -> numpy. Dispatch tables keyed by encoding or message type, no if-chains.

Every converter raises `ValueError` with a short reason naming the message field; the caller (which
knows the file and topic) turns it into a RecordingError.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


@dataclass(frozen=True)
class PixelFormat:
    """How one sensor_msgs/Image encoding lays out a pixel and how it becomes grey uint8."""

    dtype: str  # little-endian numpy dtype of one channel
    channels: int
    to_grey: Callable[[np.ndarray], np.ndarray]


def _grey8(a: np.ndarray) -> np.ndarray:
    return a[..., 0]


def _grey16(a: np.ndarray) -> np.ndarray:
    # full 16-bit range onto 0..255 (65535 / 257 = 255)
    return (a[..., 0].astype(np.uint32) // 257).astype(np.uint8)


def _grey_float(a: np.ndarray) -> np.ndarray:
    # 32FC1 is taken as intensity in [0, 1]; NaN (no data) becomes 0
    v = np.nan_to_num(a[..., 0], nan=0.0, posinf=1.0, neginf=0.0)
    return np.rint(np.clip(v, 0.0, 1.0) * 255.0).astype(np.uint8)


def _colour(code: int) -> Callable[[np.ndarray], np.ndarray]:
    def grey(a: np.ndarray) -> np.ndarray:
        # per pixel, so a stack of frames (n, h, w, c) goes through as one tall image in one call
        tall = cv2.cvtColor(np.ascontiguousarray(a).reshape(-1, a.shape[-2], a.shape[-1]), code)
        return tall.reshape(a.shape[:-1])

    return grey


PIXEL_FORMATS: dict[str, PixelFormat] = {
    "mono8": PixelFormat("<u1", 1, _grey8),
    "8UC1": PixelFormat("<u1", 1, _grey8),
    "mono16": PixelFormat("<u2", 1, _grey16),
    "16UC1": PixelFormat("<u2", 1, _grey16),
    "32FC1": PixelFormat("<f4", 1, _grey_float),
    "rgb8": PixelFormat("<u1", 3, _colour(cv2.COLOR_RGB2GRAY)),
    "bgr8": PixelFormat("<u1", 3, _colour(cv2.COLOR_BGR2GRAY)),
    "rgba8": PixelFormat("<u1", 4, _colour(cv2.COLOR_RGBA2GRAY)),
    "bgra8": PixelFormat("<u1", 4, _colour(cv2.COLOR_BGRA2GRAY)),
}

COMPRESSED_FORMATS = ("jpeg", "png")


def image_array(msg) -> tuple[np.ndarray, str]:
    """A sensor_msgs/Image as (height, width, channels) in its own dtype (native byte order) and its encoding."""
    fmt = PIXEL_FORMATS.get(msg.encoding)
    if fmt is None:
        raise ValueError(
            f"field encoding is {msg.encoding!r}; expected one of {', '.join(PIXEL_FORMATS)}"
        )
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype(fmt.dtype)
    if msg.is_bigendian:
        dtype = dtype.newbyteorder(">")
    row_bytes = w * fmt.channels * dtype.itemsize
    data = np.asarray(msg.data, np.uint8).reshape(-1)
    if h == 0 or w == 0:
        raise ValueError(f"fields height x width are {h} x {w}; expected a non-empty image")
    if step < row_bytes or data.size < h * step:
        raise ValueError(
            f"field data has {data.size} bytes with step {step}; expected at least "
            f"height*step = {h}*{max(step, row_bytes)} bytes and step >= {row_bytes} for {w} px of {msg.encoding}"
        )
    if step == row_bytes and dtype.isnative:  # the common case: a view of the message, no copy
        return data[: h * step].view(dtype).reshape(h, w, fmt.channels), msg.encoding
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]  # drop the step padding
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(h, w, fmt.channels)
    return pixels.astype(dtype.newbyteorder("="), copy=False), msg.encoding


def pixels_grey(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """Pixels from `image_array` as grey uint8 (height, width), or a stack of them (n, height, width, c)
    as (n, height, width); cannot fail, so it may run in a worker thread."""
    return np.ascontiguousarray(PIXEL_FORMATS[encoding].to_grey(pixels))


def image_grey(msg) -> np.ndarray:
    """A sensor_msgs/Image as grey uint8 (height, width)."""
    return pixels_grey(*image_array(msg))


def compressed_payload(msg) -> tuple[np.ndarray, str]:
    """The encoded bytes of a sensor_msgs/CompressedImage and its format field, checked to be jpeg or png."""
    fmt = str(msg.format).lower()
    if not any(name in fmt for name in COMPRESSED_FORMATS):
        raise ValueError(f"field format is {msg.format!r}; expected jpeg or png")
    return np.asarray(msg.data, np.uint8).reshape(-1), fmt


def decode_grey(buffer: np.ndarray, fmt: str) -> np.ndarray:
    """Encoded jpeg or png bytes decoded by OpenCV to grey uint8 (height, width); ValueError if undecodable."""
    # decode as stored, then convert with the same weights as raw Images (PNG's own grey path differs)
    pixels = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED) if buffer.size else None
    if pixels is None:
        raise ValueError(f"field data ({buffer.size} bytes) is not a decodable {fmt.split(';')[-1].strip()} image")
    if pixels.ndim == 2:
        return pixels if pixels.dtype == np.uint8 else _grey16(pixels[..., None])
    if pixels.dtype != np.uint8:
        pixels = (pixels // 257).astype(np.uint8)
    return cv2.cvtColor(pixels, DECODED_TO_GREY[pixels.shape[2]])


def compressed_grey(msg) -> np.ndarray:
    """A sensor_msgs/CompressedImage (jpeg or png) decoded by OpenCV to grey uint8."""
    return decode_grey(*compressed_payload(msg))


DECODED_TO_GREY = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}  # OpenCV decodes to BGR(A)


GREY_IMAGE: dict[str, Callable[[object], np.ndarray]] = {IMAGE: image_grey, COMPRESSED: compressed_grey}


def joint_positions(msg, names: Sequence[str]) -> np.ndarray:
    """Positions of the named joints, in that order, converted from radians to degrees."""
    index = {name: k for k, name in enumerate(msg.name)}
    missing = [n for n in names if n not in index]
    if missing:
        raise ValueError(
            f"field name lacks joint(s) {', '.join(missing)}; expected all of {', '.join(names)} "
            f"(message has {', '.join(msg.name) or 'none'})"
        )
    position = np.asarray(msg.position, np.float64)
    if position.size != len(msg.name):
        raise ValueError(f"field position has {position.size} values for {len(msg.name)} names; expected one per name")
    values = position[[index[n] for n in names]]
    bad = ~np.isfinite(values)
    if bad.any():
        joint = names[int(np.argmax(bad))]
        raise ValueError(f"field position of joint {joint} is {values[bad][0]}; expected a finite number")
    return np.degrees(values)


def rpy_degrees(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX, as ROS tf) in degrees from a quaternion; normalised first."""
    norm = float(np.sqrt(x * x + y * y + z * z + w * w))
    if not np.isfinite(norm) or norm < 1e-9:
        raise ValueError(f"field orientation ({x}, {y}, {z}, {w}) is not a usable quaternion; expected unit length")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(np.degrees(roll)), float(np.degrees(pitch)), float(np.degrees(yaw))


def _pose6(pose) -> np.ndarray:
    p, q = pose.position, pose.orientation
    values = np.array([p.x, p.y, p.z, *rpy_degrees(q.x, q.y, q.z, q.w)], np.float64)
    if not np.isfinite(values).all():
        raise ValueError("field pose has NaN or infinite values; expected finite numbers")
    return values


POSE: dict[str, Callable[[object], np.ndarray]] = {
    POSE_STAMPED: lambda m: _pose6(m.pose),
    ODOMETRY: lambda m: _pose6(m.pose.pose),
}


def pose6(msg, msgtype: str) -> np.ndarray:
    """x, y, z (metres) and roll, pitch, yaw (degrees) of a PoseStamped or Odometry, (6,) float64."""
    return POSE[msgtype](msg)


# Motion labels from a velocity command (documented in docs/ingest.md). Turning wins over
# translation so that arcs and turns on the spot are both L/R, as the paper's robot steered.
TURN_RAD_S = 0.1  # |angular.z| at or above this is a turn: L if positive (counter-clockwise), else R
MOVE_M_S = 0.02  # |linear.x| at or above this (and not turning) is F or B; below both it is S
MOTION_CODES = b"FLRBSU"


def motion_label(vx: float, wz: float) -> int:
    """One character code (ord of F, L, R, B, S) for forward speed vx (m/s) and yaw rate wz (rad/s)."""
    if not (math.isfinite(vx) and math.isfinite(wz)):
        return ord("U")
    if abs(wz) >= TURN_RAD_S:
        return ord("L") if wz > 0 else ord("R")
    if abs(vx) >= MOVE_M_S:
        return ord("F") if vx > 0 else ord("B")
    return ord("S")


VELOCITY: dict[str, Callable[[object], tuple[float, float]]] = {
    TWIST: lambda m: (m.linear.x, m.angular.z),
    TWIST_STAMPED: lambda m: (m.twist.linear.x, m.twist.angular.z),
    ODOMETRY: lambda m: (m.twist.twist.linear.x, m.twist.twist.angular.z),
}


def motion_code(msg, msgtype: str) -> int:
    """Motion label code of a Twist, TwistStamped or Odometry message."""
    vx, wz = VELOCITY[msgtype](msg)
    return motion_label(float(vx), float(wz))


def motion_from_poses(t_ns: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Motion codes from a pose track (n, 6): forward speed in the robot frame and yaw rate between
    consecutive poses, with the same thresholds as commands. The last frame repeats the one before;
    rows with NaN poses (unmatched) are 'U'."""
    n = len(t_ns)
    codes = np.full(n, ord("U"), np.uint8)
    if n < 2:
        return codes
    dt = np.diff(t_ns).astype(np.float64) / 1e9
    yaw = np.radians(pose[:, 5])
    step = pose[1:, :2] - pose[:-1, :2]
    forward = step[:, 0] * np.cos(yaw[:-1]) + step[:, 1] * np.sin(yaw[:-1])
    dyaw = (np.diff(yaw) + np.pi) % (2 * np.pi) - np.pi
    with np.errstate(divide="ignore", invalid="ignore"):
        vx, wz = forward / dt, dyaw / dt
    for k in range(n - 1):
        codes[k] = motion_label(vx[k], wz[k]) if dt[k] > 0 else ord("U")
    codes[-1] = codes[-2]
    return codes

