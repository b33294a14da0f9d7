"""Drawing boxes over a frame: an SVG layer for the browser, and a raster version for the canvas.

The browser view is one HTML element: the frame as a JPEG ``<img>`` and an ``<svg>`` on top whose
``viewBox`` is the source image's pixel grid, so boxes are given in dataset coordinates whatever
size the frame is displayed at, stay sharp, and cost a few hundred bytes instead of a re-encoded
JPEG. Both arrive in one GUI update, so frame and overlay are always drawn together.

The raster version (:func:`draw_boxes`) burns the same boxes into pixels for viser's scene-canvas
background, which is where the rectangle-select gesture works.
"""

from __future__ import annotations

import html
from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd

from uavdt_refine.flags import evidence_of
from uavdt_refine.review.frames import DisplayFrame

STATUS_WORDS = {"accept": "accepted", "reject": "rejected", "edit": "edited",
                "track": "fixed by a track edit", "undecided": "undecided"}


@dataclass(frozen=True)
class BoxStyle:
    colour: str  # CSS hex colour
    stroke_width: float
    dash: str | None = None
    fill: str = "none"
    legend: str = ""
    label_below: bool = False  # proposals label below the box, so GT ids above stay readable


STYLES: dict[str, BoxStyle] = {
    "ignore": BoxStyle("#d1d5db", 0.0, None, "rgba(209,213,219,0.22)", "ignore region"),
    "gt": BoxStyle("#22c55e", 1.5, None, "none", "GT box (id)"),
    "gt_added": BoxStyle("#22c55e", 2.0, "6 3", "none", "GT box added in review"),
    "gt_modified": BoxStyle("#a3e635", 2.0, None, "none", "GT box changed in review"),
    "gt_deleted": BoxStyle("#ef4444", 1.5, "3 3", "none", "GT box deleted in review"),
    "gt_drifted": BoxStyle("#22c55e", 2.0, "1 3", "none", "GT box a drift flag moves"),
    "proposal": BoxStyle("#38bdf8", 1.2, "2 2", "none", "tracker proposal (p id)", True),
    "flag": BoxStyle("#f59e0b", 1.8, "5 3", "none", "other flag (f id)"),
    "flag_accept": BoxStyle("#f59e0b", 1.8, None, "none", "accepted flag"),
    "flag_edit": BoxStyle("#f59e0b", 1.8, None, "none", "edited flag"),
    "flag_reject": BoxStyle("#9ca3af", 1.2, "2 4", "none", "rejected flag"),
    "excluded": BoxStyle("#06b6d4", 1.8, "5 3", "none",
                         "excluded box (whole file, left out of the evaluation file)"),
    "excluded_accept": BoxStyle("#06b6d4", 1.8, None, "none", "accepted excluded box"),
    "excluded_edit": BoxStyle("#06b6d4", 1.8, None, "none", "edited excluded box"),
    "current": BoxStyle("#ff2bd6", 3.0, None, "none", "current flag"),
    "draft": BoxStyle("#ffffff", 2.0, "4 2", "none", "box in the edit fields"),
    "keyframe": BoxStyle("#facc15", 2.2, None, "none", "track-edit keyframe (draft)"),
    "interpolated": BoxStyle("#facc15", 1.6, "3 2", "none",
                             "track-edit box interpolated between keyframes (draft)"),
    "crop_area": BoxStyle("#ffffff", 1.0, None, "none", "area in the flag view"),
}


@dataclass(frozen=True)
class OverlayBox:
    """A box to draw, in source-image pixels, with a style name from :data:`STYLES`."""

    left: float
    top: float
    width: float
    height: float
    style: str
    label: str = ""
    flag_id: int = -1


