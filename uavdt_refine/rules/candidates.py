"""Box pairing, frame by frame: the same-frame pairs of boxes of two tables (GT, detections,
proposals) and their overlaps, which GT box owns a detection or proposal box, and runs of rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pandas as pd


def boxes_of(table: pd.DataFrame) -> np.ndarray:
    """The (N, 4) tlwh boxes of a table (column by column: a 4-column frame costs 4x more)."""
    return np.column_stack([table[name].to_numpy(dtype=np.float64)
                            for name in ("left", "top", "width", "height")]).reshape(-1, 4)


def best_overlap(frames_a: np.ndarray, boxes_a: np.ndarray, frames_b: np.ndarray,
                 boxes_b: np.ndarray, measure: str = "iou") -> tuple[np.ndarray, np.ndarray]:
    """For every box of ``a``, its largest overlap with a box of ``b`` in the same frame.

    Returns ``(value, index)``: value 0 and index -1 where no ``b`` box of the frame overlaps
    (of several ``b`` boxes reaching the largest value, the first). ``measure`` is ``"iou"`` or
    ``"ioa"`` (intersection over the area of the ``a`` box). ``frames`` may be any integer keys
    (e.g. sequence and frame combined). The same-frame pairs come from :mod:`sftrack.matching`
    (a sweep over sorted boxes: no pair that cannot overlap is ever formed).
    """
    from sftrack.matching import frame_pair_coverage, frame_pair_ious

    if measure not in ("iou", "ioa"):
        raise ValueError(f"unknown overlap measure {measure!r}")
    frames_a = np.asarray(frames_a, dtype=np.int64)
    boxes_a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    if len(frames_a) == 0 or len(frames_b) == 0:
        return _best_per_box(len(frames_a), *_NO_PAIRS)
    boxes_b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    pair = frame_pair_ious if measure == "iou" else frame_pair_coverage
    return _best_per_box(len(frames_a), *pair(frames_a, boxes_a,
                                              np.asarray(frames_b, dtype=np.int64), boxes_b))


_NO_PAIRS = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))


def _best_per_box(count: int, pa: np.ndarray, pb: np.ndarray, overlap: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`best_overlap` from its pairs, grouped by ``pa`` (each group ordered by ``pb``)."""
    value = np.zeros(count, dtype=np.float64)
    index = np.full(count, -1, dtype=np.int64)
    if len(pa) == 0:
        return value, index
    # The best of each group by a segmented max, then the first pair reaching it.
    starts = np.flatnonzero(np.r_[True, pa[1:] != pa[:-1]])
    best_value = np.maximum.reduceat(overlap, starts)
    sizes = np.diff(np.r_[starts, len(pa)])
    reaching = np.flatnonzero(overlap == np.repeat(best_value, sizes))
    first = reaching[np.r_[True, pa[reaching][1:] != pa[reaching][:-1]]]
    value[pa[first]] = overlap[first]
    index[pa[first]] = pb[first]
    return value, index


@dataclass(frozen=True, eq=False)
class BoxPairs:
    """Every same-frame pair of boxes of two tables that overlap (IoU > 0): row positions ``a``
    and ``b`` and their IoU, ordered by frame, then ``a``, then ``b``
    (:func:`sftrack.matching.frame_pair_ious`).

    The rules that compare GT and proposals (drift, missing, support) share one, of the GT
    sorted by (id, frame) and the proposals by (track_id, frame), the order each of them sorts
    its tables in.
    """

    a: np.ndarray
    b: np.ndarray
    iou: np.ndarray
    size_a: int
    size_b: int

    @classmethod
    def of(cls, table_a: pd.DataFrame, table_b: pd.DataFrame) -> BoxPairs:
        from sftrack.matching import frame_pair_ious

        pairs = _NO_PAIRS if len(table_a) == 0 or len(table_b) == 0 else frame_pair_ious(
            table_a["frame"].to_numpy(dtype=np.int64), boxes_of(table_a),
            table_b["frame"].to_numpy(dtype=np.int64), boxes_of(table_b))
        return cls(*pairs, len(table_a), len(table_b))

    @cached_property
    def best_of_a(self) -> tuple[np.ndarray, np.ndarray]:
        """Per ``a`` row: :func:`best_overlap` with the ``b`` boxes (IoU, row)."""
        return _best_per_box(self.size_a, self.a, self.b, self.iou)

    @cached_property
    def best_of_b(self) -> tuple[np.ndarray, np.ndarray]:
        """Per ``b`` row: :func:`best_overlap` with the ``a`` boxes (IoU, row)."""
        from sftrack.matching import order_by

        order = order_by(self.b, self.a, unique=True)
        return _best_per_box(self.size_b, self.b[order], self.a[order], self.iou[order])


