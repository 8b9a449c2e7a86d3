"""Warnings when the memory is not doing its job, read from a case's metrics (plain data), for the
terminal summary of `sdmtool run` and the notes of the report.

- more than `FALLBACK_LIMIT` of the reads found no location within the radius holding data and were
  read from the nearest location instead (the radius is too small for the data);
- the radius activates more than `ACTIVATION_LIMIT` of the hard locations on average (too large:
  every read blends most of the memory);
- a closed loop (a manipulation test run or start position, a drive) stopped before the end of its trajectory.

The experiments' own notes (the recipe asks for more distance queries than there are frames) are
in `metrics["notes"]`; `case_notes` gives both, for the report.
"""

from __future__ import annotations

from typing import Any

FALLBACK_LIMIT = 0.20
ACTIVATION_LIMIT = 0.50


def case_notes(metrics: dict[str, Any]) -> list[str]:
    """Everything a report says under a case: the experiment's notes, then the warnings."""
    return list(metrics.get("notes", [])) + memory_warnings(metrics)


def memory_warnings(metrics: dict[str, Any]) -> list[str]:
    """The warnings for one case's metrics (navigation, manipulation or drive); [] when all is well."""
    found: list[str] = []
    runs = metrics.get("runs", [])
    domain = metrics.get("domain")
    if domain == "navigation":
        reads = sum(r["frames"] for r in runs)
        # A replayed test run records its own memory's size; an autonomous run shares the case's.
        activation = [(r["mean_activated"], r.get("hard_locations", metrics.get("hard_locations")), r["radius"],
                       f" on run {r['run'] if 'run' in r else r['drive']}") for r in runs if "mean_activated" in r]
    elif domain == "manipulation":
        reads = sum(r["steps"] for r in runs)
        activation = []  # the closed loop does not record how many locations each read activated
    elif domain == "navigation-drive":
        reads = sum(r["frames"] for r in runs)
        activation = [(metrics["mean_activated"], metrics["hard_locations"], metrics["radius"], "")] if "mean_activated" in metrics else []
    else:
        return found
    fallbacks = int(metrics.get("frames_read_from_nearest") or 0)
    if reads and fallbacks / reads > FALLBACK_LIMIT:
        found.append(f"{fallbacks} of {reads} reads ({100 * fallbacks / reads:.0f} %) found no location holding data within "
                     f"radius {metrics['radius']:.4g} and fell back to the nearest location: the radius is too small for these data")
    crowded = [entry for entry in activation if entry[1] and entry[0] / entry[1] > ACTIVATION_LIMIT]
    if crowded:
        a, n, radius, where = max(crowded, key=lambda entry: entry[0] / entry[1])  # the worst run
        found.append(f"radius {radius:.4g} activates {a:.0f} of {n:.0f} hard locations on average{where} "
                     f"({100 * a / n:.0f} %, more than half): every read blends most of the memory")
    found += _stalled(metrics, domain, runs)
    return found


def _stalled(metrics: dict[str, Any], domain: str, runs: list[dict]) -> list[str]:
    if domain == "manipulation":
        found = []
        short = [r["run"] for r in runs if not r["finished"]]
        if short:
            found.append(f"{len(short)} of {len(runs)} closed loop(s) did not reach the end of the trajectory ({', '.join(short)}): "
                         f"their errors and distances describe a loop that stalled")
        stalled = metrics.get("starts_stalled", [])
        if stalled:
            found.append(f"{len(stalled)} of {metrics['starts']} start position(s) did not reach the end of the trajectory "
                         f"({', '.join(stalled)})")
        return found
    if domain == "navigation-drive":
        short = [r for r in runs if r["stop"] != "end of route"]
        if short:
            stops = ", ".join(f"{sum(r['stop'] == s for r in short)} by {s}" for s in dict.fromkeys(r["stop"] for r in short))
            return [f"{len(short)} of {len(runs)} drive(s) stopped before the predicted index reached the route's last view ({stops})"]
    return []
