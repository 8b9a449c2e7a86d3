"""Place recognition on a navigation replay: each test run's ground truth, the SDM's answers scored
against it with the field's metrics, and the plain baselines on the very same frames
(DESIGN.md, "Localisation and trajectory metrics, and the baselines").

The SDM's ranking for recall@N: the read's own index first (its read-out, or the closest location
for `protocol.predict = "closest"`), then the learnt places of the nearest locations in distance
order, each place once. Its match score, for the precision-recall curve, is the distance from the
frame to its closest location (lower = more confident).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sdmtool.dataset import Dataset, Sequence
from sdmtool.encoding import Codec
from sdmtool.errors import DatasetError
from sdmtool.experiments.baselines import (
    hamming_matrix,
    patch_normalise,
    ranked_from_matrix,
    sad_matrix,
    seqslam,
)
from sdmtool.experiments.localisation import (
    Truth,
    localisation_metrics,
    precision_recall,
    truth_by_alignment,
    truth_from_file,
    truth_from_poses,
)
from sdmtool.experiments.sequence_read import (
    DEFAULT_K_PER_COPY,
    nearest_weighted,
    place_votes,
    sequence_read,
)
from sdmtool.recipe.model import Case, TruthSpec

TOP_N = 10  # recall@1, @5 and @10
BASELINES = ("sad", "patch-sad", "seqslam-10", "seqslam-30", "code-nn")
# What each method row means, for the report's notes.
METHOD_NOTES = {
    "sdm": "the case's own read-out (protocol.predict)",
    "sdm-closest": "the learnt place of the closest location alone",
    "sad": "nearest neighbour by the sum of absolute grey differences",
    "patch-sad": "the same after 8x8 patch normalisation",
    "seqslam-10": "SeqSLAM, causal, ds = 10, velocities 0.8 to 1.2, contrast window 10",
    "seqslam-30": "SeqSLAM, causal, ds = 30",
    "code-nn": "exact nearest neighbour on the memory's own address codes (Hamming; sums of absolute differences for numbers)",
}


def run_truth(spec: TruthSpec, dataset: Dataset, learn: int, test: int) -> Truth:
    """T(q) for every frame of test run `test`, as learnt indices of run `learn`."""
    ref, query = dataset.sequences[learn], dataset.sequences[test]
    n_ref, n_query = len(ref), len(query)
    if spec.source == "alignment":
        return truth_by_alignment(n_query, n_ref, frames=0)
    if spec.source == "poses":
        for seq in (ref, query):
            if "pose" not in seq.fields:
                raise DatasetError(f"truth.source = \"poses\": run {seq.label!r} has no pose field; expected a "
                                   "dataset ingested with a pose topic (--pose-topic), or another truth.source")
        return truth_from_poses(query.fields["pose"][:, :2], query.fields["pose"][:, 5],
                                ref.fields["pose"][:, :2], ref.fields["pose"][:, 5],
                                metres=spec.metres, degrees=spec.degrees)
    if spec.source == "dataset":
        return _dataset_truth(query, n_ref)
    assert spec.source == "file" and spec.file is not None
    path = Path(spec.file)
    if not path.is_absolute() and dataset.path is not None:
        path = Path(dataset.path) / path
    return truth_from_file(path, n_query, n_ref)


def _dataset_truth(query: Sequence, n_ref: int) -> Truth:
    """The `truth` field a benchmark ingest attaches: true learnt indices padded with -1."""
    if "truth" not in query.fields:
        raise DatasetError(f"truth.source = \"dataset\": run {query.label!r} has no truth field; expected a run "
                           "ingested from the benchmark layout (docs/ingest.md), or another truth.source")
    rows = np.asarray(query.fields["truth"], dtype=np.int64).reshape(len(query), -1)
    if (rows >= n_ref).any():
        raise DatasetError(f"run {query.label!r}: its truth field names learnt index {int(rows.max())}, "
                           f"but the learning run has {n_ref} frames")
    return [np.unique(r[r >= 0]) for r in rows]


def location_places(memory, codec: Codec) -> np.ndarray:
    """The learnt index each hard location holds (-1 for one never written)."""
    contents = memory.contents_
    if codec.storage_kind == "bits" and contents.dtype == np.int8:  # counters: the sign is the bit
        contents = (contents > 0).astype(np.uint8)
    places = np.rint(codec.decode(contents)["i"]).astype(np.int64)
    places[(memory.writes_ == 0) | (places < 0)] = -1
    return places


def sdm_ranking(distances: np.ndarray, places: np.ndarray, first: np.ndarray, n: int = TOP_N) -> np.ndarray:
    """(frames, n) learnt places best first: the read's own answer `first`, then the places of the
    nearest written locations in distance order, each place once (-1 pads a short list)."""
    written = places >= 0
    d = np.where(written[None, :], distances.astype(np.float64), np.inf)
    # Only the nearest few locations can name the first n places (copies share a place): sort
    # those, and the whole row only where they name too few.
    k = min(d.shape[1], 8 * n)
    near = np.argpartition(d, k - 1, axis=1)[:, :k] if k < d.shape[1] else np.tile(np.arange(d.shape[1]), (len(d), 1))
    ranked = np.full((len(d), n), -1, dtype=np.int64)
    for q in range(len(d)):
        seen = [int(first[q])]
        row = near[q][np.argsort(d[q, near[q]], kind="stable")]
        if len(np.unique(places[row])) < n:
            row = np.argsort(d[q], kind="stable")
        for loc in row:
            if not np.isfinite(d[q, loc]) or len(seen) == n:
                break
            p = int(places[loc])
            if p not in seen:
                seen.append(p)
        ranked[q, : len(seen)] = seen
    return ranked


def _sequence_answers(distances: np.ndarray, places: np.ndarray, length: int, copies: int,
                      n_places: int) -> tuple[np.ndarray, np.ndarray]:
    """The memory's own sequence read of one test run: each frame's nearest locations (3 per copy,
    weighted by distance) vote for the places they hold; the votes of the last `length` frames are
    summed along SeqSLAM's velocities (experiments/sequence_read.py). Score: minus the margin of
    the best place over the best one outside it (lower = more confident)."""
    written = np.flatnonzero(places >= 0)
    rows, locs, weights = nearest_weighted(distances[:, written], DEFAULT_K_PER_COPY * int(copies), True)
    codes = (np.arange(len(written) + 1, dtype=np.int64), places[written], np.ones(len(written)))
    votes = place_votes(codes, rows, locs, weights, len(distances), n_places)
    read = sequence_read(votes, length, top=min(TOP_N, n_places))
    return read.top.astype(np.int64), -read.margin.astype(np.float64)


def baseline_answers(method: str, learnt: Sequence, test: Sequence, learnt_codes: np.ndarray,
                     test_codes: np.ndarray, numbers: bool) -> tuple[np.ndarray, np.ndarray]:
    """(ranked (frames, TOP_N), score per frame) of one baseline on one test run."""
    n = min(TOP_N, len(learnt))
    if method == "sad":
        return ranked_from_matrix(sad_matrix(test.fields["image"], learnt.fields["image"]), n)
    if method == "code-nn":
        if numbers:
            d = sad_matrix(test_codes[:, None, :].astype(np.float64), learnt_codes[:, None, :].astype(np.float64))
        else:
            d = hamming_matrix(np.packbits(test_codes, axis=1), np.packbits(learnt_codes, axis=1))
        return ranked_from_matrix(d, n)
    d = sad_matrix(patch_normalise(test.fields["image"]), patch_normalise(learnt.fields["image"]))
    if method == "patch-sad":
        return ranked_from_matrix(d, n)
    ds = int(method.split("-")[1])
    _, _, scores = seqslam(d, ds=ds, return_scores=True)
    # A (q, r) with no line of length ds into the route scores inf: rank it last.
    return ranked_from_matrix(np.where(np.isfinite(scores), scores, np.finfo(np.float64).max), n)


def score_runs(per_run: dict[str, dict[str, tuple[np.ndarray, np.ndarray, Truth]]], *, frames: int,
               n_ref: int) -> dict:
    """The metrics of every method over all test runs pooled (one curve per method), and per run."""
    methods = list(next(iter(per_run.values())))
    pooled, by_run, curves = {}, {}, {}
    for method in methods:
        ranked = np.concatenate([per_run[r][method][0] for r in per_run])
        score = np.concatenate([per_run[r][method][1] for r in per_run])
        truth = [t for r in per_run for t in per_run[r][method][2]]
        pooled[method] = _finite(localisation_metrics(ranked, score, truth, frames=frames, n_ref=n_ref))
        precision, recall = precision_recall(ranked[:, 0], score, truth, frames=frames)
        curves[method] = (precision, recall)
    for run, answers in per_run.items():
        by_run[run] = {m: _finite(localisation_metrics(a[0], a[1], a[2], frames=frames, n_ref=n_ref))
                       for m, a in answers.items()}
    return {"methods": pooled, "per_run": by_run, "curves": curves}


def _finite(metrics: dict) -> dict:
    """NaN (no query with a true place) as None, so the result file stays plain JSON."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in metrics.items()}


