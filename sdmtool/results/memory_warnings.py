"""Warnings when the memory is not doing its job, read from a case's metrics (plain data), for the
terminal summary of `sdmtool run` and the notes of the report.

About the radius, only where the read-out uses it (`metrics["predict"]` is "read", the default,
or absent in older results; `protocol.predict = "closest"` takes the index from the closest
location whatever the radius):

- more than `FALLBACK_LIMIT` of the reads found no location within the radius holding data and were
  read from the nearest location instead;
- the radius activates more than `ACTIVATION_LIMIT` of the hard locations on average (every read
  blends most of the memory).

Neither says which way to move the radius: a larger one is not better for reads that fall back
(a read that sums more locations may localise worse). Advice comes only where it was measured on
this run: with ground truth (`metrics["localisation"]`), when the closest location alone
(`sdm-closest`, scored on the very same frames) has a higher recall@1 than the read (`sdm`), a
warning names both figures and the recipe key to change (`protocol.predict`, "read" -> "closest").

About the answer itself, from what each test run or drive records of its predicted indices
(experiments/navigation.py, `predicted_index_stats`), since a constant answer makes no step backs:

- nearly constant: on a run of at least `CONSTANT_MIN_FRAMES` frames, of a route of at least
  `CONSTANT_MIN_LEARNT` learnt frames, one index is predicted on `CONSTANT_SHARE` (half) of the
  frames or more, or the run predicts at most `DISTINCT_FRACTION` (a tenth) as many distinct
  indices as min(its frames, the learnt frames), the most a run along the route can predict;
- unlearnt: any read decoded an index the learning run does not have (below 0, or at least its
  number of frames; a blended bitwise read can decode 503 from a route of 500).

With ground truth, whatever the read-out: the read localises worse than nearest neighbour on the
raw frames (`sad`, scored on the same frames), beyond chance (the 95 % Wilson intervals of the
two recall@1 figures apart), and, where the code's own nearest neighbour (`code-nn`, no memory)
is as far below, that the encoding lost it (bitwise codes of very small frames do: measured
0.006 against SAD's 0.044 on a 3,000-view route at 16 x 12 pixels).

And a closed loop (a manipulation test run or start position, a drive) stopped before the end of
its trajectory.

The experiments' own notes (the recipe asks for more distance queries than there are frames) are
in `metrics["notes"]`; `case_notes` gives both, for the report.
"""

from __future__ import annotations

from typing import Any

from sdmtool.experiments.metrics import wilson_interval

FALLBACK_LIMIT = 0.20
ACTIVATION_LIMIT = 0.50
CONSTANT_SHARE = 0.50
DISTINCT_FRACTION = 0.10
CONSTANT_MIN_FRAMES = 10
CONSTANT_MIN_LEARNT = 3  # a route of 1 or 2 views has too few indices to tell


def case_notes(metrics: dict[str, Any]) -> list[str]:
    """Everything a report says under a case: the experiment's notes, then the warnings."""
    return list(metrics.get("notes", [])) + memory_warnings(metrics)


def memory_warnings(metrics: dict[str, Any]) -> list[str]:
    """The warnings for one case's metrics (navigation, manipulation or drive); [] when all is well."""
    runs = metrics.get("runs", [])
    domain = metrics.get("domain")
    if domain == "navigation":
        reads = sum(r["frames"] for r in runs)
        # A replayed test run records its own memory's size; an autonomous run shares the case's.
        activation = [(r["mean_activated"], r.get("hard_locations", metrics.get("hard_locations")),
                       f"radius {r['radius']:.4g} on run {_name(r)}") for r in runs if "mean_activated" in r]
    elif domain == "manipulation":
        reads = sum(r["steps"] for r in runs)
        activation = []  # the closed loop does not record how many locations each read activated
    elif domain == "navigation-drive":
        reads = sum(r["frames"] for r in runs)
        activation = [(metrics["mean_activated"], metrics["hard_locations"], _case_radius(metrics))] if "mean_activated" in metrics else []
    else:
        return []
    found = _radius(metrics, reads, activation) if metrics.get("predict", "read") != "closest" else []
    found += _answers(metrics, runs, reads)
    found += _below_raw_frames(metrics)
    found += _stalled(metrics, domain, runs)
    return found


