"""The "Track edit" section of the review panel: CVAT-style edits of a whole GT track, each
saved as one journal decision (see :mod:`uavdt_refine.track_edits`).

* keyframes: set the Box fields at some frames (``K`` at each), see the interpolated draft on
  the frames between, save them as one decision (``W``);
* extend: the current flag's missing stretch onto the **Other id**, or as a new track (``X``);
* merge the **Track** into the **Other id** (``M``; a duplicate flag's twin is pre-selected);
* split the **Track** at the frame shown (``T``); re-id it; delete a range of its frames.

The **Other id** lists "new" and up to nine candidate tracks, numbered so that the digit keys
``0``-``9`` pick one: for a duplicate flag its twin first; for a missing stretch the tracks that
end just before it or start just after it, nearest first.
"""

from __future__ import annotations

import html
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd
import viser

from uavdt_refine.flags import ADDING_KINDS, evidence_of
from uavdt_refine.review.overlay import OverlayBox
from uavdt_refine.track_edits import interpolate_keyframes

BOX = ("left", "top", "width", "height")
MAX_CANDIDATES = 9
GAP_PENALTY_PX = 4.0
"""How far (px) a frame of gap between a track's end and the stretch counts, when ranking the
tracks a missing stretch may continue: higher prefers tracks that end right before it."""


def continuation_candidates(gt: pd.DataFrame, frames: np.ndarray, boxes: np.ndarray,
                            limit: int = MAX_CANDIDATES) -> list[int]:
    """GT track ids a stretch (its frames and boxes, by frame) may belong to, best first: tracks
    that end before it starts or start after it ends, ranked by the distance between their box
    at that end and the stretch's box at its near end, plus :data:`GAP_PENALTY_PX` per frame
    between them. Tracks with a box inside the stretch are left out."""
    if gt.empty or not len(frames):
        return []
    start, end = int(frames[0]), int(frames[-1])
    inside = set(gt.loc[gt["frame"].between(start, end), "id"].astype(int))
    centre = boxes[:, :2] + boxes[:, 2:] / 2
    scores: dict[int, float] = {}
    ordered = gt.sort_values("frame", kind="stable")
    for part, anchor, edge in ((ordered[ordered["frame"] < start].groupby("id").last(),
                                centre[0], start),
                               (ordered[ordered["frame"] > end].groupby("id").first(),
                                centre[-1], end)):
        if part.empty:
            continue
        their = part[["left", "top"]].to_numpy() + part[["width", "height"]].to_numpy() / 2
        cost = np.hypot(*(their - anchor).T) + GAP_PENALTY_PX * np.abs(
            part["frame"].to_numpy() - edge)
        for track, value in zip(part.index.astype(int), cost, strict=True):
            if track not in inside:
                scores[track] = min(scores.get(track, np.inf), float(value))
    return sorted(scores, key=lambda t: (scores[t], t))[:limit]


