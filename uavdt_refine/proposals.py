"""Proposal tracks: what the tracker believes is in a sequence, cleaned up for the rules.

The tracker (:func:`sftrack.tracker.track_detections`) follows objects through a sequence's
detections, low-confidence ones included. Its raw output is turned into proposals in four
steps, each undoing a known weakness of using tracker output as evidence:

1. Only boxes backed by a detection are kept. A tracker coasts on predictions after an object
   is lost; those boxes say where the object would be, not that it is there.
2. Each track is cut where it goes more than ``max_fill_gap`` frames without a detection, and
   the shorter holes are filled by linear interpolation: bursty detector misses are what the
   tracker bridges, and the filled boxes are what lets the scan find boxes that single frames
   cannot show. Where the scene's motion is known (measured on the frames, or read off the GT
   without them), holes are filled, and boxes smoothed (step 4), in its stabilised
   coordinates: under a moving camera a straight line in the image is not the object's path.
3. Segments with fewer than ``min_detections`` detections are dropped: random false positives
   rarely chain up that long.
4. The boxes are smoothed with a short centred moving average, which removes per-frame detector
   jitter without the lag of a causal filter.
5. With images, each segment is followed past both of its ends by template matching
   (:func:`extend_with_images`): the detector often misses a small vehicle for longer than the
   tracker can coast, but the frames still show it.

The result has one row per (segment, frame): ``frame, track_id, left, top, width, height,
score, category, detected, detection_index, image_matched`` where ``score`` is the detection's
score (0 for filled boxes), ``detected`` tells detected from filled boxes, ``detection_index`` is
the row of the detection in the input table (-1 for filled boxes) and ``image_matched`` marks the
boxes step 5 found in the images. ``track_id`` numbers the segments from 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np
import pandas as pd

PROPOSAL_COLUMNS = ("frame", "track_id", "left", "top", "width", "height", "score", "category",
                    "detected", "detection_index", "image_matched")


@dataclass(frozen=True)
class ProposalConfig:
    """How tracker output becomes proposals (see the module docstring for the steps).

    Raising ``min_detections`` removes more false-positive chains but also short real objects;
    raising ``max_fill_gap`` bridges longer detector misses but risks joining two objects.
    """

    tracker_preset: str = "sftrack"
    """Tracker preset (``sftrack.tracker.preset_config``). The default starts tracks from
    low-score detections and lets them continue lost tracks, which is where small, unannotated
    cars hide (they rarely score above 0.5)."""
    tracker_overrides: tuple[tuple[str, object], ...] = (
        ("camera_motion", "similarity"), ("first_match_max_cost", 0.9), ("high_threshold", 0.25),
        ("low_init_persistence_with_images", True), ("low_reattach_lost_with_images", True),
        ("low_threshold", 0.02), ("new_track_margin", 0.05),
        ("second_match_max_cost", 0.8))
    """(name, value) pairs replacing fields of the preset's TrackerConfig (``camera.downscale``
    style keys reach nested settings). The defaults suit evidence gathering rather than
    benchmark tracking: small UAV objects score about 0.3, so a lower high threshold lets them
    start and keep tracks, and looser association costs keep small, fast boxes (whose IoU
    with their prediction is low) attached. With images, low-score detections that the
    appearance test cannot vouch for may still start tracks by persistence
    (``low_init_persistence_with_images``: on tiny-object scenes the paper's rule alone
    covered 0.19 of the GT), and continue lost tracks (``low_reattach_lost_with_images``);
    camera motion compensation keeps rotation (``similarity``: the synthetic fast camera
    rotates). The tracker ignores only detections scoring at most 0.02: ByteTrack's 0.1
    drops 8-11% of the synthetic detector's detections of cars under 14 pixels, and the
    detections around the missing boxes the scan failed to find scored 0.11-0.14 (median);
    persistence over frames, not the score, sorts objects from random false positives.
    Measured on the synthetic and semi-real sets."""
    stabilize_without_images: bool = True
    """Without images (no camera-motion cue), track in coordinates where the scene stands
    still, using the scene motion read off the ground truth (:func:`scene_motion_from_gt`)."""
    min_detections: int = 5
    """Segments with fewer detection-backed boxes are dropped."""
    max_fill_gap: int = 30
    """Holes of up to this many frames without a detection are filled; longer ones cut."""
    smooth_window: int = 5
    """Width (frames, odd) of the centred moving average over boxes; 1 disables smoothing."""
    image_extension_frames: int = 30
    """With images: how many frames a segment may be followed past each end by template
    matching (step 5); 0 disables."""
    image_extension_similarity: float = 0.8
    """Least normalised cross-correlation of the segment's end patch with the frame for the
    extension to go on."""
    image_extension_search: float = 0.75
    """Search radius around the predicted position, in box sizes (the larger side, at least
    8 px)."""
    image_extension_velocity_frames: int = 10
    """The segment's motion is measured over this many frames at the end it is followed from."""
    image_extension_colour_similarity: float = 0.5
    """Least colour-histogram similarity (1 - Bhattacharyya distance) of a found box with the
    segment's end box for the extension to go on (colour frames only). Grey-level correlation
    alone keeps following where a car leaves the image or slips under cover, onto road or roof
    with a like texture: on synthetic train-side seeds 20 and 22-24, two thirds of the 5,867
    boxes it found had no object under them; stopping at this similarity cut 2,002 of those
    3,913 and 9 of the 1,954 right ones."""

    def __post_init__(self) -> None:
        if not isinstance(self.tracker_preset, str) or not self.tracker_preset:
            raise ValueError("proposals setting tracker_preset must be a preset name")
        for name, minimum in (("min_detections", 1), ("max_fill_gap", 0), ("smooth_window", 1),
                              ("image_extension_frames", 0),
                              ("image_extension_velocity_frames", 2)):
            value = getattr(self, name)
            if not isinstance(value, int) or value < minimum:
                raise ValueError(f"proposals setting {name} must be an integer >= {minimum}, "
                                 f"got {value!r}")
        if not 0.0 < self.image_extension_similarity <= 1.0:
            raise ValueError("proposals setting image_extension_similarity must lie in (0, 1], "
                             f"got {self.image_extension_similarity!r}")
        if not 0.0 <= self.image_extension_colour_similarity <= 1.0:
            raise ValueError("proposals setting image_extension_colour_similarity must lie in "
                             f"[0, 1], got {self.image_extension_colour_similarity!r}")
        if not self.image_extension_search > 0:
            raise ValueError("proposals setting image_extension_search must be above 0, got "
                             f"{self.image_extension_search!r}")
        if self.smooth_window % 2 == 0:
            raise ValueError("proposals setting smooth_window must be odd, got "
                             f"{self.smooth_window}")

    @classmethod
    def from_dict(cls, values: dict) -> ProposalConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown proposals settings: {', '.join(unknown)}")
        values = dict(values)
        # Overrides given in a file add to (or replace single entries of) the default ones.
        overrides = dict(cls.tracker_overrides)
        given = values.get("tracker_overrides", {})
        overrides.update(given if isinstance(given, dict) else dict(tuple(i) for i in given))
        values["tracker_overrides"] = tuple(sorted(overrides.items()))
        return cls(**values)

    def as_dict(self) -> dict:
        values = asdict(self)
        values["tracker_overrides"] = dict(self.tracker_overrides)
        return values


