"""Table-IV-style tables: our results beside the paper's, the paper's findings (`findings.py`) and
how close each cell comes (`agreement.py`).

Each recipe's rows go to the table its `report.table` names (`table4` by default; the hard test
runs' recipe writes `robustness`).
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from sdmtool.paper.reference import KEY, METRICS, PAPER_MODE, paper_table4
from sdmtool.report.agreement import agreement_cells, agreement_summary
from sdmtool.report.findings import NO_WINNER, count_holding, findings, within_noise
from sdmtool.report.labels import by_label, natural_key, report_label
from sdmtool.results.files import CaseResult
from sdmtool.results.memory_warnings import case_notes

_ORDER = {"manipulation": 0, "navigation": 1}


def main_table(result: CaseResult) -> str:
    """The stem of the main table a result's rows go to: its recipe's `report.table`."""
    return result.record["case"].get("report", {}).get("table", "table4")


def results_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per successful navigation or manipulation case, keyed like Table IV."""
    rows = []
    for r in results:
        m = r.metrics
        if r.failed or m.get("domain") not in _ORDER:
            continue
        case = r.record["case"]
        encoding = case["encoding"]["name"]
        rows.append(
            {
                "table": main_table(r),
                "recipe": report_label(case),
                "domain": m["domain"],
                "mode": PAPER_MODE.get(encoding, encoding),
                "copies": int(case["memory"]["copies"]),
                "case": r.name,
                "paper": bool(case.get("report", {}).get("paper", True)),
                **{k: m[k] for k in METRICS},
                "access_radius": _radius_text(m),
                "radius_value": float(m["radius"]),
                "vector_bits": int(m["vector_bits"]),
                "hard_locations": m.get("hard_locations"),
                "reads_from_nearest": m.get("frames_read_from_nearest"),
                "did_not_finish": m.get("did_not_finish"),
                "starts_reached_end": _starts_text(m),
                "notes": (*case_notes(m), *_arm_note(case, m)),  # one bullet each (_render_table4); cells: _note_cells
                # What the findings' margins resample: the distance queries and the runs' errors.
                "reads": r.arrays().get("query_distances"),
                "errors_per_run": m.get("errors_per_run"),
            }
        )
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    table = table.sort_values(["recipe", "domain", "copies", "mode", "radius_value"], key=_sort_key)
    return table.drop(columns="radius_value").reset_index(drop=True)


def _starts_text(metrics: dict) -> str:
    """Manipulation: how many of the extra start positions reached the end, naming those that stalled."""
    if metrics.get("domain") != "manipulation" or not metrics.get("starts"):
        return "-"
    stalled = metrics.get("starts_stalled", [])
    text = f"{metrics['starts_finished']} of {metrics['starts']}"
    return text + (f" (stalled: {', '.join(stalled)})" if stalled else "")


def _arm_note(case: dict, metrics: dict) -> list[str]:
    """A manipulation row on another arm than the paper's: its paper column is the PA10's."""
    layout = case.get("layout") or {}
    if metrics.get("domain") != "manipulation" or layout.get("preset") != "manipulation":
        return []
    joints, pose = len(layout.get("joints") or ()), layout.get("pose") is not False
    if joints in (0, 6) and pose:
        return []
    return [f"the paper's column is the PA10's (6 joints + tool pose); this arm has {joints} joints"
            + ("" if pose else ", no tool pose") + "."]


def _sort_key(column: pd.Series) -> pd.Series:
    if column.name == "domain":
        return column.map(_ORDER)
    if column.name == "recipe":
        return column.map(natural_key)
    return column


def _radius_text(metrics: dict) -> str:
    radius = _num(round(float(metrics["radius"]), 1))
    return f"dyn ({radius})" if metrics.get("radius_kind") == "dynamic" else radius


def comparison_table(ours: pd.DataFrame, found: pd.DataFrame) -> pd.DataFrame:
    """Our rows with the paper's figures beside them (`paper_<metric>`) where the paper has the row,
    and per row which of the paper's findings (`found`, from `findings(ours)`) involving it hold."""
    paper = paper_table4().add_prefix("paper_")
    merged = ours.merge(paper, left_on=KEY, right_index=True, how="left")
    merged["findings_hold"] = [_row_findings(row, found) for _, row in merged.iterrows()]
    return merged


