"""Datasets with known annotation errors: synthetic UAVDT-layout roots and semi-real ones.

Two builders, one truth format:

- :func:`synthesize_dataset` renders sequences of :mod:`sftrack.synthetic` (images, detections)
  and writes them in the UAVDT layout with annotation errors injected into the published GT.
- :func:`build_semireal` takes real UAVDT ground truth as the truth, injects errors into it and
  simulates detections from it (no images).

Both write ``OUT/truth/`` next to the dataset::

    truth/GT/SEQ_gt*.txt          the clean ground truth (what the published GT should be)
    truth/injected.csv            sequence, kind, frame, id, left, top, width, height
    truth/camera_motion.csv       sequence, frame, a00 .. a12 (image affine frame k-1 -> k)
    truth/detection_sources.csv   sequence, line, source: what each detection line came from
    truth/README.txt              the above, in words

Error kinds (:func:`inject_errors`): ``missing_box``, ``missing_track`` and ``gap`` rows are boxes
of the clean truth that the published GT lacks; ``early_start``, ``late_end`` and
``spurious_track`` rows are boxes of the published GT that the truth lacks. A ``drift`` row is the
true box of a (frame, id) whose published box slid away from the object; its ``drifted`` twin
(same frame and id) is the box the published GT shows instead. So, box for box,
published = clean - (missing_box + missing_track + gap + drift)
                + (early_start + late_end + spurious_track + drifted).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import zlib
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.config import require, require_fractions
from sftrack.io import atomic_write_text
from uavdt_refine.formats import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    Attributes,
    empty_gt,
    gt_columns,
    gt_file_name,
    gt_table_from_values,
    read_gt,
    sort_gt,
    write_attributes,
    write_detections,
    write_gt,
)
from uavdt_refine.layout import (
    ATTRIBUTES_FOLDER,
    DETECTIONS_FOLDER,
    GT_FOLDER,
    IMAGES_FOLDER,
    MOTD_FOLDER,
    check_sequence_name,
    image_file_name,
    open_dataset,
)

DETECTOR_NAME = "synth"
TRUTH_FOLDER = "truth"
REMOVED_KINDS = ("missing_box", "missing_track", "gap")
ADDED_KINDS = ("early_start", "late_end", "spurious_track")
MOVED_KINDS = ("drift", "drifted")
"""A drifted annotation: ``drift`` holds the true box, ``drifted`` the published one. Neither is
in REMOVED_KINDS / ADDED_KINDS: the box is there, only in the wrong place, so it is scored as
its own kind and never as a missing or an extra box."""
INJECTED_KINDS = (
    "missing_box",
    "missing_track",
    "early_start",
    "late_end",
    "spurious_track",
    "gap",
    *MOVED_KINDS,
)
INJECTED_COLUMNS = ("sequence", "kind", "frame", "id", "left", "top", "width", "height")
MOTION_COLUMNS = ("a00", "a01", "a02", "a10", "a11", "a12")


def _check_pair(name: str, value: tuple[int, int], low: int = 1) -> None:
    require(
        len(value) == 2 and low <= value[0] <= value[1],
        f"{name} must be a (min, max) pair with {low} <= min <= max, got {value!r}",
    )


@dataclass(frozen=True)
class InjectionConfig:
    """How many annotation errors of each kind to inject, and how large they are.

    Rates are shares of the sequence's boxes (``missing_box_rate``) or tracks (the others);
    each kind gets at least ``min_each`` events when the sequence has room for them. A track
    carries at most one track-level error (missing_track, early_start, late_end, gap), so the
    kinds never blur into each other; missing boxes avoid tracks that lost other boxes, and drift
    stretches take only tracks no other error touches.
    """

    missing_box_rate: float = 0.01
    missing_box_run: tuple[int, int] = (1, 3)
    """Length in frames of one run of missing boxes."""
    missing_track_rate: float = 0.03
    early_start_rate: float = 0.05
    late_end_rate: float = 0.05
    extension: tuple[int, int] = (5, 40)
    """Frames an early start or late end adds: the track's motion extrapolated while the box
    stays in view, then held still (see ``_extension``)."""
    spurious_track_rate: float = 0.03
    spurious_length: tuple[int, int] = (10, 60)
    gap_rate: float = 0.05
    gap_length: tuple[int, int] = (5, 20)
    drift_rate: float = 0.05
    """Share of tracks with one drift stretch: the annotated box slides away from the object and
    back, like a box interpolated between keyframes that lags a turning vehicle."""
    drift_length: tuple[int, int] = (8, 40)
    """Frames of one drift stretch. It lies inside the track, clear of its first and last three
    boxes."""
    drift_peak: tuple[float, float] = (0.6, 1.5)
    """Largest offset of a drift stretch, in box widths (x) and heights (y) along a random
    direction. From 0.6 on, the worst box overlaps the true one by IoU < 0.3."""
    min_each: int = 1
    min_track_length: int = 20
    """Tracks with fewer boxes are left alone by the track-level errors."""
    min_inside: float = 0.5
    """Share of an extrapolated box that must lie inside the image; beyond it the box holds."""

    def __post_init__(self) -> None:
        require_fractions(self, (
            "missing_box_rate",
            "missing_track_rate",
            "early_start_rate",
            "late_end_rate",
            "spurious_track_rate",
            "gap_rate",
            "drift_rate",
            "min_inside",
        ))
        for name in ("missing_box_run", "extension", "spurious_length", "gap_length",
                     "drift_length"):
            _check_pair(name, getattr(self, name))
        require(
            len(self.drift_peak) == 2 and 0 < self.drift_peak[0] <= self.drift_peak[1],
            f"drift_peak must be a (min, max) pair with 0 < min <= max, got {self.drift_peak!r}",
        )
        require(
            isinstance(self.min_each, int) and self.min_each >= 0,
            f"min_each must be an integer >= 0, got {self.min_each!r}",
        )
        require(
            self.min_track_length >= 3,
            f"min_track_length must be >= 3, got {self.min_track_length!r}",
        )


def _sequence_rng(seed: int, sequence: str, salt: int) -> np.random.Generator:
    return np.random.default_rng(
        np.random.SeedSequence([int(seed), zlib.crc32(sequence.encode()), salt])
    )


def _kind_of_table(table: pd.DataFrame) -> str:
    return "whole" if "out_of_view" in table.columns else "gt"


def _inside_share(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    width, height = image_size
    x1, y1 = np.clip(boxes[:, 0], 0, width), np.clip(boxes[:, 1], 0, height)
    x2 = np.clip(boxes[:, 0] + boxes[:, 2], 0, width)
    y2 = np.clip(boxes[:, 1] + boxes[:, 3], 0, height)
    area = np.maximum(boxes[:, 2] * boxes[:, 3], 1e-9)
    return (x2 - x1) * (y2 - y1) / area


def _clip_boxes(boxes: np.ndarray, image_size: tuple[int, int], integral: bool) -> np.ndarray:
    width, height = image_size
    x1, y1 = np.clip(boxes[:, 0], 0, width), np.clip(boxes[:, 1], 0, height)
    x2 = np.clip(boxes[:, 0] + boxes[:, 2], 0, width)
    y2 = np.clip(boxes[:, 1] + boxes[:, 3], 0, height)
    if integral:
        x1, y1, x2, y2 = np.round(x1), np.round(y1), np.round(x2), np.round(y2)
    return np.stack([x1, y1, np.maximum(x2 - x1, 1), np.maximum(y2 - y1, 1)], -1)


def _extension(
    track: pd.DataFrame,
    backwards: bool,
    length: int,
    frame_count: int,
    image_size: tuple[int, int],
    min_inside: float,
    integral: bool,
    minimum: int = 1,
) -> np.ndarray | None:
    """Boxes (frame, left, top, width, height) continuing a track past its start or end.

    The box follows the track's motion (a line fitted to its first or last five boxes) while at
    least ``min_inside`` of it stays in the image, then holds still, the way an annotator drags
    a box to the border and keeps it there. At most ``length`` frames (fewer where the sequence
    begins or ends), None if fewer than ``minimum`` are available.
    """
    rows = track.iloc[:5] if backwards else track.iloc[-5:]
    frames = rows["frame"].to_numpy(dtype=np.float64)
    boxes = rows[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    if len(frames) >= 2 and np.ptp(frames) > 0:
        velocity = np.polyfit(frames - frames.mean(), boxes[:, :2], 1)[0]
    else:
        velocity = np.zeros(2)
    anchor_frame = frames[0] if backwards else frames[-1]
    anchor = boxes[0] if backwards else boxes[-1]
    # Shorten to the frames the sequence has; None if not even ``minimum`` remain.
    room = int(anchor_frame - 1) if backwards else int(frame_count - anchor_frame)
    length = min(length, room)
    if length < minimum:
        return None
    steps = np.arange(1, length + 1)
    new_frames = anchor_frame - steps if backwards else anchor_frame + steps
    extended = np.tile(anchor, (length, 1))
    extended[:, :2] += velocity[None] * (new_frames - anchor_frame)[:, None]
    inside = _inside_share(extended, image_size) >= min_inside
    moving = int(np.argmin(inside)) if not inside.all() else length
    # Hold the last position that was still inside (or the anchor box itself).
    extended[moving:] = extended[moving - 1] if moving else anchor
    out = np.column_stack([new_frames, _clip_boxes(extended, image_size, integral)])
    return out[::-1] if backwards else out


def _added_rows(
    kind: str,
    frames: np.ndarray,
    track_id: int,
    boxes: np.ndarray,
    attributes: tuple[int, int, int],
) -> pd.DataFrame:
    count = len(frames)
    names = gt_columns(kind)
    data = {"frame": frames.astype(np.int32), "id": np.full(count, track_id, dtype=np.int32)}
    for offset, name in enumerate(("left", "top", "width", "height")):
        data[name] = boxes[:, offset].astype(np.float64)
    for name, value in zip(names[6:], attributes, strict=True):
        data[name] = np.full(count, value, dtype=np.int16)
    return pd.DataFrame(data)


def _attributes_for(kind: str, category: int) -> tuple[int, int, int]:
    return (1, 1, int(category)) if kind == "whole" else (1, 1, -1)


def inject_errors(
    clean_gt: pd.DataFrame,
    seed: int = 0,
    config: InjectionConfig | None = None,
    *,
    sequence: str = "",
    frame_count: int | None = None,
    image_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT),
    ignore: pd.DataFrame | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Inject annotation errors into one sequence's ground truth.

    ``clean_gt`` is a 'whole' or 'gt' table (see :mod:`uavdt_refine.formats`); real UAVDT GT works
    as well as synthetic GT. ``frame_count`` bounds late ends and spurious tracks (default: the
    last annotated frame). ``ignore`` (an ignore-region table) keeps spurious tracks out of the
    ignore regions, where nobody would notice them.

    Returns ``(published, injected)``: the published table (same kind, sorted like the original
    files by id then frame) and the injected table (``INJECTED_COLUMNS``). Apply the same
    ``injected`` to the sequence's other GT kind with :func:`apply_injection` so gt and whole stay
    consistent. Deterministic for ``(seed, sequence)``.
    """
    config = config or InjectionConfig()
    kind = _kind_of_table(clean_gt)
    rng = _sequence_rng(seed, sequence, 0x1E7)
    clean = sort_gt(clean_gt.reset_index(drop=True))
    if clean.empty:
        return clean, _empty_injected()
    frame_count = int(frame_count if frame_count is not None else clean["frame"].max())
    box_values = clean[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    integral = bool(np.all(box_values == np.round(box_values)))
    ids = clean["id"].to_numpy()
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ends = np.r_[starts[1:], len(clean)]
    lengths = ends - starts
    track_ids = ids[starts]
    categories = (
        clean["category"].to_numpy()[starts] if kind == "whole" else np.ones(len(starts), dtype=int)
    )
    evaluable = (
        (clean["out_of_view"].to_numpy() == 1)
        if kind == "whole"
        else np.ones(len(clean), dtype=bool)
    )

    removed_rows: list[np.ndarray] = []
    injected: list[pd.DataFrame] = []
    added: list[pd.DataFrame] = []

    def record(kind_name: str, frames: np.ndarray, track_id: int, boxes: np.ndarray) -> None:
        injected.append(
            pd.DataFrame(
                {
                    "sequence": sequence,
                    "kind": kind_name,
                    "frame": frames.astype(np.int64),
                    "id": np.full(len(frames), track_id, dtype=np.int64),
                    **{
                        name: boxes[:, i].astype(np.float64)
                        for i, name in enumerate(("left", "top", "width", "height"))
                    },
                }
            )
        )

    def count_for(rate: float, population: int) -> int:
        return max(config.min_each, int(round(rate * population))) if population else 0

    long_tracks = [
        int(t) for t in rng.permutation(np.flatnonzero(lengths >= config.min_track_length))
    ]
    used: set[int] = set()

    def take(count: int, accept: Callable[[int], bool]) -> None:
        taken = 0
        for track in long_tracks:
            if taken >= count:
                return
            if track in used:
                continue
            if accept(track):
                used.add(track)
                taken += 1

    def remove(kind_name: str, track: int, rows: np.ndarray) -> None:
        removed_rows.append(rows)
        record(kind_name, clean["frame"].to_numpy()[rows], int(track_ids[track]), box_values[rows])

    n_tracks = len(starts)
    take(
        count_for(config.missing_track_rate, n_tracks),
        lambda t: (remove("missing_track", t, np.arange(starts[t], ends[t])), True)[1],
    )

    def extend(kind_name: str, backwards: bool) -> Callable[[int], bool]:
        def accept(track: int) -> bool:
            rows = clean.iloc[starts[track] : ends[track]]
            length = int(rng.integers(config.extension[0], config.extension[1] + 1))
            out = _extension(
                rows,
                backwards,
                length,
                frame_count,
                image_size,
                config.min_inside,
                integral,
                config.extension[0],
            )
            if out is None:
                return False
            frames, boxes = out[:, 0].astype(np.int64), out[:, 1:]
            record(kind_name, frames, int(track_ids[track]), boxes)
            added.append(
                _added_rows(
                    kind,
                    frames,
                    int(track_ids[track]),
                    boxes,
                    _attributes_for(kind, categories[track]),
                )
            )
            return True

        return accept

    take(count_for(config.early_start_rate, n_tracks), extend("early_start", True))
    take(count_for(config.late_end_rate, n_tracks), extend("late_end", False))

    def punch_gap(track: int) -> bool:
        length = int(rng.integers(config.gap_length[0], config.gap_length[1] + 1))
        room = lengths[track] - length - 6
        if room < 1:
            return False
        first = starts[track] + 3 + int(rng.integers(0, room))
        rows = np.arange(first, first + length)
        if not evaluable[rows].all():
            return False
        remove("gap", track, rows)
        return True

    take(count_for(config.gap_rate, n_tracks), punch_gap)

    # Missing boxes: short runs inside tracks that have no other removal.
    mean_run = (config.missing_box_run[0] + config.missing_box_run[1]) / 2
    wanted = count_for(config.missing_box_rate / mean_run, len(clean))
    spoken = np.zeros(len(clean), dtype=bool)
    for rows in removed_rows:
        spoken[rows] = True
    # Extended tracks may also lose a box inside; tracks already missing or gapped may not.
    holed = {track for track in used if spoken[starts[track] : ends[track]].any()}
    free = np.array(
        [
            t
            for t in range(n_tracks)
            if t not in holed and lengths[t] >= 2 * config.missing_box_run[1] + 4
        ]
    )
    if len(free):
        weights = lengths[free] / lengths[free].sum()
        for _attempt in range(wanted * 20):
            if wanted == 0:
                break
            track = int(rng.choice(free, p=weights))
            run = int(rng.integers(config.missing_box_run[0], config.missing_box_run[1] + 1))
            first = starts[track] + 2 + int(rng.integers(0, lengths[track] - run - 3))
            rows = np.arange(first, first + run)
            neighbourhood = np.arange(
                max(first - 2, starts[track]), min(first + run + 2, ends[track])
            )
            if spoken[neighbourhood].any() or not evaluable[rows].all():
                continue
            spoken[rows] = True
            remove("missing_box", track, rows)
            wanted -= 1

    next_id = int(clean["id"].max()) + 1
    spurious = _spurious_tracks(
        clean,
        rng,
        config,
        count_for(config.spurious_track_rate, n_tracks),
        frame_count,
        image_size,
        ignore,
        integral,
    )
    for frames, boxes in spurious:
        category = int(rng.choice([1, 2, 3], p=[0.9, 0.06, 0.04]))
        record("spurious_track", frames, next_id, boxes)
        added.append(_added_rows(kind, frames, next_id, boxes, _attributes_for(kind, category)))
        next_id += 1

    # Drift last, from its own random stream, so the errors above stay exactly as they were.
    moved = box_values.copy()
    for track, rows, boxes in _drift_stretches(
        box_values,
        clean["frame"].to_numpy(dtype=np.int64),
        starts,
        lengths,
        [t for t in range(n_tracks) if t not in used],
        evaluable & ~spoken,
        _sequence_rng(seed, sequence, 0xD21F7),
        config,
        count_for(config.drift_rate, n_tracks),
        image_size,
        integral,
    ):
        frames = clean["frame"].to_numpy()[rows]
        record("drift", frames, int(track_ids[track]), box_values[rows])
        record("drifted", frames, int(track_ids[track]), boxes)
        moved[rows] = boxes

    injected_table = pd.concat(injected, ignore_index=True) if injected else _empty_injected()
    injected_table = _normalise_injected(injected_table)
    removed = np.concatenate(removed_rows) if removed_rows else np.zeros(0, dtype=np.int64)
    keep = np.ones(len(clean), dtype=bool)
    keep[removed] = False
    kept = clean.copy()
    kept[["left", "top", "width", "height"]] = moved
    kept = kept[keep]
    published = pd.concat([kept, *added], ignore_index=True) if added else kept
    return sort_gt(published.reset_index(drop=True)), injected_table


def _drift_stretches(
    box_values: np.ndarray,
    frames: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    free: list[int],
    usable: np.ndarray,
    rng: np.random.Generator,
    config: InjectionConfig,
    count: int,
    image_size: tuple[int, int],
    integral: bool,
    attempts: int = 3,
) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(track, rows, published boxes) of up to ``count`` drift stretches on the ``free`` tracks
    (those without a track-level error), at most one per track.

    The offset follows a raised-cosine bump, ``peak * sin^2(pi t)`` over the stretch, in a random
    direction scaled by each box's width and height: it grows from nothing, peaks mid-stretch
    and fades out again, the way a box interpolated between two keyframes lags an object that
    does not move in a straight line. Stretches sit on consecutive frames of ``usable`` boxes
    (in the evaluation file, not removed by another error) with three usable boxes either side,
    clear of the track's first and last three boxes, and every drifted box stays fully inside the
    image; a track gets ``attempts`` tries. Only rows whose box really changes (after pixel
    rounding) count.
    """
    low, high = config.drift_length
    made: list[tuple[int, np.ndarray, np.ndarray]] = []
    for track in rng.permutation(np.asarray(free, dtype=np.int64)):
        for _attempt in range(attempts):
            if len(made) >= count:
                return made
            length = min(int(rng.integers(low, high + 1)), int(lengths[track]) - 6)
            if length < low:
                break
            first = starts[track] + 3 + int(rng.integers(0, lengths[track] - length - 5))
            rows = np.arange(first - 3, first + length + 3)
            peak = rng.uniform(*config.drift_peak)
            angle = rng.uniform(0.0, 2.0 * np.pi)
            if not usable[rows].all() or (np.diff(frames[rows]) != 1).any():
                continue
            rows = rows[3:-3]
            bump = np.sin(np.pi * np.arange(1, length + 1) / (length + 1)) ** 2
            true = box_values[rows]
            shifted = true.copy()
            shifted[:, 0] += peak * bump * np.cos(angle) * true[:, 2]
            shifted[:, 1] += peak * bump * np.sin(angle) * true[:, 3]
            if (_inside_share(shifted, image_size) < 1.0).any():
                continue
            shifted = _clip_boxes(shifted, image_size, integral)
            changed = (shifted != true).any(axis=1)
            made.append((int(track), rows[changed], shifted[changed]))
            break
    return made


def _empty_injected() -> pd.DataFrame:
    return _normalise_injected(pd.DataFrame({name: [] for name in INJECTED_COLUMNS}))


def _normalise_injected(table: pd.DataFrame) -> pd.DataFrame:
    out = pd.DataFrame(
        {
            "sequence": table["sequence"].astype("string"),
            "kind": table["kind"].astype("string"),
            "frame": table["frame"].astype(np.int64),
            "id": table["id"].astype(np.int64),
            **{name: table[name].astype(np.float64) for name in ("left", "top", "width", "height")},
        }
    )
    order = {kind: index for index, kind in enumerate(INJECTED_KINDS)}
    rank = out["kind"].map(order).astype(np.int64)
    return (
        out.assign(_rank=rank)
        .sort_values(["sequence", "_rank", "id", "frame"], kind="stable", ignore_index=True)
        .drop(columns="_rank")
    )


def _scene_translation(clean: pd.DataFrame, frame_count: int) -> np.ndarray:
    """Cumulative (frames + 1, 2) translation of the scene, from the boxes' median motion."""
    from sftrack.synthetic import scene_motion_from_tracks

    motion = scene_motion_from_tracks(clean, frame_count)
    return np.vstack([np.zeros((1, 2)), np.cumsum(motion[:, :, 2], axis=0)])


def _overlaps(
    frames: np.ndarray, boxes: np.ndarray, table_frames: np.ndarray, table_boxes: np.ndarray
) -> bool:
    """Whether any box of a track (one per frame of ``frames``, consecutive) touches a box of the
    same frame in a frame-sorted table."""
    low, high = np.searchsorted(table_frames, [frames[0], frames[-1] + 1])
    if high <= low:
        return False
    other = table_boxes[low:high]
    mine = boxes[table_frames[low:high] - frames[0]]
    width = np.minimum(mine[:, 0] + mine[:, 2], other[:, 0] + other[:, 2]) - np.maximum(
        mine[:, 0], other[:, 0]
    )
    height = np.minimum(mine[:, 1] + mine[:, 3], other[:, 1] + other[:, 3]) - np.maximum(
        mine[:, 1], other[:, 1]
    )
    return bool(((width > 0) & (height > 0)).any())


def _frame_sorted(table: pd.DataFrame | None) -> tuple[np.ndarray, np.ndarray]:
    if table is None or table.empty:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 4))
    table = table.sort_values("frame", kind="stable")
    return (
        table["frame"].to_numpy(dtype=np.int64),
        table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64),
    )


