"""Theory checks on random data, each measured against its formula with a stated tolerance.

- ``activation``: with uniform random hard locations, the fraction a random cue activates is the
  binomial CDF P(X <= r), X ~ Binomial(D, 1/2) (Kanerva 1988, ch. 6): each (D, r) pair over
  `queries` random cues against `n_locations` locations; tolerance 3 standard errors.
- ``designs``: each activation design against its own formula at `theory.n_locations` locations
  (binomial for Hamming, 2^-k and its binomial tail for selected coordinates, the hypergeometric
  for the hyperplane): the fraction and the mean number of activated locations; 3 standard errors.
- ``recall-noise`` / ``capacity``: Kanerva's counters memory (write to every location within the
  radius, read the sign of the sum) with random items; the bit errors of one read against
  Kanerva's signal-to-noise estimate (below); tolerance 0.01 + 3 standard errors.
- ``partial-cue``: the paper's "knowing only 20 % of the bits and setting the remaining 80 % at
  random should be enough to statistically retrieve the right datum with a 0.6 probability":
  the share of such cues from which iterated reading reaches the stored datum, per memory size,
  radius and number of stored items.
- ``sequence``: the memory's k-fold sequence read (experiments/sequence_read.py: reallocated
  copies, radius activation, place votes summed along velocity 1) on one route of random places,
  its accuracy for each k against ``sequence_accuracy`` (Kanerva's noise model of one frame's
  votes, summed over k frames); tolerance 0.01 + 3 standard errors.

Kanerva's estimate, as used here: the read at x' (d bits from the stored x) sums, per bit, the
stored ±1 of every item t weighted by n_t = |A(x') ∩ A(x_t)|, the locations both activate. The
signal is n_x, Binomial(N, p2(d)) with p2(d) the probability that a random location lies within
r of both x and x'; each of the T - 1 other (random) items adds a fair ±n_t with n_t about
Binomial(N p, p), so the noise variance is (T - 1) (N p^2 (1 - p) + (N p^2)^2). A bit is wrong
with probability E[Phi(-n_x / sigma)], averaged over n_x (1/2 where n_x = 0).
"""

from __future__ import annotations

import math

import numpy as np

from sdmtool.experiments.sequence_read import (
    PlaceMemory,
    frame_vote_pmfs,
    separation,
    sequence_accuracy,
    sequence_scores,
)
from sdmtool.memory import SDM
from sdmtool.memory.activation import (
    hamming_probability,
    hyperplane_probability,
    karlsson_activated,
    selected_probability,
)
from sdmtool.recipe.model import Case

SE_TOLERANCE = 3.0          # activation checks: standard errors
RECALL_TOLERANCE = 0.01     # recall checks: absolute bit-error share, on top of 3 standard errors
PARTIAL_TARGET = 0.6        # the paper's retrieval probability
CLOSE_SHARE = 0.01          # partial cue: "retrieved" = final read within 1 % of the bits
SEQUENCE_TOLERANCE = 0.01   # sequence: absolute accuracy, on top of 3 standard errors
# The k-fold memory's read is the velocity-1 line (sequence_read.py); the theory models no other.
SEQUENCE_VELOCITIES = (1.0,)


def binomial_cdf(r: int, n: int, p: float = 0.5) -> float:
    """P(X <= r) for X ~ Binomial(n, p), summed in log space so n = 82,024 neither overflows nor underflows."""
    if r < 0:
        return 0.0
    if r >= n:
        return 1.0
    k = np.arange(r + 1, dtype=np.float64)
    log_terms = (
        math.lgamma(n + 1)
        - np.array([math.lgamma(x + 1) + math.lgamma(n - x + 1) for x in k])
        + k * math.log(p)
        + (n - k) * math.log1p(-p)
    )
    top = log_terms.max()
    return float(min(1.0, math.exp(top) * np.exp(log_terms - top).sum()))


def default_radii(dim: int) -> list[int]:
    """Radii around the mean distance D/2 giving activations from about 0.1 % to 16 %."""
    sd = math.sqrt(dim) / 2
    return [int(dim / 2 - z * sd) for z in (3.0, 2.33, 1.0)]


