"""Navigation closed loop: the memory drives the simulated robot along the learnt route.

The memory is learnt once from the learning run, as in navigation replay (items `<image, seq_id,
i, timestamp, motion>`, addressed by the image). A drive puts the simulated robot at a start pose
and repeats: grab a view (rendered at the robot's pose in the recordings' arena, with their camera,
sensor and JPEG, then ingest's decoding and preprocessing), read the memory with it, and

- stop if the recalled index is the route's last view ("end of route"), or names no view of it
  ("lost");
- else turn on the spot while the view is shifted sideways against the recalled image by
  `shift_threshold_px` or more (the paper's correction, at most `max_corrections` turns a move);
- else execute the recalled item's motion with actuator noise: the learnt pose change from that
  view to the next (`motion = "pose-change"`), or its motion label with a fixed step ("label");
  a move that ends closer than the robot's radius to a wall or an object is a collision and ends
  the drive, and so does reaching `max_steps` moves.

A drive reaches the goal when it stops at the end of the route within `goal_radius_m` of the
route's last view. The dynamic reading radius is calibrated on the drive's first views: the robot
takes `calibration_frames` views standing at its start pose before it sets off (with
`memory.calibration = "causal"` the radius is then re-set after every read from the closest
distances read so far: sdmtool/experiments/setup.py, `RunningNoise`). Every random choice
(sensor noise, actuator noise) comes from the protocol seed, the start and the drive.
Choices and their reasons: docs/simulation.md, "The closed-loop drive".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sdmtool.dataset import Dataset, Sequence
from sdmtool.dataset.preprocess import Preprocessing, preprocess_frame
from sdmtool.dataset.runs import run_index
from sdmtool.encoding import Codec
from sdmtool.errors import DatasetError
from sdmtool.experiments.metrics import (
    prediction_errors,
    query_distances,
    query_positions,
    summarise_distances,
    wilson_interval,
)
from sdmtool.experiments.navigation import predicted_index_stats
from sdmtool.experiments.setup import CaseMemory, queries_note, run_records, vector_bits
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.model import Case, StartSet
from sdmtool.sim.arena import ARENA_X, ARENA_Y, Arena, clearance
from sdmtool.sim.camera import Camera, render
from sdmtool.sim.navigation import (
    EPOCH_NS,
    FRAME_PERIOD_NS,
    RunSpec,
    apply_sensor,
    arena_for,
    camera_contrast,
    jpeg_bytes,
)
from sdmtool.sources.convert import decode_grey

# What each frame of a drive led to (stored per frame as its character code).
MOVE, TURN, STOP = ord("M"), ord("T"), ord("S")
STOP_REASONS = ("end of route", "lost", "collision", "max steps")
# Sideways shifts tried when aligning a view with the recalled image: up to a quarter of the width.
SHIFT_SEARCH_FRACTION = 0.25
# The learning run's first view rendered anew must lie this close to the recorded one (mean absolute
# grey-level difference; about 1 with another noise draw, about 20 in an arena of another seed).
WORLD_MATCH_DN = 6.0


@dataclass(frozen=True)
class RobotCamera:
    """What the robot sees: the recordings' arena, camera and sensor, then ingest's preprocessing."""

    arena: Arena
    camera: Camera
    sensor: RunSpec
    preprocessing: Preprocessing

    def image(self, pose: np.ndarray, rng: np.random.Generator, radiance: np.ndarray | None = None) -> np.ndarray:
        """The rgb8 camera image at `pose` (x, y, yaw), as a recording stores it raw."""
        if radiance is None:
            radiance = render(self.arena, self.camera, *map(float, pose))
        return apply_sensor(radiance, self.sensor, rng)

    def view(self, pose: np.ndarray, rng: np.random.Generator, radiance: np.ndarray | None = None) -> np.ndarray:
        """The preprocessed view at `pose`, exactly as ingest makes it from a recording's JPEG."""
        return preprocess_view(self.image(pose, rng, radiance), self.preprocessing)

    @property
    def focal_px(self) -> float:
        """The camera's focal length in pixels of the preprocessed view."""
        return self.camera.focal_px * self.preprocessing.width / self.camera.width


