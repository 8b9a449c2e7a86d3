"""A folder of frames -> the fields of one navigation sequence (ingest adds seq_id and i).

The frames are the folder's image files in natural order (frame2 before frame10), decoded and
preprocessed as recorded CompressedImage frames are (grey, area resize, equalisation). Times and
the pose come from the folder's times file when it has one (sdmtool/sources/frames.py), else a
nominal 10 Hz clock from 0; motion is U (unknown): a folder carries no commands.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor, Future
from pathlib import Path

import numpy as np

from sdmtool.dataset.preprocess import Preprocessing, preprocess_frame
from sdmtool.errors import RecordingError
from sdmtool.sources.frames import NOMINAL_RATE_HZ, TIMES_FILES, frame_files, read_grey, read_times

BATCH = 8  # files per worker task: few enough that the first bad file is found soon
IN_FLIGHT = 4  # tasks queued at once, which bounds the decoded frames held in memory
MOTION_SOURCE = "none (a folder of frames): all U"


def _decode_batch(files: list[Path], params: Preprocessing) -> list[tuple[np.ndarray | None, tuple[int, ...], RecordingError | None]]:
    """Files -> (preprocessed frame, decoded shape, error) each; errors come back to be raised in
    file order by the caller, so the first bad file is the one reported."""
    out: list[tuple[np.ndarray | None, tuple[int, ...], RecordingError | None]] = []
    for file in files:
        try:
            grey = read_grey(file)
        except RecordingError as err:
            out.append((None, (), err))
            continue
        out.append((preprocess_frame(grey, params), grey.shape, None))
    return out


def decode_frames(files: list[Path], params: Preprocessing, workers: Executor | None) -> tuple[np.ndarray, tuple[int, int]]:
    """The preprocessed frames (n, height, width) uint8 and the files' own size (width, height);
    all files must have the first one's size. Decoding runs in `workers` when given (OpenCV drops
    the GIL, so several files decode at once)."""
    frames: list[np.ndarray] = []  # one array once the first frame gives the size (a box fits each camera)
    first: list[tuple[int, int]] = []
    queued: deque[tuple[int, Future]] = deque()

    def collect(start: int, result: list) -> None:
        for k, (frame, shape, error) in enumerate(result, start):
            if error is not None:
                raise error
            if not first:
                first.append(shape[:2])
                frames.append(np.empty((len(files),) + frame.shape, np.uint8))
            elif shape[:2] != first[0]:
                (h0, w0), (h, w) = first[0], shape[:2]
                raise RecordingError(
                    f"{files[k]}: image size {w}x{h} differs from {w0}x{h0} of {files[0].name}; expected one size per folder"
                )
            frames[0][k] = frame

    try:
        for start in range(0, len(files), BATCH):
            batch = files[start : start + BATCH]
            if workers is None:
                collect(start, _decode_batch(batch, params))
                continue
            queued.append((start, workers.submit(_decode_batch, batch, params)))
            while len(queued) > IN_FLIGHT:
                collect(*_result(queued.popleft()))
        while queued:
            collect(*_result(queued.popleft()))
    except BaseException:
        for _start, task in queued:
            task.cancel()
        raise
    h0, w0 = first[0]
    return frames[0], (w0, h0)


def _result(item: tuple[int, Future]) -> tuple[int, list]:
    return item[0], item[1].result()


def read_frame_folder(
    folder: Path, params: Preprocessing, workers: Executor | None, note: Callable[[str], None], *, use_pose: bool = True
) -> tuple[dict[str, np.ndarray], dict, tuple[int, int]]:
    """One folder -> (fields, manifest entry facts, the frames' own size as width, height)."""
    files = frame_files(folder)
    if not files:
        raise RecordingError(f"{folder}: holds no image files; expected frames (.png, .jpg, .pgm, .bmp, ...)")
    times = read_times(folder, files)  # before decoding: a bad times file fails at once
    note(f"{folder}: {len(files)} frames, {files[0].name} .. {files[-1].name} in natural order")
    images, source = decode_frames(files, params, workers)
    n = len(files)
    if times.stamp_ns is not None:
        stamp = times.stamp_ns
        unit = "nanoseconds" if times.time_column.endswith("_ns") else "seconds"
        clock = f"from {times.file.name}, column {times.time_column} ({unit})"
    else:
        stamp = np.arange(n, dtype=np.int64) * int(round(1e9 / NOMINAL_RATE_HZ))
        names = f"{', '.join(TIMES_FILES[:-1])} or {TIMES_FILES[-1]}"
        why = f"{times.file.name} has no time column" if times.file else f"no {names} in the folder"
        clock = f"nominal {NOMINAL_RATE_HZ:g} Hz clock from 0 s ({why})"
    note(f"{folder}: frame times: {clock}")
    fields: dict[str, np.ndarray] = {"image": images, "log_time_ns": stamp, "stamp_ns": stamp.copy()}
    pose_from = None
    if times.pose is not None and use_pose:
        fields["pose"] = times.pose
        planar = [c for c in ("z", "roll", "pitch") if c not in times.pose_columns]
        defaults = f"; {', '.join(planar)} 0" if planar else ""
        no_yaw = "; no yaw column: yaw NaN" if "yaw" not in times.pose_columns else ""
        pose_from = f"{times.file.name}, columns {', '.join(times.pose_columns)}{defaults}{no_yaw}"
        unmatched = int(np.count_nonzero(np.isnan(times.pose[:, 0])))
        missing = f" ({unmatched} frame(s) without one: NaN)" if unmatched else ""
        note(f"{folder}: pose from {pose_from}{missing}")
    elif times.pose is not None:
        note(f"{folder}: pose columns of {times.file.name} skipped (--pose-topic none)")
    if times.ignored:
        note(f"{folder}: columns {', '.join(times.ignored)} of {times.file.name} ignored (not a frame, time or pose column)")
    fields["motion"] = np.full(n, ord("U"), np.uint8)
    note(f"{folder}: motion labels from {MOTION_SOURCE}")
    entry = {
        "input": "folder of frames",
        "files": {"count": n, "first": files[0].name, "last": files[-1].name, "order": "natural (digit runs as numbers)"},
        "times": {"file": times.file.name if times.file else None, "clock": clock},
        "pose_source": pose_from,
        "motion_source": MOTION_SOURCE,
    }
    return fields, entry, source
