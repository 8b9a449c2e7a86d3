"""`recipe new` then `run`, unedited, on a 7-joint arm (issue 36): the simulated Panda from its
joint states alone, and the same runs with a tool pose computed from its kinematics. The recipe
chooses each mode's radius and read-out by closed loops from the test runs' starts
(`sdmtool/recipe/new.py`, ARM_CHOICES); every loop of every case it writes then reaches the end of
the trajectory, with no warning.

Break this was seen to catch: `choose_arm_setting` always taking the first choice (half the step,
the summed read): sum-code and arithmetic then stall at index 111 / 127 on the noisy run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from sdmtool.cli import main
from sdmtool.dataset import ingest, load_dataset
from sdmtool.recipe.new import ARM_CHOICES, choose_arm_setting
from sdmtool.sim import panda
from sdmtool.sim.panda_demo import JOINT_NAMES, panda_messages, simulate_panda_runs
from sdmtool.sources.write import pose_stamped_message, write_recording

SHIPPED = Path(__file__).resolve().parents[1] / "datasets" / "recordings" / "panda"
RUNS = ("learn", "noisy", "starts_near", "starts_far")
TOOL_TOPIC = "/tool_pose"


def _with_tool_pose(out: Path) -> list[Path]:
    """The shipped Panda runs (seed 0) with a PoseStamped of the flange from the forward kinematics
    beside every joint state."""
    paths = []
    for run in simulate_panda_runs(0):
        flange = panda.forward(run.joints_deg)
        quaternions = Rotation.from_matrix(flange[:, :3, :3]).as_quat()  # x, y, z, w
        poses = [pose_stamped_message(TOOL_TOPIC, int(t), f[:3, 3], q, frame_id="panda_link0")
                 for t, f, q in zip(run.times_ns, flange, quaternions, strict=True)]
        paths.append(write_recording(out / f"panda_{run.name}.mcap", [*panda_messages(run), *poses], fmt="mcap"))
    return paths


CASES = {
    "joints": lambda out: ([SHIPPED / "panda_learn", SHIPPED / "panda_noisy.bag", SHIPPED / "panda_starts_near.bag",
                            SHIPPED / "panda_starts_far"], "none"),
    "tool-pose": lambda out: (_with_tool_pose(out), TOOL_TOPIC),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_recipe_new_then_run_reaches_the_end_from_every_start_in_every_mode(tmp_path, kind):
    recordings, pose_topic = CASES[kind](tmp_path / "rec")
    ingest([str(p) for p in recordings], kind="manipulation", out=tmp_path / "panda", joints=list(JOINT_NAMES),
           pose_topic=pose_topic)
    assert load_dataset(tmp_path / "panda").outline().has_pose == (kind == "tool-pose")
    cli = CliRunner()
    recipe = tmp_path / "panda.toml"
    made = cli.invoke(main, ["recipe", "new", "--dataset", str(tmp_path / "panda"), "--out", str(recipe)])
    assert made.exit_code == 0, made.output
    assert "Arm radius and read-out per mode, measured by closed loops" in made.output
    text = recipe.read_text()
    assert ("with the tool pose" in text) == (kind == "tool-pose")
    assert text.count("# Measured by closed loops from every test run's start") == 3
    run = cli.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "-q"])
    assert run.exit_code == 0, run.output
    assert "warning:" not in run.output, run.output
    records = [json.loads(p.read_text()) for p in sorted((tmp_path / "results" / "panda").glob("*.json"))]
    assert len(records) == 6  # three modes, 1 and 5 copies
    for record in records:
        assert record["metrics"]["did_not_finish"] == 0, (record["case"]["name"], [r["stop"] for r in record["metrics"]["runs"]])
        assert all(r["finished"] for r in record["metrics"]["runs"]), record["case"]["name"]
        assert len(record["metrics"]["runs"]) == 3
    # The measured choice, not the rule alone: half the median step stalls sum-code's summed read here.
    sum_code = text[text.index('name = "sum-code"'):text.index('name = "arithmetic"')]
    assert "radius half the step" in sum_code and "radius a third the step" in sum_code


def test_the_arm_setting_is_the_first_choice_that_reaches_the_end_most_often():
    half_read, third_read, quarter_read, half_closest = ARM_CHOICES[:4]
    # The first measured choice reaching every loop wins, even if a later one would too.
    assert choose_arm_setting({half_read: (6, 6)}) == half_read
    assert choose_arm_setting({half_read: (2, 6), third_read: (6, 6)}) == third_read
    # None reaches every loop: the one reaching the most, the earlier on a tie.
    counts = {half_read: (4, 6), third_read: (1, 6), quarter_read: (4, 6), half_closest: (3, 6)}
    assert choose_arm_setting(counts) == half_read
    assert choose_arm_setting({**counts, half_closest: (5, 6)}) == half_closest
    # The order is the preference: the measured rule (half) and the paper's summed read first.
    assert ARM_CHOICES[0] == (0.5, "read") and [p for _, p in ARM_CHOICES[:3]] == ["read"] * 3
    assert np.isclose(third_read[0], 1 / 3)
