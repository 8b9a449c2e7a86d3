"""Forward kinematics and joint limits of the Franka Emika Panda (7 revolute joints).

Source: Franka Emika, "Robot and interface specifications" of the Franka Control Interface
documentation (https://frankaemika.github.io/docs/control_parameters.html), which gives the
kinematics as modified (Craig) Denavit-Hartenberg parameters and the joint limits below; the same
numbers are in franka_description's URDF (joint origins and limits) and in P. Corke's Robotics
Toolbox model `roboticstoolbox.models.DH.Panda`, which cites that page.

Modified DH, each row the transform Rx(alpha) Tx(a) Rz(theta_i) Tz(d), joint angle q_i in radians:

    joint   a (m)     d (m)    alpha     theta
    1       0         0.333    0         q1
    2       0         0        -90 deg   q2
    3       0         0.316    +90 deg   q3
    4       0.0825    0        +90 deg   q4
    5       -0.0825   0.384    -90 deg   q5
    6       0         0        +90 deg   q6
    7       0.088     0        +90 deg   q7
    flange  0         0.107    0         0

Joint limits (rad): q1, q3, q5, q7 within +-2.8973; q2 within +-1.7628; q4 in [-3.0718, -0.0698];
q6 in [-0.0175, 3.7525]. At q = 0 the arm stands upright with the flange at (0.088, 0, 0.926) m,
pointing down. Joint names are franka_ros's: panda_joint1 .. panda_joint7; the gripper's two
prismatic finger joints (panda_finger_joint1, 2, metres, 0 to 0.04 each) are published beside them.
"""

from __future__ import annotations

import numpy as np

from sdmtool.sim import scalar_math as libm

JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{k}" for k in range(1, 8))
FINGER_NAMES: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
FINGER_MAX_M = 0.04

# (a, d, alpha) per joint, then the flange; metres and radians.
MDH: np.ndarray = np.array([
    [0.0, 0.333, 0.0],
    [0.0, 0.0, -np.pi / 2],
    [0.0, 0.316, np.pi / 2],
    [0.0825, 0.0, np.pi / 2],
    [-0.0825, 0.384, -np.pi / 2],
    [0.0, 0.0, np.pi / 2],
    [0.088, 0.0, np.pi / 2],
])
FLANGE_D = 0.107

Q_MIN_RAD = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX_RAD = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
Q_MIN_DEG, Q_MAX_DEG = np.degrees(Q_MIN_RAD), np.degrees(Q_MAX_RAD)


def check_limits(joints_deg: np.ndarray, *, what: str = "joint angles") -> None:
    """Raise ValueError when any joint angle (n, 7) degrees is outside the Panda's limits."""
    q = np.asarray(joints_deg, dtype=np.float64).reshape(-1, 7)
    outside = ~np.isfinite(q) | (q < Q_MIN_DEG) | (q > Q_MAX_DEG)
    if outside.any():
        row, joint = (int(v[0]) for v in np.nonzero(outside))
        raise ValueError(
            f"{what}: {JOINT_NAMES[joint]} is {q[row, joint]:g} deg at sample {row}; "
            f"expected within [{Q_MIN_DEG[joint]:.2f}, {Q_MAX_DEG[joint]:.2f}] deg"
        )


def _link(a: float, d: float, alpha: float, theta: np.ndarray) -> np.ndarray:
    """(n, 4, 4) modified DH transforms Rx(alpha) Tx(a) Rz(theta) Tz(d)."""
    ct, st = libm.cos(theta), libm.sin(theta)
    ca, sa = libm.cos(alpha), libm.sin(alpha)
    t = np.zeros((theta.shape[0], 4, 4))
    t[:, 0, 0], t[:, 0, 1], t[:, 0, 3] = ct, -st, a
    t[:, 1, 0], t[:, 1, 1], t[:, 1, 2], t[:, 1, 3] = st * ca, ct * ca, -sa, -sa * d
    t[:, 2, 0], t[:, 2, 1], t[:, 2, 2], t[:, 2, 3] = st * sa, ct * sa, ca, ca * d
    t[:, 3, 3] = 1.0
    return t


def _chain(joints_deg: np.ndarray) -> np.ndarray:
    """Cumulative transforms (n, 9, 4, 4): the base, each of the seven joint frames, the flange."""
    q = np.radians(np.atleast_2d(np.asarray(joints_deg, dtype=np.float64)))
    if q.ndim != 2 or q.shape[1] != 7:
        raise ValueError(f"the Panda has 7 joints, got joint arrays of shape {q.shape}")
    frames = [np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()]
    for (a, d, alpha), theta in zip(MDH, q.T, strict=True):
        frames.append(frames[-1] @ _link(a, d, alpha, theta))
    frames.append(frames[-1] @ _link(0.0, FLANGE_D, 0.0, np.zeros(q.shape[0])))
    return np.stack(frames, axis=1)


def forward(joints_deg: np.ndarray) -> np.ndarray:
    """Flange transforms (n, 4, 4) in the base frame for joint angles (n, 7) in degrees."""
    return _chain(joints_deg)[:, -1]


def joint_positions(joints_deg: np.ndarray) -> np.ndarray:
    """Positions (n, 9, 3) of the base, the seven joint frames and the flange."""
    return _chain(joints_deg)[:, :, :3, 3]
