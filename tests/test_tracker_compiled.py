"""The tracker's compiled kernels give the same bits as the numpy and scipy code they replaced.

Each reference below is the expression the kernel stands for (kept here as the oracle), run on
random inputs built to hit the edge cases: exact ties, degenerate boxes, rectangular matrices
both ways round.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment as scipy_linear_sum_assignment

from sftrack import kalman
from sftrack.association import assign, iou_xyxy, linear_sum_assignment, numpy_sum
from sftrack.boxes import iou_matrix_xyxy, state_boxes, tlwh_corners, tlwh_to_xyah, tlwh_to_xyxy
from sftrack.camera_motion import compensate
from sftrack.track_table import measurements, state_corners


def _random_costs(rng, trial):
    rows, cols = rng.integers(1, 10, 2)
    kind = trial % 3
    if kind == 0:  # small integers: many exact ties
        return rng.integers(0, 3, (rows, cols)).astype(float)
    if kind == 1:
        return rng.random((rows, cols))
    return np.round(rng.random((rows, cols)), 1)


def test_linear_sum_assignment_is_scipys_including_its_tie_breaking():
    rng = np.random.default_rng(0)
    for trial in range(3000):
        cost = _random_costs(rng, trial)
        expected = scipy_linear_sum_assignment(cost)
        got = linear_sum_assignment(cost)
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])


def test_numpy_sum_is_numpys_pairwise_summation_to_the_last_bit():
    rng = np.random.default_rng(1)
    for n in [0, 1, 2, 3, 7, 8, 9, 15, 16, 17, 127, 128, 129, 255, 256, 257, 300, 1000]:
        values = rng.normal(size=n) * 10.0 ** rng.integers(-3, 4, size=n)
        assert numpy_sum(values) == values.sum(), n


def _reference_assign(cost, max_cost):
    """The numpy + scipy version ``assign`` replaced."""
    admissible = cost <= max_cost
    rows = np.flatnonzero(admissible.any(axis=1))
    if len(rows) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    cols = np.flatnonzero(admissible.any(axis=0))
    sub_cost = cost[np.ix_(rows, cols)]
    sub_admissible = admissible[np.ix_(rows, cols)]
    penalty = 1.0 + float(np.abs(sub_cost[sub_admissible]).sum())
    solved_rows, solved_cols = scipy_linear_sum_assignment(
        np.where(sub_admissible, sub_cost, penalty))
    keep = sub_admissible[solved_rows, solved_cols]
    return rows[solved_rows[keep]], cols[solved_cols[keep]]


def test_assign_matches_the_numpy_and_scipy_reference():
    rng = np.random.default_rng(2)
    for trial in range(3000):
        cost = _random_costs(rng, trial)
        max_cost = float(rng.choice([0.0, 0.3, 0.5, 1.0, 2.0]))
        rows, cols = assign(cost, max_cost)
        expected_rows, expected_cols = _reference_assign(cost, max_cost)
        np.testing.assert_array_equal(rows, expected_rows)
        np.testing.assert_array_equal(cols, expected_cols)
        assert (cost[rows, cols] <= max_cost).all()


def _random_xyxy(rng, n):
    tlwh = np.column_stack([rng.uniform(0, 100, (n, 2)), rng.uniform(0, 30, (n, 2))])
    tlwh[rng.random(n) < 0.1, 2] = 0.0  # degenerate boxes overlap nothing
    return tlwh_to_xyxy(np.round(tlwh, 1))


def test_iou_kernel_is_the_iou_matrix():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = _random_xyxy(rng, rng.integers(0, 12)), _random_xyxy(rng, rng.integers(0, 12))
        np.testing.assert_array_equal(iou_xyxy(a, b), iou_matrix_xyxy(a, b))


def _numpy_tlwh_to_xyxy(tlwh):
    out = tlwh.copy()
    out[:, 2:] += tlwh[:, :2]
    return out


def _numpy_xyah_to_tlwh(states):
    out = np.empty_like(states)
    out[:, 2] = states[:, 2] * states[:, 3]
    out[:, 3] = states[:, 3]
    out[:, :2] = states[:, :2] - out[:, 2:] / 2
    return out


def test_box_conversions_are_the_numpy_expressions():
    rng = np.random.default_rng(4)
    tlwh = np.column_stack([rng.uniform(-50, 500, (300, 2)), rng.uniform(0, 60, (300, 2))])
    tlwh[::7, 3] = 0.0  # zero height: aspect 0
    np.testing.assert_array_equal(measurements(tlwh), tlwh_to_xyah(tlwh))
    np.testing.assert_array_equal(tlwh_corners(tlwh), _numpy_tlwh_to_xyxy(tlwh))
    states = np.column_stack([tlwh_to_xyah(tlwh), rng.normal(size=(300, 4))])
    np.testing.assert_array_equal(state_boxes(states), _numpy_xyah_to_tlwh(states[:, :4]))
    np.testing.assert_array_equal(state_corners(states),
                                  _numpy_tlwh_to_xyxy(_numpy_xyah_to_tlwh(states[:, :4])))


def _states(rng, n):
    mean, covariance = kalman.initiate(np.column_stack([
        rng.uniform(0, 500, (n, 2)), rng.uniform(0.3, 3, n), rng.uniform(10, 80, n)]))
    mean[:, 4:] = rng.normal(0, 2, (n, 4))
    for _ in range(2):
        mean, covariance = kalman.predict(mean, covariance)
    return mean, covariance


@pytest.mark.parametrize("coupled", [False, True])
def test_update_in_place_touches_only_its_rows_and_equals_update(coupled):
    rng = np.random.default_rng(5)
    mean, covariance = _states(rng, 8)
    if coupled:
        mean, covariance = compensate(mean, covariance,
                                      np.array([[1.05, 0.1, 4.0], [0.02, 0.97, -2.0]]), "affine")
    rows = np.array([6, 1, 3])
    z = mean[rows, :4] + rng.normal(0, 3, (3, 4))
    expected_mean, expected_covariance = kalman.update(mean[rows], covariance[rows], z)
    new_mean, new_covariance = mean.copy(), covariance.copy()
    kalman.update_in_place(new_mean, new_covariance, rows, z)
    np.testing.assert_array_equal(new_mean[rows], expected_mean)
    np.testing.assert_array_equal(new_covariance[rows], expected_covariance)
    others = np.setdiff1d(np.arange(8), rows)
    np.testing.assert_array_equal(new_mean[others], mean[others])
    np.testing.assert_array_equal(new_covariance[others], covariance[others])


def test_predict_leaves_its_inputs_alone_and_predict_in_place_agrees():
    rng = np.random.default_rng(6)
    mean, covariance = _states(rng, 5)
    before = mean.copy(), covariance.copy()
    freeze = np.array([True, False, True, False, False])
    expected = kalman.predict(mean, covariance, freeze_height=freeze)
    np.testing.assert_array_equal(mean, before[0])
    np.testing.assert_array_equal(covariance, before[1])
    kalman.predict_in_place(mean, covariance, freeze_height=freeze)
    np.testing.assert_array_equal(mean, expected[0])
    np.testing.assert_array_equal(covariance, expected[1])
