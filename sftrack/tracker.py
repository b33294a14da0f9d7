"""SFTrack (IROS 2024): ByteTrack-style tracking of small, fast objects seen from a moving UAV.

One tracker whose switches reproduce the paper's ablation rows (``preset_config``):

=======================  ==================================================================
preset                   what it adds
=======================  ==================================================================
``bytetrack``            two-stage association by IoU (high, then low detections)
``bytetrack-appearance`` appearance embedding x IoU in the first association
``botsort``              + camera-motion compensation with the full 2x2 affine (BoT-SORT)
``uav-mc``               + UAV motion compensation: uniform zoom, aspect ratio kept
``uav-mc-lowinit``       + new tracks from low-confidence detections that look like the
                         frame's confident ones (appearance similarity >= rho)
``sftrack``              + colour-histogram and scaled-image cues in the second association
=======================  ==================================================================

Per frame (see DESIGN.md): split detections at ``high_threshold`` (tau); predict every track with
the Kalman filter and move it by the camera motion; first association (tracked + lost tracks vs
high detections, cost = 1 - IoU x appearance, max ``first_match_max_cost``); second association
(still-unmatched tracked tracks vs low detections, cost = 1 - IoU x histogram x scaled-image
similarity, max ``second_match_max_cost``); unconfirmed tracks vs the remaining high detections
and, with low-detection initiation, the remaining low ones (IoU); new tracks (high detections
scoring >= tau + margin; low ones whose mean embedding similarity to the frame's high detections
of their class is >= rho); removal of tracks lost for longer than the buffer and of duplicates.
Association is within class.

**Motion-only mode.** Without an image for a frame, appearance terms are 1 and camera motion is
off. SFTrack's low-detection initiation then has no appearance to check, so it uses persistence
instead: a chain of low detections becomes a track once it has been matched on
``motion_only_init_frames`` consecutive frames, each time within the Kalman prediction (consistent
motion); and low detections may re-attach lost tracks (``motion_only_reattach_lost``). Small UAV
objects rarely score above 0.5, so this is what lets tracking from ground-truth-derived or weak
detections work at all.

All per-track state lives in a handful of arrays (one row per track). A frame's few dozen boxes
made numpy's cost per call the tracker's bill, so the steps over those arrays (prediction,
overlap, each association, the match bookkeeping, births, duplicates, the report) are compiled
kernels (``sftrack.compiled``): the same arithmetic, the same tracks, about three times faster.
``update`` strings them together and keeps what needs Python: the appearance cues on images.
The configuration lives in ``sftrack.tracker_config`` (re-exported here), the track table and
its kernels in ``sftrack.track_table``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sftrack import kalman
from sftrack.appearance import (
    ColourGradientEmbedder,
    Embedder,
    bhattacharyya_similarity,
    colour_histograms,
    cosine_similarity,
    keep_top_k,
    mse_similarity,
    normalise_rows,
    scaled_images,
)
from sftrack.association import assign, class_compatible, classes_compatible, iou_xyxy, mask_indices
from sftrack.boxes import tlwh_corners
from sftrack.camera_motion import CameraMotionEstimator, MotionEstimate, compensate
from sftrack.compiled import kernel
from sftrack.track_table import (
    TrackTable,
    birth_candidates,
    born_tracks,
    duplicates,
    frame_report,
    life_cycle,
    measurements,
    record_matches,
    state_corners,
)
from sftrack.tracker_config import PRESETS, TrackerConfig, config_with_overrides, preset_config

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameTracks:
    """The tracks reported for one frame (one row each).

    ``detection_index`` is the row of this frame's input that the track took (-1: not matched).
    """

    track_id: np.ndarray
    boxes_tlwh: np.ndarray
    score: np.ndarray
    category: np.ndarray
    detection_index: np.ndarray

    def __len__(self) -> int:
        return len(self.track_id)


class SFTrack:
    """Online multi-object tracker; call ``update`` once per frame, in order.

    ``embedder`` computes appearance embeddings when images are given and the configuration uses
    them (default: the hand-crafted ``ColourGradientEmbedder``; pass an ``OnnxEmbedder`` for a
    Re-ID network). ``frame_rate`` scales the lost-track buffer.
    """

    def __init__(self, config: TrackerConfig | None = None, frame_rate: float = 30,
                 embedder: Embedder | None = None):
        self.config = config if config is not None else preset_config("sftrack")
        if frame_rate <= 0:
            raise ValueError(f"frame_rate must be positive, got {frame_rate!r}")
        self.frame_rate = frame_rate
        self.max_time_lost = int(frame_rate / 30.0 * self.config.track_buffer)
        self.embedder = embedder if embedder is not None else ColourGradientEmbedder()
        self.frame_id = 0
        self._updates = 0
        self._tracks = TrackTable()
        self._next_key = 1
        self._next_public = 1
        self._motion = CameraMotionEstimator(self.config.camera)
        self._previous_image: np.ndarray | None = None
        self._said_motion_only = False
        self.public_ids_by_key: dict[int, int] = {}
        self.last_tentative = _empty_frame_tracks()
        #: The camera-motion estimate of the last frame (None when compensation is off).
        self.last_camera_motion = None

    # ------------------------------------------------------------------ public

    def update(self, boxes_tlwh: np.ndarray, scores: np.ndarray, classes: np.ndarray | None = None,
               image: np.ndarray | None = None) -> FrameTracks:
        """Advance one frame with its detections; return the confirmed tracks of this frame.

        ``boxes_tlwh`` (N, 4), ``scores`` (N,), ``classes`` (N,) ints (None: all unknown, -1),
        ``image`` the frame as BGR uint8 (None: motion-only for this frame). After the call,
        ``last_tentative`` holds the unconfirmed tracks that took a detection this frame (their
        ``track_id`` is an internal key; ``public_ids_by_key`` maps keys of tracks confirmed later
        to their id, which lets offline callers report a track from its first frame).
        """
        config = self.config
        self.frame_id += 1
        self._updates += 1
        frame = self.frame_id
        boxes = np.asarray(boxes_tlwh, dtype=np.float64).reshape(-1, 4)
        scores = np.asarray(scores, dtype=np.float64).reshape(-1)
        if len(scores) != len(boxes):
            raise ValueError(f"{len(boxes)} boxes but {len(scores)} scores")
        if classes is None:
            classes = np.full(len(boxes), -1, dtype=np.int64)
        classes = np.asarray(classes).astype(np.int64, copy=False).reshape(-1)
        if len(classes) != len(boxes):
            raise ValueError(f"{len(boxes)} boxes but {len(classes)} classes")
        has_image = image is not None
        if not has_image and not self._said_motion_only:
            LOG.info("no image: motion-only tracking (appearance terms = 1, camera motion off, "
                     "low-detection initiation by persistence over %d frames)",
                     config.motion_only_init_frames)
            self._said_motion_only = True

        tracks = self._tracks
        n_tracks = len(tracks)
        high = mask_indices(scores > config.high_threshold)
        low = mask_indices((scores > config.low_threshold) & (scores <= config.high_threshold))

        # Predict, then move by the camera.
        if n_tracks:
            kalman.predict_in_place(tracks.mean, tracks.covariance, config.kalman,
                                    freeze_height=~tracks.tracked)
        self.last_camera_motion = None
        if has_image and config.camera_motion != "none":
            estimate = self._motion.update(image)
            self.last_camera_motion = estimate
            if estimate.measured and n_tracks:
                tracks.mean, tracks.covariance = compensate(
                    tracks.mean, tracks.covariance, estimate.matrix, config.camera_motion)
        elif not has_image:
            self._motion.reset()
        overlap = _FrameOverlap(tracks.mean, tracks.category, boxes, classes, config.class_aware)
        self._overlap = overlap

        # Embeddings are computed lazily, and only when a switch uses them.
        uses_embedding = config.appearance_in_first_association or config.low_confidence_init
        embeddings = _Embeddings(self, image, boxes) if has_image and uses_embedding else None
        track_free = np.ones(n_tracks, dtype=bool)
        det_free = np.ones(len(boxes), dtype=bool)
        matches = np.empty((2, min(n_tracks, len(boxes))), dtype=np.int64)
        matched = 0
        mask_classes = config.class_aware and not overlap.classes_separated

        def take(track_rows: np.ndarray, det_rows: np.ndarray, max_cost: float,
                 factor: np.ndarray = _NO_FACTOR) -> None:
            """Match tracks and detections by similarity IoU x ``factor``; note the pairs."""
            nonlocal matched
            matched = _match(overlap.full, track_rows, det_rows, factor, tracks.category, classes,
                             mask_classes, max_cost, track_free, det_free, matches, matched)

        # 1. First association: confirmed tracks (tracked and lost) with high detections.
        pool = mask_indices(tracks.activated)
        if len(pool) and len(high):
            factor = _NO_FACTOR
            if embeddings is not None and config.appearance_in_first_association:
                factor = embeddings.track_factor(pool, high)
            take(pool, high, config.first_match_max_cost, factor)

        # 2. Second association: still-unmatched tracked tracks with low detections.
        if len(low):
            alive = tracks.activated & track_free
            reattach = config.motion_only_reattach_lost and (
                not has_image or config.low_reattach_lost_with_images)
            if not reattach:
                alive &= tracks.tracked
            candidates = mask_indices(alive)
            if len(candidates):
                factor = self._second_factor(candidates, low, boxes, image)
                if has_image and reattach and factor is not _NO_FACTOR:
                    # Lost tracks' crops are stale: IoU with the prediction alone for them.
                    factor[~tracks.tracked[candidates]] = 1.0
                take(candidates, low, config.second_match_max_cost, factor)

        # 3. Unconfirmed tracks with what is left: high detections, then (SFTrack) low ones.
        unconfirmed = mask_indices(~tracks.activated & track_free)
        if len(unconfirmed):
            high_left = high[det_free[high]]
            if len(high_left):
                factor = _NO_FACTOR
                if embeddings is not None and config.appearance_in_first_association:
                    factor = embeddings.track_factor(unconfirmed, high_left)
                take(unconfirmed, high_left, config.unconfirmed_match_max_cost, factor)
            if config.low_confidence_init:
                # IoU alone: a low-born track's appearance was checked when it was born, and the
                # histogram cues of tiny crops are too noisy to confirm it a second time.
                waiting = unconfirmed[track_free[unconfirmed]]
                low_left = low[det_free[low]]
                if len(waiting) and len(low_left):
                    take(waiting, low_left, config.second_match_max_cost)

        # Correct every matched track in one batched Kalman update.
        matched_rows, matched_dets = matches[0, :matched], matches[1, :matched]
        detection_index = np.full(n_tracks, -1, dtype=np.int64)
        if len(matched_rows):
            detection_index[matched_rows] = matched_dets
            kalman.update_in_place(tracks.mean, tracks.covariance, matched_rows,
                                   measurements(boxes[matched_dets]), config.kalman)
            confirmed = record_matches(tracks.floats, tracks.ints, tracks.flags, matched_rows,
                                       matched_dets, scores, frame)
            if embeddings is not None:
                embeddings.update_tracks(tracks, matched_rows, matched_dets)
            self._confirm(confirmed)

        # Life cycle: unmatched tracked tracks become lost; unmatched unconfirmed ones die;
        # lost ones beyond the buffer die.
        keep = life_cycle(tracks.ints, tracks.flags, track_free, frame, self.max_time_lost)

        new = self._new_tracks(high, low, det_free, boxes, scores, classes, embeddings,
                               matched_rows, frame)
        keep &= ~duplicates(tracks.mean, keep, tracks.tracked, tracks.start, tracks.end,
                            config.duplicate_iou)
        self._previous_image = image

        # Compact the table (dropping and appending rows in one pass), then report.
        if new is not None:
            tracks.rebuild(None if keep.all() else keep, new[0])
            detection_index = np.concatenate([detection_index[keep], new[1]])
        elif not keep.all():
            tracks.rebuild(keep, None)
            detection_index = detection_index[keep]
        reported, tentative = frame_report(tracks.floats, tracks.ints, tracks.flags,
                                           detection_index)
        self.last_tentative = FrameTracks(*tentative)
        return FrameTracks(*reported)

    # ------------------------------------------------------------------ steps

    def _second_factor(self, track_rows: np.ndarray, det_rows: np.ndarray,
                       boxes: np.ndarray, image: np.ndarray | None) -> np.ndarray:
        """What multiplies the IoU in the second association: colour-histogram x scaled-image
        similarity (SFTrack), or ``_NO_FACTOR`` (IoU alone)."""
        previous = self._previous_image
        if not (self.config.traditional_second_association and image is not None
                and previous is not None and len(track_rows) and len(det_rows)):
            return _NO_FACTOR
        # Only rows that overlap something can match; their cues are computed against every
        # low detection so that the top-k rule sees the same candidates as the reference.
        rows = mask_indices(self._overlap(track_rows, det_rows).max(axis=1) > 0)
        if len(rows) == 0:
            return _NO_FACTOR
        config = self.config
        track_boxes = self._tracks.last_box[track_rows[rows]]
        histogram = bhattacharyya_similarity(
            colour_histograms(previous, track_boxes, config.histogram_bins),
            colour_histograms(image, boxes[det_rows], config.histogram_bins))
        track_scaled, track_valid = scaled_images(previous, track_boxes, config.scaled_image_size)
        det_scaled, det_valid = scaled_images(image, boxes[det_rows], config.scaled_image_size)
        scaled = mse_similarity(track_scaled, track_valid, det_scaled, det_valid)
        k = config.appearance_top_k
        factor = np.ones((len(track_rows), len(det_rows)))
        factor[rows] = keep_top_k(histogram, k) * keep_top_k(scaled, k)
        return factor

    def _confirm(self, rows: np.ndarray) -> None:
        if len(rows) == 0:
            return
        tracks = self._tracks
        ids = np.arange(self._next_public, self._next_public + len(rows))
        self._next_public += len(rows)
        tracks.activated[rows] = True
        tracks.public_id[rows] = ids
        self.public_ids_by_key.update(zip(tracks.key[rows].tolist(), ids.tolist(), strict=True))

    def _new_tracks(self, high: np.ndarray, low: np.ndarray, det_free: np.ndarray,
                    boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray,
                    embeddings: _Embeddings | None, matched_rows: np.ndarray,
                    frame: int) -> tuple[TrackTable, np.ndarray] | None:
        """The tracks born this frame and the detections they were born from (None: none)."""
        config = self.config
        born_high, born_low = birth_candidates(
            high, low, det_free, scores, boxes, self._tracks.floats, matched_rows,
            config.new_track_threshold, config.low_confidence_init, config.low_init_max_iou)
        # Appearance-vouched low tracks confirm like high ones; the rest (motion only, or the
        # persistence option with images) must prove themselves over consecutive frames.
        required_low = np.full(len(born_low), config.motion_only_init_frames, dtype=np.int64)
        if len(born_low) and embeddings is not None:
            looks = embeddings.looks_like_high(born_low, high, classes)
            if not config.low_init_persistence_with_images:
                born_low, looks = born_low[looks], looks[looks]
            required_low = np.where(looks, 2, config.motion_only_init_frames)
        born = np.concatenate([born_high, born_low])
        if len(born) == 0:
            return None
        # ByteTrack confirms tracks born on the very first frame at once (nothing to wait for).
        activated = len(born_high) if self._updates == 1 else 0
        floats, ints, flags, covariance = born_tracks(
            boxes, scores, classes, born, len(born_high), required_low, activated, frame,
            self._next_key, self._next_public, config.kalman.position_weight,
            config.kalman.velocity_weight)
        has_embedding = None
        if embeddings is not None:
            embedding, has_embedding = embeddings.for_detections(born)
        else:
            embedding = np.zeros((len(born), self._tracks.embedding.shape[1]))
        new = TrackTable.of_stores(floats, ints, flags, covariance, embedding)
        if has_embedding is not None:
            new.has_embedding = has_embedding
        self._next_key += len(born)
        self._next_public += activated
        if activated:
            self.public_ids_by_key.update(zip(new.key[:activated].tolist(),
                                              new.public_id[:activated].tolist(), strict=True))
        return new, born


#: Under class-aware association with every class known, boxes of different classes are moved
#: this far apart per class id, so they can never overlap and need no separate mask.
CLASS_SEPARATION = 1e5


@kernel
def _frame_iou(mean, track_classes, det_tlwh, det_classes, class_aware):
    """IoU of the predicted track boxes with the frame's detections, and whether the classes
    were separated (``CLASS_SEPARATION``)."""
    tracks, detections = state_corners(mean), tlwh_corners(det_tlwh)
    separated = class_aware
    for category in track_classes:
        separated &= category >= 0
    for category in det_classes:
        separated &= category >= 0
    if separated:
        for i in range(len(tracks)):
            shift = track_classes[i] * CLASS_SEPARATION
            tracks[i, 0] += shift
            tracks[i, 2] += shift
        for j in range(len(detections)):
            shift = det_classes[j] * CLASS_SEPARATION
            detections[j, 0] += shift
            detections[j, 2] += shift
    return iou_xyxy(tracks, detections), separated


class _FrameOverlap:
    """IoU between this frame's predicted track boxes and its detections (``_frame_iou``)."""

    def __init__(self, track_mean: np.ndarray, track_classes: np.ndarray, det_tlwh: np.ndarray,
                 det_classes: np.ndarray, class_aware: bool):
        self.full, self.classes_separated = _frame_iou(track_mean, track_classes, det_tlwh,
                                                       det_classes, class_aware)

    def __call__(self, track_rows: np.ndarray, det_rows: np.ndarray) -> np.ndarray:
        return self.full[track_rows][:, det_rows]