def _binomial_pmf(n: int, p: float) -> np.ndarray:
    """P(X = j), j = 0..n, X ~ Binomial(n, p), in log space."""
    j = np.arange(n + 1, dtype=np.float64)
    lg = np.array([math.lgamma(x + 1) for x in range(n + 1)])
    if p <= 0.0 or p >= 1.0:
        return (j == (0 if p <= 0 else n)).astype(np.float64)
    return np.exp(lg[n] - lg - lg[::-1] + j * math.log(p) + (n - j) * math.log1p(-p))


def both_within(width: int, radius: int, d: int) -> float:
    """p2(d): probability that a uniform random address lies within ``radius`` of two addresses
    ``d`` bits apart (a of the width - d shared bits and b of the d differing ones disagree with
    the first: distances a + b and a + d - b)."""
    pa, pb = _binomial_pmf(width - d, 0.5), _binomial_pmf(d, 0.5)
    a = np.arange(width - d + 1)[:, None]
    b = np.arange(d + 1)[None, :]
    inside = (a + b <= radius) & (a + d - b <= radius)
    return float((np.outer(pa, pb) * inside).sum())


def predicted_bit_errors(width: int, n_locations: int, radius: int, items: int, d: int) -> float:
    """Kanerva's estimate of the share of wrong bits in one read d bits from a stored item."""
    p = hamming_probability(width, radius)
    p2 = both_within(width, radius, d)
    variance = (items - 1) * (n_locations * p * p * (1 - p) + (n_locations * p * p) ** 2)
    signal = np.arange(n_locations + 1, dtype=np.float64)
    weights = _binomial_pmf(n_locations, p2)
    keep = weights > 1e-15  # the tail beyond adds nothing at double precision
    signal, weights = signal[keep], weights[keep]
    if variance <= 0:
        wrong = np.where(signal > 0, 0.0, 0.5)
    else:
        wrong = 0.5 * np.array([math.erfc(s / math.sqrt(2 * variance)) for s in signal])
    return float((weights * wrong).sum() / weights.sum())


def _flip(rng: np.random.Generator, items: np.ndarray, bits: int) -> np.ndarray:
    """Each item with exactly ``bits`` random bits flipped."""
    out = items.copy()
    for row in out:
        row[rng.choice(items.shape[1], size=bits, replace=False)] ^= 1
    return out


def _kanerva_memory(width: int, n_locations: int, radius: int, seed: int) -> SDM:
    # Kanerva's memory: counters, uniform locations, one radius for writing and reading.
    return SDM(storage="counters", item_width=width, radius=radius, learn_radius=None,
               n_locations=n_locations, placement="uniform", seed=seed)


# ------------------------------------------------------------------------------ checks

def activation_check(case: Case) -> list[dict]:
    """Kanerva's binomial at each (D, r) of protocol.dimensions x protocol.radii."""
    p = case.protocol
    rng = np.random.default_rng(p.seed)
    rows = []
    for dim in p.dimensions:
        memory = SDM(storage="bits", item_width=dim, address_selection=None, radius=0.0, copies=1,
                     placement="uniform", n_locations=p.n_locations, seed=p.seed)
        cues = rng.integers(0, 2, size=(p.queries, dim), dtype=np.uint8)
        distances = memory.distances_many(cues)
        for r in p.radii or default_radii(dim):
            expected = binomial_cdf(r, dim)
            measured = float((distances <= r).mean())
            trials = distances.size
            stderr = math.sqrt(max(expected * (1 - expected), 1e-12) / trials)
            rows.append({"dimension": dim, "radius": r, "expected_fraction": expected,
                         "measured_fraction": measured,
                         "standard_errors_apart": abs(measured - expected) / stderr,
                         "trials": trials})
    return rows


def _design_points(t) -> list[tuple[str, int | None, int, int | None]]:
    """(design, k, radius, ones in the cue or None for fair random cues)."""
    radii = [default_radii(t.width)[0], default_radii(t.width)[1]]
    points: list[tuple[str, int | None, int, int | None]] = [("hamming", None, r, None) for r in radii]
    points += [("selected-coordinates", k, r, None) for k in t.selected_k for r in (0, 1)]
    points += [("hyperplane", k, r, t.hyperplane_ones) for k in t.hyperplane_k for r in (0, 1)]
    points += [("karlsson", k, r, None) for k in t.selected_k for r in (0, 1)]
    return points