class TrackEditor:
    """One tab's track-edit controls and draft keyframes (``session`` is its Session)."""

    def __init__(self, session: Any):
        self.session = session
        self.keyframes: dict[int, tuple[float, ...]] = {}  # frame -> box, for self.draft_track
        self.draft_track = 0
        self.draft_sequence = ""

    # --- building ----------------------------------------------------------------------------

    def build(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Track edit"):
            self.summary = gui.add_markdown("")
            self.track = gui.add_number("Track", 0, min=0, step=1,
                                        hint="The GT track the edits below act on")
            self.other = gui.add_dropdown(
                "Other id", ("new",), hint="Extend onto / merge into this track (0-9 choose)")
            self.new_track_id = gui.add_number("New track id", 1, min=1, step=1,
                                               hint="The id Re-id track gives the Track")
            self.first = gui.add_number("From frame", 1, min=1, step=1)
            self.last = gui.add_number("To frame", 1, min=1, step=1)
            self.keyframe_button = gui.add_button(
                "Set keyframe", hint="The Box fields become the Track's box at this frame (K)")
            self.save_keyframes_button = gui.add_button(
                "Save keyframes", hint="Save the keyframes and the boxes between (W)")
            self.clear_button = gui.add_button("Clear keyframes")
            self.extend_button = gui.add_button(
                "Extend onto other", hint="The flag's stretch joins the Other id, or a new "
                "track if it is 'new' (X)")
            self.merge_button = gui.add_button(
                "Merge into other", hint="Track's boxes join the Other id; where both have one, "
                "the Other id's is kept (M)")
            self.split_button = gui.add_button(
                "Split here", hint="From the frame shown on, the Track gets a fresh id (T)")
            self.reid_button = gui.add_button("Re-id track",
                                              hint="The whole Track gets the New track id")
            self.delete_range_button = gui.add_button(
                "Delete frames", color="red", hint="Remove the Track's boxes From-To frame")

    def bind(self, user: Callable[[Callable[[], None]], Callable]) -> None:
        self.keyframe_button.on_click(user(self.set_keyframe))
        self.save_keyframes_button.on_click(user(self.save_keyframes))
        self.clear_button.on_click(user(self.clear_keyframes))
        self.extend_button.on_click(user(self.extend))
        self.merge_button.on_click(user(self.merge))
        self.split_button.on_click(user(self.split))
        self.reid_button.on_click(user(self.reid))
        self.delete_range_button.on_click(user(self.delete_range))
        self.track.on_update(user(self.track_changed))
        self.other.on_update(user(self._render_summary))

    def shortcuts(self) -> tuple[tuple[str, str, Callable[[], None]], ...]:
        digits = tuple((f"Other id: choice {n}", str(n),
                        lambda n=n: self.choose_other(n)) for n in range(10))
        return (("Set keyframe", "K", self.set_keyframe),
                ("Save keyframes", "W", self.save_keyframes),
                ("Extend the stretch onto the other id", "X", self.extend),
                ("Merge the track into the other id", "M", self.merge),
                ("Split the track at this frame", "T", self.split), *digits)

    # --- pre-selection -----------------------------------------------------------------------

    def flag_shown(self, flag: pd.Series) -> None:
        """Fill the section for a newly shown flag: its track, the candidate other ids, its
        stretch as the frame range."""
        session = self.session
        track = int(flag["gt_id"])
        self.track.value = max(0, track)
        frames, _, boxes = session._stretch_of(flag)
        self.first.value, self.last.value = int(frames[0]), int(frames[-1])
        gt = self.session.data.gt(str(flag["sequence"])).table
        choices: list[int] = []
        if flag["kind"] == "duplicate" and evidence_of(flag).get("twin_id") is not None:
            choices.append(int(evidence_of(flag)["twin_id"]))
        elif flag["kind"] in ADDING_KINDS:
            if track >= 1:
                choices.append(track)
            choices += continuation_candidates(gt, frames, boxes)
        on_frame = gt.loc[gt["frame"] == int(flag["frame"]), "id"].astype(int).tolist()
        choices += sorted(set(on_frame) - {track})
        choices = [c for c in dict.fromkeys(choices) if c >= 1][:MAX_CANDIDATES]
        options = ("new",) + tuple(str(c) for c in choices)
        if tuple(self.other.options) != options:
            self.other.options = options
        self.other.value = options[1] if len(options) > 1 else "new"
        self._render_summary()

    def choose_other(self, number: int) -> None:
        options = tuple(self.other.options)
        if number >= len(options):
            self.session._say_live(f"No Other id choice {number} (0-{len(options) - 1}).")
            return
        self.other.value = options[number]
        self._render_summary()

    def track_changed(self) -> None:
        if self.keyframes and int(self.track.value) != self.draft_track:
            self.clear_keyframes()
        self._render_summary()

    def _render_summary(self) -> None:
        options = tuple(self.other.options)
        numbered = ", ".join(f"{n} = {o}" for n, o in enumerate(options))
        text = f"Other id choices: {numbered}."
        if self.keyframes:
            frames = ", ".join(str(f) for f in sorted(self.keyframes))
            text += (f" **Draft keyframes of track {self.draft_track}**: frames {frames} "
                     "(W saves, Clear discards).")
        self.summary.content = html.escape(text).replace("**", "")

    # --- keyframes ---------------------------------------------------------------------------

    def set_keyframe(self) -> None:
        session = self.session
        track = int(self.track.value)
        if track < 1:
            session._say_live("Set the Track (a GT id) first.")
            return
        if self.keyframes and (track != self.draft_track or
                               session.sequence != self.draft_sequence):
            self.keyframes.clear()
        box = tuple(float(handle.value) for handle in session.box_fields)
        if box[2] <= 0 or box[3] <= 0:
            session._say_live("The Box fields need a width and height > 0.")
            return
        self.draft_track, self.draft_sequence = track, session.sequence
        self.keyframes[session.frame] = box
        self._render_summary()
        session.render()

    def clear_keyframes(self) -> None:
        self.keyframes.clear()
        self._render_summary()
        self.session.render()

    def _keyframe_payload(self) -> list[dict]:
        return [{"frame": frame, **dict(zip(BOX, box, strict=True))}
                for frame, box in sorted(self.keyframes.items())]

    def draft_boxes(self, sequence: str, frame: int) -> list[OverlayBox]:
        """The draft keyframes' box on ``frame`` (a keyframe, or interpolated between two)."""
        if not self.keyframes or sequence != self.draft_sequence:
            return []
        frames, boxes = interpolate_keyframes(self._keyframe_payload())
        if not frames[0] <= frame <= frames[-1]:
            return []
        box = boxes[frame - frames[0]].tolist()
        if frame in self.keyframes:
            return [OverlayBox(*box, "keyframe", f"{self.draft_track} key")]
        return [OverlayBox(*box, "interpolated", f"{self.draft_track} interp.")]

    def save_keyframes(self) -> None:
        if not self.keyframes:
            self.session._say_live("No keyframes: set the Box fields and press K at a frame.")
            return
        frames = sorted(self.keyframes)
        if self._record("keyframes", {"id": self.draft_track,
                                      "keyframes": self._keyframe_payload()},
                        f"keyframes of track {self.draft_track} (frames {frames[0]}-"
                        f"{frames[-1]})", (self.draft_track,), advance=False,
                        sequence=self.draft_sequence):
            self.keyframes.clear()
            self._render_summary()

    # --- whole-track edits -------------------------------------------------------------------

    def _other_id(self) -> int | None:
        value = self.other.value
        return None if value == "new" else int(value)

    def _track_id(self) -> int | None:
        track = int(self.track.value)
        if track < 1:
            self.session._say_live("Set the Track (a GT id) first.")
            return None
        return track

    def _record(self, action: str, payload: dict, what: str, tracks: tuple[int, ...], *,
                advance: bool, sequence: str | None = None, flag_id: int | None = None
                ) -> list[int] | None:
        """Commit one track edit; the flag shown is decided by it when the edit concerns its
        track (or its stretch)."""
        session = self.session
        flag = session._flag()
        if flag_id is None and flag is not None and str(flag["sequence"]) == session.sequence \
                and int(flag["gt_id"]) in tracks:
            flag_id = int(flag["flag_id"])
            # the whole group (e.g. every duplicate flag a merge resolves) is decided by it
            group = session.data.flags.iloc[session.data.group_positions(int(flag["group"]))]
            payload = {**payload, "flags": sorted(
                int(f) for f in group.loc[group["sequence"].astype(str) == session.sequence,
                                          "flag_id"])}
        ids = session._record([{"action": action, "sequence": sequence or session.sequence,
                                "flag_id": flag_id, "payload": payload}], what)
        if ids:
            if advance and flag_id is not None:
                session._after_decision()
            else:
                session.render()
        return ids

    def extend(self) -> None:
        session = self.session
        flag = session._flag()
        if flag is None or flag["kind"] not in ADDING_KINDS:
            session._say_live("Extend needs a missing or gap flag: its stretch is added.")
            return
        positions = session.data.group_positions(int(flag["group"]))
        rows = session.data.flags.iloc[positions]
        rows = rows[(rows["sequence"].astype(str) == str(flag["sequence"]))
                    & rows["kind"].isin(ADDING_KINDS)]
        other = self._other_id()
        payload: dict = {"flags": sorted(int(f) for f in rows["flag_id"])}
        if other is not None:
            payload["id"] = other
        onto = f"track {other}" if other is not None else "a new track"
        self._record("extend", payload, f"extend {onto} over {len(rows)} frames", (),
                     advance=True, sequence=str(flag["sequence"]),
                     flag_id=int(flag["flag_id"]))

    def merge(self) -> None:
        track, other = self._track_id(), self._other_id()
        if track is None:
            return
        if other is None or other == track:
            self.session._say_live("Choose the Other id to merge the Track into.")
            return
        self._record("merge", {"id": other, "other": track},
                     f"merge track {track} into {other}", (track, other), advance=True)

    def split(self) -> None:
        track = self._track_id()
        if track is not None:
            frame = self.session.frame
            self._record("split", {"id": track, "frame": frame},
                         f"split track {track} at frame {frame}", (track,), advance=True)

    def reid(self) -> None:
        track = self._track_id()
        if track is not None:
            new_id = int(self.new_track_id.value)
            self._record("reid", {"id": track, "new_id": new_id},
                         f"track {track} -> id {new_id}", (track,), advance=True)

    def delete_range(self) -> None:
        track = self._track_id()
        if track is not None:
            first, last = int(self.first.value), int(self.last.value)
            self._record("delete_range", {"id": track, "first": first, "last": last},
                         f"delete track {track} frames {first}-{last}", (track,), advance=True)
