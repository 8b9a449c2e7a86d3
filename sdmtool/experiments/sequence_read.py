"""Sequence reads of an SDM place memory: the route's learnt frames vote for places, and the votes of
the last k test frames are summed along a few velocity hypotheses (Kanerva 1988, ch. 8 "sequences";
SeqSLAM, Milford and Wyeth 2012).

The place memory
----------------
Each learnt frame t of a route is written to an SDM (bits, the codec's address, Randomised
Reallocation with its copies, as the navigation replay learns) and each hard location written
remembers *which place* it holds. That is Kanerva's memory with one-hot place codes as the datum
(a location's counters for place p count the writes of place p to it), stored sparsely: a CSR of
(location -> places, counts), so 10,000 places need no 10,000 counters per location. A read that
activates a set of locations sums their place codes to a vote vector over places. A binary index
number as the datum would blend, under a read of several locations, into indices never learnt; a
vote vector cannot.

The sequence read
-----------------
For test frame q (causal: frames q - k + 1 .. q only) and velocity v (learnt places per test
frame), the score of end place p is ``sum_j votes[q - j, p - round(v j)]``, j = 0 .. k - 1; the
read is the best p over the velocity hypotheses. Kanerva's k-fold memory reads the sum of k
memories M_1..M_k, M_j learnt with delay j (address: the frame j - 1 steps before, datum: the
place now); M_j's place codes are M_1's shifted by j - 1 places over the very same locations, so
the k-fold read is exactly the v = 1 case here, done in its cheapest form: one memory and k
shifted copies of its vote vectors (no k memories, no k scans).

The theory
----------
:func:`sequence_accuracy` is the probability that the right place wins a k-frame read when each
frame's vote for the right place and for each wrong place are independent counts (Kanerva's noise
model; :func:`frame_vote_pmfs` builds them from the activation probabilities of reallocated copies
and random locations). Summed over k frames, the mean separation grows as k and its spread as
sqrt(k), so the z-score of the right place against a wrong one grows as sqrt(k)
(:func:`separation`).

``SDM`` loads numba on first use; this module imports it lazily so the theory stays light.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sdmtool.errors import UsageError
from sdmtool.memory.activation import hamming_probability

if TYPE_CHECKING:
    from sdmtool.encoding import Codec
    from sdmtool.memory import SDM

ACTIVATIONS = ("memory", "nearest", "weighted")
# SeqSLAM's velocity range (Milford and Wyeth 2012: 0.8 .. 1.2 of the reference speed), 5 steps.
DEFAULT_VELOCITIES = (0.8, 0.9, 1.0, 1.1, 1.2)
VELOCITY_STEP = 0.1
# Nearest locations a frame votes with, per copy of a place: a few places' copies (1 and 10 per
# copy did worse on the Lizard robustness runs).
DEFAULT_K_PER_COPY = 3
# Cues scanned per block when voting: the (block, n_locations) distance block stays modest.
VOTE_BLOCK = 256
_NS_PER_S = 1_000_000_000


class SequenceReadError(UsageError, ValueError):
    """A parameter of the place memory or the sequence read that cannot be used."""


# ----------------------------------------------------------------------------- place memory


class PlaceMemory:
    """An SDM whose hard locations remember the learnt places they hold.

    memory: the SDM the frames are written to (its address selection, radius, k, copies and
        placement are used as they are; locations it held before are ignored: they vote nothing).
    n_places: places are 0 .. n_places - 1 (grows with the largest place written when None).
    """

    def __init__(self, memory: SDM, n_places: int | None = None) -> None:
        self.memory = memory
        self.n_places = 0 if n_places is None else int(n_places)
        self._fixed_places = n_places is not None
        self._pairs_loc: list[np.ndarray] = []
        self._pairs_place: list[np.ndarray] = []
        self._codes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def build(cls, items: np.ndarray, *, places: np.ndarray | None = None,
              address_selection: np.ndarray | Sequence[int] | None = None, copies: int = 1,
              spread: float | None = None, radius: float = 0.0, k: int | None = None,
              seed: int = 0, n_places: int | None = None) -> PlaceMemory:
        """A bits memory with Randomised Reallocation and learning radius 0 (as the navigation
        replay learns: each frame gets ``copies`` locations of its own, ``spread`` bits from its
        address; identical addresses share them), with ``items`` written as ``places``
        (default: item t is place t)."""
        from sdmtool.memory import SDM

        items = np.asarray(items)
        memory = SDM(storage="bits", item_width=int(items.shape[1]),
                     address_selection=address_selection, radius=radius, learn_radius=0,
                     copies=copies, placement="reallocation", seed=seed, spread=spread, k=k)
        memory.reserve(copies * len(items))
        return cls(memory, n_places).learn(items, places)

    def write(self, item: np.ndarray, place: int) -> np.ndarray:
        """Write one learnt frame as ``place``; returns the locations written."""
        place = int(place)
        if place < 0 or (self._fixed_places and place >= self.n_places):
            raise SequenceReadError(f"place must be in [0, {self.n_places}), got {place}.")
        rows = np.asarray(self.memory.write(item), dtype=np.int64)
        self._pairs_loc.append(rows)
        self._pairs_place.append(np.full(rows.size, place, dtype=np.int64))
        if not self._fixed_places:
            self.n_places = max(self.n_places, place + 1)
        self._codes = None
        return rows

    def learn(self, items: np.ndarray, places: np.ndarray | Iterable[int] | None = None) -> PlaceMemory:
        """Write frames in order (item t as ``places[t]``, default t); returns self."""
        items = np.asarray(items)
        where = np.arange(len(items)) if places is None else np.asarray(list(places), dtype=np.int64)
        if where.shape != (len(items),):
            raise SequenceReadError(f"learn() needs one place per item, got {where.shape[0]} "
                                    f"places for {len(items)} items.")
        for item, place in zip(items, where, strict=True):
            self.write(item, int(place))
        return self

    def place_codes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR of the place codes: (ptr, places, counts); location i holds ``places[ptr[i]:ptr[i+1]]``
        (ascending), each written ``counts`` times: the non-zero entries of its one-hot sums."""
        if self._codes is None:
            n_loc = int(self.memory.n_locations_)
            ptr = np.zeros(n_loc + 1, dtype=np.int64)
            if self._pairs_loc:
                loc = np.concatenate(self._pairs_loc)
                place = np.concatenate(self._pairs_place)
                key, counts = np.unique(loc * max(self.n_places, 1) + place, return_counts=True)
                loc_of, places = np.divmod(key, max(self.n_places, 1))
                np.cumsum(np.bincount(loc_of, minlength=n_loc), out=ptr[1:])
            else:
                places = counts = np.zeros(0, dtype=np.int64)
            self._codes = (ptr, places.astype(np.int64), counts.astype(np.int64))
        return self._codes

    def activation(self, cues: np.ndarray, *, mode: str = "weighted", k: int | None = None,
                   radius: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Activated (cue row, location, weight) triples, from the memory's batched distance scan
        (``SDM.distances_many``).

        mode "memory": the memory's own rule (its ``k`` nearest when set, else every location
            within ``radius``, default its radius), weight 1: Kanerva's read.
        mode "nearest": the ``k`` nearest locations (ties by lower index, as ``SDM.activate``),
            weight 1.
        mode "weighted": the ``k`` nearest, weighted (d_(k+1) - d) / (d_(k+1) - d_1) (Dudani's
            distance-weighted k-NN, zero at the first location left out).
        k: for "nearest" and "weighted", default ``DEFAULT_K_PER_COPY`` x the memory's copies.

        Why "weighted" is the default: the frames of one test run lie at very different distances
        from the memory (light, offsets), so a radius that activates a few locations for one frame
        activates half the route for another, and equal votes tie, the tie going to the lower
        place. k nearest gives every frame the same say; the weights keep the order of distances
        that equal votes throw away. Measured on the Lizard robustness runs (learn lizard_learn,
        read lizard_robust1..6, nbc, 1 copy, truth = nearest learnt pose), exact recall@1 at
        k = 10 / 30 frames: weighted (3 nearest) 0.79 / 0.87, nearest (3, equal votes) 0.45 / 0.66,
        radius 1.2 x noise 0.11 / 0.16; the single-frame closest read 0.72.
        """
        if mode not in ACTIVATIONS:
            raise SequenceReadError(f"activation mode must be one of {ACTIVATIONS}, got {mode!r}.")
        memory = self.memory
        if mode == "memory" and memory.k is not None:
            mode, k = "nearest", int(memory.k)
        if mode != "memory":
            if k is None:
                k = DEFAULT_K_PER_COPY * int(memory.copies)
            if int(k) < 1:
                raise SequenceReadError(f"activation {mode!r} needs k >= 1 nearest locations, got {k!r}.")
            k = int(k)
        r = float(memory.radius if radius is None else radius)
        cues = np.asarray(cues)
        rows_out, locs_out, w_out = [], [], []
        for start in range(0, len(cues), VOTE_BLOCK):
            d = memory.distances_many(cues[start: start + VOTE_BLOCK])
            if mode == "memory":
                rows, locs = np.nonzero(d <= r)
                weights = np.ones(rows.size, dtype=np.float64)
            else:
                rows, locs, weights = nearest_weighted(d, k, mode == "weighted")
            rows_out.append(rows + start)
            locs_out.append(locs)
            w_out.append(weights)
        if not rows_out:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, np.zeros(0, dtype=np.float64)
        return (np.concatenate(rows_out).astype(np.int64), np.concatenate(locs_out).astype(np.int64),
                np.concatenate(w_out))

    def votes(self, cues: np.ndarray, *, activation: str = "weighted", k: int | None = None,
              radius: float | None = None) -> np.ndarray:
        """(n_cues, n_places) float64 votes: per cue, the sum over its activated locations of
        weight x that location's place code (see :meth:`activation`)."""
        cues = np.asarray(cues)
        if cues.ndim == 1:
            cues = cues[None, :]
        rows, locs, weights = self.activation(cues, mode=activation, k=k, radius=radius)
        return place_votes(self.place_codes(), rows, locs, weights, len(cues), self.n_places)


