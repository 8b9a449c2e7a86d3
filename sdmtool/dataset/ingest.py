"""Recordings -> Dataset: pick topics, decode, sort, pair by nearest stamp, preprocess, resample.

Each input recording becomes one sequence; so does a folder of frames (sdmtool/dataset/folders.py),
and a benchmark folder becomes two (reference, then query, with the `truth` field: truth.py). Everything is read and checked before anything is
written, so a bad input leaves nothing on disk. Notes ("matched N of M ...") and warnings (counts
of sorted or dropped messages) go to `notify` as they happen and into the manifest.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable
from collections.abc import Sequence as Seq
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from sdmtool import __version__
from sdmtool.atomic import clear_stale
from sdmtool.dataset.folders import read_frame_folder
from sdmtool.dataset.frame_report import frames_report
from sdmtool.dataset.model import KINDS, MAX_JOINTS, Dataset, Sequence
from sdmtool.dataset.preprocess import (
    Preprocessing,
    opencv_single_threaded,
    preprocess_frame,
    preprocess_frames,
)
from sdmtool.dataset.store import check_output_free, save_dataset
from sdmtool.dataset.truth import Truth, read_truth
from sdmtool.errors import RecordingError, UsageError
from sdmtool.sources import convert
from sdmtool.sources.frames import Benchmark, describe_folder, find_benchmark, frame_files
from sdmtool.sources.read import Recording, source_sha256

# Which message types can fill which role.
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "image": (convert.IMAGE, convert.COMPRESSED),
    "joints": (convert.JOINT_STATE,),
    "pose": (convert.POSE_STAMPED, convert.ODOMETRY),
    "motion": (convert.TWIST, convert.TWIST_STAMPED, convert.ODOMETRY),
}
# Roles per kind: True = required, False = optional (used when present).
KIND_ROLES: dict[str, dict[str, bool]] = {
    "navigation": {"image": True, "motion": False, "pose": False},
    "manipulation": {"joints": True, "pose": False},  # without a pose the dataset holds joints only
}
ROLE_OPTION = {"image": "--image-topic", "joints": "--joint-topic", "pose": "--pose-topic", "motion": "--motion-topic"}
NONE_TOPIC = "none"  # `--pose-topic none` / `--motion-topic none`: do not use that optional role
DEFAULT_TOLERANCE_S = 0.1
MAX_RATE_HZ = 1000.0  # far above any camera or joint encoder; keeps the resampling grid small
MAX_TOLERANCE_S = 1e6  # about 11 days; keeps the tolerance a small int64 of nanoseconds
# Worker threads: one hashes the sources while the others preprocess frames (jpeg decoding can
# use several); two even on a 2-CPU machine, where the hash alone keeps one busy.
WORKERS = max(2, min(4, os.cpu_count() or 2))


@dataclass
class Stream:
    """One topic's decoded values with both clocks; `stamp_ns` is the log time where there is no header."""

    topic: str
    msgtype: str
    log_ns: np.ndarray
    stamp_ns: np.ndarray
    has_header: bool
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.log_ns)


@dataclass
class Pairing:
    """For each primary frame: the index of the nearest secondary message, |dt| in ns and whether it is within tolerance."""

    index: np.ndarray
    dt_ns: np.ndarray
    matched: np.ndarray


@dataclass
class _Notes:
    notify: Callable[[str], None]
    lines: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def note(self, text: str) -> None:
        self.lines.append(text)
        self.notify(text)

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        self.notify(f"warning: {text}")


# ---- topic choice ----


def pick_topic(rec: Recording, role: str, given: str | None, required: bool) -> str | None:
    """The topic for a role: the one given, else the only candidate of a fitting type; None if optional and absent."""
    types = rec.topic_types()
    wanted = ROLE_TYPES[role]
    if given is not None:
        if given.lower() == NONE_TOPIC and not required:
            return None
        topic = rec.find_topic(given)
        if types[topic] not in wanted:
            raise RecordingError(
                f"{rec.path}, topic {topic}: unsupported message type {types[topic]} for {role}; expected one of {', '.join(wanted)}"
            )
        return topic
    candidates = sorted(t for t, m in types.items() if m in wanted)
    if len(candidates) == 1:
        return candidates[0]
    if not candidates and not required:
        return None
    if not candidates:
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(types.items())) or "none"
        raise RecordingError(
            f"{rec.path}: no {role} topic (expected a topic of type {' or '.join(wanted)}); topics there: {listing}"
        )
    skip = f", or {ROLE_OPTION[role]} none to skip it" if not required else ""
    raise RecordingError(
        f"{rec.path}: {len(candidates)} candidate {role} topics ({', '.join(f'{t} ({types[t]})' for t in candidates)}); "
        f"choose one with {ROLE_OPTION[role]}{skip}"
    )


# ---- decoding, one collector per role ----


