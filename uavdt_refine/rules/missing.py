"""The ``missing`` and ``gap`` rule (:func:`find_missing`): proposal stretches that no GT box
covers.

Scores (``score`` in [0, 1], how sure the rule is that this is a real error):

- gaps: logistic in the stretch's hit rate and scores, and how far its hit rate falls below
  the rest of the proposal's (``attached_weights``);
- unlinked stretches and one-sided extensions: logistic in features that ask whether the
  stretch looks to the detector like the annotated vehicles do (:class:`DetectorProfile`: score
  for its size, hit rate, jitter, moving with the scene (unlike the annotated vehicles),
  size, whether it appears or vanishes in mid-view; ``whole_track_weights``). This
  is what tells a persistent false detection from an unannotated car. The weights were fitted
  with ``tools/bench_scan_quality.py --fit`` on the train sets only.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import (
    BoxPairs,
    best_overlap,
    boxes_of,
    iou_matrix_pairs,
    marked_neighbours,
)
from uavdt_refine.rules.config import WHOLE_TRACK_FEATURES, RulesConfig
from uavdt_refine.rules.features import (
    DetectorProfile,
    detector_profile,
    hidden_border,
    outside_fraction,
    whole_track_features,
)
from uavdt_refine.rules.rows import empty_rows, evidence_strings
from uavdt_refine.rules.scoring import sigmoid


def _boundary_offsets(track: np.ndarray, linked: np.ndarray, offsets: np.ndarray,
                      rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The proposal-to-GT offset to carry from each linked row into a stretch after it (the
    mean over it and up to ``rows - 1`` linked rows before it, same track) and into a stretch
    before it (it and the ones after). One row's offset carries that frame's detector jitter;
    a few rows' mean carries how the annotators drew the object. ``track`` is sorted, rows of
    a track in frame order; ``offsets`` holds one row per linked row."""
    before = np.zeros((len(track), 4))
    after = np.zeros((len(track), 4))
    positions = np.flatnonzero(linked)
    if len(positions) == 0:
        return before, after
    owner = track[positions]
    rank = np.arange(len(positions))
    first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    last = np.r_[first[1:] - 1, len(positions) - 1]
    counts = last - first + 1
    track_first = np.repeat(first, counts)
    track_last = np.repeat(last, counts)
    total = np.vstack([np.zeros((1, 4)), np.cumsum(offsets, axis=0)])
    low = np.maximum(rank - rows + 1, track_first)
    high = np.minimum(rank + rows - 1, track_last)
    before[positions] = (total[rank + 1] - total[low]) / (rank + 1 - low)[:, None]
    after[positions] = (total[high + 1] - total[rank]) / (high + 1 - rank)[:, None]
    return before, after


