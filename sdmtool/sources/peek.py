"""What `sdmtool info` shows of a topic's first message, read from its serialised bytes.

Only the leading fields of three types are read (image size and encoding, the compressed format,
the joint names), in ROS 1 or CDR serialisation, so showing them costs no typestore set-up and no
generated deserialiser: a few microseconds per topic, which keeps `info` from the index fast.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

import numpy as np

from sdmtool.sources.convert import COMPRESSED, IMAGE, JOINT_STATE, decode_grey


class _Cursor:
    """Reads primitive fields in order: ROS 1 (little-endian, packed) or CDR (after its 4-byte
    encapsulation header, either byte order, each primitive aligned to its size)."""

    def __init__(self, raw: bytes | memoryview, cdr: bool) -> None:
        raw = memoryview(raw)
        self.cdr = cdr
        self.order = ">" if cdr and raw[1] in (0, 2) else "<"  # CDR_BE / PL_CDR_BE
        self.buf = raw[4:] if cdr else raw
        self.pos = 0

    def u32(self) -> int:
        if self.cdr:
            self.pos += -self.pos % 4
        (value,) = struct.unpack_from(self.order + "I", self.buf, self.pos)
        self.pos += 4
        return value

    def raw_bytes(self) -> bytes:
        size = self.u32()
        if self.pos + size > len(self.buf):
            raise ValueError("a field runs past the end of the message")
        value = bytes(self.buf[self.pos : self.pos + size])
        self.pos += size
        return value

    def string(self) -> str:
        return self.raw_bytes().rstrip(b"\0").decode("utf-8", "replace")  # CDR counts the NUL, ROS 1 has none

    def header(self) -> None:
        """Skip a std_msgs/Header: (seq,) stamp sec and nanosec, frame_id."""
        for _ in range(2 if self.cdr else 3):
            self.u32()
        self.string()


def _image(c: _Cursor) -> str:
    c.header()
    height, width = c.u32(), c.u32()
    return f"{c.string()} {width}x{height}"


def _compressed(c: _Cursor) -> str:
    c.header()
    fmt, data = c.string(), c.raw_bytes()
    try:
        height, width = decode_grey(np.frombuffer(data, np.uint8), fmt.lower()).shape
    except ValueError:
        return f"{fmt} (first frame does not decode)"
    return f"{fmt} {width}x{height}"


def _joints(c: _Cursor) -> str:
    c.header()
    names = [c.string() for _ in range(c.u32())]
    return f"{len(names)} joint(s): {', '.join(names)}" if names else "no joint names"


PEEKS: dict[str, Callable[[_Cursor], str]] = {IMAGE: _image, COMPRESSED: _compressed, JOINT_STATE: _joints}


def message_detail(raw: bytes | memoryview, msgtype: str, kind: str) -> str:
    """Image size and encoding (or compression format), or the joint names, of one serialised
    message of a `kind` ("ros1" or "ros2") recording; empty for other types."""
    peek = PEEKS.get(msgtype)
    if peek is None:
        return ""
    try:
        return peek(_Cursor(raw, cdr=kind == "ros2"))
    except (struct.error, ValueError, IndexError):
        return "(first message is not readable)"
