"""Lizard's runs through the arena: a learning run of 55 views and test runs that differ from it.

The learning route is a straight stretch, a 90 degree left arc and another straight (about 2.5 m,
one view every 4.6 cm, at 2 Hz while driving at about 0.09 m/s). Two sets of test runs drive it:

- repeat1..6, the paper-like runs behind Table IV: the robot retraces the learnt route with a
  small odometry drift (a millimetre to the side, a tenth of a degree in heading, slowly varying)
  and sensor noise only. Their noise amplitude (`REPEAT_NOISE_DN`) is the one figure calibrated
  on the paper, by `python -m sdmtool.sim.calibrate` (docs/simulation.md);
- robust1..6, harder runs the way a second run of a real robot could go: a few cm to the side and a
  few degrees off in heading (constant plus a slow drift), slightly different speed and start,
  different lighting (brightness and contrast), more sensor noise, slight blur, and in one run an
  object that was not there when learning.

One more run drives a different path through the same arena ("not in memory").

Each run becomes a list of `OutMessage`s: camera images (raw rgb8 and/or JPEG), the motion command
(`geometry_msgs/Twist` at 4 Hz, a zero command after the last view) and the ground-truth pose
(`PoseStamped` at 10 Hz, frame "world"). Header stamps equal log times.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import cv2
import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.arena import Arena, Box, Texture, make_arena
from sdmtool.sim.camera import Camera, render
from sdmtool.sources.write import (
    OutMessage,
    compressed_image_message,
    image_message,
    pose_stamped_message,
    twist_message,
)

IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
CMD_TOPIC = "/cmd_vel"
POSE_TOPIC = "/ground_truth/pose"

N_VIEWS = 55  # the paper's learnt sequence
FRAME_PERIOD_NS = 500_000_000  # camera at 2 Hz
CMD_PERIOD_NS = 250_000_000  # motion command at 4 Hz
POSE_PERIOD_NS = 100_000_000  # ground truth at 10 Hz
FRAME_PERIOD_S = FRAME_PERIOD_NS / 1e9
JPEG_QUALITY = 85
EPOCH_NS = 1_244_196_000 * 1_000_000_000  # 2009-06-05 10:00:00 UTC, a fixed day at ICDL 2009
RUN_GAP_NS = 300 * 1_000_000_000  # each run starts five minutes after the previous one


@dataclass(frozen=True)
class Route:
    """A path on the floor sampled every millimetre: arclength, position, heading."""

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x, y, heading at arclengths `s` (clamped to the route)."""
        s = np.clip(s, 0.0, self.length)
        return (np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1]),
                np.interp(s, self.s, self.heading))

    def curvature(self, s: np.ndarray) -> np.ndarray:
        """Signed curvature (1/m, + = turning left) at arclengths `s`."""
        k = np.gradient(self.heading, self.s)
        return np.interp(np.clip(s, 0.0, self.length), self.s, k)


def make_route(start: tuple[float, float], heading: float, segments: list[tuple]) -> Route:
    """Chain ("line", length) and ("arc", radius, turn_rad) segments; + turn = left."""
    step = 0.001
    xy, th = [np.array(start, dtype=float)], [heading]
    for seg in segments:
        if seg[0] == "line":
            n = int(round(seg[1] / step))
            for _ in range(n):
                xy.append(xy[-1] + step * np.array([libm.cos(th[-1]), libm.sin(th[-1])]))
                th.append(th[-1])
        else:
            _, radius, turn = seg
            n = int(round(abs(turn) * radius / step))
            dth = turn / n
            for _ in range(n):
                mid = th[-1] + dth / 2  # exact chord of the arc
                chord = 2 * radius * libm.sin(abs(dth) / 2)
                xy.append(xy[-1] + chord * np.array([libm.cos(mid), libm.sin(mid)]))
                th.append(th[-1] + dth)
    xy_arr = np.array(xy)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy_arr, axis=0), axis=1))])
    return Route(s, xy_arr, np.array(th))


LEARN_ROUTE = make_route((0.35, 0.40), 0.0, [("line", 1.25), ("arc", 0.50, np.pi / 2), ("line", 0.45)])
OTHER_ROUTE = make_route((2.60, 1.90), np.pi, [("line", 1.20), ("arc", 0.40, np.pi / 2), ("line", 0.60)])
VIEW_SPACING = LEARN_ROUTE.length / (N_VIEWS - 1)
SPEED = VIEW_SPACING / FRAME_PERIOD_S  # m/s while learning: one view per frame period


