"""DTW, discrete Fréchet and "reaches the end" on curves worked out by hand."""

import numpy as np
import pytest

from sdmtool.experiments.trajectory import dtw_distance, frechet_distance, reaches_end

# 1-D curves of 3 and 4 points; point distances |a_i - b_j|:
#          b: 0  2  2  4
#   a = 0:    0  2  2  4
#   a = 1:    1  1  1  3
#   a = 3:    3  1  1  1
A = np.array([0.0, 1.0, 3.0])
B = np.array([0.0, 2.0, 2.0, 4.0])
# DTW, C[i, j] = d + min(up, left, diagonal):
#   0  2  4  8
#   1  1  2  5
#   4  2  2  3      -> 3, path (0,0) (1,1) (2,2) (2,3): 0 + 1 + 1 + 1
DTW_AB = 3.0
# Fréchet, F[i, j] = max(d, min(up, left, diagonal)):
#   0  2  2  4
#   1  1  1  3
#   3  1  1  1      -> 1 (a_1 = 1 is at least 1 from every b_j, so no coupling does better)
FRECHET_AB = 1.0


def test_hand_computed_1d_curves():
    assert dtw_distance(A, B) == pytest.approx(DTW_AB)
    assert frechet_distance(A, B) == pytest.approx(FRECHET_AB)


def test_symmetric():
    assert dtw_distance(B, A) == pytest.approx(DTW_AB)
    assert frechet_distance(B, A) == pytest.approx(FRECHET_AB)
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(7, 3)), rng.normal(size=(11, 3))
    assert dtw_distance(a, b) == pytest.approx(dtw_distance(b, a))
    assert frechet_distance(a, b) == pytest.approx(frechet_distance(b, a))


def test_identical_curves_give_zero():
    a = np.array([[10.0, -5.0], [12.0, -4.0], [15.0, 0.0]])
    assert dtw_distance(a, a) == 0.0
    assert frechet_distance(a, a) == 0.0
    # A repeated point costs nothing either: warping absorbs it.
    assert dtw_distance(a, np.repeat(a, 2, axis=0)) == 0.0


def test_joint_space_distance_is_euclidean():
    a = np.array([[0.0, 0.0], [3.0, 4.0]])
    b = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    # d: a0-b 0, 3, 5; a1-b 5, 4, 0. DTW rows: 0 3 8 / 5 4 3. Fréchet rows: 0 3 5 / 5 4 3.
    assert dtw_distance(a, b) == pytest.approx(3.0)
    assert frechet_distance(a, b) == pytest.approx(3.0)
    assert dtw_distance([1.0], [4.0]) == pytest.approx(3.0)
    with pytest.raises(ValueError, match="same joints"):
        dtw_distance(a, np.zeros((3, 3)))


def test_reaches_end():
    t = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [1.0, 1.0]])
    goal = np.array([2.0, 2.5])
    assert reaches_end(t, goal, tolerance=0.5)  # (2, 2) is 0.5 away: inclusive
    assert not reaches_end(t, goal, tolerance=0.49)
    assert not reaches_end(t, goal, tolerance=0.5, final_only=True)  # (1, 1) is 1.80 away
    assert reaches_end(t, goal, tolerance=1.81, final_only=True)