def overlay_html(frame: DisplayFrame, boxes: list[OverlayBox], caption: str = "", *,
                 label_px: float = 11.0, css_class: str = "review-frame") -> str:
    """The frame (or the crop of it that ``frame.region`` names) with its boxes as one HTML
    fragment (image + SVG layer + caption); labels are ``label_px`` CSS pixels high at the size
    the image was encoded at.

    The outer element carries ``data-sequence``/``data-frame`` and each box ``data-role`` and
    ``data-flag``, so tests and the latency benchmark can check what is on screen.
    """
    view_left, view_top, width, height = frame.view_box
    font = label_px * width / frame.width
    shapes = []
    for box in boxes:
        style = STYLES[box.style]
        dash = f' stroke-dasharray="{style.dash}"' if style.dash else ""
        stroke = (f' stroke="{style.colour}" stroke-width="{style.stroke_width}"'
                  if style.stroke_width > 0 else ' stroke="none"')
        shapes.append(
            f'<rect data-role="{box.style}" data-flag="{box.flag_id}" x="{box.left:.1f}" '
            f'y="{box.top:.1f}" width="{box.width:.1f}" height="{box.height:.1f}" '
            f'fill="{style.fill}"{stroke}{dash} vector-effect="non-scaling-stroke"/>')
        if box.label:
            below = style.label_below or box.top <= view_top + font + 2
            above = box.top + box.height + font if below else box.top - font / 4
            shapes.append(
                f'<text x="{box.left:.1f}" y="{above:.1f}" fill="{style.colour}" '
                f'font-size="{font:.1f}" font-family="sans-serif" stroke="#000" '
                f'stroke-width="{font / 4:.2f}" paint-order="stroke">'
                f'{html.escape(box.label)}</text>')
    caption_html = (f'<div style="font:13px sans-serif;padding:4px 2px;color:#333">'
                    f'{html.escape(caption)}</div>') if caption else ""
    return (
        f'<div class="{css_class}" data-sequence="{html.escape(frame.sequence)}" '
        f'data-frame="{frame.frame}" data-kind="{frame.kind}">'
        f'<div style="position:relative;line-height:0">'
        f'<img class="review-image" src="{frame.data_uri}" width="{frame.width}" '
        f'height="{frame.height}" style="width:100%;height:auto;display:block" alt="frame">'
        f'<svg class="review-overlay" viewBox="{view_left} {view_top} {width} {height}" '
        f'preserveAspectRatio="none" style="position:absolute;left:0;top:0;width:100%;'
        f'height:100%;pointer-events:none">{"".join(shapes)}</svg></div>{caption_html}</div>')


def legend_html(styles: tuple[str, ...] = ("current", "flag", "flag_accept", "flag_reject",
                                           "excluded", "gt", "gt_added", "gt_deleted",
                                           "gt_drifted", "proposal", "ignore", "keyframe",
                                           "interpolated")) -> str:
    """A one-line legend of the box colours."""
    items = []
    for name in styles:
        style = STYLES[name]
        border = "dashed" if style.dash else "solid"
        colour = style.colour if style.stroke_width > 0 else "transparent"
        items.append(
            f'<span style="display:inline-block;margin-right:10px;white-space:nowrap">'
            f'<span style="display:inline-block;width:14px;height:10px;vertical-align:middle;'
            f'border:2px {border} {colour};background:{style.fill};margin-right:4px"></span>'
            f'{html.escape(style.legend)}</span>')
    return f'<div style="font:12px sans-serif;color:#444">{"".join(items)}</div>'


def _bgr(colour: str) -> tuple[int, int, int]:
    value = int(colour.lstrip("#"), 16)
    return value & 0xFF, (value >> 8) & 0xFF, value >> 16


