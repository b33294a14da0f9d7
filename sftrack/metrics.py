"""Multi-object tracking metrics: CLEAR MOT, identity (IDF1), MT/PT/ML, fragmentations, HOTA.

The numbers are those of py-motmetrics 1.4 (``mm.utils.compare_to_groundtruth(gt, pred, "iou",
distth=1 - iou_threshold)`` then ``mm.metrics.create().compute(...)``), reproduced exactly, and
HOTA as TrackEval computes it (:mod:`sftrack.hota`); the tests check both against the reference
packages. The implementation never loops over box pairs in Python: all same-frame overlaps of a
sequence come from one vectorised cross join (:mod:`sftrack.matching`), and only the rare frames
where boxes compete for a match run the reference's frame-by-frame procedure.

Conventions, following py-motmetrics:

* A ground-truth box (GT) and a predicted box may match when ``1 - IoU <= 1 - iou_threshold``
  (IoU >= 0.5 by default). Per frame, matches from the previous frames are kept first if still
  admissible (GT rows visited in input order); the remaining boxes get a Hungarian assignment
  with the most matches, then the smallest total ``1 - IoU``.
* An ID switch is counted when a GT is matched to a different predicted id than at its last
  match (any earlier frame; no time limit). ``matches`` counts the other matches.
  ``transfers``, ``ascends`` and ``migrates`` are py-motmetrics' extra identity events.
* ``motp`` is py-motmetrics' MOTP: the mean *distance* ``1 - IoU`` over matched pairs (lower is
  better); ``motp_iou = 1 - motp`` is the MOTChallenge-style mean IoU.
* ``mota = 1 - (fn + fp + id_switches) / gt_boxes``; ``precision`` and ``recall`` are detection
  ratios over matched pairs (switches included).
* IDF1: one global GT-id-to-predicted-id assignment maximising the number of frames where the two
  boxes are an admissible pair (``idtp``); ``idf1 = 2 idtp / (gt_boxes + pred_boxes)``.
* MT/PT/ML: a GT track is mostly tracked when matched in >= 80% of its boxes, mostly lost when
  matched in < 20%, partially tracked otherwise. ``fragmentations``: per GT track, the runs of
  unmatched boxes between its first and last matched box (consecutive in the track's own boxes).
* Frames counted: those with any GT box or any (kept) predicted box.

Ignore regions (UAVDT ``SEQ_gt_ignore.txt``). Applied before any counting:

1. GT and predictions of the sequence are matched per frame with the same admissibility rule and
   Hungarian assignment as above, without history (:func:`sftrack.matching.match_boxes_per_frame`).
2. Each prediction left unmatched whose area lies at least ``ignore_coverage`` (50%) inside one
   ignore region of the same frame (intersection / prediction area, one region at a time) is
   removed; ``ignored_predictions`` counts them.
3. Every metric, HOTA included, is computed on the remaining predictions. Matched predictions
   always stay, so an ignore region can remove false positives but never a true positive. GT
   boxes are never removed (UAVDT's ``_gt.txt`` already excludes ignored objects).

Category filter: with ``category=c`` only GT boxes and predictions of class ``c`` are kept, and the
sequence is scored as if the others did not exist. Both tables then need a ``category`` column;
predictions of unknown class (< 1) make a category filter an error rather than silently vanish.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sftrack.hota import ALPHA_FIELDS, combine_hota, hota_sequence, hota_summary
from sftrack.hota import max_weight_matching as _max_weight_matching
from sftrack.matching import (
    admissible_pairs,
    assign_pairs,
    check_iou_threshold,
    frame_pair_coverage,
    frame_pair_ious,
    order_by,
    solve_assignment,
)

#: Result columns in display order: the paper's (MOTA, IDF1, IDs, FP, FN, MT, ML) first.
METRIC_COLUMNS = (
    "mota", "idf1", "id_switches", "fp", "fn", "mt", "ml",
    "hota", "deta", "assa", "motp", "motp_iou", "idp", "idr", "precision", "recall", "pt",
    "fragmentations", "transfers", "ascends", "migrates", "matches", "detections",
    "idtp", "idfp", "idfn", "gt_boxes", "gt_tracks", "pred_boxes", "pred_tracks", "frames",
    "ignored_predictions", "detre", "detpr", "assre", "asspr", "loca", "hota0", "loca0",
)
#: Columns that are counts (integers).
COUNT_COLUMNS = (
    "id_switches", "fp", "fn", "mt", "ml", "pt", "fragmentations", "transfers", "ascends",
    "migrates", "matches", "detections", "idtp", "idfp", "idfn", "gt_boxes", "gt_tracks",
    "pred_boxes", "pred_tracks", "frames", "ignored_predictions",
)
_HOTA_KEYS = ("hota", "deta", "assa", "detre", "detpr", "assre", "asspr", "loca", "hota0", "loca0")


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation options besides the IoU threshold; defaults follow MOTChallenge / UAVDT practice.

    ignore_coverage: a prediction not matched to GT is dropped when at least this fraction of its
        area lies inside one ignore region. Lower drops more borderline false positives.
    mostly_tracked: a GT track matched in at least this fraction of its boxes counts as MT.
    mostly_lost: a GT track matched in less than this fraction counts as ML.
    hota: also compute HOTA/DetA/AssA (about a third of the evaluation time).
    """

    ignore_coverage: float = 0.5
    mostly_tracked: float = 0.8
    mostly_lost: float = 0.2
    hota: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.ignore_coverage <= 1.0:
            raise ValueError(f"ignore_coverage must be in (0, 1], got {self.ignore_coverage!r}")
        if not 0.0 <= self.mostly_lost <= self.mostly_tracked <= 1.0:
            raise ValueError(
                "need 0 <= mostly_lost <= mostly_tracked <= 1, got "
                f"mostly_lost={self.mostly_lost!r}, mostly_tracked={self.mostly_tracked!r}"
            )


