"""Forward kinematics of the Mitsubishi PA10-6C arm (TASER's manipulator in the paper).

The PA10-6C is a 6-DoF anthropomorphic arm with a spherical wrist. Its link lengths are those of
the manufacturer's specification as reproduced in the PA-10 modelling literature, e.g.
N. A. Bompos, P. K. Artemiadis, A. S. Oikonomopoulos, K. J. Kyriakopoulos, "Modeling, full
identification and control of the Mitsubishi PA-10 robot arm", IEEE/ASME AIM 2007, and C. W.
Kennedy, J. P. Desai, "Modeling and control of the Mitsubishi PA-10 robot arm harmonic drive
system", IEEE/ASME Trans. Mechatronics 10(3), 2005:

    base to shoulder  d1 = 0.317 m      upper arm  a2 = 0.450 m
    elbow to wrist    d4 = 0.480 m      wrist to tool flange  d6 = 0.070 m

Standard (distal) Denavit-Hartenberg parameters used here, joint angle q_i in radians:

    i   a_i (m)   alpha_i   d_i (m)   theta_i          PA10 name  (paper Fig. 4 label)
    1   0         -90 deg   0.317     q1               S1  Shoulder Rotation
    2   0.450       0 deg   0         q2 - 90 deg      S2  Shoulder Pivot
    3   0         +90 deg   0         q3 + 90 deg      E1  Elbow
    4   0         -90 deg   0.480     q4               E2  Arm Rotation
    5   0         +90 deg   0         q5               W1  Hand Pivot
    6   0           0 deg   0.070     q6               W2  Hand Rotation

The theta offsets make the zero configuration the PA10's own: the arm stretched straight up, the
tool flange at (0, 0, 1.317) m with the base frame's orientation. Positive q2 and q3 tip the arm
towards +x (rotation about +y), positive q1, q4 and q6 turn about the vertical axes.

The link lengths come from the references above as remembered by the author of this module; they
were not checked against the Mitsubishi manual here. The exact numbers matter little for the SDM
experiments (the tool pose is stored data, not the address) but the geometry is a real PA10-like
arm. Software joint limits are +-255 degrees on every joint, as in the paper's footnote 1.
"""

from __future__ import annotations

import numpy as np

from sdmtool.sim import scalar_math as libm

JOINT_LIMIT_DEG = 255.0
JOINT_NAMES: tuple[str, ...] = ("j1", "j2", "j3", "j4", "j5", "j6")
PA10_NAMES: tuple[str, ...] = ("S1", "S2", "E1", "E2", "W1", "W2")
FIG4_LABELS: tuple[str, ...] = ("Shoulder Rotation", "Shoulder Pivot", "Elbow", "Arm Rotation",
                                "Hand Pivot", "Hand Rotation")

# (a, alpha, d, theta offset) per joint, metres and radians.
DH: np.ndarray = np.array([
    [0.000, -np.pi / 2, 0.317, 0.0],
    [0.450, 0.0, 0.000, -np.pi / 2],
    [0.000, np.pi / 2, 0.000, np.pi / 2],
    [0.000, -np.pi / 2, 0.480, 0.0],
    [0.000, np.pi / 2, 0.000, 0.0],
    [0.000, 0.0, 0.070, 0.0],
])


def check_limits(joints_deg: np.ndarray, *, what: str = "joint angles") -> None:
    """Raise ValueError when any joint is beyond the +-255 degree software limits."""
    q = np.asarray(joints_deg, dtype=np.float64)
    if not np.all(np.isfinite(q)) or np.any(np.abs(q) > JOINT_LIMIT_DEG):
        worst = float(np.nanmax(np.abs(q)))
        raise ValueError(f"{what} must lie within +-{JOINT_LIMIT_DEG:g} deg, got up to {worst:g} deg")


def _dh_transforms(q: np.ndarray) -> np.ndarray:
    """(n, 6, 4, 4) link transforms for joint angles q (n, 6) in radians."""
    a, alpha, d, offset = DH.T
    theta = q + offset
    ct, st = libm.cos(theta), libm.sin(theta)
    ca, sa = libm.cos(alpha), libm.sin(alpha)
    n = q.shape[0]
    t = np.zeros((n, 6, 4, 4))
    t[..., 0, 0], t[..., 0, 1], t[..., 0, 2], t[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    t[..., 1, 0], t[..., 1, 1], t[..., 1, 2], t[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    t[..., 2, 1], t[..., 2, 2], t[..., 2, 3] = sa, ca, d
    t[..., 3, 3] = 1.0
    return t


def _chain(joints_deg: np.ndarray) -> np.ndarray:
    """Cumulative transforms (n, 7, 4, 4): the base (identity), then each frame up to the tool flange."""
    q = np.radians(np.atleast_2d(np.asarray(joints_deg, dtype=np.float64)))
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"PA10-6C has 6 joints, got joint arrays of shape {q.shape}")
    links = _dh_transforms(q)
    frames = [np.broadcast_to(np.eye(4), (q.shape[0], 4, 4)).copy()]
    for i in range(6):
        frames.append(frames[-1] @ links[:, i])
    return np.stack(frames, axis=1)


def forward(joints_deg: np.ndarray) -> np.ndarray:
    """Tool flange transforms (n, 4, 4) in the base frame for joint angles (n, 6) in degrees."""
    return _chain(joints_deg)[:, -1]


def joint_positions(joints_deg: np.ndarray) -> np.ndarray:
    """Positions (n, 7, 3) of the base, the five intermediate frames and the tool flange."""
    return _chain(joints_deg)[:, :, :3, 3]


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) as (x, y, z, w), w >= 0, from rotation matrices (n, 3, 3)."""
    r = np.asarray(rot, dtype=np.float64).reshape(-1, 3, 3)
    q = np.empty((r.shape[0], 4))
    for k, m in enumerate(r):  # Shepperd's method: branch on the largest diagonal term
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2 * np.sqrt(tr + 1)
            q[k] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2 * np.sqrt(1 + m[0, 0] - m[1, 1] - m[2, 2])
            q[k] = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2 * np.sqrt(1 + m[1, 1] - m[0, 0] - m[2, 2])
            q[k] = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2 * np.sqrt(1 + m[2, 2] - m[0, 0] - m[1, 1])
            q[k] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, 3:4] < 0, -q, q)


def tool_pose(joints_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tool flange positions (n, 3) in metres and orientations (n, 4) as (x, y, z, w)."""
    t = forward(joints_deg)
    return t[:, :3, 3], rotation_to_quaternion(t[:, :3, :3])