def place_votes(codes: tuple[np.ndarray, np.ndarray, np.ndarray], rows: np.ndarray,
                locs: np.ndarray, weights: np.ndarray, n_cues: int, n_places: int) -> np.ndarray:
    """Sum the CSR place codes of activated locations into (n_cues, n_places) votes."""
    ptr, places, counts = codes
    per_loc = ptr[locs + 1] - ptr[locs]
    total = int(per_loc.sum())
    votes = np.zeros(n_cues * n_places, dtype=np.float64)
    if total:
        # The CSR entries of every activated location, one after another, without a Python loop.
        first = np.cumsum(per_loc) - per_loc
        entry = np.repeat(ptr[locs] - first, per_loc) + np.arange(total)
        votes += np.bincount(np.repeat(rows, per_loc) * n_places + places[entry],
                             weights=np.repeat(weights, per_loc) * counts[entry],
                             minlength=n_cues * n_places)
    return votes.reshape(n_cues, n_places)


def nearest_first(d: np.ndarray, take: int) -> np.ndarray:
    """The columns of the `take` smallest entries of each row of ``d``, smallest first, ties by
    lower index: what a stable sort gives, on every CPU (numpy's partition picks among equal
    values by its SIMD path, so a partition on the values alone differs between CPUs)."""
    m, n = d.shape
    take = min(take, n)
    if np.issubdtype(d.dtype, np.integer) and n * (int(d.max(initial=0)) + 1) < 2 ** 62:
        # Distinct keys distance * n + index: a partition then gives the same set as a stable
        # sort at O(n) per row.
        key = d.astype(np.int64) * n + np.arange(n, dtype=np.int64)
        part = np.argpartition(key, take - 1, axis=1)[:, :take] if take < n else np.tile(np.arange(n), (m, 1))
        return np.take_along_axis(part, np.argsort(np.take_along_axis(key, part, axis=1), axis=1), axis=1)
    return np.argsort(d, axis=1, kind="stable")[:, :take]


