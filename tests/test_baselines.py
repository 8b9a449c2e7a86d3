"""Navigation baselines (SAD, patch normalisation, SeqSLAM, Hamming) on hand-made inputs."""

import math

import numpy as np
import pytest

from sdmtool.dataset.preprocess import patch_normalise
from sdmtool.experiments.baselines import (
    hamming_matrix,
    ranked_from_matrix,
    sad_matrix,
    seqslam,
    seqslam_ranked,
    seqslam_velocities,
)


def test_sad_by_hand():
    q = np.array([[[0, 10], [20, 30]]], dtype=np.uint8)
    r = np.array([[[0, 0], [0, 0]], [[255, 10], [20, 0]]], dtype=np.uint8)
    d = sad_matrix(q, r)
    # 0+10+20+30 = 60; |0-255| + 0 + 0 + |30-0| = 285 (no uint8 wrap-around).
    assert d.tolist() == [[60, 285]]
    assert d.dtype == np.int32
    f = sad_matrix(np.array([[[0.5, -1.0]]]), np.array([[[0.0, 1.0]], [[0.5, -1.0]]]))
    np.testing.assert_allclose(f, [[2.5, 0.0]])
    assert f.dtype == np.float32


def test_sad_matches_numpy_across_blocks():
    rng = np.random.default_rng(3)
    q = rng.integers(0, 256, (37, 5, 7), dtype=np.uint8)  # more than one 32-frame block
    r = rng.integers(0, 256, (41, 5, 7), dtype=np.uint8)
    want = np.abs(q.reshape(37, 1, -1).astype(int) - r.reshape(1, 41, -1).astype(int)).sum(axis=2)
    np.testing.assert_array_equal(sad_matrix(q, r), want)


def test_float_sad_matches_numpy_across_blocks_and_leftover_frames():
    # 41 reference frames: a block of 32, then 8 in fours and one on its own.
    rng = np.random.default_rng(4)
    q = rng.normal(size=(37, 5, 7)).astype(np.float32)
    r = rng.normal(size=(41, 5, 7)).astype(np.float32)
    want = np.abs(q.reshape(37, 1, -1).astype(np.float64) - r.reshape(1, 41, -1).astype(np.float64)).sum(axis=2)
    np.testing.assert_allclose(sad_matrix(q, r), want.astype(np.float32), rtol=1e-6)


def test_uint8_sad_past_int32_sums():
    # More pixels than an int32 sum of 255s holds: the kernel sums chunks and the result is int64.
    n = (1 << 23) + 100_000
    d = sad_matrix(np.full((1, 1, n), 255, np.uint8), np.zeros((2, 1, n), np.uint8))
    assert d.dtype == np.int64
    assert d.tolist() == [[255 * n, 255 * n]]


def test_patch_normalise_by_hand():
    frame = np.array([[0, 2, 7, 7], [4, 6, 7, 7]], dtype=np.uint8)
    z = patch_normalise(frame[None], patch=2)[0]
    # Left patch 0 2 4 6: mean 3, population variance (9+1+1+9)/4 = 5. Right patch flat: zeros.
    s5 = math.sqrt(5)
    np.testing.assert_allclose(z, [[-3 / s5, -1 / s5, 0, 0], [1 / s5, 3 / s5, 0, 0]], rtol=1e-6)
    assert z.dtype == np.float32


def test_patch_normalise_leftover_border_as_smaller_patches():
    frame = np.array([[0, 2, 5], [4, 6, 9], [1, 3, 8]], dtype=np.uint8)
    z = patch_normalise(frame, patch=2)
    s5 = math.sqrt(5)
    # Full patch as above; right column 5, 9: mean 7, std 2 -> -1, 1; bottom row 1, 3 -> -1, 1;
    # the 1 x 1 corner is flat -> 0.
    np.testing.assert_allclose(z, [[-3 / s5, -1 / s5, -1], [1 / s5, 3 / s5, 1], [-1, 1, 0]],
                               rtol=1e-6)