def _spurious_tracks(
    clean,
    rng,
    config: InjectionConfig,
    count: int,
    frame_count: int,
    image_size: tuple[int, int],
    ignore: pd.DataFrame | None,
    integral: bool,
):
    """Tracks that move with the scene where nothing is: they touch no clean box, no ignore
    region and no other spurious track in any of their frames."""
    if count == 0:
        return []
    width, height = image_size
    shift = _scene_translation(clean, frame_count)
    occupied = [_frame_sorted(clean), _frame_sorted(ignore)]
    sizes = clean[["width", "height"]].to_numpy(dtype=np.float64)
    made: list[tuple[np.ndarray, np.ndarray]] = []
    for _attempt in range(count * 40):
        if len(made) >= count:
            break
        length = min(
            int(rng.integers(config.spurious_length[0], config.spurious_length[1] + 1)), frame_count
        )
        first = int(rng.integers(1, frame_count - length + 2))
        frames = np.arange(first, first + length)
        w, h = sizes[int(rng.integers(0, len(sizes)))]
        start = rng.uniform([0, 0], [max(width - w, 1), max(height - h, 1)])
        drift = rng.normal(0, 0.3, 2)
        corner = start + shift[frames] - shift[first] + drift[None] * (frames - first)[:, None]
        boxes = np.column_stack([corner, np.full(length, w), np.full(length, h)])
        if (_inside_share(boxes, image_size) < 1.0).any():
            continue
        boxes = _clip_boxes(boxes, image_size, integral)
        if any(_overlaps(frames, boxes, f, b) for f, b in occupied):
            continue
        made.append((frames, boxes))
        occupied.append((frames, boxes))
    return made


