"""Image cues of the flags: with images, :func:`add_appearance_evidence` measures how a flagged
box looks next to its GT track elsewhere (colour histogram, scaled image, template match) and
next to the ground around it (:class:`PairCues`), and moves gap, extension (upwards only; not
those the learnt stretch scorer scores, which reads the frames itself) and removal scores by
the log likelihood ratio of those cues learnt from the sequence itself
(:mod:`uavdt_refine.rules.image_cues`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import pandas as pd

from uavdt_refine.formats import BOX_COLUMNS
from uavdt_refine.rules.candidates import boxes_of
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import frame_id_keys, visibility_class
from uavdt_refine.rules.image_cues import CUE_NAMES
from uavdt_refine.rules.scoring import sigmoid


def add_appearance_evidence(flags: pd.DataFrame, gt: pd.DataFrame,
                            image_of: Callable[[int], np.ndarray | None],
                            config: RulesConfig | None = None,
                            max_groups: int = 1000,
                            shifts: dict | None = None,
                            learnt: np.ndarray | None = None,
                            detections: pd.DataFrame | None = None,
                            annotated: pd.DataFrame | None = None) -> pd.DataFrame:
    """With images: add the image cues to the evidence of flags tied to a GT track, and let
    the log likelihood ratio they carry move their score.

    A flag's cues (:class:`PairCues`) compare its box with the nearest box of the same GT track
    outside every flag naming that track: for gap and missing groups (the ``max_groups``
    best-scored ones) the box at the group's middle frame, for out-of-span and spurious flags
    every box (an end run often holds real boxes the detector missed next to the over-long
    ones, so one value per run would pull both the same way; a box whose track has no box to
    compare with, a whole spurious track, has its surroundings only). What the cues are worth
    is learnt from this sequence (:mod:`uavdt_refine.rules.image_cues`): the log ratio L of
    their likelihood on its annotated boxes (showing their objects) to that on empty ground
    beside them. A gap's logit moves by L (a hole that shows its track's object is likelier
    forgotten boxes; one that does not, the object hidden, which the annotation rightly leaves
    out); an extension's by L where positive (one that does not look like its track may be the
    tracker switched onto another, unannotated vehicle); a removal box's by -L (a box showing
    its object is likelier right), but never down for an out-of-view end box
    (``keep_out_of_view_removals``: UAVDT ends a track once most of it is outside, and the crop
    of a box parked at the border still holds the vehicle's last pixels); a drift flag's box
    is its proposal's, which shows the object whether the annotation drifted or not: evidence
    only. Gap boxes are moved onto the best match of their track's grey patch nearby where it
    reaches ``gap_placement_similarity`` (evidence ``placed_by_template``). Each frame is read
    once. ``detections`` (the sequence's) and ``annotated`` (every annotated box, the whole
    file) choose the samples.

    ``learnt``: per row, whether the learnt stretch scorer scores it, which reads the frames
    itself (:data:`uavdt_refine.rules.features.IMAGE_STRETCH_FEATURES`): such an extension
    keeps its score and only gains the evidence. A gap's shift stays: its likeness to its own
    track on both sides of the hole is a cue the scorer's positives do not teach (they are
    pieces of annotated tracks, alike whatever the hole holds).

    The new score is :func:`shifted_scores` of the old one and a logit shift that depends on
    the cues alone; ``shifts``, if given, receives both per row (``"shift"``, ``"judged"``),
    so that a score the rules set again later can be moved again without the frames, and what
    was learnt (``"image_cues"``). (Which groups are judged depends on the scores only through
    the ``max_groups`` cap.)
    """
    from uavdt_refine.rules.image_cues import cue_log_ratios, reference_pairs

    config = config or RulesConfig()
    if len(flags) == 0 or len(gt) == 0:
        return flags
    kind = flags["kind"].to_numpy()
    linked = flags["gt_id"].to_numpy() >= 0
    removal = np.isin(kind, ("out_of_span", "spurious")) & linked
    gap = (kind == "gap") & linked
    references = clear_references(gt, annotated)
    pairs = [_group_middle_pairs(flags[linked & ~removal], flags[linked], references,
                                 max_groups),
             _box_pairs(flags, removal, references, keep_unreferenced=True),
             _box_pairs(flags, gap, gt, "place")]
    pairs = pd.concat([p for p in pairs if len(p)], ignore_index=True) if any(
        len(p) for p in pairs) else None
    if pairs is None:
        return flags
    referenced = np.isfinite(pairs["ref_left"].to_numpy()) & (pairs["role"] != "place")
    named = pd.MultiIndex.from_arrays([flags["gt_id"].to_numpy(np.int64)[linked],
                                       flags["frame"].to_numpy(np.int64)[linked]])
    samples = reference_pairs(references, named, np.abs(pairs["frame"] - pairs["ref_frame"])
                              .to_numpy()[referenced], config, detections, annotated)
    flag_pairs = len(pairs)
    pairs = pd.concat([pairs, _pair_table(np.arange(len(samples)), samples["frame"],
                                          boxes_of(samples), samples["ref_frame"],
                                          samples[["ref_left", "ref_top", "ref_width",
                                                   "ref_height"]], "sample")],
                      ignore_index=True)
    cues = crop_pair_similarities(pairs, image_of,
                                  surroundings_for=(pairs["role"] != "place").to_numpy())
    placed = _placed_boxes(flags, pairs, cues.template, cues.template_centre, config)
    matrix = np.column_stack([cues.histogram, cues.scaled, cues.template, cues.surroundings])
    sample_cues = matrix[flag_pairs:]
    is_object = samples["object"].to_numpy(dtype=bool)
    # Per flag row, its cues: a removal box's own pair, another flag its group's.
    role = pairs["role"].to_numpy()[:flag_pairs]
    key = pairs["key"].to_numpy()[:flag_pairs]
    row_cues = np.full((len(flags), len(CUE_NAMES)), np.nan)
    boxes_judged = role == "box"
    row_cues[key[boxes_judged]] = matrix[:flag_pairs][boxes_judged]
    groups = role == "group"
    group_cues = pd.DataFrame(matrix[:flag_pairs][groups], index=key[groups])
    by_group = group_cues.reindex(flags["group"].to_numpy()).to_numpy(np.float64)
    row_cues = np.where(removal[:, None], row_cues, by_group)
    # A gap or extension asks whether the box shows its track's object: a crop standing out
    # from the ground may show what hides it (a tree, a bridge). A removal box asks whether it
    # shows an object at all, and there the surroundings speak too.
    asked = row_cues.copy()
    asked[~removal, CUE_NAMES.index("surroundings")] = np.nan
    log_ratio, learnt_cues = cue_log_ratios(sample_cues[is_object], sample_cues[~is_object],
                                            asked, config)
    flags = flags.copy()
    moved = ~np.isnan(placed[:, 0])
    flags.loc[moved, ["left", "top", "width", "height"]] = placed[moved]
    has = np.isfinite(row_cues).any(axis=1)
    shift = np.select([kind == "gap", kind == "missing", removal],
                      [log_ratio, np.maximum(log_ratio, 0.0), -log_ratio], 0.0)
    out_of_view = (kind == "out_of_span") & flags["evidence"].astype(str).str.contains(
        '"mostly_outside_image":true', regex=False).to_numpy()
    shift = np.where(out_of_view & config.keep_out_of_view_removals, np.maximum(shift, 0.0),
                     shift)
    # An extension that the learnt scorer scores keeps its score (see ``learnt``).
    moves = has & ~((kind == "missing") & (np.zeros(len(flags), dtype=bool) if learnt is None
                                           else np.asarray(learnt, dtype=bool)))
    flags["score"] = shifted_scores(flags["score"].to_numpy(dtype=np.float64), shift, moves)
    if shifts is not None:
        shifts.update(shift=np.where(moves, shift, 0.0), judged=moves, image_cues=learnt_cues)
    text = flags["evidence"].astype(str).to_numpy(dtype=object)
    judged = np.flatnonzero(has)
    text[judged] = _with_fields(text[judged], [
        _number_field("appearance_similarity", row_cues[judged, 0]),
        np.where(moved[judged], ',"placed_by_template":true', ""),
        _number_field("scaled_image_similarity", row_cues[judged, 1]),
        _number_field("template_similarity", row_cues[judged, 2]),
        _number_field("surroundings_similarity", row_cues[judged, 3]),
        _number_field("image_log_ratio", log_ratio[judged])])
    flags["evidence"] = pd.Series(text, index=flags.index, dtype="string")
    return flags


def clear_references(gt: pd.DataFrame, annotated: pd.DataFrame | None) -> pd.DataFrame:
    """The GT boxes a flagged box is compared with: those the whole file (``annotated``)
    marks neither occluded nor out of view (:func:`uavdt_refine.rules.features.visibility_class`),
    so that the reference shows its object whole; a track with no such box keeps all its boxes.
    Without attributes, ``gt``. The box beside a hole the object is hidden in is often itself
    largely hidden: compared with it, the hole's crop of the occluder would look like the track."""
    if annotated is None or len(annotated) == 0 or "occlusion" not in annotated:
        return gt
    clear = visibility_class(gt, annotated) == 0
    ident = gt["id"].to_numpy()
    return gt[clear | ~np.isin(ident, ident[clear])]