@dataclass(frozen=True)
class _Boxes:
    frames: np.ndarray
    ids: np.ndarray
    boxes: np.ndarray
    categories: np.ndarray | None

    def take(self, rows: np.ndarray) -> _Boxes:
        return _Boxes(self.frames[rows], self.ids[rows], self.boxes[rows],
                      None if self.categories is None else self.categories[rows])


def evaluate_sequence(
    gt: pd.DataFrame | np.ndarray,
    pred: pd.DataFrame | np.ndarray,
    ignore_regions: pd.DataFrame | np.ndarray | None = None,
    iou_threshold: float = 0.5,
    *,
    category: int | None = None,
    config: EvalConfig | None = None,
) -> dict:
    """All metrics of one sequence as a dict (keys :data:`METRIC_COLUMNS`, plus ``hota_alpha``).

    ``gt`` and ``pred``: DataFrames with columns frame, id (or track_id), left, top, width, height
    and optionally category; or arrays of shape (N, >= 6) in MOTChallenge column order (frame,
    id, left, top, width, height, ...). At most one box per id per frame. ``ignore_regions``:
    DataFrame with frame, left, top, width, height, or an (N, >= 6) array like UAVDT's
    ``_gt_ignore.txt`` (frame, region id, left, top, width, height, ...). ``category``: keep only
    this class (see the module docstring). ``hota_alpha`` holds the per-alpha HOTA arrays that
    :func:`combine` needs.
    """
    check_iou_threshold(iou_threshold)
    config = config or EvalConfig()
    gt_boxes = _as_boxes(gt, "gt")
    pred_boxes = _as_boxes(pred, "pred")
    if category is not None:
        gt_boxes = _filter_category(gt_boxes, category, "gt")
        pred_boxes = _filter_category(pred_boxes, category, "pred")
    regions = _as_regions(ignore_regions)

    pair_min = 0.0 if config.hota else max(float(iou_threshold) - 1e-9, 0.0)
    pairs = frame_pair_ious(gt_boxes.frames, gt_boxes.boxes, pred_boxes.frames, pred_boxes.boxes,
                            min_iou=pair_min)
    ignored = 0
    if regions is not None and len(regions[0]) and len(pred_boxes.frames):
        keep_pred = _outside_ignore_regions(pred_boxes, regions, pairs, iou_threshold,
                                            config.ignore_coverage)
        ignored = int((~keep_pred).sum())
        if ignored:
            pred_boxes, pairs = _drop_predictions(pred_boxes, pairs, keep_pred)

    result = _clear_and_identity(gt_boxes, pred_boxes, pairs, iou_threshold, config)
    result["ignored_predictions"] = ignored
    if config.hota:
        alpha = hota_sequence(gt_boxes.frames, gt_boxes.ids, gt_boxes.boxes,
                              pred_boxes.frames, pred_boxes.ids, pred_boxes.boxes, pairs=pairs)
        result.update(hota_summary(alpha))
        result["hota_alpha"] = alpha
    else:
        result.update({key: float("nan") for key in _HOTA_KEYS})
    return result


