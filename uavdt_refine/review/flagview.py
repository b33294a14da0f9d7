"""The flag view (a magnified crop around the current flag) and the filmstrip of its stretch.

UAVDT objects are mostly 10-30 px in a 1024x540 frame, too small to judge on the overview. The
flag view crops the source image around the flag's box, with about three boxes of context and a
minimum crop size so a 10 px box is still shown large, and sends only that crop, at the size it
is displayed at. The filmstrip shows up to a dozen such crops spread over the frames of the
flag's group (a missing track, a gap, ...), first and last always included, so a stretch of
hundreds of frames can be judged at a glance.

The geometry (:func:`fit_crop`, :func:`filmstrip_frames`) is pure and works in source-image
pixels; the HTML builders reuse the overlay's SVG layer, whose ``viewBox`` is the crop region,
so boxes are drawn in dataset coordinates on the crops too.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from uavdt_refine.review.frames import DisplayFrame
from uavdt_refine.review.overlay import STYLES, OverlayBox, overlay_html

MIN_ZOOMED_CROP = 8  # source pixels: zooming in never shows less than this


@dataclass(frozen=True)
class ViewConfig:
    """How the flag view and the filmstrip are fitted and sized.

    crop_width: width in CSS pixels of the flag view; its height follows from ``aspect``. The
        crop is sent at this size, so it also sets the bytes per step.
    aspect: width / height of the flag view and of the thumbnails.
    context: the crop spans this many times the box (on the side that limits), so the box
        fills about 1/context of it; raise it to see more surroundings, lower it to magnify.
    min_crop: the crop's height is at least this many source pixels: a 10 px box is then
        shown ~5x magnified instead of filling the view (where its edges are hard to judge).
    zoom: the initial magnification on top of the fit (1: as fitted; 2: half the region).
    filmstrip: at most this many crops of the stretch (first and last always among them).
    thumb_width: width in CSS pixels of a filmstrip crop, sent at that size.
    """

    crop_width: int = 420
    aspect: float = 4 / 3
    context: float = 3.0
    min_crop: int = 64
    zoom: float = 1.0
    filmstrip: int = 12
    thumb_width: int = 136

    def __post_init__(self) -> None:
        if not 64 <= self.crop_width <= 4096:
            raise ValueError(f"crop_width must be 64..4096 pixels, got {self.crop_width}")
        if not 0.25 <= self.aspect <= 4:
            raise ValueError(f"aspect must be 0.25..4, got {self.aspect}")
        if not 1 <= self.context <= 20:
            raise ValueError(f"context must be 1..20 times the box, got {self.context}")
        if not MIN_ZOOMED_CROP <= self.min_crop <= 1024:
            raise ValueError(f"min_crop must be {MIN_ZOOMED_CROP}..1024 pixels, "
                             f"got {self.min_crop}")
        if not ZOOM_MIN <= self.zoom <= ZOOM_MAX:
            raise ValueError(f"zoom must be {ZOOM_MIN}..{ZOOM_MAX}, got {self.zoom}")
        if not 2 <= self.filmstrip <= 48:
            raise ValueError(f"filmstrip must be 2..48 crops, got {self.filmstrip}")
        if not 32 <= self.thumb_width <= 512:
            raise ValueError(f"thumb_width must be 32..512 pixels, got {self.thumb_width}")

    @property
    def crop_size(self) -> tuple[int, int]:
        return self.crop_width, round(self.crop_width / self.aspect)

    @property
    def thumb_size(self) -> tuple[int, int]:
        return self.thumb_width, round(self.thumb_width / self.aspect)


ZOOM_MIN, ZOOM_MAX, ZOOM_STEP = 0.5, 4.0, 0.25


def zoom_step(zoom: float, direction: int) -> float:
    """The next zoom level in or out (x1.5 per step, on the slider's 0.25 grid)."""
    target = zoom * 1.5 if direction > 0 else zoom / 1.5
    snapped = round(target / ZOOM_STEP) * ZOOM_STEP
    if snapped == zoom:
        snapped = zoom + ZOOM_STEP * np.sign(direction)
    return float(np.clip(snapped, ZOOM_MIN, ZOOM_MAX))


@dataclass(frozen=True)
class CropRegion:
    """A rectangle of the source image, in whole pixels."""

    left: int
    top: int
    width: int
    height: int

    def as_tuple(self) -> tuple[int, int, int, int]:
        return self.left, self.top, self.width, self.height

    def overlaps(self, left: float, top: float, width: float, height: float) -> bool:
        return (left < self.left + self.width and left + width > self.left
                and top < self.top + self.height and top + height > self.top)


def fit_crop(box: Sequence[float], image_size: tuple[int, int], *, aspect: float = 4 / 3,
             context: float = 3.0, min_crop: int = 64, zoom: float = 1.0) -> CropRegion:
    """The crop of an image around ``box`` (left, top, width, height).

    Centred on the box, ``context`` times the box on the side that limits and at least
    ``min_crop`` high, then divided by ``zoom``; its aspect is ``aspect``. At an image edge the
    crop is moved inside the image rather than cut, so it keeps its size (the box is then off
    centre); a crop larger than the image is shrunk to fit it, keeping the aspect.
    """
    left, top, width, height = (float(v) for v in box)
    width, height = max(width, 1.0), max(height, 1.0)
    image_width, image_height = image_size
    crop_height = max(context * height, context * width / aspect, float(min_crop)) / zoom
    crop_height = max(crop_height, float(MIN_ZOOMED_CROP))
    crop_width = crop_height * aspect
    shrink = min(1.0, image_width / crop_width, image_height / crop_height)
    crop_width = max(1, min(image_width, round(crop_width * shrink)))
    crop_height = max(1, min(image_height, round(crop_height * shrink)))
    centre_x, centre_y = left + width / 2, top + height / 2
    crop_left = int(np.clip(round(centre_x - crop_width / 2), 0, image_width - crop_width))
    crop_top = int(np.clip(round(centre_y - crop_height / 2), 0, image_height - crop_height))
    return CropRegion(crop_left, crop_top, int(crop_width), int(crop_height))


def filmstrip_frames(frames: Sequence[int] | np.ndarray, count: int = 12) -> list[int]:
    """Up to ``count`` of a stretch's frames, evenly spread over it, first and last included;
    a stretch of ``count`` frames or fewer is shown whole."""
    frames = np.unique(np.asarray(frames, dtype=np.int64))
    if len(frames) <= count:
        return frames.tolist()
    picks = np.round(np.linspace(0, len(frames) - 1, count)).astype(np.int64)
    return frames[picks].tolist()


def crop_boxes(boxes: list[OverlayBox], region: CropRegion,
               labels: bool = True) -> list[OverlayBox]:
    """The boxes that show in a crop (the rest would only add bytes), labels optional."""
    shown = [box for box in boxes if box.style != "crop_area"
             and region.overlaps(box.left, box.top, box.width, box.height)]
    if labels:
        return shown
    return [OverlayBox(b.left, b.top, b.width, b.height, b.style, "", b.flag_id) for b in shown]


def views_html(frame: DisplayFrame, frame_boxes: list[OverlayBox], caption: str,
               crop: DisplayFrame | None = None, crop_boxes_: list[OverlayBox] = (),
               zoom: float = 1.0, title: str = "") -> str:
    """The overview frame and the flag view side by side, as one HTML fragment (one GUI update,
    so the two never show different flags). Without a crop the overview is shown alone.

    Both columns shrink in proportion when the panel is narrower than their sent widths.
    """
    overview = overlay_html(frame, frame_boxes, caption, label_px=9.0)
    if crop is None:
        return f'<div class="review-views">{overview}</div>'
    region = ",".join(map(str, crop.view_box))
    return (
        '<div class="review-views" style="display:flex;gap:10px;align-items:flex-start">'
        f'<div style="flex:{frame.width} 1 0;min-width:0">{overview}</div>'
        f'<div class="review-crop" data-frame="{crop.frame}" data-zoom="{zoom:g}" '
        f'data-region="{region}" style="flex:{crop.width} 1 0;min-width:0">'
        f'{overlay_html(crop, list(crop_boxes_), label_px=12.0, css_class="review-crop-view")}'
        f'<div style="font:12px sans-serif;color:#333;padding:4px 2px">{html.escape(title)}'
        '</div></div></div>')


def filmstrip_html(group: int, thumbs: list[tuple[DisplayFrame, list[OverlayBox]]],
                   total: int, strip: int) -> str:
    """The filmstrip of one group: a grid of crops, each with its frame number; ``strip``
    names this filmstrip for :func:`filmstrip_marker`.

    Clicking a crop presses the frame's button in the "Go to frame" row under the filmstrip (a
    viser HTML element cannot talk to the server; a button group can), so the server moves to
    that frame. Which filmstrip shows and which of its crops is outlined is set by
    :func:`filmstrip_marker`, a separate tiny element, so moving along the stretch, or back to
    a group shown a moment ago, does not send the crops again.
    """
    items = []
    for thumb, boxes in thumbs:
        onclick = ("const f=this.dataset.frame;const b=[...document.querySelectorAll("
                   "'button')].find(e=>e.textContent.trim()===f&&(this.compareDocumentPosition"
                   "(e)&Node.DOCUMENT_POSITION_FOLLOWING));if(b)b.click();")
        items.append(
            f'<div class="review-thumb" data-frame="{thumb.frame}" title="frame {thumb.frame}" '
            f'onclick="{html.escape(onclick)}" style="cursor:pointer;position:relative">'
            f'{overlay_html(thumb, boxes, css_class="review-thumb-view")}'
            f'<span style="position:absolute;left:2px;top:2px;font:11px sans-serif;'
            f'color:#fff;background:rgba(0,0,0,.55);padding:0 3px;line-height:14px">'
            f'{thumb.frame}</span></div>')
    shown = len(thumbs)
    frames = [thumb.frame for thumb, _ in thumbs]
    span = f"frames {frames[0]}-{frames[-1]}" if frames else "no frames"
    note = (f"all {total} frames" if shown == total else
            f"{shown} of its {total} frames, evenly spread")
    return (
        f'<div class="review-filmstrip" data-group="{group}" data-strip="{strip}">'
        f'<div style="font:12px sans-serif;color:#333;padding:2px 2px 4px">'
        f'<b>Stretch</b>: group {group}, {span}: {note}. Click a crop to go to its frame.</div>'
        f'<div style="display:grid;grid-template-columns:repeat(6,minmax(0,1fr));gap:4px">'
        f'{"".join(items)}</div></div>')


def crop_area_legend() -> str:
    """The legend entry of the flag view's outline on the frame (white: shown on grey)."""
    style = STYLES["crop_area"]
    return ('<div style="font:12px sans-serif;color:#444;padding-top:2px">'
            '<span style="display:inline-block;width:14px;height:10px;vertical-align:middle;'
            f'border:2px solid {style.colour};background:#6b7280;margin-right:4px"></span>'
            f'{html.escape(style.legend)}</div>')


def filmstrip_marker(strip: int | None, frame: int | None) -> str:
    """Style rules showing only filmstrip ``strip`` (none if None) and outlining the crop of
    ``frame`` in it. The other filmstrips stay in the page, hidden, ready to be shown again."""
    if strip is None:
        return "<style>.review-filmstrip{display:none}</style>"
    colour = STYLES["current"].colour
    outline = "" if frame is None else (
        f'.review-filmstrip .review-thumb[data-frame="{int(frame)}"]'
        f'{{outline:3px solid {colour};outline-offset:-1px}}')
    return (f'<style>.review-filmstrip:not([data-strip="{int(strip)}"]){{display:none}}'
            f'{outline}</style>')
