"""The ``duplicate`` rule: GT boxes that annotate, in their frames, an object another GT track
already annotates.

Two GT boxes of different tracks in one frame that overlap by ``duplicate_iou`` or more are one
object annotated twice: two vehicles seen from above do not cover half of each other. Where
that lasts for a stretch and reaches the start or the end of one of the two tracks, that track
is annotated past its object (a new track was begun on it before the old one was ended, or an
over-long end was drawn onto a neighbour), and its boxes in the stretch are the ones to remove.
In the real UAVDT ground truth (50 sequences, ``SEQ_gt.txt``) this is common at the seams of
the annotation work: tracks handed over to a new id around frames 301-322, 601-622, 901-922 and
1201-1222 overlap the old track there, at IoU 0.5-1.0, for up to 22 frames, and one 322-frame
track (M0403 id 25) doubles another from frame 1.

A stretch in the middle of both tracks is two objects crossing (an oblique view, one behind
the other), not a duplicate, and is not flagged. A stretch reaches an end of a track when fewer
of the track's frames lie beyond it on that side than in it; an end at the sequence's first or
last annotated frame does not count (the sequence cut the track there, not the annotator).
Which of the two tracks gives up its boxes:

- the one that its detections fit worse over the stretch (mean IoU of each box with the
  detection it owns, :func:`uavdt_refine.rules.owned_overlap`), when the two means differ by
  more than ``duplicate_fit_margin``: the detector sees the object where the other box is (an
  over-long end drawn along its track's old motion leaves the object it lands on);
- else the one whose end the stretch reaches, if it reaches an end of only one;
- else (a handover, or a track that doubles another entirely) the one its detections fit
  worse, however slightly, and on a tie (no detections) the shorter track.

Two vehicles close together can overlap that much too (one partly behind the other, or
parked tight). A detector reports one object once, so where it reports two, each box being the
best GT box of a detection of its own (:func:`uavdt_refine.rules.sole_detected`), in at least
``duplicate_apart_fraction`` of a stretch's frames, the stretch is two objects and is not
flagged.

A stretch needs ``duplicate_min_frames`` frames (0 disables the rule). Its score is the two
tracks' mean IoU over it: the more the boxes coincide, the surer they are one object. Each
flagged stretch is one group; its evidence names the other track (``twin_id``), so a reviewer
can also merge the two ids.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.rows import empty_rows, evidence_strings


def twin_pairs(gt: pd.DataFrame, same_object_iou: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row positions (a, b) and IoU of the same-frame pairs of GT boxes of different tracks
    (id of a < id of b) that overlap by at least ``same_object_iou``: one object, twice."""
    ident = gt["id"].to_numpy(dtype=np.int64)
    pairs = BoxPairs.of(gt, gt)
    keep = (ident[pairs.a] < ident[pairs.b]) & (pairs.iou >= same_object_iou)
    return pairs.a[keep], pairs.b[keep], pairs.iou[keep]