def preprocess_view(image: np.ndarray, preprocessing: Preprocessing) -> np.ndarray:
    """rgb8 camera image -> the recordings' JPEG -> OpenCV decoding to grey -> ingest's preprocessing."""
    jpeg = np.frombuffer(jpeg_bytes(image), np.uint8)
    return preprocess_frame(decode_grey(jpeg, "jpeg"), preprocessing)


@dataclass(frozen=True)
class LearntRoute:
    """The learning run's views as poses (x, y in m, yaw in rad) and their motion labels."""

    poses: np.ndarray
    labels: np.ndarray

    @property
    def last(self) -> int:
        return len(self.poses) - 1

    def pose_change(self, index: int) -> tuple[float, float, float]:
        """From view `index` to the next: forward and leftward distance in the robot's frame at
        `index` (m), and the heading change (rad)."""
        x0, y0, yaw0 = self.poses[index]
        x1, y1, yaw1 = self.poses[index + 1]
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = x1 - x0, y1 - y0
        return c * dx + s * dy, -s * dx + c * dy, wrap_angle(yaw1 - yaw0)


def wrap_angle(angle: float) -> float:
    """An angle in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def route_from_sequence(sequence: Sequence) -> LearntRoute:
    """The learnt route from a navigation run's ground-truth pose track (field `pose`)."""
    pose = sequence.fields.get("pose")
    if pose is None:
        raise DatasetError(f"run {sequence.label!r} has no pose track (field 'pose'); the drive needs the learning "
                           "run's poses: ingest it with its pose topic (--pose-topic)")
    missing = int(np.count_nonzero(~np.isfinite(pose[:, [0, 1, 5]]).any(axis=1)))
    if missing:
        raise DatasetError(f"run {sequence.label!r}: {missing} view(s) without a pose within the pairing tolerance; "
                           "the drive needs a pose for every learnt view")
    if len(pose) < 2:
        raise DatasetError(f"run {sequence.label!r} has {len(pose)} view(s); a route needs at least 2")
    poses = np.stack([pose[:, 0], pose[:, 1], np.radians(pose[:, 5])], axis=1).astype(np.float64)
    return LearntRoute(poses, sequence.fields["motion"].astype(np.uint8))


@dataclass(frozen=True)
class Recalled:
    """One read of the memory by a view."""

    index: int
    motion: int  # character code of the recalled motion label
    image: np.ndarray  # the recalled item's image (what the view is aligned against)
    seen: np.ndarray  # the view as the memory holds images (through the codec)
    from_nearest: bool  # nothing within the radius held data: read from the nearest location
    activated: int  # locations within the radius
    # (3,) closest, second closest and mean distance to the hard locations (NaN: a reader that
    # does not measure them, as a scripted one in a test)
    distances: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


class MemoryReader:
    """The case's memory seen from the robot: calibrate the radius on views, read a view."""

    def __init__(self, learnt: CaseMemory, codec: Codec, predict: str, calibration_frames: int) -> None:
        self.learnt, self.codec, self.calibration_frames = learnt, codec, calibration_frames
        self.source = "closest" if predict == "closest" else "data"
        self.memory = None
        self.radii: list[float] = []  # each read's radius since the last calibration

    def cues(self, views: np.ndarray) -> np.ndarray:
        """Items for views: the view as image, zeros elsewhere (only the image addresses)."""
        n = len(views)
        zeros = np.zeros(n, dtype=np.uint32)
        return self.codec.encode({"image": views, "seq_id": zeros, "i": zeros, "timestamp": zeros,
                                  "motion": np.full(n, ord("U"), np.uint8)})

    def calibrate(self, views: np.ndarray) -> tuple[float, float | None]:
        """Set the reading radius for a drive from its first views; (radius, noise or None)."""
        self.memory, radius, noise = self.learnt.for_run(self.cues(views))
        self.radii = []
        return radius, noise

    def read(self, view: np.ndarray) -> Recalled:
        assert self.memory is not None, "calibrate before reading"
        cue = self.cues(view[None])
        recall = self.memory.read(cue[0])
        item = self.codec.decode(getattr(recall, self.source)[None])
        seen = self.codec.decode(cue)["image"][0]
        distances = query_distances(self.memory.distances(cue[0])[None])[0]
        self.radii.append(float(self.memory.radius))
        if self.learnt.running is not None:  # memory.calibration = "causal": the next read's radius
            self.learnt.running.add(self.memory, distances[0])
        return Recalled(int(item["i"][0]), int(item["motion"][0]), item["image"][0], seen, bool(recall.fallback),
                        int(recall.n_activated), distances)

    def moved_radius(self) -> tuple[float, float] | None:
        """With `memory.calibration = "causal"`, where the radius moves with the reads: (the mean
        radius of the reads since calibrating, the noise now) for the drive's record; else None."""
        if self.learnt.running is None or not self.radii:
            return None
        return float(np.mean(self.radii)), self.learnt.running.noise