def place_recognition(case: Case, dataset: Dataset, learn: int, tests: list[int], codec: Codec,
                      stored: np.ndarray, test_items: list[np.ndarray],
                      reads: list[tuple[np.ndarray, np.ndarray, object]]) -> tuple[dict, dict[str, np.ndarray]]:
    """Score the SDM's reads of each test run (`reads[k]`: predicted index, every frame's distances
    to every location, the memory read) and the recipe's baselines against the truth.

    Returns (the metrics for the result record, arrays: each method's precision-recall curve)."""
    spec = case.truth
    assert spec is not None
    sel = codec.address_selection
    learnt = dataset.sequences[learn]
    numbers = codec.storage_kind == "numbers"
    per_run: dict[str, dict[str, tuple[np.ndarray, np.ndarray, Truth]]] = {}
    for t, items, (predicted, distances, memory) in zip(tests, test_items, reads, strict=True):
        seq = dataset.sequences[t]
        truth = run_truth(spec, dataset, learn, t)
        places = location_places(memory, codec)
        closest_place = places[np.argmin(np.where(places[None, :] >= 0, distances, np.inf), axis=1)]
        score = np.where(places[None, :] >= 0, distances, np.inf).min(axis=1).astype(np.float64)
        answers = {"sdm": (sdm_ranking(distances, places, predicted), score, truth)}
        if case.protocol.predict == "read":
            answers["sdm-closest"] = (sdm_ranking(distances, places, closest_place), score, truth)
        for length in case.protocol.sequence:
            answers[f"sequence-{length}"] = (*_sequence_answers(distances, places, length, memory.copies, len(learnt)), truth)
        for method in case.protocol.baselines:
            ranked, best = baseline_answers(method, learnt, seq, stored[:, sel], items[:, sel], numbers)
            answers[method] = (ranked, best.astype(np.float64), truth)
        per_run[seq.label] = answers
    scored = score_runs(per_run, frames=spec.frames, n_ref=len(learnt))
    arrays = {}
    for method, (precision, recall) in scored.pop("curves").items():
        arrays[f"pr_precision/{method}"] = precision
        arrays[f"pr_recall/{method}"] = recall
    metrics = {"truth": spec.model_dump(mode="json"), "tolerance_frames": spec.frames,
               "learnt_frames": len(learnt), **scored}
    return metrics, arrays
