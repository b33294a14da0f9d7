"""What the image cues of a flag are worth, learnt from the sequence under review
(:func:`reference_pairs`, :func:`cue_log_ratios`): the log likelihood ratio that
:func:`uavdt_refine.rules.appearance.add_appearance_evidence` adds to a flag's logit.

A flagged box's cues (:class:`uavdt_refine.rules.appearance.PairCues`: its colour-histogram,
scaled-image and template likeness to its GT track's box elsewhere, and its likeness to the
ground around it) ask one question: does the box show its track's object? How much a value
says depends on the frames, the camera and the objects, so each sequence answers it on its own
boxes. In ``image_cue_sample_frames`` frames spread over the sequence:

- **object**: annotated GT boxes there (supported by a detection, where detections are given;
  none that a flag names), each paired with its own track's box ``d`` frames away, ``d`` drawn
  from the distances between the flagged boxes and their references, so the samples are
  compared across the spans the flags are;
- **empty ground**: the same boxes displaced off their objects by ``stray_displacement`` box
  sizes, as the stray probes of :mod:`uavdt_refine.rules.support` are (left, right, up and down
  in turn; kept where mostly inside the image, overlapping no annotated box and no detection
  by ``support_iou``), each paired with the same reference box.

A logistic regression of object against ground on the cues a flag has (standardised; classes
weighed equally, ridge ``scorer_regularisation``) gives log p(cues | object) / p(cues | ground)
as its decision value; the correlated cues (all three pair cues ask "like the track?") are
weighed jointly, not added as if independent. The ratio is clipped to +-log(1 + n), n the
smaller class's sample count: n samples of each that never overlap support a ratio of about n
and no more. With fewer than ``image_cue_min_samples`` of either class the cues are evidence
only (ratio 0).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import best_overlap, boxes_of
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.support import moved_off

CUE_NAMES = ("histogram", "scaled", "template", "surroundings")
"""The columns of a cue matrix (see :class:`uavdt_refine.rules.appearance.PairCues`)."""


def sample_frames(gt: pd.DataFrame, count: int) -> np.ndarray:
    """``count`` frames holding GT boxes, evenly spread over them (all if fewer)."""
    frames = np.unique(gt["frame"].to_numpy(dtype=np.int64))
    if len(frames) <= count:
        return frames
    return frames[np.unique(np.linspace(0, len(frames) - 1, count).round().astype(np.int64))]


def reference_pairs(gt: pd.DataFrame, named: pd.MultiIndex, distances: np.ndarray,
                    config: RulesConfig, detections: pd.DataFrame | None = None,
                    annotated: pd.DataFrame | None = None) -> pd.DataFrame:
    """The object and empty-ground samples of one sequence (see the module docstring) as crop
    pairs (columns frame, left, top, width, height, ref_frame, ref_left ... ref_height and
    ``object``: True for an annotated box, False for a displaced one). ``named``: (gt_id,
    frame) of the boxes flags name (left out of the samples and of the references);
    ``distances``: the flags' reference distances in frames (1 if empty); ``annotated``: every
    annotated box (the whole file; None: ``gt``)."""
    columns = ["frame", "left", "top", "width", "height", "ref_frame", "ref_left", "ref_top",
               "ref_width", "ref_height", "object"]
    keys = pd.MultiIndex.from_arrays([gt["id"].to_numpy(np.int64),
                                      gt["frame"].to_numpy(np.int64)])
    clean = gt[~keys.isin(named)]
    frames = sample_frames(clean, config.image_cue_sample_frames)
    chosen = clean[clean["frame"].isin(frames)]
    if detections is not None and len(detections) and len(chosen):
        overlap, _ = best_overlap(chosen["frame"].to_numpy(), boxes_of(chosen),
                                  detections["frame"].to_numpy(), boxes_of(detections))
        chosen = chosen[overlap >= config.support_iou]
    if len(chosen) == 0:
        return pd.DataFrame({name: [] for name in columns})
    distances = np.sort(np.asarray(distances, dtype=np.int64))
    distances = distances[distances >= 1] if len(distances) else distances
    if len(distances) == 0:
        distances = np.ones(1, dtype=np.int64)
    # Per sample frame one distance, the flags' quantiles in turn, alternating forward and back.
    which = np.searchsorted(frames, chosen["frame"].to_numpy(np.int64))
    quantile = distances[np.minimum(((which + 0.5) / len(frames) * len(distances)).astype(
        np.int64), len(distances) - 1)]
    target = chosen["frame"].to_numpy(np.int64) + np.where(which % 2 == 0, 1, -1) * quantile
    query = pd.DataFrame({"gt_id": chosen["id"].to_numpy(np.int64),
                          "frame": chosen["frame"].to_numpy(np.int64), "target": target,
                          **{c: chosen[c].to_numpy(np.float64)
                             for c in ("left", "top", "width", "height")}})
    pool = pd.DataFrame({"gt_id": clean["id"].to_numpy(np.int64),
                         "ref_frame": clean["frame"].to_numpy(np.int64),
                         **{f"ref_{c}": clean[c].to_numpy(np.float64)
                            for c in ("left", "top", "width", "height")}})
    joined = pd.merge_asof(query.sort_values("target", kind="stable"),
                           pool.sort_values("ref_frame", kind="stable"), left_on="target",
                           right_on="ref_frame", by="gt_id", direction="nearest")
    joined = joined.dropna(subset=["ref_frame"])
    joined = joined[joined["ref_frame"] != joined["frame"]].astype({"ref_frame": np.int64})
    joined = joined.sort_values(["frame", "gt_id"], kind="stable", ignore_index=True)
    if len(joined) == 0:
        return pd.DataFrame({name: [] for name in columns})
    moved, keep = moved_off(boxes_of(joined), config)
    frame = joined["frame"].to_numpy(np.int64)
    annotated = gt if annotated is None or len(annotated) == 0 else annotated
    touching, _ = best_overlap(frame, moved, annotated["frame"].to_numpy(), boxes_of(annotated))
    keep &= touching <= 0.0
    if detections is not None and len(detections):
        detected, _ = best_overlap(frame, moved, detections["frame"].to_numpy(),
                                   boxes_of(detections))
        keep &= detected < config.support_iou
    ground = joined[keep].copy()
    ground[["left", "top", "width", "height"]] = moved[keep]
    pairs = pd.concat([joined.assign(object=True), ground.assign(object=False)],
                      ignore_index=True)
    return pairs[columns]


def cue_log_ratios(object_cues: np.ndarray, ground_cues: np.ndarray, cues: np.ndarray,
                   config: RulesConfig, names: tuple[str, ...] = CUE_NAMES
                   ) -> tuple[np.ndarray, dict]:
    """Per row of ``cues`` (columns ``names``, NaN where unknown): log p(cues | object) /
    p(cues | empty ground), learnt from the samples ``object_cues`` and ``ground_cues`` on the
    cues that row has (one fit per such set of cues; see the module docstring); 0 where the
    row has no cue or the samples are too few. Also what was learnt, per set of cues, for
    ``summary.json``."""
    from sklearn.linear_model import LogisticRegression

    cues = np.asarray(cues, dtype=np.float64).reshape(-1, len(names))
    object_cues = np.asarray(object_cues, dtype=np.float64).reshape(-1, len(names))
    ground_cues = np.asarray(ground_cues, dtype=np.float64).reshape(-1, len(names))
    ratio = np.zeros(len(cues))
    known = np.isfinite(cues)
    report: dict = {"object_samples": len(object_cues), "ground_samples": len(ground_cues),
                    "fits": []}
    patterns, row_pattern = np.unique(known, axis=0, return_inverse=True)
    row_pattern = np.asarray(row_pattern).reshape(-1)
    for index, pattern in enumerate(patterns):
        if not pattern.any():
            continue
        rows = row_pattern == index
        positives = object_cues[np.isfinite(object_cues[:, pattern]).all(axis=1)][:, pattern]
        negatives = ground_cues[np.isfinite(ground_cues[:, pattern]).all(axis=1)][:, pattern]
        fewest = min(len(positives), len(negatives))
        used_names = [name for name, used in zip(names, pattern, strict=True) if used]
        if fewest < config.image_cue_min_samples:
            report["fits"].append({"cues": used_names, "object": len(positives),
                                   "ground": len(negatives), "fitted": False})
            continue
        samples = np.vstack([positives, negatives])
        label = np.r_[np.ones(len(positives)), np.zeros(len(negatives))]
        centre, scale = samples.mean(axis=0), samples.std(axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        model = LogisticRegression(C=config.scorer_regularisation, class_weight="balanced",
                                   solver="newton-cholesky")
        model.fit((samples - centre) / scale, label)
        bound = float(np.log1p(fewest))
        ratio[rows] = np.clip(model.decision_function((cues[rows][:, pattern] - centre) / scale),
                              -bound, bound)
        report["fits"].append({
            "cues": used_names, "object": len(positives), "ground": len(negatives),
            "fitted": True,
            "bound": round(bound, 3),
            "weights": [round(float(w), 3) for w in model.coef_[0] / scale],
            "intercept": round(float(model.intercept_[0] - (model.coef_[0] / scale) @ centre),
                               3)})
    return ratio, report


__all__ = ["CUE_NAMES", "cue_log_ratios", "reference_pairs", "sample_frames"]