class _Collector:
    """Collects one role's values from its topic's messages; `convert` gives one row per message."""

    def __init__(self, rec: Recording, topic: str, msgtype: str, convert_one: Callable[[object], np.ndarray]):
        self.rec, self.topic, self.msgtype, self.convert_one = rec, topic, msgtype, convert_one
        self.log: list[int] = []
        self.stamp: list[int] = []
        self.rows: list[np.ndarray] = []
        self.has_header = True

    def error(self, index: int, err: ValueError | str) -> RecordingError:
        """The error for message `index` of this topic."""
        return RecordingError(f"{self.rec.path}, topic {self.topic}, message {index}: {err}")

    def add(self, message) -> None:
        try:
            row = self.convert_one(message.msg)
        except ValueError as err:
            raise self.error(message.index, err) from None
        self.log.append(message.log_time_ns)
        if message.stamp_ns is None:
            self.has_header = False
        self.stamp.append(message.stamp_ns if message.stamp_ns is not None else message.log_time_ns)
        self.rows.append(row)

    def stream(self) -> Stream:
        log = np.asarray(self.log, np.int64)
        stamp = np.asarray(self.stamp, np.int64) if self.has_header else log.copy()
        values = np.stack(self.rows) if self.rows else np.zeros((0,))
        return Stream(self.topic, self.msgtype, log, stamp, self.has_header, values)


def _image_converter(rec: Recording, topic: str, msgtype: str, params: Preprocessing, first: list[tuple[int, int]] | None = None):
    """One frame -> preprocessed row; `first` (when given) receives the topic's frame size (h, w)."""
    to_grey = convert.GREY_IMAGE[msgtype]
    first = [] if first is None else first

    def one(msg) -> np.ndarray:
        grey = to_grey(msg)
        _check_size(first, grey.shape)
        return preprocess_frame(grey, params)

    return one


def _check_size(first: list[tuple[int, int]], shape: tuple[int, ...]) -> None:
    """Every frame of a topic must have the size of its first one."""
    if not first:
        first.append(shape[:2])
    elif shape[:2] != first[0]:
        (h0, w0), (h, w) = first[0], shape[:2]
        raise ValueError(f"image size changed from {w0}x{h0} to {w}x{h}; expected one size per topic")


def _preprocess_batch(pixels: np.ndarray, encoding: str, params: Preprocessing) -> np.ndarray:
    """(n, h, w, c) unpacked frames of one encoding -> (n, height, width) preprocessed, in a few
    GIL-free calls; the result never shares memory with `pixels`, whose buffer is reused."""
    out = preprocess_frames(convert.pixels_grey(pixels, encoding), params)
    return out.copy() if np.may_share_memory(out, pixels) else out


def _decode_batch(payloads: list[tuple[np.ndarray, str]], params: Preprocessing) -> list[tuple[np.ndarray | None, tuple, str]]:
    """Compressed frames -> (preprocessed frame, decoded shape, error) each; an undecodable frame
    comes back as its error message, for the decoding thread to report with the message's index."""
    out = []
    for buffer, fmt in payloads:
        try:
            grey = convert.decode_grey(buffer, fmt)
        except ValueError as err:
            out.append((None, (), str(err)))
            continue
        out.append((preprocess_frame(grey, params), grey.shape, ""))
    return out


class _BatchedCollector(_Collector):
    """Image frames checked here in message order and turned into rows by worker threads, a batch at
    a time: OpenCV drops the GIL, so the work overlaps the decoding of the next messages. Batches
    are queued in row order and collected oldest first; at most IN_FLIGHT wait, which bounds memory.
    Subclasses fill a batch in `_unpack` and say how it is worked and stored."""

    IN_FLIGHT = 2

    def __init__(self, rec: Recording, topic: str, msgtype: str, params: Preprocessing, workers: Executor):
        super().__init__(rec, topic, msgtype, self._unpack)
        self.params, self.workers = params, workers
        self.first: list[tuple[int, int]] = []  # the topic's frame size, once known
        self.filled = 0  # frames in the batch being filled
        self.queued: deque[tuple[int, object, Future]] = deque()  # (first row, kept, task) in row order

    def _unpack(self, msg) -> None:
        raise NotImplementedError

    def _batch_full(self) -> bool:
        raise NotImplementedError

    def _take_batch(self) -> tuple[Callable, tuple, object]:
        """The batch being filled as (function, arguments, what to keep until it is collected)."""
        raise NotImplementedError

    def _store(self, start: int, kept: object, result) -> None:
        raise NotImplementedError

    def add(self, message) -> None:
        super().add(message)
        if self._batch_full():
            self._submit()
        # collected here, outside `_Collector.add`'s error wording: a batch's error names its own message
        while len(self.queued) > self.IN_FLIGHT:
            self._collect_oldest()

    def _submit(self) -> None:
        # rows of this batch end at the last row appended (when called from `add`) or before the
        # row now being unpacked (from `_unpack`, whose row is appended after it returns)
        start = len(self.rows) - self.filled
        function, args, kept = self._take_batch()
        self.queued.append((start, kept, self.workers.submit(function, *args)))
        self.filled = 0

    def _collect_oldest(self) -> None:
        start, kept, task = self.queued.popleft()
        self._store(start, kept, task.result())

    def flush(self) -> None:
        """Finish every frame read so far; raises the error of the first bad one among them, if any."""
        if self.filled:
            self._submit()
        while self.queued:
            self._collect_oldest()

    def stream(self) -> Stream:
        self.flush()
        return super().stream()

    def cancel(self) -> None:
        """Drop queued work after a failure elsewhere."""
        for _start, _kept, task in self.queued:
            task.cancel()
        self.queued.clear()


