"""Reports: Table IV beside the paper's, the findings it supports, the theory check, and figures."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from sdmtool.atomic import atomic_write_bytes
from sdmtool.errors import ResultsError, UsageError
from sdmtool.results.files import CaseResult, load_results

FORMATS = ("md", "csv", "tex")


def theory_table(results: list[CaseResult]) -> pd.DataFrame:
    rows = [row for r in results if not r.failed and r.metrics.get("domain") == "theory" for row in r.metrics["activation"]]
    return pd.DataFrame(rows)


def build_report(paths: list[str | Path], out_dir: Path | None, formats: list[str], *, plots: bool = True,
                 force: bool = False, progress: bool = True) -> tuple[list[Path], list[str]]:
    """Read result files, write the tables in each format and (optionally) the figures into
    `out_dir` (None: `reports/<recipe>`), swapped in whole at the end (report/folder.py); a folder
    holding the report of other recipes needs `force`.

    Returns the files written and the names of failed cases that were left out.
    """
    from sdmtool.report.drive import drive_results
    from sdmtool.report.family import family_table, is_family
    from sdmtool.report.folder import default_folder, final_paths, staged_folder
    from sdmtool.report.tables import results_table

    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise UsageError(f"--format: unknown format(s) {', '.join(unknown)}; expected some of {', '.join(FORMATS)}")
    results = load_results(paths)
    # The SDM family's cases have a table of their own (several designs share a Table IV key).
    family = [r for r in results if is_family(r)]
    results = [r for r in results if not is_family(r)]
    ours, theory, drives = results_table(results), theory_table(results), drive_results(results)
    # A theory case counts without the activation check too (checks = ["sequence"] has no activation rows).
    theory_cases = any(not r.failed and r.metrics.get("domain") == "theory" for r in results)
    if ours.empty and not theory_cases and not drives and family_table(family).empty:  # checked before anything is written
        raise ResultsError("the results hold no successful navigation, manipulation, drive or theory case to report")
    recipes = sorted({r.record["case"]["recipe"] for r in results + family})
    folder = default_folder(recipes) if out_dir is None else out_dir
    with staged_folder(folder, recipes, force=force) as staging:
        written = _write_report(results, family, ours, theory, drives, staging, formats, plots, progress)
        written = final_paths(written, staging, folder)
    return written, [r.name for r in results + family if r.failed]


def _write_report(results: list[CaseResult], family: list[CaseResult], ours: pd.DataFrame, theory: pd.DataFrame, drives: list[CaseResult],
                  out_dir: Path, formats: list[str], plots: bool, progress: bool = True) -> list[Path]:
    from tqdm import tqdm

    from sdmtool.report.drive import write_drive_report
    from sdmtool.report.family import write_family_report, write_theory_report
    from sdmtool.report.localisation import write_localisation_report
    from sdmtool.report.tables import (
        noisy_readings_table,
        not_in_memory_table,
        write_tables,
        write_transitions,
    )
    from sdmtool.report.trajectories import write_trajectory_report

    # Figures take most of the time: a bar over the parts, on a terminal only (disable=None).
    parts = tqdm(total=5, desc="report", unit="part", disable=None if progress else True, leave=False)
    written: list[Path] = []
    if not ours.empty:
        extra = {"not_in_memory": not_in_memory_table(results),
                 "manipulation_noisy_readings": noisy_readings_table(results)}
        written += write_tables(ours, out_dir, formats, extra)
    parts.update()
    written += write_transitions(out_dir, formats)
    if not theory.empty:
        path = out_dir / "theory_activation.csv"
        atomic_write_bytes(path, theory.to_csv(index=False, float_format="%.6g").encode())
        written.append(path)
    # Figures unless the call or every reported recipe turns them off (`report.plots = false`).
    plots = plots and any(r.record["case"].get("report", {}).get("plots", True) for r in results if not r.failed)
    written += write_theory_report(results, out_dir, formats, plots=plots)
    written += write_family_report(family, out_dir, formats)
    parts.update()
    if drives:
        written += write_drive_report(drives, out_dir, formats, plots=plots)
    written += write_localisation_report(results, out_dir, formats, plots=plots)
    written += write_trajectory_report(results, out_dir, formats, plots=plots)
    parts.update()
    if plots:
        from sdmtool.report.plots import write_figures, write_table1_figure

        written += write_figures(results, out_dir)
        parts.update()
        written += write_table1_figure(out_dir)
    parts.close()
    return written