def _name(run: dict) -> str:
    return str(run["run"] if "run" in run else run["drive"])


def _case_radius(metrics: dict[str, Any]) -> str:
    """The case's radius as the run summary's column has it: the mean of its runs' radii, said so
    where they differ (a dynamic radius is set per run); a warning about one run names that run's."""
    radii = {r["radius"] for r in metrics.get("runs", []) if "radius" in r}
    return f"radius {metrics['radius']:.4g}" + (" (mean over runs)" if len(radii) > 1 else "")


def _radius(metrics: dict[str, Any], reads: int, activation: list[tuple]) -> list[str]:
    """The radius warnings, then the advice measured on this run where there is any. Each names its
    radius: the case's (the mean over runs, as in the run summary) or one run's ("on run X")."""
    found = []
    fallbacks = int(metrics.get("frames_read_from_nearest") or 0)
    if reads and fallbacks / reads > FALLBACK_LIMIT:
        # Says what happened, not which way to move the radius: a larger one was measured to hurt.
        found.append(f"{fallbacks} of {reads} reads ({100 * fallbacks / reads:.0f} %) found no location holding data within "
                     f"{_case_radius(metrics)} and fell back to the nearest location: those reads are the nearest "
                     f"location's alone, not a read within the radius")
    crowded = [entry for entry in activation if entry[1] and entry[0] / entry[1] > ACTIVATION_LIMIT]
    if crowded:
        a, n, named = max(crowded, key=lambda entry: entry[0] / entry[1])  # the worst run
        found.append(f"{named} activates {a:.0f} of {n:.0f} hard locations on average "
                     f"({100 * a / n:.0f} %, more than half): every read blends most of the memory")
    if found:
        found += _measured_advice(metrics)
    return found


def _measured_advice(metrics: dict[str, Any]) -> list[str]:
    """Advice from the ground truth of this very run: the closest location's recall@1 against the
    read's, both scored on the same frames (experiments/place_recognition.py); none without truth
    or where the read does at least as well."""
    localisation = metrics.get("localisation") or {}
    methods = localisation.get("methods", {})
    read = methods.get("sdm", {}).get("recall@1")
    closest = methods.get("sdm-closest", {}).get("recall@1")
    if read is None or closest is None or closest <= read:
        return []
    return [f"the closest location alone localises better on this run: recall@1 {closest:.2f} against the read's {read:.2f} "
            f"(ground truth, within {localisation.get('tolerance_frames', 0)} frames); protocol.predict = \"read\" -> "
            f"\"closest\" reads it, and the radius then no longer reaches the answer"]


def _interval(method: dict) -> tuple[float, float] | None:
    n = method.get("n_with_truth")
    if not n or method.get("recall@1") is None:
        return None
    return wilson_interval(round(method["recall@1"] * n), n)


def _below_raw_frames(metrics: dict[str, Any]) -> list[str]:
    """The read below SAD nearest neighbour on the raw frames, beyond chance; and whether the code
    itself (code-nn) is as far below, which puts the loss in the encoding."""
    methods = (metrics.get("localisation") or {}).get("methods", {})
    read, sad = methods.get("sdm", {}), methods.get("sad", {})
    read_ci, sad_ci = _interval(read), _interval(sad)
    if read_ci is None or sad_ci is None or read_ci[1] >= sad_ci[0]:
        return []
    said = (f"the memory's read localises worse than nearest neighbour on the raw frames (SAD): recall@1 {read['recall@1']:.3f} "
            f"against SAD's {sad['recall@1']:.3f} (ground truth, {sad['n_with_truth']} frames, the 95 % intervals apart)")
    code = methods.get("code-nn", {})
    code_ci = _interval(code)
    if code_ci is not None and code_ci[1] < sad_ci[0]:
        said += (f"; the code's own nearest neighbour (code-nn, no memory) reaches {code['recall@1']:.3f}: the encoding loses "
                 "what the frames hold, not the memory")
    return [said]