def apply_injection(
    clean: pd.DataFrame, injected: pd.DataFrame, kind: str | None = None
) -> pd.DataFrame:
    """The published version of another GT table of the same sequence, given ``injected``.

    Removed kinds drop the (frame, id) rows they name (if present); added kinds add their boxes
    with the constant attributes of ``kind`` ('gt': 1, 1, -1; 'whole': in view, not occluded and
    the track's category); ``drifted`` rows move the box of their (frame, id), keeping its
    attributes. Used to keep ``SEQ_gt.txt`` consistent with ``SEQ_gt_whole.txt``.
    """
    kind = kind or _kind_of_table(clean)
    removed = injected[injected["kind"].isin(REMOVED_KINDS)]
    key = pd.MultiIndex.from_arrays(
        [clean["frame"].to_numpy(np.int64), clean["id"].to_numpy(np.int64)]
    )
    drop = key.isin(
        pd.MultiIndex.from_arrays(
            [removed["frame"].to_numpy(np.int64), removed["id"].to_numpy(np.int64)]
        )
    )
    drifted = injected[injected["kind"] == "drifted"]
    target = key.get_indexer(
        pd.MultiIndex.from_arrays(
            [drifted["frame"].to_numpy(np.int64), drifted["id"].to_numpy(np.int64)]
        )
    )
    if (target >= 0).any():
        clean = clean.copy()
        columns = [clean.columns.get_loc(name) for name in ("left", "top", "width", "height")]
        values = drifted[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
        clean.iloc[target[target >= 0], columns] = values[target >= 0]
    parts = [clean[~drop]]
    categories = clean.groupby("id")["category"].first().to_dict() if kind == "whole" else {}
    for track_id, rows in injected[injected["kind"].isin(ADDED_KINDS)].groupby("id", sort=True):
        boxes = rows[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
        parts.append(
            _added_rows(
                kind,
                rows["frame"].to_numpy(),
                int(track_id),
                boxes,
                _attributes_for(kind, categories.get(track_id, 1)),
            )
        )
    return sort_gt(pd.concat(parts, ignore_index=True))


# --------------------------------------------------------------------------------------------
# writing a dataset root


def sequence_names(count: int) -> list[str]:
    """S0101, S0102, ... S0199, S0201, ...: UAVDT-like names that cannot clash with M-names."""
    return [f"S{index // 99 + 1:02d}{index % 99 + 1:02d}" for index in range(count)]


class _Staging:
    """Build a dataset in a temporary sibling folder and move it into place only when complete."""

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out).expanduser().resolve()
        if self.out.exists() and (not self.out.is_dir() or any(self.out.iterdir())):
            raise ValueError(
                f"{self.out} already exists and is not an empty folder; choose a new output folder"
            )
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(
            tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=self.out.parent)
        )

    def __enter__(self) -> Path:
        return self.path

    def __exit__(self, error_type, error, traceback) -> None:
        if error_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        if self.out.exists():
            self.out.rmdir()
        os.replace(self.path, self.out)


