"""A detector simulator: detector output for any truth table, with or without images.

:func:`simulate_detections` turns any truth table (boxes with ids, categories and optionally
visibility) into detector output: size- and visibility-dependent recall with bursty misses (a
two-state Markov chain per track), scores that are low for small or occluded objects,
localisation noise, random false positives and persistent false sources that stay at a fixed
place of the scene, so they move with the camera. It works without images, which is how the
"semi-real" sets are made from real ground truth; there the scene motion comes from the boxes
themselves (:func:`scene_motion_from_tracks`). :func:`camera_motion_array` reads the forms a
camera motion comes in (none, an array, a truth ``camera_motion.csv`` table);
:func:`scene_similarity_from_tracks` reads the full motion (zoom, rotation, shift) off the
boxes, for the families whose false sources follow it. Optional
behaviours, off by default, make detectors of other kinds (:mod:`~uavdt_refine.synth.families`):
false sources that start and stop in mid-image, double boxes on big vehicles, boxes
in another convention than the annotation's (larger, lower, by category), scores on another
scale (squashed, their ranking kept), frame-level blur episodes that follow the scene's
motion (:mod:`~uavdt_refine.synth.blur`).

Coordinates follow :mod:`~uavdt_refine.synth.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from sftrack.config import require, require_fractions
from uavdt_refine.synth.blur import blur_episodes, blurred_detections
from uavdt_refine.synth.geometry import CATEGORIES, apply_affine, cumulative_motion


@dataclass(frozen=True)
class DetectionConfig:
    """A simulated detector. Sizes are sqrt(width * height) of the box in pixels.

    Recall: a box is found with stationary probability
    ``recall_max * sigmoid((size - recall_size_mid) / recall_size_scale)
    * sigmoid((visibility - recall_visibility_mid) / recall_visibility_scale)``; misses come in
    bursts of mean length ``mean_miss_run`` (a per-track on/off Markov chain with that
    stationary probability). Raising ``recall_size_mid`` loses more small objects.

    Score: ``score_floor + (score_max - score_floor) * sigmoid((size - score_size_mid) /
    score_size_scale)``, times ``(1 - visibility_weight + visibility_weight * visibility)``, plus
    a per-track offset and per-frame noise. With the defaults a 12 px box scores about 0.25, a
    22 px box 0.5 and a 35 px box about 0.85, so small or occluded objects mostly fall below 0.5.
    """

    recall_max: float = 0.97
    recall_size_mid: float = 10.0
    recall_size_scale: float = 2.5
    recall_visibility_mid: float = 0.35
    recall_visibility_scale: float = 0.1
    mean_miss_run: float = 4.0
    score_floor: float = 0.12
    score_max: float = 0.95
    score_size_mid: float = 22.0
    score_size_scale: float = 6.0
    visibility_weight: float = 0.6
    score_track_sd: float = 0.08
    score_frame_sd: float = 0.06
    centre_noise: float = 0.04
    """Standard deviation of the box centre error, as a share of the box size."""
    size_noise: float = 0.06
    """Standard deviation of the log width/height error."""
    category_confusion: float = 0.05
    """Chance that a detection reports a wrong category."""
    false_positives_per_frame: float = 2.0
    """Mean number (Poisson) of random, one-frame false positives per frame."""
    false_positive_score: tuple[float, float] = (1.5, 6.0)
    """Beta(a, b) parameters of random false-positive scores (mean a / (a + b))."""
    false_sources: int = 4
    """Persistent false sources per sequence: world-fixed places that fire for a long time."""
    source_frames: tuple[int, int] = (100, 600)
    """Range of each false source's life in frames (shortened only by the sequence or the view)."""
    source_fire_rate: float = 0.8
    source_score: tuple[float, float] = (0.2, 0.7)
    """Range of each false source's mean score (drawn regardless of the source's size)."""
    source_starts_in_view: bool = False
    """False: the sources are the candidate places with the longest runs in view, each firing
    for a window of that run (often all of it, so it appears and vanishes at the image edge).
    True: random candidate places whose run in view outlasts the shortest life, each firing for
    a window strictly inside its run, so it starts and stops in mid-image (a parked-car-shaped
    patch of road, a roof vent the detector fires on for a while)."""
    source_edge_margin: float = 10.0
    """Pixels from the image edge a false source's centre must keep while it fires."""
    double_box_rate: float = 0.0
    """Stationary share of the detected frames of a big vehicle (``double_box_categories``) with
    a second box for the same object: a part of it (a cab or a trailer) or the whole box
    shifted, scoring lower; in bursts (see :func:`_double_boxes`)."""
    double_box_categories: tuple[int, ...] = (2, 3)
    """UAVDT categories that get double boxes (2 truck, 3 bus)."""
    box_scale: tuple[float, float] = (1.0, 1.0)
    """The detector's box convention against the annotation's: its boxes' width and height as
    a multiple of the annotated ones (before ``box_padding``; 1.0: the same convention)."""
    box_padding: float = 0.0
    """Pixels the detector's boxes reach past the scaled annotated box on each side (a gap
    that is larger, relative to the box, on small objects)."""
    box_shift: tuple[float, float] = (0.0, 0.0)
    """The detector's box centre offset from the object's, as a share of the object's width
    (right) and height (down): a detector that includes the shadow sits lower. The convention
    (these four settings) applies to every box the detector outputs, false ones too."""
    box_category_scale: tuple[tuple[int, float, float], ...] = ()
    """(category, width factor, height factor): a further scale of the boxes reported as that
    category (a detector that boxes only the roof of trucks and buses)."""
    score_squash: tuple[float, float] = (1.0, 1.0)
    """(factor, power): every output score ``s`` (false and double detections too, after the
    clip to 0.01-0.99) is reported as ``factor * s ** power``, at least 1e-4 (the detection
    files keep four decimals): a detector of another score scale, its ranking kept. (1, 1):
    the scores as drawn."""
    blur_episode_rate: tuple[float, float] = (0.0, 0.0)
    """(camera still, camera fast): the chance a frame-level blur episode starts in a frame
    (:mod:`~uavdt_refine.synth.blur`: most objects of the frame undetected together, the
    survivors stretched along the motion and scoring lower). (0, 0): never."""
    blur_speed: float = 4.0
    """Scene speed (px a frame, the mean displacement of image points) halfway between a
    still and a fast camera for the blur episodes' rate and length."""
    blur_speed_scale: float = 1.0
    """Spread (px a frame) of the sigmoid from a still to a fast camera."""
    blur_frames: tuple[float, float] = (3.0, 15.0)
    """(camera still, camera fast): mean length in frames of a blur episode."""
    blur_keep: float = 0.6
    """Chance a large object is still detected in a blurred frame (times a sigmoid of its
    size about ``blur_size_mid`` px, spread ``blur_size_scale``: small objects are lost)."""
    blur_size_mid: float = 32.0
    blur_size_scale: float = 8.0
    blur_streak: float = 1.0
    """Frames of the scene's motion a blurred box is stretched by along that motion."""
    blur_score: float = 0.7
    """Factor on the score of a box detected in a blurred frame."""

    def __post_init__(self) -> None:
        require_fractions(self, (
            "recall_max",
            "recall_visibility_mid",
            "score_floor",
            "score_max",
            "visibility_weight",
            "category_confusion",
            "source_fire_rate",
            "double_box_rate",
            "blur_keep",
            "blur_score",
        ))
        require(all(0.0 <= rate <= 1.0 for rate in self.blur_episode_rate),
                f"blur_episode_rate must be two chances in [0, 1], got {self.blur_episode_rate!r}")
        require(min(self.blur_frames) >= 1.0,
                f"blur_frames must be mean lengths >= 1 frame, got {self.blur_frames!r}")
        for name in ("blur_speed_scale", "blur_size_scale"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        require(self.blur_streak >= 0, f"blur_streak must be >= 0, got {self.blur_streak!r}")
        for name in ("recall_size_scale", "recall_visibility_scale", "score_size_scale"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in (
            "score_track_sd",
            "score_frame_sd",
            "centre_noise",
            "size_noise",
            "false_positives_per_frame",
        ):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)!r}")
        require(
            self.mean_miss_run >= 1.0,
            f"mean_miss_run must be >= 1 frame, got {self.mean_miss_run!r}",
        )
        require(self.score_floor <= self.score_max, "score_floor must not exceed score_max")
        require(min(self.false_positive_score) > 0, "false_positive_score parameters must be > 0")
        require(
            isinstance(self.false_sources, int) and self.false_sources >= 0,
            "false_sources must be an integer >= 0",
        )
        require(
            self.source_frames[0] >= 1 and self.source_frames[0] <= self.source_frames[1],
            f"source_frames must be (min, max) with 1 <= min <= max, got {self.source_frames!r}",
        )
        require(self.source_edge_margin >= 0, "source_edge_margin must be >= 0")
        factors = [*self.box_scale, *(f for entry in self.box_category_scale for f in entry[1:])]
        require(min(factors) > 0, f"box_scale and box_category_scale factors must be > 0, got "
                f"{self.box_scale!r} and {self.box_category_scale!r}")
        require(self.score_squash[0] > 0 and self.score_squash[1] > 0
                and self.score_squash[0] <= 1.0,
                f"score_squash must be (factor, power) with 0 < factor <= 1 and power > 0, "
                f"got {self.score_squash!r}")
        require(self.box_padding >= 0, f"box_padding must be >= 0, got {self.box_padding!r}")
        require(
            0.0 <= self.source_score[0] <= self.source_score[1] <= 1.0,
            f"source_score must be (min, max) within [0, 1], got {self.source_score!r}",
        )

    def replace(self, **changes) -> DetectionConfig:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return DetectionConfig(**values)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _markov_on(
    frames: np.ndarray,
    tracks: np.ndarray,
    stationary: np.ndarray,
    mean_off: float,
    uniforms: np.ndarray,
) -> np.ndarray:
    """Bursty on/off states for rows sorted by (track, frame).

    Each track is a two-state Markov chain whose per-row stationary probability of being on is
    ``stationary``: P(off -> on) = 1 / mean_off, P(on -> off) = P(off -> on) * (1 - p) / p. A
    track's first row, and a row after a gap in its frames, start from the stationary draw.
    """
    on = np.zeros(len(frames), dtype=bool)
    if len(frames) == 0:
        return on
    p = np.clip(stationary, 1e-6, 1.0)
    wake = 1.0 / mean_off
    sleep = np.minimum(wake * (1 - p) / p, 1.0)
    restart = np.ones(len(frames), dtype=bool)
    restart[1:] = (tracks[1:] != tracks[:-1]) | (frames[1:] != frames[:-1] + 1)
    # Walk the rows by their step within the run, all runs at once.
    run_start = np.maximum.accumulate(np.where(restart, np.arange(len(frames)), 0))
    step = np.arange(len(frames)) - run_start
    order = np.argsort(step, kind="stable")
    boundaries = np.searchsorted(step[order], np.arange(step.max() + 2))
    first = order[boundaries[0] : boundaries[1]]
    on[first] = uniforms[first] < p[first]
    for k in range(1, step.max() + 1):
        rows = order[boundaries[k] : boundaries[k + 1]]
        previous = on[rows - 1]
        on[rows] = np.where(previous, uniforms[rows] >= sleep[rows], uniforms[rows] < wake)
    return on


