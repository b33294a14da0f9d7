"""Track edits: one review decision that changes a whole GT track (CVAT's track mode).

A track edit is a single journal decision, so it is applied, listed and undone as one, however
many frames it rewrites. The journal validates payloads with :func:`validate_track_payload`;
export turns each edit into box changes with :func:`plan_track_edit`, in journal order with the
other decisions, against the ground truth as the earlier decisions left it.

============  ==========================================================================
action        payload and effect
============  ==========================================================================
keyframes     ``id``, ``keyframes``: a list of ``{frame, left, top, width, height}``, frames
              increasing. Every frame from the first to the last keyframe gets the box
              interpolated linearly between the keyframes around it (each of left, top,
              width, height linear in the frame number, as CVAT does), rounded to 0.01 px; a
              keyframe itself is kept exactly. Frames where the track has a box are moved;
              frames inside the span where it has none get a new box (CVAT-like: the track
              is continuous between keyframes). Frames outside the span are left alone.
merge         ``id``, ``other``: every box of track ``other`` becomes a box of ``id``; on a
              frame where both have a box, ``id``'s box is kept and ``other``'s removed.
split         ``id``, ``frame``: the boxes of ``id`` from ``frame`` on get one fresh id (above
              every id in use); both parts must have boxes.
reid          ``id``, ``new_id``: every box of ``id`` gets ``new_id``; refused when
              ``new_id`` has a box on a frame ``id`` has one (merge them instead).
delete_range  ``id``, ``first``, ``last``: remove the boxes of ``id`` on frames
              ``first``..``last`` (inclusive).
extend        ``flags`` [``id``]: the boxes of these ``missing`` / ``gap`` flags (a missing
              stretch) join track ``id``, or one fresh track without an ``id``; on a frame
              where ``id`` already has a box, that box is kept.
============  ==========================================================================

Every edit may also carry ``flags``: the flags it decides (the app sends the group of the flag
it was made from, e.g. all the duplicate flags a merge resolves); for an extend they are its
stretch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

TRACK_ACTIONS = ("keyframes", "merge", "split", "reid", "delete_range", "extend")
BOX_KEYS = ("left", "top", "width", "height")
INTERPOLATION_DECIMALS = 2
"""Interpolated coordinates are rounded to this many decimals: sub-pixel enough for UAVDT's
integer boxes, and short in the written files."""

Key = tuple[int, int]  # (frame, id)


class TrackEditError(ValueError):
    """A track-edit payload that is not valid (the journal refuses it)."""


def _integer(payload: Mapping[str, Any], key: str, action: str, minimum: int = 1) -> int:
    value = payload[key]
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise TrackEditError(f"{action}: {key} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _box(item: Mapping[str, Any], action: str) -> dict[str, float]:
    box = {}
    for key in BOX_KEYS:
        value = item[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            raise TrackEditError(f"{action}: {key} must be a finite number, got {value!r}")
        box[key] = float(value)
    for key in ("width", "height"):
        if box[key] <= 0:
            raise TrackEditError(f"{action}: {key} must be > 0, got {box[key]:g}")
    return box


def _keys(payload: Mapping[str, Any], action: str, required: Iterable[str],
          optional: Iterable[str] = ()) -> None:
    required = set(required)
    missing = sorted(required - set(payload))
    if missing:
        raise TrackEditError(f"{action}: payload lacks {', '.join(missing)}")
    unknown = sorted(set(payload) - required - set(optional))
    if unknown:
        raise TrackEditError(f"{action}: unknown payload keys {', '.join(unknown)}")


def _flag_list(payload: Mapping[str, Any], action: str) -> list[int]:
    flags = payload["flags"]
    if not isinstance(flags, list) or not flags:
        raise TrackEditError(f"{action}: flags must be a non-empty list of flag ids")
    return sorted({_integer({"flag": f}, "flag", action, 0) for f in flags})


def validate_track_payload(action: str, payload: Mapping[str, Any]) -> dict[str, Any]:
    """The payload of a track edit, checked and normalised; :class:`TrackEditError` names what
    is wrong."""
    if action not in TRACK_ACTIONS:
        raise TrackEditError(f"unknown track edit {action!r}")
    if action != "extend" and "flags" in payload:
        rest = {key: value for key, value in payload.items() if key != "flags"}
        return {**validate_track_payload(action, rest), "flags": _flag_list(payload, action)}
    if action == "keyframes":
        _keys(payload, action, ("id", "keyframes"))
        items = payload["keyframes"]
        if not isinstance(items, list) or not items:
            raise TrackEditError("keyframes: keyframes must be a non-empty list")
        keyframes = []
        for item in items:
            if not isinstance(item, Mapping):
                raise TrackEditError("keyframes: each keyframe is an object with frame, left, "
                                     "top, width, height")
            _keys(item, action, ("frame",) + BOX_KEYS)
            keyframes.append({"frame": _integer(item, "frame", action), **_box(item, action)})
        frames = [item["frame"] for item in keyframes]
        if any(b <= a for a, b in zip(frames, frames[1:], strict=False)):
            raise TrackEditError(f"keyframes: frames must increase, got {frames}")
        return {"id": _integer(payload, "id", action), "keyframes": keyframes}
    if action == "merge":
        _keys(payload, action, ("id", "other"))
        clean = {"id": _integer(payload, "id", action),
                 "other": _integer(payload, "other", action)}
        if clean["id"] == clean["other"]:
            raise TrackEditError(f"merge: a track cannot be merged into itself ({clean['id']})")
        return clean
    if action == "split":
        _keys(payload, action, ("id", "frame"))
        return {"id": _integer(payload, "id", action),
                "frame": _integer(payload, "frame", action, 2)}
    if action == "reid":
        _keys(payload, action, ("id", "new_id"))
        clean = {"id": _integer(payload, "id", action),
                 "new_id": _integer(payload, "new_id", action)}
        if clean["id"] == clean["new_id"]:
            raise TrackEditError(f"reid: new_id is the track's own id ({clean['id']})")
        return clean
    if action == "delete_range":
        _keys(payload, action, ("id", "first", "last"))
        clean = {"id": _integer(payload, "id", action),
                 "first": _integer(payload, "first", action),
                 "last": _integer(payload, "last", action)}
        if clean["last"] < clean["first"]:
            raise TrackEditError(f"delete_range: last ({clean['last']}) is before first "
                                 f"({clean['first']})")
        return clean
    _keys(payload, action, ("flags",), ("id",))  # extend
    clean: dict[str, Any] = {"flags": _flag_list(payload, action)}
    if payload.get("id") is not None:
        clean["id"] = _integer(payload, "id", action)
    return clean


def named_flags(action: str, flag_id: int | None, payload: Mapping[str, Any]) -> list[int]:
    """The flags a decision decides: its own flag, and a track edit's ``flags``."""
    named = [] if flag_id is None or flag_id < 0 else [int(flag_id)]
    if action in TRACK_ACTIONS:
        named += [int(f) for f in payload.get("flags", ()) if int(f) not in named]
    return named