@dataclass(frozen=True)
class RunSpec:
    """How one run differs from the learning run (offsets, light, sensor)."""

    name: str
    route: str = "learn"  # "learn" or "other"
    lateral_m: float = 0.0  # constant sideways offset, + = left of the route
    lateral_drift_m: float = 0.0  # amplitude of a slow sideways drift
    heading_deg: float = 0.0  # constant heading offset, + = turned left
    heading_drift_deg: float = 0.0  # amplitude of a slow heading wobble
    start_m: float = 0.0  # along-route start offset
    speed_factor: float = 1.0
    brightness: float = 0.0  # added to the [0, 1] signal
    contrast: float = 1.0  # gain around mid grey
    noise_dn: float = 1.0  # sensor noise, standard deviation in grey levels
    blur_px: float = 0.0  # extra defocus blur (Gaussian sigma, pixels)
    occluder: bool = False  # a box in the way that was not there when learning


# The paper-like runs: odometry drift amplitudes, fixed (not calibrated), and the sensor noise,
# calibrated so the bitwise one-copy distance to the closest location is the paper's 6,653 bits.
REPEAT_DRIFT_M = 0.001
REPEAT_DRIFT_DEG = 0.1
REPEAT_NOISE_DN = 0.97
N_REPEATS = 6


def repeat_run(k: int, noise_dn: float = REPEAT_NOISE_DN) -> RunSpec:
    """Paper-like test run k (1-based): the learnt route again, small drift, sensor noise only."""
    return RunSpec(f"repeat{k}", lateral_drift_m=REPEAT_DRIFT_M, heading_drift_deg=REPEAT_DRIFT_DEG,
                   noise_dn=noise_dn)


RUNS: tuple[RunSpec, ...] = (
    RunSpec("learn", noise_dn=1.0),
    RunSpec("robust1", lateral_m=0.03, heading_deg=2.0, start_m=0.01, noise_dn=2.0),
    RunSpec("robust2", lateral_m=-0.03, heading_deg=-3.0, brightness=-0.10, contrast=0.85,
            noise_dn=2.5, speed_factor=0.98),
    RunSpec("robust3", lateral_m=0.01, lateral_drift_m=0.015, heading_deg=1.0, brightness=0.08,
            contrast=1.15, noise_dn=3.0),
    RunSpec("robust4", lateral_m=-0.015, heading_drift_deg=1.5, noise_dn=2.0, blur_px=1.2,
            start_m=-0.01),
    RunSpec("robust5", lateral_m=0.02, heading_deg=-1.5, noise_dn=2.0, occluder=True),
    RunSpec("robust6", lateral_drift_m=0.03, heading_drift_deg=3.0, start_m=0.02, brightness=0.04,
            contrast=0.92, noise_dn=2.5, speed_factor=1.02, blur_px=0.6),
    RunSpec("other", route="other", noise_dn=2.0),
    # Added after the others, so every earlier run keeps its random stream (and its bytes).
    *(repeat_run(k) for k in range(1, N_REPEATS + 1)),
)

# The object that stands in the way in the occluder run: a dark bin left of the first straight.
OCCLUDER = Box((1.25, 0.62), (0.06, 0.06), 0.26, 0.3,
               Texture("hstripes", np.array([[0.12, 0.12, 0.14], [0.30, 0.10, 0.10]]), 0.04))


# The testbeds `sdmtool simulate navigation --testbed` can record in (docs/simulation.md):
# "arena", our textured arena with objects on the sheet (the shipped recordings), and "paper", the
# paper's Fig. 5 as its words describe it: "a large white sheet of paper, circumvented by an
# artificial scenario", nothing standing on the sheet, seen by a dim, low-range camera.
TESTBEDS = ("arena", "paper")
# The paper testbed's unknowns, both fitted by `python -m sdmtool.sim.calibrate --testbed paper`
# (docs/simulation.md): how alike its views are, set by the camera's range (its gain around mid
# grey: the scene spans this fraction of the 8-bit range before noise and rounding, and
# equalisation stretches it back, noise with it), fitted on the bitwise one-copy second closest
# distance; and the test runs' sensor noise (grey levels), fitted on the closest distance.
PAPER_CONTRAST = 0.32
PAPER_NOISE_DN = 1.0


def arena_for(seed: int, testbed: str = "arena") -> Arena:
    """The arena of a recording set: both routes are drawn on the paper as black lines."""
    _check_testbed(testbed)
    return make_arena(seed, [LEARN_ROUTE.xy[::10], OTHER_ROUTE.xy[::10]], objects=testbed == "arena")


