"""The claim of `reports/step_backs/` (recipes/step_backs.toml, docs/simulation.md, "What makes step
backs"): in the paper testbed, a robot that executes the recalled motion label in steps of a third
of the learnt view spacing grabs about three views per learnt one, steps back several times as
often as Table IV's one-grab loop, and still reaches the goal. Run on the shipped paper-testbed
learning run, the first drive of each case (the same seeds as the recipe's first drive).

Breaks it was seen to catch: the label's step taken as the full view spacing whatever the recipe
says (label_step_m ignored); the corrective turn after a shifted view dropped.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sdmtool.dataset import ingest
from sdmtool.experiments import run_protocol
from sdmtool.recipe.load import load_recipe
from sdmtool.recipe.model import StartSet
from sdmtool.report.drive import loop_text
from sdmtool.sim import navigation as nav

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def paper_learning_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lizard_paper") / "dataset"
    return ingest([str(ROOT / "datasets/recordings/navigation_paper/lizard_learn")], kind="navigation", out=str(out),
                  image_topic=nav.COMPRESSED_TOPIC)


def _first_drive(name: str, dataset) -> dict:
    case = next(c for c in load_recipe(ROOT / "recipes/step_backs.toml").cases if c.name == name)
    one = case.protocol.model_copy(update={"start_sets": [StartSet(name="route", drives=1)]})
    metrics, _ = run_protocol(case.model_copy(update={"protocol": one}), dataset)
    return metrics["runs"][0]


def test_three_grabs_per_learnt_view_step_back_far_more_often_and_still_reach_the_goal(paper_learning_run):
    one_grab = _first_drive("pose-change-0.3deg", paper_learning_run)
    three_grabs = _first_drive("label-3", paper_learning_run)
    views = three_grabs["route_steps"] + 1
    assert one_grab["reached_goal"] and three_grabs["reached_goal"]
    assert one_grab["frames"] <= 1.1 * views
    assert three_grabs["frames"] >= 2.5 * views
    assert three_grabs["errors"] >= max(6, 3 * one_grab["errors"]), (one_grab["errors"], three_grabs["errors"])


def test_the_loop_is_described_by_its_motion_step_and_noise():
    protocol = {"motion": "label", "label_step_m": 0.0153, "label_turn_deg": 1.76, "step_noise": 0.02, "turn_noise_deg": 0.3}
    assert loop_text(protocol) == "label, 1.53 cm or 1.76 deg a step; noise 2 % of a move, 0.30 deg of heading"
    assert loop_text({**protocol, "motion": "pose-change", "turn_noise_deg": 4.0}) == (
        "pose change; noise 2 % of a move, 4 deg of heading")