def find_duplicates(gt: pd.DataFrame, config: RulesConfig,
                    match: tuple[np.ndarray, np.ndarray] | None = None,
                    sole_detected: np.ndarray | None = None) -> pd.DataFrame:
    """Duplicate flag rows (without flag_id / sequence), groups from 0.

    ``gt`` sorted by (id, frame); ``match``: per row of it, the IoU and the row of the detection
    the box owns (:func:`uavdt_refine.rules.owned_overlap`; None: no detections);
    ``sole_detected``: per row, whether it has a detection of its own
    (:func:`uavdt_refine.rules.sole_detected`; None: no detections)."""
    if len(gt) < 2 or config.duplicate_min_frames == 0:
        return empty_rows()
    ident = gt["id"].to_numpy(dtype=np.int64)
    frame = gt["frame"].to_numpy(dtype=np.int64)
    fit = np.zeros(len(gt)) if match is None else np.asarray(match[0], np.float64)
    a, b, iou = twin_pairs(gt, config.duplicate_iou)
    if len(a) == 0:
        return empty_rows()
    # Stretches: consecutive frames of one pair of tracks.
    order = np.lexsort((frame[a], ident[b], ident[a]))
    a, b, iou = a[order], b[order], iou[order]
    step = np.r_[True, (ident[a][1:] != ident[a][:-1]) | (ident[b][1:] != ident[b][:-1])
                 | (frame[a][1:] != frame[a][:-1] + 1)]
    stretch = np.cumsum(step) - 1
    starts = np.flatnonzero(step)
    length = np.diff(np.r_[starts, len(a)])
    ends = starts + length - 1

    first_of_track = pd.Series(frame).groupby(ident).transform("min").to_numpy()
    last_of_track = pd.Series(frame).groupby(ident).transform("max").to_numpy()
    size_of_track = pd.Series(frame).groupby(ident).transform("size").to_numpy()
    sequence_first, sequence_last = frame.min(), frame.max()

    def reaches_end(rows: np.ndarray) -> np.ndarray:
        """Per stretch: it reaches an end of the track of ``rows``: fewer of the track's frames
        lie beyond it on that side than in it."""
        first, last = first_of_track[rows[starts]], last_of_track[rows[starts]]
        start = (frame[rows[starts]] - first < length) & (first > sequence_first)
        end = (last - frame[rows[ends]] < length) & (last < sequence_last)
        return start | end

    a_end, b_end = reaches_end(a), reaches_end(b)
    mean_fit_a = np.bincount(stretch, fit[a]) / length
    mean_fit_b = np.bincount(stretch, fit[b]) / length
    # Which side gives up its boxes (see the module docstring).
    b_worse = (mean_fit_b < mean_fit_a) | (
        (mean_fit_b == mean_fit_a) & (size_of_track[b[starts]] < size_of_track[a[starts]]))
    by_ends = np.where(a_end == b_end, b_worse, b_end)
    clear = np.abs(mean_fit_a - mean_fit_b) > config.duplicate_fit_margin
    remove_b = np.where(clear, mean_fit_b < mean_fit_a, by_ends)
    flagged = (a_end | b_end) & (length >= config.duplicate_min_frames)
    if sole_detected is not None:
        # Two objects close together: the detector sees both, in enough of the stretch.
        apart = np.bincount(stretch, sole_detected[a] & sole_detected[b],
                            minlength=len(starts)) / length
        flagged &= ~(apart >= config.duplicate_apart_fraction)
    if not flagged.any():
        return empty_rows()
    per_pair = flagged[stretch]
    side_b = remove_b[stretch]
    row = np.where(side_b, b, a)[per_pair]
    twin = np.where(side_b, a, b)[per_pair]
    group = stretch[per_pair]
    score = (np.bincount(stretch, iou) / length)[group]
    own_fit = np.where(remove_b, mean_fit_b, mean_fit_a)[group]
    twin_fit = np.where(remove_b, mean_fit_a, mean_fit_b)[group]
    # A box doubled by two tracks at once keeps the flag of its surest stretch.
    best = pd.DataFrame({"row": row, "score": score}).sort_values(
        ["row", "score"], ascending=[True, False], kind="stable").drop_duplicates("row").index
    best = np.sort(best.to_numpy())
    row, twin, group, score = row[best], twin[best], group[best], score[best]
    own_fit, twin_fit, pair_iou = own_fit[best], twin_fit[best], iou[per_pair][best]
    evidence = evidence_strings({
        "twin_id": ident[twin], "twin_iou": pair_iou, "stretch_frames": length[group],
        "detection_iou": own_fit, "twin_detection_iou": twin_fit,
    })
    boxes = gt[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)[row]
    category = (gt["category"].to_numpy(dtype=np.int64)[row] if "category" in gt
                else np.full(len(row), -1, dtype=np.int64))
    _, group = np.unique(group, return_inverse=True)
    result = pd.DataFrame({
        "frame": frame[row], "kind": "duplicate", "left": boxes[:, 0], "top": boxes[:, 1],
        "width": boxes[:, 2], "height": boxes[:, 3], "gt_id": ident[row],
        "proposal_id": np.full(len(row), -1, dtype=np.int64), "group": group.astype(np.int64),
        "score": np.clip(score, 0.0, 1.0), "category": category, "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result


def doubled_stretches(gt: pd.DataFrame, config: RulesConfig | None = None) -> pd.DataFrame:
    """The stretches :func:`find_duplicates` flags in a GT table without detections (so the
    side is the shorter track's unless the ends say otherwise), one row each, in file order:
    ``line`` (1-based, of the stretch's first box in the table as read), ``id``, ``first``,
    ``last``, ``boxes``, ``twin_id`` and ``mean_iou``."""
    columns = ["line", "id", "first", "last", "boxes", "twin_id", "mean_iou"]
    if len(gt) < 2:
        return pd.DataFrame(columns=columns)
    ordered = gt.sort_values(["id", "frame"], kind="stable")
    flags = find_duplicates(ordered.reset_index(drop=True), config or RulesConfig())
    if len(flags) == 0:
        return pd.DataFrame(columns=columns)
    line = pd.Series(np.arange(1, len(gt) + 1), index=pd.MultiIndex.from_arrays(
        [gt["frame"].to_numpy(), gt["id"].to_numpy()]))
    line = line[~line.index.duplicated()]
    stretches = flags.groupby("group").agg(
        id=("gt_id", "first"), first=("frame", "min"), last=("frame", "max"),
        boxes=("frame", "size"), mean_iou=("score", "first"),
        evidence=("evidence", "first")).reset_index(drop=True)
    stretches["twin_id"] = [json.loads(text)["twin_id"] for text in stretches["evidence"]]
    stretches["line"] = line.reindex(pd.MultiIndex.from_arrays(
        [stretches["first"], stretches["id"]])).to_numpy()
    return stretches[columns].sort_values("line", kind="stable", ignore_index=True)