def _answers(metrics: dict[str, Any], runs: list[dict], reads: int) -> list[str]:
    """A nearly constant predicted index, and indices the learning run does not have."""
    learnt = metrics.get("items_learnt")
    scored = [r for r in runs if r.get("predicted_share_of_mode") is not None]
    if not learnt or not scored:
        return []  # a manipulation case, or a result written before these were recorded
    found = []
    constant = [r for r in scored if _nearly_constant(r, int(learnt))]
    if constant:
        r = max(constant, key=lambda run: (run["predicted_share_of_mode"], -run["distinct_predicted"]))  # the worst run
        share, frames = r["predicted_share_of_mode"], r["frames"]
        errors = f"; its {r['errors']} step back(s) say nothing of its accuracy" if "errors" in r else ""
        found.append(f"the predicted index is nearly constant on {len(constant)} of {len(runs)} run(s): index {r['predicted_mode']} "
                     f"on {round(share * frames)} of {frames} frames ({100 * share:.0f} %) of run {_name(r)}, "
                     f"{r['distinct_predicted']} distinct index(es) in all{errors}")
    unlearnt = [r for r in scored if r.get("unlearnt_predictions")]
    if unlearnt:
        count = sum(r["unlearnt_predictions"] for r in unlearnt)
        r = max(unlearnt, key=lambda run: run["unlearnt_predictions"])
        low, high = r["predicted_range"]
        example = high if high >= learnt else low
        found.append(f"{count} of {reads} reads ({100 * count / reads:.0f} %) decoded an index the learning run does not have "
                     f"(it has {learnt} frames, 0 to {learnt - 1}; run {_name(r)} read {example}): such a read names no learnt frame")
    return found


def _nearly_constant(run: dict, learnt: int) -> bool:
    frames = int(run["frames"])
    if frames < CONSTANT_MIN_FRAMES or learnt < CONSTANT_MIN_LEARNT:
        return False
    return (run["predicted_share_of_mode"] >= CONSTANT_SHARE
            or run["distinct_predicted"] <= DISTINCT_FRACTION * min(frames, learnt))


STALLED_NAMED = 3  # loops whose stop reason a warning spells out; the rest are counted


def _where(loops: list[dict], key: str) -> str:
    """The loops that stopped short, each with why (`stop`, experiments/manipulation.stop_reason;
    absent in older results): the first STALLED_NAMED spelt out, then how many more."""
    named = [f"{loop[key]}: {loop['stop']}" if loop.get("stop") else str(loop[key]) for loop in loops[:STALLED_NAMED]]
    more = len(loops) - STALLED_NAMED
    return "; ".join(named) + (f"; and {more} more" if more > 0 else "")


def _stalled(metrics: dict[str, Any], domain: str, runs: list[dict]) -> list[str]:
    if domain == "manipulation":
        found = []
        short = [r for r in runs if not r["finished"]]
        if short:
            found.append(f"{len(short)} of {len(runs)} closed loop(s) did not reach the end of the trajectory "
                         f"({_where(short, 'run')}): their errors and distances describe a loop that stalled")
        stalled = metrics.get("starts_stalled", [])
        if stalled:
            by_start = {c["start"]: c for c in metrics.get("convergence", [])}
            where = _where([by_start.get(s, {"start": s}) for s in stalled], "start")
            found.append(f"{len(stalled)} of {metrics['starts']} start position(s) did not reach the end of the trajectory ({where})")
        return found
    if domain == "navigation-drive":
        short = [r for r in runs if r["stop"] != "end of route"]
        if short:
            stops = ", ".join(f"{sum(r['stop'] == s for r in short)} by {s}" for s in dict.fromkeys(r["stop"] for r in short))
            return [f"{len(short)} of {len(runs)} drive(s) stopped before the predicted index reached the route's last view ({stops})"]
    return []