def draw_boxes(image_rgb: np.ndarray, boxes: list[OverlayBox], source_width: int,
               source_height: int) -> np.ndarray:
    """A copy of ``image_rgb`` (the display frame) with the boxes burned in."""
    out = np.ascontiguousarray(image_rgb[:, :, ::-1]).copy()
    scale_x = out.shape[1] / source_width
    scale_y = out.shape[0] / source_height
    for box in boxes:
        style = STYLES[box.style]
        first = (round(box.left * scale_x), round(box.top * scale_y))
        second = (round((box.left + box.width) * scale_x), round((box.top + box.height) * scale_y))
        colour = _bgr(style.colour)
        if style.stroke_width <= 0:
            region = out[max(first[1], 0):max(second[1], 0), max(first[0], 0):max(second[0], 0)]
            region[:] = (0.78 * region + 0.22 * np.array(colour)).astype(np.uint8)
            continue
        cv2.rectangle(out, first, second, colour, max(1, round(style.stroke_width)), cv2.LINE_AA)
        if box.label:
            cv2.putText(out, box.label, (first[0], max(12, first[1] - 3)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    return out[:, :, ::-1]


def gt_overlay_boxes(rows: pd.DataFrame, edits: list[dict],
                     drifted: set[int]) -> list[OverlayBox]:
    """The GT boxes of one frame as drawn: deleted, modified (at the new place, with a new id if
    reassigned), added in review, moved by a drift flag (``drifted``: the ids a drift flag that
    is not rejected would move; drawn dotted at the old place, so the box being corrected is
    clear next to the flag's box), or as annotated. ``rows`` may carry the ``change`` and
    ``old_id`` of track edits (:meth:`ReviewState.gt_rows_at`)."""
    deleted = {e["payload"]["id"] for e in edits if e["action"] == "delete"}
    modified = {e["payload"]["id"]: e["payload"] for e in edits if e["action"] == "modify"}
    tracked = "change" in rows.columns
    boxes = []
    for row in rows.itertuples():
        box = [row.left, row.top, row.width, row.height]
        name = track_label(row.id)
        change = row.change if tracked else ""
        if change == "deleted":
            boxes.append(OverlayBox(*box, "gt_deleted", f"{name} deleted"))
        elif change == "added":
            boxes.append(OverlayBox(*box, "gt_added", f"+{name}"))
        elif row.id in deleted:
            boxes.append(OverlayBox(*box, "gt_deleted", f"{name} deleted"))
        elif row.id in modified:
            change = modified[row.id]
            box = [change.get(k, v) for k, v in zip(("left", "top", "width", "height"), box,
                                                     strict=True)]
            label = f"{name}->{change['new_id']}" if "new_id" in change else name
            boxes.append(OverlayBox(*box, "gt_modified", label))
        elif change == "modified":
            label = name if row.old_id == row.id else f"{row.old_id}->{name}"
            boxes.append(OverlayBox(*box, "gt_modified", label))
        elif row.id in drifted:
            boxes.append(OverlayBox(*box, "gt_drifted", f"{name} (drift)"))
        else:
            boxes.append(OverlayBox(*box, "gt", name))
    for edit in edits:
        if edit["action"] == "add":
            p = edit["payload"]
            boxes.append(OverlayBox(p["left"], p["top"], p["width"], p["height"], "gt_added",
                                    f"+{p.get('id', 'new')}"))
    return boxes


def track_label(track: int) -> str:
    """A track id as drawn: ids a track edit creates (placeholders above 1e6) read "new"."""
    return "new" if track >= 1_000_000 else str(int(track))


def describe_flag(flag: pd.Series, status: str) -> str:
    """The caption's words for a flag row: id, kind, score, group, GT id (and, for a duplicate,
    the GT track whose object it annotates twice) and the review status."""
    text = (f"flag {int(flag['flag_id'])}: {flag['kind']}, score {flag['score']:.2f}, "
            f"group {int(flag['group'])}, GT id {int(flag['gt_id'])}")
    twin = evidence_of(flag).get("twin_id") if flag["kind"] == "duplicate" else None
    if twin is not None:
        text += f" (the object of GT id {int(twin)}, annotated twice)"
    if flag["kind"] == "excluded":
        evidence = evidence_of(flag)
        level = {2: "medium", 3: "small"}.get(evidence.get("out_of_view"), "")
        text += (f" (a box of the whole file marked out of view{f' ({level})' if level else ''}"
                 f" but {evidence.get('border_distance', 0):.0f} px inside the image, left out "
                 "of the evaluation file; accepting adds it there as in view; detected in "
                 f"{100 * evidence.get('support_share', 0):.0f}% of its "
                 f"{evidence.get('stretch_length', 0)} frames)")
    return f"{text}, {STATUS_WORDS[status]}"