def combine(results: Iterable[Mapping]) -> dict:
    """Combine per-sequence results into overall metrics, as py-motmetrics' ``OVERALL`` row and
    TrackEval's ``COMBINED_SEQ`` do: counts add up, ratios are recomputed from the sums, MOTP is
    weighted by matched pairs and HOTA's association terms by HOTA TPs.

    One deliberate difference: a sequence without any match has MOTP NaN, and py-motmetrics
    lets that NaN poison the overall MOTP; here such sequences carry no weight instead."""
    results = list(results)
    total = {key: int(sum(r[key] for r in results)) for key in COUNT_COLUMNS}
    detections = total["detections"]
    motp_weighted = sum(r["motp"] * r["detections"] for r in results if r["detections"])
    total["motp"] = _divide(motp_weighted, detections)
    total["motp_iou"] = 1.0 - total["motp"]
    _ratios(total)
    alphas = [r["hota_alpha"] for r in results if "hota_alpha" in r]
    if results and len(alphas) == len(results):
        combined = combine_hota(alphas)
        total.update(hota_summary(combined))
        total["hota_alpha"] = combined
    else:
        total.update({key: float("nan") for key in _HOTA_KEYS})
    return total


def evaluate(
    sequences: Mapping[str, tuple] | Iterable[tuple],
    iou_threshold: float = 0.5,
    *,
    category: int | None = None,
    config: EvalConfig | None = None,
) -> pd.DataFrame:
    """Evaluate several sequences: a table with one row per sequence and a ``COMBINED`` row.

    ``sequences`` yields ``(name, gt, pred, ignore_regions)`` tuples (``ignore_regions`` may be
    None), or maps name -> ``(gt, pred, ignore_regions)``. A generator is consumed one sequence at
    a time, so memory holds one sequence's working set. Columns: :data:`METRIC_COLUMNS`.
    """
    if isinstance(sequences, Mapping):
        sequences = ((name, *value) for name, value in sequences.items())
    names, rows = [], []
    for name, gt, pred, ignore in sequences:
        result = evaluate_sequence(gt, pred, ignore, iou_threshold, category=category,
                                   config=config)
        names.append(str(name))
        rows.append(result)
    rows.append(combine(rows))
    names.append("COMBINED")
    table = pd.DataFrame([{key: row[key] for key in METRIC_COLUMNS} for row in rows],
                         index=pd.Index(names, name="sequence"))
    return table.astype({key: np.int64 for key in COUNT_COLUMNS})


# --- CLEAR MOT and identity ------------------------------------------------------------------


