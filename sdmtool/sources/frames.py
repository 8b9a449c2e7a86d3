"""Folders of image files as recordings: the frames in natural order, each decoded to grey the way a
recorded CompressedImage is, the optional times/poses CSV beside them, and the place-recognition
benchmark layout (a reference folder, a query folder and a ground-truth file).

Every failure is a RecordingError naming the file (and line) and what was expected.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from sdmtool.errors import RecordingError
from sdmtool.sources import convert

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff")
TIMES_FILES = ("times.csv", "timestamps.csv", "poses.csv")  # looked for inside a folder of frames
NOMINAL_RATE_HZ = 10.0  # the clock of a folder without a times file (the paper logged at 6 to 10 Hz)
REFERENCE_NAMES = ("reference", "ref", "database", "db")
QUERY_NAMES = ("query", "queries")
TRUTH_NAMES = (
    "gt.npy", "ground_truth.npy", "groundtruth.npy", "ground_truth_new.npy",
    "gt.csv", "ground_truth.csv", "groundtruth.csv",
)
# Times columns: name -> nanoseconds per unit. `timestamp` is seconds, `timestamp_ns` nanoseconds:
# the name says the unit, so nothing is guessed from the magnitude.
TIME_COLUMNS = {"timestamp": 10**9, "time": 10**9, "t": 10**9, "timestamp_ns": 1, "time_ns": 1, "stamp_ns": 1}
FILE_COLUMNS = ("file", "filename", "image", "name")
INDEX_COLUMNS = ("index", "frame", "idx")
POSE_COLUMNS = ("x", "y", "z", "roll", "pitch", "yaw")  # metres and degrees, as the pose field
MAX_SECONDS = 1e11  # about year 5100 in seconds since the epoch: larger `timestamp` values are nanoseconds
_SUFFIXES = ", ".join(IMAGE_SUFFIXES)


def natural_key(name: str) -> tuple:
    """Sort key of a file name with its digit runs compared as numbers: frame2 before frame10."""
    # re.split with a group alternates text and digits, so positions never compare text with numbers
    parts = re.split(r"(\d+)", name)
    return (tuple(int(p) if k % 2 else p.lower() for k, p in enumerate(parts)), name)


def frame_files(folder: Path) -> list[Path]:
    """The image files directly in `folder`, in natural order (hidden files skipped)."""
    try:
        files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()]
    except OSError as err:
        raise RecordingError(f"{folder}: cannot list the folder ({err.strerror or err}); expected a readable folder of frames") from None
    return sorted(files, key=lambda p: natural_key(p.name))


def is_frame_folder(path: Path) -> bool:
    """A folder (not a rosbag2 one) that holds image files itself."""
    return path.is_dir() and not (path / "metadata.yaml").is_file() and bool(frame_files(path))


def read_grey(file: Path) -> np.ndarray:
    """One image file as grey uint8 (height, width), by the decoder and weights of recorded
    CompressedImage frames (OpenCV BT.601 for colour, 16-bit / 257)."""
    try:
        buffer = np.fromfile(file, np.uint8)
    except OSError as err:
        raise RecordingError(f"{file}: cannot read the file ({err.strerror or err}); expected a readable image file") from None
    try:
        return convert.decode_grey(buffer, file.suffix.lstrip(".").lower())
    except ValueError:
        raise RecordingError(
            f"{file}: not a decodable image ({buffer.size} bytes); expected a PNG, JPEG, PGM/PPM, BMP or TIFF file, complete and uncorrupted"
        ) from None


# ---- the benchmark layout ----


@dataclass(frozen=True)
class Benchmark:
    """A place-recognition benchmark folder: the reference frames, the query frames, the truth file."""

    root: Path
    reference: Path
    query: Path
    truth: Path


def _named(root: Path, names: tuple[str, ...], want_dir: bool) -> list[Path]:
    try:
        entries = {p.name.lower(): p for p in root.iterdir() if not p.name.startswith(".")}
    except OSError as err:
        raise RecordingError(f"{root}: cannot list the folder ({err.strerror or err}); expected a readable folder") from None
    found = [entries[n] for n in names if n in entries]
    return [p for p in found if (p.is_dir() if want_dir else p.is_file())]


def find_benchmark(root: Path) -> Benchmark | None:
    """The benchmark layout of `root` when it has a reference or query folder; None when it has
    neither; RecordingError when the layout is incomplete or ambiguous."""
    if not root.is_dir() or (root / "metadata.yaml").is_file():
        return None
    refs, queries = _named(root, REFERENCE_NAMES, True), _named(root, QUERY_NAMES, True)
    if not refs and not queries:
        return None
    layout = f"a folder of {'/, '.join(REFERENCE_NAMES)}/ (reference frames), {'/ or '.join(QUERY_NAMES)}/ (query frames) and one of {', '.join(TRUTH_NAMES)}"
    if frame_files(root):
        raise RecordingError(f"{root}: holds frames and a benchmark's {(refs or queries)[0].name}/ folder; expected either a folder of frames or {layout}")
    for what, found in (("reference", refs), ("query", queries)):
        if len(found) != 1:
            have = ", ".join(f"{p.name}/" for p in found) or "none"
            raise RecordingError(f"{root}: {len(found)} {what} folders ({have}); expected exactly one: {layout}")
    truths = _named(root, TRUTH_NAMES, False)
    if len(truths) != 1:
        have = ", ".join(p.name for p in truths) or "none"
        raise RecordingError(f"{root}: {len(truths)} ground-truth files ({have}); expected exactly one: {layout}")
    for what, folder in (("reference", refs[0]), ("query", queries[0])):
        if not frame_files(folder):
            raise RecordingError(f"{folder}: holds no image files; expected the {what} frames ({_SUFFIXES})")
    return Benchmark(root, refs[0], queries[0], truths[0])


def describe_folder(path: Path) -> str:
    """Why a folder is none of the inputs ingest reads (the start of its error)."""
    return (
        f"{path}: folder is not a bag (no metadata.yaml), nor a folder of frames (no {_SUFFIXES} files in it), "
        f"nor a benchmark (no {'/, '.join(REFERENCE_NAMES)}/ or {'/, '.join(QUERY_NAMES)}/ folder); "
        "expected a rosbag2 folder, a folder of image files, or a benchmark folder (reference and query frames and a truth file)"
    )


# ---- times and poses beside the frames ----


@dataclass(frozen=True)
class FolderTimes:
    """What a folder's times file gives, per frame in natural order (None where it gives nothing)."""

    file: Path | None
    stamp_ns: np.ndarray | None  # (n,) int64
    pose: np.ndarray | None  # (n, 6) float64, NaN where a row has no pose
    time_column: str | None
    pose_columns: tuple[str, ...]
    ignored: tuple[str, ...]  # columns that are none of the above


