"""Place recognition on a navigation replay: each test run's ground truth, the SDM's answers scored
against it with the field's metrics, and the plain baselines on the very same frames
(DESIGN.md, "Localisation and trajectory metrics, and the baselines").

The SDM's ranking for recall@N: the read's own index first (its read-out, or the closest location
for `protocol.predict = "closest"`), then the learnt places of the nearest locations in distance
order, each place once. Its match score, for the precision-recall curve, is the distance from the
frame to its closest location (lower = more confident).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sdmtool.dataset import Dataset, Sequence
from sdmtool.dataset.preprocess import patch_normalise
from sdmtool.dataset.truth import truth_from_poses
from sdmtool.encoding import Codec
from sdmtool.errors import DatasetError
from sdmtool.experiments.baselines import (
    hamming_matrix,
    ranked_from_matrix,
    sad_matrix,
    seqslam_ranked,
)
from sdmtool.experiments.localisation import (
    Truth,
    localisation_metrics,
    precision_recall,
    truth_by_alignment,
    truth_from_file,
)
from sdmtool.experiments.sequence_read import (
    DEFAULT_K_PER_COPY,
    nearest_first,
    nearest_weighted,
    place_votes,
    sequence_top,
    sequence_velocities,
)
from sdmtool.experiments.shared_answers import computed_once
from sdmtool.recipe.model import Case, TruthSpec

TOP_N = 10  # recall@1, @5 and @10
# Per-frame answers from the all-frame distances go in blocks of frames of about this many cells.
_BLOCK_CELLS = 2_000_000
# Baseline answers kept per process: the cases of a recipe differ in the memory, not in the frames
# the baselines compare, so one route's answers are computed once per worker, not once per case
# (and once per run where the runner shares them between its workers: shared_answers). Keyed by
# the content of their inputs; an entry is (frames, TOP_N) small, so a few dozen suffice.
_BASELINE_CACHE: OrderedDict[str, tuple[np.ndarray, np.ndarray]] = OrderedDict()
BASELINE_CACHE_ENTRIES = 64
BASELINES = ("sad", "patch-sad", "seqslam-10", "seqslam-30", "code-nn")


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
    # Only the index field: codec.decode decodes each field on its own slice, so this is its "i",
    # without decoding every location's image (most of a sum-code case's scoring time).
    places = np.rint(codec.codes["i"].decode(contents[:, codec.slices["i"]])).astype(np.int64)
    places[(memory.writes_ == 0) | (places < 0)] = -1
    return places


def _row_blocks(n_rows: int, n_cols: int) -> list[slice]:
    """Blocks of frames whose (block, locations) float64 temporaries stay near _BLOCK_CELLS: every
    per-frame answer is a function of its own distance row, so blocks change no number and keep a
    10,000-frame route's copies of the all-frame distance matrix to a few MiB each."""
    step = max(1, _BLOCK_CELLS // max(n_cols, 1))
    return [slice(a, min(n_rows, a + step)) for a in range(0, n_rows, step)]


def _new_places(order_places: np.ndarray, valid: np.ndarray, first: np.ndarray, n: int) -> np.ndarray:
    """(rows, n) rankings: `first`, then each row's places in the order given, each once, skipping
    invalid (unwritten) entries, -1 padding: the per-frame walk of sdm_ranking, for all rows at once."""
    m, w = order_places.shape
    ranked = np.full((m, n), -1, dtype=np.int64)
    ranked[:, 0] = first
    if n == 1 or w == 0:
        return ranked
    # The first occurrence of each place along its row: a stable sort puts it first among equals.
    by_place = np.argsort(order_places, axis=1, kind="stable")
    sorted_places = np.take_along_axis(order_places, by_place, axis=1)
    fresh_sorted = np.ones((m, w), dtype=bool)
    fresh_sorted[:, 1:] = sorted_places[:, 1:] != sorted_places[:, :-1]
    fresh = np.empty((m, w), dtype=bool)
    np.put_along_axis(fresh, by_place, fresh_sorted, axis=1)
    keep = fresh & valid & (order_places != first[:, None])
    slot = np.cumsum(keep, axis=1)
    rows, cols = np.nonzero(keep & (slot <= n - 1))
    ranked[rows, slot[rows, cols]] = order_places[rows, cols]
    return ranked


def sdm_ranking(distances: np.ndarray, places: np.ndarray, first: np.ndarray, n: int = TOP_N) -> np.ndarray:
    """(frames, n) learnt places best first: the read's own answer `first`, then the places of the
    nearest written locations in distance order, each place once (-1 pads a short list)."""
    first = np.asarray(first).astype(np.int64)
    ranked = np.full((len(distances), n), -1, dtype=np.int64)
    for block in _row_blocks(len(distances), distances.shape[1]):
        ranked[block] = _sdm_ranking_block(distances[block], places, first[block], n)
    return ranked


def _sdm_ranking_block(distances: np.ndarray, places: np.ndarray, first: np.ndarray, n: int) -> np.ndarray:
    written = places >= 0
    m, n_loc = distances.shape
    if m == 0 or n_loc == 0:
        out = np.full((m, n), -1, dtype=np.int64)
        out[:, 0] = first
        return out
    # Locations holding no place sort after every written one (ties by lower index throughout).
    if np.issubdtype(distances.dtype, np.integer):
        d = np.where(written[None, :], distances, int(distances.max(initial=0)) + 1)
    else:
        d = np.where(written[None, :], distances.astype(np.float64), np.inf)
    # Only the nearest few locations can name the first n places (copies share a place): sort
    # those, and the whole row only where they name too few.
    order = nearest_first(d, 8 * n)
    order_places = places[order]
    distinct = np.sort(order_places, axis=1)
    short = 1 + np.count_nonzero(distinct[:, 1:] != distinct[:, :-1], axis=1) < n
    ranked = _new_places(order_places, written[order], first, n)
    if short.any():  # rare: the whole row, sorted
        full = np.argsort(d[short], axis=1, kind="stable")
        ranked[short] = _new_places(places[full], written[full], first[short], n)
    return ranked


def _no_nearest() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """No frame's nearest locations: the seed every concatenation of them starts from."""
    return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0)


