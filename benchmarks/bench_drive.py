"""One step of the closed-loop drive, stage by stage: render + sensor + JPEG and preprocessing +
encode + read, for the three modes with 1 and 5 copies.

The memory is learnt from the shipped learning run (ingested into a temporary folder, as `make
reproduce` does); the steps are views at 20 poses along the learnt route, each timed stage by
stage, median over the poses. The render is the baseline: each stage's share of the step is given
against it, so the ratios hold on a busy machine too. Figures go under results["drive"].
"""

from __future__ import annotations

import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from sdmtool.dataset import ingest
from sdmtool.dataset.preprocess import Preprocessing
from sdmtool.experiments.drive import (
    MemoryReader,
    RobotCamera,
    horizontal_shift,
    preprocess_view,
    route_from_sequence,
)
from sdmtool.experiments.setup import CaseMemory, run_records
from sdmtool.recipe.case_layout import build_codec
from sdmtool.recipe.model import Case
from sdmtool.sim import navigation as nav
from sdmtool.sim.camera import Camera, render

LEARN = Path(__file__).resolve().parents[1] / "datasets" / "recordings" / "navigation" / "lizard_learn"
POSES = 20
MODES = ("nbc", "sum-code", "arithmetic")
COPIES = (1, 5)


def _case(encoding: str, copies: int) -> Case:
    return Case.model_validate({
        "recipe": "bench", "name": f"{encoding}-{copies}", "dataset": {"path": "unused"},
        "layout": {"preset": "navigation"}, "encoding": {"name": encoding},
        "memory": {"copies": copies, "radius": "dynamic", "seed": 1}, "protocol": {"name": "navigation-closed-loop"},
    })


def _ms(call, *args):
    """(milliseconds, result) of call(*args)."""
    start = time.perf_counter()
    out = call(*args)
    return (time.perf_counter() - start) * 1000, out


def cpu_model() -> str:
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return "unknown"
    return next((line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("Model name")), "unknown")


def run(results: dict) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        dataset = ingest([LEARN], kind="navigation", image_topic=nav.COMPRESSED_TOPIC, out=Path(tmp) / "ds")
    sequence = dataset.sequences[0]
    route = route_from_sequence(sequence)
    eyes = RobotCamera(nav.arena_for(0), Camera(), nav.RunSpec("drive"), Preprocessing())
    poses = route.poses[np.linspace(0, len(route.poses) - 1, POSES).round().astype(int)]
    rng = np.random.default_rng(0)
    render(eyes.arena, eyes.camera, *poses[0])  # warm caches (the camera's rays)

    # The memory-independent stages, once per pose.
    stages: dict[str, list[float]] = {"render": [], "sensor": [], "jpeg_preprocess": []}
    views = []
    for pose in poses:
        t, radiance = _ms(render, eyes.arena, eyes.camera, *map(float, pose))
        stages["render"].append(t)
        t, image = _ms(eyes.image, None, rng, radiance)
        stages["sensor"].append(t)
        t, view = _ms(preprocess_view, image, eyes.preprocessing)
        stages["jpeg_preprocess"].append(t)
        views.append(view)
    base = {k: statistics.median(v) for k, v in stages.items()}
    print(f"CPU: {cpu_model()}; {POSES} views along the learnt route, median ms per step")
    print(f"  render {base['render']:.2f}  sensor {base['sensor']:.2f}  jpeg+preprocess {base['jpeg_preprocess']:.2f}")
    print(f"  {'mode':<11}{'copies':>7}{'encode':>9}{'read':>9}{'shift':>9}{'step':>9}{'step/render':>13}")
    figures: dict = {"cpu": cpu_model(), "poses": POSES, "ms": base, "modes": {}}
    for encoding in MODES:
        for copies in COPIES:
            case = _case(encoding, copies)
            codec = build_codec(case)
            learnt = CaseMemory(case, codec, codec.encode(run_records(sequence, 0, "navigation")))
            reader = MemoryReader(learnt, codec, "read", 5)
            reader.calibrate(np.stack(views[:5]))
            reader.read(views[0])  # compile the kernels before timing
            times: dict[str, list[float]] = {"encode": [], "read": [], "shift": []}
            for view in views:
                t, _ = _ms(reader.cues, view[None])
                times["encode"].append(t)
                t, recalled = _ms(reader.read, view)  # encodes again, then reads and decodes
                times["read"].append(t - times["encode"][-1])
                t, _ = _ms(horizontal_shift, recalled.seen, recalled.image, 20)
                times["shift"].append(t)
            ms = {k: statistics.median(v) for k, v in times.items()}
            step = sum(base.values()) + sum(ms.values())
            print(f"  {encoding:<11}{copies:>7}{ms['encode']:>9.2f}{ms['read']:>9.2f}{ms['shift']:>9.2f}{step:>9.2f}"
                  f"{step / base['render']:>13.2f}")
            figures["modes"][f"{encoding}/{copies}"] = {**ms, "step": step, "step_vs_render": step / base["render"]}
    results["drive"] = figures