def camera_motion_array(camera_motion, frames: int) -> np.ndarray:
    """Normalise a camera motion given as None (static), an (F, 2, 3) array, or a table with
    columns frame, a00, a01, a02, a10, a11, a12 into an array of shape (frames, 2, 3)."""
    out = np.tile(np.array([[1.0, 0, 0], [0, 1.0, 0]]), (frames, 1, 1))
    if camera_motion is None:
        return out
    if isinstance(camera_motion, pd.DataFrame):
        table = camera_motion
        values = (
            table[["a00", "a01", "a02", "a10", "a11", "a12"]]
            .to_numpy(dtype=np.float64)
            .reshape(-1, 2, 3)
        )
        index = table["frame"].to_numpy(dtype=np.int64) - 1
        ok = (index >= 0) & (index < frames)
        out[index[ok]] = values[ok]
        out[0] = np.array([[1.0, 0, 0], [0, 1.0, 0]])
        return out
    array = np.asarray(camera_motion, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (2, 3):
        raise ValueError(f"camera_motion must have shape (frames, 2, 3), got {array.shape}")
    count = min(len(array), frames)
    out[:count] = array[:count]
    return out


def scene_motion_from_tracks(truth: pd.DataFrame, frames: int | None = None) -> np.ndarray:
    """A translation-only camera motion (frames, 2, 3) estimated from boxes without images.

    For each frame k, the median displacement of the box centres of ids present in frames k-1
    and k. Vehicles' own motion biases it, but where traffic goes both ways or stands still the
    median follows the scene, which is enough to move world-fixed false sources plausibly.
    """
    frames = int(frames if frames is not None else (truth["frame"].max() if len(truth) else 1))
    motion = camera_motion_array(None, frames)
    if truth.empty:
        return motion
    table = pd.DataFrame(
        {
            "frame": truth["frame"].to_numpy(dtype=np.int64),
            "id": truth["id"].to_numpy(dtype=np.int64),
            "cx": truth["left"].to_numpy(dtype=np.float64)
            + truth["width"].to_numpy(dtype=np.float64) / 2,
            "cy": truth["top"].to_numpy(dtype=np.float64)
            + truth["height"].to_numpy(dtype=np.float64) / 2,
        }
    )
    previous = table.assign(frame=table["frame"] + 1)
    pairs = table.merge(previous, on=["frame", "id"], suffixes=("", "_prev"))
    pairs["dx"] = pairs["cx"] - pairs["cx_prev"]
    pairs["dy"] = pairs["cy"] - pairs["cy_prev"]
    median = pairs.groupby("frame")[["dx", "dy"]].median()
    index = median.index.to_numpy() - 1
    ok = (index >= 1) & (index < frames)
    motion[index[ok], 0, 2] = median["dx"].to_numpy()[ok]
    motion[index[ok], 1, 2] = median["dy"].to_numpy()[ok]
    return motion


def scene_similarity_from_tracks(truth: pd.DataFrame, frames: int | None = None,
                                 max_travel: float = 1.0, min_length: int = 20) -> np.ndarray:
    """The full scene motion (frames, 2, 3) of a sequence without images: zoom, rotation and
    shift, as the ground moves in the image.

    A first fit per frame from every track (:func:`_similarity_steps`); then the tracks that
    stand still in the scene under it (at least ``min_length`` boxes, centres within
    ``max_travel`` median box sizes of each other once the motion is taken out: parked cars,
    waiting trucks) are what the ground does, and the fit is redone on them alone wherever at
    least two of them are in both frames (keeping the first fit's zoom and turn where they
    spread too little to give their own); elsewhere the first fit's step stays. Moving
    traffic, which biases a fit on every track (and :func:`scene_motion_from_tracks`, a
    translation only), is left out where the scene has still objects.

    On the 30 UAVDT train sequences' whole files, a box carried 100 frames along by this
    motion lands 0.73 box sizes from the track's box there at the first quartile (median
    1.84), against 0.84 (2.20) for the translation and 0.93 (2.04) for the scan's
    frame-to-frame similarity (:func:`uavdt_refine.proposals.scene_motion_from_gt`).
    """
    frames = int(frames if frames is not None else (truth["frame"].max() if len(truth) else 1))
    step = _similarity_steps(truth, frames)
    if len(truth) > 1:
        reference = cumulative_motion(_steps_as_motion(step, frames))
        to_reference = np.linalg.inv(reference)[:, :2, :]
        frame = np.clip(truth["frame"].to_numpy(dtype=np.int64) - 1, 0, frames - 1)
        box = truth[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
        centre = apply_affine(to_reference[frame], box[:, :2] + box[:, 2:] / 2)
        per_track = pd.DataFrame({
            "id": truth["id"].to_numpy(), "x": centre[:, 0], "y": centre[:, 1],
            "size": np.sqrt(np.maximum(box[:, 2] * box[:, 3], 1.0)),
        }).groupby("id").agg(x_low=("x", "min"), x_high=("x", "max"), y_low=("y", "min"),
                             y_high=("y", "max"), size=("size", "median"), boxes=("x", "size"))
        travel = np.hypot(per_track["x_high"] - per_track["x_low"],
                          per_track["y_high"] - per_track["y_low"])
        still_ids = per_track.index[(travel <= max_travel * per_track["size"])
                                    & (per_track["boxes"] >= min_length)]
        still = truth[truth["id"].isin(still_ids)]
        ground = _similarity_steps(still, frames, fallback=step[0])
        step = np.where(ground[2].real >= 2, ground, step)
    return _steps_as_motion(step, frames)


def _similarity_steps(truth: pd.DataFrame, frames: int, baseline: int = 15,
                      min_spread: float = 40.0, fallback: np.ndarray | None = None,
                      border: float = 5.0, image_size: tuple[int, int] = (1024, 540),
                      max_zoom_step: float = 0.003) -> np.ndarray:
    """Per-frame similarity steps, frame k - 1 -> k, from the boxes of the tracks:
    (3, frames + 1) complex rows scale, shift and the number of pairs (index = frame k).

    The zoom and turn of a step are the ``baseline``-th root of those of the tracks present
    in frames k - baseline and k: the median ratio of their box sizes (boxes more than
    ``border`` px inside the ``image_size``, UAVDT's) and the angle of the least-squares
    rotation of their centres, where they spread over at least ``min_spread`` px (root mean
    square from their mean; else ``fallback``'s, or none). Over many frames the scene moves
    far more than the annotation jitters, which a frame-to-frame fit would chain into a
    drift; the spread of the centres would read traffic that drives apart as a zoom. The
    zoom is held within ``max_zoom_step`` (log) a frame, a drone climbing or sinking about
    4 m/s at 50 m and 30 frames/s: in UAVDT's oblique views the vehicles driving towards the
    camera grow on their own (on the train GT, unbounded, it chains to 10-25x within a
    sequence). The shift
    is then the mean displacement of the centres from frame k - 1 to k, once that zoom and
    turn are out, over those within 1 px of the median one (:func:`scene_motion_from_tracks`
    takes the median). The baseline fit is done twice, the
    second time without the boxes that disagree most (vehicles moving on their own).
    """
    out = np.zeros((3, frames + 1), dtype=np.complex128)
    out[0] = 1.0
    if len(truth) < 2:
        return out
    box = truth[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    table = pd.DataFrame({
        "frame": truth["frame"].to_numpy(dtype=np.int64),
        "id": truth["id"].to_numpy(dtype=np.int64),
        "z": box[:, 0] + box[:, 2] / 2 + 1j * (box[:, 1] + box[:, 3] / 2),
        # log size, NaN for a box the image edge cuts (it shrinks on its own)
        "size": np.where((box[:, 0] > border) & (box[:, 1] > border)
                         & (box[:, 0] + box[:, 2] < image_size[0] - border)
                         & (box[:, 1] + box[:, 3] < image_size[1] - border),
                         0.5 * np.log(np.maximum(box[:, 2] * box[:, 3], 1.0)), np.nan),
    })
    table = table[table["frame"] <= frames]

    def pairs(lag: int) -> pd.DataFrame:
        return table.merge(table.assign(frame=table["frame"] + lag), on=["frame", "id"],
                           suffixes=("", "_before"))

    joined = pairs(baseline)
    k, before, after = (joined["frame"].to_numpy(), joined["z_before"].to_numpy(),
                        joined["z"].to_numpy())
    growth = (joined["size"] - joined["size_before"]).to_numpy()
    weight = np.ones(len(k))
    linear = np.ones(frames + 1, dtype=np.complex128)
    for _ in range(2):
        total = np.bincount(k, weight, frames + 1)
        safe = np.maximum(total, 1e-12)
        mean_before = (np.bincount(k, weight * before.real, frames + 1)
                       + 1j * np.bincount(k, weight * before.imag, frames + 1)) / safe
        mean_after = (np.bincount(k, weight * after.real, frames + 1)
                      + 1j * np.bincount(k, weight * after.imag, frames + 1)) / safe
        b, a = before - mean_before[k], after - mean_after[k]
        cross = weight * np.conj(b) * a
        cross = np.bincount(k, cross.real, frames + 1) + 1j * np.bincount(k, cross.imag,
                                                                          frames + 1)
        energy_before = np.bincount(k, weight * np.abs(b) ** 2, frames + 1)
        fit = (total >= 2) & (np.sqrt(energy_before / safe) >= min_spread)
        sized = (weight > 0) & ~np.isnan(growth)
        zoom = np.zeros(frames + 1)
        if sized.any():
            by_frame = pd.Series(growth[sized]).groupby(k[sized]).median()
            zoom[by_frame.index.to_numpy()] = by_frame.to_numpy()
        zoom = np.clip(zoom, -baseline * max_zoom_step, baseline * max_zoom_step)
        linear = np.where(fit, np.exp(zoom + 1j * np.angle(cross)), 1.0 + 0j)
        shift = mean_after - linear * mean_before
        residual = np.abs(after - (linear[k] * before + shift[k]))
        median = pd.Series(residual).groupby(k).median().reindex(k).to_numpy()
        weight = (residual <= np.maximum(3.0 * median, 2.0)).astype(np.float64)
    # The window k - baseline .. k gives the steps around its middle; steps near a window
    # that has no fit (the sequence's first frames, a gap) take the nearest window's.
    rooted = np.log(linear) / baseline
    centred = pd.DataFrame({"zoom": np.where(fit, rooted.real, np.nan),
                            "turn": np.where(fit, rooted.imag, np.nan)}).shift(-(baseline // 2))
    centred = centred.ffill(limit=baseline).bfill(limit=baseline)
    known = centred["zoom"].notna().to_numpy()
    step_scale = np.where(
        known, np.exp(centred["zoom"].fillna(0.0).to_numpy()
                      + 1j * centred["turn"].fillna(0.0).to_numpy()),
        1.0 + 0j if fallback is None else fallback)
    joined = pairs(1)
    k = joined["frame"].to_numpy()
    moved = joined["z"].to_numpy() - step_scale[k] * joined["z_before"].to_numpy()
    moved_by = pd.DataFrame({"k": k, "x": moved.real, "y": moved.imag}).groupby("k")
    median = moved_by[["x", "y"]].transform("median")
    # The mean of the displacements within 1 px of the median: boxes in whole pixels move in
    # whole pixels, and a median of those would round a 1.2 px step to 1 px, every frame.
    near = (np.abs(moved - (median["x"].to_numpy() + 1j * median["y"].to_numpy())) <= 1.0
            ).astype(np.float64)
    count = np.bincount(k, near, frames + 1)
    mean = (np.bincount(k, near * moved.real, frames + 1)
            + 1j * np.bincount(k, near * moved.imag, frames + 1)) / np.maximum(count, 1e-12)
    out[0] = step_scale
    out[1] = np.where(count > 0, mean, 0.0)
    out[2] = np.bincount(k, minlength=frames + 1)[: frames + 1]
    out[0, :2], out[1, :2] = 1.0, 0.0
    return out


def _steps_as_motion(step: np.ndarray, frames: int) -> np.ndarray:
    """(frames, 2, 3) camera motion from :func:`_similarity_steps` rows (entry k - 1 is the
    step of frame k; entry 0 the identity)."""
    motion = camera_motion_array(None, frames)
    scale, shift = step[0, 2: frames + 1], step[1, 2: frames + 1]
    motion[1:, 0, 0], motion[1:, 0, 1], motion[1:, 0, 2] = scale.real, -scale.imag, shift.real
    motion[1:, 1, 0], motion[1:, 1, 1], motion[1:, 1, 2] = scale.imag, scale.real, shift.imag
    return motion


def simulate_detections(
    truth: pd.DataFrame,
    config: DetectionConfig | None = None,
    seed: int = 0,
    image_size: tuple[int, int] = (1024, 540),
    camera_motion=None,
    *,
    frames: int | None = None,
    false_source_boxes: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Simulated detector output for ``truth``.

    ``truth``: columns frame, id, left, top, width, height, category and optionally visibility
    (0..1, default 1). ``camera_motion``: see :func:`camera_motion_array`; it moves the
    persistent false sources with the scene (None keeps them static). ``frames``: the sequence
    length (default: the last truth frame). ``false_source_boxes`` (frame, decoy, left, top,
    width, height), when given, are the places the false sources sit at (e.g. decoys painted in
    rendered images) instead of places chosen here.

    Returns a table frame, left, top, width, height, score, category, source sorted by frame and
    descending score; ``source`` is the true id, -1 for a random false positive and -2, -3, ...
    for the persistent false sources (one value per source). Boxes are clipped to the image and
    rounded to 0.01 px, scores to 1e-4, as in the UAVDT detection files.
    """
    config = config or DetectionConfig()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDE7]))
    width, height = image_size
    frames = int(frames if frames is not None else (truth["frame"].max() if len(truth) else 1))
    true_detections = _true_detections(truth, config, rng)
    random_false = _random_false_positives(truth, config, rng, image_size, frames)
    sources = (_decoy_sources(false_source_boxes, config, rng) if false_source_boxes is not None
               else _scene_sources(truth, config, rng, image_size, frames, camera_motion))
    if any(config.blur_episode_rate):
        # Their own random stream: the draws above stay those of a detector without blur.
        true_detections, sources = _with_blur(true_detections, sources, config, seed,
                                              image_size, frames, camera_motion)
    parts = [true_detections, random_false, sources]
    if config.double_box_rate > 0:
        # Their own random stream: the draws above stay those of a detector without them.
        parts.append(_double_boxes(
            truth, true_detections, config,
            np.random.default_rng(np.random.SeedSequence([int(seed), 0xDB1]))))
    table = (
        pd.concat([p for p in parts if len(p)], ignore_index=True)
        if any(len(p) for p in parts)
        else parts[0]
    )
    if _has_box_convention(config):
        table = _in_box_convention(table, config)
    left = np.clip(table["left"].to_numpy(), 0, width - 1)
    top = np.clip(table["top"].to_numpy(), 0, height - 1)
    right = np.clip(table["left"].to_numpy() + table["width"].to_numpy(), left + 1, width)
    bottom = np.clip(table["top"].to_numpy() + table["height"].to_numpy(), top + 1, height)
    out = pd.DataFrame(
        {
            "frame": table["frame"].to_numpy(dtype=np.int32),
            "left": np.round(left, 2),
            "top": np.round(top, 2),
            "width": np.round(right - left, 2),
            "height": np.round(bottom - top, 2),
            "score": _reported_scores(table["score"].to_numpy(), config),
            "category": table["category"].to_numpy(dtype=np.int16),
            "source": table["source"].to_numpy(dtype=np.int64),
        }
    )
    keep = (
        (out["frame"] >= 1) & (out["frame"] <= frames) & (out["width"] >= 1) & (out["height"] >= 1)
    )
    out = out[keep.to_numpy()]
    order = np.lexsort(
        (out["source"].to_numpy(), -out["score"].to_numpy(), out["frame"].to_numpy())
    )
    return out.iloc[order].reset_index(drop=True)


def _with_blur(true_detections, sources, config: DetectionConfig, seed: int, image_size,
               frames: int, camera_motion) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The true detections and the persistent false sources (things in the scene, which
    blur with it) through the blur episodes of :mod:`~uavdt_refine.synth.blur`."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xB1A]))
    motion = camera_motion_array(camera_motion, frames)
    blurred = blur_episodes(motion, config, image_size, rng)
    return (blurred_detections(true_detections, blurred, motion, config, rng),
            blurred_detections(sources, blurred, motion, config, rng))


def _reported_scores(score: np.ndarray, config: DetectionConfig) -> np.ndarray:
    """Scores as the detection files hold them: clipped to 0.01-0.99, squashed onto the
    detector's scale (``score_squash``), rounded to 1e-4."""
    score = np.clip(score, 0.01, 0.99)
    if config.score_squash != (1.0, 1.0):
        factor, power = config.score_squash
        score = np.maximum(factor * score ** power, 1e-4)
    return np.round(score, 4)


def _detection_frame(frame, left, top, width, height, score, category, source) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "frame": frame,
            "left": left,
            "top": top,
            "width": width,
            "height": height,
            "score": score,
            "category": category,
            "source": source,
        }
    )


def _true_detections(truth, config: DetectionConfig, rng) -> pd.DataFrame:
    table = truth.sort_values(["id", "frame"], kind="stable")
    count = len(table)
    uniforms = rng.random((count, 3))
    normals = rng.standard_normal((count, 5))
    if count == 0:
        return _detection_frame(*([np.zeros(0)] * 8))
    frames = table["frame"].to_numpy(dtype=np.int64)
    ids = table["id"].to_numpy(dtype=np.int64)
    box = table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    visibility = (
        table["visibility"].to_numpy(dtype=np.float64) if "visibility" in table else np.ones(count)
    )
    category = (
        table["category"].to_numpy(dtype=np.int64)
        if "category" in table
        else np.ones(count, dtype=np.int64)
    )
    size = np.sqrt(np.maximum(box[:, 2] * box[:, 3], 0.0))
    recall = (
        config.recall_max
        * _sigmoid((size - config.recall_size_mid) / config.recall_size_scale)
        * _sigmoid((visibility - config.recall_visibility_mid) / config.recall_visibility_scale)
    )
    on = _markov_on(frames, ids, recall, config.mean_miss_run, uniforms[:, 0])

    _, track_index = np.unique(ids, return_inverse=True)
    track_offset = rng.standard_normal(track_index.max() + 1)[track_index] * config.score_track_sd
    quality = config.score_floor + (config.score_max - config.score_floor) * _sigmoid(
        (size - config.score_size_mid) / config.score_size_scale
    )
    quality *= 1.0 - config.visibility_weight + config.visibility_weight * visibility
    score = quality + track_offset + normals[:, 0] * config.score_frame_sd

    centre = box[:, :2] + box[:, 2:] / 2 + normals[:, 1:3] * config.centre_noise * size[:, None]
    dims = box[:, 2:] * np.exp(normals[:, 3:5] * config.size_noise)
    confused = uniforms[:, 1] < config.category_confusion
    shifted = (category + (uniforms[:, 2] < 0.5)) % 3 + 1  # one of the two other categories
    category = np.where(confused & np.isin(category, CATEGORIES), shifted, category)
    return _centred_detections(frames, centre, dims, score, category, ids, on)


def _has_box_convention(config: DetectionConfig) -> bool:
    return (config.box_scale != (1.0, 1.0) or config.box_padding != 0.0
            or config.box_shift != (0.0, 0.0) or bool(config.box_category_scale))


def _in_box_convention(table: pd.DataFrame, config: DetectionConfig) -> pd.DataFrame:
    """Every detected box (true, false or double) drawn in the detector's box convention
    (``box_scale``, ``box_category_scale`` by the reported category, ``box_padding``,
    ``box_shift``), about its centre."""
    dims = table[["width", "height"]].to_numpy(dtype=np.float64)
    scale = np.tile(np.asarray(config.box_scale, dtype=np.float64), (len(dims), 1))
    category = table["category"].to_numpy()
    for chosen, width_factor, height_factor in config.box_category_scale:
        scale[category == chosen] *= (width_factor, height_factor)
    centre = (table[["left", "top"]].to_numpy(dtype=np.float64) + dims / 2
              + np.asarray(config.box_shift, dtype=np.float64) * dims)
    drawn = dims * scale + 2.0 * config.box_padding
    return table.assign(left=centre[:, 0] - drawn[:, 0] / 2, top=centre[:, 1] - drawn[:, 1] / 2,
                        width=drawn[:, 0], height=drawn[:, 1])


def _centred_detections(frame, centre, dims, score, category, source, keep) -> pd.DataFrame:
    """The detection table of the rows in ``keep``, from box centres and sizes."""
    left_top = centre - dims / 2
    return _detection_frame(frame[keep], left_top[keep, 0], left_top[keep, 1], dims[keep, 0],
                            dims[keep, 1], score[keep], category[keep], source[keep])


def _size_model(truth) -> tuple[float, float, float]:
    """Median log size, its spread and median log aspect of the truth boxes (car-like default)."""
    if len(truth) == 0:
        return math.log(20.0), 0.3, 0.0
    w = np.maximum(truth["width"].to_numpy(dtype=np.float64), 1.0)
    h = np.maximum(truth["height"].to_numpy(dtype=np.float64), 1.0)
    log_size = 0.5 * np.log(w * h)
    return (
        float(np.median(log_size)),
        float(max(np.std(log_size), 0.1)),
        float(np.median(np.log(w / h))),
    )


def _random_false_positives(
    truth, config: DetectionConfig, rng, image_size, frames: int
) -> pd.DataFrame:
    width, height = image_size
    counts = rng.poisson(config.false_positives_per_frame, frames)
    total = int(counts.sum())
    frame = np.repeat(np.arange(1, frames + 1), counts)
    log_size, spread, aspect = _size_model(truth)
    size = np.exp(log_size + spread * rng.standard_normal(total))
    ratio = np.exp(aspect + 0.3 * rng.standard_normal(total))
    w, h = size * np.sqrt(ratio), size / np.sqrt(ratio)
    left = rng.uniform(0, 1, total) * np.maximum(width - w, 1)
    top = rng.uniform(0, 1, total) * np.maximum(height - h, 1)
    score = rng.beta(*config.false_positive_score, total)
    category = rng.choice(CATEGORIES, total, p=[0.85, 0.1, 0.05])
    return _detection_frame(frame, left, top, w, h, score, category, np.full(total, -1))


def _fire_sources(frame, source, config: DetectionConfig, rng, base_boxes) -> pd.DataFrame:
    """Bursty firing with per-source scores for source rows sorted by (source, frame)."""
    count = len(frame)
    on = _markov_on(frame, source, np.full(count, config.source_fire_rate), 3.0, rng.random(count))
    sources, index = np.unique(source, return_inverse=True)
    mean_score = rng.uniform(*config.source_score, len(sources))[index]
    score = mean_score + 0.05 * rng.standard_normal(count)
    size = np.sqrt(np.maximum(base_boxes[:, 2] * base_boxes[:, 3], 1.0))
    jitter = rng.standard_normal((count, 4)) * np.array([0.02, 0.02, 0.03, 0.03])
    centre = base_boxes[:, :2] + base_boxes[:, 2:] / 2 + jitter[:, :2] * size[:, None]
    dims = base_boxes[:, 2:] * np.exp(jitter[:, 2:])
    category = np.ones(count, dtype=np.int64)
    return _centred_detections(frame, centre, dims, score, category, source, on)


def _lifetimes(
    run_start: np.ndarray, run_length: np.ndarray, config: DetectionConfig, rng
) -> tuple[np.ndarray, np.ndarray]:
    """A window of each source's in-view run: source_frames long, or the whole run if shorter."""
    low, high = config.source_frames
    duration = np.minimum(rng.integers(low, high + 1, len(run_length)), run_length)
    offset = (rng.random(len(run_length)) * (run_length - duration + 1)).astype(np.int64)
    return run_start + offset, duration


def _longest_runs(inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of the longest run of True in each column of (frames, N)."""
    frames, count = inside.shape
    padded = np.vstack([np.zeros((1, count), bool), inside, np.zeros((1, count), bool)]).astype(
        np.int8
    )
    change = np.diff(padded, axis=0)
    starts_out, lengths_out = np.zeros(count, dtype=np.int64), np.zeros(count, dtype=np.int64)
    for column in range(count):
        starts = np.flatnonzero(change[:, column] == 1)
        ends = np.flatnonzero(change[:, column] == -1)
        if len(starts):
            best = int(np.argmax(ends - starts))
            starts_out[column], lengths_out[column] = starts[best], ends[best] - starts[best]
    return starts_out, lengths_out


def _scene_sources(
    truth, config: DetectionConfig, rng, image_size, frames: int, camera_motion
) -> pd.DataFrame:
    if config.false_sources == 0:
        return _detection_frame(*([np.zeros(0)] * 8))
    width, height = image_size
    motion = cumulative_motion(camera_motion_array(camera_motion, frames))  # frame 1 -> frame k
    candidates = 30 * config.false_sources
    anchor = rng.integers(0, frames, candidates)
    points = rng.uniform(
        [0.05 * width, 0.05 * height], [0.95 * width, 0.95 * height], (candidates, 2)
    )
    to_first = np.linalg.inv(motion[anchor])[:, :2, :]
    first = apply_affine(to_first, points)
    tracks = apply_affine(motion[:, None, :2, :], first[None])  # (frames, candidates, 2)
    margin = config.source_edge_margin
    inside = (
        (tracks[..., 0] > margin)
        & (tracks[..., 0] < width - margin)
        & (tracks[..., 1] > margin)
        & (tracks[..., 1] < height - margin)
    )
    run_start, run_length = _longest_runs(inside)
    if config.source_starts_in_view:
        # Any place in view long enough, each firing strictly inside its run in view.
        fits = np.flatnonzero(run_length >= config.source_frames[0] + 2)
        chosen = rng.permutation(fits)[: config.false_sources]
        start, duration = _lifetimes(run_start[chosen] + 1, run_length[chosen] - 2, config, rng)
    else:
        chosen = np.argsort(-run_length, kind="stable")[: config.false_sources]
        chosen = chosen[run_length[chosen] > 0]
        start, duration = _lifetimes(run_start[chosen], run_length[chosen], config, rng)
    log_size, spread, aspect = _size_model(truth)
    size = np.exp(log_size + 0.5 * spread * rng.standard_normal(len(chosen)))
    ratio = np.exp(aspect + 0.2 * rng.standard_normal(len(chosen)))
    scale = np.sqrt(np.abs(np.linalg.det(motion[:, :2, :2])))  # zoom relative to frame 1
    frame_parts, source_parts, box_parts = [], [], []
    for number, (index, begin, length) in enumerate(zip(chosen, start, duration, strict=True)):
        span = np.arange(begin, begin + length)
        centre = tracks[span, index]
        w = size[number] * np.sqrt(ratio[number]) * scale[span] / scale[anchor[index]]
        h = size[number] / np.sqrt(ratio[number]) * scale[span] / scale[anchor[index]]
        frame_parts.append(span + 1)
        source_parts.append(np.full(length, -2 - number))
        box_parts.append(np.stack([centre[:, 0] - w / 2, centre[:, 1] - h / 2, w, h], -1))
    if not frame_parts:
        return _detection_frame(*([np.zeros(0)] * 8))
    return _fire_sources(
        np.concatenate(frame_parts),
        np.concatenate(source_parts),
        config,
        rng,
        np.concatenate(box_parts),
    )


def _double_boxes(truth, detections: pd.DataFrame, config: DetectionConfig, rng
                  ) -> pd.DataFrame:
    """Second boxes for the detected big vehicles: for a ``double_box_rate`` share of their
    detected frames (bursts, mean 10 frames apart), either a part of the vehicle (45-70% of its
    longer side, at one end: a cab, a trailer, half a bus) or the whole box shifted by 25-45% of
    its size, scoring 0.6-1.0 times the detection's score. What a detector without good
    suppression does on trucks and buses, which it saw rarely in training."""
    category = truth.drop_duplicates("id").set_index("id")["category"] if "category" in truth \
        else pd.Series(dtype=np.int64)
    source = detections["source"].to_numpy(dtype=np.int64)
    big = np.isin(category.reindex(source).fillna(-1).to_numpy(dtype=np.int64),
                  config.double_box_categories)
    rows = detections[big].sort_values(["source", "frame"], kind="stable")
    count = len(rows)
    if count == 0:
        return _detection_frame(*([np.zeros(0)] * 8))
    frame = rows["frame"].to_numpy(dtype=np.int64)
    ident = rows["source"].to_numpy(dtype=np.int64)
    on = _markov_on(frame, ident, np.full(count, config.double_box_rate), 10.0, rng.random(count))
    box = rows[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    centre, dims = box[:, :2] + box[:, 2:] / 2, box[:, 2:].copy()
    partial = rng.random(count) < 0.5
    share = rng.uniform(0.45, 0.7, count)
    side = np.where(rng.random(count) < 0.5, -1.0, 1.0)
    along_x = dims[:, 0] >= dims[:, 1]
    axis = np.where(along_x, 0, 1)
    part = dims.copy()
    part[np.arange(count), axis] *= share
    part_centre = centre.copy()
    part_centre[np.arange(count), axis] += side * (dims[np.arange(count), axis]
                                                   - part[np.arange(count), axis]) / 2
    angle = rng.uniform(0, 2 * np.pi, count)
    offset = rng.uniform(0.25, 0.45, count)[:, None] * dims * np.column_stack(
        [np.cos(angle), np.sin(angle)])
    centre = np.where(partial[:, None], part_centre, centre + offset)
    dims = np.where(partial[:, None], part, dims)
    score = rows["score"].to_numpy(dtype=np.float64) * rng.uniform(0.6, 1.0, count)
    category = rows["category"].to_numpy(dtype=np.int64)
    return _centred_detections(frame, centre, dims, score, category, ident, on)


def _decoy_sources(boxes: pd.DataFrame, config: DetectionConfig, rng) -> pd.DataFrame:
    if config.false_sources == 0 or boxes.empty:
        return _detection_frame(*([np.zeros(0)] * 8))
    table = boxes.sort_values(["decoy", "frame"], kind="stable")
    frame_parts, source_parts, box_parts = [], [], []
    for number, (_, rows) in enumerate(table.groupby("decoy", sort=True)):
        if number >= config.false_sources:
            break
        frames = rows["frame"].to_numpy(dtype=np.int64)
        inside = np.zeros((frames.max() + 2, 1), dtype=bool)
        inside[frames, 0] = True
        run_start, run_length = _longest_runs(inside)
        start, duration = _lifetimes(run_start, run_length, config, rng)
        keep = (frames >= start[0]) & (frames < start[0] + duration[0])
        frame_parts.append(frames[keep])
        source_parts.append(np.full(int(keep.sum()), -2 - number))
        box_parts.append(rows[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)[keep])
    return _fire_sources(
        np.concatenate(frame_parts),
        np.concatenate(source_parts),
        config,
        rng,
        np.concatenate(box_parts),
    )