def _column_name(text: str) -> str:
    """'#timestamp [ns]' -> 'timestamp_ns', 'x [m]' -> 'x', 'Yaw' -> 'yaw'."""
    name = text.strip().lstrip("#").strip().lower()
    name = re.sub(r"\s*\[ns\]$", "_ns", name)
    return re.sub(r"\s*\[(s|m|deg)\]$", "", name)


def find_times_file(folder: Path) -> Path | None:
    found = [folder / n for n in TIMES_FILES if (folder / n).is_file()]
    if len(found) > 1:
        raise RecordingError(f"{folder}: {len(found)} times files ({', '.join(p.name for p in found)}); expected at most one of {', '.join(TIMES_FILES)}")
    return found[0] if found else None


def read_times(folder: Path, files: list[Path]) -> FolderTimes:
    """The times file of a folder of frames (`files`, natural order), checked; an empty FolderTimes
    when there is none."""
    file = find_times_file(folder)
    if file is None:
        return FolderTimes(None, None, None, None, (), ())
    try:
        text = file.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise RecordingError(f"{file}: cannot be read as UTF-8 text ({err}); expected a CSV with a header line") from None
    rows = [(n, r) for n, r in enumerate(csv.reader(text.splitlines()), start=1) if r and "".join(r).strip()]
    if not rows:
        raise RecordingError(f"{file}: holds no header line; expected columns such as file,timestamp,x,y,yaw")
    header_line, header = rows[0]
    rows = [(n, r) for n, r in rows[1:] if not r[0].lstrip().startswith("#")]
    names = [_column_name(h) for h in header]
    repeated = sorted({n for n in names if n and names.count(n) > 1})
    if repeated:
        raise RecordingError(f"{file}, line {header_line}: column(s) {', '.join(repeated)} named twice; expected each column once")
    col = {n: k for k, n in enumerate(names)}
    times = [n for n in TIME_COLUMNS if n in col]
    keys = [n for n in (*FILE_COLUMNS, *INDEX_COLUMNS) if n in col]
    pose_cols = tuple(n for n in POSE_COLUMNS if n in col)
    if len(times) > 1 or len(keys) > 1:
        both = times if len(times) > 1 else keys
        raise RecordingError(f"{file}, line {header_line}: columns {', '.join(both)} say the same; expected one of them")
    if pose_cols and not {"x", "y"} <= set(pose_cols):
        raise RecordingError(f"{file}, line {header_line}: pose column(s) {', '.join(pose_cols)} without x and y; expected x, y[, z][, roll, pitch][, yaw]")
    if not times and not pose_cols:
        raise RecordingError(
            f"{file}, line {header_line}: no time or pose column (columns {', '.join(names)}); "
            f"expected timestamp (seconds) or timestamp_ns (nanoseconds), and/or x, y[, yaw]"
        )
    ignored = tuple(n for n in names if n not in (*times, *keys, *pose_cols))
    slot = _row_slots(file, rows, keys[0] if keys else None, col, files)
    n = len(files)
    stamp = _times_of(file, rows, slot, col[times[0]], TIME_COLUMNS[times[0]], files) if times else None
    pose = None
    if pose_cols:
        pose = np.full((n, 6), np.nan)
        for (line, row), k in zip(rows, slot, strict=True):
            # z, roll and pitch are 0 for a planar run that does not give them; a missing yaw stays NaN
            values = [_number(file, line, row, col, c) if c in col else (np.nan if c == "yaw" else 0.0) for c in POSE_COLUMNS]
            pose[k] = values
    return FolderTimes(file, stamp, pose, times[0] if times else None, pose_cols, ignored)


