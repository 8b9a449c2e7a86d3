"""Place-recognition ground truth and metrics against answers worked out by hand."""

import math

import numpy as np
import pytest

from sdmtool.dataset.truth import truth_from_poses
from sdmtool.errors import DatasetError
from sdmtool.experiments.localisation import (
    chance_recall,
    is_right,
    localisation_metrics,
    pr_auc,
    precision_recall,
    recall_at,
    recall_at_full_precision,
    truth_by_alignment,
    truth_from_csr,
    truth_from_file,
    truth_to_csr,
)

# A six-frame route: test frame q shows learnt frame q, except frame 5, which has no true place.
TRUTH = [np.array([q]) for q in range(5)] + [np.zeros(0, dtype=np.int64)]
# Full rankings, best first.
RANKED = np.array([
    [0, 3, 4, 1, 2, 5],  # q0: right at rank 1
    [3, 1, 5, 0, 2, 4],  # q1: right at rank 2
    [4, 5, 2, 0, 1, 3],  # q2: right at rank 3
    [0, 1, 2, 4, 5, 3],  # q3: right only at rank 6 (rank 3 holds 2, one frame off)
    [4, 0, 1, 2, 3, 5],  # q4: right at rank 1
    [5, 0, 1, 2, 3, 4],  # q5: no true place, never right
])


def as_lists(truth):
    return [t.tolist() for t in truth]


def test_is_right_within_tolerance():
    assert is_right(RANKED[:, 0], TRUTH, frames=0).tolist() == [True, False, False, False, True, False]
    # K = 1: q1's 3 is 2 from 1 (wrong), q3's 0 is 3 from 3 (wrong); q5 has nothing to be near.
    assert is_right(RANKED[:, 0], TRUTH, frames=1).tolist() == [True, False, False, False, True, False]
    # K = 2: q1's 3 is exactly 2 from 1 (right, the bound is inclusive); q2's 4 is 2 from 2.
    assert is_right(RANKED[:, 0], TRUTH, frames=2).tolist() == [True, True, True, False, True, False]
    assert is_right(RANKED[:, :3], TRUTH, frames=0).tolist() == [
        [True, False, False], [False, True, False], [False, False, True],
        [False, False, False], [True, False, False], [False, False, False]]


def test_recall_at_n_counts_only_queries_with_a_true_place():
    # Denominator: the 5 queries with a true place (q5 left out).
    assert recall_at(RANKED, TRUTH, n=1, frames=0) == pytest.approx(2 / 5)  # q0, q4
    assert recall_at(RANKED, TRUTH, n=2, frames=0) == pytest.approx(3 / 5)  # + q1
    assert recall_at(RANKED, TRUTH, n=3, frames=0) == pytest.approx(4 / 5)  # + q2
    assert recall_at(RANKED, TRUTH, n=5, frames=0) == pytest.approx(4 / 5)  # q3's 3 is 6th
    assert recall_at(RANKED, TRUTH, n=6, frames=0) == pytest.approx(1.0)
    # K = 1: q3's third candidate, 2, is one frame from 3.
    assert recall_at(RANKED, TRUTH, n=3, frames=1) == pytest.approx(5 / 5)
    assert math.isnan(recall_at(RANKED[:1], [np.zeros(0, dtype=np.int64)], n=1, frames=0))
    with pytest.raises(ValueError, match="n must be"):
        recall_at(RANKED[:, :3], TRUTH, n=5, frames=0)


# Best matches RANKED[:, 0] = 0 3 4 0 4 5; right at K = 0: q0 and q4 only (q5 has no place).
# Scores (lower = more confident) sorted: q0 0.1 R, q3 0.2 W, q4 0.3 R, q5 0.4 W, q1 0.5 W, q2 0.9 W.
SCORE = np.array([0.1, 0.5, 0.9, 0.2, 0.3, 0.4])
# threshold  accepted  right  precision  recall (of 5 with a true place)
#   0.1         1        1      1          0.2
#   0.2         2        1      1/2        0.2
#   0.3         3        2      2/3        0.4
#   0.4         4        2      1/2        0.4
#   0.5         5        2      2/5        0.4
#   0.9         6        2      1/3        0.4
PRECISION = [1, 1 / 2, 2 / 3, 1 / 2, 2 / 5, 1 / 3]
RECALL = [0.2, 0.2, 0.4, 0.4, 0.4, 0.4]
# Trapezoids from the anchor (0, 1): 0->0.2 at (1 + 1)/2 = 0.2; 0.2->0.2 nothing;
# 0.2->0.4 at (1/2 + 2/3)/2 = 7/12, area 7/60; the rest have no width. AUC = 12/60 + 7/60.
AUC = 19 / 60


