"""One drive along a route, rendered and turned into messages one frame at a time.

The shipped runs (`navigation.simulate_run`) render every view first and hold them all; the
traversals here (the other-conditions pair, `conditions.py`, and the long routes,
`long_route.py`) are written as they are rendered: `traversal_messages` yields the messages in
log-time order, so `write_recording(..., presorted=True)` never holds more than a chunk. They have
the shipped runs' topics, rates and message layout: JPEG camera images at 2 Hz (raw rgb8 on
request), `/cmd_vel` at 4 Hz with a stop command at the end, `/ground_truth/pose` at 10 Hz.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.arena import Arena
from sdmtool.sim.camera import Camera, Light, render
from sdmtool.sim.navigation import (
    CMD_PERIOD_NS,
    CMD_TOPIC,
    COMPRESSED_TOPIC,
    FRAME_PERIOD_NS,
    IMAGE_TOPIC,
    POSE_PERIOD_NS,
    POSE_TOPIC,
    SPEED,
    Route,
    RunSpec,
    apply_sensor,
    jpeg_bytes,
)
from sdmtool.sources.write import (
    OutMessage,
    compressed_image_message,
    image_message,
    pose_stamped_message,
    twist_message,
)

# Wavelengths (m of route) of the slow sideways and heading drifts: about the shipped runs' on
# their 2.5 m route (0.8 and 1.3 cycles a route), but fixed in metres so that a long route
# drifts as often per metre as a short one.
LATERAL_WAVELENGTH_M = 3.1
HEADING_WAVELENGTH_M = 1.9


@dataclass(frozen=True)
class Traversal:
    """A drive along `route` through a world: how it differs from the learnt drive (`spec`: offsets,
    speed, sensor), the light and its colour, its first log time and its random stream."""

    spec: RunSpec
    route: Route
    world: Callable[[float, float, float], Arena]  # the scene to render from a pose (culling)
    start_ns: int
    stream: tuple[int, ...]  # seed sequence of the traversal's random stream
    light: Light | None = None  # None: the shipped recordings' light
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # the light's colour, per channel
    frames: int | None = None  # None: as many as fit on the route at the traversal's speed

    @property
    def speed(self) -> float:
        return SPEED * self.spec.speed_factor

    @property
    def n_frames(self) -> int:
        """Views in the traversal: `frames`, or one per frame period until the route's end."""
        if self.frames is not None:
            return self.frames
        room = self.route.length - self.spec.start_m
        # 5 mm short of the end: a frame's jitter (a few ms, well under 1 mm) keeps it on the route.
        return int(np.floor((room - 0.005) / (self.speed * FRAME_PERIOD_NS / 1e9))) + 1


def constant_world(arena: Arena) -> Callable[[float, float, float], Arena]:
    """The same scene from every pose (a small arena needs no culling)."""
    return lambda x, y, yaw: arena


class _Drive:
    """The traversal's random stream and pose track: drift phases, then frame jitter, then (left
    where it is) the sensor noise, frame after frame."""

    def __init__(self, t: Traversal):
        self.t = t
        self.rng = np.random.default_rng(list(t.stream))
        self.phase = self.rng.uniform(0, 2 * np.pi, size=2)
        n = t.n_frames
        jitter = np.round(self.rng.normal(0.0, 4e6, size=n)).astype(np.int64)
        self.frame_rel = np.arange(n, dtype=np.int64) * FRAME_PERIOD_NS + jitter
        self.frame_rel[0] = 0  # the log starts with the first view

    def arclength(self, rel_ns: np.ndarray) -> np.ndarray:
        return self.t.spec.start_m + self.t.speed * (np.asarray(rel_ns, dtype=np.float64) / 1e9)

    def pose(self, rel_ns: np.ndarray) -> np.ndarray:
        """(n, 3) x, y, yaw at times since the start: the route, offset sideways and in heading."""
        spec = self.t.spec
        s = self.arclength(rel_ns)
        x, y, th = self.t.route.at(s)
        lateral = spec.lateral_m + spec.lateral_drift_m * libm.sin(
            2 * np.pi * s / LATERAL_WAVELENGTH_M + self.phase[0])
        heading = np.radians(spec.heading_deg + spec.heading_drift_deg * libm.sin(
            2 * np.pi * s / HEADING_WAVELENGTH_M + self.phase[1]))
        x = x - libm.sin(th) * lateral
        y = y + libm.cos(th) * lateral
        return np.stack([x, y, th + heading], axis=-1)