def designs_check(case: Case) -> list[dict]:
    """Each design's activation at theory.n_locations against its own formula."""
    t, seed = case.protocol.theory, case.protocol.seed
    rows = []
    for number, (design, k, radius, ones) in enumerate(_design_points(t)):
        rng = np.random.default_rng([seed, number])
        # Karlsson's masks carry 2^k locations each: as many masks as reach n_locations.
        n = -(-t.n_locations // 2 ** k) * 2 ** k if design == "karlsson" else t.n_locations
        memory = SDM(storage="bits", item_width=t.width, radius=radius, n_locations=n,
                     placement="uniform", seed=seed + number, activation=design, activation_k=k)
        if ones is None:
            cues = rng.integers(0, 2, size=(t.queries, t.width), dtype=np.uint8)
        else:  # Jaeckel's sparse addresses: exactly `ones` ones
            cues = np.zeros((t.queries, t.width), dtype=np.uint8)
            for cue in cues:
                cue[rng.choice(t.width, size=ones, replace=False)] = 1
        if design == "hamming":
            expected = hamming_probability(t.width, radius)
            formula = f"P(Binomial({t.width}, 1/2) <= {radius})"
        elif design == "selected-coordinates":
            expected = selected_probability(k, radius)
            formula = f"sum_(j<={radius}) C({k}, j) / 2^{k}"
        elif design == "hyperplane":
            expected = hyperplane_probability(t.width, ones, k, radius)
            formula = f"sum_(j<={radius}) C({t.width - ones}, j) C({ones}, {k}-j) / C({t.width}, {k})"
        else:  # the same fraction as Jaeckel's, but exactly so for every cue: no spread at all
            expected = karlsson_activated(k, radius, n // 2 ** k) / n
            formula = f"exactly {n // 2 ** k} masks x sum_(j<={radius}) C({k}, j) per cue"
        activated = (memory.distances_many(cues) <= radius).sum(axis=1)
        trials = t.queries * n
        measured = float(activated.sum() / trials)
        stderr = math.sqrt(max(expected * (1 - expected), 1e-12) / trials)
        if design == "karlsson":  # every cue exactly
            within = bool((activated == round(expected * n)).all())
        else:
            within = abs(measured - expected) <= SE_TOLERANCE * stderr
        rows.append({"design": design, "k": k, "radius": radius, "cue_ones": ones, "formula": formula,
                     "expected_fraction": expected, "measured_fraction": measured,
                     "expected_activated": expected * n,
                     "measured_activated": float(activated.mean()),
                     "standard_errors_apart": abs(measured - expected) / stderr,
                     "within_tolerance": within,
                     "locations": n, "queries": t.queries})
    return rows


def _recall_row(memory: SDM, items: np.ndarray, cues: np.ndarray, noise: int, n_items: int) -> dict:
    """One read per cue, scored as Kanerva's memory reads (his estimate's read-out) and as ours.

    Where no written location fires, his memory sums nothing: its counters' zero sums give the
    tie bits, half of them wrong on average, which his estimate counts. Ours falls back to the
    nearest written location (`measured_with_fallback`). The tolerance is judged on his."""
    t_width, n = items.shape[1], memory.n_locations_
    recalls = memory.read_many(cues)
    ours = np.array([np.count_nonzero(r.data != x) for r, x in zip(recalls, items, strict=True)]) / t_width
    fallback = np.array([r.fallback for r in recalls], dtype=bool)
    his = np.where(fallback, np.count_nonzero(memory.tie_bits_ != items, axis=1) / t_width, ours)
    predicted = predicted_bit_errors(t_width, n, int(memory.radius), n_items, noise)
    stderr = float(his.std(ddof=1) / math.sqrt(his.size)) if his.size > 1 else 0.0
    return {"noise_bits": noise, "stored_items": n_items, "predicted_bit_errors": predicted,
            "measured_bit_errors": float(his.mean()), "standard_error": stderr,
            "measured_with_fallback": float(ours.mean()),
            "exact_recall": float(np.mean(ours == 0)),
            "reads_from_nearest": int(fallback.sum()),
            "within_tolerance": abs(float(his.mean()) - predicted) <= RECALL_TOLERANCE + 3 * stderr}


def recall_noise_check(case: Case) -> list[dict]:
    """Bit errors of one read against cue noise, theory.items random items stored."""
    t, seed = case.protocol.theory, case.protocol.seed
    rng = np.random.default_rng([seed, 101])
    items = rng.integers(0, 2, size=(t.items, t.width), dtype=np.uint8)
    memory = _kanerva_memory(t.width, t.n_locations, t.radius, seed)
    memory.write_many(items)
    return [_recall_row(memory, items, _flip(rng, items, noise), noise, t.items) for noise in t.noise_bits]


def capacity_check(case: Case) -> list[dict]:
    """Bit errors of one read (theory.capacity_noise_bits from the item) against items stored."""
    t, seed = case.protocol.theory, case.protocol.seed
    rng = np.random.default_rng([seed, 202])
    items = rng.integers(0, 2, size=(max(t.stored_items), t.width), dtype=np.uint8)
    memory = _kanerva_memory(t.width, t.n_locations, t.radius, seed)
    rows, written = [], 0
    for count in sorted(t.stored_items):
        memory.write_many(items[written:count])  # the same memory, loaded further
        written = count
        probe = items[: min(count, t.queries)]
        rows.append(_recall_row(memory, probe, _flip(rng, probe, t.capacity_noise_bits),
                                t.capacity_noise_bits, count))
    return rows


def partial_cues(rng: np.random.Generator, items: np.ndarray, share: float) -> np.ndarray:
    """Cues that keep a random ``share`` of each item's bits and draw the rest at random."""
    cues = items.copy()
    width = items.shape[1]
    unknown = width - int(round(share * width))
    for row in cues:
        where = rng.choice(width, size=unknown, replace=False)
        row[where] = rng.integers(0, 2, size=unknown, dtype=np.uint8)
    return cues


def partial_cue_check(case: Case) -> list[dict]:
    """The share of 20 %-known cues from which iterated reading reaches the stored datum.

    A trial succeeds when, after up to theory.iterations reads each fed back as the next cue
    (stopping at a fixed point), the read-out lies within 1 % of the bits of the datum and no
    read had to fall back to the nearest location (nothing in reach held data)."""
    t, seed = case.protocol.theory, case.protocol.seed
    rows = []
    for n_locations in t.partial_locations:
        for radius in t.partial_radii:
            memory = _kanerva_memory(t.width, n_locations, radius, seed)
            rng = np.random.default_rng([seed, 303, n_locations, radius])
            items = rng.integers(0, 2, size=(max(t.partial_items), t.width), dtype=np.uint8)
            written = 0
            for count in sorted(t.partial_items):
                memory.write_many(items[written:count])
                written = count
                targets = items[np.arange(t.partial_trials) % count]
                cues = partial_cues(rng, targets, t.known_share)
                start = np.count_nonzero(cues != targets, axis=1)
                fell_back = np.zeros(len(cues), dtype=bool)
                for _ in range(t.iterations):
                    recalls = memory.read_many(cues)
                    fell_back |= np.array([r.fallback for r in recalls])
                    read = np.stack([r.data for r in recalls])
                    if np.array_equal(read, cues):
                        break
                    cues = read
                final = np.count_nonzero(cues != targets, axis=1)
                success = (final <= CLOSE_SHARE * t.width) & ~fell_back
                share = float(success.mean())
                low, high = _wilson(int(success.sum()), success.size)
                rows.append({"locations": n_locations, "radius": radius, "stored_items": count,
                             "activation_probability": hamming_probability(t.width, radius),
                             "known_share": t.known_share, "mean_cue_distance": float(start.mean()),
                             "trials": int(success.size), "retrieved": share,
                             "retrieved_low": low, "retrieved_high": high,
                             "reads_from_nearest": int(fell_back.sum()),
                             "mean_final_distance": float(final.mean()),
                             "holds": share >= PARTIAL_TARGET})
    return rows


def _wilson(hits: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson interval of a share (hits may be fractional: the sequence check's ties)."""
    if n == 0:
        return 0.0, 1.0
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _sequence_wins(scores: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per read ending at place ``ends[i]`` (its right place), its share of a win: 1 / m when the
    right place is among m places tied at the top score, else 0. Votes are whole numbers, so ties
    are common; the theory breaks them at random, and this is that coin's expectation."""
    rows = scores[ends]
    top = rows.max(axis=1)
    tied = (rows == top[:, None]).sum(axis=1)
    return np.where(rows[np.arange(ends.size), ends] == top, 1.0 / tied, 0.0)


def sequence_check(case: Case) -> list[dict]:
    """The k-fold sequence read's accuracy for each k of theory.sequence_lengths against
    ``sequence_accuracy``, on one route of theory.sequence_places random places.

    The route is learnt once (reallocation, theory.sequence_copies copies
    theory.sequence_spread bits from each address, radius activation). Each of
    theory.sequence_runs replays flips theory.sequence_cue_bits fresh random bits of every frame;
    its k-frame reads end every k places (windows that share no frame, so the reads of one k are
    independent given the route: 1-frame reads are many, 30-frame ones fewer), offset by the run's
    number so that the reads of all runs end at every place of the route. Every read has all k
    terms of its right place in range; wrong places nearer the route's start than k have fewer (the
    causal read leaves terms before the first place out), which can only lower their scores: at
    most (k - 1) / places of the competitors."""
    t, seed = case.protocol.theory, case.protocol.seed
    lengths = sorted(set(t.sequence_lengths))
    n = t.sequence_places
    rng = np.random.default_rng([seed, 404])
    places = rng.integers(0, 2, size=(n, t.sequence_width), dtype=np.uint8)
    memory = PlaceMemory.build(places, copies=t.sequence_copies, spread=t.sequence_spread,
                               radius=t.sequence_radius, seed=seed)
    wins = np.zeros(len(lengths))
    reads = np.zeros(len(lengths), dtype=np.int64)
    for run in range(t.sequence_runs):
        votes = memory.votes(_flip(rng, places, t.sequence_cue_bits), activation="memory")
        for i, k in enumerate(lengths):
            # the read scores every frame anyway: every k-th is free and shares no frame
            ends = np.arange(k - 1 + run % k, n, k)
            scores, _ = sequence_scores(votes, k, SEQUENCE_VELOCITIES)
            wins[i] += _sequence_wins(scores, ends).sum()
            reads[i] += ends.size
    right, wrong = frame_vote_pmfs(t.sequence_width, t.sequence_radius, t.sequence_cue_bits,
                                   t.sequence_spread, t.sequence_copies)
    predicted = sequence_accuracy(lengths, right, wrong, n)
    z = separation(lengths, right, wrong)
    rows = []
    for k, won, count, expected, sep in zip(lengths, wins, reads.tolist(), predicted, z, strict=True):
        measured = float(won / count)
        low, high = _wilson(float(won), count)  # hits may be shares of ties
        # the floor keeps a prediction of 0 or 1 from asking for an exact match
        stderr = math.sqrt(max(expected * (1 - expected), 1e-4) / count)
        tolerance = SEQUENCE_TOLERANCE + 3 * stderr
        rows.append({"length": k, "places": n, "width": t.sequence_width, "radius": t.sequence_radius,
                     "cue_bits": t.sequence_cue_bits, "copies": t.sequence_copies,
                     "spread": t.sequence_spread, "reads": count,
                     "predicted_accuracy": float(expected), "measured_accuracy": measured,
                     "measured_low": low, "measured_high": high, "standard_error": stderr,
                     "standard_errors_apart": abs(measured - float(expected)) / stderr,
                     "tolerance": tolerance, "separation_z": float(sep),
                     "within_tolerance": bool(abs(measured - float(expected)) <= tolerance)})
    return rows


CHECKS = {"designs": designs_check, "recall-noise": recall_noise_check,
          "capacity": capacity_check, "partial-cue": partial_cue_check, "sequence": sequence_check}


def run_theory(case: Case) -> tuple[dict, dict[str, np.ndarray]]:
    checks = case.protocol.theory.checks
    rows = activation_check(case) if "activation" in checks else []
    worst = max((row["standard_errors_apart"] for row in rows), default=0.0)
    metrics: dict = {"domain": "theory", "activation": rows, "worst_standard_errors": worst,
                     "within_3_se": worst <= SE_TOLERANCE}
    for name, check in CHECKS.items():
        if name in checks:
            metrics[name.replace("-", "_")] = check(case)
    return metrics, {}