def _row_findings(row: pd.Series, found: pd.DataFrame) -> str:
    """E.g. '3/4' or '2/3 (not: most prediction errors)' for the findings with a winner in the paper
    that this row takes part in."""
    mine = found[
        (found["recipe"] == row["recipe"])
        & (found["domain"] == row["domain"])
        & (found["holds"] != NO_WINNER)
        & ((found["copies"] == row["copies"]) | found["finding"].str.endswith(f"({row['mode']})"))
    ]
    if mine.empty:
        return "-"
    failed = [f.split(" (")[0] for f in mine.loc[mine["holds"] == "no", "finding"]]
    text = f"{len(mine) - len(failed)}/{len(mine)}"
    return text + (f" (not: {'; '.join(failed)})" if failed else "")


def not_in_memory_table(results: list[CaseResult]) -> pd.DataFrame:
    """Navigation runs along another path: their closest distance against the test runs'."""
    rows = []
    for r in results:
        if r.failed or r.metrics.get("domain") != "navigation":
            continue
        case = r.record["case"]
        for other in r.metrics.get("not_in_memory", []):
            rows.append(
                {
                    "mode": PAPER_MODE.get(case["encoding"]["name"], case["encoding"]["name"]),
                    "copies": case["memory"]["copies"],
                    "run": other["run"],
                    "dist_closest_test_runs": round(r.metrics["dist_closest"], 2),
                    "dist_closest_other_path": round(other["dist_closest"], 2),
                    "ratio": round(other["vs_test_runs"], 3) if other["vs_test_runs"] is not None else None,
                }
            )
    return pd.DataFrame(rows)


def noisy_readings_table(results: list[CaseResult]) -> pd.DataFrame:
    """Manipulation: the distance statistics over the test runs' own readings, each presented on
    its own (a second table beside Table IV's, which is over closed-loop predictions)."""
    rows = []
    for r in results:
        readings = r.metrics.get("noisy_readings") if not r.failed else None
        if r.metrics.get("domain") != "manipulation" or not readings:
            continue
        case = r.record["case"]
        rows.append({"recipe": report_label(case), "mode": PAPER_MODE.get(case["encoding"]["name"], case["encoding"]["name"]),
                     "copies": case["memory"]["copies"], **{k: round(readings[k], 2) for k in METRICS if k in readings},
                     "queries": readings["queries"]})
    return pd.DataFrame(rows).sort_values(["recipe", "copies", "mode"], key=_sort_key).reset_index(drop=True) if rows else pd.DataFrame()


# The 8-bit optimised ordering is a seeded 3,000-step hill climb (encoding.codes.optimised_table(8)),
# compiled by numba: loading numba and the compiled climb took 1.1 s of a 6-case report's 5.9 s, for a
# count no result changes. The report prints the count that climb gives;
# tests/test_report_speed.py runs the climb and holds this number to it.
OPTIMISED_8BIT_TRANSITIONS = 9227


def transitions_table() -> pd.DataFrame:
    """Undesirable transitions (paper Table I definition) of each integer code, for 3- and 8-bit values.

    The paper states 9 for 3-bit natural binary; its own definition counts 8 (see docs/encoding.md).
    """
    from sdmtool.encoding.transitions import TABLE_CODES, table_one

    rows = []
    for bits in (3, 8):
        for code in TABLE_CODES:
            paper = 9 if (code, bits) == ("nbc", 3) else None
            count = OPTIMISED_8BIT_TRANSITIONS if (code, bits) == ("optimised", 8) else table_one(code, bits)[1]
            rows.append({"code": code, "bits": bits, "undesirable_transitions": count, "paper": paper})
    return pd.DataFrame(rows)


def write_transitions(out_dir: Path, formats: list[str]) -> list[Path]:
    from sdmtool.atomic import atomic_write_bytes

    frame = transitions_table()
    # Cells the paper leaves empty print as "-" (pandas' own text for a missing value varies by version).
    frame["paper"] = [_num(v) for v in frame["paper"]]
    written = []
    for fmt in formats:
        path = out_dir / f"table1_transitions.{fmt}"
        atomic_write_bytes(path, _render_plain(frame.astype(str), fmt).encode())
        written.append(path)
    return written