class _RawImageCollector(_BatchedCollector):
    """sensor_msgs/Image frames: unpacked and size-checked in message order, so the first bad message
    is the one reported; grey, resize and equalise in the workers with one OpenCV call per batch
    where they can (see sdmtool/dataset/preprocess.py).

    Each frame is copied at once into a batch buffer, so the message it came in can be freed
    straight away: holding messages until the worker got to them made the allocator map fresh
    memory for the next ones (16,700 page faults and 0.07 s of system time for 400 frames of
    320x256, measured), while copying a frame that is still in cache costs less. A batch is at
    most BATCH frames or BATCH_BYTES, and the buffers are reused once their batch is collected,
    so memory stays bounded whatever the frame size."""

    BATCH = 16
    BATCH_BYTES = 4 << 20

    def __init__(self, rec: Recording, topic: str, msgtype: str, params: Preprocessing, workers: Executor):
        super().__init__(rec, topic, msgtype, params, workers)
        self.buffer: np.ndarray | None = None  # the batch being filled, and its encoding
        self.encoding = ""
        self.spare: list[np.ndarray] = []

    def _unpack(self, msg) -> None:
        pixels, encoding = convert.image_array(msg)
        _check_size(self.first, pixels.shape)
        # frame sizes are one per topic (checked above) and an encoding fixes channels and dtype, so
        # only a change of encoding within the topic needs a new batch
        if self.buffer is not None and encoding != self.encoding:
            self._submit()
        if self.buffer is None:
            self.buffer, self.encoding = self._take_buffer(pixels), encoding
        self.buffer[self.filled] = pixels
        self.filled += 1
        return None  # a placeholder row, filled in when its batch is collected

    def _take_buffer(self, pixels: np.ndarray) -> np.ndarray:
        for k, spare in enumerate(self.spare):
            if spare.shape[1:] == pixels.shape and spare.dtype == pixels.dtype:
                return self.spare.pop(k)
        frames = max(1, min(self.BATCH, self.BATCH_BYTES // max(1, pixels.nbytes)))
        return np.empty((frames, *pixels.shape), pixels.dtype)

    def _batch_full(self) -> bool:
        return self.buffer is not None and self.filled == len(self.buffer)

    def _take_batch(self) -> tuple[Callable, tuple, object]:
        buffer, self.buffer = self.buffer, None
        return _preprocess_batch, (buffer[: self.filled], self.encoding, self.params), buffer

    def _store(self, start: int, kept: object, result) -> None:
        self.rows[start : start + len(result)] = list(result)
        self.spare.append(kept)


class _CompressedImageCollector(_BatchedCollector):
    """sensor_msgs/CompressedImage frames: the format field is checked in message order; decoding
    (most of the work, ~0.7 ms a 320x256 jpeg) and preprocessing run in the workers, one call per
    frame, so they spread over the free cores. A frame that does not decode, or whose size differs
    from the topic's first, is reported with its message index when its batch is collected, or
    before any error found later in the recording (see `_read_streams`), so the first bad message
    is the one reported, as without the workers."""

    BATCH = 8
    IN_FLIGHT = 4  # enough to keep every worker decoding

    def __init__(self, rec: Recording, topic: str, msgtype: str, params: Preprocessing, workers: Executor):
        super().__init__(rec, topic, msgtype, params, workers)
        self.payloads: list[tuple[np.ndarray, str]] = []

    def _unpack(self, msg) -> None:
        self.payloads.append(convert.compressed_payload(msg))
        self.filled += 1
        return None  # a placeholder row, filled in when its batch is collected

    def _batch_full(self) -> bool:
        return self.filled == self.BATCH

    def _take_batch(self) -> tuple[Callable, tuple, object]:
        payloads, self.payloads = self.payloads, []
        return _decode_batch, (payloads, self.params), None

    def _store(self, start: int, kept: object, result) -> None:
        for index, (frame, shape, error) in enumerate(result, start):
            if error:
                raise self.error(index, error)
            try:
                _check_size(self.first, shape)
            except ValueError as err:
                raise self.error(index, err) from None
            self.rows[index] = frame


BATCHED_COLLECTORS: dict[str, type[_BatchedCollector]] = {convert.IMAGE: _RawImageCollector, convert.COMPRESSED: _CompressedImageCollector}


def _joint_converter(rec: Recording, topic: str, names: list[str] | None, chosen: list[list[str]]):
    """Joint positions (degrees) of the named joints, or of all joints in the first message's order."""

    def one(msg) -> np.ndarray:
        if not chosen:
            picked = names if names is not None else list(msg.name)
            repeated = sorted({n for n in picked if picked.count(n) > 1})
            if repeated:
                raise ValueError(f"field name repeats joint(s) {', '.join(repeated)}; expected each joint once")
            if not 1 <= len(picked) <= MAX_JOINTS:
                raise ValueError(
                    f"field name holds {len(picked)} joints; expected 1 to {MAX_JOINTS}: "
                    "choose them in order with --joints a,b,c"
                )
            chosen.append(list(picked))
        return convert.joint_positions(msg, chosen[0])

    return one


# ---- time handling ----


def sort_and_dedupe(stream: Stream, where: str, notes: _Notes) -> Stream:
    """Sort by stamp and drop repeated stamps (first kept), warning with counts."""
    key = stream.stamp_ns
    out_of_order = int(np.count_nonzero(np.diff(key) < 0))
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    keep = np.ones(len(order), bool)
    keep[1:] = np.diff(key_sorted) != 0
    duplicates = int(len(keep) - np.count_nonzero(keep))
    clock = "header stamp" if stream.has_header else "log time"
    if out_of_order:
        notes.warn(f"{where}, topic {stream.topic}: {out_of_order} message(s) out of order by {clock}; sorted")
    if duplicates:
        notes.warn(f"{where}, topic {stream.topic}: {duplicates} duplicate {clock}(s); dropped, first kept")
    if not out_of_order and not duplicates:
        return stream
    sel = order[keep]
    return Stream(stream.topic, stream.msgtype, stream.log_ns[sel], stream.stamp_ns[sel], stream.has_header, stream.values[sel])


def nearest(reference: np.ndarray, query: np.ndarray, tolerance_ns: int) -> Pairing:
    """For each query time the nearest reference time (both sorted int64 ns)."""
    if len(reference) == 0:
        n = len(query)
        return Pairing(np.zeros(n, np.int64), np.full(n, np.iinfo(np.int64).max), np.zeros(n, bool))
    right = np.clip(np.searchsorted(reference, query), 0, len(reference) - 1)
    left = np.clip(right - 1, 0, len(reference) - 1)
    d_right = np.abs(reference[right] - query)
    d_left = np.abs(reference[left] - query)
    index = np.where(d_left <= d_right, left, right)
    dt = np.minimum(d_left, d_right)
    return Pairing(index, dt, dt <= tolerance_ns)


def explain_mismatch(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str, tolerance_ns: int) -> str:
    """Why two time series hardly pair: disjoint ranges, units that look wrong, or an offset."""
    if len(a) == 0 or len(b) == 0:
        return f"{name_a if len(a) == 0 else name_b} has no messages"
    med_a, med_b = float(np.median(np.abs(a))), float(np.median(np.abs(b)))
    if min(med_a, med_b) > 0:
        ratio = np.log10(max(med_a, med_b) / min(med_a, med_b))
        for power, guess in ((9, "seconds vs nanoseconds"), (6, "milliseconds vs nanoseconds"), (3, "microseconds vs nanoseconds")):
            if abs(ratio - power) < 0.5:
                return f"units look wrong: times of {name_a} are about 1e{power} times {'larger' if med_a > med_b else 'smaller'} than those of {name_b} ({guess}?)"
    span = f"{name_a} spans {a[0] / 1e9:.3f}..{a[-1] / 1e9:.3f} s, {name_b} spans {b[0] / 1e9:.3f}..{b[-1] / 1e9:.3f} s"
    if a[-1] < b[0] or b[-1] < a[0]:
        return f"time ranges do not overlap ({span})"
    offset = float(np.median(nearest(b, a, tolerance_ns).dt_ns)) / 1e9
    return f"typical offset {offset * 1e3:.1f} ms exceeds the tolerance {tolerance_ns / 1e6:.1f} ms ({span}); raise --tolerance or check the clocks"


def pair(primary: Stream, secondary: Stream, role: str, where: str, tolerance_ns: int, notes: _Notes, *, optional: bool) -> Pairing:
    """Nearest secondary message for each primary frame, on header stamps when both have them, else log times."""
    use_stamp = primary.has_header and secondary.has_header
    a = primary.stamp_ns if use_stamp else primary.log_ns
    b = secondary.stamp_ns if use_stamp else secondary.log_ns
    order = np.argsort(b, kind="stable")  # log times need not be sorted once stamps were
    result = nearest(b[order], a, tolerance_ns)
    result.index = order[result.index]
    n = int(np.count_nonzero(result.matched))
    max_dt = float(result.dt_ns[result.matched].max()) / 1e6 if n else float("nan")
    clock = "header stamps" if use_stamp else "log times"
    notes.note(
        f"{where}: {role} {secondary.topic} -> {primary.topic}: matched {n} of {len(a)} "
        f"(max dt {max_dt:.1f} ms, tolerance {tolerance_ns / 1e6:.1f} ms, on {clock})"
    )
    if n == 0:
        why = explain_mismatch(np.sort(a), b[order], primary.topic, secondary.topic, tolerance_ns)
        skip = f" (or pass {ROLE_OPTION[role]} none)" if optional else ""
        raise RecordingError(
            f"{where}, topic {secondary.topic}: no {role} message within tolerance of any frame of {primary.topic}: {why}{skip}"
        )
    if n < len(a) / 2:
        why = explain_mismatch(np.sort(a), b[order], primary.topic, secondary.topic, tolerance_ns)
        notes.warn(f"{where}, topic {secondary.topic}: only {n} of {len(a)} frames matched: {why}")
    return result


def resample_index(t_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the frames nearest to a regular grid at `rate_hz` (no interpolation: values stay measured)."""
    if len(t_ns) == 0:
        return np.zeros(0, np.int64)
    period = 1e9 / rate_hz
    ticks = np.arange(int(np.floor((t_ns[-1] - t_ns[0]) / period)) + 1)  # ticks within the recording only
    grid = t_ns[0] + np.round(ticks * period).astype(np.int64)
    pairing = nearest(t_ns, grid, int(period / 2))
    return np.unique(pairing.index[pairing.matched])


# ---- one recording -> one sequence ----


@dataclass(frozen=True)
class IngestOptions:
    kind: str
    image_topic: str | None = None
    joint_topic: str | None = None
    joints: tuple[str, ...] | None = None
    pose_topic: str | None = None
    motion_topic: str | None = None
    preprocessing: Preprocessing = Preprocessing()
    rate_hz: float | None = None
    typestore: str | None = None
    tolerance_s: float = DEFAULT_TOLERANCE_S
    first_pose: str | None = None  # manipulation, after the first recording: its pose topic ("" for none)
    progress: bool = False  # a bar per recording on a terminal (messages read, their rate, the time left)


def _read_streams(rec: Recording, opts: IngestOptions, notes: _Notes, workers: Executor | None) -> tuple[dict[str, Stream], dict]:
    given = {"image": opts.image_topic, "joints": opts.joint_topic, "pose": opts.pose_topic, "motion": opts.motion_topic}
    roles = {role: pick_topic(rec, role, given[role], req) for role, req in KIND_ROLES[opts.kind].items()}
    roles = {role: topic for role, topic in roles.items() if topic is not None}
    if opts.kind == "manipulation" and opts.first_pose is not None:
        _check_pose_like_first(rec, roles.get("pose"), opts.first_pose)
    types = rec.topic_types()
    chosen_joints: list[list[str]] = []
    image_size: list[tuple[int, int]] = []  # the camera's own frame size (h, w), for the frames report
    collectors: dict[str, _Collector] = {}
    for role, topic in roles.items():
        msgtype = types[topic]
        converters = {
            "image": lambda t=topic, m=msgtype: _image_converter(rec, t, m, opts.preprocessing, image_size),
            "joints": lambda t=topic: _joint_converter(rec, t, list(opts.joints) if opts.joints else None, chosen_joints),
            "pose": lambda m=msgtype: lambda msg: convert.pose6(msg, m),
            "motion": lambda m=msgtype: lambda msg: np.uint8(convert.motion_code(msg, m)),
        }
        if role == "image" and workers is not None:
            collectors[role] = BATCHED_COLLECTORS[msgtype](rec, topic, msgtype, opts.preprocessing, workers)
        else:
            collectors[role] = _Collector(rec, topic, msgtype, converters[role]())
    by_topic: dict[str, list[_Collector]] = {}
    for c in collectors.values():
        by_topic.setdefault(c.topic, []).append(c)
    from tqdm import tqdm

    bar = tqdm(total=rec.message_count(by_topic), desc=f"ingest {rec.path.name}", unit="msg", leave=False,
               disable=None if opts.progress else True)  # None: only on a terminal
    try:
        try:
            for message in rec.messages(by_topic):
                for c in by_topic[message.topic]:
                    c.add(message)
                bar.update(1)
        except RecordingError:
            # frames still queued were read before the failing message: if one of them is bad, it is
            # the first bad message, which is the one to report (as without the worker threads)
            for c in collectors.values():
                if isinstance(c, _BatchedCollector):
                    c.flush()
            raise
        streams = {}
        for role, c in collectors.items():
            if not c.rows:
                raise RecordingError(f"{rec.path}, topic {c.topic}: has no messages; expected {role} data")
            streams[role] = c.stream()
    except BaseException:
        for c in collectors.values():
            if isinstance(c, _BatchedCollector):
                c.cancel()
        raise
    finally:
        bar.close()
    if isinstance(collectors.get("image"), _BatchedCollector):
        image_size = collectors["image"].first
    info = {
        "topics": {role: {"name": s.topic, "type": s.msgtype, "count": len(s)} for role, s in streams.items()},
        "joint_names": chosen_joints[0] if chosen_joints else None,
    }
    if image_size:
        info["frame_size"] = (image_size[0][1], image_size[0][0])  # (width, height); popped by ingest_recording
    return streams, info


def _check_pose_like_first(rec: Recording, pose: str | None, first_pose: str) -> None:
    """Every recording of a manipulation dataset has a tool pose, or none has: one item layout serves them all."""
    if pose is None and first_pose:
        raise RecordingError(
            f"{rec.path}: no pose topic, but the first recording has one ({first_pose}); "
            "expected a pose topic in every recording, or --pose-topic none for joints only"
        )
    if pose is not None and not first_pose:
        raise RecordingError(
            f"{rec.path}, topic {pose}: a tool pose, but the first recording has none; "
            "pass --pose-topic none to ingest joints only"
        )


def _navigation_fields(streams: dict[str, Stream], where: str, tol: int, notes: _Notes) -> tuple[dict, dict]:
    frames = streams["image"]
    fields = {"image": frames.values, "log_time_ns": frames.log_ns, "stamp_ns": frames.stamp_ns}
    pose = None
    if "pose" in streams:
        p = pair(frames, streams["pose"], "pose", where, tol, notes, optional=True)
        pose = np.where(p.matched[:, None], streams["pose"].values[p.index], np.nan)
        fields["pose"] = pose
    if "motion" in streams:
        m = pair(frames, streams["motion"], "motion", where, tol, notes, optional=True)
        fields["motion"] = np.where(m.matched, streams["motion"].values[m.index], ord("U")).astype(np.uint8)
        source = f"commands on {streams['motion'].topic}"
    elif pose is not None:
        fields["motion"] = convert.motion_from_poses(frames.stamp_ns, pose)
        source = f"pose track on {streams['pose'].topic}"
    else:
        fields["motion"] = np.full(len(frames), ord("U"), np.uint8)
        source = "none (no motion or pose topic): all U"
    notes.note(f"{where}: motion labels from {source}")
    return fields, {"motion_source": source}


def _manipulation_fields(streams: dict[str, Stream], where: str, tol: int, notes: _Notes) -> tuple[dict, dict]:
    joints = streams["joints"]
    if "pose" not in streams:
        return {"joints": joints.values.astype(np.float64), "log_time_ns": joints.log_ns, "stamp_ns": joints.stamp_ns}, {}
    p = pair(joints, streams["pose"], "pose", where, tol, notes, optional=True)
    keep = p.matched
    if not keep.all():
        notes.warn(f"{where}, topic {joints.topic}: {int(np.count_nonzero(~keep))} joint state(s) without a tool pose within tolerance; dropped")
    fields = {
        "joints": joints.values[keep].astype(np.float64),
        "pose": streams["pose"].values[p.index[keep]].astype(np.float64),
        "log_time_ns": joints.log_ns[keep],
        "stamp_ns": joints.stamp_ns[keep],
    }
    return fields, {}


def ingest_recording(
    path: Path, label: str, seq_id: int, opts: IngestOptions, notes: _Notes, workers: Executor | None = None
) -> tuple[Sequence, dict]:
    """One recording -> one Sequence plus its manifest entry; `workers` (a thread pool), when given, preprocesses raw frames."""
    with Recording(path, typestore=opts.typestore) as rec:
        if not rec.has_type_definitions:
            notes.note(f"{path}: carries no type definitions; decoding with typestore {rec.typestore_name} (choose with --typestore)")
        streams, info = _read_streams(rec, opts, notes, workers)
        typestore = None if rec.has_type_definitions else rec.typestore_name
    where = str(path)
    frames = {}
    if "frame_size" in info:
        line, facts = frames_report(where, info.pop("frame_size"), opts.preprocessing)
        notes.note(line)
        frames = {"frame_preprocessing": facts}
    streams = {role: sort_and_dedupe(s, where, notes) for role, s in streams.items()}
    tol = int(round(opts.tolerance_s * 1e9))
    build = _navigation_fields if opts.kind == "navigation" else _manipulation_fields
    fields, extra = build(streams, where, tol, notes)
    entry = {"label": label, "source": str(path), "typestore": typestore, **info, **extra, **frames}
    return Sequence(label, _finish(fields, where, seq_id, opts, notes)), entry


def _finish(fields: dict[str, np.ndarray], where: str, seq_id: int, opts: IngestOptions, notes: _Notes) -> dict[str, np.ndarray]:
    """The steps every run shares, recording or folder: resampling, then seq_id and i."""
    if opts.rate_hz:
        sel = resample_index(fields["stamp_ns"], opts.rate_hz)
        notes.note(f"{where}: resampled to {opts.rate_hz:g} Hz (nearest frame to each tick): kept {len(sel)} of {len(fields['stamp_ns'])} frames")
        fields = {k: v[sel] for k, v in fields.items()}
    n = len(fields["stamp_ns"])
    fields["seq_id"] = np.full(n, seq_id, np.int32)
    fields["i"] = np.arange(n, dtype=np.int32)
    return fields


def ingest_frame_folder(
    folder: Path, label: str, seq_id: int, opts: IngestOptions, notes: _Notes, workers: Executor | None = None
) -> tuple[Sequence, dict]:
    """A folder of frames -> one navigation Sequence plus its manifest entry (sdmtool/dataset/folders.py)."""
    use_pose = (opts.pose_topic or "").lower() != NONE_TOPIC
    fields, facts, source = read_frame_folder(folder, opts.preprocessing, workers, notes.note, use_pose=use_pose)
    line, frames = frames_report(str(folder), source, opts.preprocessing)
    notes.note(line)
    entry = {"label": label, "source": str(folder), **facts, "frame_preprocessing": frames}
    return Sequence(label, _finish(fields, str(folder), seq_id, opts, notes)), entry


def _check_joint_option(joints: Seq[str]) -> None:
    """--joints: 1 to MAX_JOINTS distinct, non-empty names."""
    if not 1 <= len(joints) <= MAX_JOINTS:
        raise UsageError(f"--joints names {len(joints)} joint(s); expected 1 to {MAX_JOINTS}, comma-separated")
    if not all(joints):
        raise UsageError(f"--joints {','.join(joints)!r} has an empty name; expected names separated by single commas")
    repeated = sorted({j for j in joints if list(joints).count(j) > 1})
    if repeated:
        raise UsageError(f"--joints names {', '.join(repeated)} more than once; expected each joint once")


def _arm_preprocessing(pose: bool) -> dict[str, str]:
    steps = {"joints": "radians -> degrees"}
    if pose:
        steps["pose"] = "quaternion -> roll, pitch, yaw degrees"
    return steps


def _labels(paths: Seq[Path], labels: Seq[str] | None, what: str = "recording(s)") -> list[str]:
    if labels:
        if len(labels) != len(paths):
            raise UsageError(f"--label given {len(labels)} time(s) for {len(paths)} {what}; expected one per run")
        if len(set(labels)) != len(labels):
            raise UsageError(f"--label values {', '.join(labels)} repeat; expected unique labels")
        return list(labels)
    out: list[str] = []
    for p in paths:
        base = p.stem if p.is_file() else p.name
        label, k = base, 2
        while label in out:
            label, k = f"{base}-{k}", k + 1
        out.append(label)
    return out


def ingest(
    paths: Seq[Path | str],
    *,
    kind: str,
    out: Path | str | None = None,
    force: bool = False,
    labels: Seq[str] | None = None,
    image_topic: str | None = None,
    joint_topic: str | None = None,
    joints: Seq[str] | None = None,
    pose_topic: str | None = None,
    motion_topic: str | None = None,
    size: tuple[int, int] | None = None,
    equalise: bool = True,
    rate_hz: float | None = None,
    typestore: str | None = None,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    notify: Callable[[str], None] | None = None,
    progress: bool = False,
) -> Dataset:
    """Read recordings into a Dataset (one sequence each) and, when `out` is given, save it there;
    `progress`: a bar per recording on stderr when it is a terminal."""
    if kind not in KINDS:
        raise UsageError(f"--kind {kind!r} is unknown; expected one of {', '.join(KINDS)}")
    if not paths:
        raise UsageError("no recording given; expected at least one PATH")
    if joints is not None:
        _check_joint_option(joints)
    # finite and capped: the resampling grid and the nanosecond tolerance must stay small int64s
    if rate_hz is not None and not 0 < rate_hz <= MAX_RATE_HZ:
        raise UsageError(f"--rate {rate_hz:g} is out of range; expected a rate in Hz above 0 and at most {MAX_RATE_HZ:g}, e.g. 8")
    if not 0 < tolerance_s <= MAX_TOLERANCE_S:
        raise UsageError(f"--tolerance {tolerance_s:g} is out of range; expected seconds above 0 and at most {MAX_TOLERANCE_S:g}, e.g. 0.1")
    paths = [Path(p) for p in paths]
    if out is not None:
        check_output_free(Path(out), force)  # before any work: a refused run writes nothing
        clear_stale(Path(out))  # what an ingest killed outright (kill -9) left beside it
    opts = IngestOptions(
        kind=kind, image_topic=image_topic, joint_topic=joint_topic, joints=tuple(joints) if joints else None,
        pose_topic=pose_topic, motion_topic=motion_topic, preprocessing=Preprocessing(*size, equalise) if size else Preprocessing(equalise=equalise, fit=True),
        rate_hz=rate_hz, typestore=typestore, tolerance_s=tolerance_s, progress=progress,
    )
    notes = _Notes(notify or (lambda _text: None))
    runs, bench = _runs(paths, kind)
    if bench is not None and rate_hz is not None:
        raise UsageError(f"--rate does not apply to the benchmark {bench.root}: it would drop frames that {bench.truth.name} indexes; expected no --rate")
    truth = _read_benchmark_truth(bench, notes) if bench is not None else None  # before any decoding
    names = _labels([r.path for r in runs], labels, "run(s) (a benchmark folder is two: reference, query)" if bench else "recording(s)")
    sequences, entries = [], []
    # The sha256 of the sources costs as much as their decoding, and so does preprocessing the
    # frames; hashlib and OpenCV drop the GIL, so worker threads do both beside the decoding (one
    # hashes, the others preprocess), with OpenCV's own threads off so that they do not compete
    # with these. On failure the queued work is dropped unread.
    with opencv_single_threaded(), ThreadPoolExecutor(max_workers=WORKERS, thread_name_prefix="sdmtool-ingest") as workers:
        pending = []
        try:
            for seq_id, (run, label) in enumerate(zip(runs, names, strict=True)):
                path = run.path
                if run.frames:
                    pending.append(workers.submit(source_sha256, path))
                    seq, entry = ingest_frame_folder(path, label, seq_id, opts, notes, workers)
                else:
                    Recording(path, typestore=typestore)  # checks the path before its hash starts
                    pending.append(workers.submit(source_sha256, path))
                    seq, entry = ingest_recording(path, label, seq_id, opts, notes, workers)
                if run.role:
                    entry["role"] = run.role
                sequences.append(seq)
                entries.append(entry)
                if kind == "navigation" and seq_id == 0:
                    # the first run's camera fixes the frame size of every run (one memory width)
                    opts = replace(opts, preprocessing=opts.preprocessing.for_frames(*entry["frame_preprocessing"]["from"]))
                if kind == "manipulation" and seq_id == 0:
                    # the first recording fixes the joints (names, order) and whether items carry a pose
                    first_pose = entry["topics"].get("pose", {}).get("name", "")
                    opts = replace(opts, joints=tuple(entry["joint_names"]), first_pose=first_pose)
                    if not first_pose:
                        why = "--pose-topic none" if (pose_topic or "").lower() == NONE_TOPIC else f"no pose topic in {path}"
                        notes.note(f"dataset has joints only ({why}): items hold {len(opts.joints)} joints, seq_id and i")
            if bench is not None:
                pending.append(workers.submit(source_sha256, bench.truth))
            digests = [f.result() for f in pending]
        except BaseException:
            for f in pending:
                f.cancel()
            raise
    source_paths = [r.path for r in runs] + ([bench.truth] if bench is not None else [])
    sources = [
        {"path": str(p), "sha256": digest, "bytes": sum(f.stat().st_size for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file())}
        for p, digest in zip(source_paths, digests, strict=True)
    ]
    if bench is not None and truth is not None:
        _attach_truth(bench, truth, sequences, entries)
    manifest = {
        "created_by": f"sdmtool {__version__}",
        "sources": sources,
        "sequences": entries,
        "preprocessing": opts.preprocessing.describe() if kind == "navigation" else _arm_preprocessing("pose" in sequences[0].fields),
        "pairing": {"method": "nearest stamp", "tolerance_s": tolerance_s, "resample_hz": rate_hz},
        "report": notes.lines,
        "warnings": notes.warnings,
    }
    if kind == "manipulation":
        manifest["joint_names"] = list(opts.joints or ())
    dataset = Dataset(kind, sequences, manifest)
    if out is not None:
        save_dataset(dataset, out, force=force)
    return dataset


# ---- folders of frames and the benchmark layout ----


@dataclass(frozen=True)
class _Run:
    """One input run: a recording, or a folder of frames (`role` names its part of a benchmark)."""

    path: Path
    frames: bool
    role: str | None = None


def _runs(paths: list[Path], kind: str) -> tuple[list[_Run], Benchmark | None]:
    """What each PATH is: a recording, a folder of frames, or (alone) a benchmark folder of two runs."""
    runs: list[_Run] = []
    bench = None
    for path in paths:
        if not path.is_dir() or (path / "metadata.yaml").is_file():
            runs.append(_Run(path, False))  # Recording() says what is wrong with it, if anything
            continue
        found = find_benchmark(path)
        if found is not None:
            if len(paths) != 1:
                raise UsageError(
                    f"{path}: a benchmark folder is a whole dataset (its reference run, then its query run); expected it as the only PATH"
                )
            bench = found
            runs += [_Run(found.reference, True, "reference"), _Run(found.query, True, "query")]
        elif frame_files(path):
            runs.append(_Run(path, True))
        else:
            raise RecordingError(describe_folder(path))
    if kind != "navigation":
        for run in runs:
            if run.frames:
                raise UsageError(f"{run.path}: a folder of frames is a navigation run; expected --kind navigation")
    return runs, bench


def _read_benchmark_truth(bench: Benchmark, notes: _Notes) -> Truth:
    n_ref, n_query = len(frame_files(bench.reference)), len(frame_files(bench.query))
    truth = read_truth(bench.truth, n_query, n_ref, bench.query, bench.reference)
    notes.note(
        f"{bench.root}: benchmark: reference {bench.reference.name}/ ({n_ref} frames), query {bench.query.name}/ "
        f"({n_query} frames), truth {bench.truth.name} ({truth.layout}: {truth.queries_with_truth} of {n_query} queries "
        f"with a true place, up to {truth.rows.shape[1]} each)"
    )
    return truth


def _attach_truth(bench: Benchmark, truth: Truth, sequences: list[Sequence], entries: list[dict]) -> None:
    """The truth rows become the query run's field `truth`; its manifest entry says what they index."""
    reference, query = sequences[0], sequences[1]
    query.fields["truth"] = truth.rows
    entries[1]["truth"] = {
        "reference": reference.label,
        "file": str(bench.truth),
        "layout": truth.layout,
        "field": "truth: (n_query, M) int64, the reference frame indices of each query frame, sorted, padded with -1",
        "queries_with_truth": truth.queries_with_truth,
        "max_references": int(truth.rows.shape[1]),
    }
