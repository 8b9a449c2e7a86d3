"""Small in-test datasets for the protocols, runner and reports (no recordings involved)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sdmtool.dataset import Dataset, Sequence, save_dataset

_T0 = 1_700_000_000_000_000_000  # a fixed epoch: no wall clock in tests


def _times(n: int, period_ns: int) -> np.ndarray:
    return (_T0 + np.arange(n, dtype=np.int64) * period_ns).astype(np.int64)


def navigation_dataset(frames: int = 12, size: tuple[int, int] = (16, 20), seed: int = 0) -> Dataset:
    """A route whose neighbouring views are alike (a random walk of images), replayed with noise."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.integers(-20, 21, (frames, *size)), axis=0) + 128
    base = walk.clip(0, 255)

    def run(label: str, noise: int) -> Sequence:
        image = (base + rng.integers(-noise, noise + 1, base.shape)).clip(0, 255).astype(np.uint8)
        t = _times(frames, 200_000_000)
        motion = np.full(frames, ord("F"), dtype=np.uint8)
        return Sequence(label, {"image": image, "log_time_ns": t, "stamp_ns": t, "motion": motion})

    return Dataset("navigation", [run("learn", 0), run("t1", 6), run("t2", 12)])


def manipulation_dataset(frames: int = 40, seed: int = 0) -> Dataset:
    """A smooth six-joint trajectory, a noisy replay and a start a few degrees off."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, frames)[:, None]
    joints = -60 + 180 * s * np.array([1.0, 0.5, -0.8, 0.3, 1.2, -0.4]) + 10 * np.sin(6 * s)
    pose = np.concatenate([0.5 * np.cos(s) * np.ones((1, 3)), 30 * s * np.ones((1, 3))], axis=1)

    def run(label: str, noise: float, offset: float = 0.0) -> Sequence:
        j = joints + offset + rng.normal(0, noise, joints.shape) if noise else joints + offset
        t = _times(frames, 125_000_000)
        return Sequence(label, {"joints": j.astype(np.float64), "pose": pose.astype(np.float64), "log_time_ns": t, "stamp_ns": t})

    return Dataset("manipulation", [run("learn", 0.0), run("noisy", 0.05), run("start-near", 0.0, 2.0)])


def saved(dataset: Dataset, folder: Path) -> Path:
    return save_dataset(dataset, folder)


def write_recipe_file(folder: Path, text: str, name: str = "recipe.toml") -> Path:
    """A recipe file in `folder` (tests fill in dataset paths themselves)."""
    path = folder / name
    path.write_text(text)
    return path
