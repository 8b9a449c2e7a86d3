"""Reports of the SDM family: the designs side by side (`reports/family/`) and the theory checks
at scale (`reports/theory/`). Both read result files only; every figure is deterministic (no
timings: time per read is measured by `python -m benchmarks family`, since it differs run to run).
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from sdmtool.atomic import atomic_write_bytes
from sdmtool.paper.reference import DEFAULT_K, PAPER_MODE
from sdmtool.report.theory_sequence import ROUTE_KEYS, write_sequence_figure
from sdmtool.results.files import CaseResult

FAMILY_TABLE = "family"  # the `report.table` that routes a recipe's cases here
_DOMAINS = {"manipulation": 0, "navigation": 1}
_DESIGNS = {"hamming": 0, "selected-coordinates": 1, "hyperplane": 2, "karlsson": 3}


def is_family(result: CaseResult) -> bool:
    """Whether a result belongs to the family comparison (its recipe's `report.table`)."""
    return result.record["case"].get("report", {}).get("table") == FAMILY_TABLE


_LEARNING = {"all within radius": 0, "own copies": 1, "shared": 2}


def _learning(memory: dict) -> str:
    """How writing places a datum: at fixed uniform locations, every one within the radius
    (Kanerva's original); its own `copies` locations (reallocation, learning radius 0, the
    paper's Table IV); Ratitch and Precup's sharing (an existing location within the reading
    radius holds it); or another learning radius, as a number."""
    learn = memory.get("learn_radius", 0.0)
    if memory.get("placement") == "uniform":
        return "all within radius" if learn == "read" else f"uniform, learn radius {float(learn):g}"
    if learn == "read":
        return "shared"
    return "own copies" if float(learn) == 0 else f"learn radius {float(learn):g}"


def _model(design: str, learning: str) -> str:
    """The headline's name of a design and learning rule."""
    if design == "karlsson":
        return "karlsson (masks with every value: uniform locations)"
    if learning == "all within radius":
        return f"{design} (Kanerva's original: uniform locations)"
    return design if learning == "own copies" else f"{design} ({learning})"


def _words_per_read(design: str, locations: float, address_bits: int) -> int:
    # Address words compared per read: Jaeckel's designs and Karlsson's masks (found by the same
    # masked scan, not by indexing) read a mask and values per location.
    return int(round(locations)) * math.ceil(address_bits / 64) * (1 if design == "hamming" else 2)


def activated_per_read(runs: list[dict], reads: str) -> float:
    """Locations activated per read over every read of a case's test runs: each run's mean
    weighted by its reads (`reads`: "frames" of a replay, "steps" of a closed loop), so a run twice
    as long counts twice (a plain mean over runs would not)."""
    return sum(run["mean_activated"] * run[reads] for run in runs) / max(1, sum(run[reads] for run in runs))


def family_table(results: list[CaseResult]) -> pd.DataFrame:
    """One row per family case: Table IV's columns, the loop or replay outcome, locations used,
    activation counts and the address words one read compares."""
    rows = []
    for r in results:
        m = r.metrics
        if r.failed or not is_family(r) or m.get("domain") not in _DOMAINS:
            continue
        case = r.record["case"]
        memory = case["memory"]
        design = memory.get("activation", "hamming")
        k = memory.get("activation_k") or DEFAULT_K.get(design)
        encoding = case["encoding"]["name"]
        runs = m.get("runs", [])
        steps = trajectory = None
        if m["domain"] == "navigation":
            activated = activated_per_read(runs, "frames")
            outcome = f"{m['errors']:.2f} step backs per run"
        else:
            # the loops' own counts where the result has them (m["mean_activated"] is their plain mean)
            has_counts = runs and all("mean_activated" in run for run in runs)
            activated = activated_per_read(runs, "steps") if has_counts else m.get("mean_activated")
            steps = sum(run["steps"] for run in runs) / max(1, len(runs))
            trajectory = int(m["items_learnt"] - 1)
            finished = sum(run["finished"] for run in runs)
            outcome = (f"{m['errors']:.0f} errors, {steps:.0f} steps of {m['items_learnt'] - 1}, "
                       f"{'reached' if finished == len(runs) else 'did not reach'} the end; "
                       f"starts {m['starts_finished']}/{m['starts']} finished")
        rows.append({
            "domain": m["domain"], "design": design, "k": k, "mode": PAPER_MODE.get(encoding, encoding),
            "copies": int(memory["copies"]), "placement": memory["placement"],
            "learning": _learning(memory),
            "radius": round(float(m["radius"]), 2),
            "dist_closest": m["dist_closest"], "dist_second": m["dist_second"],
            "inc_second_pct": m["inc_second_pct"], "dist_mean_all": m["dist_mean_all"],
            "inc_mean_pct": m["inc_mean_pct"], "queries": m["queries"],
            "errors": m["errors"], "outcome": outcome,
            "loop_steps": steps, "trajectory_steps": None if trajectory is None else trajectory,
            "hard_locations": m["hard_locations"],
            "mean_activated": activated,
            "reads_from_nearest": m["frames_read_from_nearest"],
            "address_words_per_read": _words_per_read(design, m["hard_locations"], m["address_width"]),
        })
    table = pd.DataFrame(rows)
    if table.empty:
        return table
    order = table.assign(_d=table["domain"].map(_DOMAINS), _a=table["design"].map(_DESIGNS),
                         _l=table["learning"].map(_LEARNING).fillna(len(_LEARNING)))
    order = order.sort_values(["_d", "copies", "mode", "_a", "_l", "learning"], kind="stable")
    return order.drop(columns=["_d", "_a", "_l"]).reset_index(drop=True)


def _cell(value) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf"
        if abs(value) >= 1000 or (value == int(value) and abs(value) < 1e15):
            return f"{value:,.0f}"
        return f"{value:.4g}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def _markdown(frame: pd.DataFrame) -> str:
    header = "| " + " | ".join(frame.columns) + " |"
    rule = "|" + "---|" * len(frame.columns)
    body = ["| " + " | ".join(_cell(v) for v in row) + " |" for row in frame.astype(object).values.tolist()]
    return "\n".join([header, rule, *body]) + "\n"


def _write(frame: pd.DataFrame, stem: str, out_dir: Path, formats: list[str], intro: str = "") -> list[Path]:
    written = []
    for fmt in formats:
        if fmt == "csv":
            text = frame.to_csv(index=False, float_format="%.6g")
        elif fmt == "md":
            text = (intro + "\n\n" if intro else "") + _markdown(frame)
        else:
            continue  # md and csv only: these tables are for reading, not for a paper
        path = out_dir / f"{stem}.{fmt}"
        atomic_write_bytes(path, text.encode())
        written.append(path)
    return written


def family_headline(table: pd.DataFrame) -> str:
    """One line per domain: each design's (and learning rule's) mean errors (navigation: step backs per run;
    manipulation: closed-loop steps taken of the trajectory's, and errors), locations used and
    locations activated per read, over modes and copies."""
    lines = []
    for domain, rows in table.groupby("domain", sort=False):
        parts = []
        for (design, learning), mine in rows.groupby(["design", "learning"], sort=False):
            name = _model(design, learning)
            if domain == "manipulation":
                result = f"{mine['loop_steps'].mean():.0f} loop steps of {int(mine['trajectory_steps'].iloc[0])}, {mine['errors'].mean():.1f} errors"
            else:
                result = f"{mine['errors'].mean():.2f} step backs per run"
            parts.append(f"{name} {result}, {mine['hard_locations'].mean():,.0f} locations, "
                         f"{mine['mean_activated'].mean():,.1f} activated per read")
        lines.append(f"- {domain} (mean over modes and copies): " + "; ".join(parts) + ".")
    return "\n".join(lines)


def write_family_report(results: list[CaseResult], out_dir: Path, formats: list[str]) -> list[Path]:
    table = family_table(results)
    if table.empty:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    intro = ("# The SDM family on the table4 protocols\n\n"
             "Distances are in each design's own metric (Hamming bits; for Jaeckel's designs and "
             "Karlsson's masks the selected coordinates a cue mismatches). Learning: all within "
             "radius: fixed uniform locations, a datum written to every one within the radius "
             "(Kanerva's original: his radius, 0.1 % of them; Karlsson's masks: radius 0, one "
             "location per mask); own copies: each datum gets its own `copies` locations (the paper's "
             "Table IV); shared: Ratitch and Precup's rule, an existing location within the reading "
             "radius holds it. Navigation errors are step backs per test "
             "run; manipulation errors are step backs of the closed loop. Activated per read "
             "(mean_activated): the locations a read activates, over every read of the case's test "
             "runs (each run weighted by its frames, or its closed-loop steps: a longer run counts "
             "for more). A manipulation outcome \"reached the end\" only when every test run's closed "
             "loop reached the trajectory's last item; one loop that stopped short makes it \"did not "
             "reach\" (the extra starts are counted beside it). Time per read is not "
             "here (it differs run to run): `python -m benchmarks family`.\n\n" + family_headline(table))
    return _write(table, "family", out_dir, formats, intro)


# ----------------------------------------------------------------------------- theory

_THEORY = {
    "designs": ("theory_designs", "Activation of each design at N uniform locations against its formula "
                "(tolerance: 3 standard errors)"),
    "recall_noise": ("theory_recall_noise", "Kanerva's counters memory: bit errors of one read against cue noise, "
                     "beside Kanerva's signal-to-noise estimate (measured as his memory reads: a read that fires "
                     "no written location gives the tie bits; ours falls back to the nearest written location: "
                     "measured_with_fallback, exact_recall; tolerance: 0.01 + 3 standard errors)"),
    "capacity": ("theory_capacity", "Kanerva's counters memory: bit errors of one read against items stored "
                 "(measured as his memory reads, as in theory_recall_noise; tolerance: 0.01 + 3 standard errors)"),
    "partial_cue": ("theory_partial_cue", "The paper's claim: 20 % of the bits known, 80 % at random, retrieves "
                    "the datum with probability 0.6 (holds: measured share >= 0.6; 95 % Wilson interval)"),
    "sequence": ("theory_sequence", "The memory's k-fold sequence read (velocity 1: reallocated copies, radius "
                 "activation, the place votes of the last k frames summed) on one route of random places: the "
                 "share of reads whose right place wins (ties shared out, as the theory breaks them at random; "
                 "95 % Wilson interval), beside sequence_accuracy, Kanerva's noise model of one frame's votes "
                 "summed over k frames (tolerance: 0.01 + 3 standard errors; separation_z: the right place's "
                 "z-score against one wrong place, sqrt(k) times one frame's; figure: theory_sequence.png)"),
}


# Column order per check (result files store keys sorted).
_COLUMNS = {
    "designs": ["design", "k", "radius", "cue_ones", "formula", "locations", "queries", "expected_fraction",
                "measured_fraction", "expected_activated", "measured_activated", "standard_errors_apart",
                "within_tolerance"],
    "recall_noise": ["stored_items", "noise_bits", "predicted_bit_errors", "measured_bit_errors", "standard_error",
                     "within_tolerance", "measured_with_fallback", "exact_recall", "reads_from_nearest"],
    "partial_cue": ["locations", "radius", "activation_probability", "stored_items", "known_share",
                    "mean_cue_distance", "trials", "retrieved", "retrieved_low", "retrieved_high", "holds",
                    "mean_final_distance", "reads_from_nearest"],
}
_COLUMNS["capacity"] = _COLUMNS["recall_noise"]
_COLUMNS["sequence"] = ["length", "reads", "predicted_accuracy", "measured_accuracy", "measured_low", "measured_high",
                        "standard_error", "standard_errors_apart", "tolerance", "within_tolerance", "separation_z",
                        *ROUTE_KEYS]


def write_theory_report(results: list[CaseResult], out_dir: Path, formats: list[str], *,
                        plots: bool = True) -> list[Path]:
    """The checks beyond Kanerva's binomial, one table each (theory_<check>.md / .csv), and with
    plots the sequence check's accuracy against k (theory_sequence.png / .pdf)."""
    written: list[Path] = []
    for key, (stem, title) in _THEORY.items():
        rows = [row for r in results if not r.failed and r.metrics.get("domain") == "theory"
                for row in r.metrics.get(key, [])]
        if not rows:
            continue
        frame = pd.DataFrame(rows)
        frame = frame[[c for c in _COLUMNS[key] if c in frame] + [c for c in frame if c not in _COLUMNS[key]]]
        if "within_tolerance" in frame:
            title += f". Within tolerance: {int(frame['within_tolerance'].sum())} of {len(frame)}"
        if "holds" in frame:
            title += f". Holds at {int(frame['holds'].sum())} of {len(frame)} points"
        out_dir.mkdir(parents=True, exist_ok=True)
        written += _write(frame, stem, out_dir, formats, f"# {title}.")
        if key == "sequence" and plots:
            written += write_sequence_figure(frame, out_dir)
    return written