def _gt_dir(root: Path) -> Path:
    return root / MOTD_FOLDER / GT_FOLDER


def _write_csv(table: pd.DataFrame, path: Path) -> None:
    atomic_write_text(path, table.to_csv(index=False, lineterminator="\n"))


def _motion_table(sequence: str, motion: np.ndarray) -> pd.DataFrame:
    flat = motion.reshape(len(motion), 6)
    table = pd.DataFrame(
        {"sequence": sequence, "frame": np.arange(1, len(motion) + 1, dtype=np.int64)}
    )
    for index, name in enumerate(MOTION_COLUMNS):
        table[name] = flat[:, index]
    return table


def read_camera_motion(
    path: str | os.PathLike, sequence: str, frames: int | None = None
) -> np.ndarray:
    """The (frames, 2, 3) camera motion of ``sequence`` from a truth ``camera_motion.csv``."""
    from sftrack.synthetic import camera_motion_array

    table = pd.read_csv(path, dtype={"sequence": "string"})
    rows = table[table["sequence"] == sequence]
    if rows.empty:
        raise ValueError(f"{path}: no camera motion for sequence {sequence!r}")
    return camera_motion_array(rows, int(frames or rows["frame"].max()))


_TRUTH_README = """\
Truth for the dataset one folder up ({what}).

GT/SEQ_gt.txt, SEQ_gt_whole.txt, SEQ_gt_ignore.txt
    The clean ground truth, in the UAVDT formats. The published GT under
    UAV-benchmark-MOTD_v1.0/GT/ is this plus the injected annotation errors.

injected.csv  (sequence, kind, frame, id, left, top, width, height)
    One row per box of an injected error.
    missing_box, missing_track, gap: boxes of the clean truth that the published GT lacks
        (single boxes or short runs; a whole track; a hole of 5-20 frames inside a track).
    early_start, late_end: boxes the published GT adds before a track's true start or after its
        true end, with the track's id (its motion extrapolated; held at the image border).
    spurious_track: boxes of a track the published GT adds where there is no object (a fresh id).
    drift, drifted: a stretch of 8-40 frames inside a track where the published box slides away
        from the object and back (a lagging interpolated annotation); per frame, drift holds the
        true box and drifted (same frame and id) the published one.
    published = clean - (missing_box + missing_track + gap + drift)
                      + (early_start + late_end + spurious_track + drifted),
    box for box, in SEQ_gt_whole.txt; SEQ_gt.txt holds the same change restricted to its boxes.

camera_motion.csv  (sequence, frame, a00, a01, a02, a10, a11, a12)
    {motion}
    Row for frame k: the 2x3 affine [[a00 a01 a02] [a10 a11 a12]] mapping image coordinates of
    frame k-1 to frame k (frame 1 holds the identity).

detection_sources.csv  (sequence, line, source)
    For each line (1-based) of RES_DET/det_{detector}/SEQ.txt, where the detection came from:
    a GT id (a true object), -1 (a random false positive) or -2, -3, ... (one persistent
    false source each: a place fixed in the scene that the detector keeps firing on).{parked}
"""


