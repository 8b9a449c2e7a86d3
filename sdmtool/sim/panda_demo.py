"""A pick-and-place demonstration on a Franka Emika Panda, recorded as joint states only.

The kind of recording public 7-DoF demonstrations are: `sensor_msgs/JointState` on /joint_states
at 20 Hz (a few ms of jitter), the seven arm joints and the gripper's two finger joints in
franka_ros's order, positions in radians (fingers in metres), and no tool-pose topic. A user
ingests the arm joints with `--joints panda_joint1,...,panda_joint7`.

The motion is a smooth path through seven joint-space waypoints (ready pose, above the cube,
grasp, lift, carry, place, retreat), a Catmull-Rom spline like the PA10's, traversed the way a
person guides the arm: slow at the start and end, slowing down again at the grasp and at the
place, never stopping (no two samples coincide). The gripper closes on a 5 cm cube at the grasp
and opens at the place.

Runs:
- learn: the demonstration, 320 samples (16 s), encoders exact to the logged precision;
- noisy: the same motion repeated, logged at other instants, with encoder noise (0.1 deg);
- starts_near: 8 start positions about 3 deg per joint off trajectory points;
- starts_far: 8 positions within the joint limits, each more than 40 deg from every trajectory
  point on some joint.
"""

from __future__ import annotations

import numpy as np

from sdmtool.sim import scalar_math as libm
from sdmtool.sim.manipulation import N_STARTS, ArmRun, catmull_rom, dated_runs, far_starts
from sdmtool.sim.panda import (
    FINGER_MAX_M,
    FINGER_NAMES,
    JOINT_NAMES,
    Q_MAX_DEG,
    Q_MIN_DEG,
    check_limits,
)
from sdmtool.sources.write import OutMessage, joint_state_message

JOINT_TOPIC = "/joint_states"
N_SAMPLES = 320
PERIOD_NS = 50_000_000  # 20 Hz
JITTER_NS = 3_000_000
ENCODER_NOISE_DEG = 0.1
NEAR_OFFSET_DEG = 3.0
EPOCH_NS = 1_709_294_400 * 1_000_000_000  # 2024-03-01 12:00:00 UTC
CUBE_FINGER_M = 0.025  # each finger's opening on a 5 cm cube

# Waypoints in degrees, columns panda_joint1..7: ready, above the cube, grasp, lift, carry, place, retreat.
WAYPOINTS_DEG = np.array([
    [0.0, -45.0, 0.0, -135.0, 0.0, 90.0, 45.0],
    [-30.0, 5.0, -15.0, -120.0, 10.0, 125.0, 15.0],
    [-32.0, 25.0, -15.0, -105.0, 12.0, 130.0, 15.0],
    [-30.0, -5.0, -10.0, -125.0, 10.0, 120.0, 20.0],
    [35.0, -15.0, 20.0, -130.0, -15.0, 115.0, 80.0],
    [40.0, 15.0, 20.0, -110.0, -15.0, 125.0, 85.0],
    [10.0, -30.0, 5.0, -140.0, 0.0, 105.0, 55.0],
])
GRASP, PLACE = 2, 5  # waypoints where the hand slows down and the gripper closes / opens


def _progress(u: np.ndarray) -> np.ndarray:
    """Progress along the path (0..1) at normalised times u: the integral of a guiding speed that
    dips at the start and end and at the grasp and place, and never reaches zero."""
    grid = np.linspace(0.0, 1.0, 2001)
    k = len(WAYPOINTS_DEG) - 1
    speed = 1.0 - 0.6 * libm.cos(2 * np.pi * grid)
    for waypoint in (GRASP, PLACE):
        speed = speed - 0.5 * libm.exp(-np.square((grid - waypoint / k) / 0.05))
    area = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * np.diff(grid))])
    return np.interp(np.asarray(u, dtype=np.float64), grid, area / area[-1])


def demonstration_deg(u: np.ndarray) -> np.ndarray:
    """Joint angles (n, 7) in degrees at normalised times u in [0, 1]."""
    return catmull_rom(WAYPOINTS_DEG, _progress(u))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    s = np.clip(x, 0.0, 1.0)
    return s * s * (3 - 2 * s)


def fingers_m(u: np.ndarray) -> np.ndarray:
    """Each finger's position (n,) in metres: open, closing on the cube just before the grasp
    waypoint, opening again just before the place waypoint (each over 3 % of the path)."""
    p, k = _progress(u), len(WAYPOINTS_DEG) - 1
    closing = _smoothstep((p - (GRASP / k - 0.04)) / 0.03)
    opening = _smoothstep((p - (PLACE / k - 0.04)) / 0.03)
    return FINGER_MAX_M - (FINGER_MAX_M - CUBE_FINGER_M) * (closing - opening)


def _sample_times(rng: np.random.Generator) -> np.ndarray:
    """Relative log times (n,) int64 at 20 Hz with up to 3 ms of jitter."""
    dt = rng.integers(PERIOD_NS - JITTER_NS, PERIOD_NS + JITTER_NS, size=N_SAMPLES - 1, endpoint=True)
    return np.concatenate([[0], np.cumsum(dt)]).astype(np.int64)


def simulate_panda_runs(seed: int) -> list[ArmRun]:
    """The four Panda runs for `seed`: learn, noisy, starts_near, starts_far (joint angles in degrees)."""
    rng = np.random.default_rng([seed, 7])
    learn_rel = _sample_times(rng)
    learn = demonstration_deg(learn_rel / learn_rel[-1])
    noisy_rel = _sample_times(rng)
    shift = rng.uniform(0.2, 0.8) / N_SAMPLES  # logged at other instants along the same motion
    noisy = demonstration_deg(np.clip(noisy_rel / noisy_rel[-1] + shift, 0.0, 1.0))
    noisy = noisy + rng.normal(0.0, ENCODER_NOISE_DEG, size=noisy.shape)

    picks = np.linspace(0, N_SAMPLES - 1, N_STARTS + 2)[1:-1].astype(int)
    near = np.clip(learn[picks] + rng.normal(0.0, NEAR_OFFSET_DEG, size=(N_STARTS, 7)), Q_MIN_DEG + 1, Q_MAX_DEG - 1)
    far = far_starts(rng, learn, Q_MIN_DEG + 5, Q_MAX_DEG - 5)  # within the limits
    return dated_runs([("learn", learn_rel, learn), ("noisy", noisy_rel, noisy), ("starts_near", None, near),
                       ("starts_far", None, far)], EPOCH_NS, check_limits, "simulated Panda")


def panda_messages(run: ArmRun) -> list[OutMessage]:
    """JointState messages of the seven arm joints (radians) and the two fingers (metres).

    The fingers follow the demonstration's progress in the learning and noisy runs and stay
    open at the start positions."""
    if run.name in ("learn", "noisy"):
        rel = run.times_ns - run.times_ns[0]
        fingers = fingers_m(rel / rel[-1])
    else:
        fingers = np.full(len(run.times_ns), FINGER_MAX_M)
    names = (*JOINT_NAMES, *FINGER_NAMES)
    return [
        joint_state_message(JOINT_TOPIC, int(t), names, np.concatenate([q, [f, f]]))
        for t, q, f in zip(run.times_ns, np.radians(run.joints_deg), fingers, strict=True)
    ]