def tracker_config(config: ProposalConfig):
    """The TrackerConfig the proposals use: the preset with the overrides applied."""
    from sftrack.tracker import config_with_overrides, preset_config

    return config_with_overrides(preset_config(config.tracker_preset),
                                 dict(config.tracker_overrides))


@dataclass(frozen=True)
class SceneMotion:
    """Per-frame similarity transforms from a reference frame to each frame, as complex
    numbers: a point ``z = x + iy`` of the reference appears at ``scale[k] * z + shift[k]`` in
    frame k (index = frame number; entries beyond the known frames are the identity)."""

    scale: np.ndarray
    shift: np.ndarray

    def _at(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        frames = np.clip(np.asarray(frames, dtype=np.int64), 0, len(self.scale) - 1)
        return self.scale[frames], self.shift[frames]

    def at(self, frame: int) -> tuple[complex, complex]:
        """(scale, shift) of one frame: reference point z appears at ``scale * z + shift``."""
        scale, shift = self._at(np.array([frame]))
        return complex(scale[0]), complex(shift[0])

    def carry(self, points: np.ndarray, then: np.ndarray, now: np.ndarray) -> np.ndarray:
        """Where points (complex) seen in frames ``then`` would be in frames ``now`` if they
        were fixed in the scene."""
        scale_then, shift_then = self._at(then)
        scale_now, shift_now = self._at(now)
        return scale_now * (points - shift_then) / scale_then + shift_now

    def to_reference(self, boxes: pd.DataFrame) -> pd.DataFrame:
        """Boxes (frame, left, top, width, height, ...) moved into reference coordinates; box
        sizes follow the zoom (boxes stay axis-aligned)."""
        scale, shift = self._at(boxes["frame"].to_numpy())
        return _move_boxes(boxes, lambda z: (z - shift) / scale, 1.0 / np.abs(scale))

    def to_image(self, boxes: pd.DataFrame) -> pd.DataFrame:
        scale, shift = self._at(boxes["frame"].to_numpy())
        return _move_boxes(boxes, lambda z: scale * z + shift, np.abs(scale))


def _move_boxes(boxes: pd.DataFrame, move, zoom: np.ndarray) -> pd.DataFrame:
    width = boxes["width"].to_numpy(dtype=np.float64)
    height = boxes["height"].to_numpy(dtype=np.float64)
    centre = (boxes["left"].to_numpy(dtype=np.float64) + width / 2
              + 1j * (boxes["top"].to_numpy(dtype=np.float64) + height / 2))
    moved = move(centre)
    out = boxes.copy()
    out["width"], out["height"] = width * zoom, height * zoom
    out["left"] = moved.real - out["width"].to_numpy() / 2
    out["top"] = moved.imag - out["height"].to_numpy() / 2
    return out


def scene_motion_from_gt(gt: pd.DataFrame, frames: int, max_zoom_step: float = 0.1) -> SceneMotion:
    """The scene's motion read off the annotation, for tracking without images.

    For each frame, the least-squares similarity (zoom, rotation, shift) taking the centres of
    the GT tracks present in the previous frame to their centres now, refitted once without
    the boxes that disagree most (vehicles moving on their own); frames with one track get a
    shift only, frames with none the identity. A few wrong GT tracks barely move the fit.
    """
    from uavdt_refine.rules.features import group_medians  # the rules import this module

    step_scale = np.ones(frames + 1, dtype=np.complex128)
    step_shift = np.zeros(frames + 1, dtype=np.complex128)
    if len(gt) > 1:
        ordered = gt.sort_values(["id", "frame"], kind="stable")
        ident = ordered["id"].to_numpy()
        frame = ordered["frame"].to_numpy(dtype=np.int64)
        width = ordered["width"].to_numpy(dtype=np.float64)
        height = ordered["height"].to_numpy(dtype=np.float64)
        centre = ((ordered["left"].to_numpy() + width / 2)
                  + 1j * (ordered["top"].to_numpy() + height / 2))
        pair = (ident[1:] == ident[:-1]) & (frame[1:] == frame[:-1] + 1) & (frame[1:] <= frames)
        k = frame[1:][pair]
        before, after = centre[:-1][pair], centre[1:][pair]
        weight = np.ones(len(k))
        for _ in range(2):
            total = np.bincount(k, weight, minlength=frames + 1)
            safe = np.maximum(total, 1e-12)
            mean_before = (np.bincount(k, weight * before.real, frames + 1)
                           + 1j * np.bincount(k, weight * before.imag, frames + 1)) / safe
            mean_after = (np.bincount(k, weight * after.real, frames + 1)
                          + 1j * np.bincount(k, weight * after.imag, frames + 1)) / safe
            b = before - mean_before[k]
            a = after - mean_after[k]
            cross = np.conj(b) * a * weight
            numerator = (np.bincount(k, cross.real, frames + 1)
                         + 1j * np.bincount(k, cross.imag, frames + 1))
            energy = np.bincount(k, weight * np.abs(b) ** 2, frames + 1)
            enough = (np.bincount(k, weight > 0, frames + 1) >= 2) & (energy > 1.0)
            scale = np.where(enough, numerator / np.maximum(energy, 1e-12), 1.0 + 0j)
            magnitude = np.abs(scale)
            scale = np.where(np.abs(magnitude - 1) > max_zoom_step,
                             scale / np.maximum(magnitude, 1e-12)
                             * np.clip(magnitude, 1 - max_zoom_step, 1 + max_zoom_step), scale)
            shift = np.where(total > 0, mean_after - scale * mean_before, 0.0)
            residual = np.abs(after - (scale[k] * before + shift[k]))
            median = group_medians(k, residual, frames + 1)[k]
            weight = (residual <= np.maximum(3.0 * median, 2.0)).astype(np.float64)
        step_scale, step_shift = scale, shift
        step_scale[0], step_shift[0] = 1.0, 0.0
    return scene_motion_from_steps(step_scale, step_shift)


def scene_motion_from_steps(step_scale: np.ndarray, step_shift: np.ndarray) -> SceneMotion:
    """Compose per-frame steps (frame k = ``step_scale[k] * z + step_shift[k]`` of frame k-1,
    as complex numbers; index 0 is the reference) into a :class:`SceneMotion`."""
    step_scale = np.asarray(step_scale, dtype=np.complex128)
    step_shift = np.asarray(step_shift, dtype=np.complex128)
    cumulative_scale = np.cumprod(step_scale)
    # shift_k = a_k shift_{k-1} + t_k  =>  shift_k = S_k * sum_{j<=k} t_j / S_j (S = cumprod a).
    cumulative_shift = cumulative_scale * np.cumsum(step_shift / cumulative_scale)
    return SceneMotion(cumulative_scale, cumulative_shift)


def scene_motion_from_matrices(matrices: np.ndarray) -> SceneMotion:
    """The scene motion measured from the images: ``matrices[k]`` is the camera-motion estimate
    (2x3 affine, frame k-1 -> frame k, :mod:`sftrack.camera_motion`), index 0 unused. The
    similarity part (zoom, rotation, shift) is kept; the estimator fits a partial affine, so
    nothing else is lost."""
    matrices = np.asarray(matrices, dtype=np.float64).reshape(-1, 2, 3)
    step_scale = (matrices[:, 0, 0] + matrices[:, 1, 1]) / 2 + 1j * (
        matrices[:, 1, 0] - matrices[:, 0, 1]) / 2
    step_shift = matrices[:, 0, 2] + 1j * matrices[:, 1, 2]
    step_scale[0], step_shift[0] = 1.0, 0.0
    return scene_motion_from_steps(step_scale, step_shift)


def empty_proposals() -> pd.DataFrame:
    return pd.DataFrame({
        "frame": np.zeros(0, np.int64), "track_id": np.zeros(0, np.int64),
        **{c: np.zeros(0) for c in ("left", "top", "width", "height", "score")},
        "category": np.zeros(0, np.int64), "detected": np.zeros(0, bool),
        "detection_index": np.zeros(0, np.int64), "image_matched": np.zeros(0, bool),
    })


def build_proposals(detections: pd.DataFrame, config: ProposalConfig | None = None,
                    frame_rate: float = 30,
                    images: Callable[[int], np.ndarray | None] | None = None,
                    progress: Callable[[int], None] | None = None,
                    scene: SceneMotion | None = None,
                    camera_motion: Callable | None = None,
                    measured_scene: Callable[[], SceneMotion] | None = None) -> pd.DataFrame:
    """Track ``detections`` (columns frame, left, top, width, height, score, category) and turn
    the tracks into proposals. ``images(frame)`` gives BGR frames for the appearance and camera
    motion cues (None: motion only); ``progress`` is passed on to the tracker. ``scene``: track
    in scene-stabilised coordinates (only without images, where the tracker has no camera
    motion of its own); the proposals come back in image coordinates. ``camera_motion`` is
    passed on to the tracker (``track_detections``). ``measured_scene()``, asked once the
    tracker is done: the scene motion it measured on the frames; the holes are then filled and
    the boxes smoothed in its stabilised coordinates (under a moving camera a straight line in
    the image is not the object's path), as they are in ``scene``'s without images."""
    from sftrack.tracker import track_detections

    config = config or ProposalConfig()
    if len(detections) == 0:
        return empty_proposals()
    tracked_on = detections
    if scene is not None and images is None:
        tracked_on = scene.to_reference(detections)
    tracks = track_detections(tracked_on, tracker_config(config), frame_rate=frame_rate,
                              images=images, progress=progress, camera_motion=camera_motion)
    # Holes are filled and boxes smoothed in stabilised coordinates where known.
    built_on = tracked_on
    if built_on is detections and measured_scene is not None:
        scene = measured_scene()
        built_on = scene.to_reference(detections)
    proposals = proposals_from_tracks(tracks, built_on, config)
    return proposals if built_on is detections else scene.to_image(proposals)


def proposals_from_tracks(tracks: pd.DataFrame, detections: pd.DataFrame,
                          config: ProposalConfig | None = None) -> pd.DataFrame:
    """Steps 1-4 of the module docstring on a tracker output table (columns frame, track_id,
    left, top, width, height, score, category, detection_index)."""
    config = config or ProposalConfig()
    index = tracks["detection_index"].to_numpy(dtype=np.int64)
    kept = tracks[index >= 0]
    if len(kept) == 0:
        return empty_proposals()
    detection_rows = kept["detection_index"].to_numpy(dtype=np.int64)
    table = pd.DataFrame({
        "frame": kept["frame"].to_numpy(dtype=np.int64),
        "track": kept["track_id"].to_numpy(dtype=np.int64),
        # The detection's own box and score: the evidence, not the filter's belief.
        **{c: detections[c].to_numpy(dtype=np.float64)[detection_rows]
           for c in ("left", "top", "width", "height", "score")},
        "category": kept["category"].to_numpy(dtype=np.int64),
        "detection_index": detection_rows,
    }).sort_values(["track", "frame"], kind="stable", ignore_index=True)
    # A track may hold two rows for one frame only through a tracker bug; keep the first.
    table = table.drop_duplicates(["track", "frame"], keep="first", ignore_index=True)

    frame = table["frame"].to_numpy()
    track = table["track"].to_numpy()
    step = np.diff(frame)
    new_segment = np.ones(len(table), dtype=bool)
    new_segment[1:] = (track[1:] != track[:-1]) | (step > config.max_fill_gap + 1)
    segment = np.cumsum(new_segment) - 1
    hits = np.bincount(segment)
    keep = hits[segment] >= config.min_detections
    table, segment, new_segment = table[keep], segment[keep], new_segment[keep]
    if len(table) == 0:
        return empty_proposals()
    _, segment = np.unique(segment, return_inverse=True)

    # Fill holes: every segment covers every frame from its first to its last detection.
    frame = table["frame"].to_numpy()
    first = pd.Series(frame).groupby(segment).transform("min").to_numpy()
    last = pd.Series(frame).groupby(segment).transform("max").to_numpy()
    starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
    span = (last - first + 1)[starts]
    full_segment = np.repeat(np.arange(len(starts)), span)
    full_frame = np.repeat(first[starts], span) + (np.arange(span.sum())
                                                   - np.repeat(np.cumsum(span) - span, span))
    key_known = segment.astype(np.int64) * (1 << 32) + frame
    key_full = full_segment.astype(np.int64) * (1 << 32) + full_frame
    position = np.searchsorted(key_known, key_full)
    detected = key_known[np.minimum(position, len(key_known) - 1)] == key_full
    # Interpolate between the detections on either side of each filled frame.
    after = np.minimum(position, len(key_known) - 1)
    before = np.where(detected, position, position - 1)
    f0 = frame[before].astype(np.float64)
    f1 = frame[after].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(f1 > f0, (full_frame - f0) / (f1 - f0), 0.0)[:, None]
    boxes = table[["left", "top", "width", "height"]].to_numpy()
    full_boxes = boxes[before] * (1 - t) + boxes[after] * t
    full_boxes = _smooth(full_boxes, full_segment, config.smooth_window)
    score = np.where(detected, table["score"].to_numpy()[np.minimum(position, len(table) - 1)], 0.0)
    category = table["category"].to_numpy()[before]
    source_row = np.where(detected, table["detection_index"].to_numpy()[
        np.minimum(position, len(table) - 1)], -1)
    return pd.DataFrame({
        "frame": full_frame.astype(np.int64), "track_id": full_segment.astype(np.int64) + 1,
        "left": full_boxes[:, 0], "top": full_boxes[:, 1],
        "width": full_boxes[:, 2], "height": full_boxes[:, 3],
        "score": score, "category": category.astype(np.int64), "detected": detected,
        "detection_index": source_row.astype(np.int64), "image_matched": False,
    })


def _smooth(boxes: np.ndarray, segment: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of ``window`` rows within each segment (rows consecutive per
    segment); near a segment's ends the window shrinks symmetrically."""
    if window <= 1 or len(boxes) == 0:
        return boxes
    half = window // 2
    starts = np.flatnonzero(np.r_[True, segment[1:] != segment[:-1]])
    ends = np.r_[starts[1:], len(segment)]
    row = np.arange(len(segment))
    seg_start = np.repeat(starts, ends - starts)
    seg_end = np.repeat(ends, ends - starts)
    reach = np.minimum(np.minimum(row - seg_start, seg_end - 1 - row), half)
    cumulative = np.vstack([np.zeros((1, 4)), np.cumsum(boxes, axis=0)])
    total = cumulative[row + reach + 1] - cumulative[row - reach]
    return total / (2 * reach + 1)[:, None]


def extend_with_images(proposals: pd.DataFrame, read_frame: Callable[[int], np.ndarray | None],
                       scene: SceneMotion, frames: int,
                       config: ProposalConfig | None = None) -> pd.DataFrame:
    """Step 5: follow each segment past both of its ends by template matching in the frames.

    From a segment's last (first) box, the grey patch under it is searched for in the next
    (previous) frame, in a window around where the segment's own motion puts it: motion is
    measured in scene-stabilised coordinates (``scene``: the camera motion measured on the
    frames) over its last ``image_extension_velocity_frames`` frames. Then the next frame, from
    the box found, and so on. The extension stops at the first frame whose best normalised
    cross-correlation is below ``image_extension_similarity`` (the object left, is hidden, or
    the patch no longer matches), whose box's colours are less like the end box's than
    ``image_extension_colour_similarity`` (colour frames only: a like grey texture is not the
    object), where its box runs into another proposal's box (that proposal already covers the
    object), or after ``image_extension_frames`` frames. The template is never updated, so the
    extension cannot creep onto the background.

    ``read_frame(frame)`` returns the frame (BGR or grey) or None; each frame is read at most
    once (the last ``image_extension_frames`` + 1 are kept) and matched in grey levels
    (``cv2.COLOR_BGR2GRAY``, converted in the search windows only). Added rows have
    ``detected`` False, score 0, ``detection_index`` -1 and ``image_matched`` True.
    """
    config = config or ProposalConfig()
    if config.image_extension_frames == 0 or len(proposals) == 0:
        return proposals
    props = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    track = props["track_id"].to_numpy(dtype=np.int64)
    frame = props["frame"].to_numpy(dtype=np.int64)
    boxes = props[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    category = props["category"].to_numpy(dtype=np.int64)
    reference = scene.to_reference(props)
    centre = (reference["left"].to_numpy() + reference["width"].to_numpy() / 2
              + 1j * (reference["top"].to_numpy() + reference["height"].to_numpy() / 2))
    firsts = np.flatnonzero(np.r_[True, track[1:] != track[:-1]])
    lasts = np.r_[firsts[1:] - 1, len(props) - 1]
    by_frame = {int(f): rows for f, rows in pd.Series(np.arange(len(props))).groupby(frame)}
    limit = config.image_extension_frames
    reach = config.image_extension_velocity_frames - 1

    def starts(anchors: np.ndarray, direction: int) -> dict[int, list[tuple[int, complex]]]:
        """Per frame, the (row, per-frame displacement in the direction of travel, in stabilised
        coordinates) of the segment ends followed from it."""
        other = np.clip(anchors - direction * reach, firsts, lasts)
        step = (centre[anchors] - centre[other]) / np.maximum(np.abs(frame[anchors]
                                                                      - frame[other]), 1)
        by_start: dict[int, list[tuple[int, complex]]] = {}
        for row, displacement in zip(anchors, step, strict=True):
            by_start.setdefault(int(frame[row]), []).append((int(row), complex(displacement)))
        return by_start

    forward, backward = starts(lasts, 1), starts(firsts, -1)
    kept: dict[int, np.ndarray | None] = {}

    def frame_at(at: int) -> np.ndarray | None:
        if at not in kept:
            kept[at] = read_frame(at)
        return kept[at]

    def started(row: int, step: complex, at: int) -> TemplateFollower | None:
        image = frame_at(at)
        return TemplateFollower.start(image, boxes[row], centre[row], step, int(track[row]),
                                      int(category[row]), at, scene, image)

    found: list[tuple[int, int, np.ndarray, int]] = []

    def goes_on(follower: TemplateFollower, at: int) -> bool:
        """Follow ``follower`` into frame ``at``: did it find its object there, and may it go
        on from it?"""
        image = frame_at(at)
        box = follower.match(image, at, scene, config)
        if box is None or not follower.keeps_colours(
                image, box, config.image_extension_colour_similarity) or _runs_into(
                box, at, follower.track, by_frame, boxes, track):
            return False
        found.append((at, follower.track, box, follower.category))
        follower.moved_to(box, at, scene)
        return follower.steps < limit

    # One pass forward in time. Segment ends are followed forward as it goes; a segment's start
    # is followed backward when the pass reaches it, over the frames it has just passed (the
    # last ``limit`` are kept), so each frame is decoded once.
    active: list[TemplateFollower] = []
    last_start = max(forward)
    for at in range(min(min(forward), min(backward)), frames + 1):
        if not active and at > last_start:
            break
        for old in [k for k in kept if k < at - limit]:
            del kept[old]
        active = [follower for follower in active if goes_on(follower, at)]
        for row, step in forward.get(at, ()):
            follower = started(row, step, at)
            if follower is not None:
                active.append(follower)
        for row, step in backward.get(at, ()):
            follower = started(row, step, at)
            back = at - 1
            while follower is not None and back >= 1 and goes_on(follower, back):
                back -= 1
    if not found:
        return props
    added = pd.DataFrame({
        "frame": np.array([f for f, _, _, _ in found], dtype=np.int64),
        "track_id": np.array([t for _, t, _, _ in found], dtype=np.int64),
        **dict(zip(("left", "top", "width", "height"),
                   np.array([b for _, _, b, _ in found], dtype=np.float64).T, strict=True)),
        "score": 0.0, "category": np.array([c for _, _, _, c in found], dtype=np.int64),
        "detected": False, "detection_index": np.int64(-1), "image_matched": True,
    })
    return pd.concat([props, added], ignore_index=True).sort_values(
        ["track_id", "frame"], kind="stable", ignore_index=True)


def to_grey(image: np.ndarray | None) -> np.ndarray | None:
    """A BGR frame in grey levels (a grey frame or None unchanged)."""
    from sftrack.appearance import grey_levels

    return None if image is None else grey_levels(image)


def _colour_histogram(colour: np.ndarray | None, box: np.ndarray) -> np.ndarray | None:
    if colour is None or colour.ndim != 3:
        return None
    from sftrack.appearance import colour_histograms

    return colour_histograms(colour, box[None])[0]


def _runs_into(box: np.ndarray, at: int, own_track: int, by_frame: dict, boxes: np.ndarray,
               track: np.ndarray) -> bool:
    """Does ``box`` overlap (IoU >= 0.5) a box of another proposal in frame ``at``?"""
    rows = by_frame.get(at)
    if rows is None:
        return False
    from sftrack.boxes import iou_matrix

    rows = np.asarray(rows)
    rows = rows[track[rows] != own_track]
    return bool(len(rows)) and bool((iou_matrix(box[None], boxes[rows]) >= 0.5).any())


@dataclass
class TemplateFollower:
    """One box being followed through the frames by template matching (a proposal segment's
    end here; a GT track's box across a hole in :mod:`uavdt_refine.rules.holes`)."""

    template: np.ndarray
    centre: complex        # stabilised coordinates, where the object was last found
    step: complex          # stabilised displacement per frame in the direction of travel
    size: np.ndarray       # (width, height) in stabilised coordinates
    track: int
    category: int
    steps: int = 0
    similarity: float = float("nan")  # the last match's normalised cross-correlation
    colours: np.ndarray | None = None  # the start box's colour histogram, if started in colour

    @classmethod
    def start(cls, image: np.ndarray | None, box: np.ndarray, centre: complex, step: complex,
              track: int, category: int, at: int, scene: SceneMotion,
              colour: np.ndarray | None = None) -> TemplateFollower | None:
        """Follow ``box`` of frame ``image`` (grey or BGR; matched in grey levels) (``colour``:
        the frame in BGR, if known, for :meth:`keeps_colours`)."""
        from sftrack.appearance import grey_template

        template = None if image is None else grey_template(image, box)
        if template is None:
            return None
        return cls(template, complex(centre), complex(step), box[2:] / abs(scene.at(at)[0]),
                   track, category, colours=_colour_histogram(colour, box))

    def keeps_colours(self, colour: np.ndarray | None, box: np.ndarray, least: float) -> bool:
        """Are ``box``'s colours in BGR frame ``colour`` at least ``least`` like the start
        box's (1 - Bhattacharyya distance)? True where either is unknown."""
        from sftrack.appearance import bhattacharyya_similarity

        found = _colour_histogram(colour, box)
        if self.colours is None or found is None:
            return True
        return bool(bhattacharyya_similarity(self.colours[None], found[None])[0, 0] >= least)

    def match(self, image: np.ndarray | None, at: int, scene: SceneMotion,
              config: ProposalConfig) -> np.ndarray | None:
        """The box where the template best matches near the prediction in frame ``at``."""
        from sftrack.appearance import best_template_match

        if image is None:
            return None
        scale, shift = scene.at(at)
        predicted = scale * (self.centre + self.step) + shift
        size = self.size * abs(scale)
        radius = config.image_extension_search * max(*self.template.shape, 8)
        found = best_template_match(image, self.template, (predicted.real, predicted.imag),
                                    radius)
        self.similarity = float("nan") if found is None else found[0]
        if found is None or not found[0] >= config.image_extension_similarity:
            return None
        _, cx, cy = found
        return np.array([cx - size[0] / 2, cy - size[1] / 2, size[0], size[1]])

    def moved_to(self, box: np.ndarray, at: int, scene: SceneMotion) -> None:
        scale, shift = scene.at(at)
        found = complex(box[0] + box[2] / 2, box[1] + box[3] / 2)
        self.centre = (found - shift) / scale
        self.steps += 1