def frame_poses(t: Traversal) -> tuple[np.ndarray, np.ndarray]:
    """The log times (ns) and poses (n, 3) of the traversal's views, without rendering them."""
    drive = _Drive(t)
    return t.start_ns + drive.frame_rel, drive.pose(drive.frame_rel)


def _frames(t: Traversal, drive: _Drive, camera: Camera, raw: bool,
            keep: Callable[[int, np.ndarray], None] | None) -> Iterator[OutMessage]:
    tint = np.asarray(t.tint, dtype=np.float32)
    for k, rel in enumerate(drive.frame_rel):
        x, y, yaw = (float(v) for v in drive.pose(np.array([rel]))[0])
        radiance = render(t.world(x, y, yaw), camera, x, y, yaw, t.light)
        if t.tint != (1.0, 1.0, 1.0):
            radiance = np.clip(radiance * tint, 0.0, 1.0)
        image = apply_sensor(radiance, t.spec, drive.rng)
        if keep is not None:
            keep(k, image)
        stamp = t.start_ns + int(rel)
        if raw:
            yield image_message(IMAGE_TOPIC, stamp, image, frame_id="camera")
        yield compressed_image_message(COMPRESSED_TOPIC, stamp, jpeg_bytes(image), frame_id="camera")


def _commands(t: Traversal, drive: _Drive, end: int) -> Iterator[OutMessage]:
    for rel in range(0, end + CMD_PERIOD_NS + 1, CMD_PERIOD_NS):
        s = drive.arclength(np.array([rel]))
        omega = t.speed * float(t.route.curvature(s)[0])  # the planner's yaw rate on the route
        yield twist_message(CMD_TOPIC, t.start_ns + rel, (t.speed, 0, 0), (0, 0, omega))
        last = rel
    yield twist_message(CMD_TOPIC, t.start_ns + last + CMD_PERIOD_NS, (0, 0, 0), (0, 0, 0))


def _poses(t: Traversal, drive: _Drive, end: int) -> Iterator[OutMessage]:
    # In blocks of a thousand: one pose at a time would call the route's interpolation 50,000
    # times on a 10,000-frame traversal, all at once would hold them all.
    rel_all = np.arange(0, end + POSE_PERIOD_NS + 1, POSE_PERIOD_NS, dtype=np.int64)
    for block in range(0, len(rel_all), 1000):
        rel = rel_all[block:block + 1000]
        for r, (x, y, yaw) in zip(rel, drive.pose(rel), strict=True):
            yield pose_stamped_message(POSE_TOPIC, t.start_ns + int(r), (x, y, 0.0),
                                       (0.0, 0.0, float(libm.sin(yaw / 2)), float(libm.cos(yaw / 2))),
                                       frame_id="world")


def traversal_messages(t: Traversal, camera: Camera | None = None, *, raw: bool = False,
                       keep: Callable[[int, np.ndarray], None] | None = None) -> Iterator[OutMessage]:
    """The traversal's messages in log-time order, each view rendered when its message is due.

    `raw`: also the rgb8 image topic; `keep(k, image)` sees each camera image (a contact sheet).
    At equal times images come first, then commands, then poses, as in the shipped runs.
    """
    camera = camera or Camera()
    drive = _Drive(t)
    end = int(drive.frame_rel[-1])
    streams = (_frames(t, drive, camera, raw, keep), _commands(t, drive, end), _poses(t, drive, end))
    # heapq.merge is lazy and, for equal keys, takes the earlier stream first.
    return heapq.merge(*streams, key=lambda m: m.log_time_ns)
