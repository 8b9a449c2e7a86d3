"""Issue 36's last condition: a route of several thousand frames. The simulator's serpentine hall
for 3,000 views, learnt once and retraced under other light at 1.3 times the speed (2,307 test
frames), through `recipe new` then `run` with no edits: no warning, the default read is the
closest location's and localises at least as well as SAD nearest neighbour on the raw frames,
and the memory's sequence read keeps up with SeqSLAM's. Its own file so that pytest-xdist runs
it (about 100 s on one core, most of it rendering) beside the shorter conditions."""

from __future__ import annotations

from test_recipe_new_conditions import recipe_new_then_run

from sdmtool.sim.camera import Camera
from sdmtool.sim.route_pairs import make_pair, write_pair

FRAMES = 3000


def test_a_route_of_several_thousand_frames_localises_with_no_misleading_warning(tmp_path):
    # 40 x 30: at 16 x 12 under other light every mode's code loses what the frames hold.
    recordings = write_pair(make_pair(7, "other", frames=FRAMES), tmp_path / "rec", Camera(width=40, height=30))[:2]
    text, _, records = recipe_new_then_run(tmp_path, "long", recordings)
    assert "patch_normalise = 8" in text and "By ground truth" in text  # another light, chosen by the truth
    for record in records:
        name, metrics = record["case"]["name"], record["metrics"]
        assert metrics["items_learnt"] == FRAMES
        recall = {method: m["recall@1"] for method, m in metrics["localisation"]["methods"].items()}
        assert metrics["localisation"]["methods"]["sdm"]["n_with_truth"] > 2000
        assert record["case"]["protocol"]["predict"] == "closest"
        assert recall["sdm"] >= recall["sad"] - 0.03, (name, recall)
        assert recall["sequence-10"] >= 0.9 * recall["seqslam-10"], (name, recall)
        assert record["case"]["protocol"]["velocities"] == [0.8, 1.5]  # the measured 1.3x, covered