#: ``_match``'s factor when the similarity is the IoU alone.
_NO_FACTOR = np.ones((0, 0))


@kernel
def _match(iou, track_rows, det_rows, factor, track_classes, det_classes, mask_classes, max_cost,
           track_free, det_free, matches, count):
    """One association step: match ``track_rows`` with ``det_rows`` by similarity IoU x
    ``factor`` (0 across classes under ``mask_classes``), cost 1 - similarity at most
    ``max_cost``. The pairs are written to ``matches[:, count:]`` and taken off the free masks;
    returns the new count."""
    cost = np.empty((len(track_rows), len(det_rows)))
    for a in range(len(track_rows)):
        for b in range(len(det_rows)):
            similarity = iou[track_rows[a], det_rows[b]]
            if factor.size:
                similarity *= factor[a, b]
            if mask_classes and not classes_compatible(track_classes[track_rows[a]],
                                                       det_classes[det_rows[b]]):
                similarity = 0.0
            cost[a, b] = 1.0 - similarity
    rows, cols = assign(cost, max_cost)
    for k in range(len(rows)):
        track, detection = track_rows[rows[k]], det_rows[cols[k]]
        matches[0, count] = track
        matches[1, count] = detection
        track_free[track] = False
        det_free[detection] = False
        count += 1
    return count


