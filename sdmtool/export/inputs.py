"""What an export reads: a result file, its side file of arrays and the dataset the case ran on,
each checked before anything is written.

The images are not in the result (they would multiply its size): the test views, the learnt views
and the frames' times come from the dataset, which must be the one the case ran on (its content
sha256 is in the result). A result is refused, with one line naming the file, when it has no side
file, or no longer agrees with itself: its hash does not match its case and dataset, or
its metrics disagree with its arrays (edited by hand, or written by an older sdmtool).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from sdmtool.dataset import Dataset, Sequence, load_dataset
from sdmtool.errors import ResultsError
from sdmtool.recipe.model import Case
from sdmtool.results.files import CaseResult

RERUN = "rerun its recipe"


@dataclass(frozen=True)
class ExportInput:
    """A finished case ready to export: its result record, arrays and dataset, all checked."""

    path: Path
    record: dict[str, Any]
    arrays: dict[str, np.ndarray]
    dataset: Dataset

    @property
    def protocol(self) -> str:
        return self.record["case"]["protocol"]["name"]

    @property
    def metrics(self) -> dict[str, Any]:
        return self.record["metrics"]

    def fail(self, what: str) -> ResultsError:
        return ResultsError(f"{self.path}: {what}; {RERUN}")

    def array(self, key: str, shape: tuple[int | None, ...]) -> np.ndarray:
        """The side file's array `key`, of `shape` (None: any length on that axis)."""
        if key not in self.arrays:
            raise self.fail(f"its arrays lack {key!r} (written by an older sdmtool, or edited)")
        arr = self.arrays[key]
        if arr.ndim != len(shape) or any(want is not None and have != want for have, want in zip(arr.shape, shape, strict=True)):
            expected = "(" + ", ".join("any" if n is None else str(n) for n in shape) + ")"
            raise self.fail(f"array {key!r} has shape {arr.shape}, expected {expected}")
        return arr

    def agree(self, what: str, stored: Any, computed: Any) -> None:
        """A metric must equal what its arrays give; otherwise the file was edited."""
        if stored != computed:
            raise self.fail(f"{what} is {stored!r} but its arrays give {computed!r} (edited by hand?)")

    def metric(self, path: str, container: dict[str, Any] | None = None) -> Any:
        """A metric (or a field of `container`, for per-run entries) that must be present."""
        source = self.metrics if container is None else container
        if not isinstance(source, dict) or path not in source:
            raise self.fail(f"metrics lack {path!r} (edited by hand?)")
        return source[path]

    def sequence(self, label: str) -> Sequence:
        for seq in self.dataset.sequences:
            if seq.label == label:
                return seq
        raise self.fail(f"run {label!r} is not in the dataset {self.dataset.path}")


def read_input(result: CaseResult, datasets: dict[str, tuple[Dataset, str]]) -> ExportInput:
    """Check one finished result and load what its export needs; `datasets` caches (dataset, content
    sha256) by path, so cases on one dataset read it once."""
    from sdmtool.results.files import result_digest  # the runner's own formula for a result's hash

    path, record = result.path, result.record
    side = path.with_suffix(".npz")
    if not side.is_file():
        raise ResultsError(f"{side}: missing; the arrays beside {path.name} are needed to export it; {RERUN}")
    try:
        case = Case.model_validate(record["case"])
        dataset_sha = record["dataset"]["sha256"]
        dataset_path = record["dataset"]["path"]
        if not isinstance(record.get("metrics"), dict):
            raise KeyError("metrics")
    except (ValidationError, KeyError, TypeError) as exc:
        raise ResultsError(f"{path}: not a whole result (its {_first_problem(exc)} is missing or invalid); {RERUN}") from None
    if record.get("hash") != result_digest(case, dataset_sha):
        raise ResultsError(f"{path}: edited since it was written (its hash does not match its case and dataset); {RERUN}")
    try:
        arrays = result.arrays()
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ResultsError(f"{side}: unreadable arrays ({exc}); {RERUN}") from None
    if dataset_path not in datasets:
        loaded = load_dataset(dataset_path)
        datasets[dataset_path] = (loaded, loaded.manifest["content_sha256"])  # verified by load_dataset
    dataset, sha = datasets[dataset_path]
    if sha != dataset_sha:
        raise ResultsError(
            f"{path}: its dataset {dataset_path} changed since the case ran "
            f"(sha256 {sha[:12]}, expected {dataset_sha[:12]}); {RERUN} on the dataset as it is now"
        )
    return ExportInput(path, record, arrays, dataset)


def _first_problem(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        first = exc.errors()[0]
        return "case." + ".".join(str(p) for p in first["loc"])
    return str(exc).strip("'") if isinstance(exc, KeyError) else "content"