def _clear_and_identity(gt: _Boxes, pred: _Boxes, pairs, iou_threshold: float,
                        config: EvalConfig) -> dict:
    gt_row, pred_row, iou = pairs
    admissible = admissible_pairs(iou, iou_threshold)
    pair_g, pair_p = gt_row[admissible], pred_row[admissible]
    pair_d = 1.0 - iou[admissible]
    n_gt, n_pred = len(gt.frames), len(pred.frames)
    _, gt_code = np.unique(gt.ids, return_inverse=True)
    _, pred_code = np.unique(pred.ids, return_inverse=True)
    gt_code = gt_code.astype(np.int64)
    pred_code = pred_code.astype(np.int64)

    matched_pair = _clear_assignment(gt.frames, gt_code, pred.frames, pred_code,
                                     pair_g, pair_p, pair_d)
    matched = matched_pair >= 0
    match = np.full(n_gt, -1, dtype=np.int64)
    match[matched] = pair_p[matched_pair[matched]]

    events = _identity_events(gt.frames, gt_code, pred_code, match)
    detections = int(matched.sum())
    result = {
        "frames": int(len(np.union1d(gt.frames, pred.frames))),
        "gt_boxes": n_gt,
        "gt_tracks": int(len(np.unique(gt_code))),
        "pred_boxes": n_pred,
        "pred_tracks": int(len(np.unique(pred_code))),
        "detections": detections,
        "id_switches": events["switches"],
        "matches": detections - events["switches"],
        "transfers": events["transfers"],
        "ascends": events["ascends"],
        "migrates": events["migrates"],
        "fp": n_pred - detections,
        "fn": n_gt - detections,
        "motp": _divide(float(pair_d[matched_pair[matched]].sum()), detections),
    }
    result["motp_iou"] = 1.0 - result["motp"]

    track_total = np.bincount(gt_code, minlength=result["gt_tracks"])
    track_matched = np.bincount(gt_code[matched], minlength=result["gt_tracks"])
    ratio = track_matched / np.maximum(track_total, 1)
    result["mt"] = int((ratio >= config.mostly_tracked).sum())
    result["ml"] = int((ratio < config.mostly_lost).sum())
    result["pt"] = result["gt_tracks"] - result["mt"] - result["ml"]
    result["fragmentations"] = _fragmentations(gt.frames, gt_code, matched)

    idtp = _identity_true_positives(gt_code[pair_g], pred_code[pair_p])
    result["idtp"] = idtp
    result["idfn"] = n_gt - idtp
    result["idfp"] = n_pred - idtp
    _ratios(result)
    return result


def _ratios(result: dict) -> None:
    """Fill the ratio metrics from the counts (shared by sequences and the combined row)."""
    gt_boxes, detections = result["gt_boxes"], result["detections"]
    result["mota"] = 1.0 - _divide(result["fn"] + result["id_switches"] + result["fp"], gt_boxes)
    result["precision"] = _divide(detections, result["fp"] + detections)
    result["recall"] = _divide(detections, gt_boxes)
    result["idp"] = _divide(result["idtp"], result["idtp"] + result["idfp"])
    result["idr"] = _divide(result["idtp"], result["idtp"] + result["idfn"])
    result["idf1"] = _divide(2 * result["idtp"], gt_boxes + result["pred_boxes"])