def _sources_table(sequence: str, detections: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "sequence": sequence,
            "line": np.arange(1, len(detections) + 1, dtype=np.int64),
            "source": detections["source"].to_numpy(dtype=np.int64),
        }
    )


@dataclass(frozen=True)
class _SequenceResult:
    injected: pd.DataFrame
    motion: pd.DataFrame
    sources: pd.DataFrame


def _gt_from_truth(annotated: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Clean 'whole' and 'gt' tables from a scene's annotated truth (``Scene.annotated()``):
    integer boxes, UAVDT out-of-view and occlusion levels; gt keeps the fully-in-view boxes."""
    rows = annotated
    out = 1.0 - rows["in_view"].to_numpy()
    out_of_view = np.where(out <= 0.01, 1, np.where(out <= 0.3, 3, 2))
    visible = rows["occlusion_visibility"].to_numpy()
    occlusion = np.where(
        visible >= 0.99, 1, np.where(visible >= 0.7, 4, np.where(visible >= 0.3, 3, 2))
    )
    values = np.column_stack(
        [
            rows["frame"],
            rows["id"],
            *_integral_boxes(rows),
            out_of_view,
            occlusion,
            rows["category"],
        ]
    )
    whole = sort_gt(gt_table_from_values(values, "whole"))
    in_gt = whole["out_of_view"].to_numpy() == 1
    gt_values = whole.to_numpy(dtype=np.float64)[in_gt]
    gt_values[:, 6:] = (1, 1, -1)
    return whole, sort_gt(gt_table_from_values(gt_values, "gt"))


def _integral_boxes(rows: pd.DataFrame) -> tuple[np.ndarray, ...]:
    """(left, top, width, height) rounded the way an annotation tool snaps a box to pixels:
    both corners rounded, at least 1 px wide and high."""
    x1, y1 = np.round(rows["left"].to_numpy()), np.round(rows["top"].to_numpy())
    x2 = np.round(rows["left"].to_numpy() + rows["width"].to_numpy())
    y2 = np.round(rows["top"].to_numpy() + rows["height"].to_numpy())
    return x1, y1, np.maximum(x2 - x1, 1), np.maximum(y2 - y1, 1)


def _ignore_from_areas(areas: pd.DataFrame) -> pd.DataFrame:
    if areas.empty:
        return empty_gt("ignore")
    count = len(areas)
    values = np.column_stack(
        [
            areas["frame"],
            areas["region"],
            *_integral_boxes(areas),
            np.ones(count),
            -np.ones(count),
            -np.ones(count),
        ]
    )
    return sort_gt(gt_table_from_values(values, "ignore"))


def _attributes(zoom: float, frames: int) -> Attributes:
    altitude = (1, 0, 0) if zoom >= 1.6 else (0, 1, 0) if zoom >= 1.0 else (0, 0, 1)
    return Attributes((1, 0, 0, *altitude, 0, 0, 1, int(frames >= 1500)))


def _is_fast(index: int, fast_fraction: float) -> bool:
    """Spread the fast sequences evenly: index i is fast when floor((i+1)f) > floor(i f)."""
    return math.floor((index + 1) * fast_fraction + 1e-9) > math.floor(index * fast_fraction + 1e-9)


def synthesize_dataset(
    out: str | os.PathLike,
    sequences: int = 2,
    frames: int = 150,
    seed: int = 0,
    *,
    fast_fraction: float = 0.5,
    images: bool = True,
    jpeg_quality: int = 90,
    scene_config=None,
    detection_config=None,
    injection_config: InjectionConfig | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Write a synthetic UAVDT-layout dataset root at ``out`` (which must not exist or be empty).

    Per sequence (S0101, S0102, ...): rendered frames ``UAV-benchmark-M/SEQ/img000001.jpg``
    (unless ``images`` is False), the published GT with injected errors
    (``UAV-benchmark-MOTD_v1.0/GT/``), simulated detections (``RES_DET/det_synth/SEQ.txt``),
    attributes (``M_attr/train`` for even, ``M_attr/test`` for odd sequence numbers), and the
    truth folder (see the module docstring). ``fast_fraction`` of the sequences get a fast,
    rotating, zooming camera. ``scene_config`` / ``detection_config`` are a
    :class:`sftrack.synthetic.SceneConfig` (its ``frames`` and ``fast`` are set per sequence) and
    a :class:`sftrack.synthetic.DetectionConfig`. The same arguments give the same bytes.
    The folder appears only when complete.
    """
    from dataclasses import replace

    from sftrack.synthetic import SceneConfig

    require(
        isinstance(sequences, int) and 1 <= sequences <= 99 * 99,
        f"sequences must be 1..9801, got {sequences!r}",
    )
    require(
        isinstance(frames, int) and frames >= 2, f"frames must be an integer >= 2, got {frames!r}"
    )
    require(0.0 <= fast_fraction <= 1.0, f"fast_fraction must lie in [0, 1], got {fast_fraction!r}")
    require(1 <= jpeg_quality <= 100, f"jpeg_quality must lie in 1..100, got {jpeg_quality!r}")
    base = scene_config or SceneConfig()
    require(isinstance(base, SceneConfig), "scene_config must be a sftrack.synthetic.SceneConfig")
    staging = _Staging(out)
    results = []
    with staging as root:
        for index, name in enumerate(sequence_names(sequences)):
            if progress:
                progress(f"{name}: simulating")
            config = replace(base, frames=frames, fast=_is_fast(index, fast_fraction))
            results.append(
                _synthesize_sequence(
                    root,
                    name,
                    index,
                    seed,
                    config,
                    detection_config,
                    injection_config,
                    images,
                    jpeg_quality,
                    workers,
                    progress,
                )
            )
        _write_truth_tables(
            root,
            results,
            "a synthetic dataset rendered by sftrack.synthetic",
            "The true camera motion used to render the frames.",
            "\n    Ids from 1000001 are "
            "parked vehicles in the dense areas (not annotated; see SEQ_gt_ignore.txt).",
        )
    return staging.out


def _synthesize_sequence(
    root: Path,
    name: str,
    index: int,
    seed: int,
    config,
    detection_config,
    injection_config,
    images: bool,
    jpeg_quality: int,
    workers,
    progress,
) -> _SequenceResult:
    from sftrack.synthetic import render_frame, simulate_detections, simulate_scene

    sequence_seed = int(np.random.SeedSequence([int(seed), index]).generate_state(1)[0])
    scene = simulate_scene(config, sequence_seed)
    whole, gt = _gt_from_truth(scene.annotated())
    ignore = _ignore_from_areas(scene.dense_areas)
    image_size = (config.image_width, config.image_height)
    published_whole, injected = inject_errors(
        whole,
        seed,
        injection_config,
        sequence=name,
        frame_count=config.frames,
        image_size=image_size,
        ignore=ignore,
    )
    published_gt = apply_injection(gt, injected, "gt")

    detector_truth = pd.concat([scene.truth, scene.parked], ignore_index=True)
    detections = simulate_detections(
        detector_truth,
        detection_config,
        sequence_seed,
        image_size,
        scene.camera_motion,
        frames=config.frames,
        false_source_boxes=scene.decoys,
    )

    gt_dir, truth_gt = _gt_dir(root), root / TRUTH_FOLDER / GT_FOLDER
    for table, kind in ((published_whole, "whole"), (published_gt, "gt"), (ignore, "ignore")):
        write_gt(table, gt_dir / gt_file_name(name, kind), kind)
    for table, kind in ((whole, "whole"), (gt, "gt"), (ignore, "ignore")):
        write_gt(table, truth_gt / gt_file_name(name, kind), kind)
    write_detections(
        detections, root / MOTD_FOLDER / DETECTIONS_FOLDER / f"det_{DETECTOR_NAME}" / f"{name}.txt"
    )
    split = "train" if index % 2 == 0 else "test"
    write_attributes(
        _attributes(scene.zoom, config.frames),
        root / ATTRIBUTES_FOLDER / split / f"{name}_attr.txt",
    )

    if images:
        if progress:
            progress(f"{name}: rendering {config.frames} frames")
        folder = root / IMAGES_FOLDER / name
        folder.mkdir(parents=True, exist_ok=True)
        parameters = [int(__import__("cv2").IMWRITE_JPEG_QUALITY), int(jpeg_quality)]

        def write(frame: int) -> None:
            import cv2

            ok, encoded = cv2.imencode(".jpg", render_frame(scene, frame), parameters)
            if not ok:
                raise OSError(f"could not encode frame {frame} of {name}")
            (folder / image_file_name(frame)).write_bytes(encoded.tobytes())

        with ThreadPoolExecutor(max_workers=workers or min(4, os.cpu_count() or 1)) as pool:
            list(pool.map(write, range(1, config.frames + 1)))
    return _SequenceResult(
        injected, _motion_table(name, scene.camera_motion), _sources_table(name, detections)
    )


def _write_truth_tables(
    root: Path, results: Iterable[_SequenceResult], what: str, motion: str, parked: str
) -> None:
    results = list(results)
    truth = root / TRUTH_FOLDER
    injected = pd.concat([r.injected for r in results], ignore_index=True)
    _write_csv(injected, truth / "injected.csv")
    _write_csv(
        pd.concat([r.motion for r in results], ignore_index=True), truth / "camera_motion.csv"
    )
    _write_csv(
        pd.concat([r.sources for r in results], ignore_index=True), truth / "detection_sources.csv"
    )
    atomic_write_text(
        truth / "README.txt",
        _TRUTH_README.format(what=what, motion=motion, parked=parked, detector=DETECTOR_NAME),
    )


def read_injected(path: str | os.PathLike) -> pd.DataFrame:
    """Read a truth ``injected.csv`` with the fixed dtypes."""
    table = pd.read_csv(path, dtype={"sequence": "string", "kind": "string"})
    return _normalise_injected(table)


# --------------------------------------------------------------------------------------------
# semi-real: real GT as the truth, no images


_OCCLUSION_VISIBILITY = {1: 1.0, 4: 0.85, 3: 0.5, 2: 0.2}
_OUT_OF_VIEW_SHARE = {1: 1.0, 3: 0.85, 2: 0.6}


def detector_truth_from_whole(whole: pd.DataFrame) -> pd.DataFrame:
    """A detector-simulation truth table (frame, id, boxes, category, visibility) from a 'whole'
    GT table: the occlusion and out-of-view levels become a visibility."""
    occlusion = whole["occlusion"].map(_OCCLUSION_VISIBILITY).fillna(1.0).to_numpy(dtype=np.float64)
    in_view = whole["out_of_view"].map(_OUT_OF_VIEW_SHARE).fillna(1.0).to_numpy(dtype=np.float64)
    return pd.DataFrame(
        {
            "frame": whole["frame"].to_numpy(),
            "id": whole["id"].to_numpy(),
            "left": whole["left"].to_numpy(),
            "top": whole["top"].to_numpy(),
            "width": whole["width"].to_numpy(),
            "height": whole["height"].to_numpy(),
            "category": whole["category"].to_numpy(),
            "visibility": occlusion * in_view,
        }
    ).sort_values(["frame", "id"], kind="stable", ignore_index=True)


def one_box_per_object(truth: pd.DataFrame, same_object_iou: float = 0.5) -> pd.DataFrame:
    """``truth`` without the boxes that annotate, in their frame, an object another box already
    annotates (IoU >= ``same_object_iou``, as the scan's ``duplicate_iou``): what a detector
    sees is objects, once each (its non-maximum suppression), not annotations. The real UAVDT
    GT holds such doubles where tracks were handed over to a new id: 1,085 of the 798,795
    boxes of the 50 ``SEQ_gt_whole.txt`` files go. Of two, the box of the longer track stays
    (then the lower id): greedy suppression in that order, frame by frame. Row order is kept."""
    from uavdt_refine.duplicates import twin_pairs

    if len(truth) < 2:
        return truth
    a, b, _ = twin_pairs(truth, same_object_iou)
    if len(a) == 0:
        return truth
    ident = truth["id"].to_numpy(dtype=np.int64)
    _, track, boxes_of_track = np.unique(ident, return_inverse=True, return_counts=True)
    length = boxes_of_track[track]
    rank = np.empty(len(truth), dtype=np.int64)
    rank[np.lexsort((ident, -length))] = np.arange(len(truth))
    # Each close pair, from the side that yields (the lower priority) to the other.
    yielding = np.where(rank[a] > rank[b], a, b)
    keeping = np.where(rank[a] > rank[b], b, a)
    order = np.argsort(rank[yielding], kind="stable")
    suppressed = np.zeros(len(truth), dtype=bool)
    for low, high in zip(yielding[order], keeping[order], strict=True):
        if not suppressed[high]:  # ranks ascend, so ``high`` is already decided
            suppressed[low] = True
    return truth[~suppressed]


def detections_of(detections: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """The simulated ``detections`` of the boxes in ``truth`` (by frame and ``source`` = true
    id) and every false one (``source`` < 0), in their order."""
    source = detections["source"].to_numpy(dtype=np.int64)
    kept = pd.MultiIndex.from_arrays([detections["frame"].to_numpy(dtype=np.int64), source]).isin(
        pd.MultiIndex.from_arrays([truth["frame"].to_numpy(dtype=np.int64),
                                   truth["id"].to_numpy(dtype=np.int64)]))
    return detections[kept | (source < 0)].reset_index(drop=True)


def _find_gt_files(path: str | os.PathLike) -> tuple[Path, tuple[str, ...]]:
    """The GT folder and its sequences: a dataset root, a GT folder, or any folder of
    ``SEQ_gt.txt`` files (such as a test fixture)."""
    folder = Path(path).expanduser().resolve()
    if folder.is_dir() and any(folder.glob("*_gt.txt")):
        return folder, tuple(sorted(p.name[: -len("_gt.txt")] for p in folder.glob("*_gt.txt")))
    dataset = open_dataset(folder)
    return dataset.gt_dir, dataset.sequences


def build_semireal(
    gt_dir: str | os.PathLike,
    out: str | os.PathLike,
    sequences: Iterable[str] | None = None,
    seed: int = 0,
    *,
    frame_counts: dict[str, int] | None = None,
    detection_config=None,
    injection_config: InjectionConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Write a UAVDT-layout root without images from real ground truth taken as the truth.

    ``gt_dir``: a GT folder or dataset root with ``SEQ_gt*.txt`` (never modified). ``sequences``:
    which to use (default: all). ``frame_counts``: sequence lengths (default: the last frame
    with a box or ignore region). Writes the published GT (errors injected into the whole file,
    the same change applied to the gt file, ignore regions unchanged), simulated detections in
    ``RES_DET/det_synth/`` whose persistent false sources move with the scene motion estimated
    from the boxes, and ``OUT/truth/``. The detector sees each object once: of the boxes that
    annotate one object twice in a frame, one is detected (:func:`one_box_per_object`).
    Deterministic for ``seed``.
    """
    from sftrack.synthetic import scene_motion_from_tracks, simulate_detections

    source_dir, present = _find_gt_files(gt_dir)
    names = list(sequences) if sequences is not None else list(present)
    require(len(names) > 0, "no sequences to build")
    for name in names:
        check_sequence_name(name)
        if name not in present:
            raise ValueError(f"{source_dir}: no ground truth for sequence {name!r}")
    staging = _Staging(out)
    results = []
    with staging as root:
        for name in names:
            if progress:
                progress(f"{name}: injecting errors and simulating detections")
            whole = read_gt(source_dir / gt_file_name(name, "whole"), "whole")
            gt = read_gt(source_dir / gt_file_name(name, "gt"), "gt")
            ignore_path = source_dir / gt_file_name(name, "ignore")
            ignore = read_gt(ignore_path, "ignore") if ignore_path.is_file() else empty_gt("ignore")
            last = max(
                int(whole["frame"].max()) if len(whole) else 1,
                int(ignore["frame"].max()) if len(ignore) else 1,
            )
            frame_count = int((frame_counts or {}).get(name, last))
            published_whole, injected = inject_errors(
                whole, seed, injection_config, sequence=name, frame_count=frame_count, ignore=ignore
            )
            published_gt = apply_injection(gt, injected, "gt")
            motion = scene_motion_from_tracks(whole, frame_count)
            sequence_seed = int(
                np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]).generate_state(1)[0]
            )
            detector_truth = detector_truth_from_whole(whole)
            # Simulated from every box (so the random draws are those of the whole truth),
            # then a detector's view: each object once.
            detections = detections_of(
                simulate_detections(
                    detector_truth,
                    detection_config,
                    sequence_seed,
                    (IMAGE_WIDTH, IMAGE_HEIGHT),
                    motion,
                    frames=frame_count,
                ),
                one_box_per_object(detector_truth),
            )
            gt_out, truth_gt = _gt_dir(root), root / TRUTH_FOLDER / GT_FOLDER
            write_gt(published_whole, gt_out / gt_file_name(name, "whole"), "whole")
            write_gt(published_gt, gt_out / gt_file_name(name, "gt"), "gt")
            truth_gt.mkdir(parents=True, exist_ok=True)
            for kind in ("whole", "gt", "ignore"):
                path = source_dir / gt_file_name(name, kind)
                if path.is_file():
                    shutil.copyfile(path, truth_gt / path.name)
                    if kind == "ignore":
                        shutil.copyfile(path, gt_out / path.name)
                elif kind == "ignore":
                    write_gt(ignore, gt_out / gt_file_name(name, "ignore"), "ignore")
                    write_gt(ignore, truth_gt / gt_file_name(name, "ignore"), "ignore")
            write_detections(
                detections,
                root / MOTD_FOLDER / DETECTIONS_FOLDER / f"det_{DETECTOR_NAME}" / f"{name}.txt",
            )
            results.append(
                _SequenceResult(
                    injected, _motion_table(name, motion), _sources_table(name, detections)
                )
            )
        _write_truth_tables(
            root,
            results,
            f"a semi-real dataset: real ground truth from {source_dir} as the truth, no images",
            "Estimated, not measured: translation only, the median frame-to-frame "
            "displacement of the GT boxes (there are no images). It moves the false sources.",
            "",
        )
    return staging.out


def semireal_selection(
    gt_dir: str | os.PathLike, split: str = "all"
) -> tuple[list[str], dict[str, int]]:
    """Sequences of ``gt_dir`` in a UAVDT split ('train', 'test' or 'all') and their frame
    counts from the shipped manifest (sequences the manifest does not know keep their GT length).
    """
    from uavdt_refine.manifest import load_manifest

    require(
        split in ("train", "test", "all"), f"split must be 'train', 'test' or 'all', got {split!r}"
    )
    manifest = load_manifest()
    known = manifest["sequences"]
    present = _find_gt_files(gt_dir)[1]
    names = [
        name
        for name in present
        if split == "all" or (name in known and known[name]["split"] == split)
    ]
    if not names:
        raise ValueError(f"{gt_dir}: no {split} sequences found")
    return names, {name: int(known[name]["frames"]) for name in names if name in known}
