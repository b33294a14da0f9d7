"""The tracker's configuration: ``TrackerConfig`` (every knob, defaults from the paper), the
ablation presets (``PRESETS``, ``preset_config``) and ``config_with_overrides`` (settings given as
text, as on the command line). ``sftrack.tracker`` re-exports these names."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import partial

from sftrack.camera_motion import COMPENSATION_MODES, CameraMotionConfig
from sftrack.config import require_field
from sftrack.kalman import KalmanConfig

PRESETS = ("bytetrack", "bytetrack-appearance", "botsort", "uav-mc", "uav-mc-lowinit", "sftrack")


@dataclass(frozen=True)
class TrackerConfig:
    """Every knob of the tracker, defaults from the paper (SFTrack / ByteTrack / BoT-SORT).

    Detection scores:
      ``high_threshold`` (tau, 0.5): detections above it are "high" (first association, new
      tracks); raising it trusts fewer detections and leans more on the second association.
      ``low_threshold`` (0.1): detections at or below it are ignored entirely.
      ``new_track_margin`` (0.1): a high detection starts a track only if its score is at least
      tau + margin (ByteTrack), which keeps one-frame false positives from spawning tracks.
    Association (cost = 1 - similarity; a pair above the maximum never matches):
      ``first_match_max_cost`` (0.7), ``second_match_max_cost`` (0.5),
      ``unconfirmed_match_max_cost`` (0.7). Raising one accepts looser matches (fewer lost
      tracks, more identity switches).
      ``class_aware`` (True): tracks only take detections of their own class (unknown, -1,
      matches anything).
    Life cycle:
      ``track_buffer`` (30): frames a lost track is kept, at 30 fps (scaled by frame rate);
      longer bridges longer occlusions but lets stale tracks steal new objects.
      ``duplicate_iou`` (0.85): a tracked and a lost track overlapping more than this are
      duplicates; the younger one is dropped (ByteTrack).
    Ablation switches:
      ``appearance_in_first_association``, ``camera_motion`` ("none", "affine" = BoT-SORT,
      "uav" = SFTrack, "similarity" = this project's rotation-aware variant of "uav", see
      ``sftrack.camera_motion``), ``low_confidence_init``, ``traditional_second_association``.
    Initiation from low detections (when ``low_confidence_init``):
      ``low_init_similarity`` (rho, 0.75): minimum mean appearance cosine similarity of a low
      detection to the frame's high detections of its class; lower admits more (and more false)
      tracks.
      ``low_init_max_iou`` (0.5): a low detection overlapping a track matched this frame by more
      than this is a duplicate detection, not a new object.
      ``motion_only_init_frames`` (3): without images, consecutive matched frames a low-born
      track needs before it is confirmed; more is safer against false-positive chains.
      ``motion_only_reattach_lost`` (True): without images, low detections may also continue
      lost tracks in the second association.
      ``low_init_persistence_with_images`` (False, not in the paper; no preset sets it): with
      images, a low detection that fails the appearance test above may still start a track,
      confirmed like a motion-only one after ``motion_only_init_frames`` consecutive matches.
      On tiny-object scenes there are few high detections to compare with, so the appearance
      test alone admits almost nothing; persistence over frames is the other evidence an
      object is real. Meant for evidence gathering (the annotation scan), not benchmarks.
      ``low_reattach_lost_with_images`` (False, not in the paper; no preset sets it): with
      images, low detections may also continue lost tracks in the second association (as
      ``motion_only_reattach_lost`` does without images), matched by IoU alone since a lost
      track's last crop is stale. Tiny objects miss the high threshold for long runs; without
      this a track lost in a detector burst can come back only through a high detection.
    Appearance:
      ``embedding_momentum`` (0.9): track embeddings are an exponential moving average (BoT-SORT);
      higher forgets slower.
      ``appearance_top_k`` (3): in the second association each track keeps only its k most
      similar detections per cue (the reference's rule); others get similarity 0.
      ``histogram_bins`` (8 per channel), ``scaled_image_size`` (64).
    """

    high_threshold: float = 0.5
    low_threshold: float = 0.1
    new_track_margin: float = 0.1
    first_match_max_cost: float = 0.7
    second_match_max_cost: float = 0.5
    unconfirmed_match_max_cost: float = 0.7
    class_aware: bool = True
    track_buffer: int = 30
    duplicate_iou: float = 0.85
    appearance_in_first_association: bool = True
    camera_motion: str = "uav"
    low_confidence_init: bool = True
    traditional_second_association: bool = True
    low_init_similarity: float = 0.75
    low_init_max_iou: float = 0.5
    motion_only_init_frames: int = 3
    motion_only_reattach_lost: bool = True
    low_init_persistence_with_images: bool = False
    low_reattach_lost_with_images: bool = False
    embedding_momentum: float = 0.9
    appearance_top_k: int = 3
    histogram_bins: int = 8
    scaled_image_size: int = 64
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    camera: CameraMotionConfig = field(default_factory=CameraMotionConfig)

    def __post_init__(self) -> None:
        need = partial(require_field, self)
        need(0 <= self.low_threshold < 1, "low_threshold", "in [0, 1)")
        need(self.low_threshold <= self.high_threshold <= 1, "high_threshold",
             "between low_threshold and 1")
        need(self.new_track_margin >= 0, "new_track_margin", ">= 0")
        for name in ("first_match_max_cost", "second_match_max_cost", "unconfirmed_match_max_cost"):
            need(0 <= getattr(self, name) <= 1, name, "between 0 and 1")
        need(isinstance(self.track_buffer, int) and self.track_buffer >= 0, "track_buffer",
             "an integer >= 0")
        need(0 < self.duplicate_iou <= 1, "duplicate_iou", "in (0, 1]")
        need(self.camera_motion in COMPENSATION_MODES, "camera_motion",
             f"one of {', '.join(COMPENSATION_MODES)}")
        need(-1 <= self.low_init_similarity <= 1, "low_init_similarity", "between -1 and 1")
        need(0 < self.low_init_max_iou <= 1, "low_init_max_iou", "in (0, 1]")
        need(isinstance(self.motion_only_init_frames, int) and self.motion_only_init_frames >= 2,
             "motion_only_init_frames", "an integer >= 2")
        need(0 <= self.embedding_momentum < 1, "embedding_momentum", "in [0, 1)")
        need(isinstance(self.appearance_top_k, int) and self.appearance_top_k >= 1,
             "appearance_top_k", "an integer >= 1")
        need(isinstance(self.histogram_bins, int) and self.histogram_bins >= 1
             and 256 % self.histogram_bins == 0, "histogram_bins", "an integer dividing 256")
        need(isinstance(self.scaled_image_size, int) and self.scaled_image_size >= 2,
             "scaled_image_size", "an integer >= 2")
        for name in ("class_aware", "appearance_in_first_association", "low_confidence_init",
                     "traditional_second_association", "motion_only_reattach_lost",
                     "low_init_persistence_with_images", "low_reattach_lost_with_images"):
            need(isinstance(getattr(self, name), bool), name, "true or false")
        need(isinstance(self.kalman, KalmanConfig), "kalman", "a KalmanConfig")
        need(isinstance(self.camera, CameraMotionConfig), "camera", "a CameraMotionConfig")

    @property
    def new_track_threshold(self) -> float:
        return self.high_threshold + self.new_track_margin

    def replace(self, **changes: object) -> TrackerConfig:
        return dataclasses.replace(self, **changes)


def preset_config(name: str = "sftrack") -> TrackerConfig:
    """The configuration of one ablation row: bytetrack, bytetrack-appearance, botsort, uav-mc,
    uav-mc-lowinit or sftrack (the default, every switch on)."""
    if name not in PRESETS:
        raise ValueError(f"unknown tracker preset {name!r}; choose one of {', '.join(PRESETS)}")
    row = PRESETS.index(name)
    return TrackerConfig(
        # ByteTrack's own association threshold (match_thresh 0.8) for the plain baseline, so the
        # baseline row is ByteTrack as published rather than a weakened variant.
        first_match_max_cost=0.8 if row == 0 else 0.7,
        appearance_in_first_association=row >= 1,
        camera_motion=("none", "none", "affine", "uav", "uav", "uav")[row],
        low_confidence_init=row >= 4,
        traditional_second_association=row >= 5,
        motion_only_reattach_lost=row >= 5,
    )


def config_with_overrides(config: TrackerConfig, overrides: Mapping[str, object]) -> TrackerConfig:
    """A copy of ``config`` with fields replaced; keys like ``camera.downscale`` reach nested
    configs, and string values are parsed to the field's type ("true", "0.6", "uav")."""
    changes: dict[str, object] = {}
    nested: dict[str, dict[str, object]] = {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            changes[head] = value
    return _replace_parsed(config, changes, nested)


def _replace_parsed(obj, changes: dict[str, object], nested: dict[str, dict[str, object]]):
    fields = {f.name: f for f in dataclasses.fields(obj)}
    parsed: dict[str, object] = {}
    for key, value in changes.items():
        if key not in fields:
            raise ValueError(f"unknown {type(obj).__name__} setting {key!r}; "
                             f"known: {', '.join(fields)}")
        parsed[key] = _parse_like(getattr(obj, key), value, key)
    for key, sub in nested.items():
        current = getattr(obj, key, None) if key in fields else None
        if not dataclasses.is_dataclass(current):
            raise ValueError(f"{type(obj).__name__} has no nested settings named {key!r}")
        parsed[key] = _replace_parsed(current, sub, {})
    return dataclasses.replace(obj, **parsed)


def _parse_like(current: object, value: object, key: str) -> object:
    if not isinstance(value, str):
        return value
    text = value.strip()
    try:
        if isinstance(current, bool):
            if text.lower() in ("true", "1", "yes", "on"):
                return True
            if text.lower() in ("false", "0", "no", "off"):
                return False
            raise ValueError
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
    except ValueError:
        raise ValueError(f"setting {key}: cannot read {value!r} "
                         f"as {type(current).__name__}") from None
    return text
