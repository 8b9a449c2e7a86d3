"""The manipulation baselines (DMP, ProMP, GMR) and the trajectory metrics beside the SDM's loops
(issue 37, docs/trajectories.md): hand-computed metrics, each baseline on the in-test arm, the
recipe key, and a run through the CLI that writes the trajectory table."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from fixtures_datasets import manipulation_dataset, saved, write_recipe_file

from sdmtool.cli import main
from sdmtool.experiments.arm_baselines import (
    BASELINES,
    fit,
    rollout_many,
    rollouts,
    summarise,
    trajectory_metrics,
)
from sdmtool.recipe.load import recipe_from_dict


@pytest.fixture(scope="module")
def learnt() -> np.ndarray:
    """A demonstration as an arm makes one: 120 steps of six joints from rest to rest (a
    minimum-jerk-like timing 3s^2 - 2s^3, a bend on top), 120 deg of joint space end to end."""
    s = np.linspace(0, 1, 120)[:, None]
    timing = 3 * s**2 - 2 * s**3
    return -30 + 60 * timing * np.array([1.0, 0.5, -0.8, 0.3, 1.2, -0.4]) + 10 * np.sin(np.pi * timing)


def test_metrics_of_two_short_curves_by_hand():
    # Two joints. learnt L = (0,0) (3,0) (3,4); trajectory T = (0,0) (3,4).
    # Point distances d(T_i, L_j): T0: 0, 3, 5; T1: 5, 4, 0.
    # DTW rows (d + min of up, left, diagonal): 0 3 8 / 5 4 3 -> 3.
    # Fréchet rows (max(d, min(...))): 0 3 5 / 5 4 3 -> 3.
    learnt_curve = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    m = trajectory_metrics(np.array([[0.0, 0.0], [3.0, 4.0]]), learnt_curve, tolerance=0.5)
    assert m["dtw_deg"] == pytest.approx(3.0) and m["frechet_deg"] == pytest.approx(3.0)
    assert m["final_error_deg"] == 0.0 and m["reaches_end"] and m["steps"] == 2
    # Stopping at (3, 0): d to L: 3, 0, 4 after (0, 0): DTW 0 + 0 + 4 = 4 (path (0,0) (1,1) (1,2));
    # Fréchet max(0, 0, 4) = 4; the end is 4 away: not within 0.5, within 4.
    short = trajectory_metrics(np.array([[0.0, 0.0], [3.0, 0.0]]), learnt_curve, tolerance=0.5)
    assert short["dtw_deg"] == pytest.approx(4.0) and short["frechet_deg"] == pytest.approx(4.0)
    assert short["final_error_deg"] == pytest.approx(4.0) and not short["reaches_end"]
    assert trajectory_metrics(np.array([[0.0, 0.0], [3.0, 0.0]]), learnt_curve, tolerance=4.0)["reaches_end"]
    # One joint, learnt B = 0 2 2 4, trajectory A = 0 1 3. Distances |A_i - B_j|: rows 0 2 2 4 /
    # 1 1 1 3 / 3 1 1 1. DTW rows 0 2 4 8 / 1 1 2 5 / 4 2 2 3 -> 3 (0 + 1 + 1 + 1); Fréchet rows
    # 0 2 2 4 / 1 1 1 3 / 3 1 1 1 -> 1: a sum and a largest value along the coupling part here.
    one = trajectory_metrics(np.array([[0.0], [1.0], [3.0]]), np.array([[0.0], [2.0], [2.0], [4.0]]), tolerance=1.0)
    assert one["dtw_deg"] == pytest.approx(3.0) and one["frechet_deg"] == pytest.approx(1.0)
    assert one["final_error_deg"] == pytest.approx(1.0) and one["reaches_end"]  # 1 deg away: inclusive
    # Both start on the learnt start; the largest steps are 5 (to (3, 4)) and 3 (to (3, 0)).
    assert m["start_offset_deg"] == short["start_offset_deg"] == 0.0
    assert (m["largest_step_deg"], short["largest_step_deg"]) == (5.0, 3.0)
    pooled = summarise([m, short])
    assert pooled == {"starts": 2, "reached": 1, "dtw_deg": 3.5, "frechet_deg": 3.5, "final_error_deg": 2.0,
                      "max_final_error_deg": 4.0, "start_offset_deg": 0.0, "largest_step_deg": 4.0}


@pytest.mark.parametrize("method", BASELINES)
def test_each_baseline_reproduces_the_demonstration_from_its_start(learnt, method):
    path = fit(method, learnt, seed=0).rollout(learnt[0])
    assert path.shape == learnt.shape
    assert np.allclose(path[0], learnt[0], atol=1e-6)  # every rollout starts where it is put
    # Steps of up to 1.7 deg: DMP and ProMP follow the demonstration to about a step and end on
    # its end (DMP's goal, ProMP's mean). GMR has no goal: its flow ends 2.9 deg short here.
    tolerance = 3.5 if method == "gmr" else 1.0
    m = trajectory_metrics(path, learnt, tolerance=tolerance)
    assert m["frechet_deg"] < (3.5 if method == "gmr" else 2.0), m
    assert m["reaches_end"] and m["final_error_deg"] < tolerance, m


def test_dmp_from_a_shifted_start_ends_at_the_goal(learnt):
    shifted = learnt[0] + np.array([8.0, -6.0, 5.0, 0.0, -4.0, 3.0])
    dmp = fit("dmp", learnt).rollout(shifted)
    assert np.allclose(dmp[0], shifted)
    assert np.linalg.norm(dmp[-1] - learnt[-1]) < 0.5  # the goal attractor pulls the offset out
    # ProMP conditioned on the start: it begins there and ends on the demonstration's end.
    promp = fit("promp", learnt).rollout(shifted)
    assert np.allclose(promp[0], shifted, atol=1e-6)
    assert np.linalg.norm(promp[-1] - learnt[-1]) < 1.0


def test_rollouts_are_seeded_and_batched(learnt):
    starts = np.stack([learnt[0], learnt[0] + 2.0])
    a = rollouts("gmr", learnt, starts, seed=0)
    b = rollout_many(fit("gmr", learnt, seed=0), starts)
    assert np.array_equal(a, b)  # the same seed, the same mixture and rollout
    one = fit("dmp", learnt).rollout(starts[1])
    assert np.allclose(rollout_many(fit("dmp", learnt), starts)[1], one)
    with pytest.raises(ValueError, match="unknown baseline"):
        fit("lstm", learnt)


def _arm_recipe(arm: Path, protocol: str) -> str:
    return f"""name = "arm_baselines"
