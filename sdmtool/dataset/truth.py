"""A benchmark's ground-truth file -> the `truth` field of its query run.

`truth` is (n_query, M) int64: row q holds the reference frame indices that show the place of query
frame q, sorted, padded with -1 (M = the most true references of any query, at least 1; a query the
file does not name, or names with no reference, is a row of -1). Read from:

- `.npy`: an object array of (query index, [reference indices]) rows, the common place-recognition
  layout (VPR-Bench), or a boolean (n_query, n_ref) matrix, True where the frames match;
- `.csv`: one row per query, `query,references`, references separated by spaces or semicolons; an
  optional header line, blank lines and `#` comments are skipped.

Every problem is one RecordingError naming the file (and row or line) and what was expected.
"""

from __future__ import annotations

import csv
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sdmtool.errors import RecordingError

PAD = -1
EXPECTED_NPY = "expected an object array of (query, [references]) rows or a boolean (n_query, n_ref) matrix"


@dataclass(frozen=True)
class Truth:
    """The padded truth rows and what the manifest says about them."""

    rows: np.ndarray  # (n_query, M) int64, PAD-padded
    layout: str  # "npy rows", "npy boolean matrix" or "csv rows"
    queries_with_truth: int


class _ArrayOnlyUnpickler(pickle.Unpickler):
    """An object .npy is a pickle, and a pickle can run any code; a truth file needs only numpy
    arrays, dtypes and scalars (plus lists, tuples and ints, which need no class), so nothing else
    may be loaded: a downloaded benchmark cannot run code through its gt.npy."""

    ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"), ("numpy", "dtype"),
    }

    def find_class(self, module: str, name: str) -> object:
        if (module, name) in self.ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"it would load {module}.{name}, which a truth file has no need of")