def _row_slots(file: Path, rows: list[tuple[int, list[str]]], key: str | None, col: dict[str, int], files: list[Path]) -> list[int]:
    """The frame (index in natural order) of each row: by its file name, its index, or its position."""
    n = len(files)
    if key is None:
        if len(rows) != n:
            raise RecordingError(f"{file}: {len(rows)} row(s) for {n} frames; expected one row per frame in natural order, or a file or index column")
        return list(range(n))
    by_name = {p.name: k for k, p in enumerate(files)}
    slots: list[int] = []
    seen: dict[int, int] = {}
    for line, row in rows:
        value = _cell(row, col[key]).strip()
        if key in FILE_COLUMNS:
            k = by_name.get(Path(value).name)
            if k is None:
                raise RecordingError(f"{file}, line {line}: {key} {value!r} is not a frame of {file.parent}; expected one of its image files")
        else:
            try:
                k = int(value)
            except ValueError:
                raise RecordingError(f"{file}, line {line}: {key} {value!r} is not an integer; expected a frame index 0 to {n - 1}") from None
            if not 0 <= k < n:
                raise RecordingError(f"{file}, line {line}: {key} {k} is out of range; expected 0 to {n - 1} ({n} frames, natural order)")
        if k in seen:
            raise RecordingError(f"{file}, line {line}: frame {files[k].name} repeats line {seen[k]}; expected one row per frame")
        seen[k] = line
        slots.append(k)
    return slots


def _cell(row: list[str], k: int) -> str:
    return row[k] if k < len(row) else ""


def _number(file: Path, line: int, row: list[str], col: dict[str, int], name: str) -> float:
    text = _cell(row, col[name]).strip()
    if not text:
        return np.nan  # a row without a pose: NaN, as an unmatched pose of a recording
    try:
        value = float(text)
    except ValueError:
        raise RecordingError(f"{file}, line {line}: {name} {text!r} is not a number; expected metres (x, y, z) or degrees (roll, pitch, yaw)") from None
    if not np.isfinite(value):
        raise RecordingError(f"{file}, line {line}: {name} is {text}; expected a finite number, or an empty cell for no pose")
    return value


def _times_of(file: Path, rows: list[tuple[int, list[str]]], slot: list[int], k: int, unit_ns: int, files: list[Path]) -> np.ndarray:
    """Nanoseconds per frame; every frame needs one and they must increase in natural order (the
    frame order is the files' order, which truth indices refer to, so frames are never re-sorted)."""
    stamp = np.full(len(files), np.iinfo(np.int64).min, np.int64)
    line_of = {}
    for (line, row), frame in zip(rows, slot, strict=True):
        text = _cell(row, k).strip()
        try:
            value = Decimal(text)
            if not value.is_finite():
                raise InvalidOperation
        except InvalidOperation:
            unit = "seconds" if unit_ns != 1 else "integer nanoseconds"
            raise RecordingError(f"{file}, line {line}: time {text!r} is not a number; expected {unit}") from None
        if unit_ns == 1 and value != value.to_integral_value():
            raise RecordingError(f"{file}, line {line}: time {text} is not whole; expected integer nanoseconds (or a timestamp column in seconds)")
        if unit_ns != 1 and abs(value) > Decimal(MAX_SECONDS):
            raise RecordingError(
                f"{file}, line {line}: time {text} is too large for seconds (it looks like nanoseconds); "
                "expected seconds in column timestamp, or name the column timestamp_ns"
            )
        ns = int((value * unit_ns).to_integral_value())
        if abs(ns) >= 2**63:
            raise RecordingError(f"{file}, line {line}: time {text} is out of range; expected nanoseconds within int64")
        stamp[frame], line_of[frame] = ns, line
    missing = [files[k].name for k in range(len(files)) if k not in line_of]
    if missing:
        raise RecordingError(f"{file}: no time for {len(missing)} frame(s) ({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}); expected one row per frame")
    back = np.flatnonzero(np.diff(stamp) <= 0)
    if len(back):
        k = int(back[0]) + 1
        raise RecordingError(
            f"{file}, line {line_of[k]}: time of {files[k].name} is not after that of {files[k - 1].name} "
            f"(line {line_of[k - 1]}); expected times increasing in the frames' natural order"
        )
    return stamp