def write_tables(ours: pd.DataFrame, out_dir: Path, formats: list[str], extra: dict[str, pd.DataFrame] | None = None) -> list[Path]:
    """Write each recipe's main table beside the paper's (`<report.table>.<fmt>`), the findings with
    the agreement figure, and any `extra` tables (stem -> frame), in each format; return the files."""
    from sdmtool.atomic import atomic_write_bytes

    # A recipe of the user's own route (report.paper = false) gets its own figures, never the
    # paper's Table IV, findings or agreement, which describe another robot's route.
    own = _note_cells(ours[~ours["paper"]].drop(columns=["paper", "reads", "errors_per_run"]))
    ours = ours[ours["paper"]].drop(columns="paper").reset_index(drop=True)
    # Its table keeps a name of its own, never the paper's "table4".
    tables = [("results" if stem == "table4" else stem, rows.drop(columns="table"), _render_plain)
              for stem, rows in own.groupby("table", sort=True)]
    cells = pd.DataFrame()
    if not ours.empty:
        found = findings(ours)
        comparison = comparison_table(ours, found)
        cells = agreement_cells(comparison)
        shown = comparison.drop(columns=["reads", "errors_per_run"], errors="ignore")
        tables += [(stem, rows.drop(columns="table"), _render_table4) for stem, rows in shown.groupby("table", sort=True)]
        tables += [("findings", (found, cells), _render_findings)]
    tables += [(stem, frame, _render_plain) for stem, frame in (extra or {}).items() if not frame.empty]
    written = []
    for fmt in formats:
        for stem, frame, render in tables:
            path = out_dir / f"{stem}.{fmt}"
            atomic_write_bytes(path, render(frame, fmt).encode())
            written.append(path)
        if not cells.empty:
            path = out_dir / f"agreement.{fmt}"
            atomic_write_bytes(path, _render_plain(cells, fmt).encode())
            written.append(path)
    return written


def findings_headline(found: pd.DataFrame) -> str:
    """E.g. '11 of 13 findings with a winner in the paper hold (1 with no winner is not counted)'."""
    holding, counted = count_holding(found)
    ties = int((found["holds"] == NO_WINNER).sum())
    text = f"{holding} of {counted} findings with a winner in the paper hold"
    return text + (f" ({ties} with no winner in the paper {'is' if ties == 1 else 'are'} listed, not counted)" if ties else "")


def _render_findings(parts: tuple[pd.DataFrame, pd.DataFrame], fmt: str) -> str:
    """findings.md: the findings per recipe with a headline count, then the agreement section.
    CSV and LaTeX: the findings table alone (agreement.csv holds the cells)."""
    found, cells = parts
    if fmt != "md":
        return _render_plain(found, fmt)
    lines = ["# The paper's findings in our results", "",
             "Margins in percent: the paper's between its first and its second; ours between the paper's first and "
             "the best of our others (negative where ours puts another first), with a seeded bootstrap 95 % interval "
             "over the test reads (distance queries; the runs for the errors). The verdict is the strict count.", ""]
    for recipe, group in by_label(found):
        lines += [f"## {recipe}: {findings_headline(group)}", "", _markdown(COLUMNS_SHOWN, group[COLUMNS_SHOWN].astype(str).values.tolist())]
        lines += [f"- not held, within the noise: {r.finding}, {r.domain}, copies {r.copies}: the paper's {r.paper} leads by "
                  f"{r.paper_margin_pct} %, ours {r.our_margin_pct} % with 95 % interval {r.our_margin_ci95}, which spans 0"
                  for r in within_noise(group).itertuples()]
        lines += [""] if lines[-1] else []
    if not cells.empty:
        lines += ["# Agreement with the paper's Table IV", "",
                  "Per numeric cell the factor max(ours / paper, paper / ours): 1 is exact; both zero counts 1, one zero "
                  "infinity. Median per domain and overall, and the cells within 2x, over the predicted cells; the cells "
                  "a calibration fitted (`make calibrate`, docs/simulation.md) are counted apart.", ""]
        summary = agreement_summary(cells)
        for recipe, group in by_label(summary):
            lines += [f"## {recipe}", "", _markdown(
                ["domain", "predicted cells", "median factor", "within 2x", "fitted cells"],
                [[r.domain, str(r.cells), f"{r.median_factor:.2f}", f"{r.within_2x} of {r.cells}", str(r.fitted)] for r in group.itertuples()]), ""]
            wide = cells[cells["recipe"] == recipe].pivot_table(index=["domain", "mode", "copies"], columns="metric", values="factor", sort=True)
            wide = wide[[m for m in METRICS if m in wide.columns]].reset_index()
            lines += [_markdown(["domain", "mode", "copies"] + [_HEADERS[m] for m in METRICS if m in wide.columns],
                                [[r["domain"], r["mode"], str(r["copies"])] + [f"{r[m]:.2f}" for m in METRICS if m in wide.columns] for _, r in wide.iterrows()]), ""]
    return "\n".join(lines).rstrip() + "\n"


