"""Distances between recalled and learnt joint trajectories (DESIGN.md, "Localisation and
trajectory metrics"): dynamic time warping, the discrete Fréchet distance, and "reaches the end".

Trajectories are (n, J) arrays of joint vectors in degrees (a 1-D array is one joint); the point
distance is Euclidean over the joints, so results are in degrees too. Both distances are O(n m)
time and O(m) memory: one numba pass over the rows, keeping only the previous row.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def _as_curve(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or len(a) == 0:
        raise ValueError(f"{name} must be a non-empty (n, joints) array, got shape {np.shape(x)}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return np.ascontiguousarray(a)


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = _as_curve(a, "a"), _as_curve(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b must have the same joints, got {a.shape[1]} and {b.shape[1]}")
    return a, b


@njit(cache=True, inline="always")
def _dist(a, i, b, j):  # pragma: no cover - compiled
    s = 0.0
    for c in range(a.shape[1]):
        d = a[i, c] - b[j, c]
        s += d * d
    return math.sqrt(s)


@njit(cache=True)
def _dtw(a, b):  # pragma: no cover - compiled
    n, m = a.shape[0], b.shape[0]
    prev = np.full(m, np.inf)
    cur = np.empty(m)
    for i in range(n):
        for j in range(m):
            if i == 0 and j == 0:
                step = 0.0
            else:
                step = np.inf
                if i > 0:
                    step = min(step, prev[j])
                if j > 0:
                    step = min(step, cur[j - 1])
                if i > 0 and j > 0:
                    step = min(step, prev[j - 1])
            cur[j] = _dist(a, i, b, j) + step
        prev, cur = cur, prev
    return prev[m - 1]


@njit(cache=True)
def _frechet(a, b):  # pragma: no cover - compiled
    n, m = a.shape[0], b.shape[0]
    prev = np.full(m, np.inf)
    cur = np.empty(m)
    for i in range(n):
        for j in range(m):
            if i == 0 and j == 0:
                step = 0.0  # the walk starts at (0, 0): only d(0, 0) counts
            else:
                step = np.inf
                if i > 0:
                    step = min(step, prev[j])
                if j > 0:
                    step = min(step, cur[j - 1])
                if i > 0 and j > 0:
                    step = min(step, prev[j - 1])
            cur[j] = max(_dist(a, i, b, j), step)
        prev, cur = cur, prev
    return prev[m - 1]


def dtw_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Dynamic time warping cost: the smallest sum of point distances over a monotone warping path
    from (0, 0) to (n - 1, m - 1) with steps (1, 0), (0, 1), (1, 1); not normalised by length."""
    a, b = _pair(a, b)
    return float(_dtw(a, b))


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Discrete Fréchet distance (Eiter and Mannila 1994): the smallest, over monotone couplings
    of the two point sequences, of the largest point distance along the coupling."""
    a, b = _pair(a, b)
    return float(_frechet(a, b))


def reaches_end(
    trajectory: np.ndarray, target: np.ndarray, *, tolerance: float, final_only: bool = False
) -> bool:
    """Whether the trajectory comes within ``tolerance`` (Euclidean over the joints, degrees,
    inclusive) of ``target``, the last learnt joint vector: at any point, or with ``final_only``
    at its last point."""
    t = _as_curve(trajectory, "trajectory")
    goal = np.asarray(target, dtype=np.float64).ravel()
    if goal.shape != (t.shape[1],):
        raise ValueError(f"target must have {t.shape[1]} joints, got shape {np.shape(target)}")
    if not tolerance >= 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    points = t[-1:] if final_only else t
    return bool(np.min(np.linalg.norm(points - goal, axis=1)) <= tolerance)
