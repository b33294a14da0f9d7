"""The ``excluded`` flags: boxes of ``SEQ_gt_whole.txt`` that ``SEQ_gt.txt`` leaves out although
their object is in the image.

Every ``SEQ_gt.txt`` box of the real UAVDT is also in ``SEQ_gt_whole.txt`` (same frame, id and
box). The whole file holds more: boxes with out-of-view level 2 or 3, which the evaluation file
leaves out (34,978 over the 50 sequences). Most of them are not at the image edge at all
(31,429 lie more than a pixel from every edge): parked cars and large vehicles that the original
annotation marked out of view while they are in the image and visible. The published human
refinement of UAVDT moved about 16,311 of them into the evaluation file, often as whole tracks.

Which boxes are candidates (:func:`excluded_boxes`)
    whole-file boxes whose (frame, id) ``SEQ_gt.txt`` lacks, that are

    * inside the image: more than ``border_margin`` pixels (the scan's
      ``rules.border_margin``, 1) from every edge. This is the UAVDT convention of the
      rest of the scan: the annotation snaps boxes to the pixel grid and clamps them to the
      image (left/top at 0, right/bottom at 1023/539), so a box within a pixel of an edge
      touches it, and a box touching the edge is out of view by UAVDT's own definition;
    * outside the ignore regions: less than ``ignore_overlap`` (the scan's
      ``rules.ignore_overlap``, 0.5) of the box's area inside an ignore region, the test the
      missing rule uses (UAVDT does not annotate inside ignore regions).

    These two are the only hand-set thresholds. Consecutive frames of one whole-file id form a
    stretch: one flag ``group``, ``gt_id`` the whole-file id, the box the whole-file box.

The score (:func:`find_excluded`), learnt from the sequence under review
    How the detector sees a stretch is compared with how it sees the objects that *are*
    annotated in the same sequence. Per box, the detection evidence is the score of the
    detection that the box owns (the detection overlapping it most among all annotated boxes of
    the frame, ``SEQ_gt.txt`` and whole file together; :func:`uavdt_refine.rules.owned_overlap`)
    if that detection overlaps it by at least the scan's ``rules.support_iou``, else 0. A
    stretch's evidence is the mean over its frames, that is its support share (frames with
    such a detection) times its mean detection score (over those frames). The same is computed
    for every stretch of the annotated ``SEQ_gt.txt`` tracks of the sequence (consecutive frames
    of one id), and the score is the stretch's mid-rank in that empirical distribution::

        score = (#{annotated: e < e_stretch} + #{annotated: e == e_stretch} / 2) / #annotated

    So a score of 0.8 means: the detector sees this stretch better than 80% of the annotated
    objects of this sequence (ties count half). An undetected stretch scores about 0 unless
    annotated objects go undetected as often; a stretch seen like a typical annotated object
    scores about 0.5. Without annotated tracks to compare with, the score is the evidence itself.
    No image cue: the appearance cues of the scan compare a flagged box with its GT track
    elsewhere, and an excluded track has none in ``SEQ_gt.txt``.

Evidence (JSON per flag row): ``out_of_view``, ``occlusion``, ``category`` (the whole file's
attributes of the box), ``border_distance`` (pixels to the nearest image edge), ``detected`` and
``detection_score`` (this box's owned detection), ``iou_nearest_gt`` (the largest IoU with a
``SEQ_gt.txt`` box of the frame: an excluded box on an annotated object would be a double),
``support_share``, ``mean_detection_score`` and ``stretch_length`` (of its stretch),
``detection_evidence`` (the stretch's mean evidence) and ``annotated_stretches`` (how many
annotated stretches the score was calibrated on).

Everything is vectorised over boxes (numpy, the frame-by-frame pairing of
:mod:`sftrack.matching`); there are no Python loops over boxes, pairs or stretches.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.formats import IMAGE_HEIGHT, IMAGE_WIDTH
from uavdt_refine.rules.candidates import best_overlap, owned_overlap
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.rows import empty_rows, evidence_strings

KIND = "excluded"
BOX = ["left", "top", "width", "height"]
COUNT_NAMES = ("in_view", "at_border", "in_ignore", "total")
"""The columns of :func:`excluded_counts`: candidates (in the image, outside the ignore regions),
boxes at (or beyond) the image border, boxes in the image but in an ignore region, and all whole
file boxes that ``SEQ_gt.txt`` lacks."""


def _boxes(table: pd.DataFrame) -> np.ndarray:
    return np.column_stack([table[name].to_numpy(dtype=np.float64) for name in BOX]
                           ).reshape(-1, 4)


def _keys(table: pd.DataFrame) -> np.ndarray:
    """(frame, id) packed into one int64 per row."""
    return ((table["frame"].to_numpy(np.int64) << 32)
            | (table["id"].to_numpy(np.int64) & 0xFFFFFFFF))


def border_distance(boxes: np.ndarray, width: int = IMAGE_WIDTH,
                    height: int = IMAGE_HEIGHT) -> np.ndarray:
    """Pixels from each tlwh box to the nearest edge of a ``width`` x ``height`` image
    (negative when it reaches beyond)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.minimum.reduce([boxes[:, 0], boxes[:, 1], width - (boxes[:, 0] + boxes[:, 2]),
                              height - (boxes[:, 1] + boxes[:, 3])])