COLUMNS_SHOWN = ["finding", "domain", "copies", "paper", "ours", "holds", "paper_margin_pct", "our_margin_pct", "our_margin_ci95"]


def _render_plain(frame: pd.DataFrame, fmt: str) -> str:
    if fmt == "csv":
        return frame.to_csv(index=False)
    if fmt == "md":
        return _markdown(list(frame.columns), frame.astype(str).values.tolist())
    return frame.to_latex(index=False)


_HEADERS = {
    "dist_closest": "Dist. to closest HL",
    "dist_second": "Dist. to 2nd closest HL",
    "inc_second_pct": "Inc. %",
    "dist_mean_all": "Aver. dist. to all HLs",
    "inc_mean_pct": "Inc. %",
    "errors": "Errors",
}


def _note_cells(frame: pd.DataFrame) -> pd.DataFrame:
    """The frame with each row's notes in one table cell, separated by "; "."""
    return frame.assign(notes=frame["notes"].map("; ".join)) if "notes" in frame else frame


def _render_table4(frame: pd.DataFrame, fmt: str) -> str:
    if fmt == "csv":
        return _note_cells(frame).to_csv(index=False, float_format="%.6g")
    header = ["Recipe", "Domain", "Mode", "Copies"] + [_HEADERS[m] + " (ours / paper)" for m in METRICS] + ["Radius (ours / paper)", "Vector bits (ours / paper)", "Hard locations", "Reads from nearest", "Did not reach the end", "Starts that reached the end", "Paper's findings hold"]
    body = []
    for _, row in frame.iterrows():
        cells = [row["recipe"], row["domain"], row["mode"], str(row["copies"])]
        cells += [f"{_num(row[m])} / {_num(row.get('paper_' + m))}" for m in METRICS]
        cells.append(f"{row['access_radius']} / {_num(row.get('paper_access_radius'))}")
        cells.append(f"{row['vector_bits']} / {_num(row.get('paper_vector_bits'))}")
        cells += [_num(row["hard_locations"]), _num(row["reads_from_nearest"]), _num(row["did_not_finish"]),
                  row.get("starts_reached_end", "-"), row["findings_hold"]]
        body.append(cells)
    if fmt != "md":
        return pd.DataFrame(body, columns=header).to_latex(index=False)
    notes = [_note_bullets(f"{row['recipe']} {row['domain']} {row['mode']} {row['copies']}", row["notes"]) for _, row in frame.iterrows() if row["notes"]]
    return _markdown(header, body) + ("\nNotes:\n\n" + "\n".join(notes) + "\n" if notes else "")


def _note_bullets(row: str, notes: tuple[str, ...]) -> str:
    """A row's notes, one bullet each: on the row's own line where it has one, else beneath it."""
    if len(notes) == 1:
        return f"- {row}: {notes[0]}"
    return "\n".join([f"- {row}:", *(f"  - {note}" for note in notes)])


def _num(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, str):
        return value
    value = float(value)
    if value.is_integer() and abs(value) < 1e9:
        return str(int(value))
    return f"{value:.2f}" if abs(value) < 1e6 else f"{value:.4g}"


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
