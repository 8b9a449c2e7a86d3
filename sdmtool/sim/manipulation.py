"""TASER's PA10-6C grasping trajectory (paper Fig. 4) and its test runs.

The trajectory is a smooth path through six grasp waypoints (home, reach, pre-grasp, grasp,
lift, carry), a Catmull-Rom spline over the joint angles, traversed with a speed that never drops
to zero (so no two samples coincide). The six joints sweep about -100..200 degrees, as in Fig. 4.
It is logged 256 times at 6 to 10 Hz: each sampling interval is drawn between 100 and 167 ms,
the timing jitter the paper's footnote 2 describes.

Runs:
- learn: the trajectory as logged while teaching (encoders exact to the logged precision);
- noisy: the same motion repeated, logged at other instants, with encoder noise (0.1 deg);
- starts_near: start positions a few degrees (about 3 deg per joint) off trajectory points;
- starts_far: arbitrary start positions far from every trajectory point (> 40 deg on some joint).

Messages: `sensor_msgs/JointState` on /joint_states (names j1..j6 = PA10 S1, S2, E1, E2, W1, W2;
positions in radians) and the tool flange pose from the forward kinematics as `PoseStamped` on
/tool_pose (frame "base_link", metres). Header stamps equal log times.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.pa10 import JOINT_NAMES, check_limits, tool_pose
from sdmtool.sources.write import OutMessage, joint_state_message, pose_stamped_message

JOINT_TOPIC = "/joint_states"
TOOL_TOPIC = "/tool_pose"
BASE_FRAME = "base_link"
N_SAMPLES = 256  # the paper's trajectory length
MIN_DT_NS, MAX_DT_NS = 100_000_000, 166_666_667  # 10 Hz .. 6 Hz
ENCODER_NOISE_DEG = 0.1
N_STARTS = 8
NEAR_OFFSET_DEG = 3.0
FAR_MIN_DEG = 40.0
START_PERIOD_NS = 1_000_000_000
EPOCH_NS = 1_244_203_200 * 1_000_000_000  # 2009-06-05 12:00:00 UTC
RUN_GAP_NS = 300 * 1_000_000_000

# Waypoints in degrees, columns j1..j6 (shoulder rotation, shoulder pivot, elbow, arm rotation,
# hand pivot, hand rotation): home, reach out, pre-grasp, grasp, lift, carry.
WAYPOINTS_DEG = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [35.0, 20.0, 55.0, -35.0, 45.0, 60.0],
    [80.0, 45.0, 95.0, -80.0, 75.0, 140.0],
    [95.0, 60.0, 110.0, -100.0, 60.0, 195.0],
    [70.0, 35.0, 120.0, -70.0, 30.0, 170.0],
    [-20.0, 15.0, 90.0, -30.0, 85.0, 110.0],
])


def catmull_rom(points: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Points on the uniform Catmull-Rom spline through `points` (k, d) at u in [0, 1]."""
    k = len(points)
    padded = np.vstack([2 * points[0] - points[1], points, 2 * points[-1] - points[-2]])
    x = np.clip(u, 0.0, 1.0) * (k - 1)
    i = np.minimum(x.astype(np.int64), k - 2)
    f = (x - i)[:, None]
    p0, p1, p2, p3 = padded[i], padded[i + 1], padded[i + 2], padded[i + 3]
    return 0.5 * ((2 * p1) + (-p0 + p2) * f + (2 * p0 - 5 * p1 + 4 * p2 - p3) * f**2
                  + (-p0 + 3 * p1 - 3 * p2 + p3) * libm.power(f, 3))


def trajectory_deg(u: np.ndarray) -> np.ndarray:
    """Joint angles (n, 6) in degrees at normalised times u in [0, 1]."""
    u = np.asarray(u, dtype=np.float64)
    # Progress along the path: speed 1 - 0.5 cos(2 pi u) > 0, slower at the ends, never stopping.
    progress = u - 0.5 * libm.sin(2 * np.pi * u) / (2 * np.pi)
    return catmull_rom(WAYPOINTS_DEG, progress)