def test_precision_recall_by_hand():
    p, r, t = precision_recall(RANKED[:, 0], SCORE, TRUTH, frames=0, return_thresholds=True)
    np.testing.assert_allclose(p, PRECISION)
    np.testing.assert_allclose(r, RECALL)
    np.testing.assert_allclose(t, [0.1, 0.2, 0.3, 0.4, 0.5, 0.9])
    assert pr_auc(p, r) == pytest.approx(AUC)
    assert recall_at_full_precision(p, r) == pytest.approx(0.2)
    # Similarities (higher = better) give the same curve.
    p2, r2 = precision_recall(RANKED[:, 0], -SCORE, TRUTH, frames=0, lower_is_better=False)
    np.testing.assert_allclose(p2, PRECISION)
    np.testing.assert_allclose(r2, RECALL)


def test_tied_scores_are_accepted_together():
    score = SCORE.copy()
    score[3] = 0.1  # q3 (wrong) ties q0 (right): the first point accepts both
    p, r = precision_recall(RANKED[:, 0], score, TRUTH, frames=0)
    np.testing.assert_allclose(p, [1 / 2, 2 / 3, 1 / 2, 2 / 5, 1 / 3])
    np.testing.assert_allclose(r, [0.2, 0.4, 0.4, 0.4, 0.4])
    assert recall_at_full_precision(p, r) == 0.0
    # Anchor (0, 1) -> (0.2, 1/2): 0.2 * 3/4 = 0.15; -> (0.4, 2/3): 0.2 * 7/12 = 7/60.
    assert pr_auc(p, r) == pytest.approx(0.15 + 7 / 60)


def test_most_confident_wrong_gives_zero_recall_at_full_precision():
    score = np.array([0.2, 0.5, 0.9, 0.1, 0.3, 0.4])  # q3 (wrong) first
    p, r = precision_recall(RANKED[:, 0], score, TRUTH, frames=0)
    # (0 accepted right of 1) -> P 0 R 0; then q0: P 1/2, R 0.2; q4: P 2/3, R 0.4.
    np.testing.assert_allclose(p[:3], [0, 1 / 2, 2 / 3])
    np.testing.assert_allclose(r[:3], [0, 0.2, 0.4])
    assert recall_at_full_precision(p, r) == 0.0
    # Anchor (0, 1) -> (0, 0) has no width; (0, 0) -> (0.2, 1/2): 0.05; -> (0.4, 2/3): 7/60.
    assert pr_auc(p, r) == pytest.approx(0.05 + 7 / 60)


def test_chance_and_the_metrics_dict():
    assert chance_recall(100, 2) == pytest.approx(0.05)
    assert chance_recall(3, 5) == 1.0
    m = localisation_metrics(RANKED, SCORE, TRUTH, frames=0)
    assert m["recall@1"] == pytest.approx(0.4)
    assert m["recall@5"] == pytest.approx(0.8)
    assert m["recall@10"] == pytest.approx(1.0)  # full ranking of 6: recall over all 6
    assert m["auc"] == pytest.approx(AUC)
    assert m["recall_at_100_precision"] == pytest.approx(0.2)
    assert m["chance"] == pytest.approx(1 / 6)
    assert (m["n_queries"], m["n_with_truth"]) == (6, 5)
    top3 = localisation_metrics(RANKED[:, :3], SCORE, TRUTH, frames=0, n_ref=6)
    assert math.isnan(top3["recall@5"]) and top3["recall@1"] == pytest.approx(0.4)


def test_csr_round_trip():
    indptr, indices = truth_to_csr(TRUTH)
    assert indptr.tolist() == [0, 1, 2, 3, 4, 5, 5]
    assert indices.tolist() == [0, 1, 2, 3, 4]
    assert indptr.dtype == indices.dtype == np.int64
    assert as_lists(truth_from_csr(indptr, indices)) == as_lists(TRUTH)


