"""Closed-loop drive (protocol `navigation-closed-loop`, issue 14) -> a 3D scene and camera views.

It reads the arrays `sdmtool.experiments.drive` stores (among others):

    learnt/pose                  (m, 3) float64  the learnt route: x, y (m), yaw (rad) per view
    drive/<start>/time_ns        (n,) int64      simulated grab time of each view, increasing
    drive/<start>/pose           (n, 3) float64  the robot's x, y, yaw at each step
    drive/<start>/predicted_index (n,) int       the index the memory predicted at each step
    drive/<start>/view           (n, H, W) uint8 the camera view the robot saw at each step

Topics (`<start>` topic-safe):
- `/drive/route`           foxglove.PosesInFrame: the learnt route, once, at the first step
- `/drive/<start>/pose`    foxglove.PoseInFrame: the robot in the world frame
- `/drive/<start>/tf`      foxglove.FrameTransform world -> robot_<start>, so a panel can follow it
- `/drive/<start>/view`    foxglove.RawImage in frame robot_<start>
- `/drive/<start>/step`    sdmtool.DriveStep (JSON): step, predicted_index, step_back, x, y, yaw
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from sdmtool.export.inputs import ExportInput
from sdmtool.export.messages import (
    INTEGER,
    NUMBER,
    JsonKind,
    JsonMessage,
    Out,
    frame_transform,
    grey_image,
    pose_in_frame,
    poses_in_frame,
)
from sdmtool.export.topics import topic_names

PREFIX = "drive/"
STEP = JsonKind(
    "sdmtool.DriveStep",
    {"step": INTEGER, "predicted_index": INTEGER, "step_back": INTEGER, "x": NUMBER, "y": NUMBER, "yaw": NUMBER},
)


@dataclass(frozen=True)
class DriveRun:
    topic: str
    frame: str
    time_ns: np.ndarray
    pose: np.ndarray
    predicted: np.ndarray
    view: np.ndarray


@dataclass(frozen=True)
class Drive:
    route: np.ndarray
    runs: list[DriveRun]

    def messages(self) -> Iterator[Out]:
        first = min(int(r.time_ns[0]) for r in self.runs)
        yield Out("/drive/route", first, first, poses_in_frame(self.route, first))
        for run in self.runs:
            step_back = np.r_[False, np.diff(run.predicted) < 0]
            for k, (x, y, yaw) in enumerate(run.pose):
                t = int(run.time_ns[k])
                yield Out(f"{run.topic}/pose", t, t, pose_in_frame(x, y, yaw, t))
                yield Out(f"{run.topic}/tf", t, t, frame_transform(run.frame, x, y, yaw, t))
                yield Out(f"{run.topic}/view", t, t, grey_image(run.view[k], t, run.frame))
                value = {"step": k, "predicted_index": int(run.predicted[k]), "step_back": int(step_back[k]),
                         "x": float(x), "y": float(y), "yaw": float(yaw)}
                yield Out(f"{run.topic}/step", t, t, JsonMessage(STEP, value))


def drive_starts(arrays: dict[str, np.ndarray]) -> list[str]:
    """The starts a drive result holds, in the order its arrays were stored."""
    return [key[len(PREFIX):-len("/pose")] for key in arrays if key.startswith(PREFIX) and key.endswith("/pose")]


def drive(inp: ExportInput) -> Drive:
    """Check a drive result's arrays; what its export shows."""
    route = inp.array("learnt/pose", (None, 3))
    starts = drive_starts(inp.arrays)
    if not starts:
        raise inp.fail(f"its arrays hold no drive (no {PREFIX}<start>/pose)")
    runs = []
    for start, topic in zip(starts, topic_names("/drive", starts), strict=True):
        pose = inp.array(f"{PREFIX}{start}/pose", (None, 3))
        n = len(pose)
        time_ns = inp.array(f"{PREFIX}{start}/time_ns", (n,))
        if n == 0 or np.any(np.diff(time_ns) <= 0):
            raise inp.fail(f"array '{PREFIX}{start}/time_ns' must hold increasing step times")
        view = inp.array(f"{PREFIX}{start}/view", (n, None, None))
        if view.dtype != np.uint8:
            raise inp.fail(f"array '{PREFIX}{start}/view' is {view.dtype}, expected uint8 grey views")
        runs.append(DriveRun(topic, f"robot_{topic.rsplit('/', 1)[1]}", time_ns, pose,
                             inp.array(f"{PREFIX}{start}/predicted_index", (n,)), view))
    return Drive(route, runs)
