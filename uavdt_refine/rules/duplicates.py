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

Which box of each frame is the double. In every frame of the stretch one of the two boxes is
wrong, and a track's wrong boxes lie at the end of it that the stretch reaches: the stretch is
all one track's (the one reaching an end), or, where one track's start and the other's end
both fall in it (a handover, or an early start meeting an over-long end), the first part is
the starting track's and the rest the ending track's, split at any frame. Every such
explanation is equally likely beforehand; the detections weigh them frame by frame. A frame's
detection (the one overlapping either box most, by ``support_iou`` at least) overlaps the true
box as this detector overlaps the boxes of objects annotated once in the same sequence, and the
double anyhow (uniformly): the odds that box b is the double there are f(IoU with a) / f(IoU
with b), f the histogram (``FIT_BINS`` bins, one count added to each) of the detection IoU
(:func:`uavdt_refine.rules.owned_overlap`) of the sequence's GT boxes that no other track
doubles. A box's score is the posterior that it is the double, summed over the explanations.

Two vehicles close together can overlap that much too (one partly behind the other, or
parked tight). A detector reports one object once, so where each box is the best GT box of a
detection of its own (:func:`uavdt_refine.rules.sole_detected`), that frame speaks for two
objects: as often as both of two objects are detected (the sequence's rate of sole-detected
boxes among those annotated once, squared) against as often as one object draws two
detections (the rate of boxes annotated once that two detections overlap by
``support_iou``), each rate with one box added either way. Two objects and one object twice
are even beforehand; the score is multiplied by the posterior of one object twice.

A stretch needs ``duplicate_min_frames`` frames (0 disables the rule). Without detections the
explanations stay even (a handover's boxes score by how far they lie from the other track's
end) and no stretch is taken for two objects. The boxes one track gives up in a stretch are one
group; the evidence names the other track (``twin_id``), so a reviewer can also merge the two
ids, and the posterior of one object twice (``one_object``).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, sole_detected
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.rows import empty_rows, evidence_strings

FIT_BINS = 20
"""Bins of the detection-IoU histogram over [0, 1] (0.05 wide) that weighs which box of a
doubled frame the detection belongs to."""


