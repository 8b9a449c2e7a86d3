"""Manipulation baselines beside the SDM's closed loop (issue 37, docs/trajectories.md): DMP and
ProMP (the movement-primitives package) and Gaussian Mixture Regression (gmr), each fitted on the
learnt joint trajectory alone and rolled out from the starts the closed loops use, and the
metrics every method is scored by against the learnt trajectory, in joint degrees.

Plain functions over arrays: a trajectory is an (n, joints) float array in degrees, a start one
joint vector. Every rollout has the learnt number of steps (n points, the start first), as the
demonstration does; the SDM's loop has as many as it ran.

- DMP: `movement_primitives.dmp.DMP` imitates the demonstration (time 0 .. (n - 1) dt), then runs
  open loop with the start as y0 and the learnt end as its goal. Integrated by the package's
  pure-Python RK4 step, not its Cython one: the numbers must not depend on whether the package's
  extension compiled where it was installed.
- ProMP: `movement_primitives.promp.ProMP` on the demonstration's weights (ridge regression); one
  demonstration gives no covariance, so the weights get an isotropic prior, and the rollout is the
  mean trajectory conditioned on the start at t = 0 (with an exact via-point the prior's scale
  drops out of the mean).
- GMR: a Gaussian mixture (`gmr.GMM`, k-means++ from `seed`) over (phase, x, x_{t+1} - x), the
  joints standardised by the demonstration's spread, x each learnt point and seeded jittered
  copies of it; the rollout integrates x_{t+1} = x_t + E[dx | phase_t, x_t] from the start, each
  step no larger than the demonstration's largest: a dynamical system with no goal of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdmtool.experiments.trajectory import dtw_distance, frechet_distance, reaches_end

BASELINES = ("dmp", "promp", "gmr")
METHOD_NAMES = {"dmp": "DMP", "promp": "ProMP", "gmr": "GMR"}

# Settings, fixed for every arm (docs/trajectories.md): enough basis functions to follow a
# 256 to 320-step demonstration to a fraction of a degree, no more.
DT = 0.01  # s per learnt step: only sets the DMP's and ProMP's clock, the rollouts are per step
DMP_WEIGHTS = 50
PROMP_WEIGHTS = 50
GMR_COMPONENTS = 12
GMR_JITTER = 0.02  # in units of each joint's spread over the demonstration
GMR_COPIES = 4
GMR_ITERATIONS = 50


@dataclass(frozen=True)
class Fitted:
    """One baseline fitted on one demonstration; `rollout` starts it anywhere."""

    method: str
    learnt: np.ndarray
    model: object
    scale: tuple[np.ndarray, ...] | None = None  # GMR: the joints' mean, spread and largest step

    def rollout(self, start: np.ndarray) -> np.ndarray:
        return rollout_many(self, np.asarray(start, dtype=np.float64)[None])[0]


def _curve(learnt: np.ndarray) -> np.ndarray:
    y = np.asarray(learnt, dtype=np.float64)
    if y.ndim != 2 or len(y) < 3 or not np.isfinite(y).all():
        raise ValueError(f"the learnt trajectory must be a finite (n >= 3, joints) array, got shape {np.shape(learnt)}")
    return y


def _phase(n: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n)


def fit(method: str, learnt: np.ndarray, *, seed: int = 0) -> Fitted:
    """Fit `method` ("dmp", "promp" or "gmr") on the learnt (n, joints) trajectory in degrees."""
    y = _curve(learnt)
    n, joints = y.shape
    times = np.arange(n) * DT
    if method == "dmp":
        from movement_primitives.dmp import DMP

        dmp = DMP(n_dims=joints, execution_time=float(times[-1]), dt=DT, n_weights_per_dim=DMP_WEIGHTS)
        dmp.imitate(times, y)
        return Fitted(method, y, dmp)
    if method == "promp":
        from movement_primitives.promp import ProMP

        promp = ProMP(n_dims=joints, n_weights_per_dim=PROMP_WEIGHTS)
        weights = promp.weights(times / times[-1], y, lmbda=1e-6)
        promp.from_weight_distribution(weights, np.eye(len(weights)))  # the isotropic prior
        return Fitted(method, y, promp)
    if method == "gmr":
        from gmr import GMM

        mean, spread = y.mean(axis=0), y.std(axis=0)
        spread = np.where(spread > 1e-9, spread, 1.0)  # a joint that never moves
        z = (y - mean) / spread
        # One demonstration is a curve: its (x, dx) samples span a line in each component, whose
        # covariance EM cannot invert. Seeded jittered copies of each point, each with the step to
        # the next learnt point as its target, give the mixture width and a flow that leads back.
        # The phase (0 .. 1 over the demonstration) is an input too: a demonstration that passes
        # the same joints twice (the Panda's grasp and place) leaves x alone ambiguous, and the
        # state-only flow ran off from the Panda's own start (docs/trajectories.md).
        rng = np.random.default_rng(seed)
        phase = _phase(n)[:-1, None]
        points = [z[:-1]] + [z[:-1] + rng.normal(0.0, GMR_JITTER, z[:-1].shape) for _ in range(GMR_COPIES)]
        samples = np.vstack([np.hstack([phase, x, z[1:] - x]) for x in points])
        gmm = GMM(n_components=min(GMR_COMPONENTS, n - 1), random_state=seed)
        gmm.from_samples(samples, init_params="kmeans++", n_iter=GMR_ITERATIONS, R_diff=1e-3)
        step_limit = np.abs(np.diff(z, axis=0)).max(axis=0)  # the demonstration's fastest step, per joint
        return Fitted(method, y, gmm, (mean, spread, step_limit))
    raise ValueError(f"unknown baseline {method!r}: expected one of {', '.join(BASELINES)}")


def rollout_many(fitted: Fitted, starts: np.ndarray) -> np.ndarray:
    """(k, n, joints): the fitted baseline rolled out from each of the k start joint vectors for
    the learnt number of steps, the start itself first."""
    y = fitted.learnt
    n, joints = y.shape
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, joints)
    if not np.isfinite(starts).all():
        raise ValueError("every start must be a finite joint vector")
    out = np.empty((len(starts), n, joints))
    if fitted.method == "dmp":
        dmp = fitted.model
        for k, start in enumerate(starts):
            dmp.configure(start_y=start, goal_y=y[-1])
            _, path = dmp.open_loop(step_function="rk4")
            path = path[:n]  # arange(0, T + dt, dt) can give one point more than the demonstration
            out[k, : len(path)] = path
            out[k, len(path):] = path[-1]
    elif fitted.method == "promp":
        times = np.arange(n) / (n - 1)
        for k, start in enumerate(starts):
            out[k] = fitted.model.condition_position(start, t=0.0, t_max=1.0).mean_trajectory(times)
    elif fitted.method == "gmr":
        mean, spread, step_limit = fitted.scale
        inputs = np.arange(joints + 1)  # the phase, then the joints
        phase = _phase(n)
        z = (starts - mean) / spread
        out[:, 0] = starts
        for t in range(1, n):  # all starts in one conditional-mean call per step
            step = fitted.model.predict(inputs, np.hstack([np.full((len(z), 1), phase[t - 1]), z]))
            # No faster than the demonstration: as a joint's velocity limit would, it keeps a
            # flow that points away from the data from running off to thousands of degrees.
            z = z + np.clip(step, -step_limit, step_limit)
            out[:, t] = z * spread + mean
    else:  # pragma: no cover - fit() names the methods
        raise ValueError(f"unknown baseline {fitted.method!r}")
    return out


# The cases of one recipe (modes, copies) share the demonstration and the starts: each baseline is
# fitted and rolled out once per process, not once per case.
_ROLLOUTS: dict[tuple, np.ndarray] = {}


def rollouts(method: str, learnt: np.ndarray, starts: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """`rollout_many(fit(method, learnt, seed=seed), starts)`, remembered for the same inputs."""
    y = _curve(learnt)
    s = np.ascontiguousarray(starts, dtype=np.float64)
    key = (method, int(seed), y.shape, y.tobytes(), s.shape, s.tobytes())
    if key not in _ROLLOUTS:
        if len(_ROLLOUTS) >= 16:
            _ROLLOUTS.clear()
        _ROLLOUTS[key] = rollout_many(fit(method, y, seed=seed), s)
    return _ROLLOUTS[key].copy()


def trajectory_metrics(trajectory: np.ndarray, learnt: np.ndarray, *, tolerance: float) -> dict:
    """A trajectory against the learnt one, in joint degrees (Euclidean over the joints):
    whether its last point lies within `tolerance` of the learnt end, the DTW cost (a sum over
    the warping path) and the discrete Fréchet distance to the learnt trajectory, the final error;
    beside them the start's distance to the learnt start (a floor under the Fréchet distance, as
    both curves are coupled at their first points) and the largest single step (a loop or a
    primitive that jumps back to the demonstration shows it here)."""
    t, y = np.asarray(trajectory, dtype=np.float64), _curve(learnt)
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1) if len(t) > 1 else np.zeros(1)
    return {
        "reaches_end": reaches_end(t, y[-1], tolerance=tolerance, final_only=True),
        "dtw_deg": dtw_distance(t, y),
        "frechet_deg": frechet_distance(t, y),
        "final_error_deg": float(np.linalg.norm(t[-1] - y[-1])),
        "start_offset_deg": float(np.linalg.norm(t[0] - y[0])),
        "largest_step_deg": float(steps.max()),
        "steps": int(len(t)),
    }


def summarise(rows: list[dict]) -> dict:
    """Pooled over starts: how many reached the end, the mean DTW, Fréchet and final error and
    the largest final error."""
    if not rows:
        return {"starts": 0}
    return {
        "starts": len(rows),
        "reached": int(sum(r["reaches_end"] for r in rows)),
        "dtw_deg": float(np.mean([r["dtw_deg"] for r in rows])),
        "frechet_deg": float(np.mean([r["frechet_deg"] for r in rows])),
        "final_error_deg": float(np.mean([r["final_error_deg"] for r in rows])),
        "max_final_error_deg": float(np.max([r["final_error_deg"] for r in rows])),
        "start_offset_deg": float(np.mean([r["start_offset_deg"] for r in rows])),
        "largest_step_deg": float(np.mean([r["largest_step_deg"] for r in rows])),
    }
