"""Annotation errors injected into one sequence's ground truth, and the record of them.

:func:`inject_errors` turns a clean 'whole' or 'gt' table into the published one and returns
the injected boxes (``INJECTED_COLUMNS``); :func:`apply_injection` makes the same change to the
sequence's other GT kind; :func:`read_injected` reads a truth ``injected.csv`` back.

Error kinds: ``missing_box``, ``missing_track`` and ``gap`` rows are boxes of the clean truth
that the published GT lacks; ``early_start``, ``late_end`` and ``spurious_track`` rows are boxes
of the published GT that the truth lacks. A ``drift`` row is the true box of a (frame, id) whose
published box slid away from the object; its ``drifted`` twin (same frame and id) is the box the
published GT shows instead. So, box for box,
published = clean - (missing_box + missing_track + gap + drift)
                + (early_start + late_end + spurious_track + drifted).
``excluded_track`` rows (``EXCLUDED_KINDS``, only with ``InjectionConfig.excluded_track_share``)
are boxes the published gt file lacks while its whole file keeps them, marked out of view.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sftrack.config import require, require_fractions
from uavdt_refine.formats import IMAGE_HEIGHT, IMAGE_WIDTH, gt_columns, sort_gt
from uavdt_refine.synth.detector import scene_motion_from_tracks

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
EXCLUDED_KINDS = ("excluded_track",)
"""A whole still-standing track the published ``SEQ_gt.txt`` leaves out while
``SEQ_gt_whole.txt`` keeps it, marked out of view (level 2 or 3): boxes of the clean gt file to
add back, like REMOVED_KINDS, but only the gt file lacks them (see
``InjectionConfig.excluded_track_share``). No default injection makes them."""
INJECTED_COLUMNS = ("sequence", "kind", "frame", "id", "left", "top", "width", "height")
_KIND_ORDER = (*INJECTED_KINDS, *EXCLUDED_KINDS)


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
    excluded_track_share: float = 0.0
    """Share of the still-standing tracks (parked cars, waiting trucks) that the gt file skips
    whole, as the UAVDT annotators did: the whole file keeps their boxes, marked out of view
    (level 2 or 3, one per track), the gt file lacks them (``excluded_track`` rows). Still:
    at least ``min_track_length`` boxes in the gt file, centres within ``excluded_max_travel``
    median box sizes of each other once the scene motion is taken out, at least
    ``excluded_border_share`` of the boxes more than ``excluded_border`` px inside the image,
    and no other injected error on the track but missing boxes (which keep their kind). 0 (the
    default) skips nothing and draws nothing."""
    excluded_max_travel: float = 1.0
    excluded_border: float = 10.0
    excluded_border_share: float = 0.9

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
            "excluded_track_share",
            "excluded_border_share",
        ))
        require(self.excluded_max_travel > 0, "excluded_max_travel must be > 0")
        require(self.excluded_border >= 0, "excluded_border must be >= 0")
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
    published = sort_gt(published.reset_index(drop=True))
    if config.excluded_track_share > 0:
        published, excluded = _exclude_still_tracks(
            clean, published, injected_table, config, frame_count, image_size,
            _sequence_rng(seed, sequence, 0xE8C1), sequence)
        injected_table = _normalise_injected(pd.concat([injected_table, excluded],
                                                       ignore_index=True))
    return published, injected_table


def still_tracks(table: pd.DataFrame, frame_count: int, max_travel: float = 1.0,
                 min_length: int = 20, border: float = 10.0, border_share: float = 0.9,
                 image_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT)) -> np.ndarray:
    """Ids of the tracks of a gt-like ``table`` that stand still in the scene: at least
    ``min_length`` boxes, centres within ``max_travel`` median box sizes of each other (largest
    extent) once the scene motion (the boxes' median motion) is taken out, and at least
    ``border_share`` of their boxes more than ``border`` px inside the image."""
    if table.empty:
        return np.zeros(0, dtype=np.int64)
    width, height = image_size
    shift = _scene_translation(table, frame_count)
    frame = np.clip(table["frame"].to_numpy(dtype=np.int64), 0, len(shift) - 1)
    box = table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    inner = ((box[:, 0] > border) & (box[:, 1] > border) & (box[:, 0] + box[:, 2] < width - border)
             & (box[:, 1] + box[:, 3] < height - border))
    frame_of = pd.DataFrame({
        "id": table["id"].to_numpy(dtype=np.int64),
        "cx": box[:, 0] + box[:, 2] / 2 - shift[frame, 0],
        "cy": box[:, 1] + box[:, 3] / 2 - shift[frame, 1],
        "size": np.sqrt(np.maximum(box[:, 2] * box[:, 3], 1.0)),
        "inner": inner,
    }).groupby("id", sort=True)
    stats = frame_of.agg(x_low=("cx", "min"), x_high=("cx", "max"), y_low=("cy", "min"),
                         y_high=("cy", "max"), size=("size", "median"), boxes=("size", "size"),
                         inner=("inner", "mean"))
    travel = np.hypot(stats["x_high"] - stats["x_low"], stats["y_high"] - stats["y_low"])
    still = ((travel <= max_travel * stats["size"]) & (stats["boxes"] >= min_length)
             & (stats["inner"] >= border_share))
    return stats.index.to_numpy(dtype=np.int64)[still.to_numpy()]


def _exclude_still_tracks(clean: pd.DataFrame, published: pd.DataFrame, injected: pd.DataFrame,
                          config: InjectionConfig, frame_count: int,
                          image_size: tuple[int, int], rng: np.random.Generator, sequence: str
                          ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``published`` with a share of the still tracks left out of the gt file (a 'gt' table:
    rows dropped; a 'whole' table: marked out of view, level 2 or 3 per track), and their
    ``excluded_track`` rows (the boxes of the clean gt file, i.e. in view in the clean table,
    that no ``missing_box`` row names)."""
    whole = _kind_of_table(clean) == "whole"
    evaluable = clean[clean["out_of_view"] == 1] if whole else clean
    # Short runs of missing boxes may stay on a skipped track (their boxes keep that kind);
    # a track-level error or a drift may not.
    dropped = injected[injected["kind"] == "missing_box"]
    touched = set(injected.loc[injected["kind"] != "missing_box", "id"].astype(np.int64))
    candidates = [int(t) for t in still_tracks(
        evaluable, frame_count, config.excluded_max_travel, config.min_track_length,
        config.excluded_border, config.excluded_border_share, image_size) if int(t) not in touched]
    count = min(len(candidates), int(round(config.excluded_track_share * len(candidates))))
    if candidates and config.min_each:
        count = max(count, min(config.min_each, len(candidates)))
    chosen = np.sort(rng.permutation(np.asarray(candidates, dtype=np.int64))[:count])
    levels = rng.choice(np.array([2, 3], dtype=np.int16), len(chosen))
    rows = evaluable[evaluable["id"].isin(chosen)]
    rows = rows[~pd.MultiIndex.from_arrays([rows["frame"], rows["id"]]).isin(
        pd.MultiIndex.from_arrays([dropped["frame"], dropped["id"]]))]
    excluded = pd.DataFrame({
        "sequence": sequence, "kind": "excluded_track",
        "frame": rows["frame"].to_numpy(dtype=np.int64), "id": rows["id"].to_numpy(dtype=np.int64),
        **{name: rows[name].to_numpy(dtype=np.float64)
           for name in ("left", "top", "width", "height")}})
    published = _mark_excluded(published, excluded, dict(zip(chosen.tolist(), levels.tolist(),
                                                            strict=True)))
    return published, excluded


def _mark_excluded(table: pd.DataFrame, excluded: pd.DataFrame,
                   levels: dict[int, int] | None = None) -> pd.DataFrame:
    """``table`` with the ``excluded`` (frame, id) boxes left out of the gt file: dropped from a
    'gt' table; in a 'whole' table marked out of view at ``levels[id]`` (default 2) where they
    were in view."""
    key = pd.MultiIndex.from_arrays([table["frame"].to_numpy(np.int64),
                                     table["id"].to_numpy(np.int64)])
    hit = key.isin(pd.MultiIndex.from_arrays([excluded["frame"].to_numpy(np.int64),
                                              excluded["id"].to_numpy(np.int64)]))
    if _kind_of_table(table) == "gt":
        return table[~hit].reset_index(drop=True)
    table = table.copy()
    level = table["id"].map(levels or {}).fillna(2).to_numpy()
    mark = hit & (table["out_of_view"].to_numpy() == 1)
    values = table["out_of_view"].to_numpy().copy()
    values[mark] = level[mark]
    table["out_of_view"] = values.astype(table["out_of_view"].dtype)
    return table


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
    order = {kind: index for index, kind in enumerate(_KIND_ORDER)}
    rank = out["kind"].map(order).astype(np.int64)
    return (
        out.assign(_rank=rank)
        .sort_values(["sequence", "_rank", "id", "frame"], kind="stable", ignore_index=True)
        .drop(columns="_rank")
    )


def _scene_translation(clean: pd.DataFrame, frame_count: int) -> np.ndarray:
    """Cumulative (frames + 1, 2) translation of the scene, from the boxes' median motion."""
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
    attributes; ``excluded_track`` rows leave a 'gt' table and are marked out of view (level 2)
    in a 'whole' one. Used to keep ``SEQ_gt.txt`` consistent with ``SEQ_gt_whole.txt``.
    """
    kind = kind or _kind_of_table(clean)
    excluded = injected[injected["kind"].isin(EXCLUDED_KINDS)]
    if len(excluded):
        clean = _mark_excluded(clean, excluded)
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


def read_injected(path: str | os.PathLike) -> pd.DataFrame:
    """Read a truth ``injected.csv`` with the fixed dtypes."""
    table = pd.read_csv(path, dtype={"sequence": "string", "kind": "string"})
    return _normalise_injected(table)
