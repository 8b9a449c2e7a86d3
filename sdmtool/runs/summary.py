"""The terminal summary after a run: one line per case with the Table IV figures, and the warnings
of the cases whose memory is not doing its job (memory_warnings.py)."""

from __future__ import annotations

from typing import Any

from sdmtool.results.files import finished_digest, load_results
from sdmtool.results.memory_warnings import memory_warnings
from sdmtool.results.order import natural_key

_COLUMNS = ("dist_closest", "dist_second", "inc_second_pct", "dist_mean_all", "inc_mean_pct", "errors", "radius", "vector_bits", "hard_locations", "frames_read_from_nearest")
_DRIVE_COLUMNS = ("drives", "reached_goal", "success_rate", "errors", "mean_path_distance_cm", "collisions", "radius", "frames_read_from_nearest")
# A case's radius is the mean of its runs' radii (a dynamic radius is set per run); a warning
# names a run's own radius ("radius X on run Y", memory_warnings.py).
_HEADERS = {"radius": "radius (mean over runs)"}


def summary_rows(planned: list) -> tuple[list[dict[str, Any]], list[str]]:
    """Metrics of every planned case that has a finished result (this run's or an earlier one's),
    and the lines to print after the table: `note: case: text` (the experiment's notes) and
    `warning: case: text` (memory_warnings.py). A case with either is marked `!` in the `warn`
    column, and a manipulation case says how many of its loops reached the end, so a loop that
    stalled (no errors, a small distance) never reads as the best result. Cases are listed as the
    report lists them, numbers by value ("spread=3" before "spread=10")."""
    paths = [p.path for p in planned if finished_digest(p.path) == p.digest]
    if not paths:
        return [], []
    rows, warnings = [], []
    for r in sorted(load_results(paths), key=lambda r: natural_key(r.name)):
        m = r.metrics
        found = [f"note: {r.name}: {text}" for text in m.get("notes", [])]
        found += [f"warning: {r.name}: {text}" for text in memory_warnings(m)]
        warnings += found
        if m.get("domain") == "theory":
            row = {"case": r.name, "worst_standard_errors": m["worst_standard_errors"], "within_3_se": m["within_3_se"]}
        elif m.get("domain") == "navigation-drive":
            row = {"case": r.name, **{_HEADERS.get(k, k): m.get(k) for k in _DRIVE_COLUMNS}}
        else:
            row = {"case": r.name, **{_HEADERS.get(k, k): m.get(k) for k in _COLUMNS}}
            if m.get("domain") == "manipulation":
                row["reached_end"] = reached_end(m)
            if m.get("localisation"):  # with ground truth, step backs never stand alone as the accuracy
                row["recall@1"] = m["localisation"]["methods"]["sdm"]["recall@1"]
        rows.append({"warn": "!" if found else "", **row})
    if not any(row["warn"] for row in rows):
        for row in rows:
            del row["warn"]
    return rows, warnings


def reached_end(metrics: dict[str, Any]) -> str:
    """How many of a manipulation case's closed loops reached the last item: the test runs', then
    the extra starts', so a loop that stalled (no errors, a small distance) never reads as the best result."""
    runs = len(metrics["runs"])
    text = f"{runs - metrics['did_not_finish']} of {runs}"
    if metrics.get("starts"):
        text += f", starts {metrics['starts_finished']} of {metrics['starts']}"
    return text


def format_rows(rows: list[dict[str, Any]]) -> str:
    """A plain aligned text table (columns = union of the rows' keys, in first-seen order)."""
    if not rows:
        return ""
    columns = list(dict.fromkeys(k for row in rows for k in row))
    cells = [[_cell(row.get(c)) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(v.rjust(w) if _numeric(v) else v.ljust(w) for v, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(lines)


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.2f}" if abs(value) < 1e6 else f"{value:.0f}"  # whole units: no exponent to decode
    return str(value)


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
