"""Navigation replay -> messages: every test frame on its own run's timeline (the frame's log time;
its header stamp as publish time and in the images' timestamps).

Per test run `<run>` (topic-safe label):
- `/replay/<run>/test_view`      foxglove.RawImage: the test frame as the memory was cued with it
- `/replay/<run>/recalled_view`  foxglove.RawImage: the view the closest hard location holds
  (the learnt view of the item it holds, from the dataset; a blend of items as stored)
- `/replay/<run>/frame`          sdmtool.ReplayFrame (JSON): frame, predicted_index, closest_item,
  step_back, dist_closest, dist_second, dist_mean, radius, activated, fallback

Arrays read (written by `run_navigation`): predicted_index/, activated/, fallback/,
frame_distances/ (closest, second, mean per frame), closest_item/ and, for blends, closest_view/.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from sdmtool.experiments.metrics import prediction_errors
from sdmtool.export.inputs import ExportInput
from sdmtool.export.messages import INTEGER, NUMBER, JsonKind, JsonMessage, Out, grey_image
from sdmtool.export.topics import topic_names

FRAME = JsonKind(
    "sdmtool.ReplayFrame",
    {
        "frame": INTEGER, "predicted_index": INTEGER, "closest_item": INTEGER, "step_back": INTEGER,
        "dist_closest": NUMBER, "dist_second": NUMBER, "dist_mean": NUMBER, "radius": NUMBER,
        "activated": INTEGER, "fallback": INTEGER,
    },
)


@dataclass(frozen=True)
class ReplayRun:
    topic: str
    radius: float
    views: np.ndarray  # (n, H, W) test views
    recalled: np.ndarray  # (n, H, W) what the closest location holds
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    predicted: np.ndarray
    closest_item: np.ndarray
    distances: np.ndarray  # (n, 3)
    activated: np.ndarray
    fallback: np.ndarray


@dataclass(frozen=True)
class Replay:
    runs: list[ReplayRun]

    def messages(self) -> Iterator[Out]:
        for run in self.runs:
            step_back = np.r_[False, np.diff(run.predicted) < 0]
            for k in range(len(run.predicted)):
                t, stamp = int(run.log_time_ns[k]), int(run.stamp_ns[k])
                yield Out(f"{run.topic}/test_view", t, stamp, grey_image(run.views[k], stamp, "camera"))
                yield Out(f"{run.topic}/recalled_view", t, stamp, grey_image(run.recalled[k], stamp, "memory"))
                closest, second, mean = (float(d) for d in run.distances[k])
                value = {
                    "frame": k, "predicted_index": int(run.predicted[k]), "closest_item": int(run.closest_item[k]),
                    "step_back": int(step_back[k]), "dist_closest": closest, "dist_second": second,
                    "dist_mean": mean, "radius": run.radius, "activated": int(run.activated[k]),
                    "fallback": int(run.fallback[k]),
                }
                yield Out(f"{run.topic}/frame", t, stamp, JsonMessage(FRAME, value))


def replay(inp: ExportInput) -> Replay:
    """Check a navigation-replay result against its arrays and dataset; what its export shows."""
    runs = inp.metric("runs")
    learnt = inp.sequence(inp.metric("learn_run")).fields["image"]
    topics = topic_names("/replay", [inp.metric("run", r) for r in runs])
    out = []
    for entry, topic in zip(runs, topics, strict=True):
        label = inp.metric("run", entry)
        fields = inp.sequence(label).fields
        n = len(fields["image"])
        inp.agree(f"metrics.runs[{label}].frames", inp.metric("frames", entry), n)
        predicted = inp.array(f"predicted_index/{label}", (n,))
        activated = inp.array(f"activated/{label}", (n,))
        fallback = inp.array(f"fallback/{label}", (n,))
        closest_item = inp.array(f"closest_item/{label}", (n,))
        inp.agree(f"metrics.runs[{label}].errors", inp.metric("errors", entry), prediction_errors(predicted))
        inp.agree(f"metrics.runs[{label}].frames_read_from_nearest", inp.metric("frames_read_from_nearest", entry), int(fallback.sum()))
        if np.any(closest_item >= len(learnt)):
            raise inp.fail(f"array 'closest_item/{label}' names items beyond the {len(learnt)} learnt")
        out.append(
            ReplayRun(
                topic=topic,
                radius=float(inp.metric("radius", entry)),
                views=fields["image"],
                recalled=_recalled_views(inp, label, learnt, closest_item),
                log_time_ns=fields["log_time_ns"],
                stamp_ns=fields["stamp_ns"],
                predicted=predicted,
                closest_item=closest_item,
                distances=inp.array(f"frame_distances/{label}", (n, 3)),
                activated=activated,
                fallback=fallback,
            )
        )
    return Replay(out)


def _recalled_views(inp: ExportInput, label: str, learnt: np.ndarray, closest_item: np.ndarray) -> np.ndarray:
    """Per frame the learnt view the closest location holds, or the stored view of a blend."""
    blends = closest_item < 0
    views = learnt[np.where(blends, 0, closest_item)]
    if blends.any():
        views[blends] = inp.array(f"closest_view/{label}", (int(blends.sum()), *learnt.shape[1:]))
    return views