def _nearest_parts(distances: np.ndarray, places: np.ndarray, copies: int,
                   first_row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(row, written location, weight) of each frame's 3-per-copy nearest written locations, rows
    numbered from `first_row`: what the sequence read's votes are made of."""
    written = np.flatnonzero(places >= 0)
    k = DEFAULT_K_PER_COPY * int(copies)
    parts = [_no_nearest()]
    for block in _row_blocks(len(distances), len(written)):  # no (frames, written) copy at once
        rows, locs, weights = nearest_weighted(distances[block][:, written], k, True)
        parts.append((rows + block.start + first_row, locs, weights))
    return tuple(np.concatenate(a) for a in zip(*parts, strict=True))  # type: ignore[return-value]


def _sequence_votes(nearest: list[tuple[np.ndarray, np.ndarray, np.ndarray]], places: np.ndarray,
                    n_frames: int, n_places: int) -> np.ndarray:
    """(n_frames, n_places) votes of the memory's own sequence read, from its frames' nearest
    locations in frame order (`_nearest_parts`): each frame's nearest locations (3 per copy,
    weighted by distance) vote for the places they hold."""
    written = np.flatnonzero(places >= 0)
    rows, locs, weights = (np.concatenate(a) for a in zip(_no_nearest(), *nearest, strict=True))
    codes = (np.arange(len(written) + 1, dtype=np.int64), places[written], np.ones(len(written)))
    return place_votes(codes, rows, locs, weights, n_frames, n_places)


def _sequence_read(votes: np.ndarray, length: int, n_places: int,
                   velocities: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The sequence read over the last `length` frames' votes, summed along `velocities`
    (experiments/sequence_read.py): (top places, score), the score minus the margin of the best
    place over the best one outside it (lower = more confident)."""
    top, margin = sequence_top(votes, length, velocities=velocities, top=min(TOP_N, n_places))
    return top.astype(np.int64), -margin.astype(np.float64)


@dataclass
class RunReads:
    """What the scoring needs of one test run's reads, gathered a chunk of frames at a time as the
    replay reads them (`add`), so that no (frames x locations) distance matrix is kept: 4 GB for
    10,000 test frames over 50,000 locations. Every part is a function of its frame's own row of
    distances, so the chunks change no number."""

    places: np.ndarray  # the learnt place each hard location holds (-1: none), `location_places`
    copies: int
    closest_ranking: bool  # the closest location's own ranking too (predict = "read")
    sequence: bool  # the sequence read's nearest locations too
    parts: dict[str, list] = field(default_factory=dict)
    frames: int = 0

    def add(self, distances: np.ndarray, predicted: np.ndarray) -> None:
        """The next frames' distances to every location and the read's predicted indices."""
        closest_place = np.empty(len(distances), dtype=self.places.dtype)
        score = np.empty(len(distances), dtype=np.float64)
        for block in _row_blocks(len(distances), distances.shape[1]):
            masked = np.where(self.places[None, :] >= 0, distances[block], np.inf)
            closest_place[block] = self.places[np.argmin(masked, axis=1)]
            score[block] = masked.min(axis=1).astype(np.float64)
        got = {"score": score, "sdm": sdm_ranking(distances, self.places, predicted)}
        if self.closest_ranking:
            got["sdm-closest"] = sdm_ranking(distances, self.places, closest_place)
        if self.sequence:
            got["nearest"] = _nearest_parts(distances, self.places, self.copies, self.frames)
        for key, value in got.items():
            self.parts.setdefault(key, []).append(value)
        self.frames += len(distances)

    def joined(self, key: str) -> np.ndarray:
        return np.concatenate(self.parts[key]) if self.parts.get(key) else np.zeros(0)


def baseline_answers(method: str, learnt: Sequence, test: Sequence, learnt_codes: np.ndarray,
                     test_codes: np.ndarray, numbers: bool, *, patched: np.ndarray | None = None,
                     velocities: tuple[float, float] = (0.8, 1.2)) -> tuple[np.ndarray, np.ndarray]:
    """(ranked (frames, TOP_N), score per frame) of one baseline on one test run, computed afresh.
    `patched`: the runs' patch-normalised SAD matrix (`patched_sad`), where the caller has it
    already (patch-sad and every SeqSLAM compare the same one); `velocities`: SeqSLAM's
    [v_min, v_max]."""
    n = min(TOP_N, len(learnt))
    if method == "sad":
        return ranked_from_matrix(sad_matrix(test.fields["image"], learnt.fields["image"]), n)
    if method == "code-nn":
        if numbers:
            d = sad_matrix(test_codes[:, None, :].astype(np.float64), learnt_codes[:, None, :].astype(np.float64))
        else:
            d = hamming_matrix(np.packbits(test_codes, axis=1), np.packbits(learnt_codes, axis=1))
        return ranked_from_matrix(d, n)
    d = patched_sad(learnt, test) if patched is None else patched
    if method == "patch-sad":
        return ranked_from_matrix(d, n)
    # SeqSLAM ranked block by block: no (frames, frames) float64 score matrix.
    return seqslam_ranked(d, n, ds=int(method.split("-")[1]), v_min=velocities[0], v_max=velocities[1])


def patched_sad(learnt: Sequence, test: Sequence) -> np.ndarray:
    """SAD between the runs' patch-normalised frames (test frames x learnt frames)."""
    return sad_matrix(patch_normalise(test.fields["image"]), patch_normalise(learnt.fields["image"]))


def _content_key(*parts: np.ndarray | str) -> str:
    """sha256 of strings and arrays (dtype, shape and bytes): what a baseline's answer depends on."""
    digest = hashlib.sha256()
    for part in parts:
        if isinstance(part, str):
            digest.update(b"s" + part.encode() + b"\0")
            continue
        a = np.ascontiguousarray(part)
        digest.update(f"a{a.dtype.str}|{a.shape}".encode() + b"\0")
        digest.update(a.reshape(-1).view(np.uint8))
    return digest.hexdigest()


def clear_baseline_cache() -> None:
    """Forget every cached baseline answer (tests; a long-lived process short of memory)."""
    _BASELINE_CACHE.clear()


def route_baselines(methods: list[str] | tuple[str, ...], learnt: Sequence, test: Sequence,
                    learnt_codes: np.ndarray, test_codes: np.ndarray, numbers: bool,
                    velocities: tuple[float, float] = (0.8, 1.2)) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """:func:`baseline_answers` of every method in `methods`, computed once per process for each
    (method, learnt frames, test frames) and, for code-nn, the codes it compares: the key is their
    content, so another dataset, run or layout never reuses an answer; and once per run where the
    runner shares answers between its workers (shared_answers). The patch-normalised SAD matrix is
    computed once for patch-sad and every SeqSLAM."""
    n = min(TOP_N, len(learnt))
    # One hash of the runs' frames per call, shared by its methods.
    images = _content_key(learnt.fields["image"], test.fields["image"]) if methods else ""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    patched: np.ndarray | None = None
    for method in methods:
        inputs = [images]
        if method == "code-nn":
            if numbers:
                inputs += ["numbers", _content_key(learnt_codes, test_codes)]
            else:  # the packed codes hash in an eighth of the time
                inputs += ["bits", _content_key(np.packbits(learnt_codes, axis=1), np.packbits(test_codes, axis=1))]
        if method.startswith("seqslam"):
            inputs += [f"velocities {velocities[0]!r} {velocities[1]!r}"]
        key = _content_key(method, str(n), *inputs)
        if key in _BASELINE_CACHE:
            _BASELINE_CACHE.move_to_end(key)
            ranked, best = _BASELINE_CACHE[key]
            out[method] = (ranked.copy(), best.copy())
            continue

        def compute(method: str = method) -> tuple[np.ndarray, np.ndarray]:
            nonlocal patched
            if method not in ("sad", "code-nn") and patched is None:
                patched = patched_sad(learnt, test)
            return baseline_answers(method, learnt, test, learnt_codes, test_codes, numbers, patched=patched,
                                    velocities=velocities)

        answer = computed_once(key, compute)  # or read, where another worker of the run has it
        _BASELINE_CACHE[key] = (answer[0].copy(), answer[1].copy())
        while len(_BASELINE_CACHE) > BASELINE_CACHE_ENTRIES:
            _BASELINE_CACHE.popitem(last=False)
        out[method] = answer
    return out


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


def run_reads(case: Case, memory, codec: Codec) -> RunReads:
    """An empty `RunReads` for one test run of `case` read from `memory`."""
    return RunReads(location_places(memory, codec), int(memory.copies), case.protocol.predict == "read",
                    bool(case.protocol.sequence))


def place_recognition(case: Case, dataset: Dataset, learn: int, tests: list[int], codec: Codec,
                      stored: np.ndarray, test_items: list[np.ndarray],
                      reads: list[RunReads]) -> tuple[dict, dict[str, np.ndarray]]:
    """Score the SDM's reads of each test run (`reads[k]`, gathered as the replay read them) and
    the recipe's baselines against the truth.

    Returns (the metrics for the result record, arrays: each method's precision-recall curve)."""
    spec = case.truth
    assert spec is not None
    sel = codec.address_selection
    learnt = dataset.sequences[learn]
    numbers = codec.storage_kind == "numbers"
    per_run: dict[str, dict[str, tuple[np.ndarray, np.ndarray, Truth]]] = {}
    for t, items, read in zip(tests, test_items, reads, strict=True):
        seq = dataset.sequences[t]
        truth = run_truth(spec, dataset, learn, t)
        score = read.joined("score").astype(np.float64)
        answers = {"sdm": (read.joined("sdm").astype(np.int64), score, truth)}
        if read.closest_ranking:
            answers["sdm-closest"] = (read.joined("sdm-closest").astype(np.int64), score, truth)
        if case.protocol.sequence:  # one set of votes serves every length
            votes = _sequence_votes(read.parts.get("nearest", []), read.places, read.frames, len(learnt))
            velocities = sequence_velocities(*case.protocol.velocities)
            for length in case.protocol.sequence:
                answers[f"sequence-{length}"] = (*_sequence_read(votes, length, len(learnt), velocities), truth)
            del votes
        baselines = route_baselines(case.protocol.baselines, learnt, seq, stored[:, sel], items[:, sel], numbers,
                                    tuple(case.protocol.velocities))
        for method in case.protocol.baselines:
            ranked, best = baselines[method]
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