def excluded_boxes(gt: pd.DataFrame, whole: pd.DataFrame, ignore: pd.DataFrame | None = None,
                   config: RulesConfig | None = None) -> pd.DataFrame:
    """The whole-file boxes whose (frame, id) ``gt`` lacks, sorted by (id, frame), with three
    columns added: ``border_distance``, ``at_border`` (within ``config.border_margin`` pixels of
    an edge, or beyond; a negative margin counts as 0), ``in_ignore`` (at least
    ``config.ignore_overlap`` of the box inside an ignore region) and ``candidate`` (neither)."""
    config = config or RulesConfig()
    left_out = whole[~np.isin(_keys(whole), _keys(gt))]
    left_out = left_out.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    boxes = _boxes(left_out)
    distance = border_distance(boxes, config.image_width, config.image_height)
    at_border = distance <= max(config.border_margin, 0.0)
    in_ignore = np.zeros(len(left_out), dtype=bool)
    if ignore is not None and len(ignore) and len(left_out):
        ioa, _ = best_overlap(left_out["frame"].to_numpy(), boxes, ignore["frame"].to_numpy(),
                              _boxes(ignore), "ioa")
        in_ignore = ioa >= config.ignore_overlap
    return left_out.assign(border_distance=distance, at_border=at_border, in_ignore=in_ignore,
                           candidate=~at_border & ~in_ignore)


def excluded_counts(gt: pd.DataFrame, whole: pd.DataFrame, ignore: pd.DataFrame | None = None,
                    config: RulesConfig | None = None) -> dict[str, int]:
    """How many whole-file boxes ``gt`` leaves out, by :data:`COUNT_NAMES`."""
    boxes = excluded_boxes(gt, whole, ignore, config)
    at_border = boxes["at_border"].to_numpy()
    return {"in_view": int(boxes["candidate"].sum()), "at_border": int(at_border.sum()),
            "in_ignore": int((~at_border & boxes["in_ignore"].to_numpy()).sum()),
            "total": len(boxes)}