def test_seqslam_ds1_is_the_contrast_enhancement():
    d = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [2.0, 2.0, 2.0, 2.0, 2.0]])
    _, _, scores = seqslam(d, window=2, ds=1, v_min=1.0, v_max=1.0, return_scores=True)
    # window 2: r - 1 .. r + 1. r = 0: {1, 2} mean 1.5, std (ddof 1) sqrt(0.5): -0.5/0.7071;
    # r = 1..3: mean = the value: 0; r = 4: {4, 5}: +0.7071. A flat row enhances to zeros.
    h = 0.5 / math.sqrt(0.5)
    np.testing.assert_allclose(scores, [[-h, 0, 0, 0, h], [0, 0, 0, 0, 0]], atol=1e-12)


def test_seqslam_sequence_resolves_an_ambiguous_frame():
    # Test frame q is learnt frame q + 1. D is 0 there and 1 elsewhere, but the last test frame
    # also looks exactly like learnt frame 3: on its own it is ambiguous, and argmin picks 3.
    d = np.ones((6, 8))
    d[np.arange(6), np.arange(6) + 1] = 0.0
    d[5, 3] = 0.0
    assert np.argmin(d[5]) == 3
    # window 16 covers each whole row, so the enhancement is (D - row mean) / row std:
    # one-zero rows: mean 7/8, std sqrt(1/8): zero -> -2.4749, one -> +0.3536;
    # the two-zero row 5: mean 3/4, std sqrt(1.5/7): zero -> -1.6202, one -> +0.5401.
    lo1, hi1 = -(7 / 8) / math.sqrt(1 / 8), (1 / 8) / math.sqrt(1 / 8)
    lo2 = -0.75 / math.sqrt(1.5 / 7)
    best, score, scores = seqslam(d, window=16, ds=3, v_min=1.0, v_max=1.0, return_scores=True)
    # (5, 6): mean(E[5, 6], E[4, 5], E[3, 4]) = (lo2 + 2 lo1) / 3 = -2.19.
    # (5, 3): mean(E[5, 3], E[4, 2], E[3, 1]) = (lo2 + 2 hi1) / 3 = -0.30.
    assert scores[5, 6] == pytest.approx((lo2 + 2 * lo1) / 3)
    assert scores[5, 3] == pytest.approx((lo2 + 2 * hi1) / 3)
    # (5, 1) would need learnt frame -1 (3 terms back at velocity 1): no candidate.
    assert scores[5, 1] == np.inf
    assert best.tolist() == [1, 2, 3, 4, 5, 6]
    assert score[5] == pytest.approx((lo2 + 2 * lo1) / 3)
    # Test frame 0 has no past: its score is its own enhanced row; frame 1 has two terms.
    np.testing.assert_allclose(scores[0], [hi1, lo1] + [hi1] * 6)
    assert scores[1, 2] == pytest.approx(lo1) and scores[1, 0] == np.inf


def test_seqslam_beats_single_frames_on_a_noisy_faster_route():
    # The test run goes 1.2 learnt frames per frame: r = floor(1.2 q). With noise of 0.25 on a dip
    # of 0.6, single frames often miss; 10-frame lines over the velocities 0.8 .. 1.2 mostly do
    # not (within one frame: the discretised line floor(1.2 q) - floor(1.2 k) is off by one from
    # floor(1.2 (q - k)) at some k). Seeded, so the shares below are fixed.
    rng = np.random.default_rng(7)
    n_q, n_r = 60, 80
    d = rng.normal(1.0, 0.25, (n_q, n_r))
    true_r = np.floor(1.2 * np.arange(n_q) + 1e-9).astype(int)
    d[np.arange(n_q), true_r] -= 0.6
    best, _ = seqslam(d)
    late = np.arange(15, n_q)  # frames with a full 10-frame past
    seq_share = np.mean(np.abs(best[late] - true_r[late]) <= 1)
    single_share = np.mean(np.abs(np.argmin(d[late], axis=1) - true_r[late]) <= 1)
    assert seq_share >= 0.9 and single_share <= 0.7


