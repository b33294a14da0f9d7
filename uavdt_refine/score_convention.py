"""The detector's score scale against the one the tracker's thresholds assume, learnt per
sequence, and the scores mapped onto it; with the box convention
(:mod:`uavdt_refine.box_convention`), the one place where detections are made the scan's.

The tracker's thresholds are absolute (``ProposalConfig.tracker_overrides``: detections above
0.25 take part in the first association, above 0.30 start tracks, at most 0.02 are dropped),
and they assume a scale on which a detector scores the objects it sees well near the top of
[0, 1] and nearly all the annotated objects it finds well above its junk: nine in ten at least
``REFERENCE_SCORES[0]`` (0.4, above the new-track level), the best-seen twentieth at least
``REFERENCE_SCORES[1]``. Detectors differ in kind there: a model spreading its confidence over
many classes, a calibrated one that scores small objects 0.05-0.4, detectors of one benchmark
whose scales differ. On a lower scale the tracker would start few tracks and drop the small
objects' detections as junk, and every score the rules read would mean less than they assume.

The scale is learnt from the sequence's detections paired one-to-one with annotated boxes
(mutual best pairs at IoU ``MATCH_IOU``, :func:`~uavdt_refine.box_convention.mutual_pairs`,
after the box convention is mapped; every k-th frame of a long sequence,
:func:`~uavdt_refine.box_convention.learning_frames`): the scores at the quantiles
``SCORE_LEVELS`` of these pairs (those of the annotated objects the detector finds). Where the
upper one (the best-seen twentieth) reaches ``SCALE_TOP`` (0.5) and the median
``SCALE_MEDIAN`` (0.2), or fewer than ``MIN_PAIRS`` detections pair, the scores are left as
they are: the map lifts a lower scale, it never lowers a higher one (the thresholds were set
low, for evidence gathering, so a confident detector loses nothing by them; a sequence of tiny
objects scores low on any detector, hence the bounds well below the reference). Else every
score ``s`` of the sequence (false detections too) becomes ``max(s, min(SCORE_CEILING,
factor * s ** power))``: monotone, so the detections keep their ranking, with ``power`` and
``factor`` the log-linear map taking the lowest and the upper quantile onto
``REFERENCE_SCORES`` (``power`` at most 1: where the pairs' scores spread less than the
reference, the map is the scale factor of the upper quantile alone).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.box_convention import (
    MATCH_IOU,
    MIN_PAIRS,
    align_detections,
    announce_box_convention,
    learning_frames,
    mutual_pairs,
)
from uavdt_refine.formats import BOX_COLUMNS

SCORE_LEVELS = (0.10, 0.50, 0.95)
"""Quantiles of the paired detections' scores the scale is read at."""
REFERENCE_SCORES = (0.40, 0.95)
"""The lowest and the upper quantile's scores on the scale the tracker's thresholds assume."""
SCALE_MEDIAN = 0.2
"""Least median score of a scale left as it is."""
SCALE_TOP = 0.5
"""Least score at the upper quantile of a scale left as it is."""
SCORE_CEILING = 0.99
"""Highest mapped score (the top of the detection files' scores)."""


@dataclass(frozen=True)
class ScoreScale:
    """The learnt scale: the paired detections' scores at ``SCORE_LEVELS`` (``quantiles``) and
    the map ``factor * s ** power``; ``applied``: False where the scores are left as they are
    (``reason``)."""

    pairs: int
    quantiles: tuple[float, ...]
    factor: float = 1.0
    power: float = 1.0
    applied: bool = False
    reason: str = ""

    def summary(self) -> dict:
        """For ``summary.json``: the pairs, the quantiles read and the map."""
        return {"applied": self.applied, "pairs": self.pairs,
                "quantiles": {f"{level:g}": round(value, 4) for level, value
                              in zip(SCORE_LEVELS, self.quantiles, strict=True)},
                **({"factor": round(self.factor, 4), "power": round(self.power, 4)}
                   if self.applied else {"reason": self.reason})}

    def mapped(self, score: np.ndarray) -> np.ndarray:
        """Scores on the reference scale (as they are where the map is not applied), rounded
        to 1e-4 as in the detection files."""
        score = np.asarray(score, dtype=np.float64)
        if not self.applied:
            return score
        lifted = np.minimum(self.factor * np.maximum(score, 0.0) ** self.power, SCORE_CEILING)
        return np.round(np.maximum(score, lifted), 4)