def _load_npy(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except ValueError as err:
        if "allow_pickle" not in str(err):
            raise RecordingError(f"{path}: not a readable .npy file ({err}); {EXPECTED_NPY}") from None
    except (OSError, EOFError) as err:
        raise RecordingError(f"{path}: not a readable .npy file ({err}); {EXPECTED_NPY}") from None
    # an object array: read the header with numpy, the pickle after it with the restricted unpickler
    try:
        with path.open("rb") as f:
            version = np.lib.format.read_magic(f)
            header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            header(f)
            data = _ArrayOnlyUnpickler(f).load()
    except Exception as err:  # any failure of a hand-made or truncated pickle means the same here
        raise RecordingError(f"{path}: not a readable .npy file ({err}); {EXPECTED_NPY}") from None
    if not isinstance(data, np.ndarray):
        raise RecordingError(f"{path}: holds a {type(data).__name__}, not an array; {EXPECTED_NPY}")
    return data


def _indices(path: Path, where: str, value: object) -> np.ndarray:
    """A row's query or reference indices as int64; whole floats are accepted, anything else refused."""
    try:
        arr = np.atleast_1d(np.asarray(value)).ravel()
    except (TypeError, ValueError):
        arr = np.array([value], dtype=object)
    if len(arr) and (arr.dtype.kind not in "iuf" or (arr.dtype.kind == "f" and not np.all(np.isfinite(arr) & (arr == np.round(arr))))):
        raise RecordingError(f"{path}, {where}: {value!r} is not integer indices; expected integer indices, (query, [reference indices]) with whole numbers")
    return arr.astype(np.int64)


def _npy_rows(path: Path, n_query: int, n_ref: int) -> tuple[list[tuple[str, int, np.ndarray]], str]:
    data = _load_npy(path)
    if data.dtype == np.bool_:
        if data.shape != (n_query, n_ref):
            raise RecordingError(f"{path}: boolean matrix of shape {data.shape}; expected ({n_query}, {n_ref}) (query frames, reference frames)")
        return [(f"row {q}", q, np.flatnonzero(data[q])) for q in range(n_query)], "npy boolean matrix"
    if data.dtype != object or not (data.ndim == 1 or (data.ndim == 2 and data.shape[1] == 2)):
        raise RecordingError(f"{path}: {data.dtype} array of shape {data.shape}; {EXPECTED_NPY}")
    rows = []
    for k, row in enumerate(data):
        where = f"row {k}"
        try:
            query, refs = row
        except (TypeError, ValueError):
            raise RecordingError(f"{path}, {where}: {row!r} is not a pair; expected (query index, [reference indices])") from None
        q = _indices(path, where, query)
        if len(q) != 1:
            raise RecordingError(f"{path}, {where}: query {query!r} is not one index; expected (query index, [reference indices])")
        rows.append((where, int(q[0]), _indices(path, where, refs)))
    return rows, "npy rows"


def _csv_rows(path: Path) -> tuple[list[tuple[str, int, np.ndarray]], str]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise RecordingError(f"{path}: cannot be read as UTF-8 text ({err}); expected CSV rows query,references") from None
    rows, first = [], True
    for line, fields in enumerate(csv.reader(text.splitlines()), start=1):
        if not fields or not "".join(fields).strip() or fields[0].lstrip().startswith("#"):
            continue
        head = fields[0].strip()
        if first and not head.lstrip("+-").isdigit():  # a header line such as query,references
            first = False
            continue
        first = False
        if len(fields) > 2 and any(f.strip() for f in fields[2:]):
            raise RecordingError(f"{path}, line {line}: {len(fields)} fields; expected two, query,references (references separated by spaces or semicolons)")
        tokens = (fields[1] if len(fields) > 1 else "").replace(";", " ").split()
        try:
            rows.append((f"line {line}", int(head), np.array([int(t) for t in tokens], dtype=np.int64)))
        except ValueError:
            raise RecordingError(f"{path}, line {line}: {','.join(fields)!r} is not integer indices; expected integer indices, query,references such as 3,10 11 12") from None
    return rows, "csv rows"


def truth_file_lists(path: Path, n_query: int, n_ref: int, queries: str, references: str) -> tuple[list[np.ndarray | None], str]:
    """Per query frame, its sorted reference indices (None where the file names it not), and the
    file's layout. `queries` and `references` say what the indices count, for the messages (e.g.
    "frames in query/"). Every problem is one RecordingError naming the file and row or line."""
    if path.stat().st_size == 0:
        raise RecordingError(f"{path}: file is empty (0 bytes); expected ground truth, {EXPECTED_NPY} (.npy) or rows query,references (.csv)")
    rows, layout = _npy_rows(path, n_query, n_ref) if path.suffix.lower() == ".npy" else _csv_rows(path)
    if not rows:
        raise RecordingError(f"{path}: holds no rows; expected one row per query of the {n_query} {queries}")
    lists: list[np.ndarray | None] = [None] * n_query
    for where, q, refs in rows:
        if not 0 <= q < n_query:
            raise RecordingError(f"{path}, {where}: query index {q} is out of range; expected 0 to {n_query - 1} ({n_query} {queries})")
        if lists[q] is not None:
            raise RecordingError(f"{path}, {where}: query index {q} is repeated; expected one row per query")
        bad = refs[(refs < 0) | (refs >= n_ref)]
        if len(bad):
            raise RecordingError(f"{path}, {where}: reference index {bad[0]} is out of range; expected 0 to {n_ref - 1} ({n_ref} {references})")
        lists[q] = np.unique(refs)
    return lists, layout


def read_truth(path: Path, n_query: int, n_ref: int, query_folder: Path, reference_folder: Path) -> Truth:
    """The truth file of a benchmark whose query folder has `n_query` frames and reference folder
    `n_ref` (indices count frames in natural order from 0)."""
    lists, layout = truth_file_lists(path, n_query, n_ref, f"frames in {query_folder}", f"frames in {reference_folder}")
    width = max(1, max((len(t) for t in lists if t is not None), default=0))
    padded = np.full((n_query, width), PAD, np.int64)
    for q, refs in enumerate(lists):
        if refs is not None:
            padded[q, : len(refs)] = refs
    return Truth(padded, layout, sum(1 for t in lists if t is not None and len(t)))


def truth_lists(rows: np.ndarray) -> list[np.ndarray]:
    """The `truth` field back as one sorted int64 array of reference indices per query."""
    return [row[row != PAD] for row in np.asarray(rows, np.int64)]


# Query blocks for the pose truth: a (block, n_ref) float64 distance block stays near 32 MiB.
_POSE_BLOCK_CELLS = 4_000_000


def truth_from_poses(
    query_xy: np.ndarray,
    query_yaw_deg: np.ndarray,
    ref_xy: np.ndarray,
    ref_yaw_deg: np.ndarray,
    *,
    metres: float,
    degrees: float,
) -> list[np.ndarray]:
    """Learnt frames within ``metres`` (Euclidean, inclusive) and ``degrees`` of heading.

    The heading difference is wrapped to [-180, 180] first, so 179 and -179 degrees are 2 apart;
    ``degrees >= 180`` ignores the heading.
    """
    qxy = np.asarray(query_xy, dtype=np.float64)
    rxy = np.asarray(ref_xy, dtype=np.float64)
    qyaw = np.asarray(query_yaw_deg, dtype=np.float64).ravel()
    ryaw = np.asarray(ref_yaw_deg, dtype=np.float64).ravel()
    if qxy.ndim != 2 or qxy.shape[1] != 2 or rxy.ndim != 2 or rxy.shape[1] != 2:
        raise ValueError(f"positions must be (n, 2) arrays, got {qxy.shape} and {rxy.shape}")
    if len(qyaw) != len(qxy) or len(ryaw) != len(rxy):
        raise ValueError("each position needs one heading")
    if not (metres >= 0 and degrees >= 0):
        raise ValueError(f"metres and degrees must be >= 0, got {metres} and {degrees}")
    truth: list[np.ndarray] = []
    block = max(1, _POSE_BLOCK_CELLS // max(1, len(rxy)))
    for start in range(0, len(qxy), block):
        stop = min(start + block, len(qxy))
        d2 = ((qxy[start:stop, None, :] - rxy[None, :, :]) ** 2).sum(axis=2)
        dyaw = (qyaw[start:stop, None] - ryaw[None, :] + 180.0) % 360.0 - 180.0
        near = (d2 <= metres * metres) & (np.abs(dyaw) <= degrees)
        truth.extend(np.flatnonzero(row).astype(np.int64) for row in near)
    return truth