class _Embeddings:
    """Appearance embeddings of one frame's detections, computed at most once per crop."""

    def __init__(self, tracker: SFTrack, image: np.ndarray, boxes: np.ndarray):
        self.tracker = tracker
        self.image = image
        self.boxes = boxes
        self.features: np.ndarray | None = None
        self.done = np.zeros(len(boxes), dtype=bool)

    def of(self, rows: np.ndarray) -> np.ndarray:
        todo = rows[~self.done[rows]]
        if len(todo):
            computed = np.asarray(self.tracker.embedder.embed(self.image, self.boxes[todo]),
                                  dtype=np.float64)
            if self.features is None:
                self.features = np.zeros((len(self.boxes), computed.shape[1]))
            self.features[todo] = computed
            self.done[todo] = True
        if self.features is None:
            return np.zeros((len(rows), 0))
        return self.features[rows]

    def track_factor(self, track_rows: np.ndarray, det_rows: np.ndarray) -> np.ndarray:
        """Cosine similarity of track and detection embeddings, clipped at 0; 1 where either has
        no embedding (a track born without images, or a crop entirely outside the frame)."""
        detections = self.of(det_rows)
        tracks = self.tracker._tracks
        track_features = tracks.embedding[track_rows]
        if track_features.shape[1] != detections.shape[1]:
            return np.ones((len(track_rows), len(det_rows)))
        factor = np.clip(cosine_similarity(track_features, detections), 0.0, None)
        det_known = np.abs(detections).sum(axis=1) > 0
        known = tracks.has_embedding[track_rows][:, None] & det_known[None, :]
        return np.where(known, factor, 1.0)

    def looks_like_high(self, candidates: np.ndarray, high: np.ndarray,
                        classes: np.ndarray) -> np.ndarray:
        """Mask over ``candidates``: mean cosine similarity to this frame's high detections of the
        same class >= rho. No such high detection means no evidence: not initiated."""
        if len(high) == 0:
            return np.zeros(len(candidates), dtype=bool)
        similarity = cosine_similarity(self.of(candidates), self.of(high))
        if self.tracker.config.class_aware:
            same = class_compatible(classes[candidates], classes[high])
        else:
            same = np.ones(similarity.shape, dtype=bool)
        count = same.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(count > 0, (similarity * same).sum(axis=1) / np.maximum(count, 1),
                            -np.inf)
        return mean >= self.tracker.config.low_init_similarity

    def for_detections(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        features = self.of(rows)
        return features, np.abs(features).sum(axis=1) > 0

    def update_tracks(self, tracks: TrackTable, rows: np.ndarray, dets: np.ndarray) -> None:
        # Only detections whose embedding was already needed this frame refresh a track's
        # embedding (BoT-SORT: second-association detections carry no feature).
        available = self.done[dets]
        if not available.any() or self.features is None:
            return
        rows, dets = rows[available], dets[available]
        if tracks.embedding.shape[1] != self.features.shape[1]:
            tracks.embedding = np.zeros((len(tracks), self.features.shape[1]))
        fresh = self.features[dets]
        momentum = self.tracker.config.embedding_momentum
        old = tracks.embedding[rows]
        had = tracks.has_embedding[rows][:, None]
        blended = np.where(had, momentum * old + (1 - momentum) * fresh, fresh)
        tracks.embedding[rows] = normalise_rows(blended)
        tracks.has_embedding[rows] |= np.abs(fresh).sum(axis=1) > 0


def _empty_frame_tracks() -> FrameTracks:
    return FrameTracks(np.zeros(0, dtype=np.int64), np.zeros((0, 4)), np.zeros(0),
                       np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


RESULT_COLUMNS = ("frame", "track_id", "left", "top", "width", "height", "score", "category",
                  "detection_index")


def track_detections(detections: pd.DataFrame, config: TrackerConfig | None = None,
                     frame_rate: float = 30,
                     images: Callable[[int], np.ndarray | None] | None = None,
                     progress: Callable[[int], None] | None = None, *,
                     embedder: Embedder | None = None, last_frame: int | None = None,
                     report_from_first_frame: bool = True,
                     camera_motion: Callable[[int, MotionEstimate | None], None] | None = None
                     ) -> pd.DataFrame:
    """Track a whole sequence of detections offline; one row per (frame, confirmed track).

    ``detections``: columns frame, left, top, width, height, score, category (-1 unknown); any
    row order. Frames run from the first detection's frame (or 1 when images are given) to the
    last (or ``last_frame``); frames without detections still age the tracks. ``images(frame)``
    returns the BGR frame or None (motion-only for that frame); without it the whole sequence is
    tracked motion-only. ``progress(n)`` is called with the number of frames just processed.
    ``camera_motion(frame, estimate)`` is called after each frame with the tracker's camera-motion
    estimate (``SFTrack.last_camera_motion``: None without an image or with compensation off), so
    a caller that needs the scene's motion does not measure it a second time.

    ``report_from_first_frame``: an online tracker only reports a track once it is confirmed; an
    offline caller knows the future, so the frames a confirmed track spent unconfirmed are
    reported too (its whole evidence chain). Set False for strictly online output.

    Returns columns ``RESULT_COLUMNS``; ``detection_index`` is the row position in
    ``detections`` of the matched detection (-1 for none).
    """
    needed = ("frame", "left", "top", "width", "height", "score")
    missing = [c for c in needed if c not in detections]
    if missing:
        raise ValueError(f"detections table lacks column(s) {', '.join(missing)}")
    tracker = SFTrack(config, frame_rate=frame_rate, embedder=embedder)
    frames = detections["frame"].to_numpy(dtype=np.int64)
    boxes = detections[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    scores = detections["score"].to_numpy(dtype=np.float64)
    if "category" in detections:
        classes = detections["category"].to_numpy(dtype=np.int64)
    else:
        classes = np.full(len(frames), -1, dtype=np.int64)
    if len(frames) and frames.min() < 1:
        raise ValueError(f"frame numbers start at 1, found {int(frames.min())}")
    order = np.argsort(frames, kind="stable")
    sorted_frames = frames[order]
    first = 1 if images is not None or len(frames) == 0 else int(sorted_frames[0])
    last = int(sorted_frames[-1]) if len(frames) else 0
    if last_frame is not None:
        last = max(last, int(last_frame))
    starts = np.searchsorted(sorted_frames, np.arange(first, last + 2))
    boxes, scores, classes = boxes[order], scores[order], classes[order]

    outputs: list[tuple[int, int, FrameTracks]] = []
    tentative: list[tuple[int, int, FrameTracks]] = []
    pending_progress = 0
    for position, frame in enumerate(range(first, last + 1)):
        # The tracker counts frames itself; skip the frames before the first one.
        tracker.frame_id = frame - 1
        lo, hi = starts[position], starts[position + 1]
        image = images(frame) if images is not None else None
        result = tracker.update(boxes[lo:hi], scores[lo:hi], classes[lo:hi], image)
        if camera_motion is not None:
            camera_motion(frame, tracker.last_camera_motion)
        if len(result):
            outputs.append((frame, lo, result))
        if report_from_first_frame and len(tracker.last_tentative):
            tentative.append((frame, lo, tracker.last_tentative))
        if progress is not None:
            pending_progress += 1
            if pending_progress >= 100:
                progress(pending_progress)
                pending_progress = 0
    if progress is not None and pending_progress:
        progress(pending_progress)

    table = _frames_to_table(outputs, order)
    if tentative:
        early = _frames_to_table(tentative, order)
        lookup = tracker.public_ids_by_key
        keys = early["track_id"].to_numpy()
        ids = np.fromiter((lookup.get(k, -1) for k in keys.tolist()), dtype=np.int64,
                          count=len(keys))
        early["track_id"] = ids.astype(np.int32)
        early = early[ids >= 0]
        if len(early):
            table = pd.concat([table, early], ignore_index=True)
            table = table.sort_values(["frame", "track_id"], kind="stable", ignore_index=True)
    return table


def _frames_to_table(parts: list[tuple[int, int, FrameTracks]], order: np.ndarray) -> pd.DataFrame:
    """One table from per-frame results; detection indices become rows of the input table
    (each frame's index plus the frame's first row in frame order, through ``order``)."""
    if not parts:
        return pd.DataFrame({
            "frame": np.zeros(0, dtype=np.int32), "track_id": np.zeros(0, dtype=np.int32),
            "left": np.zeros(0), "top": np.zeros(0), "width": np.zeros(0), "height": np.zeros(0),
            "score": np.zeros(0), "category": np.zeros(0, dtype=np.int16),
            "detection_index": np.zeros(0, dtype=np.int64),
        })
    counts = [len(p) for _, _, p in parts]
    boxes = np.concatenate([p.boxes_tlwh for _, _, p in parts])
    local = np.concatenate([p.detection_index for _, _, p in parts]).astype(np.int64)
    first_row = np.repeat(np.array([lo for _, lo, _ in parts], dtype=np.int64), counts)
    matched = local >= 0
    detection_index = np.full(len(local), -1, dtype=np.int64)
    detection_index[matched] = order[first_row[matched] + local[matched]]
    return pd.DataFrame({
        "frame": np.repeat(np.array([f for f, _, _ in parts], dtype=np.int32), counts),
        "track_id": np.concatenate([p.track_id for _, _, p in parts]).astype(np.int32),
        "left": boxes[:, 0], "top": boxes[:, 1], "width": boxes[:, 2], "height": boxes[:, 3],
        "score": np.concatenate([p.score for _, _, p in parts]),
        "category": np.concatenate([p.category for _, _, p in parts]).astype(np.int16),
        "detection_index": detection_index,
    })


__all__ = [
    "PRESETS", "RESULT_COLUMNS", "FrameTracks", "SFTrack", "TrackerConfig", "config_with_overrides",
    "preset_config", "track_detections",
]