def camera_contrast(testbed: str = "arena") -> float:
    """The camera's gain around mid grey in a testbed (1 = the full range)."""
    _check_testbed(testbed)
    return 1.0 if testbed == "arena" else PAPER_CONTRAST


def testbed_runs(testbed: str, contrast: float | None = None, noise_dn: float | None = None) -> tuple[RunSpec, ...]:
    """The runs a testbed's recordings hold: the arena's all of RUNS; the paper testbed's the
    learning run and the six repeat runs (Table IV's), seen with its camera's `contrast` and the
    repeats with `noise_dn` (default: the calibrated PAPER_CONTRAST and PAPER_NOISE_DN)."""
    _check_testbed(testbed)
    if testbed == "arena":
        return RUNS
    gain = PAPER_CONTRAST if contrast is None else contrast
    noise = PAPER_NOISE_DN if noise_dn is None else noise_dn
    learn = replace(RUNS[0], contrast=gain)
    return (learn, *(replace(repeat_run(k, noise), contrast=gain) for k in range(1, N_REPEATS + 1)))


def run_index(spec: RunSpec) -> int:
    """The run's place in RUNS (its random stream): the same in every testbed."""
    return next(k for k, run in enumerate(RUNS) if run.name == spec.name)


def _check_testbed(testbed: str) -> None:
    if testbed not in TESTBEDS:
        raise ValueError(f"testbed must be one of {', '.join(TESTBEDS)}, got {testbed!r}")


@dataclass(frozen=True)
class RunData:
    """A simulated run: view times and poses, the images, and the command and pose tracks."""

    spec: RunSpec
    start_ns: int
    frame_ns: np.ndarray  # (n,) int64 log times of the views
    frame_pose: np.ndarray  # (n, 3) x, y, yaw of the robot at each view
    images: np.ndarray  # (n, H, W, 3) uint8 rgb
    phase: np.ndarray  # (2,) phases of the drifts, to recompute the pose between views


def _trajectory(spec: RunSpec, route: Route, phase: np.ndarray):
    """Pose as a function of time since the run started (ns -> x, y, yaw), and the speed.

    `phase` (2,) shifts the slow sideways and heading drifts, so runs do not drift alike.
    """
    speed = SPEED * spec.speed_factor

    def pose(t_ns: np.ndarray) -> np.ndarray:
        t = np.asarray(t_ns, dtype=np.float64) / 1e9
        s = spec.start_m + speed * t
        x, y, th = route.at(s)
        frac = s / route.length
        lateral = spec.lateral_m + spec.lateral_drift_m * libm.sin(2 * np.pi * 0.8 * frac + phase[0])
        heading = np.radians(spec.heading_deg
                             + spec.heading_drift_deg * libm.sin(2 * np.pi * 1.3 * frac + phase[1]))
        x = x - libm.sin(th) * lateral
        y = y + libm.cos(th) * lateral
        return np.stack([x, y, th + heading], axis=-1)

    return pose, speed


@functools.cache
def _vignetting(h: int, w: int) -> np.ndarray:
    """The lens's fall-off (h, w, 1) over an h x w image: the same for every view, made once."""
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (w / 2)) ** 2
    falloff = (1.0 - 0.18 * r2)[:, :, None]
    falloff.flags.writeable = False  # shared by every call
    return falloff


def apply_sensor(radiance: np.ndarray, spec: RunSpec, rng: np.random.Generator) -> np.ndarray:
    """Radiance -> camera image: exposure, vignetting, lens blur, noise, 8-bit quantisation."""
    h, w, _ = radiance.shape
    img = radiance * _vignetting(h, w)
    img = spec.contrast * (img - 0.5) + 0.5 + spec.brightness
    sigma = float(np.hypot(0.5, spec.blur_px))  # every lens blurs a little
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigmaX=sigma, sigmaY=sigma)
    img = img * 255.0 + rng.normal(0.0, spec.noise_dn, size=img.shape)
    # np.round to whole numbers is np.rint (half to even); rounding and clipping in place give
    # the same bytes without two fresh image-sized temporaries, which cost about 1 ms a view.
    np.rint(img, out=img)
    np.clip(img, 0, 255, out=img)
    return img.astype(np.uint8)


def _route(spec: RunSpec) -> Route:
    """The path a run follows: the learning route or the other one."""
    return LEARN_ROUTE if spec.route == "learn" else OTHER_ROUTE