def test_truth_from_poses_wraps_the_heading():
    query_xy = np.array([[0.0, 0.0], [10.0, 10.0], [5.0, 5.0]])
    query_yaw = np.array([179.0, 0.0, -170.0])
    ref_xy = np.array([[0.5, 0.0], [0.5, 0.0], [3.0, 0.0], [0.0, 1.0], [5.0, 5.5], [5.0, 5.5]])
    ref_yaw = np.array([-179.0, 0.0, 179.0, 170.0, 185.0, 175.0])
    truth = truth_from_poses(query_xy, query_yaw, ref_xy, ref_yaw, metres=1.0, degrees=10.0)
    # q0: ref0 0.5 m, 179 - (-179) = 358 -> -2 degrees: yes; ref1 179 degrees off: no; ref2 3 m:
    # no; ref3 exactly 1 m and 9 degrees: yes (inclusive).
    # q1: nothing within 1 m.  q2: ref4 yaw 185 = -175, -170 - 185 = -355 -> 5 degrees: yes;
    # ref5 -170 - 175 = -345 -> 15 degrees: no.
    assert as_lists(truth) == [[0, 3], [], [4]]
    assert all(t.dtype == np.int64 for t in truth)


def test_truth_by_alignment_clips_to_the_route():
    truth = truth_by_alignment(6, 4, frames=1)
    assert as_lists(truth) == [[0, 1], [0, 1, 2], [1, 2, 3], [2, 3], [3], []]


def test_truth_from_npy_layouts(tmp_path):
    rows = np.empty(3, dtype=object)
    rows[0] = (0, [2, 1])
    rows[1] = (2, np.array([3]))
    rows[2] = (1, 4)  # a bare index, as some VPR-Bench files hold
    np.save(tmp_path / "pairs.npy", rows, allow_pickle=True)
    expected = [[1, 2], [4], [3], []]  # query 3 is not in the file: no true place
    assert as_lists(truth_from_file(tmp_path / "pairs.npy", 4, 5)) == expected

    table = np.empty((3, 2), dtype=object)
    for k, (q, refs) in enumerate([(0, [2, 1]), (2, [3]), (1, [4])]):
        table[k, 0], table[k, 1] = q, refs
    np.save(tmp_path / "table.npy", table, allow_pickle=True)
    assert as_lists(truth_from_file(tmp_path / "table.npy", 4, 5)) == expected

    matrix = np.zeros((4, 5), dtype=bool)
    matrix[0, [1, 2]] = matrix[1, 4] = matrix[2, 3] = True
    np.save(tmp_path / "matrix.npy", matrix)
    assert as_lists(truth_from_file(tmp_path / "matrix.npy", 4, 5)) == expected


def test_truth_from_csv(tmp_path):
    path = tmp_path / "gt.csv"
    path.write_text("query,references\n0,2 1\n2,3\n\n# a comment\n1,4;0\n3,\n")
    assert as_lists(truth_from_file(path, 5, 5)) == [[1, 2], [0, 4], [3], [], []]


@pytest.mark.parametrize(("name", "content", "words"), [
    ("range.csv", "0,1 7\n", "reference index 7 is out of range"),
    ("repeat.csv", "0,1\n2,3\n0,4\n", "query index 0 is repeated"),
    ("query.csv", "9,1\n", "query index 9 is out of range"),
    ("text.csv", "0,1 x\n", "expected integer indices"),
    ("gt.txt", "0,1\n", "must end in .npy or .csv"),
])
def test_bad_text_files_name_the_file(tmp_path, name, content, words):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(DatasetError, match=words) as info:
        truth_from_file(path, 3, 5)
    assert str(path) in str(info.value)


def test_bad_npy_files_name_the_file(tmp_path):
    rows = np.empty(1, dtype=object)
    rows[0] = (0, [1, 5])
    np.save(tmp_path / "range.npy", rows, allow_pickle=True)
    with pytest.raises(DatasetError, match="reference index 5 is out of range") as info:
        truth_from_file(tmp_path / "range.npy", 2, 5)
    assert "range.npy" in str(info.value)
    np.save(tmp_path / "shape.npy", np.zeros((2, 4), dtype=bool))
    with pytest.raises(DatasetError, match=r"expected \(2, 5\)"):
        truth_from_file(tmp_path / "shape.npy", 2, 5)
    np.save(tmp_path / "floats.npy", np.zeros((2, 5)))
    with pytest.raises(DatasetError, match="float64 array"):
        truth_from_file(tmp_path / "floats.npy", 2, 5)
    with pytest.raises(DatasetError, match="does not exist"):
        truth_from_file(tmp_path / "missing.npy", 2, 5)
