"""The dynamic radius calibrated between views (`memory.calibration`, sdmtool/experiments/setup.py,
`RunningNoise`; docs/memory.md, "The radius between views").

The paper's rule ("start") measures the noise on a run's first frames; where those sit on learnt
views it is the sensor's noise alone and frames between views fall back to the nearest location.
"causal" measures it on every frame read so far. Checked: a hand-made route (calibration views on
the learnt views, then reads between them), the key's validation, and the paper testbed's first
two autonomous drives.

Breaks each test was seen to catch: the causal noise taken as the mean of the reads instead of
their 90th percentile (the between-view reads fall back again); the read's closest distance never
added to the running distribution (the radius stays at the start views'); the Case check for a
causal radius dropped (a replay with "causal" is accepted); the digest no longer dropping
calibration = "start" (every existing case changes its hash).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sdmtool.dataset import Sequence, ingest
from sdmtool.errors import RecipeError
from sdmtool.experiments import run_protocol
from sdmtool.experiments.drive import MemoryReader
from sdmtool.experiments.setup import CaseMemory, noise_level, run_records
from sdmtool.recipe import model as model_module
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.load import load_recipe, recipe_from_dict
from sdmtool.recipe.model import Case, MemorySpec, StartSet
from sdmtool.sim import navigation as nav

ROOT = Path(__file__).resolve().parents[1]
VIEWS, SIZE = 24, (8, 16)  # learnt views; image rows x columns


def _case(calibration: str, protocol: str = "navigation-autonomous", **memory) -> Case:
    return Case.model_validate({
        "recipe": "calibration-test", "name": "case",
        "dataset": {"path": "unused", "learn": 0},
        "layout": {"preset": "navigation", "image_size": [SIZE[1], SIZE[0]]},
        "encoding": {"name": "sum-code"},
        "memory": {"copies": 1, "spread": 0, "radius": "dynamic", "seed": 1, "calibration": calibration, **memory},
        "protocol": {"name": protocol, "predict": "closest"},
    })


def _route() -> tuple[np.ndarray, np.ndarray]:
    """Learnt views far apart from each other, and frames halfway between neighbouring views."""
    rng = np.random.default_rng(3)
    learnt = rng.integers(0, 256, (VIEWS, *SIZE)).astype(np.uint8)
    between = ((learnt[:-1].astype(int) + learnt[1:]) // 2).astype(np.uint8)
    return learnt, between


def _reader(calibration: str) -> MemoryReader:
    learnt, _ = _route()
    t = np.arange(VIEWS, dtype=np.int64)
    sequence = Sequence("route", {"image": learnt, "log_time_ns": t, "stamp_ns": t,
                                  "motion": np.full(VIEWS, ord("F"), np.uint8)})
    case = _case(calibration)
    codec = build_codec(case)
    memory = CaseMemory(case, codec, codec.encode(run_records(sequence, 0, "navigation")))
    return MemoryReader(memory, codec, "closest", case.memory.calibration_frames)


def test_reads_between_views_raise_the_causal_noise_and_leave_the_papers_rule_alone():
    learnt, between = _route()
    calibration = np.stack([learnt[0]] * 5)  # standing on the first learnt view: distance 0
    start, causal = _reader("start"), _reader("causal")
    start_radius, start_noise = start.calibrate(calibration)
    causal_radius, causal_noise = causal.calibrate(calibration)
    # Calibrated on views that coincide with a learnt one, both rules see no noise at first.
    assert start_noise == causal_noise == 0.0 and start_radius == causal_radius == 0.0
    assert start_noise == noise_level(start.memory, start.cues(calibration))

    start_reads = [start.read(v) for v in between]
    causal_reads = [causal.read(v) for v in between]
    # The paper's rule keeps its radius whatever the run reads: every frame between views falls back.
    assert start.memory.radius == 0.0 and all(r.from_nearest for r in start_reads)
    # The causal rule learns the distance of frames between views as it reads them: the first
    # falls back (its radius came from the standing views), the later half never does.
    gaps = np.array([r.distances[0] for r in causal_reads])
    assert causal_reads[0].from_nearest and not any(r.from_nearest for r in causal_reads[len(between) // 2:])
    assert causal.learnt.running.noise >= np.quantile(gaps, 0.5) > 0
    assert causal.memory.radius == pytest.approx(1.2 * causal.learnt.running.noise)
    assert causal.moved_radius()[0] > 0 and start.moved_radius() is None
    # Neither changes which location is the closest: the same answers with "closest".
    assert [r.index for r in start_reads] == [r.index for r in causal_reads]


def test_the_calibration_key_is_checked_and_start_keeps_every_existing_hash(monkeypatch):
    base = {"name": "r", "dataset": {"path": "unused", "learn": 0}, "layout": {"preset": "navigation"},
            "encoding": {"name": "nbc"}, "memory": {"radius": "dynamic"},
            "protocol": {"name": "navigation-autonomous"}}

    def problems(memory: dict, protocol: str = "navigation-autonomous") -> str:
        raw = {**base, "memory": {**base["memory"], **memory}, "protocol": {"name": protocol}}
        with pytest.raises(RecipeError) as caught:
            recipe_from_dict(raw, path=Path("r.toml"))
        return str(caught.value)

    assert "memory.calibration" in problems({"calibration": "spread-out"})
    assert "'start'" in problems({"calibration": "spread-out"})
    assert "memory.calibration" in problems({"calibration": "causal"}, "navigation-replay")
    assert "memory.calibration" in problems({"calibration": "causal", "radius": 1000})
    assert "memory.calibration" in problems({"calibration": "causal", "learn_radius": "read"})
    # The default is the paper's rule, and it leaves a case's hash as it was before the key: the
    # digest hashes no calibration key for "start" (so no existing result is run again).
    assert MemorySpec().calibration == "start"
    hashed: list[dict] = []
    dumps = model_module.json.dumps
    monkeypatch.setattr(model_module.json, "dumps", lambda doc, **kw: hashed.append(doc) or dumps(doc, **kw))
    assert _case("start").digest() != _case("causal").digest()
    assert "calibration" not in hashed[0]["memory"] and hashed[1]["memory"]["calibration"] == "causal"


@pytest.fixture(scope="module")
def paper_learning_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lizard_paper") / "dataset"
    return ingest([str(ROOT / "datasets/recordings/navigation_paper/lizard_learn")], kind="navigation", out=str(out),
                  image_topic=nav.COMPRESSED_TOPIC)


def _two_drives(calibration: str, dataset) -> dict:
    case = next(c for c in load_recipe(ROOT / "recipes/table4_calibrated.toml").cases
                if c.name == "navigation-1copy_encoding=sum-code_predict=closest")
    memory = case.memory.model_copy(update={"calibration": calibration})
    protocol = case.protocol.model_copy(update={"start_sets": [StartSet(name="route", drives=2)]})
    metrics, _ = run_protocol(case.model_copy(update={"memory": memory, "protocol": protocol}), dataset)
    return metrics


def test_the_paper_testbeds_autonomous_grabs_read_within_the_causal_radius(paper_learning_run):
    start = _two_drives("start", paper_learning_run)
    causal = _two_drives("causal", paper_learning_run)
    grabs = [sum(r["frames"] for r in m["runs"]) for m in (start, causal)]
    # The paper's rule: nearly every grab falls back (Table IV's 89 to 95 %).
    assert start["frames_read_from_nearest"] >= 0.8 * grabs[0]
    # Causal: fallbacks while the first drive learns how far its grabs lie from the learnt views,
    # under 5 % on the second, which reads with the first one's experience.
    assert causal["frames_read_from_nearest"] <= 0.25 * grabs[1], causal["frames_read_from_nearest"]
    second = causal["runs"][1]
    assert second["frames_read_from_nearest"] < 0.05 * second["frames"]
    assert second["mean_activated"] <= 0.5 * causal["hard_locations"]
    # With the closest location's read-out the radius never changes the answer, only the fallbacks.
    assert start["errors_per_run"] == causal["errors_per_run"]
    assert start["dist_closest"] == causal["dist_closest"]
