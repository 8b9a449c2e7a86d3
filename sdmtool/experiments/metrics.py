"""The metrics every experiment and report shares (definitions in docs/ARCHITECTURE.md and DESIGN.md).

For one query: distances from its address to every hard location, reduced to the closest, the
second closest and the mean over all. Over a run the three are averaged first and the increases are
computed from the averages, which is how the paper's own Table IV figures come out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class DistanceSummary:
    dist_closest: float
    dist_second: float
    dist_mean_all: float
    inc_second_pct: float
    inc_mean_pct: float
    queries: int

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def query_distances(all_distances: np.ndarray) -> np.ndarray:
    """Per query (row): closest, second closest and mean distance over all hard locations.

    With a single hard location the second closest is undefined and reported as NaN.
    """
    d = np.asarray(all_distances, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] == 0:
        raise ValueError(f"expected a (queries, locations) array with locations >= 1, got shape {d.shape}")
    if d.shape[1] >= 2:
        two = np.partition(d, 1, axis=1)[:, :2]
        closest, second = two[:, 0], two[:, 1]
    else:
        closest, second = d[:, 0], np.full(d.shape[0], np.nan)
    return np.stack([closest, second, d.mean(axis=1)], axis=1)


def summarise_distances(per_query: np.ndarray) -> DistanceSummary:
    """Average the per-query (closest, second, mean) rows and derive the two increases in percent."""
    rows = np.asarray(per_query, dtype=np.float64)
    closest, second, mean_all = rows.mean(axis=0)
    return DistanceSummary(
        dist_closest=float(closest),
        dist_second=float(second),
        dist_mean_all=float(mean_all),
        inc_second_pct=_increase_pct(second, closest),
        inc_mean_pct=_increase_pct(mean_all, closest),
        queries=int(rows.shape[0]),
    )


def _increase_pct(value: float, base: float) -> float:
    if base == 0:
        return 0.0 if value == 0 else float("inf")
    return float((value - base) / base * 100.0)


def prediction_errors(predicted_index: np.ndarray) -> int:
    """Count the step backs in a predicted sequence: index at t+1 smaller than at t."""
    p = np.asarray(predicted_index, dtype=np.int64)
    return int(np.count_nonzero(np.diff(p) < 0)) if p.size > 1 else 0


def step_back_positions(predicted_index: np.ndarray) -> np.ndarray:
    """Frame positions t+1 at which the prediction stepped back (for plots)."""
    p = np.asarray(predicted_index, dtype=np.int64)
    return np.flatnonzero(np.diff(p) < 0) + 1


def query_positions(n_frames: int, queries: int) -> np.ndarray:
    """Evenly spaced frame positions used as the distance-statistics queries of one run."""
    if n_frames <= 0:
        return np.zeros(0, dtype=np.int64)
    count = min(queries, n_frames)
    return np.unique(np.linspace(0, n_frames - 1, count).round().astype(np.int64))


def wilson_interval(successes: int, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a success rate (95 % by default); (0, 1) without trials.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0 or n successes.
    """
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z * np.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / (1 + z2 / trials)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))
