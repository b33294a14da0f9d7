"""Box conventions and pairwise overlap, vectorised.

Boxes are float arrays of shape (N, 4). ``tlwh`` = (left, top, width, height), the file formats'
convention; ``xyxy`` = (x1, y1, x2, y2); ``xyah`` = (centre x, centre y, aspect w/h, height), the
Kalman filter's state.
"""

from __future__ import annotations

import numpy as np

from sftrack.compiled import kernel


def tlwh_to_xyxy(boxes: np.ndarray) -> np.ndarray:
    return tlwh_corners(np.ascontiguousarray(boxes, dtype=np.float64).reshape(-1, 4))


@kernel
def tlwh_corners(tlwh):
    """``tlwh_to_xyxy`` for kernels: an (N, 4) float64 array."""
    corners = tlwh.copy()
    for i in range(len(tlwh)):
        corners[i, 2] += tlwh[i, 0]
        corners[i, 3] += tlwh[i, 1]
    return corners


def xyxy_to_tlwh(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    out = boxes.copy()
    out[:, 2:] -= boxes[:, :2]
    return out


def tlwh_to_xyah(boxes: np.ndarray) -> np.ndarray:
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    out = boxes.copy()
    out[:, :2] += boxes[:, 2:] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out[:, 2] = np.where(boxes[:, 3] > 0, boxes[:, 2] / boxes[:, 3], 0.0)
    return out


def xyah_to_tlwh(states: np.ndarray) -> np.ndarray:
    return state_boxes(np.ascontiguousarray(states, dtype=np.float64).reshape(-1, 4))


@kernel
def state_boxes(states):
    """``xyah_to_tlwh`` for kernels: the first four columns of (N, >= 4) float64 states, such as
    the Kalman filter's (cx, cy, a, h, velocities)."""
    out = np.empty((len(states), 4))
    for i in range(len(states)):
        out[i, 2] = states[i, 2] * states[i, 3]
        out[i, 3] = states[i, 3]
        out[i, 0] = states[i, 0] - out[i, 2] / 2
        out[i, 1] = states[i, 1] - out[i, 3] / 2
    return out


def _intersections_and_areas(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, ...]:
    """Pairwise intersection areas (N, M) of xyxy boxes, and each side's own areas."""
    width = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    height = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    intersection = np.clip(width, 0, None) * np.clip(height, 0, None)
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    return intersection, area_a, area_b


def iou_matrix_xyxy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection over union of (N, 4) and (M, 4) xyxy boxes, shape (N, M).

    Degenerate boxes (zero area) have IoU 0 with everything.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)), dtype=np.float64)
    intersection, area_a, area_b = _intersections_and_areas(a, b)
    union = area_a[:, None] + area_b[None, :] - intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, intersection / union, 0.0)


def iou_matrix(a_tlwh: np.ndarray, b_tlwh: np.ndarray) -> np.ndarray:
    """Pairwise IoU of (N, 4) and (M, 4) tlwh boxes, shape (N, M)."""
    return iou_matrix_xyxy(tlwh_to_xyxy(a_tlwh), tlwh_to_xyxy(b_tlwh))


def intersection_over_area(a_tlwh: np.ndarray, regions_tlwh: np.ndarray) -> np.ndarray:
    """Fraction of each box in ``a`` covered by each region, shape (N, M) (0 for empty boxes)."""
    a = tlwh_to_xyxy(a_tlwh)
    b = tlwh_to_xyxy(regions_tlwh)
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)), dtype=np.float64)
    intersection, area, _ = _intersections_and_areas(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area[:, None] > 0, intersection / area[:, None], 0.0)
