"""The README's own-recordings flows run as written: every shell block marked `README-test`, in
order, line by line, in a fresh folder holding small recordings this test writes (a navigation
route, a 7-joint arm and a place-recognition benchmark folder under the names the README uses;
the benchmark's recall is checked against plain numpy on gt.npy). Each flow ends in a report, and
neither the run nor the report warns that the memory is not doing its job (no fallback, no crowded
radius, no stalled loop), so the README cannot drift from the tool.

Slow (marked): three whole flows, six cases each, through the process pool; about 25 s and 17 s on
the shared 2-core AMD EPYC development machine, numba's cache warm (2 to 3 min cold) (`-m "not slow"` leaves them out)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from sdmtool.cli import main
from sdmtool.sources.write import image_message, joint_state_message, twist_message, write_recording

README = Path(__file__).resolve().parents[1] / "README.md"
T0 = 1_700_000_000_000_000_000
PERIOD = 200_000_000
PANDA = [f"panda_joint{k}" for k in range(1, 8)]


def marked_blocks() -> dict[str, list[str]]:
    """The command lines of each marked block (`<!-- README-test: NAME ... -->` then ```sh)."""
    found = re.findall(r"<!-- README-test: (\w+)[^>]*-->\n```sh\n(.*?)```", README.read_text(), flags=re.S)
    return {name: [line for line in body.splitlines() if line.strip()] for name, body in found}


def route(folder: Path, frames: int = 15, size: tuple[int, int] = (24, 32)) -> None:
    """route_learn.bag and route_replay.bag: a walk of views (neighbours alike), replayed with noise."""
    rng = np.random.default_rng(0)
    views = (np.cumsum(rng.integers(-25, 26, (frames, *size)), axis=0) + 128).clip(0, 255)
    for name, noise in (("route_learn", 0), ("route_replay", 2)):  # sensor noise of +-2 grey levels
        grey = (views + rng.integers(-noise, noise + 1, views.shape)).clip(0, 255).astype(np.uint8)
        messages = []
        for k in range(frames):
            t = T0 + k * PERIOD
            messages.append(image_message("/camera/image_raw", t, np.repeat(grey[k][..., None], 3, axis=2)))
            messages.append(twist_message("/cmd_vel", t, (0.1, 0, 0), (0, 0, 0)))
        write_recording(folder / f"{name}.bag", messages, fmt="rosbag1")


def arm(folder: Path, frames: int = 40) -> None:
    """arm_demo.bag and arm_replay.bag: seven arm joints and two fingers, a smooth motion."""
    rng = np.random.default_rng(1)
    s = np.linspace(0, 1, frames)[:, None]
    joints = np.deg2rad(-40 + 80 * s * np.array([1.0, 0.6, -0.8, 0.4, 1.1, -0.5, 0.9]) + 8 * np.sin(5 * s))
    for name, noise in (("arm_demo", 0.0), ("arm_replay", 0.002)):
        positions = joints + rng.normal(0, noise, joints.shape)
        messages = [joint_state_message("/joint_states", T0 + k * PERIOD, [*PANDA, "finger1", "finger2"], [*positions[k], 0.02, 0.02])
                    for k in range(frames)]
        write_recording(folder / f"{name}.bag", messages, fmt="rosbag1")


def places(folder: Path, frames: int = 16, size: tuple[int, int] = (24, 32)) -> None:
    """places/: reference/ and query/ PNG frames of one walk of views (the queries noisier and one
    frame on) and gt.npy: query q is at reference q + 1 and q + 2."""
    import cv2

    rng = np.random.default_rng(2)
    views = (np.cumsum(rng.integers(-25, 26, (frames + 2, *size)), axis=0) + 128).clip(0, 255)
    for name, first, noise in (("reference", 0, 0), ("query", 1, 3)):
        (folder / "places" / name).mkdir(parents=True)
        for k in range(frames):
            grey = (views[first + k] + rng.integers(-noise, noise + 1, size)).clip(0, 255).astype(np.uint8)
            cv2.imwrite(str(folder / "places" / name / f"{k:03d}.png"), grey)
    rows = np.empty(frames - 2, dtype=object)
    for q in range(frames - 2):
        rows[q] = (q, [q + 1, q + 2])
    np.save(folder / "places" / "gt.npy", rows, allow_pickle=True)


def independent_recall(folder: Path) -> float:
    """SAD nearest neighbour's recall@1 by plain numpy on the dataset's frames and gt.npy."""
    from sdmtool.dataset import load_dataset

    ds = load_dataset(folder / "datasets" / "places")
    ref, query = (s.fields["image"].astype(np.int64) for s in ds.sequences)
    truth = {int(q): set(map(int, r)) for q, r in np.load(folder / "places" / "gt.npy", allow_pickle=True)}
    best = np.abs(query[:, None] - ref[None]).sum(axis=(2, 3)).argmin(axis=1)
    return float(np.mean([best[q] in refs for q, refs in truth.items()]))


WARNINGS = ("fell back to the nearest location", "more than half", "did not reach the end", "stopped before")
FLOWS = {"navigation": ("route", route), "arm": ("arm", arm), "benchmark": ("places", places)}


@pytest.mark.slow
@pytest.mark.parametrize("flow", list(FLOWS))
def test_the_readme_flow_runs_as_written(tmp_path, monkeypatch, flow):
    blocks = marked_blocks()
    assert set(blocks) == set(FLOWS), "the README's marked blocks changed"
    report, make = FLOWS[flow]
    make(tmp_path)
    monkeypatch.chdir(tmp_path)
    outputs = []
    for line in blocks[flow]:
        words = shlex.split(line, comments=True)
        assert words[0] == "sdmtool", line
        result = CliRunner().invoke(main, words[1:])
        assert result.exit_code == 0, f"{line}\n{result.output}"
        outputs.append(result.output)
    assert not any("warning:" in out for out in outputs), "\n".join(outputs)
    # recipe new writes report.paper = false: the route's own figures (results.md), no Table IV
    assert not (tmp_path / "reports" / report / "table4.md").exists()
    table = (tmp_path / "reports" / report / "results.md").read_text()
    assert not [w for w in WARNINGS if w in table], table
    if flow == "benchmark":  # the recall it reports is the plain numpy one, against gt.npy
        record = next((tmp_path / "results" / "places").glob("*.json")).read_text()
        import json

        sad = json.loads(record)["metrics"]["localisation"]["methods"]["sad"]
        assert sad["n_with_truth"] == 14
        assert sad["recall@1"] == pytest.approx(independent_recall(tmp_path))
        assert "nearest neighbour, SAD" in (tmp_path / "reports" / "places" / "localisation.md").read_text()
