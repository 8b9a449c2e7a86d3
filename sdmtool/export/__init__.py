"""Results -> MCAP files that Foxglove opens with no set-up (`sdmtool export`).

Reads result files, their side files and the datasets the cases ran on; never memories. One MCAP
file per case: the protocol's frames or steps as Foxglove messages (`replay`, `closed_loop`,
`drive`), the case's recipe, hashes and versions as metadata. Every input is checked and every
target named before the first file is written, so a bad result leaves nothing on disk.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

from sdmtool import __version__
from sdmtool.errors import ResultsError, UsageError
from sdmtool.export.closed_loop import closed_loop
from sdmtool.export.drive import drive
from sdmtool.export.inputs import ExportInput, read_input
from sdmtool.export.replay import replay
from sdmtool.export.writer import write_mcap
from sdmtool.results.files import CaseResult, load_results

EXPORTERS: dict[str, Callable[[ExportInput], Any]] = {
    "navigation-replay": replay,
    "manipulation-closed-loop": closed_loop,
    "navigation-closed-loop": drive,
}


@dataclass
class ExportSummary:
    written: list[Path] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # "path: why", for results found in a folder


def export_results(paths: list[str | Path], out: Path | str, *, force: bool = False) -> ExportSummary:
    """Export every result under `paths` (files or folders). `out` ending in .mcap is the file of
    the one result; otherwise a folder, one file per case at OUT/<recipe>/<case>.mcap. A failed or
    theory result named on its own is an error; one found in a folder is skipped and listed."""
    out = Path(out)
    named = {Path(p).resolve() for p in paths if Path(p).is_file()}
    summary = ExportSummary()
    datasets: dict = {}
    planned = []
    for result in load_results(list(paths)):
        why = _not_exportable(result)
        if why is not None:
            if result.path.resolve() in named:
                raise ResultsError(f"{result.path}: {why}")
            summary.skipped.append(f"{result.path}: {why}")
            continue
        inp = read_input(result, datasets)
        planned.append((inp, EXPORTERS[inp.protocol](inp)))
    if not planned:
        raise ResultsError(f"nothing to export under {', '.join(map(str, paths))}: expected results of {', '.join(EXPORTERS)}")
    targets = _targets([inp for inp, _ in planned], out)
    for target in targets:
        if target.exists() and not force:
            raise ResultsError(f"{target} exists already; refusing to overwrite it (use --force)")
    from tqdm import tqdm

    # a progress bar on a terminal only (disable=None): pipes and tests see the file list alone
    for (inp, export), target in tqdm(list(zip(planned, targets, strict=True)), desc="export", unit="file", disable=None, leave=False):
        write_mcap(target, export.messages(), metadata(inp.record))
        summary.written.append(target)
    return summary


def _not_exportable(result: CaseResult) -> str | None:
    if result.failed:
        return f"the case failed ({result.record.get('error', 'no error recorded')}); nothing to export; rerun its recipe"
    protocol = result.record["case"].get("protocol", {}).get("name")
    if protocol not in EXPORTERS:
        return f"protocol {protocol!r} has no frames or steps to export; expected one of {', '.join(EXPORTERS)}"
    return None


def _targets(inputs: list[ExportInput], out: Path) -> list[Path]:
    if out.suffix == ".mcap":
        if len(inputs) != 1:
            raise UsageError(f"{out}: one .mcap file holds one result, and there are {len(inputs)} to export; give a folder instead")
        return [out]
    targets = [out / i.record["case"]["recipe"] / f"{i.record['case']['name']}.mcap" for i in inputs]
    seen: dict[Path, Path] = {}
    for target, inp in zip(targets, inputs, strict=True):
        if target in seen:
            raise UsageError(f"{seen[target]} and {inp.path} would both be exported to {target}; export them one at a time")
        seen[target] = inp.path
    return targets


def metadata(record: dict[str, Any]) -> dict[str, dict[str, str]]:
    """The MCAP metadata records: the case (recipe, name, hashes, the resolved case and its
    metrics as JSON), the package versions it ran with, and what exported it."""
    case = record["case"]
    return {
        "sdmtool.case": {
            "recipe": case["recipe"],
            "case": case["name"],
            "protocol": case["protocol"]["name"],
            "hash": record["hash"],
            "dataset_path": str(record["dataset"]["path"]),
            "dataset_sha256": str(record["dataset"]["sha256"]),
            "case_json": json.dumps(case, sort_keys=True),
            "metrics_json": json.dumps(record["metrics"], sort_keys=True),
        },
        "sdmtool.versions": {name: str(v) for name, v in sorted(record.get("versions", {}).items())},
        "sdmtool.export": {"sdmtool": __version__, "foxglove-schemas-protobuf": version("foxglove-schemas-protobuf")},
    }
