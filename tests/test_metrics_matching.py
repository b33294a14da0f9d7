"""sftrack.matching: same-frame pairs equal a brute-force dense computation; matching is optimal."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from sftrack.boxes import intersection_over_area, iou_matrix
from sftrack.matching import (
    assign_pairs,
    frame_pair_coverage,
    frame_pair_ious,
    match_boxes_per_frame,
    solve_assignment,
)


@st.composite
def box_sets(draw, max_size=30):
    def one():
        n = draw(st.integers(0, max_size))
        frames = np.array(draw(st.lists(st.integers(1, 4), min_size=n, max_size=n)), dtype=np.int64)
        values = draw(st.lists(st.tuples(st.integers(-5, 40), st.integers(-5, 40),
                                         st.integers(0, 15), st.integers(0, 15)),
                               min_size=n, max_size=n))
        boxes = np.array(values, dtype=np.float64).reshape(-1, 4)
        if draw(st.booleans()):
            fraction = draw(st.floats(0, 0.99))
            boxes = boxes + (fraction * np.arange(boxes.size).reshape(boxes.shape)) % 1
        return frames, boxes

    return one(), one()


def dense_same_frame(frames_a, boxes_a, frames_b, boxes_b, function):
    values = function(boxes_a, boxes_b)
    values[frames_a[:, None] != frames_b[None, :]] = 0.0
    return values


@settings(max_examples=200, deadline=None)
@given(box_sets())
def test_pairs_equal_brute_force_iou(data):
    (fa, ba), (fb, bb) = data
    index_a, index_b, iou = frame_pair_ious(fa, ba, fb, bb)
    dense = dense_same_frame(fa, ba, fb, bb, iou_matrix)
    expected_a, expected_b = np.nonzero(dense > 0)
    assert set(zip(index_a.tolist(), index_b.tolist(), strict=True)) == set(
        zip(expected_a.tolist(), expected_b.tolist(), strict=True))
    np.testing.assert_array_equal(iou, dense[index_a, index_b])  # bit-identical
    order = np.lexsort((index_b, index_a, fa[index_a]))
    np.testing.assert_array_equal(order, np.arange(len(order)))  # by frame, then a, then b


@settings(max_examples=100, deadline=None)
@given(box_sets())
def test_coverage_equals_brute_force(data):
    (fa, ba), (fb, bb) = data
    index_a, index_b, coverage = frame_pair_coverage(fa, ba, fb, bb)
    dense = dense_same_frame(fa, ba, fb, bb, intersection_over_area)
    expected_a, expected_b = np.nonzero(dense > 0)
    assert len(index_a) == len(expected_a)
    np.testing.assert_allclose(coverage, dense[index_a, index_b], rtol=1e-15)


@settings(max_examples=150, deadline=None)
@given(box_sets(), st.sampled_from([0.1, 0.5, 0.8]))
def test_matching_is_a_maximum_then_best_assignment_per_frame(data, threshold):
    (fa, ba), (fb, bb) = data
    index_a, index_b, iou = match_boxes_per_frame(fa, ba, fb, bb, threshold)
    assert len(set(index_a.tolist())) == len(index_a) and len(set(index_b.tolist())) == len(index_b)
    assert np.all(fa[index_a] == fb[index_b]) and np.all(1 - iou <= 1 - threshold)
    for frame in np.union1d(fa, fb):
        rows, cols = np.flatnonzero(fa == frame), np.flatnonzero(fb == frame)
        distance = 1 - iou_matrix(ba[rows], bb[cols])
        distance[distance > 1 - threshold] = np.nan
        expected_rows, expected_cols = solve_assignment(distance)
        in_frame = fa[index_a] == frame
        assert in_frame.sum() == len(expected_rows)  # as many matches as possible
        assert (1 - iou[in_frame]).sum() == pytest.approx(
            distance[expected_rows, expected_cols].sum(), abs=1e-12)


def test_matching_prefers_the_pairing_with_more_matches():
    # Box a0 overlaps b0 (IoU 1/3) and, better, b1 (IoU 3/7); b1 is the only partner of a1
    # (IoU 2/3). Greedy best-first would leave a1 unmatched; the assignment matches both.
    fa = np.array([1, 1])
    ba = np.array([[0, 0, 10, 10], [6, 0, 10, 10]], dtype=float)
    fb = np.array([1, 1])
    bb = np.array([[-5, 0, 10, 10], [4, 0, 10, 10]], dtype=float)
    index_a, index_b, _ = match_boxes_per_frame(fa, ba, fb, bb, 0.3)
    assert sorted(zip(index_a.tolist(), index_b.tolist(), strict=True)) == [(0, 0), (1, 1)]


def test_boxes_in_different_frames_never_pair():
    boxes = np.array([[0, 0, 10, 10]], dtype=float)
    index_a, _, _ = frame_pair_ious(np.array([1]), boxes, np.array([2]), boxes)
    assert len(index_a) == 0


def test_assign_pairs_solves_a_contested_component_optimally():
    rng = np.random.default_rng(0)
    cost = rng.random((6, 5))
    rows, cols = np.nonzero(cost < 0.8)
    chosen = assign_pairs(rows, cols + 100, cost[rows, cols])
    dense = np.where(cost < 0.8, cost, 1e6)
    best_rows, best_cols = linear_sum_assignment(dense)
    best = dense[best_rows, best_cols].sum()
    assert cost[rows[chosen], cols[chosen]].sum() == pytest.approx(best)


def test_bad_arguments_are_rejected():
    boxes = np.zeros((2, 4))
    with pytest.raises(ValueError, match="frames_a has 1 entries"):
        frame_pair_ious(np.array([1]), boxes, np.array([1, 1]), boxes)
    with pytest.raises(ValueError, match="iou_threshold"):
        match_boxes_per_frame(np.array([1, 1]), boxes, np.array([1, 1]), boxes, 0.0)
    with pytest.raises(ValueError, match="min_iou"):
        frame_pair_ious(np.array([1, 1]), boxes, np.array([1, 1]), boxes, min_iou=-0.1)