@dataclass(frozen=True)
class Driving:
    """How the robot executes what it recalls, and when a drive stops (recipe keys of the same names)."""

    motion: str = "pose-change"
    label_step_m: float = 0.046
    label_turn_deg: float = 5.28
    step_noise: float = 0.02
    turn_noise_deg: float = 0.3
    shift_threshold_px: int = 5
    max_corrections: int = 3
    goal_radius_m: float = 0.10
    robot_radius_m: float = 0.06
    max_steps: int = 108

    @classmethod
    def from_case(cls, case: Case, route_views: int) -> Driving:
        p = case.protocol
        return cls(p.motion, p.label_step_m, p.label_turn_deg, p.step_noise, p.turn_noise_deg,
                   p.shift_threshold_px, p.max_corrections, p.goal_radius_m, p.robot_radius_m,
                   p.max_steps or 2 * route_views)


@dataclass
class Trace:
    """One drive, frame by frame: where each view was grabbed, what it recalled, what followed."""

    poses: list[np.ndarray] = field(default_factory=list)
    views: list[np.ndarray] = field(default_factory=list)
    predicted: list[int] = field(default_factory=list)
    motions: list[int] = field(default_factory=list)
    from_nearest: list[bool] = field(default_factory=list)
    activated: list[int] = field(default_factory=list)
    distances: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    final_pose: np.ndarray | None = None
    stop: str = ""
    radius: float = 0.0
    noise: float | None = None

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The drive's arrays for the result's side file, named `<prefix>/<what>`."""
        frames = len(self.predicted)
        return {
            # Simulated grab times: one view per camera period from the recordings' epoch.
            f"{prefix}/time_ns": EPOCH_NS + np.arange(frames, dtype=np.int64) * FRAME_PERIOD_NS,
            f"{prefix}/pose": np.asarray(self.poses, dtype=np.float64).reshape(-1, 3),
            f"{prefix}/final_pose": np.asarray(self.final_pose, dtype=np.float64),
            f"{prefix}/predicted_index": np.asarray(self.predicted, dtype=np.int64),
            f"{prefix}/motion": np.asarray(self.motions, dtype=np.uint8),
            f"{prefix}/action": np.asarray(self.actions, dtype=np.uint8),
            f"{prefix}/read_from_nearest": np.asarray(self.from_nearest, dtype=bool),
            f"{prefix}/activated": np.asarray(self.activated, dtype=np.int64),
            f"{prefix}/distances": np.asarray(self.distances, dtype=np.float64).reshape(-1, 3),
            f"{prefix}/view": np.asarray(self.views, dtype=np.uint8),
        }


def horizontal_shift(view: np.ndarray, stored: np.ndarray, search: int) -> int:
    """The sideways shift s (pixels) with view(x) closest to stored(x - s), by the mean absolute
    difference over the columns both cover; + = the view's content lies right of the stored image's
    (the robot points left of where it pointed). Ties go to the smaller |s|."""
    v, m = view.astype(np.int16), stored.astype(np.int16)
    width = v.shape[1]
    best, best_cost = 0, math.inf
    for s in sorted(range(-search, search + 1), key=lambda k: (abs(k), k)):
        if s >= 0:
            cost = float(np.abs(v[:, s:] - m[:, : width - s]).mean())
        else:
            cost = float(np.abs(v[:, : width + s] - m[:, -s:]).mean())
        if cost < best_cost:
            best, best_cost = s, cost
    return best


def start_pose(origin: np.ndarray, starts: StartSet, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, float]]:
    """A start pose drawn from a start set: lateral, along and heading offsets uniform within the
    set's sizes (three draws, always), applied in the frame of `origin` (x, y, yaw)."""
    u = rng.uniform(-1.0, 1.0, size=3)
    lateral, along, heading = starts.lateral_m * u[0], starts.along_m * u[1], starts.heading_deg * u[2]
    x, y, yaw = map(float, origin)
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.array([x + c * along - s * lateral, y + s * along + c * lateral, yaw + math.radians(heading)])
    return pose, {"lateral_m": float(lateral), "along_m": float(along), "heading_deg": float(heading)}