def run_starts(*keys: np.ndarray) -> np.ndarray:
    """Boolean array: True where a new run starts (any key differs from the previous row)."""
    count = len(keys[0])
    start = np.ones(count, dtype=bool)
    for key in keys:
        start[1:] &= key[1:] == key[:-1]
    start[1:] = ~start[1:]
    start[0] = True
    return start


def owned_overlap(gt: pd.DataFrame, other: pd.DataFrame, same_object_iou: float = 0.5,
                  pairs: BoxPairs | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per GT row: the largest IoU with a box of ``other`` (detections, proposals) that belongs
    to this GT box, and that box's row (-1 if none).

    A box belongs to the GT box it overlaps most in its frame, or to any GT box that overlaps
    that one by ``same_object_iou`` (two annotations of one object). Ownership keeps one
    object's detections from vouching for a neighbour: a car driving into the place where an
    over-long GT track of another car goes on does not support it. ``pairs``:
    ``BoxPairs.of(gt, other)``, if known.
    """
    pairs = pairs if pairs is not None else BoxPairs.of(gt, other)
    own = owned_pairs(gt, pairs, same_object_iou)
    return _best_per_box(len(gt), pairs.a[own], pairs.b[own], pairs.iou[own])


def owned_pairs(gt: pd.DataFrame, pairs: BoxPairs, same_object_iou: float = 0.5) -> np.ndarray:
    """Per pair of ``pairs`` (``BoxPairs.of(gt, other)``): whether its ``other`` box belongs to
    its GT box (see :func:`owned_overlap`)."""
    pa, pb = pairs.a, pairs.b
    # Each other box's owner: the GT box it overlaps most (every paired box has one).
    owner_of_pair = pairs.best_of_b[1][pb]
    own = owner_of_pair == pa
    shared = ~own
    if shared.any():
        gt_boxes = boxes_of(gt)
        twin = iou_matrix_pairs(gt_boxes[pa[shared]], gt_boxes[owner_of_pair[shared]])
        own[np.flatnonzero(shared)[twin >= same_object_iou]] = True
    return own


def sole_detected(pairs: BoxPairs, min_iou: float) -> np.ndarray:
    """Per ``a`` row (GT) of ``pairs`` (GT against detections): some detection overlaps it by
    at least ``min_iou`` and overlaps no other GT box of the frame more (its best GT box is
    this one, the first of several equal). Two boxes on one object share their detection, so
    at most one of them is sole-detected; two objects close together each have their own."""
    detected = np.zeros(pairs.size_a, dtype=bool)
    value, row = pairs.best_of_b
    detected[row[(row >= 0) & (value >= min_iou)]] = True
    return detected


def iou_matrix_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Elementwise IoU of two (K, 4) tlwh arrays (row k of ``a`` with row k of ``b``)."""
    width = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    height = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    intersection = np.clip(width, 0, None) * np.clip(height, 0, None)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, intersection / union, 0.0)


def marked_neighbours(marked: np.ndarray, ident: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a table sorted by (id, frame): the nearest ``marked`` row of the same id at or
    before it, and at or after it (-1 if none), by a forward and a backward fill."""
    count = len(ident)
    position = np.arange(count)
    before = np.maximum.accumulate(np.where(marked, position, -1))
    before = np.where((before >= 0) & (ident[np.maximum(before, 0)] == ident), before, -1)
    after = np.minimum.accumulate(np.where(marked, position, count)[::-1])[::-1]
    after = np.where((after < count) & (ident[np.minimum(after, count - 1)] == ident), after, -1)
    return before, after


EDGE_PIXEL = 1.0
"""A box within this many pixels of an image edge touches it: UAVDT's boxes snap to the pixel
grid and are clamped to the image."""


def image_edges_touched(boxes: np.ndarray, margin: float, width: float, height: float
                        ) -> np.ndarray:
    """Per box (left, top, width, height) and edge of a ``width`` x ``height`` image (left,
    top, right, bottom): the box reaches within ``margin`` pixels of that edge, or beyond."""
    return np.stack([boxes[:, 0] <= margin, boxes[:, 1] <= margin,
                     boxes[:, 0] + boxes[:, 2] >= width - margin,
                     boxes[:, 1] + boxes[:, 3] >= height - margin], axis=1)


def at_image_edge(boxes: np.ndarray, margin: float, width: float, height: float) -> np.ndarray:
    """Per box: it reaches within ``margin`` pixels of some edge of the image, or beyond."""
    return image_edges_touched(boxes, margin, width, height).any(axis=1)
