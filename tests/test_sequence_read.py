"""The sequence read of an SDM place memory (sdmtool/experiments/sequence_read.py): ambiguous single
frames resolved by the sequence, causality, place votes against a hand count, and the k-frame
theory against Monte-Carlo runs of its noise model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdmtool.experiments.sequence_read import (
    PlaceMemory,
    SequenceReadError,
    contrast_normalise,
    copy_activation_probability,
    frame_vote_pmfs,
    separation,
    sequence_accuracy,
    sequence_read,
    sequence_scores,
)
from sdmtool.memory import SDM
from sdmtool.memory.activation import hamming_probability


def _flip(rng: np.random.Generator, frames: np.ndarray, bits: int) -> np.ndarray:
    """Each frame with exactly ``bits`` random bits flipped."""
    out = frames.copy()
    for row in out:
        row[rng.choice(frames.shape[1], size=bits, replace=False)] ^= 1
    return out


def _ambiguous_route(width: int = 128, n: int = 20, seed: int = 3) -> np.ndarray:
    """Random views of n places where places 3 and 12 look exactly the same."""
    frames = np.random.default_rng(seed).integers(0, 2, size=(n, width), dtype=np.uint8)
    frames[12] = frames[3]
    return frames


# ---------------------------------------------------------------------------- ambiguity


def test_identical_views_are_resolved_by_the_sequence_and_not_by_one_frame() -> None:
    learnt = _ambiguous_route()
    # spread 0: the second view of the same address lands on the first one's locations (learning
    # radius 0), so those locations hold both places and one frame cannot tell them apart.
    pm = PlaceMemory.build(learnt, copies=2, spread=0, seed=1)
    assert pm.memory.n_locations_ == 2 * (len(learnt) - 1)
    test = _flip(np.random.default_rng(7), learnt, 6)
    truth = np.arange(len(learnt))

    votes = pm.votes(test, activation="weighted", k=2)
    assert votes[3, 3] == votes[3, 12] > 0 and votes[12, 3] == votes[12, 12] > 0
    single = sequence_read(votes, 1)
    assert single.best[3] == single.best[12]  # the same answer for two places: one is wrong
    assert (single.best[[3, 12]] == truth[[3, 12]]).sum() == 1
    # The memory's own closest-location read returns the same learnt view for both frames.
    closest = [r.closest for r in pm.memory.read_many(test[[3, 12]])]
    assert np.array_equal(closest[0], closest[1])

    for length in (3, 5, 10):
        seq = sequence_read(votes, length)
        assert np.array_equal(seq.best, truth), length
        assert seq.margin[12] > 0 and seq.margin[3] > 0
        assert seq.top[12, 0] == 12 and seq.top.shape == (len(learnt), 5)


def test_the_velocity_hypotheses_follow_a_faster_run() -> None:
    rng = np.random.default_rng(11)
    learnt = rng.integers(0, 2, size=(60, 128), dtype=np.uint8)
    learnt[40] = learnt[10]  # ambiguous again
    pm = PlaceMemory.build(learnt, copies=2, spread=0, seed=2)
    # A run 1.2x as fast: test frame q shows place round(1.2 q).
    shown = np.floor(1.2 * np.arange(45) + 0.5).astype(np.int64)
    shown = shown[shown < len(learnt)]
    test = _flip(rng, learnt[shown], 6)
    votes = pm.votes(test, activation="weighted", k=2)
    read = sequence_read(votes, 12, velocities=(0.8, 1.0, 1.2))
    # A line of whole-place shifts round(1.2 j) matches the run's own rounding only once the
    # sequence is long enough: off by at most one place before, exact after.
    assert np.all(np.abs(read.best - shown) <= 1)
    assert np.array_equal(read.best[9:], shown[9:])
    assert np.all(read.velocity[9:] == 1.2)
    fixed = sequence_read(votes, 12, velocities=(1.0,))
    assert np.abs(fixed.best - shown).sum() > 2 * np.abs(read.best - shown).sum()


# ---------------------------------------------------------------------------- causality


@pytest.mark.parametrize("normalise", [None, 5])
def test_a_later_frame_changes_no_earlier_answer(normalise: int | None) -> None:
    rng = np.random.default_rng(5)
    learnt = rng.integers(0, 2, size=(40, 96), dtype=np.uint8)
    pm = PlaceMemory.build(learnt, copies=3, spread=2, seed=4)
    test = _flip(rng, learnt, 10)
    changed = test.copy()
    changed[25] = rng.integers(0, 2, size=96, dtype=np.uint8)
    changed[30:] = changed[30:][::-1]
    a = sequence_read(pm.votes(test, k=6), 10, normalise=normalise)
    b = sequence_read(pm.votes(changed, k=6), 10, normalise=normalise)
    for name in ("best", "score", "margin", "top", "velocity", "scores"):
        assert np.array_equal(getattr(a, name)[:25], getattr(b, name)[:25]), name
    assert not np.array_equal(a.scores[25], b.scores[25])


def test_each_frame_reads_only_the_frames_it_has() -> None:
    votes = np.random.default_rng(0).random((12, 30))
    full, _ = sequence_scores(votes, 6, velocities=(1.0,))
    for q in range(12):
        prefix, _ = sequence_scores(votes[: q + 1], 6, velocities=(1.0,))
        assert np.array_equal(prefix[q], full[q])
    # by hand: frame 7, place 20 sums votes[7 - j, 20 - j], j = 0..5
    assert full[7, 20] == pytest.approx(sum(votes[7 - j, 20 - j] for j in range(6)))
    # frame 2 has only 3 frames; place 1 only the terms with a place >= 0
    assert full[2, 1] == pytest.approx(votes[2, 1] + votes[1, 0])


# ---------------------------------------------------------------------------- place votes


def _tiny_memory() -> tuple[PlaceMemory, dict[int, list[int]], np.ndarray]:
    """A 16-bit memory with a location holding two places and one holding a place twice, and
    the hand record of which places each location was written with."""
    rng = np.random.default_rng(21)
    frames = rng.integers(0, 2, size=(6, 16), dtype=np.uint8)
    memory = SDM(storage="bits", item_width=16, radius=5, learn_radius=1, copies=2,
                 placement="reallocation", spread=1, seed=9)
    pm = PlaceMemory(memory)
    held: dict[int, list[int]] = {}
    # (frame, place): frame 2 learnt twice as place 2, frame 1 learnt again as place 5
    for frame, place in [(0, 0), (1, 1), (2, 2), (3, 3), (4, 4), (2, 2), (1, 5)]:
        for row in pm.write(frames[frame], place):
            held.setdefault(int(row), []).append(place)
    return pm, held, frames


def test_place_votes_equal_a_hand_count_of_activated_locations() -> None:
    pm, held, frames = _tiny_memory()
    assert any(len(set(p)) > 1 for p in held.values())  # shared between places
    assert any(len(p) > len(set(p)) for p in held.values())  # one place written twice
    addresses = pm.memory.addresses_
    rng = np.random.default_rng(8)
    cues = np.concatenate([frames, _flip(rng, frames, 3), rng.integers(0, 2, (4, 16), np.uint8)])
    for radius in (2, 5, 8):
        votes = pm.votes(cues, activation="memory", radius=radius)
        for c, cue in enumerate(cues):
            hand = np.zeros(pm.n_places)
            for loc in range(len(addresses)):
                if np.count_nonzero(addresses[loc] != cue) <= radius:
                    for place in held.get(loc, []):
                        hand[place] += 1
            assert np.array_equal(votes[c], hand), (radius, c)
    # the memory's own radius is the default
    assert np.array_equal(pm.votes(cues, activation="memory"), pm.votes(cues, activation="memory", radius=5))


def test_weighted_votes_equal_a_hand_count_of_the_nearest() -> None:
    pm, held, frames = _tiny_memory()
    addresses = pm.memory.addresses_
    cue = _flip(np.random.default_rng(2), frames[3:4], 2)[0]
    d = np.count_nonzero(addresses != cue, axis=1)
    order = np.argsort(d, kind="stable")  # ties by lower index, as SDM.activate
    k = 4
    zero, first = d[order[k]], d[order[0]]
    hand = np.zeros(pm.n_places)
    plain = np.zeros(pm.n_places)
    for loc in order[:k]:
        for place in held.get(int(loc), []):
            hand[place] += (zero - d[loc]) / (zero - first) if zero > first else 1.0
            plain[place] += 1
    assert np.allclose(pm.votes(cue, activation="weighted", k=k)[0], hand)
    assert np.array_equal(pm.votes(cue, activation="nearest", k=k)[0], plain)
    assert np.array_equal(pm.memory.activate(cue, k=k)[0], order[:k])
    # default: 3 nearest per copy (2 copies)
    assert np.array_equal(pm.votes(cue, activation="nearest")[0],
                          pm.votes(cue, activation="nearest", k=6)[0])


def test_bad_parameters_are_refused() -> None:
    pm, _, frames = _tiny_memory()
    with pytest.raises(SequenceReadError):
        pm.votes(frames, activation="nearest", k=0)
    with pytest.raises(SequenceReadError):
        pm.votes(frames, activation="sum")
    with pytest.raises(SequenceReadError):
        sequence_read(np.zeros((3, 4)), 0)
    with pytest.raises(SequenceReadError):
        contrast_normalise(np.zeros((3, 4)), 0)


def test_contrast_normalisation_is_a_local_z_score() -> None:
    votes = np.random.default_rng(1).random((3, 20))
    z = contrast_normalise(votes, 5)
    window = votes[1, 8:13]
    assert z[1, 10] == pytest.approx((votes[1, 10] - window.mean()) / window.std())
    assert np.all(contrast_normalise(np.ones((2, 9)), 3) == 0)  # flat: no contrast


# ---------------------------------------------------------------------------- theory


def test_kanervas_probabilities_reduce_to_the_closed_forms() -> None:
    # spread 0: the copy is the address itself, within the radius iff the cue is
    assert copy_activation_probability(256, 112, 112, 0) == 1.0
    assert copy_activation_probability(256, 112, 113, 0) == 0.0
    # one copy, spread 0: a wrong place fires with Kanerva's p
    _, wrong = frame_vote_pmfs(256, 112, 100, 0, 1)
    assert wrong[1] == pytest.approx(hamming_probability(256, 112))
    # the mixture over Delta gives the same p when spread > 0 (a random address's copy is random)
    _, wrong3 = frame_vote_pmfs(256, 112, 100, 3, 3)
    mean_fired = (np.arange(4) * wrong3).sum() / 3
    assert mean_fired == pytest.approx(hamming_probability(256, 112), rel=1e-6)
    # two places, one frame, Bernoulli votes: P(win) = p_r (1 - p_w) + (p_r p_w + (1-p_r)(1-p_w)) / 2
    pr, pw = 0.7, 0.2
    acc = sequence_accuracy([1], np.array([1 - pr, pr]), np.array([1 - pw, pw]), 2)[0]
    assert acc == pytest.approx(pr * (1 - pw) + (pr * pw + (1 - pr) * (1 - pw)) / 2)


THEORY = {"width": 256, "radius": 112, "cue_bits": 112, "spread": 3, "copies": 3}
N_PLACES = 300


def test_the_theory_rises_with_the_length_and_separates_as_sqrt_k() -> None:
    right, wrong = frame_vote_pmfs(**THEORY)
    acc = sequence_accuracy(range(1, 31), right, wrong, N_PLACES)
    assert np.all(np.diff(acc) >= 0)
    assert np.all(np.diff(acc[acc < 0.999]) > 0)  # strictly, until it is all but certain
    assert acc[0] < 0.05 and acc[9] > 0.9
    z = separation([1, 4, 16], right, wrong)
    assert z[1] == pytest.approx(2 * z[0]) and z[2] == pytest.approx(4 * z[0])
    # the lengths may come in any order
    assert np.allclose(sequence_accuracy([10, 1, 5], right, wrong, N_PLACES), acc[[9, 0, 4]])


def test_the_theory_matches_a_monte_carlo_of_its_noise_model() -> None:
    right, wrong = frame_vote_pmfs(**THEORY)
    rng = np.random.default_rng(31)
    trials, values = 4000, np.arange(len(right))
    for k in (1, 2, 3, 5, 10):
        expected = sequence_accuracy([k], right, wrong, N_PLACES)[0]
        r = rng.multinomial(k, right, size=trials) @ values
        w = rng.multinomial(k, wrong, size=(trials, N_PLACES - 1)) @ values
        top = w.max(axis=1)
        ties = (w == r[:, None]).sum(axis=1)
        won = np.where(r > top, 1.0, np.where(r == top, 1.0 / (ties + 1), 0.0))
        se = math.sqrt(max(expected * (1 - expected), 1e-4) / trials)
        assert abs(won.mean() - expected) <= 3 * se + 0.005, (k, won.mean(), expected)


def test_the_theory_matches_the_memory_read_on_random_places() -> None:
    """The real pipeline (reallocated copies, radius activation, place votes, the k-fold read):
    random places, cues THEORY["cue_bits"] bits off, against the theory within tolerance."""
    rng = np.random.default_rng(41)
    width = THEORY["width"]
    places = rng.integers(0, 2, size=(N_PLACES, width), dtype=np.uint8)
    pm = PlaceMemory.build(places, copies=THEORY["copies"], spread=THEORY["spread"],
                           radius=THEORY["radius"], seed=5)
    right, wrong = frame_vote_pmfs(**THEORY)
    lengths = (1, 2, 3, 5, 10)
    runs = [pm.votes(_flip(rng, places, THEORY["cue_bits"]), activation="memory") for _ in range(12)]
    measured = []
    for k in lengths:
        hits = []
        for votes in runs:
            scores = sequence_read(votes, k, velocities=(1.0,)).scores
            # ties at random, as the theory has them (votes are whole numbers)
            jittered = scores + rng.uniform(0, 1e-3, size=scores.shape)
            q = np.arange(k - 1, N_PLACES)  # frames with the whole sequence behind them
            hits.append(jittered[q].argmax(axis=1) == q)
        measured.append(np.concatenate(hits).mean())
    expected = sequence_accuracy(lengths, right, wrong, N_PLACES)
    # consecutive frames share k - 1 terms, so the trials are not independent: a wide tolerance
    assert np.all(np.abs(np.array(measured) - expected) <= 0.05), (measured, expected)
    assert np.all(np.diff(measured) > 0)
