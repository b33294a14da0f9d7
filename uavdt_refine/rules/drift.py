"""The ``drift`` rule: a stretch of a GT track whose box slid away from a confident proposal.

An annotation that lags its object (a box interpolated between keyframes while the vehicle turns
or brakes, or a box dragged late) stays on the track but leaves the object for a while and comes
back. The tracker, which follows the detections, stays on the object. So the evidence is a GT
track and a proposal that agree (IoU >= ``drift_agree_iou``) right before and after a stretch,
and disagree inside it, while detections keep backing the proposal there.

Three things make the rule precise rather than a list of loose boxes:

- The proposal is compared after moving it by the proposal-to-GT offset measured where the two
  agree (the median over up to ``drift_offset_boxes`` agreeing boxes each side, interpolated
  across the stretch): a GT track that is drawn consistently looser, larger or shifted than the
  detector's boxes keeps that style throughout and is never flagged. The flag's box is that
  moved proposal box, so an accepted flag fits how the annotators drew this object. Agreeing
  means closer than merely linked (``attach_iou``): a drift starts slowly, and the offset of
  its first, still linked boxes would already lean towards it.
- The proposal must be detector-backed inside the stretch: ``drift_min_far`` of the GT boxes
  far from it (IoU below ``drift_iou``) must face a detected proposal box, and at least
  ``drift_min_hit_rate`` of its boxes in the stretch must be detected. Boxes the proposals
  interpolated between detections say where the object would be, not where it is: on the train
  sets nearly every false candidate was a GT track rightly following a turn that the
  interpolation cut short, with no detection in the stretch at all.
- The flagged boxes are contiguous (all below ``attach_iou``), and the proposal may not sit on
  another annotated object there (then the tracker, not the annotation, changed objects), nor
  change size beyond ``drift_max_area_ratio`` (a box slides off its object at its own size; a
  proposal that grew onto a detection of two cars side by side is no correction).
  One-sided stretches (the GT and the proposal agree on one side only, because the track or the
  proposal ends) need ``drift_anchor_boxes`` agreeing boxes on that side, and may not reach the
  track's own first or last box: there a box off its proposal is as much an over-long end as a
  drift, and the removal rule judges it (on the train sets, all 30 such boxes were false).

Everything is vectorised over boxes; the boxes of a GT track are paired with its anchor proposal
through sorted (track, frame) keys.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, boxes_of, iou_matrix_pairs, marked_neighbours
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.drift_scorer import DriftMixture, DriftRuns, fit_drift_mixture
from uavdt_refine.rules.rows import empty_rows, evidence_strings

_KEY = 10_000_000  # frames per track in the (track, frame) keys


def _run_length(agree: np.ndarray, partner: np.ndarray, ident: np.ndarray,
                frame: np.ndarray) -> np.ndarray:
    """Per row: the length of its run of agreeing rows (same track and proposal, consecutive
    frames); 0 for rows that do not agree."""
    same = np.zeros(len(agree), dtype=bool)
    same[1:] = (agree[1:] & agree[:-1] & (ident[1:] == ident[:-1])
                & (partner[1:] == partner[:-1]) & (frame[1:] == frame[:-1] + 1))
    run = np.cumsum(~same) - 1
    return np.where(agree, np.bincount(run)[run], 0)


def _agreement_segments(agree: np.ndarray, partner: np.ndarray,
                        ident: np.ndarray) -> tuple[np.ndarray, ...]:
    """The agreeing rows grouped by (track, proposal), in row order: per agreeing row, the index
    of its segment's first and last agreeing row (indices among the agreeing rows), and per row
    its index among the agreeing rows (-1 if it does not agree)."""
    rows = np.flatnonzero(agree)
    index = np.full(len(agree), -1, dtype=np.int64)
    index[rows] = np.arange(len(rows))
    new = np.r_[True, (ident[rows][1:] != ident[rows][:-1])
                | (partner[rows][1:] != partner[rows][:-1])]
    segment = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    return starts[segment], (np.r_[starts[1:], len(rows)] - 1)[segment], index


def _window_median(values: np.ndarray, at: np.ndarray, first: np.ndarray, last: np.ndarray,
                   window: int, forward: bool) -> np.ndarray:
    """Per index in ``at``: the median of up to ``window`` rows of ``values`` starting
    (``forward``) or ending there, kept within the segment ``first[at] .. last[at]``. The
    median, as the first boxes of a slow drift still agree but already lean towards it."""
    steps = np.arange(window)
    index = at[:, None] + steps[None] if forward else at[:, None] - steps[None]
    valid = index <= last[at][:, None] if forward else index >= first[at][:, None]
    picked = np.where(valid[:, :, None], values[np.clip(index, 0, len(values) - 1)], np.inf)
    picked.sort(axis=1)
    count = valid.sum(axis=1)
    every = np.arange(len(at))
    return (picked[every, (count - 1) // 2] + picked[every, count // 2]) / 2


def find_drift(gt: pd.DataFrame, proposals: pd.DataFrame, config: RulesConfig | None = None,
               pairs: BoxPairs | None = None) -> pd.DataFrame:
    """Drift flag rows of one sequence, scored by the mixture learnt from its own runs off the
    proposal (see :func:`drift_candidates`)."""
    return drift_candidates(gt, proposals, config, pairs)[0]


def drift_candidates(gt: pd.DataFrame, proposals: pd.DataFrame,
                     config: RulesConfig | None = None, pairs: BoxPairs | None = None,
                     mixture: DriftMixture | None = None) -> tuple[pd.DataFrame, DriftRuns]:
    """Drift flag rows (``FLAG_ROW_COLUMNS`` of :mod:`uavdt_refine.rules`, groups from 0) of one
    sequence, every candidate with its score (no score floor: the caller applies
    ``min_drift_score``).

    ``gt``: frame, id, left, top, width, height. ``proposals``: the proposal table of
    :mod:`uavdt_refine.proposals` (``detected`` tells detections from interpolated boxes).
    Each row's box is the proposed correction; ``gt_id`` the drifting track; ``proposal_id`` the
    anchor proposal. Evidence: IoU of the GT box to the moved proposal box, its smallest value
    over the stretch, the proposal's detection hit rate and mean score in the stretch, the far
    boxes facing a detection, the offset (px, GT centre to proposed centre), the stretch length
    and which sides anchor it. Also the sequence's runs off the proposal (:class:`DriftRuns`:
    the candidates' stretches and the shallower ones that teach the scorer). The score is
    P(drifted) under ``mixture`` (:mod:`uavdt_refine.rules.drift_scorer`; None: the mixture
    learnt from these runs, the prior one where they are too few). ``pairs``: ``BoxPairs.of``
    the GT sorted by (id, frame) and the proposals sorted by (track_id, frame), if known.
    """
    config = config or RulesConfig()
    if len(gt) == 0 or len(proposals) == 0:
        return empty_rows(), DriftRuns.empty()
    gt = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    props = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    ident = gt["id"].to_numpy(dtype=np.int64)
    frame = gt["frame"].to_numpy(dtype=np.int64)
    boxes = boxes_of(gt)
    p_frame = props["frame"].to_numpy(dtype=np.int64)
    p_track = props["track_id"].to_numpy(dtype=np.int64)
    p_boxes = boxes_of(props)
    p_detected = props["detected"].to_numpy(dtype=bool)
    p_score = props["score"].to_numpy(dtype=np.float64)

    # Where GT and a proposal agree, and the proposal-to-GT offset there.
    pairs = pairs if pairs is not None else BoxPairs.of(gt, props)
    iou, p_row = pairs.best_of_a
    agree = (iou >= config.drift_agree_iou) & (p_row >= 0)
    partner = np.where(agree, p_track[np.maximum(p_row, 0)], -1)
    # Only runs of agreement anchor: a drifting box may pass over another vehicle's proposal
    # for a frame or two, which must not end the stretch. Agreement with another proposal,
    # though, rules out a one-sided stretch on its side (the GT may follow another object).
    near_before, near_after = marked_neighbours(agree, ident)
    other_before = np.where(near_before >= 0, partner[np.maximum(near_before, 0)], -1)
    other_after = np.where(near_after >= 0, partner[np.maximum(near_after, 0)], -1)
    agree &= _run_length(agree, partner, ident, frame) >= config.drift_min_agree_run
    if not agree.any():
        return empty_rows(), DriftRuns.empty()
    partner = np.where(agree, partner, -1)
    before, after = marked_neighbours(agree, ident)
    first, last, index = _agreement_segments(agree, partner, ident)

    has_before, has_after = before >= 0, after >= 0
    b_safe, a_safe = np.maximum(before, 0), np.maximum(after, 0)
    count_to = np.where(has_before, index[b_safe] - first[np.maximum(index[b_safe], 0)] + 1, 0)
    count_from = np.where(has_after, last[np.maximum(index[a_safe], 0)] - index[a_safe] + 1, 0)
    anchor_before = np.where(has_before, partner[b_safe], -1)
    anchor_after = np.where(has_after, partner[a_safe], -1)
    both = has_before & has_after & (anchor_before == anchor_after)
    only_before = (has_before & ~has_after & (count_to >= config.drift_anchor_boxes)
                   & ((other_after == -1) | (other_after == anchor_before)))
    only_after = (has_after & ~has_before & (count_from >= config.drift_anchor_boxes)
                  & ((other_before == -1) | (other_before == anchor_after)))
    anchor = np.where(both | only_before, anchor_before, np.where(only_after, anchor_after, -1))
    candidate = ~agree & (anchor >= 0)
    rows = np.flatnonzero(candidate)
    if len(rows) == 0:
        return empty_rows(), DriftRuns.empty()

    # The anchor proposal's box in each candidate frame.
    p_keys = p_track * _KEY + p_frame
    wanted = anchor[rows] * _KEY + frame[rows]
    slot = np.clip(np.searchsorted(p_keys, wanted), 0, len(p_keys) - 1)
    present = p_keys[slot] == wanted
    rows, slot = rows[present], slot[present]
    if len(rows) == 0:
        return empty_rows(), DriftRuns.empty()

    # The style offset: median over up to drift_offset_boxes agreeing boxes next to the
    # stretch, interpolated by frame across a two-sided stretch.
    offsets = boxes[agree] - p_boxes[p_row[agree]]
    window = config.drift_offset_boxes
    off_before = _window_median(offsets, np.maximum(index[b_safe[rows]], 0), first, last,
                                window, forward=False)
    off_after = _window_median(offsets, np.maximum(index[a_safe[rows]], 0), first, last,
                               window, forward=True)
    f_before = frame[b_safe[rows]].astype(np.float64)
    f_after = frame[a_safe[rows]].astype(np.float64)
    t = np.clip((frame[rows] - f_before) / np.maximum(f_after - f_before, 1.0), 0.0, 1.0)[:, None]
    two_sided = both[rows][:, None]
    row_offset = np.where(two_sided, off_before * (1 - t) + off_after * t,
                          np.where(only_after[rows][:, None], off_after, off_before))
    proposed = p_boxes[slot] + row_offset
    proposed[:, 2:] = np.maximum(proposed[:, 2:], 1.0)
    closeness = iou_matrix_pairs(boxes[rows], proposed)

    # The proposal must still be on this object: not on another annotated one.
    owner_iou, owner_row = (best[slot] for best in pairs.best_of_b)
    elsewhere = (owner_row >= 0) & (owner_iou >= config.attach_iou) & (
        ident[np.maximum(owner_row, 0)] != ident[rows])
    area_ratio = (proposed[:, 2] * proposed[:, 3]) / np.maximum(
        boxes[rows, 2] * boxes[rows, 3], 1e-9)
    resized = ((area_ratio > config.drift_max_area_ratio)
               | (area_ratio < 1 / config.drift_max_area_ratio))
    keep = (closeness < config.attach_iou) & ~elsewhere & ~resized
    rows, slot, proposed, closeness = rows[keep], slot[keep], proposed[keep], closeness[keep]
    if len(rows) == 0:
        return empty_rows(), DriftRuns.empty()

    # Stretches: consecutive kept rows of one track, one anchor, consecutive frames.
    new = np.ones(len(rows), dtype=bool)
    new[1:] = ((rows[1:] != rows[:-1] + 1) | (anchor[rows[1:]] != anchor[rows[:-1]])
               | (frame[rows[1:]] != frame[rows[:-1]] + 1))
    stretch = np.cumsum(new) - 1
    count = int(stretch[-1]) + 1
    length = np.bincount(stretch, minlength=count).astype(np.float64)
    far = np.bincount(stretch, (closeness < config.drift_iou) & p_detected[slot],
                      minlength=count)
    hits = np.bincount(stretch, p_detected[slot], minlength=count)
    hit_rate = hits / length
    mean_score = (np.bincount(stretch, np.where(p_detected[slot], p_score[slot], 0.0),
                              minlength=count) / np.maximum(hits, 1))
    lowest = pd.Series(closeness).groupby(stretch).min().to_numpy()
    two = both[rows][new]
    # A one-sided stretch that reaches its track's first or last box is as much an over-long
    # end as a drift: the removal rule judges those boxes.
    track_first = np.r_[True, ident[1:] != ident[:-1]]
    track_last = np.r_[ident[1:] != ident[:-1], True]
    stretch_first = rows[new]
    stretch_last = rows[np.r_[np.flatnonzero(new)[1:] - 1, len(rows) - 1]]
    at_track_end = ~two & (track_first[stretch_first] | track_last[stretch_last])
    # The runs that teach the scorer: every stretch off the proposal (the detector's noise dips
    # as well as drifts); the candidates among them have drift_min_far far boxes.
    in_runs = (hit_rate >= config.drift_min_hit_rate) & ~at_track_end
    accepted = in_runs & (far >= config.drift_min_far)
    runs = DriftRuns(far[in_runs].astype(np.int64), lowest[in_runs], accepted[in_runs])
    score = np.zeros(count)
    score[in_runs] = (mixture or fit_drift_mixture(runs, config)).probability(runs)

    kept = np.flatnonzero(accepted[stretch])
    if len(kept) == 0:
        return empty_rows(), runs
    _, group = np.unique(stretch[kept], return_inverse=True)
    s = stretch[kept]
    shift = (proposed[kept, :2] + proposed[kept, 2:] / 2) - (boxes[rows[kept], :2]
                                                             + boxes[rows[kept], 2:] / 2)
    evidence = evidence_strings({
        "iou_gt_proposal": closeness[kept], "lowest_iou": lowest[s],
        "detected": p_detected[slot[kept]],
        "detection_score": np.where(p_detected[slot[kept]], p_score[slot[kept]], 0.0),
        "run_hit_rate": hit_rate[s], "run_mean_score": mean_score[s],
        "offset_px": np.hypot(shift[:, 0], shift[:, 1]),
        "run_length": length[s].astype(np.int64), "far_boxes": far[s].astype(np.int64),
        "anchored": np.where(two[s], "both", np.where(only_after[rows[kept]], "after",
                                                      "before")),
    })
    category = (props["category"].to_numpy(dtype=np.int64)[slot[kept]] if "category" in props
                else np.full(len(kept), -1, dtype=np.int64))
    result = pd.DataFrame({
        "frame": frame[rows[kept]], "kind": "drift",
        "left": proposed[kept, 0], "top": proposed[kept, 1],
        "width": proposed[kept, 2], "height": proposed[kept, 3],
        "gt_id": ident[rows[kept]], "proposal_id": p_track[slot[kept]],
        "group": group.astype(np.int64), "score": np.clip(score[s], 0.0, 1.0),
        "category": category, "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result, runs