def explicit_ids(action: str, payload: Mapping[str, Any]) -> list[int]:
    """Track ids a track edit names (fresh ids are chosen above them)."""
    return [int(payload[key]) for key in ("id", "other", "new_id") if key in payload]


def needs_fresh_id(action: str, payload: Mapping[str, Any]) -> bool:
    return action == "split" or (action == "extend" and "id" not in payload)


def interpolate_keyframes(keyframes: list[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Frames from the first to the last keyframe and their boxes (n x 4: left, top, width,
    height), each coordinate linear in the frame number between consecutive keyframes;
    keyframes exact, the frames between rounded to :data:`INTERPOLATION_DECIMALS`."""
    key_frames = np.array([int(k["frame"]) for k in keyframes], dtype=np.int64)
    key_boxes = np.array([[float(k[name]) for name in BOX_KEYS] for k in keyframes])
    frames = np.arange(key_frames[0], key_frames[-1] + 1, dtype=np.int64)
    boxes = np.column_stack([np.interp(frames, key_frames, key_boxes[:, column])
                             for column in range(4)])
    boxes = np.round(boxes, INTERPOLATION_DECIMALS)
    boxes[np.searchsorted(frames, key_frames)] = key_boxes
    return frames, boxes


class TrackState(Protocol):
    """What a track edit needs of the ground truth being refined (export's sequence state)."""

    def get(self, key: Key) -> dict[str, Any] | None: ...

    def keys_of_track(self, track: int) -> list[Key]: ...


@dataclass
class TrackEditPlan:
    """The row changes of one track edit (key -> new row, or None to remove), and their tally."""

    changes: dict[Key, dict[str, Any] | None] = field(default_factory=dict)
    moved: int = 0
    added: int = 0
    removed: int = 0
    relabelled: int = 0
    kept: int = 0

    def frames(self) -> tuple[int, int]:
        frames = [key[0] for key in self.changes]
        return min(frames), max(frames)

    def tally(self) -> dict[str, int]:
        return {"boxes_moved": self.moved, "boxes_added": self.added,
                "boxes_removed": self.removed, "boxes_relabelled": self.relabelled,
                "boxes_kept": self.kept}

    def relabel(self, key: Key, row: dict[str, Any], new_id: int) -> None:
        self.changes.setdefault(key, None)
        self.changes[(key[0], new_id)] = {**row, "id": new_id}
        self.relabelled += 1


NewRow = Callable[[int, int, Mapping[str, float], int | None], dict[str, Any]]
"""new_row(frame, id, box, category or None) -> a full row for the state."""


def plan_track_edit(action: str, payload: Mapping[str, Any], state: TrackState, *,
                    new_row: NewRow, fresh_id: int | None = None,
                    stretch: list[tuple[int, Mapping[str, float], int]] = ()
                    ) -> TrackEditPlan | str:
    """The changes one track edit makes to ``state``, or the reason it cannot be applied.

    ``fresh_id``: the id a split's later part (or an extend without ``id``) gets.
    ``stretch``: for an extend, the (frame, box, category) of each flag it still decides.
    """
    plan = TrackEditPlan()
    track = int(payload["id"]) if "id" in payload else None
    if action == "keyframes":
        frames, boxes = interpolate_keyframes(list(payload["keyframes"]))
        category = None
        for frame, box in zip(frames.tolist(), boxes, strict=True):
            values = dict(zip(BOX_KEYS, box.tolist(), strict=True))
            row = state.get((frame, track))
            if row is None:
                plan.changes[(frame, track)] = new_row(frame, track, values, category)
                plan.added += 1
            elif any(row[k] != values[k] for k in BOX_KEYS):
                plan.changes[(frame, track)] = {**row, **values}
                plan.moved += 1
        return plan
    if action == "extend":
        track = fresh_id if track is None else track
        for frame, box, category in stretch:
            if (frame, track) in plan.changes:
                continue
            if state.get((frame, track)) is not None:
                plan.kept += 1
                continue
            plan.changes[(frame, track)] = new_row(frame, track, box, category)
            plan.added += 1
        if not plan.changes:
            return (f"track {track} already has a box on every frame of the stretch"
                    if stretch else "none of its flags is still decided by it")
        return plan
    keys = state.keys_of_track(track)
    if not keys:
        return f"track {track} has no boxes"
    if action == "merge":
        other_keys = state.keys_of_track(int(payload["other"]))
        if not other_keys:
            return f"track {int(payload['other'])} has no boxes"
        for key in other_keys:
            if state.get((key[0], track)) is not None:
                plan.changes[key] = None
                plan.removed += 1
            else:
                plan.relabel(key, state.get(key), track)
    elif action == "split":
        later = [key for key in keys if key[0] >= int(payload["frame"])]
        if not later or len(later) == len(keys):
            where = "from" if not later else "before"
            return f"track {track} has no boxes {where} frame {int(payload['frame'])}"
        for key in later:
            plan.relabel(key, state.get(key), int(fresh_id))
    elif action == "reid":
        new_id = int(payload["new_id"])
        clashes = [key[0] for key in keys if state.get((key[0], new_id)) is not None]
        if clashes:
            return (f"track {new_id} already has boxes on {len(clashes)} frames of track "
                    f"{track} (first {clashes[0]}); merge the tracks instead")
        for key in keys:
            plan.relabel(key, state.get(key), new_id)
    elif action == "delete_range":
        first, last = int(payload["first"]), int(payload["last"])
        for key in keys:
            if first <= key[0] <= last:
                plan.changes[key] = None
                plan.removed += 1
        if not plan.changes:
            return f"track {track} has no boxes in frames {first}-{last}"
    return plan