def find_missing(gt: pd.DataFrame, proposals: pd.DataFrame, ignore: pd.DataFrame | None,
                 config: RulesConfig, detections: pd.DataFrame | None = None,
                 also_annotated: pd.DataFrame | None = None,
                 profile: DetectorProfile | None = None, scene=None,
                 images_used: bool = False, pairs: BoxPairs | None = None,
                 attributes: pd.DataFrame | None = None) -> pd.DataFrame:
    """Missing and gap flag rows (without flag_id / sequence), groups numbered from 0.

    ``detections`` (the table the proposals were built from; needed for the jitter cue, via the
    proposals' ``detection_index``) and ``profile`` feed the score of unlinked stretches.
    ``also_annotated``: boxes annotated elsewhere that the checked GT leaves out on purpose
    (e.g. the partly out-of-view boxes of ``SEQ_gt_whole.txt`` that ``SEQ_gt.txt`` omits); a
    proposal they cover is not missing. ``pairs``: ``BoxPairs.of(gt, proposals sorted by
    (track_id, frame))``, if known. ``attributes``: the whole file's occlusion levels
    (:func:`hidden_border`), if known.
    """
    if len(proposals) == 0:
        return empty_rows()
    if profile is None:
        profile = detector_profile(gt, detections if detections is not None else gt.iloc[:0],
                                   config)
    props = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    frame = props["frame"].to_numpy(dtype=np.int64)
    track = props["track_id"].to_numpy(dtype=np.int64)
    boxes = boxes_of(props)
    detected = props["detected"].to_numpy(dtype=bool)
    det_score = props["score"].to_numpy(dtype=np.float64)
    gt_frame = gt["frame"].to_numpy(dtype=np.int64)
    gt_ids = gt["id"].to_numpy(dtype=np.int64)
    gt_boxes = boxes_of(gt)

    pairs = pairs if pairs is not None else BoxPairs.of(gt, props)
    iou, gt_row = pairs.best_of_b
    attached_id = np.full(len(props), -1, dtype=np.int64)
    covered, best_held = _gt_coverage(pairs, gt_row, boxes, config)
    linked_rows = (iou >= config.attach_iou) & (gt_row >= 0) & ~best_held
    attached_id[linked_rows] = gt_ids[gt_row[linked_rows]]
    in_ignore = np.zeros(len(props), dtype=bool)
    if ignore is not None and len(ignore):
        # Inside a GT track's hole too: 25 of the 117 holes in the tracks of the real UAVDT GT
        # pass through an ignore region (which holds 0.35% of the boxes); annotators stop
        # there on purpose.
        ioa, _ = best_overlap(frame, boxes, ignore["frame"].to_numpy(), boxes_of(ignore), "ioa")
        in_ignore = ioa >= config.ignore_overlap
    if also_annotated is not None and len(also_annotated):
        other, _ = best_overlap(frame, boxes, also_annotated["frame"].to_numpy(),
                                boxes_of(also_annotated))
        in_ignore |= other >= config.cover_iou
    outside = outside_fraction(boxes, config.image_width, config.image_height)
    candidate = ~covered & ~in_ignore & (outside < 0.5)

    linked = attached_id >= 0
    before, after = marked_neighbours(linked, track)

    rows = np.flatnonzero(candidate)
    if len(rows) == 0:
        return empty_rows()
    # Runs of consecutive candidate rows of one track.
    new_run = np.ones(len(rows), dtype=bool)
    new_run[1:] = (rows[1:] != rows[:-1] + 1) | (track[rows[1:]] != track[rows[:-1]])
    run = np.cumsum(new_run) - 1
    run_first = rows[new_run]
    run_last = rows[np.append(np.flatnonzero(new_run)[1:] - 1, len(rows) - 1)]
    run_before = before[run_first]
    run_after = after[run_last]
    before_id = np.where(run_before >= 0, attached_id[np.maximum(run_before, 0)], -1)
    after_id = np.where(run_after >= 0, attached_id[np.maximum(run_after, 0)], -1)

    # A GT track can only have lost a stretch if it has no box in any frame of the stretch.
    gt_keys = np.unique(gt_ids * 1_000_000 + gt_frame)

    def absent_throughout(candidate_id: np.ndarray) -> np.ndarray:
        per_row = candidate_id[run]
        present = np.isin(per_row * 1_000_000 + frame[rows], gt_keys) & (per_row >= 0)
        return (candidate_id >= 0) & (np.bincount(run, present, minlength=len(run_first)) == 0)

    before_ok = absent_throughout(before_id)
    after_ok = absent_throughout(after_id)
    is_gap = before_ok & after_ok & (before_id == after_id)
    # The nearer side wins for an extension; a gap uses both.
    use_before = before_ok & (~after_ok | (frame[run_first] - frame[np.maximum(run_before, 0)]
                                          <= frame[np.maximum(run_after, 0)] - frame[run_last]))
    link_id = np.where(is_gap | use_before, before_id, np.where(after_ok, after_id, -1))

    # Box to add: the proposal box plus the proposal->GT offset at the boundary (interpolated
    # across a gap), so the added box matches how the annotators drew this object.
    offset_before, offset_after = _boundary_offsets(
        track, linked, gt_boxes[gt_row[linked]] - boxes[linked], config.offset_rows)
    run_of_row = run
    off_before = offset_before[np.maximum(run_before, 0)][run_of_row]
    off_after = offset_after[np.maximum(run_after, 0)][run_of_row]
    f_before = frame[np.maximum(run_before, 0)][run_of_row].astype(np.float64)
    f_after = frame[np.maximum(run_after, 0)][run_of_row].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((frame[rows] - f_before) / np.maximum(f_after - f_before, 1), 0, 1)[:, None]
    row_gap = is_gap[run_of_row][:, None]
    row_before = use_before[run_of_row][:, None]
    row_after = (~use_before & after_ok)[run_of_row][:, None]
    row_offset = np.where(row_gap, off_before * (1 - t) + off_after * t,
                          np.where(row_before, off_before, np.where(row_after, off_after, 0.0)))
    out_boxes = boxes[rows] + row_offset
    out_boxes[:, 2:] = np.maximum(out_boxes[:, 2:], 1.0)

    # Per-run statistics for the score.
    run_length = np.bincount(run).astype(np.float64)
    row_detected = detected[rows]
    run_hits = np.bincount(run, row_detected).astype(np.float64)
    run_hit_rate = run_hits / run_length
    run_mean_score = (np.bincount(run, np.where(row_detected, det_score[rows], 0.0))
                      / np.maximum(run_hits, 1))
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3], 1.0))
    run_size = pd.Series(size[rows]).groupby(run).median().to_numpy()
    track_length = np.bincount(track - track.min())[track[run_first] - track.min()].astype(float)
    features = whole_track_features(run, rows, frame, track, boxes, size, detected, run_length,
                                     run_hit_rate, run_mean_score, run_size, gt, gt_boxes,
                                     props, detections, profile, config, scene, images_used)

    track_hits = np.bincount(track - track.min(), detected)[track[run_first] - track.min()]
    elsewhere = track_length - run_length
    track_hit_rate = np.where(elsewhere > 0, (track_hits - run_hits) / np.maximum(elsewhere, 1),
                              run_hit_rate)
    hit_rate_drop = np.maximum(track_hit_rate - run_hit_rate, 0.0)
    weights = np.asarray(config.attached_weights_images if images_used
                         else config.attached_weights)
    hidden = np.zeros(len(run_first), dtype=bool)
    gaps = np.flatnonzero(is_gap)
    hidden[gaps] = hidden_border(gt, attributes, gt_row[run_before[gaps]],
                                 gt_row[run_after[gaps]])
    attached_logit = (weights[0] + weights[1] * run_hit_rate + weights[2] * run_mean_score
                      + weights[3] * np.log10(np.maximum(track_length, 1))
                      + weights[4] * hit_rate_drop
                      + hidden * (config.hidden_border_weight_images if images_used
                                  else config.hidden_border_weight))
    whole_logit = features @ np.asarray(config.whole_track_weights_images if images_used
                                        else config.whole_track_weights)
    # A hole both sides of which the tracker ties to one GT track is very likely a real gap;
    # a stretch continuing a GT track on one side only must also look like a real object (a
    # tracker can drift from a vehicle onto a false source), so it gets the whole-track score
    # with a bonus for the continuation.
    # An extension the detector backs far less often than its proposal elsewhere is likelier
    # the tracker coasting on something else after the annotated object ended.
    extension = (link_id >= 0) & ~is_gap
    extension_drop = np.maximum(hit_rate_drop - config.extension_drop_allowance, 0.0)
    extension_logit = config.extension_bonus - config.extension_drop_weight * extension_drop
    run_score = np.where(is_gap, sigmoid(attached_logit),
                         sigmoid(whole_logit + np.where(extension, extension_logit, 0.0)))
    backed = row_detected.copy()
    if "image_matched" in props:
        backed |= props["image_matched"].to_numpy(dtype=bool)[rows]
    run_evidence = np.bincount(run, backed, minlength=len(run_first))
    keep_run = (run_score >= config.min_missing_score) & (
        (link_id >= 0) | ((run_length >= config.min_whole_track_length) & (run_evidence > 0)))

    keep_row = keep_run[run]
    if config.border_margin >= 0:
        margin = config.border_margin
        at_border = ((out_boxes[:, 0] <= margin) | (out_boxes[:, 1] <= margin)
                     | (out_boxes[:, 0] + out_boxes[:, 2] >= config.image_width - margin)
                     | (out_boxes[:, 1] + out_boxes[:, 3] >= config.image_height - margin))
        keep_row &= ~(at_border & (extension | is_gap)[run])
    kinds = np.where(is_gap, "gap", "missing")
    kept = np.flatnonzero(keep_row)
    kept_run = run[kept]
    kept_rows = rows[kept]
    evidence = evidence_strings({
        "detected": row_detected[kept],
        "detection_score": np.where(row_detected[kept], det_score[kept_rows], 0.0),
        "iou_nearest_gt": iou[kept_rows], "run_length": run_length[kept_run].astype(np.int64),
        "run_hit_rate": run_hit_rate[kept_run], "run_mean_score": run_mean_score[kept_run],
        "track_length": track_length[kept_run].astype(np.int64),
        "track_hit_rate": track_hit_rate[kept_run],
        "linked_gt_id": link_id[kept_run], "hidden_border": hidden[kept_run],
        **{name: features[kept_run, column] for column, name in enumerate(WHOLE_TRACK_FEATURES)
           if name not in ("bias", "mean_score")},
    })
    result = pd.DataFrame({
        "frame": frame[kept_rows], "kind": kinds[kept_run],
        "left": out_boxes[kept, 0], "top": out_boxes[kept, 1],
        "width": out_boxes[kept, 2], "height": out_boxes[kept, 3],
        "gt_id": link_id[kept_run], "proposal_id": track[kept_rows], "group": kept_run,
        "score": run_score[kept_run],
        "category": props["category"].to_numpy(dtype=np.int64)[kept_rows],
        "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result


def _gt_coverage(pairs: BoxPairs, gt_row: np.ndarray, boxes: np.ndarray, config: RulesConfig
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per proposal row (``pairs``: ``BoxPairs.of(gt, proposals)``; ``gt_row``: each row's
    best-overlapping GT row, ``pairs.best_of_b``; ``boxes``: the proposals' boxes): whether a
    GT box covers it (``cover_iou``) that no other, distinct proposal box holds, and whether its
    best-overlapping GT box is so held (then it may not link to that track either).

    A GT box is held by another proposal box when that box overlaps it by ``attach_iou`` and
    more than this one does, and overlaps this one by less than ``attach_iou`` (see
    ``RulesConfig.cover_iou``)."""
    close = pairs.iou >= config.cover_iou
    gt_of, row, iou = pairs.a[close], pairs.b[close], pairs.iou[close]
    holder_iou, holder = pairs.best_of_a
    holder_iou, holder = holder_iou[gt_of], holder[gt_of]
    held = ((holder != row) & (holder_iou >= config.attach_iou) & (holder_iou > iou)
            & (iou_matrix_pairs(boxes[row], boxes[np.maximum(holder, 0)]) < config.attach_iou))
    covered = np.zeros(len(boxes), dtype=bool)
    covered[row[~held]] = True
    best_held = np.zeros(len(boxes), dtype=bool)
    best_held[row[held & (gt_of == gt_row[row])]] = True
    return covered, best_held