def shifted_scores(score: np.ndarray, shift: np.ndarray, judged: np.ndarray) -> np.ndarray:
    """The scores after the appearance cues (:func:`add_appearance_evidence`): where
    ``judged``, sigmoid(logit(score) + shift) (score clipped to [1e-6, 1 - 1e-6]); the others
    unchanged."""
    score = np.asarray(score, dtype=np.float64)
    clipped = np.clip(score, 1e-6, 1 - 1e-6)
    return np.where(judged, sigmoid(np.log(clipped / (1 - clipped)) + shift), score)


def _number_field(name: str, values: np.ndarray) -> np.ndarray:
    """Per value, ``,"name":value`` (rounded to 4 places), or "" where it is NaN."""
    return np.array([f',"{name}":{round(float(v), 4)}' if np.isfinite(v) else ""
                     for v in np.asarray(values, dtype=np.float64)], dtype=object)


def _with_fields(text: np.ndarray, fields: list[np.ndarray]) -> np.ndarray:
    """JSON object strings ``text`` with the ``,"name":value`` fields added at their end."""
    added = np.full(len(text), "", dtype=object)
    for field in fields:
        added = added + np.asarray(field, dtype=object)
    return np.array([(body[:-1] + (extra if body != "{}" else extra[1:]) + "}") if extra
                     else body for body, extra in zip(text, added, strict=True)], dtype=object)