def _clear_assignment(gt_frame, gt_code, pred_frame, pred_code, pair_g, pair_p, pair_d):
    """Per GT row, the admissible pair it is matched through (-1: missed), as
    ``MOTAccumulator.update`` decides the matches.

    A pair that is the only admissible pair of both its boxes is matched whatever the history
    (if not continued in step 1, the max-cardinality Hungarian step takes it). Only frames with
    competing pairs need the history, and they are replayed in frame order with py-motmetrics'
    own procedure on the frame's full distance matrix, so ties resolve identically.
    """
    n_gt, n_pred = len(gt_frame), len(pred_frame)
    match = np.full(n_gt, -1, dtype=np.int64)
    if len(pair_g) == 0:
        return match
    degree_g = np.bincount(pair_g, minlength=n_gt)
    degree_p = np.bincount(pair_p, minlength=n_pred)
    alone = (degree_g[pair_g] == 1) & (degree_p[pair_p] == 1)
    match[pair_g[alone]] = np.flatnonzero(alone)
    if alone.all():
        return match

    all_frames = np.union1d(gt_frame, pred_frame)
    span = len(all_frames) + 1
    # History of the unconditional matches: key = GT id code * span + frame rank, sorted.
    fixed_key = gt_code[pair_g[alone]] * span + np.searchsorted(all_frames, gt_frame[pair_g[alone]])
    order = np.argsort(fixed_key)  # keys are unique: one match per GT row
    fixed_key = fixed_key[order]
    fixed_pred = pred_code[pair_p[alone]][order]
    # A sentinel key (-1, below every real key and of no GT id) keeps the lookups below simple.
    fixed_key = np.concatenate([[-1], fixed_key])
    fixed_pred = np.concatenate([[-1], fixed_pred])
    # Latest match made while replaying frames, per GT id code: frame rank and predicted id code.
    replay_rank = np.full(int(gt_code.max()) + 1, -1, dtype=np.int64)
    replay_pred = np.full(int(gt_code.max()) + 1, -1, dtype=np.int64)

    gt_by_frame = order_by(gt_frame)
    gt_sorted_frames = gt_frame[gt_by_frame]
    pred_by_frame = order_by(pred_frame)
    pred_sorted_frames = pred_frame[pred_by_frame]
    pair_frames = gt_frame[pair_g]
    for frame in np.unique(gt_frame[pair_g[~alone]]):
        rows = gt_by_frame[np.searchsorted(gt_sorted_frames, frame, "left"):
                           np.searchsorted(gt_sorted_frames, frame, "right")]
        cols = pred_by_frame[np.searchsorted(pred_sorted_frames, frame, "left"):
                             np.searchsorted(pred_sorted_frames, frame, "right")]
        first = np.searchsorted(pair_frames, frame, "left")
        last = np.searchsorted(pair_frames, frame, "right")
        local_rows = np.searchsorted(rows, pair_g[first:last])
        local_cols = np.searchsorted(cols, pair_p[first:last])
        distances = np.full((len(rows), len(cols)), np.nan)
        distances[local_rows, local_cols] = pair_d[first:last]
        pair_at = np.full((len(rows), len(cols)), -1, dtype=np.int64)
        pair_at[local_rows, local_cols] = np.arange(first, last)
        rank = int(np.searchsorted(all_frames, frame))

        # Last matched prediction id of each GT before this frame (-1: never matched).
        codes = gt_code[rows]
        position = np.searchsorted(fixed_key, codes * span + rank, "left") - 1
        known = fixed_key[position] // span == codes
        previous = np.where(known, fixed_pred[position], -1)
        newer = replay_rank[codes] > np.where(known, fixed_key[position] % span, -1)
        previous = np.where(newer, replay_pred[codes], previous)

        # Step 1: continue earlier matches that are still admissible. Rows are visited in input
        # order and each row can only want the one column carrying its previous id, so the first
        # row wanting a column gets it.
        col_codes = pred_code[cols]
        by_code = np.argsort(col_codes)
        slot = np.minimum(np.searchsorted(col_codes[by_code], previous), len(cols) - 1)
        candidate = by_code[slot]
        wants = (previous >= 0) & (col_codes[candidate] == previous)
        wants &= np.isfinite(distances[np.arange(len(rows)), candidate])
        wanting = np.flatnonzero(wants)
        _, first_wanting = np.unique(candidate[wanting], return_index=True)
        winners = wanting[first_wanting]
        chosen_col = np.full(len(rows), -1, dtype=np.int64)
        chosen_col[winners] = candidate[winners]
        # Step 2: Hungarian assignment of the rest.
        distances[winners, :] = np.nan
        distances[:, candidate[winners]] = np.nan
        picked_rows, picked_cols = solve_assignment(distances)
        chosen_col[picked_rows] = picked_cols

        hit = chosen_col >= 0
        match[rows] = np.where(hit, pair_at[np.arange(len(rows)), np.maximum(chosen_col, 0)], -1)
        replay_rank[codes[hit]] = rank
        replay_pred[codes[hit]] = col_codes[chosen_col[hit]]
    return match


def _identity_events(gt_frame, gt_code, pred_code, match) -> dict[str, int]:
    """Switches, transfers, ascends and migrates from the final matches, vectorised.

    A match continues its GT's previous match (same predicted id) or it was made by the
    Hungarian step; only the latter can be a switch (GT's previous id differs) or a transfer
    (the predicted id's previous Hungarian-step GT differs).
    """
    rows = np.flatnonzero(match >= 0)
    counts = {"switches": 0, "transfers": 0, "ascends": 0, "migrates": 0}
    if len(rows) == 0:
        return counts
    frame = gt_frame[rows]
    gt_id = gt_code[rows]
    pred_id = pred_code[match[rows]]

    by_gt = order_by(gt_id, frame, unique=True)
    same_gt = np.zeros(len(rows), dtype=bool)
    same_gt[1:] = gt_id[by_gt][1:] == gt_id[by_gt][:-1]
    previous_pred = np.full(len(rows), -1, dtype=np.int64)
    previous_pred[1:] = pred_id[by_gt][:-1]
    continued_sorted = same_gt & (previous_pred == pred_id[by_gt])
    switch_sorted = same_gt & ~continued_sorted
    continued = np.empty(len(rows), dtype=bool)
    continued[by_gt] = continued_sorted
    switch = np.empty(len(rows), dtype=bool)
    switch[by_gt] = switch_sorted
    first_of_gt = np.empty(len(rows), dtype=bool)
    first_of_gt[by_gt] = ~same_gt

    by_pred = order_by(pred_id, frame, unique=True)
    first_of_pred_sorted = np.ones(len(rows), dtype=bool)
    first_of_pred_sorted[1:] = pred_id[by_pred][1:] != pred_id[by_pred][:-1]
    first_of_pred = np.empty(len(rows), dtype=bool)
    first_of_pred[by_pred] = first_of_pred_sorted

    hungarian = np.flatnonzero(~continued)
    order = hungarian[order_by(pred_id[hungarian], frame[hungarian], unique=True)]
    transfer_sorted = np.zeros(len(order), dtype=bool)
    transfer_sorted[1:] = (pred_id[order][1:] == pred_id[order][:-1]) & (
        gt_id[order][1:] != gt_id[order][:-1])
    transfer = np.zeros(len(rows), dtype=bool)
    transfer[order] = transfer_sorted

    counts["switches"] = int(switch.sum())
    counts["ascends"] = int((switch & first_of_pred).sum())
    counts["transfers"] = int(transfer.sum())
    counts["migrates"] = int((transfer & first_of_gt).sum())
    return counts