def simulate_run(spec: RunSpec, index: int, arena: Arena, seed: int,
                 camera: Camera | None = None, views: int = N_VIEWS,
                 radiance: list[np.ndarray] | None = None) -> RunData:
    """Render one run; `index` orders runs in time, `seed` makes the random parts repeatable.

    `camera` and `views` default to the shipped recordings' (240x192, 55 views); smaller values
    give quick previews and tests of the same run. `radiance`: the noiseless views of this run
    (`render_views`), to apply only the sensor (as the calibration does for each noise level).
    """
    camera = camera or Camera()
    rng, phase, rel, poses = _views(spec, index, seed, views)
    if radiance is None:
        radiance = render_views(spec, index, arena, seed, camera, views)
    images = np.stack([apply_sensor(r, spec, rng) for r in radiance])
    start = EPOCH_NS + index * RUN_GAP_NS
    return RunData(spec, start, start + rel, poses, images, phase)


def render_views(spec: RunSpec, index: int, arena: Arena, seed: int,
                 camera: Camera | None = None, views: int = N_VIEWS) -> list[np.ndarray]:
    """The noiseless radiance of each view of a run (what the sensor then turns into images)."""
    camera = camera or Camera()
    _, _, _, poses = _views(spec, index, seed, views)
    world = arena.with_boxes(OCCLUDER) if spec.occluder else arena
    return [render(world, camera, *p) for p in poses]


def _views(spec: RunSpec, index: int, seed: int, views: int):
    """The run's random stream, drift phases, view times (ns since its start) and poses; the
    stream is left where the sensor noise takes over, whatever the sensor's settings."""
    rng = np.random.default_rng([seed, 11, index])
    route = _route(spec)
    phase = rng.uniform(0, 2 * np.pi, size=2)
    pose_at, _ = _trajectory(spec, route, phase)
    # The camera fires every 0.5 s; the frame grabber adds a few ms of jitter.
    jitter = np.round(rng.normal(0.0, 4e6, size=views)).astype(np.int64)
    rel = np.arange(views, dtype=np.int64) * FRAME_PERIOD_NS + jitter
    rel[0] = 0  # the run (and its log) starts with the first view
    return rng, phase, rel, pose_at(rel)


def _quaternion_z(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(libm.sin(yaw / 2)), float(libm.cos(yaw / 2)))


def jpeg_bytes(image: np.ndarray) -> bytes:
    """An rgb8 camera image as the recordings store it: OpenCV JPEG at JPEG_QUALITY."""
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:  # OpenCV reports failure by a flag, not an exception
        raise RuntimeError(f"JPEG encoding failed for a {image.shape[1]}x{image.shape[0]} view")
    return jpeg.tobytes()


def run_messages(run: RunData, *, raw: bool, compressed: bool) -> list[OutMessage]:
    """The run as messages: images (raw and/or JPEG), motion commands and ground-truth poses."""
    msgs: list[OutMessage] = []
    for t, img in zip(run.frame_ns, run.images, strict=True):
        if raw:
            msgs.append(image_message(IMAGE_TOPIC, int(t), img, frame_id="camera"))
        if compressed:
            msgs.append(compressed_image_message(COMPRESSED_TOPIC, int(t), jpeg_bytes(img),
                                                 frame_id="camera"))
    route = _route(run.spec)
    pose_at, speed = _trajectory(run.spec, route, run.phase)
    # Commands and poses cover the whole run, one period past the last view, then a stop command.
    end = int(run.frame_ns[-1] - run.start_ns)
    cmd_rel = np.arange(0, end + CMD_PERIOD_NS + 1, CMD_PERIOD_NS, dtype=np.int64)
    for rel in cmd_rel:
        s = run.spec.start_m + speed * rel / 1e9
        omega = speed * float(route.curvature(np.array([s]))[0])
        msgs.append(twist_message(CMD_TOPIC, run.start_ns + int(rel), (speed, 0, 0), (0, 0, omega)))
    msgs.append(twist_message(CMD_TOPIC, run.start_ns + int(cmd_rel[-1]) + CMD_PERIOD_NS,
                              (0, 0, 0), (0, 0, 0)))
    pose_rel = np.arange(0, end + POSE_PERIOD_NS + 1, POSE_PERIOD_NS, dtype=np.int64)
    for rel, (x, y, yaw) in zip(pose_rel, pose_at(pose_rel), strict=True):
        msgs.append(pose_stamped_message(POSE_TOPIC, run.start_ns + int(rel), (x, y, 0.0),
                                         _quaternion_z(yaw), frame_id="world"))
    return msgs
