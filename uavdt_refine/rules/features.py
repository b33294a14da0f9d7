"""The features the rules score, per box and per stretch: how the detector sees the annotated
objects (:class:`DetectorProfile`), a candidate stretch's ``WHOLE_TRACK_FEATURES``
(:func:`whole_track_features`), which GT boxes the detections and proposals support
(:func:`gt_support`), which lie out of view, the detector's miss statistics inside the tracks
and the boxes' annotated visibility.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import (
    EDGE_PIXEL,
    BoxPairs,
    boxes_of,
    image_edges_touched,
    marked_neighbours,
    owned_overlap,
)
from uavdt_refine.rules.config import RulesConfig


def outside_fraction(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Fraction of each tlwh box's area that lies outside a ``width`` x ``height`` image."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    inside_w = np.clip(boxes[:, 0] + boxes[:, 2], 0, width) - np.clip(boxes[:, 0], 0, width)
    inside_h = np.clip(boxes[:, 1] + boxes[:, 3], 0, height) - np.clip(boxes[:, 1], 0, height)
    area = boxes[:, 2] * boxes[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area > 0, 1.0 - inside_w * inside_h / area, 1.0)


def group_medians(group: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """Per group 0 .. ``count`` - 1 the median of its ``values`` (NaN skipped, the mean of
    the two middle ones for an even number), NaN for a group with none: pandas' groupby
    median, by one sort instead of pandas' per-call overhead."""
    group = np.asarray(group, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64)
    present = ~np.isnan(values)
    group, values = group[present], values[present]
    ordered = values[np.lexsort((values, group))]
    size = np.bincount(group, minlength=count)
    start = np.cumsum(size) - size
    out = np.full(count, np.nan)
    has = size > 0
    low, high = (start + (size - 1) // 2)[has], (start + size // 2)[has]
    out[has] = (ordered[low] + ordered[high]) / 2
    return out


# ---------------------------------------------------------------------------------------------
# How the detector sees annotated objects


@dataclass(frozen=True)
class DetectorProfile:
    """How the detector sees the annotated objects of one sequence, by box size.

    Built from the detections that match GT boxes: the median score and the recall (share of
    GT boxes detected) per size bin, and the typical frame-to-frame jitter of a matched
    detection's centre relative to its size. A proposal that scores, fires or jitters unlike
    these is unlike the annotated vehicles.
    """

    sizes: np.ndarray
    scores: np.ndarray
    recalls: np.ndarray
    jitter: float

    def expected_score(self, size: np.ndarray) -> np.ndarray:
        return np.interp(np.log(np.maximum(size, 1.0)), self.sizes, self.scores)

    def expected_recall(self, size: np.ndarray) -> np.ndarray:
        return np.interp(np.log(np.maximum(size, 1.0)), self.sizes, self.recalls)


def _second_difference_jitter(ident: np.ndarray, frame: np.ndarray, centre: np.ndarray,
                              size: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per row k: |c[k-1] - 2 c[k] + c[k+1]| / size[k] where rows k-1, k, k+1 are consecutive
    frames of one track and all valid; NaN elsewhere. (Smooth motion cancels; noise stays.)"""
    out = np.full(len(ident), np.nan)
    if len(ident) < 3:
        return out
    ok = ((ident[2:] == ident[:-2]) & (frame[2:] == frame[:-2] + 2)
          & (frame[1:-1] == frame[:-2] + 1) & valid[2:] & valid[1:-1] & valid[:-2])
    second = centre[:-2] - 2 * centre[1:-1] + centre[2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.hypot(second[:, 0], second[:, 1]) / np.maximum(size[1:-1], 1.0)
    out[1:-1] = np.where(ok, value, np.nan)
    return out


def detector_profile(gt: pd.DataFrame, detections: pd.DataFrame, config: RulesConfig,
                     bins: int = 8,
                     match: tuple[np.ndarray, np.ndarray] | None = None) -> DetectorProfile:
    """The :class:`DetectorProfile` of one sequence (neutral defaults when there is no data).

    ``match``: :func:`owned_overlap` of ``gt`` sorted by (id, frame) and ``detections``, if
    already known."""
    default = DetectorProfile(np.array([0.0, 1.0]), np.array([0.5, 0.5]), np.array([0.8, 0.8]),
                              0.1)
    if len(gt) < 10 or len(detections) == 0:
        return default
    ordered = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    boxes = boxes_of(ordered)
    frame = ordered["frame"].to_numpy(dtype=np.int64)
    iou, row = match if match is not None else owned_overlap(ordered, detections)
    detected = iou >= config.support_iou
    matched = iou >= 0.5
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3], 1.0))
    log_size = np.log(size)
    edges = np.unique(np.quantile(log_size, np.linspace(0, 1, bins + 1)))
    if len(edges) < 2:
        edges = np.array([log_size.min() - 0.5, log_size.min() + 0.5])
    which = np.clip(np.searchsorted(edges, log_size, side="right") - 1, 0, len(edges) - 2)
    centres = (edges[:-1] + edges[1:]) / 2
    det_scores = detections["score"].to_numpy(dtype=np.float64)
    score_of_row = np.where(matched, det_scores[np.maximum(row, 0)], np.nan)
    in_bin = np.bincount(which, minlength=len(centres))
    with np.errstate(divide="ignore", invalid="ignore"):
        recall = np.bincount(which, detected, minlength=len(centres)) / in_bin
    score = group_medians(which, score_of_row, len(centres))
    known = ~np.isnan(score) & ~np.isnan(recall)
    if not known.any():
        return default
    det_boxes = boxes_of(detections)[np.maximum(row, 0)]
    det_centre = det_boxes[:, :2] + det_boxes[:, 2:] / 2
    jitter = _second_difference_jitter(ordered["id"].to_numpy(), frame, det_centre, size, matched)
    typical = float(np.nanmedian(jitter)) if np.isfinite(jitter).any() else default.jitter
    return DetectorProfile(centres[known], score[known], recall[known], max(typical, 1e-3))


# ---------------------------------------------------------------------------------------------
# Candidate stretches


def whole_track_features(run, rows, frame, track, boxes, size, detected, run_length,
                          run_hit_rate, run_mean_score, run_size, gt, gt_boxes, props,
                          detections, profile: DetectorProfile, config: RulesConfig,
                          scene=None, images_used: bool = False,
                          ends_in_motion: bool = False) -> np.ndarray:
    """(runs, len(WHOLE_TRACK_FEATURES)) feature matrix of candidate stretches. ``scene``: the
    scene motion (:class:`uavdt_refine.proposals.SceneMotion`; measured from the images when
    there are any), else it is read off the GT. ``ends_in_motion``: ``ends_in_view`` judged
    at the stretches' velocities (:func:`stretch_ends_in_view`)."""
    count = len(run_length)
    row_frame = frame[rows]
    # Moves with the scene: compare displacements over `lag` frames with the scene's. With the
    # image-measured scene motion, 10 frames (long enough that detector jitter on a fixed false
    # source averages below static_speed); with the GT-fitted one, 5 (its weights' setting).
    gt_frame = gt["frame"].to_numpy(dtype=np.int64)
    last_frame = max(int(frame.max()) if len(frame) else 1,
                     int(gt_frame.max()) if len(gt_frame) else 1)
    if scene is None or len(scene.scale) <= last_frame:
        from uavdt_refine.proposals import scene_motion_from_gt

        scene = scene_motion_from_gt(gt, last_frame)
    centre = boxes[rows, 0] + boxes[rows, 2] / 2 + 1j * (boxes[rows, 1] + boxes[rows, 3] / 2)
    lag = 10 if images_used else 5
    steps, still = _still_steps(run, row_frame, centre, count, scene, lag, config)
    static = np.where(steps > 0, still / np.maximum(steps, 1), 0.0)
    travel = _scene_travel(run, row_frame, centre, count, scene, static)
    # How often the annotated vehicles of this sequence keep still with the scene (parked
    # cars): a still stretch is only unlike them where they rarely do.
    order = np.lexsort((gt_frame, gt["id"].to_numpy()))
    gt_centre = ((gt_boxes[order, 0] + gt_boxes[order, 2] / 2)
                 + 1j * (gt_boxes[order, 1] + gt_boxes[order, 3] / 2))
    gt_steps, gt_still = _still_steps(np.zeros(len(order), dtype=np.int64), gt_frame[order],
                                      gt_centre, 1, scene, lag, config,
                                      gt["id"].to_numpy()[order])
    annotated_static = float(gt_still[0] / gt_steps[0]) if gt_steps[0] > 0 else 0.0

    jitter_ratio = np.ones(count)
    if detections is not None and len(detections) and "detection_index" in props:
        index = props["detection_index"].to_numpy(dtype=np.int64)[rows]
        raw = boxes_of(detections)[np.maximum(index, 0)]
        raw_centre = raw[:, :2] + raw[:, 2:] / 2
        jitter = _second_difference_jitter(run, row_frame, raw_centre, size[rows],
                                           detected[rows] & (index >= 0))
        enough = np.bincount(run[~np.isnan(jitter)], minlength=count) >= 5
        jitter_ratio = np.where(enough, group_medians(run, jitter, count) / profile.jitter, 1.0)

    ends_in_view = stretch_ends_in_view(run, rows, frame, track, boxes, gt, config,
                                        ends_in_motion)
    gt_area = float(np.median(gt_boxes[:, 2] * gt_boxes[:, 3])) if len(gt_boxes) else 0.0
    size_outlier = np.abs(np.log(run_size ** 2 / gt_area)) if gt_area > 0 else np.zeros(count)
    score_residual = np.abs(run_mean_score - profile.expected_score(run_size))
    hit_residual = run_hit_rate - profile.expected_recall(run_size)
    return np.column_stack([
        np.ones(count), np.log10(np.maximum(run_length, 1)), static, score_residual,
        hit_residual, np.log(np.clip(jitter_ratio, 0.05, 20.0)), size_outlier, run_mean_score,
        ends_in_view, static * (1.0 - annotated_static),
        static * np.minimum(travel / config.static_speed, 1.0),
    ])


IMAGE_STRETCH_FEATURES = ("ground_contrast", "log_world_fixed_mse")
"""The learnt scorer's image features of a stretch (:func:`stretch_image_features`)."""


def stretch_image_features(run: np.ndarray, rows: np.ndarray, frame: np.ndarray,
                           boxes: np.ndarray, image_of, scene=None, world_lag: int = 10,
                           scaled_size: int = 64) -> np.ndarray:
    """(stretches, len(IMAGE_STRETCH_FEATURES)) image features of the stretches ``run`` (per
    row of ``rows``: proposal rows sorted by run then frame, stretches 0 .. n-1; ``frame``,
    ``boxes``: the proposal rows' frames and tlwh boxes), read from ``image_of(frame)`` (BGR,
    None where unreadable) alike for any stretch, annotated or not:

    - ``ground_contrast``: 1 - the middle box's likeness to the ground beside it
      (:func:`uavdt_refine.rules.appearance.surroundings_similarity`): a vehicle stands out
      from the road around it;
    - ``log_world_fixed_mse``: log10 of the mean squared difference (/ 255^2, at least 1e-5) of
      the first box's scaled crop and the crop at the same place in the scene (carried by
      ``scene``, :class:`uavdt_refine.proposals.SceneMotion`; none: the same pixels)
      ``world_lag`` frames later (the stretch's last frame if sooner; the next frame, or the
      one before at the end of the sequence, for a one-frame stretch): a source fixed in the
      world looks the same there, a moving vehicle has left it (crops scaled to
    ``scaled_size`` square, SFTrack's scaled-image cue, :mod:`sftrack.appearance`; 0 where
    either crop is empty). Each frame is read once. NaN where a value cannot be measured
    (frame unreadable, crop empty; see :func:`filled_image_features`)."""
    from sftrack.appearance import scaled_images
    from uavdt_refine.rules.appearance import surroundings_similarity

    count = int(run.max()) + 1 if len(run) else 0
    if count == 0:
        return np.zeros((0, len(IMAGE_STRETCH_FEATURES)))
    start = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    end = np.r_[start[1:], len(run)] - 1
    first, middle, last = rows[start], rows[(start + end) // 2], rows[end]
    first_frame = frame[first]
    later = np.minimum(first_frame + world_lag, frame[last])
    later = np.where(later > first_frame, later,
                     np.where(first_frame < frame.max(), first_frame + 1, first_frame - 1))
    centre = boxes[first, 0] + boxes[first, 2] / 2 + 1j * (boxes[first, 1] + boxes[first, 3] / 2)
    carried = scene.carry(centre, first_frame, later) if scene is not None else centre
    fixed_box = np.column_stack([carried.real - boxes[first, 2] / 2,
                                 carried.imag - boxes[first, 3] / 2, boxes[first, 2:]])
    # Crops asked of each frame: the middle boxes (their surroundings), the first boxes and
    # their places later (scaled).
    asks = [(frame[middle], boxes[middle]), (first_frame, boxes[first]), (later, fixed_box)]
    contrast = np.full(count, np.nan)
    scaled = np.zeros((2, count, scaled_size * scaled_size * 3), dtype=np.uint8)
    valid = np.zeros((2, count), dtype=bool)
    read = np.zeros((2, count), dtype=bool)
    every = np.concatenate([when for when, _ in asks])
    which = np.repeat(np.arange(3), count)
    stretch = np.tile(np.arange(count), 3)
    for when, positions in pd.Series(np.arange(len(every))).groupby(every).indices.items():
        image = image_of(int(when))
        if image is None:
            continue
        for ask in range(3):
            chosen = stretch[positions[which[positions] == ask]]
            if len(chosen) == 0:
                continue
            crops = asks[ask][1][chosen]
            if ask == 0:
                contrast[chosen] = 1.0 - surroundings_similarity(image, crops)
            else:
                scaled[ask - 1, chosen], valid[ask - 1, chosen] = scaled_images(
                    image, crops, scaled_size, np.uint8)
                read[ask - 1, chosen] = True
    difference = scaled[0].astype(np.float32) - scaled[1].astype(np.float32)
    mse = (difference * difference).mean(axis=1) / 255.0**2
    # A place that has left the image holds nothing like the box: as different as can be.
    world_fixed = np.where(read[0] & read[1], np.where(valid[0] & valid[1], np.log10(
        np.maximum(mse, 1e-5)), 0.0), np.nan)
    return np.column_stack([contrast, world_fixed])


def filled_image_features(candidate: np.ndarray, positive: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`stretch_image_features` of a sequence's candidate and positive stretches with
    each unmeasured value (frame unreadable, crop empty) set to the positives' median of that
    feature (0 where no positive has it): what cannot be seen counts as looking like the
    annotated objects."""
    positive = np.asarray(positive, dtype=np.float64)
    finite = np.isfinite(positive)
    fill = np.array([np.median(positive[finite[:, j], j]) if finite[:, j].any() else 0.0
                     for j in range(positive.shape[1])]) if positive.ndim == 2 else np.zeros(0)

    def filled(values: np.ndarray) -> np.ndarray:
        values = np.asarray(values, dtype=np.float64)
        return np.where(np.isfinite(values), values, fill[None, :]) if len(values) else values

    return filled(candidate), filled(positive)


def _scene_travel(run: np.ndarray, frame: np.ndarray, centre: np.ndarray, count: int, scene,
                  static: np.ndarray, reference_static: float = 0.8, reference_length: int = 30,
                  window: int = 30) -> np.ndarray:
    """Per run (rows sorted by run and frame), how fast it creeps through the scene (px per
    frame): how fast its boxes' offsets from where a point fixed in the scene at its first box
    would be grow, the median over the pairs of its boxes ``window`` boxes apart (a third of
    its length apart if shorter), less the sequence's common drift (the median rate of the
    other runs of at least ``reference_length`` boxes that keep still with the scene on at
    least ``reference_static`` of their steps, the false sources fixed in the world). A vehicle
    creeping along a slow lane travels over the whole stretch though its short steps keep
    still with the scene; a source fixed in the world does not, but the measured camera motion
    drifts by some hundredths of a pixel per frame, alike for everything in view. The median
    of pairs, not a line through all the boxes: a stretch that the tracker carried from one
    false source to another jumps once, which moves only the pairs across the jump."""
    if count == 0:
        return np.zeros(0)
    starts = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    first = np.repeat(starts, np.diff(np.r_[starts, len(run)]))
    offset = centre - scene.carry(centre[first], frame[first], frame)
    boxes = np.bincount(run, minlength=count)
    apart = np.minimum(window, np.maximum((boxes - 1) // 3, 1))[run]
    early = np.flatnonzero(np.arange(len(run)) + apart < len(run))
    early = early[run[early + apart[early]] == run[early]]
    late = early + apart[early]
    rate = (offset[late] - offset[early]) / (frame[late] - frame[early])
    median_x = group_medians(run[early], rate.real, count)
    median_y = group_medians(run[early], rate.imag, count)
    paired = ~np.isnan(median_x)
    slope = np.where(paired, median_x, 0.0) + 1j * np.where(paired, median_y, 0.0)
    reference = (static >= reference_static) & (boxes >= reference_length)

    def median(values: np.ndarray) -> complex:
        # No drift at all (the measured motion is right) counts as one more fixed source: one
        # creeping vehicle alone does not set the drift for the rest.
        values = np.r_[values, 0.0]
        return complex(np.median(values.real), np.median(values.imag))

    drift = np.full(count, median(slope[reference]), dtype=np.complex128)
    for index in np.flatnonzero(reference):  # each against the others (a handful a sequence)
        drift[index] = median(slope[reference & (np.arange(count) != index)])
    return np.where(paired, np.abs(slope - drift), 0.0)


def _still_steps(group: np.ndarray, frame: np.ndarray, centre: np.ndarray, count: int, scene,
                 lag: int, config: RulesConfig, track: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per group, the number of ``lag``-frame steps of one track (rows sorted by track and
    frame; ``track`` defaults to ``group``) and how many of them moved with the scene (a point
    fixed in the scene would have moved to within ``static_speed`` px/frame of the box)."""
    track = group if track is None else track
    if len(frame) <= lag:
        return np.zeros(count), np.zeros(count)
    same = (track[lag:] == track[:-lag]) & (frame[lag:] == frame[:-lag] + lag)
    carried = scene.carry(centre[:-lag], frame[:-lag], frame[lag:])
    residual = np.abs(centre[lag:] - carried) / lag
    steps = np.bincount(group[lag:][same], minlength=count).astype(np.float64)
    still = np.bincount(group[lag:][same], residual[same] < config.static_speed,
                        minlength=count).astype(np.float64)
    return steps, still


def _clear_of_edges(boxes: np.ndarray, config: RulesConfig) -> np.ndarray:
    """Per tlwh box: it lies more than ``end_in_view_margin`` box sizes (its larger side) inside
    every image edge."""
    edge = config.end_in_view_margin * np.maximum(boxes[:, 2], boxes[:, 3])
    return ((boxes[:, 0] > edge) & (boxes[:, 1] > edge)
            & (boxes[:, 0] + boxes[:, 2] < config.image_width - edge)
            & (boxes[:, 1] + boxes[:, 3] < config.image_height - edge))


ENDS_IN_MOTION_STEP_ROWS = 5
"""Rows of a proposal over which its velocity at an end is measured (fewer if shorter)."""


def stretch_ends_in_view(run: np.ndarray, rows: np.ndarray, frame: np.ndarray,
                         track: np.ndarray, boxes: np.ndarray, gt: pd.DataFrame,
                         config: RulesConfig, in_motion: bool = False) -> np.ndarray:
    """Per run of candidate rows (``rows`` index proposal rows sorted by track and frame), the
    share of its two ends that lie in mid-view (see ``RulesConfig.end_in_view_margin``).
    ``in_motion`` (for the ends of proposal stretches; off: ends judged where they are, as for
    the GT tracks' own ends): an end then counts as in mid-view only if its box, carried
    ``end_in_view_frames`` frames beyond it at the proposal's velocity there (measured over
    ``ENDS_IN_MOTION_STEP_ROWS`` rows), is still clear of the edges, as an end that near the
    sequence's first or last frame explains itself. A tracker starts a track only after some
    detections and a fast vehicle crosses the edge margin in a frame or two, so a proposal on
    a vehicle that came in at the edge can begin (and one leaving end) a little inside it."""
    count = int(run.max()) + 1 if len(run) else 0
    if count == 0:
        return np.zeros(0)
    starts = np.r_[True, run[1:] != run[:-1]]
    first, last = rows[starts], rows[np.r_[starts[1:], True]]
    frames = np.concatenate([frame, gt["frame"].to_numpy(dtype=np.int64)])
    sequence_first, sequence_last = int(frames.min()), int(frames.max())
    clear = _clear_of_edges(boxes, config)
    previous_same = np.r_[False, track[1:] == track[:-1]]
    next_same = np.r_[track[1:] == track[:-1], False]
    start_in_view = (clear[first] & ~previous_same[first]
                     & (frame[first] > sequence_first + config.end_in_view_frames))
    end_in_view = (clear[last] & ~next_same[last]
                   & (frame[last] < sequence_last - config.end_in_view_frames))
    if in_motion:
        start_in_view &= _clear_of_edges(_carried_along(
            first, 1, config.end_in_view_frames, frame, track, boxes), config)
        end_in_view &= _clear_of_edges(_carried_along(
            last, -1, config.end_in_view_frames, frame, track, boxes), config)
    return (start_in_view.astype(np.float64) + end_in_view) / 2


def _carried_along(row: np.ndarray, inward: int, frames: float, frame: np.ndarray,
                   track: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """The tlwh boxes of proposal rows ``row`` (each a first, ``inward`` = 1, or last, -1, row
    of its track; rows sorted by track and frame) moved ``frames`` frames outward, beyond that
    end, at the track's velocity over up to ``ENDS_IN_MOTION_STEP_ROWS`` rows from it."""
    other = np.clip(row + inward * ENDS_IN_MOTION_STEP_ROWS, 0, len(track) - 1)
    # Step back towards the end row until the other row is of the same track.
    for _ in range(ENDS_IN_MOTION_STEP_ROWS):
        off = track[other] != track[row]
        if not off.any():
            break
        other = np.where(off, other - inward, other)
    centre = boxes[:, :2] + boxes[:, 2:] / 2
    span = np.maximum(np.abs(frame[other] - frame[row]), 1)
    velocity = (centre[row] - centre[other]) / span[:, None]
    moved = boxes[row].copy()
    moved[:, :2] += velocity * frames
    return moved


# ---------------------------------------------------------------------------------------------
# Support, out-of-view boxes, misses and visibility of GT boxes


def gt_support(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
               config: RulesConfig, match: tuple[np.ndarray, np.ndarray] | None = None,
               out_of_view: np.ndarray | None = None, proposal_pairs: BoxPairs | None = None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per GT row (in ``gt``'s order): (supported, detected, best detection IoU, its score).

    A GT box is detected when a detection it owns (:func:`owned_overlap`) overlaps it by at
    least ``support_iou``; supported when it is detected or an owned proposal box (including
    boxes the tracker filled between detections) overlaps it that much. Boxes that show less
    than half of their object (:func:`mostly_out_of_view`; ``gt`` sorted by id, frame) are
    neither. ``match``: ``owned_overlap(gt, detections)`` if known. ``out_of_view``: the
    per-row mask of boxes that are neither, if known (else :func:`mostly_out_of_view`).
    ``proposal_pairs``: ``BoxPairs.of(gt, proposals)``, if known.
    """
    det_iou, det_row = match if match is not None else owned_overlap(gt, detections)
    det_score = np.where(det_row >= 0,
                         detections["score"].to_numpy(dtype=np.float64)[np.maximum(det_row, 0)]
                         if len(detections) else 0.0, 0.0)
    prop_iou, _ = owned_overlap(gt, proposals, pairs=proposal_pairs)
    inside = ~(mostly_out_of_view(gt, config) if out_of_view is None else out_of_view)
    detected = (det_iou >= config.support_iou) & inside
    supported = detected | ((prop_iou >= config.support_iou) & inside)
    return supported, detected, det_iou, det_score


def _edge_extents(boxes: np.ndarray, config: RulesConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per box and image edge (left, top, right, bottom): whether it touches that edge (within
    ``EDGE_PIXEL``), and its extent across it (width or height)."""
    touches = image_edges_touched(boxes, EDGE_PIXEL, config.image_width, config.image_height)
    return touches, boxes[:, [2, 3, 2, 3]]


def _nearest_marked(ident: np.ndarray, frame: np.ndarray, marked: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a table sorted by (id, frame): the nearest ``marked`` row of the same id (-1
    if none) and its signed frame offset (inf if none)."""
    before, after = marked_neighbours(marked, ident)
    gap_before = np.where(before >= 0, frame - frame[np.maximum(before, 0)], np.inf)
    gap_after = np.where(after >= 0, frame[np.maximum(after, 0)] - frame, np.inf)
    nearest = np.where(gap_before <= gap_after, before, after)
    offset = np.where(gap_before <= gap_after, -gap_before, gap_after)
    return nearest, offset


def below_annotated_out_of_view(gt_sorted: pd.DataFrame, attributes: pd.DataFrame | None,
                                config: RulesConfig) -> np.ndarray:
    """Per GT row (sorted by id, frame): the box is annotated as in view, yet it lies beyond
    boxes of its track that the same annotation marks as out of view, shows no more of the
    object than they do, and stays that size.

    Precisely: the nearest box of the track (whole file) marked out of view (``out_of_view``
    >= 2) touches an image edge the box touches, is no more than ``out_of_view_tolerance``
    pixels smaller across it, and lies between the box and the track's nearest box clear of
    the edges; and the box has the same extent across the edge as the box of an adjacent frame.
    A real vehicle leaving the view goes in view, cut, marked out of view, gone (one coming in
    the other way round), and shrinks across the edge as it goes; an annotator who dragged the
    box along the border after the object left (or before it came in) leaves boxes of one size
    past the marked ones. They may creep along the edge, so they need not be held still. In the
    real UAVDT GT (50 sequences, 763,817 boxes) 25 boxes of 8 tracks fit.
    """
    result = np.zeros(len(gt_sorted), dtype=bool)
    if (attributes is None or len(attributes) == 0 or "out_of_view" not in attributes
            or config.out_of_view_tolerance < 0 or len(gt_sorted) == 0):
        return result
    level = attributes["out_of_view"].to_numpy(dtype=np.int64)
    if not (level >= 2).any():
        return result
    from sftrack.matching import order_by

    # Each GT box's own level (1, in view, where the whole file lacks the box).
    gt_id = gt_sorted["id"].to_numpy(dtype=np.int64)
    gt_frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    attr_id = attributes["id"].to_numpy(dtype=np.int64)
    attr_frame = attributes["frame"].to_numpy(dtype=np.int64)
    span = int(max(gt_frame.max(), attr_frame.max())) + 1
    keys, first = np.unique(attr_id * span + attr_frame, return_index=True)
    gt_keys = gt_id * span + gt_frame
    slot = np.minimum(np.searchsorted(keys, gt_keys), len(keys) - 1)
    own = np.where(keys[slot] == gt_keys, level[first[slot]], 1)
    # The GT boxes and the whole file's boxes of each track, in frame order (GT first on ties).
    order = order_by(np.r_[gt_id, attr_id], np.r_[gt_frame, attr_frame])
    ident = np.r_[gt_id, attr_id][order]
    frame = np.r_[gt_frame, attr_frame][order]
    gt_boxes = boxes_of(gt_sorted)
    table_boxes = np.concatenate([gt_boxes, boxes_of(attributes)])[order]
    table_level = np.r_[own, level][order]
    row = np.r_[np.arange(len(gt_sorted)), np.full(len(attributes), -1)][order]
    touches, extent = _edge_extents(table_boxes, config)
    reference, offset = _nearest_marked(ident, frame, table_level >= 2)
    _, clear_offset = _nearest_marked(ident, frame, ~touches.any(axis=1))
    ref = np.maximum(reference, 0)
    small = touches & touches[ref] & (extent <= extent[ref] + config.out_of_view_tolerance)
    between = ((np.sign(offset) == np.sign(clear_offset))
               & (np.abs(offset) < np.abs(clear_offset)))
    hit = (reference >= 0) & (row >= 0) & small.any(axis=1) & between
    # Held across the edge: the same extent across it as in an adjacent frame of the track.
    touches_gt, extent_gt = _edge_extents(gt_boxes, config)
    across = np.where(touches_gt, extent_gt, np.inf).min(axis=1)
    same = ((gt_id[1:] == gt_id[:-1]) & (gt_frame[1:] == gt_frame[:-1] + 1)
            & np.isfinite(across[1:]) & (across[1:] == across[:-1]))
    held = np.r_[False, same] | np.r_[same, False]
    hit &= held[np.maximum(row, 0)]
    result[row[hit]] = True
    return result & (own <= 1)


def mostly_out_of_view(gt_sorted: pd.DataFrame, config: RulesConfig) -> np.ndarray:
    """Per GT row (sorted by id, frame): the box shows about half of its object or less, by
    convention an out-of-view box that the evaluation file should not hold.

    Either more than ``outside_fraction`` of the box lies outside the image, or the box is
    parked at the image edge: it touches the edge, its extent across that edge is below
    ``clipped_extent_ratio`` of the same extent of the nearest box of its track clear of the
    edges, and it is held still (the same box as in an adjacent frame: a real box cut by the
    edge changes from frame to frame as its object moves across the edge). That is the box
    of an annotator who dragged it to the border and kept it there after the object left; a
    detector that still sees the visible part of the leaving vehicle cannot tell it from a real
    box. In the real UAVDT GT (50 sequences), 359 track-end boxes are cut below 0.55 of their
    object's extent, and 6 of them are held.
    """
    boxes = boxes_of(gt_sorted)
    width, height = config.image_width, config.image_height
    outside = outside_fraction(boxes, width, height) > config.outside_fraction
    if config.clipped_extent_ratio <= 0 or len(gt_sorted) == 0:
        return outside
    touched = image_edges_touched(boxes, EDGE_PIXEL, width, height)
    cut_x, cut_y = touched[:, [0, 2]].any(axis=1), touched[:, [1, 3]].any(axis=1)
    clear = ~(cut_x | cut_y)
    ident = gt_sorted["id"].to_numpy()
    frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    # The nearest clear box of the same track.
    reference, _ = _nearest_marked(ident, frame, clear)
    known = reference >= 0
    full = boxes[np.maximum(reference, 0), 2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.minimum(np.where(cut_x, boxes[:, 2] / full[:, 0], np.inf),
                           np.where(cut_y, boxes[:, 3] / full[:, 1], np.inf))
    same = (ident[1:] == ident[:-1]) & (frame[1:] == frame[:-1] + 1) & np.all(
        boxes[1:] == boxes[:-1], axis=1)
    held = np.r_[False, same] | np.r_[same, False]
    return outside | (known & held & (ratio < config.clipped_extent_ratio))


def miss_statistics(gt_sorted: pd.DataFrame, detected: np.ndarray,
                    config: RulesConfig) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The detector's miss behaviour inside each GT track: per row (rate, persistence) of its
    track, and the sequence's pooled (rate, persistence).

    ``detected`` is per-row detector support (detections only: proposals are filled between
    detections, so they would hide exactly the misses measured here). Only rows between a
    track's first and last detected box count, so the numbers describe the detector on real
    objects, not the end runs under test. ``rate`` = P(miss); ``persistence`` = P(miss at k+1 |
    miss at k), i.e. how bursty the misses are. The sequence's figures are blended with the
    configured priors, each track's with the sequence's (``prior_weight`` frames' worth).
    """
    ident = gt_sorted["id"].to_numpy()
    position = np.arange(len(ident))
    big = np.iinfo(np.int64).max
    first = pd.Series(np.where(detected, position, big)).groupby(ident).transform("min").to_numpy()
    last = pd.Series(np.where(detected, position, -1)).groupby(ident).transform("max").to_numpy()
    interior = (position > first) & (position < last)
    miss = ~detected & interior
    pair = np.zeros(len(ident), dtype=bool)  # row k and k+1 both interior, same track
    pair[:-1] = interior[1:] & interior[:-1] & (ident[1:] == ident[:-1])
    from_miss = miss & pair
    stays = np.zeros(len(ident), dtype=bool)
    stays[:-1] = from_miss[:-1] & miss[1:]
    weight = config.prior_weight
    sums = pd.DataFrame({"id": ident, "interior": interior, "miss": miss, "from_miss": from_miss,
                         "stays": stays}).groupby("id").sum()
    rate = ((sums["miss"].sum() + weight * config.prior_miss_rate)
            / (sums["interior"].sum() + weight))
    persistence = (sums["stays"].sum() + weight * config.prior_miss_persistence) / (
        sums["from_miss"].sum() + weight)
    track_rate = (sums["miss"] + weight * rate) / (sums["interior"] + weight)
    track_persistence = (sums["stays"] + weight * persistence) / (sums["from_miss"] + weight)
    row_rate = track_rate.reindex(ident).to_numpy()
    row_persistence = np.minimum(track_persistence.reindex(ident).to_numpy(), 0.995)
    return row_rate, row_persistence, float(rate), float(min(persistence, 0.995))


def interior_miss_runs(gt_sorted: pd.DataFrame, detected: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The detector's miss runs inside the GT tracks of one sequence (rows sorted by track,
    frame): runs of consecutive missed boxes with a detected box of the same track on both
    sides, so real objects by construction. Returns each run's length and the row of its
    first box (``detected``: per-row detector support, as :func:`miss_statistics` takes it)."""
    ident = gt_sorted["id"].to_numpy()
    count = len(ident)
    if count == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    same = np.r_[False, ident[1:] == ident[:-1]]
    # A run begins at a miss right after a detected box of its track and ends at a miss right
    # before one.
    begins = ~detected & same & np.r_[False, detected[:-1]]
    ends = ~detected & np.r_[same[1:], False] & np.r_[detected[1:], False]
    miss = ~detected
    # Label the misses' consecutive stretches within a track; keep those bounded both sides.
    stretch_start = miss & ~(np.r_[False, miss[:-1]] & same)
    label = np.cumsum(stretch_start) - 1
    starts = np.flatnonzero(stretch_start)
    bounded = np.zeros(len(starts), dtype=bool)
    bounded[label[begins]] = True
    closed = np.zeros(len(starts), dtype=bool)
    closed[label[ends]] = True
    keep = bounded & closed
    length = np.bincount(label[miss], minlength=len(starts))
    return length[keep].astype(np.int64), starts[keep].astype(np.int64)


def visibility_class(gt_sorted: pd.DataFrame, attributes: pd.DataFrame | None) -> np.ndarray:
    """Per GT row: 0 for a box annotated as fully in view and not occluded (or without
    attributes), else ``10 * occlusion + out_of_view`` from the whole file's attributes."""
    if attributes is None or len(attributes) == 0 or "occlusion" not in attributes:
        return np.zeros(len(gt_sorted), dtype=np.int64)
    code = attributes["occlusion"].to_numpy(dtype=np.int64) * 10 + attributes[
        "out_of_view"].to_numpy(dtype=np.int64)
    # The first attribute row of each (frame, id), looked up by binary search.
    keys, first = np.unique(frame_id_keys(attributes), return_index=True)
    wanted = frame_id_keys(gt_sorted)
    at = np.minimum(np.searchsorted(keys, wanted), len(keys) - 1)
    code = np.where(keys[at] == wanted, code[first[at]], 11)
    return np.where(code == 11, 0, code)


def frame_id_keys(table: pd.DataFrame) -> np.ndarray:
    """One int64 per row of a table with frame and id columns for its (frame, id) pair
    (frames and ids are 32-bit)."""
    return (table["frame"].to_numpy(np.int64) << 32) + table["id"].to_numpy(np.int64)


LARGE_OCCLUSION = 2
"""The whole file's occlusion level 'large' (UAVDT: 1 no, 2 large, 3 medium, 4 small)."""


def hidden_border(gt: pd.DataFrame, attributes: pd.DataFrame | None, before_row: np.ndarray,
                  after_row: np.ndarray) -> np.ndarray:
    """Per hole of a GT track (``before_row`` / ``after_row``: the positions in ``gt`` of its
    boxes either side): whether the whole file's ``attributes`` mark either of those boxes
    largely occluded (:func:`visibility_class`). False throughout without attributes."""
    rows = np.r_[np.asarray(before_row, dtype=np.int64), np.asarray(after_row, dtype=np.int64)]
    level = visibility_class(gt.iloc[rows], attributes) // 10
    large = (level == LARGE_OCCLUSION).reshape(2, -1)
    return large[0] | large[1]