def sample_times_ns(rng: np.random.Generator, n: int = N_SAMPLES) -> np.ndarray:
    """Relative log times (n,) int64 with intervals drawn in [100, 167] ms (6 to 10 Hz)."""
    dt = rng.integers(MIN_DT_NS, MAX_DT_NS, size=n - 1, endpoint=True)
    return np.concatenate([[0], np.cumsum(dt)]).astype(np.int64)


@dataclass(frozen=True)
class ArmRun:
    """One manipulation recording: log times (ns) and reported joint angles (deg)."""

    name: str
    times_ns: np.ndarray  # (n,) int64
    joints_deg: np.ndarray  # (n, joints)


def _logged(rng: np.random.Generator, noise_deg: float) -> tuple[np.ndarray, np.ndarray]:
    rel = sample_times_ns(rng)
    joints = trajectory_deg(rel / rel[-1])
    if noise_deg:
        joints = joints + rng.normal(0.0, noise_deg, size=joints.shape)
    return rel, joints


def simulate_arm_runs(seed: int) -> list[ArmRun]:
    """The four manipulation runs for `seed`: learn, noisy, starts_near, starts_far."""
    rng = np.random.default_rng([seed, 23])
    learn_rel, learn = _logged(rng, 0.0)
    noisy_rel, noisy = _logged(rng, ENCODER_NOISE_DEG)

    picks = np.linspace(0, N_SAMPLES - 1, N_STARTS + 2)[1:-1].astype(int)
    near = learn[picks] + rng.normal(0.0, NEAR_OFFSET_DEG, size=(N_STARTS, 6))
    far = far_starts(rng, learn, -150.0, 220.0)
    return dated_runs([("learn", learn_rel, learn), ("noisy", noisy_rel, noisy), ("starts_near", None, near),
                       ("starts_far", None, far)], EPOCH_NS, check_limits, "simulated")


def far_starts(rng: np.random.Generator, trajectory: np.ndarray, low, high) -> np.ndarray:
    """N_STARTS positions drawn uniformly in [low, high] (per joint), each more than FAR_MIN_DEG
    from every trajectory point on some joint (rejection sampling)."""
    far = []
    while len(far) < N_STARTS:
        cand = rng.uniform(low, high, size=trajectory.shape[1])
        if np.min(np.max(np.abs(trajectory - cand), axis=1)) > FAR_MIN_DEG:
            far.append(cand)
    return np.array(far)


def dated_runs(runs: list[tuple[str, np.ndarray | None, np.ndarray]], epoch_ns: int,
               check: Callable[..., None], what: str) -> list[ArmRun]:
    """(name, relative log times or None for one start a second, joint angles) -> ArmRuns, each
    checked against the arm's limits, at `epoch_ns` plus RUN_GAP_NS per run before it."""
    out = []
    for index, (name, rel, joints) in enumerate(runs):
        check(joints, what=f"{what} {name} joint angles")
        rel = np.arange(len(joints), dtype=np.int64) * START_PERIOD_NS if rel is None else rel
        out.append(ArmRun(name, epoch_ns + index * RUN_GAP_NS + rel, joints))
    return out


def arm_messages(run: ArmRun) -> list[OutMessage]:
    """JointState (radians) and tool pose (forward kinematics) messages at each log time."""
    positions, quats = tool_pose(run.joints_deg)
    msgs: list[OutMessage] = []
    for t, q, p, o in zip(run.times_ns, np.radians(run.joints_deg), positions, quats, strict=True):
        msgs.append(joint_state_message(JOINT_TOPIC, int(t), JOINT_NAMES, q))
        msgs.append(pose_stamped_message(TOOL_TOPIC, int(t), p, o, frame_id=BASE_FRAME))
    return msgs