def _stretches(ident: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Stretch number per row of a table sorted by (id, frame): consecutive frames of one id."""
    if len(ident) == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.ones(len(ident), dtype=bool)
    new[1:] = (ident[1:] != ident[:-1]) | (frame[1:] != frame[:-1] + 1)
    return np.cumsum(new) - 1


def _stretch_means(stretch: np.ndarray, *values: np.ndarray) -> list[np.ndarray]:
    count = np.bincount(stretch).astype(np.float64)
    return [np.bincount(stretch, weights=v.astype(np.float64), minlength=len(count)) / count
            for v in values]


def mid_rank(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per value: the share of ``reference`` below it, ties counted half (the mid-rank
    empirical CDF); the value itself when ``reference`` is empty."""
    values = np.asarray(values, dtype=np.float64)
    if len(reference) == 0:
        return np.clip(values, 0.0, 1.0)
    ordered = np.sort(np.asarray(reference, dtype=np.float64))
    below = np.searchsorted(ordered, values, side="left")
    at_most = np.searchsorted(ordered, values, side="right")
    return (below + at_most) / (2.0 * len(ordered))


def find_excluded(gt: pd.DataFrame, whole: pd.DataFrame, detections: pd.DataFrame,
                  ignore: pd.DataFrame | None = None,
                  config: RulesConfig | None = None) -> pd.DataFrame:
    """The excluded flag rows of one sequence (the flag columns without ``flag_id`` and
    ``sequence``), groups numbered from 0 in (id, frame) order, rows ordered by group and frame.
    See the module docstring for which boxes, the score and the evidence."""
    config = config or RulesConfig()
    boxes = excluded_boxes(gt, whole, ignore, config)
    rows = boxes[boxes["candidate"].to_numpy()].reset_index(drop=True)
    if len(rows) == 0:
        return empty_rows()
    annotated = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    # Ownership among every annotated box of the frame: the evaluation boxes, then all the
    # whole-file boxes they leave out (at the border too), so a detection of an annotated
    # neighbour does not vouch for a candidate, nor the other way round.
    union = pd.concat([annotated[["frame", "id", *BOX]], boxes[["frame", "id", *BOX]]],
                      ignore_index=True)
    scores = detections["score"].to_numpy(dtype=np.float64) if len(detections) else np.zeros(0)
    if len(detections):
        iou, row = owned_overlap(union, detections)
    else:
        iou, row = np.zeros(len(union)), np.full(len(union), -1, dtype=np.int64)
    detected = (iou >= config.support_iou) & (row >= 0)
    det_score = np.where(detected, scores[np.maximum(row, 0)] if len(scores) else 0.0, 0.0)

    # The reference: stretches of the annotated tracks.
    count = len(annotated)
    ref_stretch = _stretches(annotated["id"].to_numpy(np.int64),
                             annotated["frame"].to_numpy(np.int64))
    reference = (_stretch_means(ref_stretch, det_score[:count])[0] if count
                 else np.zeros(0))

    # The candidates: their rows in the union follow the annotated ones, in ``boxes`` order.
    position = count + np.flatnonzero(boxes["candidate"].to_numpy())
    frame = rows["frame"].to_numpy(np.int64)
    ident = rows["id"].to_numpy(np.int64)
    stretch = _stretches(ident, frame)
    hit, evidence = detected[position], det_score[position]
    share, mean_evidence = _stretch_means(stretch, hit, evidence)
    length = np.bincount(stretch)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_score = np.where(share > 0, mean_evidence / share, 0.0)
    score = mid_rank(mean_evidence, reference)
    nearest_gt, _ = best_overlap(frame, _boxes(rows), annotated["frame"].to_numpy(),
                                 _boxes(annotated))
    category = rows["category"].to_numpy(np.int64)
    result = pd.DataFrame({
        "frame": frame, "kind": pd.Series([KIND] * len(rows), dtype="string"),
        **{name: rows[name].to_numpy(np.float64) for name in BOX},
        "gt_id": ident, "proposal_id": np.full(len(rows), -1, dtype=np.int64),
        "group": stretch, "score": score[stretch],
        "category": np.where(np.isin(category, (1, 2, 3)), category, -1),
    })
    result["evidence"] = pd.Series(evidence_strings({
        "out_of_view": rows["out_of_view"].to_numpy(np.int64),
        "occlusion": rows["occlusion"].to_numpy(np.int64),
        "category": category,
        "border_distance": rows["border_distance"].to_numpy(np.float64),
        "detected": hit, "detection_score": evidence,
        "iou_nearest_gt": nearest_gt,
        "support_share": share[stretch], "mean_detection_score": mean_score[stretch],
        "stretch_length": length[stretch].astype(np.int64),
        "detection_evidence": mean_evidence[stretch],
        "annotated_stretches": np.full(len(rows), len(reference), dtype=np.int64),
    }), dtype="string")
    return result