def _move(pose: np.ndarray, forward: float, left: float, turn: float, driving: Driving,
          rng: np.random.Generator) -> np.ndarray:
    """Execute a pose change (robot frame) with actuator noise: the length scaled by 1 + N(0,
    step_noise), the heading change off by N(0, turn_noise_deg). Two draws per move, always."""
    scale = 1.0 + driving.step_noise * float(rng.standard_normal())
    slip = math.radians(driving.turn_noise_deg) * float(rng.standard_normal())
    x, y, yaw = map(float, pose)
    c, s = math.cos(yaw), math.sin(yaw)
    forward, left = forward * scale, left * scale
    return np.array([x + c * forward - s * left, y + s * forward + c * left, yaw + turn + slip])


def _label_change(code: int, driving: Driving) -> tuple[float, float, float]:
    """The pose change one motion label stands for: F/B a straight step, L/R an arc of the same
    length turning by label_turn_deg, anything else (S, U) standing still."""
    step, turn = driving.label_step_m, math.radians(driving.label_turn_deg)
    if code in (ord("F"), ord("B")):
        return (step if code == ord("F") else -step), 0.0, 0.0
    if code in (ord("L"), ord("R")):
        turn = turn if code == ord("L") else -turn
        chord = step if turn == 0 else 2 * step / abs(turn) * math.sin(abs(turn) / 2)
        return chord * math.cos(turn / 2), chord * math.sin(turn / 2), turn
    return 0.0, 0.0, 0.0


def collides(arena: Arena, pose: np.ndarray, radius: float) -> bool:
    """The robot's footprint at `pose` overlaps a wall or an object (or it left the paper)."""
    x, y = float(pose[0]), float(pose[1])
    if not (0.0 <= x <= ARENA_X and 0.0 <= y <= ARENA_Y):
        return True
    return clearance(arena, np.array([[x, y]])) < radius


def drive(reader: MemoryReader, route: LearntRoute, eyes: RobotCamera, start: np.ndarray,
          driving: Driving, seed: list[int]) -> Trace:
    """One drive from `start`; `seed` gives the sensor's and the actuators' random streams.

    Moves end where they end: a step is shorter than the robot's diameter, so checking each move's
    end pose for a collision cannot miss an obstacle in between.
    """
    sensor = np.random.default_rng([*seed, 0])
    actuators = np.random.default_rng([*seed, 1])
    trace = Trace()
    pose = np.asarray(start, dtype=np.float64)
    standing = render(eyes.arena, eyes.camera, *map(float, pose))
    calibration = np.stack([eyes.view(pose, sensor, standing) for _ in range(reader.calibration_frames)])
    trace.radius, trace.noise = reader.calibrate(calibration)
    search = max(1, int(eyes.preprocessing.width * SHIFT_SEARCH_FRACTION))
    view, moves, turns = calibration[0], 0, 0
    while True:
        recalled = reader.read(view)
        trace.poses.append(pose)
        trace.views.append(view)
        trace.predicted.append(recalled.index)
        trace.motions.append(recalled.motion)
        trace.from_nearest.append(recalled.from_nearest)
        trace.activated.append(recalled.activated)
        trace.distances.append(recalled.distances)
        if recalled.index == route.last or not 0 <= recalled.index < route.last or moves >= driving.max_steps:
            trace.stop = ("end of route" if recalled.index == route.last
                          else "lost" if not 0 <= recalled.index < route.last else "max steps")
            trace.actions.append(STOP)
            break
        shift = 0
        if driving.shift_threshold_px and turns < driving.max_corrections:
            shift = horizontal_shift(recalled.seen, recalled.image, search)
        if abs(shift) >= driving.shift_threshold_px > 0:
            # Content right of where it was stored: the robot points too far left, so turn right.
            pose = _move(pose, 0.0, 0.0, -math.atan(shift / eyes.focal_px), driving, actuators)
            trace.actions.append(TURN)
            turns += 1
        else:
            change = (route.pose_change(recalled.index) if driving.motion == "pose-change"
                      else _label_change(recalled.motion, driving))
            pose = _move(pose, *change, driving, actuators)
            trace.actions.append(MOVE)
            moves, turns = moves + 1, 0
            if collides(eyes.arena, pose, driving.robot_radius_m):
                trace.stop = "collision"
                break
        view = eyes.view(pose, sensor)
    trace.final_pose = pose
    moved = getattr(reader, "moved_radius", lambda: None)()  # a scripted test reader has none
    if moved is not None:
        trace.radius, trace.noise = moved
    return trace


def distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) from each point (n, 2) to the polyline through `path` (m, 2)."""
    a, b = path[:-1], path[1:]
    ab = b - a
    length2 = np.maximum((ab * ab).sum(axis=1), 1e-18)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip((rel * ab[None]).sum(axis=2) / length2[None], 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - nearest) ** 2).sum(axis=2)).min(axis=1)


def drive_metrics(trace: Trace, route: LearntRoute, goal_radius_m: float) -> dict:
    """Per drive: whether it reached the goal, its steps against the route's, how far it kept from
    the learnt path, its prediction errors (step backs), reads from the nearest location, collision."""
    poses = np.asarray(trace.poses).reshape(-1, 3)
    final = np.asarray(trace.final_pose)
    visited = np.vstack([poses[:, :2], final[None, :2]])
    off_path = distance_to_path(visited, route.poses[:, :2])
    to_goal = float(np.hypot(*(final[:2] - route.poses[-1, :2])))
    actions = np.asarray(trace.actions)
    moves = int(np.count_nonzero(actions == MOVE))
    return {
        "reached_goal": bool(trace.stop == "end of route" and to_goal <= goal_radius_m),
        "stop": trace.stop,
        "steps": moves,
        "route_steps": route.last,
        "steps_vs_route": moves / route.last,
        "turns": int(np.count_nonzero(actions == TURN)),
        "frames": len(trace.predicted),
        "final_distance_to_goal_cm": 100 * to_goal,
        "mean_path_distance_cm": 100 * float(off_path.mean()),
        "max_path_distance_cm": 100 * float(off_path.max()),
        "errors": prediction_errors(np.asarray(trace.predicted)),
        "frames_read_from_nearest": int(sum(trace.from_nearest)),
        "mean_activated": float(np.mean(trace.activated)),
        "collided": trace.stop == "collision",
        "radius": float(trace.radius),
        "noise": trace.noise,
        # What the predicted indices say beyond the step backs (results/memory_warnings.py).
        **predicted_index_stats(np.asarray(trace.predicted), len(route.poses)),
    }


def check_world(eyes: RobotCamera, route: LearntRoute, recorded: np.ndarray, seed: int) -> None:
    """The learning run must have been recorded in this arena: its first view, rendered anew at its
    recorded pose, lies close to the recorded one."""
    fresh = eyes.view(route.poses[0], np.random.default_rng([seed, 29]))
    diff = float(np.abs(fresh.astype(np.int16) - recorded.astype(np.int16)).mean())
    if diff > WORLD_MATCH_DN:
        raise DatasetError(f"protocol.world_seed: the learning run's first view differs from the arena of seed {seed} "
                           f"by {diff:.1f} grey levels on average at its recorded pose (expected at most {WORLD_MATCH_DN}); "
                           "the drive needs a dataset of `sdmtool simulate navigation --seed N` recordings and world_seed = N")


def _world_arrays(arena: Arena, route: LearntRoute) -> dict[str, np.ndarray]:
    """The arena's footprints and the learnt route, so a report or an export needs no simulator."""
    corners = []
    for box in arena.all_boxes:
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        hx, hy = box.half
        local = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        corners.append([(box.centre[0] + c * u - s * v, box.centre[1] + s * u + c * v) for u, v in local])
    return {
        "world/size": np.array([ARENA_X, ARENA_Y]),
        "world/boxes": np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2),
        "world/cylinders": np.array([[*cyl.centre, cyl.radius] for cyl in arena.cylinders], dtype=np.float64).reshape(-1, 3),
        "learnt/pose": route.poses,
    }


