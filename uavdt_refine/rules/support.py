"""What support a GT box gets when no object is behind it, learnt from the sequence under
review (:func:`stray_support_rate`): the likelihood that the removal rule
(:mod:`uavdt_refine.rules.removals`) weighs a supported box of an end run against.

A box that the annotation drew where there is no object (an over-long end, a spurious track)
can still be supported: a false detection, a persistent false source or a neighbour's
detection may land on it. How often that happens depends on the detector and the scene, so it
is measured on the sequence's own ground: every ``stray_sample_step``-th GT box is displaced
off its object by ``stray_displacement`` box sizes in each of the four directions, the
displaced boxes that overlap no box of the annotation (``SEQ_gt.txt``, and the whole file's
boxes) and lie mostly inside the image are kept, and a displaced box counts as supported as a
GT box does (:func:`uavdt_refine.rules.gt_support`: a detection or proposal box it would own,
overlapping it by ``support_iou``). The share supported, by box size (the GT boxes' size
quantiles), blended with the sequence's overall share by ``prior_weight`` boxes, is the stray
support rate of a box of that size.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, boxes_of, owned_overlap
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import outside_fraction


def displaced_boxes(gt: pd.DataFrame, config: RulesConfig, also_annotated=None) -> pd.DataFrame:
    """The GT boxes (every ``stray_sample_step``-th row) moved off their objects: shifted by
    ``stray_displacement`` times their width (height) left, right, up and down, kept where they
    overlap no annotated box of the frame and lie mostly inside the image. Columns: frame,
    left, top, width, height, size (sqrt of the area)."""
    sample = gt.iloc[::config.stray_sample_step]
    boxes = boxes_of(sample)
    frame = sample["frame"].to_numpy(dtype=np.int64)
    shift = config.stray_displacement
    moved = []
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        placed = boxes.copy()
        placed[:, 0] += dx * shift * boxes[:, 2]
        placed[:, 1] += dy * shift * boxes[:, 3]
        moved.append(placed)
    placed = np.concatenate(moved) if moved else np.zeros((0, 4))
    table = pd.DataFrame({"frame": np.tile(frame, 4), "left": placed[:, 0], "top": placed[:, 1],
                          "width": placed[:, 2], "height": placed[:, 3]})
    inside = outside_fraction(placed, config.image_width, config.image_height) <= (
        config.outside_fraction)
    annotated = gt if also_annotated is None or len(also_annotated) == 0 else pd.concat(
        [gt[["frame", "left", "top", "width", "height"]],
         also_annotated[["frame", "left", "top", "width", "height"]]], ignore_index=True)
    clear = np.ones(len(table), dtype=bool)
    pairs = BoxPairs.of(table, annotated)
    clear[pairs.a] = False
    table = table[inside & clear].reset_index(drop=True)
    table["size"] = np.sqrt(np.maximum(table["width"] * table["height"], 1.0))
    return table


def stray_support_rate(gt_sorted: pd.DataFrame, detections: pd.DataFrame,
                       proposals: pd.DataFrame, config: RulesConfig,
                       also_annotated: pd.DataFrame | None = None, bins: int = 6
                       ) -> tuple[np.ndarray, float, int]:
    """Per GT row (``gt_sorted``: sorted by id, frame): how often a box of its size with no
    object behind it is supported (see the module docstring); also the sequence's overall
    share and how many displaced boxes it was measured on. ``also_annotated``: boxes of the
    whole file that the evaluation file leaves out (objects too)."""
    size = np.sqrt(np.maximum(gt_sorted["width"].to_numpy() * gt_sorted["height"].to_numpy(),
                              1.0))
    prior = config.stray_support_prior
    if len(gt_sorted) == 0:
        return np.full(len(gt_sorted), prior), prior, 0
    probes = displaced_boxes(gt_sorted, config, also_annotated)
    if len(probes) == 0:
        return np.full(len(gt_sorted), prior), prior, 0
    # Each probe competes with the real GT boxes for the detections (ownership), as an end-run
    # box does.
    table = pd.concat([gt_sorted[["frame", "left", "top", "width", "height"]],
                       probes[["frame", "left", "top", "width", "height"]]], ignore_index=True)
    probe = np.arange(len(table)) >= len(gt_sorted)
    det_iou, _ = owned_overlap(table, detections)
    prop_iou, _ = owned_overlap(table, proposals)
    supported = ((det_iou >= config.support_iou) | (prop_iou >= config.support_iou))[probe]
    weight = config.prior_weight
    overall = (supported.sum() + weight * prior) / (len(supported) + weight)
    log_size = np.log(probes["size"].to_numpy())
    edges = np.unique(np.quantile(np.log(size), np.linspace(0, 1, bins + 1)))
    if len(edges) < 3:
        return np.full(len(gt_sorted), overall), float(overall), len(supported)
    which = np.clip(np.searchsorted(edges, log_size, side="right") - 1, 0, len(edges) - 2)
    count = np.bincount(which, minlength=len(edges) - 1)
    hits = np.bincount(which, supported, minlength=len(edges) - 1)
    rate = (hits + weight * overall) / (count + weight)
    row_bin = np.clip(np.searchsorted(edges, np.log(size), side="right") - 1, 0, len(edges) - 2)
    return np.clip(rate[row_bin], 1e-4, 0.5), float(overall), len(supported)