def test_seqslam_is_causal():
    rng = np.random.default_rng(1)
    d = rng.random((30, 40))
    best, score, scores = seqslam(d, ds=5, return_scores=True)
    changed = d.copy()
    changed[20:] = rng.random((10, 40))  # the future of frame 19
    best2, score2, scores2 = seqslam(changed, ds=5, return_scores=True)
    np.testing.assert_array_equal(best2[:20], best[:20])
    np.testing.assert_array_equal(scores2[:20], scores[:20])
    assert not np.array_equal(scores2[20:], scores[20:])


def test_seqslam_velocities_as_openseqslam():
    np.testing.assert_allclose(seqslam_velocities(10, 0.8, 1.2, None), [0.8, 0.9, 1.0, 1.1, 1.2])
    assert len(seqslam_velocities(30, 0.8, 1.2, None)) == 13
    np.testing.assert_allclose(seqslam_velocities(10, 0.8, 1.2, 3), [0.8, 1.0, 1.2])


@pytest.mark.parametrize("n_bytes", [8, 13, 24])
def test_hamming_matches_an_unpacked_count(n_bytes):
    rng = np.random.default_rng(n_bytes)
    q_bits = rng.integers(0, 2, (35, n_bytes * 8), dtype=np.uint8)
    r_bits = rng.integers(0, 2, (33, n_bytes * 8), dtype=np.uint8)
    want = (q_bits[:, None, :] != r_bits[None, :, :]).sum(axis=2)
    q, r = np.packbits(q_bits, axis=1), np.packbits(r_bits, axis=1)
    got = hamming_matrix(q, r)
    np.testing.assert_array_equal(got, want)
    if n_bytes % 8 == 0:  # the same codes as uint64 words
        np.testing.assert_array_equal(hamming_matrix(q.view(np.uint64), r.view(np.uint64)), want)


def test_hamming_by_hand():
    q = np.array([[0b1011]], dtype=np.uint64)
    r = np.array([[0b0000], [0b1011], [0b0100], [np.iinfo(np.uint64).max]], dtype=np.uint64)
    assert hamming_matrix(q, r).tolist() == [[3, 0, 4, 61]]


def test_ranked_breaks_ties_by_the_lower_index():
    d = np.array([[3, 1, 1, 2, 1], [5, 5, 5, 5, 0]])
    ranked, best = ranked_from_matrix(d, 2)
    assert ranked.tolist() == [[1, 2], [4, 0]]
    assert best.tolist() == [1, 0]
    ranked, _ = ranked_from_matrix(d, 4)
    assert ranked.tolist() == [[1, 2, 4, 3], [4, 0, 1, 2]]
    ranked, _ = ranked_from_matrix(d, 5)
    assert ranked.tolist() == [[1, 2, 4, 3, 0], [4, 0, 1, 2, 3]]


def test_ranked_matches_a_stable_sort():
    rng = np.random.default_rng(5)
    d = rng.integers(0, 6, (50, 30))  # many ties
    ranked, best = ranked_from_matrix(d, 7)
    want = np.argsort(d, axis=1, kind="stable")[:, :7]
    np.testing.assert_array_equal(ranked, want)
    np.testing.assert_array_equal(best, d.min(axis=1))


def test_seqslam_ranked_is_the_full_score_matrix_ranked_block_by_block(monkeypatch):
    # The blocked ranking gives what ranking seqslam's whole score matrix gives (a q with no line
    # into the route, inf, ranked last as the largest float), in blocks of 3 queries here.
    import sdmtool.experiments.baselines as baselines

    monkeypatch.setattr(baselines, "_SEQ_BLOCK_CELLS", 3 * 23)
    rng = np.random.default_rng(4)
    D = rng.random((37, 23))
    for ds in (1, 5, 10):
        _, _, scores = seqslam(D, ds=ds, return_scores=True)
        expected = ranked_from_matrix(np.where(np.isfinite(scores), scores, np.finfo(np.float64).max), 7)
        got = seqslam_ranked(D, 7, ds=ds)
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1]), ds