def twin_pairs(gt: pd.DataFrame, same_object_iou: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row positions (a, b) and IoU of the same-frame pairs of GT boxes of different tracks
    (id of a < id of b) that overlap by at least ``same_object_iou``: one object, twice."""
    ident = gt["id"].to_numpy(dtype=np.int64)
    pairs = BoxPairs.of(gt, gt)
    keep = (ident[pairs.a] < ident[pairs.b]) & (pairs.iou >= same_object_iou)
    return pairs.a[keep], pairs.b[keep], pairs.iou[keep]


def fit_log_density(fit: np.ndarray) -> np.ndarray:
    """Log density per ``FIT_BINS`` bin of the detection IoUs ``fit`` of boxes annotated once
    (those above 0: the detected ones), one count added to each bin."""
    counts = np.bincount(fit_bin(fit[fit > 0]), minlength=FIT_BINS) + 1.0
    return np.log(counts / counts.sum() * FIT_BINS)


def fit_bin(iou: np.ndarray) -> np.ndarray:
    """The ``FIT_BINS`` bin of each IoU in [0, 1]."""
    return np.clip((np.asarray(iou) * FIT_BINS).astype(np.int64), 0, FIT_BINS - 1)


def pair_detection_ious(a: np.ndarray, b: np.ndarray, detection_pairs: BoxPairs
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Per twin pair (GT rows a, b): the IoU of the detection that overlaps either box most with
    box a and with box b (0, 0 without one)."""
    table = pd.DataFrame({"gt": detection_pairs.a, "det": detection_pairs.b,
                          "iou": detection_pairs.iou})
    sides = [pd.DataFrame({"pair": np.arange(len(rows)), "gt": rows}).merge(table, on="gt")
             [["pair", "det", "iou"]] for rows in (a, b)]
    both = sides[0].merge(sides[1], on=["pair", "det"], how="outer", suffixes=("_a", "_b"))
    both = both.fillna(0.0)
    both["best"] = np.maximum(both["iou_a"], both["iou_b"])
    pick = both.sort_values(["pair", "best", "det"], ascending=[True, False, True],
                            kind="stable").drop_duplicates("pair")
    iou_a, iou_b = np.zeros(len(a)), np.zeros(len(a))
    where = pick["pair"].to_numpy(dtype=np.int64)
    iou_a[where], iou_b[where] = pick["iou_a"].to_numpy(), pick["iou_b"].to_numpy()
    return iou_a, iou_b


def _log_sum(values: np.ndarray) -> float:
    top = float(np.max(values))
    return top + float(np.log(np.sum(np.exp(values - top))))


def double_posterior(odds_b: np.ndarray, a_start: bool, a_end: bool, b_start: bool,
                     b_end: bool) -> np.ndarray:
    """Per frame of a stretch: the posterior that box b (not a) is the double, over the
    explanations of the module docstring, even beforehand; ``odds_b``: per frame, the log odds
    the detections give for b against a. NaN everywhere: no explanation (no end reached)."""
    count = len(odds_b)
    before = np.r_[0.0, np.cumsum(odds_b)]  # log odds summed over the frames before k
    total = before[-1]
    split = np.arange(1, count)
    logs, b_rows = [], []  # per explanation: log likelihood, which frames b gives up
    frames = np.arange(count)
    if a_start or a_end:
        logs.append(np.array([-total]))
        b_rows.append(np.zeros((1, count), dtype=bool))
    if b_start or b_end:
        logs.append(np.array([total]))
        b_rows.append(np.ones((1, count), dtype=bool))
    if b_start and a_end and count > 1:  # b's early start, then a's over-long end
        logs.append(2.0 * before[split] - total)
        b_rows.append(frames[None, :] < split[:, None])
    if a_start and b_end and count > 1:  # a's early start, then b's over-long end
        logs.append(total - 2.0 * before[split])
        b_rows.append(frames[None, :] >= split[:, None])
    if not logs:
        return np.full(count, np.nan)
    log_likelihood = np.concatenate(logs)
    weight = np.exp(log_likelihood - _log_sum(log_likelihood))
    return weight @ np.concatenate(b_rows).astype(np.float64)


def find_duplicates(gt: pd.DataFrame, config: RulesConfig,
                    match: tuple[np.ndarray, np.ndarray] | None = None,
                    detection_pairs: BoxPairs | None = None) -> pd.DataFrame:
    """Duplicate flag rows (without flag_id / sequence), groups from 0.

    ``gt`` sorted by (id, frame); ``match``: per row of it, the IoU and the row of the detection
    the box owns (:func:`uavdt_refine.rules.owned_overlap`; None: no detections);
    ``detection_pairs``: ``BoxPairs.of(gt, detections)`` (None: no detections)."""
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
    sequence_first, sequence_last = frame.min(), frame.max()

    def reaches(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per stretch: it reaches the start, the end of the track of ``rows``: fewer of the
        track's frames lie beyond it on that side than in it."""
        first, last = first_of_track[rows[starts]], last_of_track[rows[starts]]
        start = (frame[rows[starts]] - first < length) & (first > sequence_first)
        end = (last - frame[rows[ends]] < length) & (last < sequence_last)
        return start, end

    (a_start, a_end), (b_start, b_end) = reaches(a), reaches(b)
    odds_b = np.zeros(len(a))
    one_object = np.ones(len(starts))
    if detection_pairs is not None and detection_pairs.size_b:
        once = np.ones(len(gt), dtype=bool)
        once[a] = once[b] = False
        density = fit_log_density(fit[once])
        iou_a, iou_b = pair_detection_ious(a, b, detection_pairs)
        seen = np.maximum(iou_a, iou_b) >= config.support_iou
        odds_b = np.where(seen, density[fit_bin(iou_a)] - density[fit_bin(iou_b)], 0.0)
        # Two objects close together: the frames where the detector sees both.
        sole = sole_detected(detection_pairs, config.support_iou)
        covering = np.bincount(detection_pairs.a[detection_pairs.iou >= config.support_iou],
                               minlength=len(gt))
        both_seen = (sole[once].sum() + 1.0) / (once.sum() + 2.0)
        both_seen *= both_seen
        one_seen_twice = ((covering[once] >= 2).sum() + 1.0) / (once.sum() + 2.0)
        apart = np.bincount(stretch, sole[a] & sole[b], minlength=len(starts))
        log_two = (apart * np.log(both_seen / one_seen_twice)
                   + (length - apart) * np.log((1.0 - both_seen) / (1.0 - one_seen_twice)))
        one_object = 1.0 / (1.0 + np.exp(np.clip(log_two, -700.0, 700.0)))
    posterior_b = np.full(len(a), np.nan)
    for index, (first, count) in enumerate(zip(starts, length, strict=True)):
        if count >= config.duplicate_min_frames:
            posterior_b[first:first + count] = double_posterior(
                odds_b[first:first + count], a_start[index], a_end[index], b_start[index],
                b_end[index])
    posterior_b = posterior_b * one_object[stretch]
    posterior_a = np.where(np.isnan(posterior_b), np.nan,
                           one_object[stretch] - posterior_b)
    flagged_pairs = ~np.isnan(posterior_b)
    if not flagged_pairs.any():
        return empty_rows()
    # Each twin pair gives two candidate boxes (either may be the double), one group per
    # stretch and side; a side can give up boxes only where the stretch reaches its end.
    a_may = flagged_pairs & (a_start | a_end)[stretch]
    b_may = flagged_pairs & (b_start | b_end)[stretch]
    pair = np.r_[np.flatnonzero(a_may), np.flatnonzero(b_may)]
    side_b = np.r_[np.zeros(a_may.sum(), dtype=bool), np.ones(b_may.sum(), dtype=bool)]
    row = np.where(side_b, b[pair], a[pair])
    twin = np.where(side_b, a[pair], b[pair])
    score = np.where(side_b, posterior_b[pair], posterior_a[pair])
    group = 2 * stretch[pair] + side_b
    size = np.maximum(np.bincount(group, minlength=2 * len(starts)), 1)
    own_fit = (np.bincount(group, fit[row], minlength=2 * len(starts)) / size)[group]
    twin_fit = (np.bincount(group, fit[twin], minlength=2 * len(starts)) / size)[group]
    # A box doubled by two tracks at once keeps the flag of its surest stretch.
    best = pd.DataFrame({"row": row, "score": score}).sort_values(
        ["row", "score"], ascending=[True, False], kind="stable").drop_duplicates("row").index
    best = np.sort(best.to_numpy())
    row, twin, group, score = row[best], twin[best], group[best], score[best]
    own_fit, twin_fit, pair = own_fit[best], twin_fit[best], pair[best]
    evidence = evidence_strings({
        "twin_id": ident[twin], "twin_iou": iou[pair], "stretch_frames": length[stretch[pair]],
        "detection_iou": own_fit, "twin_detection_iou": twin_fit,
        "one_object": one_object[stretch[pair]],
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
    return result.sort_values(["group", "frame"], kind="stable", ignore_index=True)


def doubled_stretches(gt: pd.DataFrame, config: RulesConfig | None = None) -> pd.DataFrame:
    """The stretches :func:`find_duplicates` flags in a GT table without detections (so the
    ends alone say which track is the double: a handover's first part is the starting track's,
    the rest the ending track's), the boxes scoring ``min_removal_score`` or more, one row per
    stretch and track, in file order: ``line`` (1-based, of the stretch's first box in the
    table as read), ``id``, ``first``, ``last``, ``boxes``, ``twin_id`` and ``mean_iou`` (of
    the two tracks' boxes over those frames)."""
    columns = ["line", "id", "first", "last", "boxes", "twin_id", "mean_iou"]
    if len(gt) < 2:
        return pd.DataFrame(columns=columns)
    config = config or RulesConfig()
    ordered = gt.sort_values(["id", "frame"], kind="stable")
    flags = find_duplicates(ordered.reset_index(drop=True), config)
    flags = flags[flags["score"] >= config.min_removal_score]
    if len(flags) == 0:
        return pd.DataFrame(columns=columns)
    line = pd.Series(np.arange(1, len(gt) + 1), index=pd.MultiIndex.from_arrays(
        [gt["frame"].to_numpy(), gt["id"].to_numpy()]))
    line = line[~line.index.duplicated()]
    evidence = [json.loads(text) for text in flags["evidence"]]
    flags = flags.assign(twin_id=[item["twin_id"] for item in evidence],
                         twin_iou=[item["twin_iou"] for item in evidence])
    stretches = flags.groupby("group").agg(
        id=("gt_id", "first"), first=("frame", "min"), last=("frame", "max"),
        boxes=("frame", "size"), mean_iou=("twin_iou", "mean"),
        twin_id=("twin_id", "first")).reset_index(drop=True)
    stretches["line"] = line.reindex(pd.MultiIndex.from_arrays(
        [stretches["first"], stretches["id"]])).to_numpy()
    return stretches[columns].sort_values("line", kind="stable", ignore_index=True)