def _group_middle_pairs(chosen: pd.DataFrame, linked: pd.DataFrame, gt: pd.DataFrame,
                        max_groups: int) -> pd.DataFrame:
    """(key=group, frame, box, reference frame and box) for the middle box of each of the
    ``max_groups`` best-scored groups against the nearest box of its GT track outside every
    flag linked to that track. A group whose track has no such box (e.g. the whole track is
    flagged spurious) gets no pair, so its score stays as the rules set it."""
    if len(chosen) == 0:
        return _pair_table([], [], [], [], [], "group")
    best = chosen.groupby("group")["score"].max().sort_values(ascending=False).head(max_groups)
    chosen = chosen[chosen["group"].isin(best.index)].sort_values(["group", "frame"])
    position = chosen.groupby("group").cumcount().to_numpy()
    size = chosen.groupby("group")["frame"].transform("size").to_numpy()
    middle = chosen.loc[position == size // 2, ["group", "gt_id", "frame", *BOX_COLUMNS]]
    reference = _nearest_unflagged(middle, linked, gt)
    return _pair_table(reference["group"].to_numpy(), reference["frame"].to_numpy(),
                       boxes_of(reference),
                       reference["ref_frame"].to_numpy(), reference[["ref_left", "ref_top",
                       "ref_width", "ref_height"]].to_numpy(np.float64), "group")


def _box_pairs(flags: pd.DataFrame, chosen: np.ndarray, gt: pd.DataFrame,
               role: str = "box", keep_unreferenced: bool = False) -> pd.DataFrame:
    """(key=row of ``flags``, frame, box, reference) for every ``chosen`` box (out-of-span /
    spurious boxes; gap boxes to place): the reference is the nearest box of its GT track
    that no chosen flag names (for removals, a box of the track's supported part, so its
    object is there). A box whose track has no such box is left out, or with
    ``keep_unreferenced`` kept with reference frame 0 and a NaN box (its own cues only)."""
    rows = flags.loc[chosen, ["gt_id", "frame", *BOX_COLUMNS]]
    if len(rows) == 0:
        return _pair_table([], [], [], [], [], role)
    keys = np.flatnonzero(chosen)
    rows = rows.assign(_key=keys)
    reference = _nearest_unflagged(rows, rows, gt)
    if keep_unreferenced:
        alone = rows[~np.isin(keys, reference["_key"].to_numpy())]
        reference = pd.concat([reference, alone.assign(ref_frame=0, ref_left=np.nan,
                                                       ref_top=np.nan, ref_width=np.nan,
                                                       ref_height=np.nan)], ignore_index=True)
    return _pair_table(reference["_key"].to_numpy(), reference["frame"].to_numpy(),
                       boxes_of(reference),
                       reference["ref_frame"].to_numpy(),
                       reference[["ref_left", "ref_top", "ref_width", "ref_height"]]
                       .to_numpy(np.float64), role)


def _placed_boxes(flags: pd.DataFrame, pairs: pd.DataFrame, template: np.ndarray,
                  template_centre: np.ndarray, config: RulesConfig) -> np.ndarray:
    """Per flag row, its box moved onto the template match of its "place" pair where that
    match reaches ``gap_placement_similarity`` (size kept); NaN rows elsewhere."""
    placed = np.full((len(flags), 4), np.nan)
    place = (pairs["role"] == "place").to_numpy() & (template >= config.gap_placement_similarity)
    rows = pairs["key"].to_numpy()[place]
    size = flags[["width", "height"]].to_numpy(np.float64)[rows]
    centre = template_centre[place]
    placed[rows] = np.column_stack([centre.real - size[:, 0] / 2, centre.imag - size[:, 1] / 2,
                                    size])
    return placed


def _nearest_unflagged(rows: pd.DataFrame, flagged: pd.DataFrame,
                       gt: pd.DataFrame) -> pd.DataFrame:
    """``rows`` (with gt_id, frame) joined with the nearest-in-time box of the same GT track
    whose frame no row of ``flagged`` for that track names (``ref_*`` columns); rows whose
    track has no such box are dropped."""
    named = frame_id_keys(pd.DataFrame({"frame": flagged["frame"].to_numpy(np.int64),
                                        "id": flagged["gt_id"].to_numpy(np.int64)}))
    clean = gt[~np.isin(frame_id_keys(gt), named)]
    clean = pd.DataFrame({"gt_id": clean["id"].to_numpy(np.int64),
                          "ref_frame": clean["frame"].to_numpy(np.int64),
                          **{f"ref_{c}": clean[c].to_numpy(np.float64)
                             for c in ("left", "top", "width", "height")}})
    query = rows.assign(gt_id=rows["gt_id"].to_numpy(np.int64),
                        frame=rows["frame"].to_numpy(np.int64))
    query = query.assign(_order=np.arange(len(query))).sort_values("frame", kind="stable")
    joined = pd.merge_asof(query, clean.sort_values("ref_frame", kind="stable"),
                           left_on="frame", right_on="ref_frame", by="gt_id",
                           direction="nearest")
    joined = joined.dropna(subset=["ref_frame"]).sort_values("_order", kind="stable")
    return joined.astype({"ref_frame": np.int64}).drop(columns="_order").reset_index(drop=True)


def _pair_table(key, frame, box, ref_frame, ref_box, role: str) -> pd.DataFrame:
    box = np.asarray(box, dtype=np.float64).reshape(-1, 4)
    ref_box = np.asarray(ref_box, dtype=np.float64).reshape(-1, 4)
    return pd.DataFrame({"key": np.asarray(key, dtype=np.int64), "role": role,
                         "frame": np.asarray(frame, dtype=np.int64),
                         **{c: box[:, i] for i, c in enumerate(("left", "top", "width",
                                                                "height"))},
                         "ref_frame": np.asarray(ref_frame, dtype=np.int64),
                         **{f"ref_{c}": ref_box[:, i] for i, c in enumerate(
                             ("left", "top", "width", "height"))}})


class PairCues(NamedTuple):
    """Per crop pair: how alike the two crops look, by three cues (NaN where unknown)."""

    histogram: np.ndarray
    """Colour-histogram similarity (1 - Bhattacharyya distance)."""
    scaled: np.ndarray
    """Scaled-image similarity (1 - MSE of the 64 x 64 resized crops / 255^2)."""
    template: np.ndarray
    """Best normalised cross-correlation of the reference crop's grey patch placed near the
    box (within ``template_radius`` of its size): is that very object there, give or take a
    few pixels? Unlike the other two it is blind to a slightly misplaced box. NaN where the
    reference patch is flat or not wholly inside its frame."""
    template_centre: np.ndarray
    """Where that best placement puts the reference patch's centre in the box's frame, as
    x + iy (NaN where ``template`` is)."""
    surroundings: np.ndarray
    """The box's own likeness to the ground around it (:func:`surroundings_similarity`),
    whatever its reference; measured for BGR frames only (and only for the pairs asked)."""


def surroundings_similarity(image: np.ndarray, boxes: np.ndarray,
                            own: np.ndarray | None = None) -> np.ndarray:
    """Per tlwh box of BGR frame ``image``: the colour-histogram similarity (1 - Bhattacharyya
    distance) of its crop to the most alike of the four same-size crops beside it (one box
    width to the left and right, one height up and down; the parts inside the image). Near 1
    where the box holds what lies around it, road or roof; a vehicle stands out from the
    ground. On the removal flags of synthetic train seeds 20, 23 and 32: median 0.70 for boxes
    on no object, 0.38 for boxes on one. NaN where the box's crop is empty. ``own``: the
    boxes' own histograms (:func:`sftrack.appearance.colour_histograms`), if measured already."""
    from sftrack.appearance import colour_histograms, paired_bhattacharyya_similarity

    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    steps = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
    if own is not None:
        steps = steps[1:]
    # The box's neighbours (and the box itself unless ``own``), measured in one pass over
    # their pixels.
    shifted = boxes[None] + np.concatenate([steps[:, None] * boxes[None, :, 2:],
                                            np.zeros((len(steps), len(boxes), 2))], axis=2)
    histograms = colour_histograms(image, shifted.reshape(-1, 4)).reshape(
        len(steps), len(boxes), -1)
    if own is None:
        own, histograms = histograms[0], histograms[1:]
    # All neighbours in one row-wise call (each row's value is that of a call of its own).
    best = paired_bhattacharyya_similarity(
        np.tile(own, (len(histograms), 1)), histograms.reshape(-1, own.shape[1])).reshape(
        len(histograms), -1).max(axis=0)
    return np.where(own.sum(axis=1) > 0, best, np.nan)


def crop_pair_similarities(pairs: pd.DataFrame, image_of: Callable[[int], np.ndarray | None],
                           scaled_size: int = 64, template_radius: float = 0.3,
                           surroundings_for: np.ndarray | None = None) -> PairCues:
    """Per pair (``frame`` + tlwh box against ``ref_frame`` + ``ref_`` box): the colour-histogram
    and the scaled-image similarity (SFTrack's two second-association cues,
    :mod:`sftrack.appearance`), the template match and the box's likeness to its surroundings
    (:class:`PairCues`); NaN where a frame cannot be read or the reference box is NaN. Every
    frame is read once and each distinct crop is measured once (a track's reference box serves
    its whole run). ``surroundings_for``: the pairs whose box's surroundings are measured
    (default all; NaN for the others)."""
    from sftrack.appearance import (
        best_template_match,
        colour_histograms,
        grey_levels,
        grey_template,
        paired_bhattacharyya_similarity,
        scaled_images,
    )

    count = len(pairs)
    sides = pd.DataFrame({
        "frame": np.r_[pairs["frame"].to_numpy(), pairs["ref_frame"].to_numpy()],
        **{c: np.r_[pairs[c].to_numpy(), pairs[f"ref_{c}"].to_numpy()]
           for c in ("left", "top", "width", "height")}})
    crops = sides.drop_duplicates(ignore_index=True)
    crop_of = pd.MultiIndex.from_frame(crops).get_indexer(pd.MultiIndex.from_frame(sides))
    a, b = crop_of[:count], crop_of[count:]
    histograms = np.zeros((len(crops), 512))
    scaled = np.zeros((len(crops), scaled_size * scaled_size * 3), dtype=np.uint8)
    valid = np.zeros(len(crops), dtype=bool)
    readable = np.zeros(len(crops), dtype=bool)
    crop_boxes = boxes_of(crops)
    radius = np.maximum(template_radius * crop_boxes[:, 2:].max(axis=1), 4.0)
    # The template match places a pair's reference patch in a window around its box: patches
    # are cut for the reference crops, windows for the box crops only.
    is_reference = np.zeros(len(crops), dtype=bool)
    is_reference[b] = True
    is_searched = np.zeros(len(crops), dtype=bool)
    is_searched[a] = True
    templates: dict[int, np.ndarray | None] = {}
    windows: dict[int, tuple[np.ndarray, int, int]] = {}
    around = np.full(len(crops), np.nan)
    is_box = np.zeros(len(crops), dtype=bool)
    is_box[a if surroundings_for is None else a[np.asarray(surroundings_for, dtype=bool)]] = True
    for frame, rows in crops.groupby("frame").indices.items():
        rows = rows[np.isfinite(crop_boxes[rows]).all(axis=1)]
        image = image_of(int(frame)) if len(rows) else None
        if image is None:
            continue
        boxes = crop_boxes[rows]
        histograms[rows] = colour_histograms(image, boxes)
        if image.ndim == 3 and is_box[rows].any():
            asked = is_box[rows]
            around[rows[asked]] = surroundings_similarity(image, boxes[asked],
                                                          histograms[rows[asked]])
        scaled[rows], valid[rows] = scaled_images(image, boxes, scaled_size, np.uint8)
        readable[rows] = True
        rows = rows[is_reference[rows] | is_searched[rows]]
        boxes = crop_boxes[rows]
        corners = [(max(int(np.floor(box[0] - radius[row])), 0),
                    max(int(np.floor(box[1] - radius[row])), 0),
                    int(np.ceil(box[0] + box[2] + radius[row])),
                    int(np.ceil(box[1] + box[3] + radius[row])))
                   for row, box in zip(rows, boxes, strict=True)]
        # Grey levels only inside the search windows and under the patches: converting the
        # whole frame was most of this loop's time. cvtColor works pixel by pixel, so the
        # values are those of the whole frame's conversion.
        for row, box, (x0, y0, x1, y1) in zip(rows, boxes, corners, strict=True):
            if is_reference[row]:
                templates[row] = grey_template(image, box)
            if is_searched[row]:
                windows[row] = (grey_levels(image[y0:y1, x0:x1]), x0, y0)
    template = np.full(count, np.nan)
    template_centre = np.full(count, np.nan, dtype=np.complex128)
    # Pairs of the same two crops (a box's run against one reference) are matched once.
    matched, first_pair = np.unique(a * len(crops) + b, return_index=True)
    for k in first_pair:
        patch = templates.get(b[k])
        if patch is None or a[k] not in windows:
            continue
        window, x0, y0 = windows[a[k]]
        box = crop_boxes[a[k]]
        found = best_template_match(window, patch, (box[0] + box[2] / 2 - x0,
                                                    box[1] + box[3] / 2 - y0), radius[a[k]])
        if found is not None:
            template[k] = found[0]
            template_centre[k] = complex(found[1] + x0, found[2] + y0)
    same = np.searchsorted(matched, a * len(crops) + b)
    template, template_centre = template[first_pair][same], template_centre[first_pair][same]
    ok = readable[a] & readable[b]
    histogram = paired_bhattacharyya_similarity(histograms[a], histograms[b])
    # Row-wise form of mse_similarity (pair k with pair k only), a block of pairs at a time:
    # the float copies of all the pairs' crops at once outgrow the caches.
    block = 256
    mse = np.concatenate([_scaled_image_similarity(scaled[a[start:start + block]],
                                                   scaled[b[start:start + block]])
                          for start in range(0, max(count, 1), block)])
    mse = np.where(valid[a] & valid[b], mse, 0.0)
    return PairCues(np.where(ok, histogram, np.nan), np.where(ok, mse, np.nan), template,
                    template_centre, around[a])


def _scaled_image_similarity(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """1 - MSE / 255^2 of the uint8 scaled crops ``first[k]`` and ``second[k]``, per row."""
    difference = first.astype(np.float32) - second.astype(np.float32)
    return 1.0 - (difference * difference).mean(axis=1) / 255.0**2