def nearest_weighted(d: np.ndarray, k: int, weighted: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(row, location, weight) of the k nearest locations per row of ``d``; ties by lower index."""
    m, n = d.shape
    take = min(k + 1 if weighted else k, n)
    if take == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0, dtype=np.float64)
    order = nearest_first(d, take)
    dist = np.take_along_axis(d, order, axis=1).astype(np.float64)
    kept = min(k, n)
    if weighted:
        zero = dist[:, kept] if take > kept else dist[:, -1] + 1.0  # fewer than k + 1 locations
        span = (zero - dist[:, 0])[:, None]
        safe = np.where(span > 0, span, 1.0)
        w = np.where(span > 0, (zero[:, None] - dist[:, :kept]) / safe, 1.0)
    else:
        w = np.ones((m, kept), dtype=np.float64)
    rows = np.repeat(np.arange(m, dtype=np.int64), kept)
    return rows, order[:, :kept].ravel().astype(np.int64), w.ravel()


# ----------------------------------------------------------------------------- sequence read


@dataclass(frozen=True)
class SequenceRead:
    """What a sequence read returns, one row per test frame.

    best: the best place (highest score; ties by lower place, then the first velocity listed).
    score: its sequence score.
    margin: score minus the best score outside ``best +- exclude`` places (a confidence for
        precision-recall that, unlike the raw score, does not grow with the votes' scale).
    top: the ranked top-N places (best first).
    velocity: the velocity hypothesis of the best place.
    scores: (n_frames, n_places) the best score of every end place over the velocities.
    """

    best: np.ndarray
    score: np.ndarray
    margin: np.ndarray
    top: np.ndarray
    velocity: np.ndarray
    scores: np.ndarray


def contrast_normalise(votes: np.ndarray, window: int) -> np.ndarray:
    """Per frame, each place's votes as a z-score over the ``window`` places centred on it
    (SeqSLAM's local contrast enhancement of its difference rows); a flat window gives 0."""
    votes = np.asarray(votes, dtype=np.float64)
    if window < 1:
        raise SequenceReadError(f"normalisation window must be >= 1 place, got {window}.")
    n = votes.shape[1]
    half = window // 2
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    c1 = np.zeros((votes.shape[0], n + 1))
    c2 = np.zeros((votes.shape[0], n + 1))
    np.cumsum(votes, axis=1, out=c1[:, 1:])
    np.cumsum(votes * votes, axis=1, out=c2[:, 1:])
    count = (hi - lo).astype(np.float64)
    mean = (c1[:, hi] - c1[:, lo]) / count
    var = np.maximum((c2[:, hi] - c2[:, lo]) / count - mean * mean, 0.0)
    std = np.sqrt(var)
    # Relative floor: cumulative sums leave rounding residue where the window is flat.
    flat = std <= 1e-9 * np.maximum(np.abs(mean), 1.0)
    return np.where(flat, 0.0, (votes - mean) / np.where(flat, 1.0, std))


def sequence_velocities(slowest: float, fastest: float) -> tuple[float, ...]:
    """The hypotheses from `slowest` to `fastest` learnt places per test frame in steps of
    VELOCITY_STEP (the last one `fastest` itself when the range is not a whole number of steps):
    (0.8, 1.2) gives DEFAULT_VELOCITIES."""
    if not 0 < slowest <= fastest:
        raise SequenceReadError(f"velocities need 0 < slowest <= fastest, got {slowest} and {fastest}.")
    n = int(np.floor((fastest - slowest) / VELOCITY_STEP + 1e-9))
    steps = [round(slowest + VELOCITY_STEP * i, 10) for i in range(n + 1)]
    return tuple(steps if steps[-1] >= fastest - 1e-9 else [*steps, fastest])


def velocity_shifts(length: int, velocities: Sequence[float]) -> list[tuple[float, np.ndarray]]:
    """Per velocity, the place shift round(v j) of frame q - j, j = 0 .. length - 1 (half up);
    velocities giving the same shifts are kept once (the first listed)."""
    seen: set[tuple[int, ...]] = set()
    out = []
    for v in velocities:
        shifts = np.floor(float(v) * np.arange(length) + 0.5).astype(np.int64)
        key = tuple(shifts.tolist())
        if key not in seen:
            seen.add(key)
            out.append((float(v), shifts))
    return out


def sequence_scores(votes: np.ndarray, length: int,
                    velocities: Sequence[float] = DEFAULT_VELOCITIES) -> tuple[np.ndarray, np.ndarray]:
    """(scores, velocity) for every test frame and end place: the best over ``velocities`` of
    ``sum_j votes[q - j, p - round(v j)]``, j = 0 .. length - 1, terms before the first frame or
    the first place left out (so early frames read the shorter sequence they have: causal).

    Cost O(len(velocities) x length x n_frames x n_places), i.e. per new frame
    O(len(velocities) x length x n_places): the same as one SeqSLAM search row."""
    votes = np.asarray(votes, dtype=np.float64)
    if length < 1:
        raise SequenceReadError(f"sequence length must be >= 1 frame, got {length}.")
    if not velocities:
        raise SequenceReadError("sequence read needs at least one velocity hypothesis.")
    n_q, n_p = votes.shape
    best = np.full((n_q, n_p), -np.inf)
    best_v = np.zeros((n_q, n_p))
    acc = np.empty((n_q, n_p))
    for v, shifts in velocity_shifts(length, velocities):
        acc[:] = 0.0
        for j, s in enumerate(shifts):
            if j >= n_q or s >= n_p:
                break  # shifts only grow: nothing further is in range
            # frame q - j votes for place p - s: row q takes row q - j shifted right by s
            acc[j:, s:] += votes[: n_q - j, : n_p - s]
        better = acc > best
        best[better] = acc[better]
        best_v[better] = v
    return best, best_v


def sequence_read(votes: np.ndarray, length: int = 10, *,
                  velocities: Sequence[float] = DEFAULT_VELOCITIES, normalise: int | None = None,
                  exclude: int = 2, top: int = 5) -> SequenceRead:
    """The causal sequence read of per-frame place votes (n_frames, n_places), frames in order.

    length: frames per sequence (k; 1 is the single-frame read). normalise: window (places) of the
    per-frame contrast normalisation (:func:`contrast_normalise`), None for raw votes (the
    default: on the Lizard robustness runs a window of 11 places lowered exact recall@1 of the
    weighted votes from 0.79 / 0.87 to 0.76 / 0.86 at k = 10 / 30). exclude: the margin compares
    with the best place further than this from the best. top: places ranked.

    Lines that would need a place before the first keep the terms they have: with votes >= 0 a
    shorter line can only lose; with normalised votes (negative too) it may win on fewer terms
    (baselines.seqslam drops such lines instead).
    """
    votes = np.asarray(votes, dtype=np.float64)
    if votes.ndim != 2 or votes.shape[1] == 0:
        raise SequenceReadError(f"votes must be (n_frames, n_places) with places, got {votes.shape}.")
    if normalise is not None:
        votes = contrast_normalise(votes, normalise)
    scores, vel = sequence_scores(votes, length, velocities)
    n_q, n_p = scores.shape
    rows = np.arange(n_q)
    best = np.argmax(scores, axis=1)
    score = scores[rows, best]
    places = np.arange(n_p)
    outside = np.where(np.abs(places[None, :] - best[:, None]) > exclude, scores, -np.inf)
    second = outside.max(axis=1) if n_p else np.full(n_q, -np.inf)
    margin = score - second  # +inf where nothing lies outside the window
    n_top = min(int(top), n_p)
    ranked = np.argsort(-scores, axis=1, kind="stable")[:, :n_top]
    return SequenceRead(best=best.astype(np.int64), score=score, margin=margin,
                        top=ranked.astype(np.int64), velocity=vel[rows, best], scores=scores)


# Frames per block of sequence_top: its (block, places) float64 score arrays stay near this size.
_TOP_BLOCK_CELLS = 2_000_000


def sequence_top(votes: np.ndarray, length: int = 10, *,
                 velocities: Sequence[float] = DEFAULT_VELOCITIES, exclude: int = 2,
                 top: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(top, margin) of :func:`sequence_read` on raw votes, the same numbers, block by block of
    frames: each block reads its own frames and the length - 1 before them (the terms a causal
    line reaches), so no (n_frames, n_places) score, velocity or ranking matrix exists at once
    (three of them are 2.4 GB on a 10,000-frame route), and the top places come from a partition
    rather than a sort of every row."""
    from sdmtool.experiments.baselines import ranked_from_matrix  # numba: only when a read needs it

    votes = np.asarray(votes, dtype=np.float64)
    if votes.ndim != 2 or votes.shape[1] == 0:
        raise SequenceReadError(f"votes must be (n_frames, n_places) with places, got {votes.shape}.")
    if length < 1:
        raise SequenceReadError(f"sequence length must be >= 1 frame, got {length}.")
    n_q, n_p = votes.shape
    n_top = min(int(top), n_p)
    ranked = np.empty((n_q, n_top), dtype=np.int64)
    margin = np.empty(n_q, dtype=np.float64)
    places = np.arange(n_p)
    step = max(1, _TOP_BLOCK_CELLS // n_p)
    for q0 in range(0, n_q, step):
        q1 = min(n_q, q0 + step)
        h0 = max(0, q0 - (length - 1))
        scores = sequence_scores(votes[h0:q1], length, velocities)[0][q0 - h0:]
        rows = np.arange(q1 - q0)
        best = np.argmax(scores, axis=1)
        score = scores[rows, best]
        outside = np.where(np.abs(places[None, :] - best[:, None]) > exclude, scores, -np.inf)
        margin[q0:q1] = score - outside.max(axis=1)
        if n_top:
            # The n lowest of -scores, ties by the lower place: a stable sort's first n_top.
            ranked[q0:q1] = ranked_from_matrix(-scores, n_top)[0]
    return ranked, margin


# ----------------------------------------------------------------------------- route helpers


def route_items(codec: Codec, fields: Mapping[str, np.ndarray], seq_id: int) -> np.ndarray:
    """A navigation run's items as the replay encodes them (image, seq_id, i, timestamp, motion).

    The same records as ``experiments.setup.run_records``, written here because setup imports the
    recipe layer, which is being moved (this module stays below it)."""
    n = len(fields["log_time_ns"])
    records = {
        "image": fields["image"],
        "seq_id": np.full(n, seq_id, dtype=np.uint32),
        "i": np.arange(n).astype(np.uint32),
        "timestamp": (fields["stamp_ns"] // _NS_PER_S).astype(np.uint32),
        "motion": fields["motion"].astype(np.uint8),
    }
    return codec.encode(records)


# ----------------------------------------------------------------------------- theory


def _log_comb(n: int, k: np.ndarray) -> np.ndarray:
    k = np.asarray(k, dtype=np.float64)
    lg = np.vectorize(math.lgamma, otypes=[np.float64])
    return math.lgamma(n + 1) - lg(k + 1) - lg(n - k + 1)


def copy_activation_probability(width: int, radius: float, cue_bits: int, spread: int) -> float:
    """P(a copy ``spread`` random bits from an address lies within ``radius`` of a cue ``cue_bits``
    random bits from it): their distance is cue_bits + spread - 2H, H ~ Hypergeometric(width,
    cue_bits, spread) the flips they share."""
    d, s = int(cue_bits), int(spread)
    if not 0 <= d <= width or not 0 <= s <= width:
        raise SequenceReadError(f"cue_bits and spread must be in [0, {width}], got {d} and {s}.")
    h = np.arange(max(0, s + d - width), min(s, d) + 1)
    logs = _log_comb(d, h) + _log_comb(width - d, s - h) - _log_comb(width, np.array(s))
    inside = d + s - 2 * h <= math.floor(radius)
    return float(np.exp(logs[inside]).sum()) if inside.any() else 0.0


def _binomial_pmf(n: int, p: float) -> np.ndarray:
    j = np.arange(n + 1, dtype=np.float64)
    if p <= 0.0 or p >= 1.0:
        return (j == (0 if p <= 0.0 else n)).astype(np.float64)
    return np.exp(_log_comb(n, j) + j * math.log(p) + (n - j) * math.log1p(-p))


def frame_vote_pmfs(width: int, radius: float, cue_bits: int, spread: int,
                    copies: int) -> tuple[np.ndarray, np.ndarray]:
    """Kanerva's noise model of one frame's votes in a reallocation memory, radius activation:
    (pmf of the right place's count, pmf of one wrong place's count), each over 0 .. copies.

    Right place: the cue is ``cue_bits`` from its address, its ``copies`` copies ``spread`` from
    it: Binomial(copies, copy_activation_probability). Wrong place: a random address, so at
    Delta ~ Binomial(width, 1/2) from the cue, and its copies then fire together (they are only
    ``spread`` apart): the mixture over Delta of Binomial(copies, P(fire | Delta)). With spread 0
    and one copy the wrong count is Bernoulli(hamming_probability(width, radius)), Kanerva's p."""
    right = _binomial_pmf(copies, copy_activation_probability(width, radius, cue_bits, spread))
    sd = math.sqrt(width) / 2
    lo, hi = max(0, int(width / 2 - 12 * sd)), min(width, int(width / 2 + 12 * sd) + 1)
    deltas = np.arange(lo, hi + 1)
    weight = np.exp(_log_comb(width, deltas) - width * math.log(2.0))
    wrong = np.zeros(copies + 1)
    for delta, w in zip(deltas, weight, strict=True):
        if delta - spread > radius:  # too far for any copy: all mass on 0
            wrong[0] += w
            continue
        if delta + spread <= radius:  # every copy within reach
            wrong[copies] += w
            continue
        wrong += w * _binomial_pmf(copies, copy_activation_probability(width, radius, int(delta), spread))
    # the tails beyond 12 sd hold nothing at double precision; put their share on 0 votes
    wrong[0] += max(0.0, 1.0 - wrong.sum())
    if spread == 0 and copies == 1:  # the closed form, to the last bit
        p = hamming_probability(width, radius)
        wrong = np.array([1.0 - p, p])
    return right, wrong / wrong.sum()


def _win_probability(right: np.ndarray, wrong: np.ndarray, n_wrong: int) -> float:
    """P(the right count beats ``n_wrong`` independent wrong counts; ties broken at random)."""
    size = max(len(right), len(wrong))
    r = np.pad(right, (0, size - len(right)))
    f = np.pad(wrong, (0, size - len(wrong)))
    below = np.concatenate([[0.0], np.cumsum(f)[:-1]])  # P(W < s)
    n1 = n_wrong + 1
    g = np.empty(size)
    # sum_j C(n, j) f^j below^(n-j) / (j + 1) = ((below + f)^(n+1) - below^(n+1)) / ((n+1) f)
    for s in range(size):
        if f[s] <= 0.0:
            g[s] = below[s] ** n_wrong
        elif below[s] <= 0.0:
            g[s] = f[s] ** n_wrong / n1
        else:  # in log form: no cancellation when f is small against below
            g[s] = below[s] ** n1 * math.expm1(n1 * math.log1p(f[s] / below[s])) / (n1 * f[s])
    return float(min(1.0, (r * g).sum()))


def sequence_accuracy(lengths: Iterable[int], right_pmf: np.ndarray, wrong_pmf: np.ndarray,
                      n_places: int) -> np.ndarray:
    """Expected accuracy (probability the right place wins) of a k-frame sequence read, per k in
    ``lengths``: the right place's k-frame sum (k-fold convolution of ``right_pmf``) against
    n_places - 1 independent wrong sums (of ``wrong_pmf``), ties broken at random.

    This is the k-fold memory's read (one velocity, raw votes, every term in range); several
    velocity hypotheses add competitors that share most of their terms and are not modelled."""
    ks = [int(k) for k in lengths]
    if any(k < 1 for k in ks):
        raise SequenceReadError(f"sequence lengths must be >= 1, got {ks}.")
    right_pmf = np.asarray(right_pmf, dtype=np.float64)
    wrong_pmf = np.asarray(wrong_pmf, dtype=np.float64)
    out = np.empty(len(ks))
    r, w, at = right_pmf, wrong_pmf, 1
    for i, k in sorted(enumerate(ks), key=lambda x: x[1]):
        while at < k:
            r, w, at = np.convolve(r, right_pmf), np.convolve(w, wrong_pmf), at + 1
        out[i] = _win_probability(r, w, n_places - 1)
    return out


def separation(lengths: Iterable[int], right_pmf: np.ndarray, wrong_pmf: np.ndarray) -> np.ndarray:
    """z-score of the right place's k-frame sum against one wrong place's:
    sqrt(k) (mu_right - mu_wrong) / sqrt(var_right + var_wrong)."""
    def moments(pmf: np.ndarray) -> tuple[float, float]:
        x = np.arange(len(pmf))
        mu = float((x * pmf).sum())
        return mu, float(((x - mu) ** 2 * pmf).sum())

    (mr, vr), (mw, vw) = moments(np.asarray(right_pmf)), moments(np.asarray(wrong_pmf))
    scale = math.sqrt(vr + vw) if vr + vw > 0 else float("inf")
    return np.sqrt(np.asarray(list(lengths), dtype=np.float64)) * (mr - mw) / scale
