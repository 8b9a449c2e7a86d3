"""Result files: one JSON per case (resolved case, hashes, versions, metrics, timings) plus an
`.npz` side file for arrays, written together and atomically; and reading them back for reports.

A result file carries its own SHA-256 (`checksum`, over the file as written without that key) and
the side file's (`arrays_sha256`), and is written in one canonical form, so a file that was
truncated, had a byte changed, or lost or swapped its side file is refused with one line, never
read as if it were whole.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sdmtool.atomic import cannot_write, write_together
from sdmtool.errors import ResultsError

if TYPE_CHECKING:
    from sdmtool.recipe.model import Case

RESULT_SCHEMA = 2  # 2: checksums of the file and of its side file
_VERSIONED = ("sdmtool", "numpy", "numba", "rosbags", "mcap", "opencv-python-headless")


def result_digest(case: Case, dataset_sha: str | None) -> str:
    """A result's hash (the runner names result files by it; export checks them with it): its resolved case and the content of the dataset it ran on."""
    return hashlib.sha256(f"{case.digest()}:{dataset_sha}".encode()).hexdigest()


def package_versions() -> dict[str, str]:
    found = {}
    for name in _VERSIONED:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "not installed"
    return found


@dataclass
class CaseResult:
    """A finished (or failed) case as stored on disk."""

    record: dict[str, Any]
    path: Path
    _arrays: dict[str, np.ndarray] | None = field(default=None, init=False, repr=False)

    @property
    def name(self) -> str:
        return self.record["case"]["name"]

    @property
    def metrics(self) -> dict[str, Any]:
        return self.record.get("metrics", {})

    @property
    def failed(self) -> bool:
        return self.record.get("status") != "ok"

    def arrays(self) -> dict[str, np.ndarray]:
        """The case's side-file arrays, read once (several figures use the same result) and
        checked against the hash the result file holds."""
        if self._arrays is None:
            self._arrays = read_arrays(self.path, self.record)
        return self._arrays


def result_path(out_dir: Path, recipe: str, case_name: str) -> Path:
    return out_dir / recipe / f"{case_name}.json"


def _canonical(record: dict[str, Any]) -> bytes:
    return json.dumps(record, indent=2, sort_keys=True, default=_jsonable).encode()


def _checksum(record: dict[str, Any]) -> str:
    return hashlib.sha256(_canonical({k: v for k, v in record.items() if k != "checksum"})).hexdigest()


def encode_result(record: dict[str, Any], arrays_sha256: str | None = None) -> bytes:
    """The bytes of a result file for `record` (schema and checksums added)."""
    # One round trip through JSON first, so what is hashed is what a reader parses back.
    plain = json.loads(_canonical({**record, "schema": RESULT_SCHEMA, "arrays_sha256": arrays_sha256}))
    plain.pop("checksum", None)
    return _canonical({**plain, "checksum": _checksum(plain)})


def write_result(path: Path, record: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """The side file and the JSON are staged in full before either replaces its predecessor, so a
    failed write leaves the previous result whole; a JSON never pairs with another run's arrays."""
    side = path.with_suffix(".npz")
    files = []
    digest = None
    if arrays:
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)
        files.append((side, buffer.getvalue()))
        digest = hashlib.sha256(files[0][1]).hexdigest()
    files.append((path, encode_result(record, digest)))
    try:
        write_together(files)
        if not arrays:
            side.unlink(missing_ok=True)  # never leave an earlier run's arrays beside this result
    except OSError as exc:
        raise ResultsError(cannot_write(path, exc)) from None


def read_result(path: Path) -> dict[str, Any]:
    """The record of the result file at `path`, checked whole; ResultsError (one line) otherwise."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ResultsError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    try:
        record = json.loads(raw)
    except (ValueError, RecursionError):
        raise ResultsError(f"{path}: not a readable result file (not JSON: truncated or damaged); rerun its recipe") from None
    if not isinstance(record, dict) or "case" not in record or not isinstance(record.get("schema"), int):
        raise ResultsError(f"{path}: not an sdmtool result (expected schema {RESULT_SCHEMA} with a 'case')")
    if record["schema"] != RESULT_SCHEMA:
        raise ResultsError(f"{path}: result schema {record['schema']}, expected {RESULT_SCHEMA} (written by another sdmtool version); rerun its recipe")
    if record.get("checksum") != _checksum(record) or _canonical(record) != raw:
        raise ResultsError(f"{path}: damaged result file (its checksum does not match its content); rerun its recipe")
    case = record["case"]
    if not isinstance(case, dict) or not isinstance(case.get("name"), str) or not isinstance(case.get("recipe"), str):
        raise ResultsError(f"{path}: not an sdmtool result (its 'case' lacks a name or recipe)")
    return record


def read_arrays(path: Path, record: dict[str, Any]) -> dict[str, np.ndarray]:
    """The side-file arrays of the result at `path`, checked against the record's hash."""
    expected = record.get("arrays_sha256")
    if expected is None:
        return {}
    side = path.with_suffix(".npz")
    try:
        raw = side.read_bytes()
    except OSError as exc:
        raise ResultsError(f"{side}: the arrays of {path.name} cannot be read ({exc.strerror or exc}); rerun its recipe") from None
    if hashlib.sha256(raw).hexdigest() != expected:
        raise ResultsError(f"{side}: damaged or foreign arrays file (its hash does not match {path.name}); rerun its recipe")
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ResultsError(f"{side}: unreadable arrays ({exc}); rerun its recipe") from None


def finished_digest(path: Path) -> str | None:
    """The hash of a successful, whole result at `path` (arrays included), or None if there is none."""
    try:
        record = read_result(path)
        if record.get("status") != "ok":
            return None
        read_arrays(path, record)
    except ResultsError:
        return None
    return record.get("hash")


def load_results(paths: list[str | Path]) -> list[CaseResult]:
    """Every result JSON under the given files or folders, sorted by case name."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(p.rglob("*.json"))
        elif p.is_file():
            files.append(p)
        else:
            raise ResultsError(f"{p}: no such results file or folder")
    results = [CaseResult(read_result(f), f) for f in files]
    if not results:
        raise ResultsError(f"no result files found under {', '.join(map(str, paths))}")
    return sorted(results, key=lambda r: (r.record["case"]["recipe"], r.name))


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in a result")