def _fragmentations(gt_frame, gt_code, matched) -> int:
    """Runs of misses between a GT track's first and last matched box, summed over tracks."""
    if len(gt_frame) == 0:
        return 0
    order = order_by(gt_code, gt_frame, unique=True)
    track = gt_code[order]
    tracked = matched[order]
    position = np.arange(len(order))
    last_tracked = np.full(int(track.max()) + 1, -1, dtype=np.int64)
    np.maximum.at(last_tracked, track[tracked], position[tracked])
    starts_miss = np.zeros(len(order), dtype=bool)
    starts_miss[1:] = (track[1:] == track[:-1]) & tracked[:-1] & ~tracked[1:]
    return int((starts_miss & (position < last_tracked[track])).sum())


def _identity_true_positives(gt_ids: np.ndarray, pred_ids: np.ndarray) -> int:
    """IDTP: the best one-to-one GT-id/predicted-id assignment by co-occurrence count."""
    if len(gt_ids) == 0:
        return 0
    span = int(pred_ids.max()) + 1
    pair, count = np.unique(gt_ids * span + pred_ids, return_counts=True)
    chosen = _max_weight_matching(pair // span, pair % span, count.astype(np.float64))
    return int(count[chosen].sum())


# --- ignore regions and inputs ---------------------------------------------------------------


def _outside_ignore_regions(pred: _Boxes, regions, pairs, iou_threshold: float,
                            coverage_needed: float) -> np.ndarray:
    """Mask of predictions to keep: matched ones, and unmatched ones not inside an ignore region."""
    region_frames, region_boxes = regions
    box_row, _, coverage = frame_pair_coverage(pred.frames, pred.boxes, region_frames,
                                               region_boxes)
    best = np.zeros(len(pred.frames))
    np.maximum.at(best, box_row, coverage)
    inside = best >= coverage_needed
    if not inside.any():
        return np.ones(len(pred.frames), dtype=bool)
    # Matching decomposes by frame: only frames holding a candidate for removal need it.
    gt_row, pred_row, iou = pairs
    relevant = admissible_pairs(iou, iou_threshold) & np.isin(
        pred.frames[pred_row], np.unique(pred.frames[inside]))
    chosen = assign_pairs(gt_row[relevant], pred_row[relevant], 1.0 - iou[relevant])
    matched = np.zeros(len(pred.frames), dtype=bool)
    matched[pred_row[relevant][chosen]] = True
    return matched | ~inside


def _drop_predictions(pred: _Boxes, pairs, keep: np.ndarray):
    gt_row, pred_row, iou = pairs
    new_index = np.cumsum(keep) - 1
    kept_pairs = keep[pred_row]
    return pred.take(np.flatnonzero(keep)), (gt_row[kept_pairs], new_index[pred_row[kept_pairs]],
                                             iou[kept_pairs])


def _as_boxes(table, name: str) -> _Boxes:
    if isinstance(table, pd.DataFrame):
        id_column = "id" if "id" in table.columns else "track_id"
        missing = [c for c in ("frame", id_column, "left", "top", "width", "height")
                   if c not in table.columns]
        if missing:
            raise ValueError(f"{name} table lacks column(s) {', '.join(missing)}")
        frames = table["frame"].to_numpy()
        ids = table[id_column].to_numpy()
        boxes = table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
        categories = (table["category"].to_numpy() if "category" in table.columns else None)
    else:
        values = np.asarray(table, dtype=np.float64)
        if values.size == 0:
            values = values.reshape(0, 6)
        if values.ndim != 2 or values.shape[1] < 6:
            raise ValueError(f"{name} array must have shape (N, >= 6), got {values.shape}")
        frames, ids, boxes, categories = values[:, 0], values[:, 1], values[:, 2:6], None
    frames = _integers(frames, f"{name} frame")
    ids = _integers(ids, f"{name} id")
    boxes = np.ascontiguousarray(boxes, dtype=np.float64)
    if not np.isfinite(boxes).all():
        row = int(np.flatnonzero(~np.isfinite(boxes).all(axis=1))[0])
        raise ValueError(f"{name} row {row}: box is not finite ({boxes[row].tolist()})")
    if (boxes[:, 2:] < 0).any():
        row = int(np.flatnonzero((boxes[:, 2:] < 0).any(axis=1))[0])
        raise ValueError(f"{name} row {row}: negative width or height ({boxes[row].tolist()})")
    if categories is not None:
        categories = _integers(categories, f"{name} category")
    _check_unique(frames, ids, name)
    return _Boxes(frames, ids, boxes, categories)


def _as_regions(table) -> tuple[np.ndarray, np.ndarray] | None:
    if table is None:
        return None
    if isinstance(table, pd.DataFrame):
        missing = [c for c in ("frame", "left", "top", "width", "height") if c not in table.columns]
        if missing:
            raise ValueError(f"ignore_regions table lacks column(s) {', '.join(missing)}")
        frames = table["frame"].to_numpy()
        boxes = table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    else:
        values = np.asarray(table, dtype=np.float64)
        if values.size == 0:
            values = values.reshape(0, 6)
        if values.ndim != 2 or values.shape[1] < 6:
            raise ValueError(f"ignore_regions array must have shape (N, >= 6), got {values.shape}")
        frames, boxes = values[:, 0], values[:, 2:6]
    if not np.isfinite(boxes).all():
        raise ValueError("ignore_regions contain a non-finite box")
    return _integers(frames, "ignore_regions frame"), np.ascontiguousarray(boxes)


def _filter_category(boxes: _Boxes, category: int, name: str) -> _Boxes:
    if boxes.categories is None:
        raise ValueError(f"category filter needs a category column in {name}")
    unknown = boxes.categories < 1
    if unknown.any():
        raise ValueError(
            f"category filter: {int(unknown.sum())} {name} rows have an unknown category "
            f"(e.g. {int(boxes.categories[unknown][0])}); evaluate with all categories instead"
        )
    return boxes.take(np.flatnonzero(boxes.categories == int(category)))


def _integers(values: np.ndarray, what: str) -> np.ndarray:
    values = np.asarray(values)
    if values.dtype.kind in "iub":
        return values.astype(np.int64)
    values = values.astype(np.float64)
    bad = ~np.isfinite(values) | (values != np.round(values))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{what} must be an integer, row {row} has {values[row]!r}")
    return values.astype(np.int64)


def _check_unique(frames: np.ndarray, ids: np.ndarray, name: str) -> None:
    if len(frames) < 2:
        return
    order = order_by(frames, ids)
    repeated = (frames[order][1:] == frames[order][:-1]) & (ids[order][1:] == ids[order][:-1])
    if repeated.any():
        row = int(order[1:][repeated][0])
        raise ValueError(
            f"{name} has id {int(ids[row])} twice in frame {int(frames[row])} (row {row})"
        )


def _divide(numerator: float, denominator: float) -> float:
    """numerator / denominator with NumPy semantics (nan or inf, no warning) like py-motmetrics."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.true_divide(numerator, denominator))


__all__ = [
    "ALPHA_FIELDS", "COUNT_COLUMNS", "METRIC_COLUMNS", "EvalConfig", "combine", "evaluate",
    "evaluate_sequence",
]