def learn_score_scale(gt: pd.DataFrame, detections: pd.DataFrame) -> ScoreScale:
    """The detections' score scale against the reference (see the module docstring);
    ``detections`` in ``gt``'s box convention."""
    if len(gt) == 0 or len(detections) == 0:
        return ScoreScale(0, (float("nan"),) * 3, reason="no annotated boxes or no detections")
    gt_frame, det_frame = gt["frame"].to_numpy(), detections["frame"].to_numpy()
    kept_gt, kept_det = learning_frames(gt_frame, det_frame)
    boxes = [table[list(BOX_COLUMNS)].to_numpy(dtype=np.float64).reshape(-1, 4)
             for table in (gt, detections)]
    _, det_rows = mutual_pairs(gt_frame[kept_gt], boxes[0][kept_gt], det_frame[kept_det],
                               boxes[1][kept_det], MATCH_IOU)
    if len(det_rows) < MIN_PAIRS:
        return ScoreScale(len(det_rows), (float("nan"),) * 3, reason=(
            f"{len(det_rows)} detections paired with annotated boxes, under {MIN_PAIRS}"))
    scores = detections["score"].to_numpy(dtype=np.float64)[kept_det][det_rows]
    low, median, top = (float(value) for value in np.quantile(scores, SCORE_LEVELS))
    if top >= SCALE_TOP and median >= SCALE_MEDIAN:
        return ScoreScale(len(det_rows), (low, median, top), reason=(
            f"the paired detections' scores reach {SCALE_MEDIAN} at the median and "
            f"{SCALE_TOP} at the {SCORE_LEVELS[2]:g} quantile"))
    reference_low, reference_top = REFERENCE_SCORES
    spread = np.log(top / low) if low > 0 else np.inf
    power = float(min(1.0, np.log(reference_top / reference_low) / spread))
    factor = float(reference_top / top ** power)
    return ScoreScale(len(det_rows), (low, median, top), factor, power, applied=True)


def conform_detections(detections: pd.DataFrame, gt: pd.DataFrame, learn_boxes: bool = True,
                       learn_scores: bool = True) -> tuple[pd.DataFrame, dict]:
    """``detections`` made the scan's: in ``gt``'s box convention
    (:func:`~uavdt_refine.box_convention.align_detections`), then their scores on the
    reference scale (:func:`learn_score_scale`); and what was learnt (``box_convention`` and
    ``score_scale`` summaries). ``learn_boxes`` / ``learn_scores`` False (the scan settings
    ``learn_box_convention`` / ``learn_score_scale``) leave boxes / scores as read."""
    detections, boxes = align_detections(detections, gt, learn_boxes)
    if not learn_scores:
        return detections, {"box_convention": boxes, "score_scale": {
            "applied": False, "reason": "off (learn_score_scale = false)"}}
    scale = learn_score_scale(gt, detections)
    if scale.applied:
        detections = detections.assign(score=scale.mapped(detections["score"].to_numpy()))
    return detections, {"box_convention": boxes, "score_scale": scale.summary()}


def score_scale_summary(stats: list[tuple[str, dict]]) -> dict:
    """For ``summary.json``: the sequences whose scores were mapped and the median of their
    maps' factors and powers and of their paired scores' upper quantiles."""
    learnt = {name: found["score_scale"] for name, found in stats
              if found.get("score_scale", {}).get("applied")}
    median = {key: round(float(np.median([found[key] for found in learnt.values()])), 4)
              for key in ("factor", "power")} if learnt else {}
    if learnt:
        median["upper_quantile"] = round(float(np.median(
            [found["quantiles"][f"{SCORE_LEVELS[2]:g}"] for found in learnt.values()])), 4)
    return {"mapped": sorted(learnt), "sequences": len(stats), **median}


def announce_conventions(summary: dict) -> None:
    """Lines on stderr where the detections of some sequence were mapped: their boxes
    (:func:`~uavdt_refine.box_convention.announce_box_convention`), their scores."""
    announce_box_convention(summary["box_convention"])
    scale = summary["score_scale"]
    if scale["mapped"]:
        print(f"scan: the detections' scores sit on a lower scale than the tracker's thresholds "
              f"assume in {len(scale['mapped'])} of {scale['sequences']} sequences (the best-"
              f"seen twentieth of the annotated objects' detections scoring "
              f"{scale['upper_quantile']:.3f}, median over them): lifted onto it as "
              f"{scale['factor']:.2f} * s ** {scale['power']:.2f} (median; scan setting "
              "learn_score_scale = false leaves them)", file=sys.stderr)