def _eyes(case: Case, dataset: Dataset) -> RobotCamera:
    """The robot's camera: the recordings' arena, camera and sensor, the dataset's preprocessing."""
    p = case.protocol
    pre = dataset.manifest.get("preprocessing", {})
    width, height = case.layout.image_size
    preprocessing = Preprocessing(int(pre.get("width", width)), int(pre.get("height", height)), bool(pre.get("equalise", True)))
    sensor = RunSpec("drive", noise_dn=p.sensor_noise_dn, contrast=camera_contrast(p.testbed))
    return RobotCamera(arena_for(p.world_seed, p.testbed), Camera(), sensor, preprocessing)


@dataclass(frozen=True)
class Drives:
    """What every drive of a case gives: its metrics, its trace, and the case's memory and route."""

    drives: list[dict]
    traces: list[Trace]
    arrays: dict[str, np.ndarray]
    codec: Codec
    route: LearntRoute
    reader: MemoryReader
    learn_label: str


def run_drives(case: Case, dataset: Dataset) -> Drives:
    """Learn the case's memory from the learning run and make every drive of its start sets."""
    codec = build_codec(case)
    needed = {"image", "i"} | ({"motion"} if case.protocol.motion == "label" else set())
    lacking = sorted(needed - {f.name for f in codec.layout.fields})
    if lacking:
        raise DatasetError(f"layout: the drive reads the field(s) {', '.join(lacking)} from recalled items; the layout lacks them")
    learn = run_index(dataset, case.dataset.learn, "dataset.learn")
    sequence = dataset.sequences[learn]
    route = route_from_sequence(sequence)
    eyes = _eyes(case, dataset)
    check_world(eyes, route, sequence.fields["image"][0], case.protocol.world_seed)
    stored = codec.encode(run_records(sequence, learn, dataset.kind))
    reader = MemoryReader(CaseMemory(case, codec, stored), codec, case.protocol.predict, case.memory.calibration_frames)
    driving = Driving.from_case(case, len(route.poses))

    drives, traces, arrays = [], [], _world_arrays(eyes.arena, route)
    for k, starts in enumerate(case.protocol.start_sets):
        for r in range(starts.drives):
            seed = [case.protocol.seed, k, r]
            start, offsets = start_pose(route.poses[0], starts, np.random.default_rng([*seed, 2]))
            label = f"{starts.name}-{r}"
            trace = drive(reader, route, eyes, start, driving, seed)
            traces.append(trace)
            arrays.update(trace.arrays(f"drive/{label}"))
            drives.append({"drive": label, "start_set": starts.name, **offsets,
                           **drive_metrics(trace, route, driving.goal_radius_m)})
    return Drives(drives, traces, arrays, codec, route, reader, sequence.label)


def run_drive(case: Case, dataset: Dataset) -> tuple[dict, dict[str, np.ndarray]]:
    """Run the closed-loop drive protocol; return (metrics, arrays for the side file)."""
    made = run_drives(case, dataset)
    return drive_summary(made.drives, case, made.codec, made.route, made.reader, made.learn_label), made.arrays


def run_autonomous(case: Case, dataset: Dataset) -> tuple[dict, dict[str, np.ndarray]]:
    """Table IV's navigation rows as the paper ran them: autonomous runs of the drive loop.

    Every grab is a prediction (those after a corrective turn too, as the paper's loop grabs again
    after each turn); errors are the step backs of the predicted index per run, averaged over the
    runs. The distance statistics are over `protocol.queries` grabs spread evenly over all runs'
    grabs in order (the paper's "30 tests"): grabs where the robot really was, between learnt views
    or turned, not views recorded on the learnt positions.
    """
    made = run_drives(case, dataset)
    metrics, picked = autonomous_metrics(made, case.protocol.queries, case.memory.radius == "dynamic")
    made.arrays["query_distances"] = picked
    return metrics, made.arrays


