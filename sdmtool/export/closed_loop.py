"""Manipulation closed loop -> messages, joint angles named by the dataset's joint names.

Timeline: the learnt trajectory at its own recorded times; step k of a closed loop at the learnt
time of item k + 1 (what a perfect loop recalls at step k, so the two overlay in a Plot), steps
past the trajectory's end at its mean period.

- `/closed_loop/learnt`              sdmtool.LearntJoints (JSON): index, joints_deg.<name>
- `/closed_loop/<run>/recalled`      sdmtool.ClosedLoopStep (JSON): step, predicted_index,
  step_back, joints_deg.<name> (the recalled joints the loop fed back)
- `/closed_loop/start/<start>`       sdmtool.StartStep (JSON): step, predicted_index, step_back;
  one channel per convergence start (`<label>#<k>` written `<label>_<k>`)

Arrays read (written by `run_manipulation`): learnt_joints, predicted_index/, recalled_joints/,
start_predicted_index/.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from sdmtool.experiments.metrics import prediction_errors
from sdmtool.export.inputs import ExportInput
from sdmtool.export.messages import INTEGER, NUMBER, JsonKind, JsonMessage, Out, object_of
from sdmtool.export.topics import topic_names

START = JsonKind("sdmtool.StartStep", {"step": INTEGER, "predicted_index": INTEGER, "step_back": INTEGER})


@dataclass(frozen=True)
class Loop:
    topic: str
    predicted: np.ndarray  # (steps,)
    joints: np.ndarray | None  # (steps, N) recalled joints; None for a start (not kept)


@dataclass(frozen=True)
class ClosedLoop:
    names: list[str]
    learnt_joints: np.ndarray  # (n, N)
    log_time_ns: np.ndarray  # (n,) of the learnt items
    stamp_ns: np.ndarray
    loops: list[Loop]

    def times(self, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(log, stamp) times of learnt item k, extended past the end at the mean period."""
        out = []
        for t in (self.log_time_ns, self.stamp_ns):
            period = max((int(t[-1]) - int(t[0])) // max(len(t) - 1, 1), 1)
            beyond = np.maximum(k - (len(t) - 1), 0)
            out.append(t[np.minimum(k, len(t) - 1)] + beyond * period)
        return out[0], out[1]

    def messages(self) -> Iterator[Out]:
        joints_kind = object_of(self.names, NUMBER)
        learnt = JsonKind("sdmtool.LearntJoints", {"index": INTEGER, "joints_deg": joints_kind})
        step = JsonKind("sdmtool.ClosedLoopStep", {"step": INTEGER, "predicted_index": INTEGER, "step_back": INTEGER, "joints_deg": joints_kind})
        for i, row in enumerate(self.learnt_joints):
            value = {"index": i, "joints_deg": self._named(row)}
            yield Out("/closed_loop/learnt", int(self.log_time_ns[i]), int(self.stamp_ns[i]), JsonMessage(learnt, value))
        for loop in self.loops:
            log, stamp = self.times(np.arange(1, len(loop.predicted) + 1))
            step_back = np.r_[False, np.diff(loop.predicted) < 0]
            for k, index in enumerate(loop.predicted):
                value = {"step": k, "predicted_index": int(index), "step_back": int(step_back[k])}
                if loop.joints is None:
                    yield Out(loop.topic, int(log[k]), int(stamp[k]), JsonMessage(START, value))
                else:
                    value["joints_deg"] = self._named(loop.joints[k])
                    yield Out(loop.topic, int(log[k]), int(stamp[k]), JsonMessage(step, value))

    def _named(self, row: np.ndarray) -> dict[str, float]:
        return {name: float(v) for name, v in zip(self.names, row, strict=True)}


def closed_loop(inp: ExportInput) -> ClosedLoop:
    """Check a manipulation closed-loop result against its arrays and dataset; what its export shows."""
    learn = inp.sequence(inp.metric("learn_run")).fields
    n = len(learn["log_time_ns"])
    learnt_joints = inp.array("learnt_joints", (n, None))
    loops = []
    runs = inp.metric("runs")
    for entry, topic in zip(runs, topic_names("/closed_loop", [inp.metric("run", r) for r in runs]), strict=True):
        label = inp.metric("run", entry)
        predicted = _checked_loop(inp, f"metrics.runs[{label}]", entry, f"predicted_index/{label}", n)
        joints = inp.array(f"recalled_joints/{label}", (len(predicted), learnt_joints.shape[1]))
        loops.append(Loop(f"{topic}/recalled", predicted, joints))
    starts = inp.metric("convergence")
    for entry, topic in zip(starts, topic_names("/closed_loop/start", [inp.metric("start", s) for s in starts]), strict=True):
        name = inp.metric("start", entry)
        loops.append(Loop(topic, _checked_loop(inp, f"metrics.convergence[{name}]", entry, f"start_predicted_index/{name}", n), None))
    return ClosedLoop(joint_names(inp, learnt_joints.shape[1]), learnt_joints, learn["log_time_ns"], learn["stamp_ns"], loops)


def _checked_loop(inp: ExportInput, where: str, entry: dict, key: str, n_learnt: int) -> np.ndarray:
    """A loop's predicted indices, checked against the loop's metrics."""
    predicted = inp.array(key, (None,))
    if predicted.size == 0:
        raise inp.fail(f"array {key!r} is empty; a closed loop makes at least one step")
    inp.agree(f"{where}.steps", inp.metric("steps", entry), len(predicted))
    inp.agree(f"{where}.errors", inp.metric("errors", entry), prediction_errors(predicted))
    inp.agree(f"{where}.joined_at", inp.metric("joined_at", entry), int(predicted[0]))
    inp.agree(f"{where}.finished", inp.metric("finished", entry), bool(predicted[-1] >= n_learnt - 1))
    return predicted


def joint_names(inp: ExportInput, count: int) -> list[str]:
    """The dataset's joint names (its manifest, or its learning run's entry there), else j1..jN."""
    manifest = inp.dataset.manifest
    learn = inp.metric("learn_run")
    per_run = [s.get("joint_names") for s in manifest.get("sequences", []) if s.get("label") == learn]
    names = manifest.get("joint_names") or (per_run[0] if per_run else None)
    if isinstance(names, list) and len(names) == count and len(set(names)) == count and all(isinstance(x, str) and x for x in names):
        return names
    return [f"j{k}" for k in range(1, count + 1)]