[dataset]
path = "{arm}"
learn = "learn"
test = ["noisy"]
[layout]
preset = "manipulation"
[encoding]
name = "sum-code"
[memory]
copies = 1
radius = 10
spread = 5
seed = 1
[protocol]
name = "manipulation-closed-loop"
starts = ["start-near"]
seed = 1
{protocol}
"""


@pytest.mark.parametrize(("protocol", "expected"), [
    ('arm_baselines = ["dmp", "lstm"]', "protocol.arm_baselines"),
    ('arm_baselines = ["dmp", "dmp"]', "protocol.arm_baselines: expected each"),
    ("end_tolerance_deg = 0", "protocol.end_tolerance_deg"),
])
def test_a_bad_arm_baselines_key_is_a_recipe_error(tmp_path, protocol, expected):
    arm = saved(manipulation_dataset(), tmp_path / "arm")
    recipe = write_recipe_file(tmp_path, _arm_recipe(arm, protocol))
    result = CliRunner().invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results")])
    assert result.exit_code == 2, result.output
    assert expected in result.output and "Traceback" not in result.output


def test_the_key_is_for_the_closed_loop_only_and_keeps_the_hash(tmp_path):
    base = {"dataset": {"path": str(tmp_path), "learn": "learn", "test": ["noisy"]}, "layout": {"preset": "manipulation"},
            "encoding": {"name": "nbc"}, "protocol": {"name": "manipulation-closed-loop"}}
    plain = recipe_from_dict(base, path=tmp_path / "r.toml").cases[0]
    empty = recipe_from_dict({**base, "protocol": {**base["protocol"], "arm_baselines": []}}, path=tmp_path / "r.toml").cases[0]
    with_baselines = recipe_from_dict({**base, "protocol": {**base["protocol"], "arm_baselines": ["dmp"]}},
                                      path=tmp_path / "r.toml").cases[0]
    assert plain.digest() == empty.digest() != with_baselines.digest()
    nav = {**base, "layout": {"preset": "navigation"}, "protocol": {"name": "navigation-replay", "arm_baselines": ["dmp"]}}
    with pytest.raises(Exception, match="only protocol \"manipulation-closed-loop\""):
        recipe_from_dict(nav, path=tmp_path / "r.toml")


def test_a_run_and_its_report_show_the_sdm_beside_the_baselines(tmp_path):
    arm = saved(manipulation_dataset(), tmp_path / "arm")
    recipe = write_recipe_file(tmp_path, _arm_recipe(arm, 'arm_baselines = ["dmp", "promp", "gmr"]'))
    runner = CliRunner()
    result = runner.invoke(main, ["run", str(recipe), "--out", str(tmp_path / "results"), "--quiet"])
    assert result.exit_code == 0, result.output
    report = runner.invoke(main, ["report", str(tmp_path / "results" / "arm_baselines"), "--out", str(tmp_path / "report"),
                                  "--format", "md,csv"])
    assert report.exit_code == 0, report.output
    rows = list(csv.DictReader((tmp_path / "report" / "trajectories.csv").open()))
    methods = {r["method"] for r in rows}
    assert methods == {"SDM (sum-code, 1 copy)", "DMP", "ProMP", "GMR"}
    assert {r["starts"] for r in rows} == {"noisy", "start-near", "all starts"}
    by = {(r["starts"], r["method"]): r for r in rows}
    # The noisy run starts 0.05 deg off the learnt start: the SDM's loop and DMP both finish.
    assert by["noisy", "SDM (sum-code, 1 copy)"]["reaches end"] == "1/1"
    assert by["noisy", "DMP"]["reaches end"] == "1/1"
    assert by["all starts", "DMP"]["reaches end"] == "41/41"  # the noisy run's start, the 40 near starts
    assert float(by["noisy", "ProMP"]["Fréchet (deg)"]) < 3.0
    assert "| arm | starts | method | reaches end |" in (tmp_path / "report" / "trajectories.md").read_text()
    assert (tmp_path / "report" / "trajectories_arm.png").stat().st_size > 10_000