def autonomous_metrics(made: Drives, queries: int, dynamic: bool) -> tuple[dict, np.ndarray]:
    """Table IV's navigation metrics over a case's runs, and the distances of the grabs picked:
    errors = step backs per run averaged over the runs; distances over `queries` grabs spread
    evenly over all runs' grabs in order."""
    per_grab = np.concatenate([np.asarray(t.distances).reshape(-1, 3) for t in made.traces])
    picked = query_positions(len(per_grab), queries)
    summary = summarise_distances(per_grab[picked])
    drives = made.drives
    reached = sum(d["reached_goal"] for d in drives)
    low, high = wilson_interval(reached, len(drives))
    metrics = {
        "domain": "navigation",
        "protocol": "autonomous",
        **summary.to_dict(),
        "errors": float(np.mean([d["errors"] for d in drives])),
        "errors_per_run": [d["errors"] for d in drives],
        "grabs_per_run": float(np.mean([d["frames"] for d in drives])),
        "turns_per_run": float(np.mean([d["turns"] for d in drives])),
        "radius": float(np.mean([d["radius"] for d in drives])),
        "radius_kind": "dynamic" if dynamic else "fixed",
        # The read-out: with "closest" the radius never reaches the answer (memory_warnings.py).
        "predict": "closest" if made.reader.source == "closest" else "read",
        "hard_locations": int(made.reader.memory.n_locations_) if made.reader.memory is not None else 0,
        "frames_read_from_nearest": int(sum(d["frames_read_from_nearest"] for d in drives)),
        "reached_goal": reached,
        "success_rate": reached / len(drives),
        "success_ci95": [low, high],
        "vector_bits": vector_bits(made.codec),
        "address_width": int(len(made.codec.address_selection)),
        "items_learnt": len(made.route.poses),
        "queries_requested": int(queries),
        "notes": queries_note(queries, len(per_grab), "grabs"),
        "learn_run": made.learn_label,
        "runs": drives,
        "not_in_memory": [],
    }
    return metrics, per_grab[picked]


def drive_summary(drives: list[dict], case: Case, codec: Codec, route: LearntRoute, reader: MemoryReader,
                  learn_label: str) -> dict:
    """Per case: the success rate with its 95 % Wilson interval over the drives, and the means."""
    n = len(drives)
    reached = sum(d["reached_goal"] for d in drives)
    low, high = wilson_interval(reached, n)

    def mean(key: str) -> float:
        return float(np.mean([d[key] for d in drives]))

    return {
        "domain": "navigation-drive",
        "drives": n,
        # Lists, not tables: result files sort their keys, and the sets keep the recipe's order.
        "start_sets": [{**s.model_dump(), "reached_goal": sum(d["reached_goal"] for d in drives if d["start_set"] == s.name)}
                       for s in case.protocol.start_sets],
        "reached_goal": reached,
        "success_rate": reached / n,
        "success_ci95": [low, high],
        "success_interval": "Wilson score, 95 %, over the drives",
        "steps_vs_route": mean("steps_vs_route"),
        "mean_path_distance_cm": mean("mean_path_distance_cm"),
        "max_path_distance_cm": mean("max_path_distance_cm"),
        "final_distance_to_goal_cm": mean("final_distance_to_goal_cm"),
        "errors": mean("errors"),
        "turns": mean("turns"),
        "frames_read_from_nearest": int(sum(d["frames_read_from_nearest"] for d in drives)),
        "mean_activated": mean("mean_activated"),
        "collisions": int(sum(d["collided"] for d in drives)),
        "stops": {reason: sum(d["stop"] == reason for d in drives) for reason in STOP_REASONS},
        "radius": mean("radius"),
        "radius_kind": "dynamic" if case.memory.radius == "dynamic" else "fixed",
        "predict": case.protocol.predict,
        "route_views": len(route.poses),
        "vector_bits": vector_bits(codec),
        "address_width": int(len(codec.address_selection)),
        "items_learnt": len(route.poses),
        "hard_locations": int(reader.memory.n_locations_) if reader.memory is not None else 0,
        "learn_run": learn_label,
        "runs": drives,
    }
