"""The ``gap`` flags only the frames can show: holes in a GT track where its object stays in view.

A GT track that skips a few frames (a slip of the annotator, a keyframe left out) leaves a hole
that no proposal may bridge: the detector often misses a small object for a few frames, and the
tracker loses it there too, so the gap rule (:func:`uavdt_refine.rules.find_missing`) never
sees the hole. The real UAVDT ground truth has almost no short holes (none of 3 frames or fewer
in the 50 ``SEQ_gt_whole.txt`` files); where the annotation does leave a hole on purpose, the
object is hidden.

So, with images, the grey patch of the track's box before the hole is followed through the
hole frame by frame by template matching (:class:`uavdt_refine.proposals.TemplateFollower`, in
scene-stabilised coordinates, predicted along the line between the boxes either side). The hole
is flagged when the patch is found in every frame of it (normalised cross-correlation >=
``image_extension_similarity``) and the followed box lands on the track's box after the hole
(IoU >= ``hole_closure_iou``): the object stayed in view, unhidden. The flagged box is centred
where the patch was found, its size interpolated between the boxes either side. The flags then
get the image cues of gaps (:func:`uavdt_refine.rules.add_appearance_evidence`), starting
from ``hole_logit`` (plus :func:`hidden_border_logit`, learnt from the sequence's annotation,
where the whole file marks a box either side largely occluded,
:func:`uavdt_refine.rules.hidden_border`).

Holes that an existing missing or gap flag covers (same GT track, or a flag box on the same
place) and holes reaching into an ignore region or onto boxes annotated elsewhere (UAVDT's
conventions) are left alone; a hole's boxes at the image edge have their score multiplied by
the share of boxes at the edge the sequence's annotation holds (``border_share``, the missing
rule's :func:`uavdt_refine.rules.missing.learnt_border_share`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from uavdt_refine.proposals import ProposalConfig, SceneMotion, TemplateFollower, to_grey
from uavdt_refine.rules.candidates import (
    at_image_edge,
    best_overlap,
    boxes_of,
    iou_matrix_pairs,
)
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import hidden_border
from uavdt_refine.rules.rows import FLAG_ROW_COLUMNS, empty_rows, evidence_strings
from uavdt_refine.rules.scoring import sigmoid


def gt_holes(gt: pd.DataFrame, max_frames: int) -> pd.DataFrame:
    """Holes of 1 to ``max_frames`` frames inside GT tracks: one row per hole with the track
    id, the frames of the boxes either side (``before``, ``after``) and the row positions of
    those boxes in ``gt`` (``before_row``, ``after_row``)."""
    order = np.lexsort((gt["frame"].to_numpy(), gt["id"].to_numpy()))
    ident = gt["id"].to_numpy()[order]
    frame = gt["frame"].to_numpy(dtype=np.int64)[order]
    skip = np.diff(frame) - 1
    hole = (ident[1:] == ident[:-1]) & (skip >= 1) & (skip <= max_frames)
    at = np.flatnonzero(hole)
    return pd.DataFrame({"id": ident[at], "before": frame[at], "after": frame[at + 1],
                         "before_row": order[at], "after_row": order[at + 1]})


def hidden_border_logit(gt: pd.DataFrame, attributes: pd.DataFrame | None) -> float:
    """With images: the logit added to a gap beside a box the whole file marks largely
    occluded (:func:`hidden_border`), learnt from the sequence's own annotation: log of the
    share of the holes beside such boxes that are forgotten boxes, not the object hidden.

    Of the steps from one box of a GT track to its next, a hole is a step over missing frames.
    Annotators' slips do not care whether the object is occluded, so forgotten boxes leave
    holes after steps beside a largely occluded box as often as after clear steps, at the clear
    steps' rate; holes beyond that rate there are the object hidden (the convention leaves it
    out). The share forgotten is then the clear rate over the rate beside occlusion (each
    count + 1/2 over steps + 1; at most 1: 0 where no such step or no attributes)."""
    order = np.lexsort((gt["frame"].to_numpy(), gt["id"].to_numpy()))
    ident = gt["id"].to_numpy()[order]
    frame = gt["frame"].to_numpy(dtype=np.int64)[order]
    step = np.flatnonzero(ident[1:] == ident[:-1])
    if attributes is None or len(step) == 0:
        return 0.0
    hole = frame[step + 1] - frame[step] > 1
    beside = hidden_border(gt, attributes, order[step], order[step + 1])
    if not beside.any():
        return 0.0
    clear_rate = (hole[~beside].sum() + 0.5) / ((~beside).sum() + 1.0)
    hidden_rate = (hole[beside].sum() + 0.5) / (beside.sum() + 1.0)
    return float(min(np.log(clear_rate / hidden_rate), 0.0))


def find_visible_holes(gt: pd.DataFrame, flags: pd.DataFrame,
                       read_frame: Callable[[int], np.ndarray | None], scene: SceneMotion,
                       config: RulesConfig | None = None,
                       proposal_config: ProposalConfig | None = None,
                       ignore: pd.DataFrame | None = None,
                       also_annotated: pd.DataFrame | None = None,
                       attributes: pd.DataFrame | None = None,
                       border_share: float = 1.0) -> pd.DataFrame:
    """Gap flag rows (``FLAG_ROW_COLUMNS``, groups numbered from 0) for the holes of ``gt``
    whose object the frames show throughout (see the module docstring). ``flags``: the rows
    already found for this sequence; ``read_frame(frame)``: the grey (or BGR) frame or None
    (holes overlap and share frames: the scan's reader keeps them, :class:`scan.SequenceFrames`);
    ``scene``: the camera motion measured on the frames; ``attributes``: the whole file's
    occlusion levels, if known; ``border_share``: the factor on a box at the image edge (the
    missing rule's, ``scorer["border_box_share"]`` of
    :func:`uavdt_refine.rules.missing.missing_candidates`)."""
    config = config or RulesConfig()
    proposal_config = proposal_config or ProposalConfig()
    holes = gt_holes(gt, config.hole_max_frames) if config.hole_max_frames > 0 else None
    if holes is None or len(holes) == 0:
        return empty_rows()
    gt_boxes = boxes_of(gt)
    covered_ids = set()
    additions = flags[flags["kind"].isin(["missing", "gap"])] if len(flags) else flags
    if len(additions):
        covered_ids = set(zip(additions["gt_id"].to_numpy().tolist(),
                              additions["frame"].to_numpy().tolist(), strict=True))
    def frames(frame: int) -> np.ndarray | None:
        return to_grey(read_frame(frame))

    found = []
    for hole in holes.itertuples(index=False):
        inside = range(hole.before + 1, hole.after)
        if any((hole.id, f) in covered_ids for f in inside):
            continue
        followed = _follow(gt_boxes[hole.before_row], gt_boxes[hole.after_row], hole.before,
                           hole.after, frames, scene, proposal_config, config)
        if followed is not None:
            found.append((hole, *followed))
    if not found:
        return empty_rows()
    lengths = [h.after - h.before - 1 for h, *_ in found]
    rows = pd.DataFrame({
        "frame": np.concatenate([np.arange(h.before + 1, h.after) for h, *_ in found]),
        "group": np.repeat(np.arange(len(found)), lengths),
        "gt_id": np.repeat([h.id for h, *_ in found], lengths),
    })
    boxes = np.concatenate([b for _, b, _, _ in found])
    similarity = np.array([s for _, _, s, _ in found])
    closure = np.array([c for _, _, _, c in found])
    rows[["left", "top", "width", "height"]] = boxes
    # Leave holes that other evidence explains or that the flags already hold.
    drop = np.zeros(len(found), dtype=bool)
    frame = rows["frame"].to_numpy()
    group = rows["group"].to_numpy()
    if ignore is not None and len(ignore):
        ioa, _ = best_overlap(frame, boxes, ignore["frame"].to_numpy(), boxes_of(ignore), "ioa")
        drop[group[ioa >= config.ignore_overlap]] = True
    for other, threshold in ((also_annotated, config.cover_iou), (additions, 0.5)):
        if other is not None and len(other):
            overlap, _ = best_overlap(frame, boxes, other["frame"].to_numpy(), boxes_of(other))
            drop[group[overlap >= threshold]] = True
    at_border = at_image_edge(boxes, config.border_margin, config.image_width,
                              config.image_height)
    keep = ~drop[group]
    at_border = at_border[keep]
    rows = rows[keep].reset_index(drop=True)
    if len(rows) == 0:
        return empty_rows()
    _, rows["group"] = np.unique(rows["group"].to_numpy(), return_inverse=True)
    kept_group = group[keep]
    length = np.bincount(rows["group"].to_numpy())
    hidden = hidden_border(gt, attributes, np.array([h.before_row for h, *_ in found]),
                           np.array([h.after_row for h, *_ in found]))[kept_group]
    rows["evidence"] = evidence_strings({
        "detected": np.zeros(len(rows), dtype=bool), "detection_score": np.zeros(len(rows)),
        "iou_nearest_gt": np.zeros(len(rows)),
        "run_length": length[rows["group"].to_numpy()].astype(np.int64),
        "linked_gt_id": rows["gt_id"].to_numpy(dtype=np.int64),
        "followed_in_frames": np.ones(len(rows), dtype=bool),
        "followed_similarity": similarity[kept_group],
        "closure_iou": closure[kept_group], "hidden_border": hidden, "at_border": at_border,
    })
    rows["kind"] = "gap"
    rows["proposal_id"] = -1
    rows["score"] = sigmoid(config.hole_logit + hidden_border_logit(gt, attributes) * hidden) * (
        np.where(at_border, border_share, 1.0))
    rows["category"] = -1
    result = rows[list(FLAG_ROW_COLUMNS)].copy()
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result


def _follow(before: np.ndarray, after: np.ndarray, first: int, last: int, frames: Callable,
            scene: SceneMotion, proposal_config: ProposalConfig, config: RulesConfig
            ) -> tuple[np.ndarray, float, float] | None:
    """Follow the patch of box ``before`` (frame ``first``) through frames first+1 .. last-1 and
    into ``last``: the boxes of the hole frames, the lowest match there and the IoU of the
    followed box with ``after`` in frame ``last``; None where the patch is lost or lands
    elsewhere."""
    def reference_centre(box: np.ndarray, frame: int) -> complex:
        scale, shift = scene.at(frame)
        return (complex(box[0] + box[2] / 2, box[1] + box[3] / 2) - shift) / scale

    start, end = reference_centre(before, first), reference_centre(after, last)
    follower = TemplateFollower.start(frames(first), before, start, (end - start) / (last - first),
                                      -1, -1, first, scene)
    if follower is None:
        return None
    boxes, lowest = [], 1.0
    for frame in range(first + 1, last + 1):
        box = follower.match(frames(frame), frame, scene, proposal_config)
        if box is None:
            return None
        if frame == last:
            closure = float(iou_matrix_pairs(box[None], after[None])[0])
            if closure < config.hole_closure_iou:
                return None
            break
        lowest = min(lowest, follower.similarity)
        follower.moved_to(box, frame, scene)
        t = (frame - first) / (last - first)
        size = before[2:] * (1 - t) + after[2:] * t
        centre = box[:2] + box[2:] / 2
        boxes.append(np.r_[centre - size / 2, size])
    return np.array(boxes), lowest, closure


__all__ = ["find_visible_holes", "gt_holes", "hidden_border_logit"]
