"""The benchmarks' truth: matching a scan's flags to the injected errors, and the figures.

Scoring is box-level against ``truth/injected.csv``:

- additions (``missing`` + ``gap`` flags, and ``excluded`` ones where the scan makes them)
  against the injected ``missing_box``, ``missing_track``, ``gap`` and ``excluded_track``
  boxes that the clean ``SEQ_gt.txt`` holds: an injected box is
  found when a flag of the same frame overlaps it with IoU >= 0.5; a flag is correct when it
  overlaps an injected box so. Flags on boxes that the clean whole file holds but the clean gt
  file leaves out (partly out of view) count neither way. Nor do boxes dropped inside an
  ignore region (at least ``RulesConfig.ignore_overlap`` of the box in one): UAVDT's
  annotators stop there on purpose (in the real GT, 25 of the 117 holes in the tracks pass
  through an ignore region, which holds 0.35% of the boxes), an evaluation drops a tracker's
  unmatched boxes there, and the scan respects ignore regions by design, so such a drop is not
  an error a reviewer should be sent to. The synthetic truth annotates moving cars through its
  ignore regions, so its seeds hold 0-7.5% of their dropped boxes there;
  ``recall_counting_ignore_regions`` keeps the figure that counts them (as misses: the scan
  flags none). ``missed_by_cause`` says why the other missed boxes were missed
  (``MISSED_CAUSES``).
- removals (``out_of_span`` + ``spurious`` + ``duplicate`` flags, which name GT boxes exactly)
  against the injected ``early_start``, ``late_end`` and ``spurious_track`` boxes, by (frame,
  id). Flags on boxes that the clean gt file itself annotates twice (another clean track's box
  overlaps it by ``RulesConfig.duplicate_iou`` in that frame: 2,074 boxes, 0.27% of the real
  UAVDT GT) count neither way (``neutral_flags``).
- drift (``drift`` flags) against the injected ``drift`` boxes (the true boxes of drifted
  annotations), by (frame, id): a flag is correct when it sits on a drifted (frame, id) and its
  box overlaps the true box with IoU >= 0.5. Recall counts the drifted boxes that are wrong by
  the same measure (published box IoU < 0.5 with the true box); the barely moved boxes at the
  ends of a stretch count only for precision. A missing flag on a drifted box's true place, or
  a removal flag on a drifted GT box, is an error of the other kind seen from the wrong side:
  it counts neither way for missing / removals (``neutral_flags``).

Error-level recall counts injected errors rather than boxes: an error is one run of consecutive
injected boxes of one kind on one track (a dropped track, a hole, a run of dropped boxes, an
over-long end, a spurious track, a drift stretch), found when at least half of its boxes are
found at the default operating point. A reviewer works through errors, not boxes, and one long
dropped track cannot swing this figure as it does the box-level one.

The scan runs with the score floors at 0, so the whole precision/recall curve is known; "at the
default operating point" means the flags scoring at least the default ``min_missing_score`` /
``min_removal_score`` (``..._images`` for the scans with images). AP is the area under the box-
level precision/recall curve with flags ranked by score. Missing and gap stretches are scored by
the model each scan learns from the dataset under review (``rules.scorer``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.flags import read_flags
from uavdt_refine.formats import read_gt
from uavdt_refine.rules import (
    RulesConfig,
    best_overlap,
    iou_matrix_pairs,
    run_starts,
)
from uavdt_refine.rules.duplicates import twin_pairs
from uavdt_refine.synth import (
    ADDED_KINDS,
    EXCLUDED_KINDS,
    REMOVED_KINDS,
    read_injected,
)

BOX = ["left", "top", "width", "height"]
ADDING_FLAG_KINDS = ("missing", "gap", "excluded")
"""Flag kinds scored as additions (``excluded``: a whole-file box the gt file leaves out, where
the scan makes such flags)."""
TO_ADD_KINDS = (*REMOVED_KINDS, *EXCLUDED_KINDS)
"""Injected kinds whose boxes the published gt file lacks: what additions should recover."""
PART_KINDS = {"missing": ADDING_FLAG_KINDS, "removal": ("out_of_span", "spurious", "duplicate"),
              "drift": ("drift",)}
"""The flag kinds each part of the figures scores."""
THRESHOLDS = np.round(np.arange(0.0, 1.0, 0.05), 2)
DEFAULT_GT = "/work/shared/data/uavdt/GT"


def frame_keys(sequence: pd.Series, frame: pd.Series, codes: dict[str, int]) -> np.ndarray:
    return sequence.map(codes).to_numpy(dtype=np.int64) * 1_000_000 + frame.to_numpy(dtype=np.int64)


def neutral_boxes(root: Path, sequences: list[str]) -> pd.DataFrame:
    """Clean whole-file boxes the clean gt file leaves out (partly out of view)."""
    parts = []
    truth = root / "truth" / "GT"
    for sequence in sequences:
        whole_path = truth / f"{sequence}_gt_whole.txt"
        gt_path = truth / f"{sequence}_gt.txt"
        if not whole_path.is_file():
            continue
        whole, gt = read_gt(whole_path, "whole"), read_gt(gt_path, "gt")
        keep = ~pd.MultiIndex.from_arrays([whole["frame"], whole["id"]]).isin(
            pd.MultiIndex.from_arrays([gt["frame"], gt["id"]]))
        parts.append(whole.loc[keep, ["frame", "id", *BOX]].assign(sequence=sequence))
    if not parts:
        return pd.DataFrame(columns=["sequence", "frame", "id", *BOX])
    return pd.concat(parts, ignore_index=True)


def doubled_truth_keys(root: Path, sequences: list[str], same_object_iou: float
                       ) -> pd.MultiIndex:
    """(sequence, frame, id) of the clean gt boxes that another clean gt track annotates too in
    that frame (IoU >= ``same_object_iou``): there the truth itself holds one object twice (the
    real UAVDT GT does, mostly at the seams of its annotation work), so a removal flag on either
    box is neither right nor wrong against it."""
    parts = []
    for sequence in sequences:
        gt = read_gt(root / "truth" / "GT" / f"{sequence}_gt.txt", "gt")
        a, b, _ = twin_pairs(gt, same_object_iou)
        rows = np.unique(np.r_[a, b])
        parts.append(pd.DataFrame({"sequence": sequence, "frame": gt["frame"].to_numpy()[rows],
                                   "id": gt["id"].to_numpy()[rows]}))
    table = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(
        {"sequence": [], "frame": [], "id": []})
    return pd.MultiIndex.from_frame(table[["sequence", "frame", "id"]].astype({"sequence": str}))


def clean_gt_keys(root: Path, sequences: list[str]) -> pd.MultiIndex:
    parts = []
    for sequence in sequences:
        gt = read_gt(root / "truth" / "GT" / f"{sequence}_gt.txt", "gt")
        parts.append(pd.DataFrame({"sequence": sequence, "frame": gt["frame"], "id": gt["id"]}))
    table = pd.concat(parts, ignore_index=True)
    return pd.MultiIndex.from_frame(table[["sequence", "frame", "id"]].astype({"sequence": str}))


def match_additions(flags: pd.DataFrame, injected: pd.DataFrame, neutral: pd.DataFrame,
                    codes: dict[str, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(flag is correct, flag is neutral, best flag score of each injected box or -1)."""
    flag_keys = frame_keys(flags["sequence"], flags["frame"], codes)
    injected_keys = frame_keys(injected["sequence"], injected["frame"], codes)
    flag_boxes = flags[BOX].to_numpy(dtype=np.float64)
    iou, _ = best_overlap(flag_keys, flag_boxes, injected_keys, injected[BOX].to_numpy(np.float64))
    correct = iou >= 0.5
    neutral_hit = np.zeros(len(flags), dtype=bool)
    if len(neutral):
        other, _ = best_overlap(flag_keys, flag_boxes, frame_keys(neutral["sequence"],
                                neutral["frame"], codes), neutral[BOX].to_numpy(np.float64))
        neutral_hit = ~correct & (other >= 0.5)
    # For the curve: each injected box is found at the score of its best-overlapping flag.
    back, row = best_overlap(injected_keys, injected[BOX].to_numpy(np.float64), flag_keys,
                             flag_boxes)
    scores = np.append(flags["score"].to_numpy(dtype=np.float64), -1.0)  # last: no flag
    found_at = np.where(back >= 0.5, scores[np.where(row >= 0, row, -1)], -1.0)
    return correct, neutral_hit, found_at


def match_removals(flags: pd.DataFrame, injected: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    flag_index = pd.MultiIndex.from_arrays([flags["sequence"].astype(str), flags["frame"],
                                            flags["gt_id"]])
    injected_index = pd.MultiIndex.from_arrays([injected["sequence"].astype(str),
                                                injected["frame"], injected["id"]])
    correct = flag_index.isin(injected_index)
    scores = pd.Series(flags["score"].to_numpy(), index=flag_index)
    scores = scores[~scores.index.duplicated()]
    found_at = scores.reindex(injected_index).fillna(-1.0).to_numpy()
    return np.asarray(correct), found_at


MISSED_CAUSES = ("under_floor", "box_off", "detected_no_flag", "undetected_no_flag")
"""Why an injected missing box was not found at the floor, in this order of precedence: a flag
overlaps it by IoU >= 0.5 but scores under the floor; a flag overlaps it, by less (its box is
off: a tracked box a few pixels from a tiny annotated one, or an annotation cut by the image
border); no flag, though a detection overlaps it by IoU >= 0.5 (the tracker lost it, or its
proposal was taken for another object); no flag and no such detection."""


def missed_by_cause(missed: pd.DataFrame, flags: pd.DataFrame, found_at: np.ndarray,
                    detections: pd.DataFrame, codes: dict[str, int]) -> dict[str, int]:
    """How many of the injected missing boxes ``missed`` (found at the score ``found_at``, -1
    when no flag overlaps them by IoU >= 0.5, all under the floor) went unfound for each of
    MISSED_CAUSES. ``flags``: the missing and gap flags at any score; ``detections``: the
    detections the scan read, with a ``sequence`` column."""
    keys = frame_keys(missed["sequence"], missed["frame"], codes)
    boxes = missed[BOX].to_numpy(dtype=np.float64)

    def overlap(other: pd.DataFrame) -> np.ndarray:
        if len(other) == 0:
            return np.zeros(len(missed))
        return best_overlap(keys, boxes, frame_keys(other["sequence"], other["frame"], codes),
                            other[BOX].to_numpy(dtype=np.float64))[0]

    cause = np.select([found_at >= 0, overlap(flags) > 0, overlap(detections) >= 0.5],
                      list(MISSED_CAUSES[:-1]), MISSED_CAUSES[-1])
    return {name: int((cause == name).sum()) for name in MISSED_CAUSES}


def inside_ignore_regions(boxes: pd.DataFrame, ignore: pd.DataFrame, codes: dict[str, int],
                          share: float) -> np.ndarray:
    """Per box (with ``sequence`` and ``frame``): at least ``share`` of its area lies in an
    ignore region of its frame (the scan's own test, ``RulesConfig.ignore_overlap``)."""
    if len(boxes) == 0 or len(ignore) == 0:
        return np.zeros(len(boxes), dtype=bool)
    inside, _ = best_overlap(frame_keys(boxes["sequence"], boxes["frame"], codes),
                             boxes[BOX].to_numpy(dtype=np.float64),
                             frame_keys(ignore["sequence"], ignore["frame"], codes),
                             ignore[BOX].to_numpy(dtype=np.float64), "ioa")
    return inside >= share


def scan_inputs(root: Path, sequences: list[str]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The ignore regions and the detections the scan read (the root's only detection set), with
    a ``sequence`` column."""
    from uavdt_refine.formats import read_detections
    from uavdt_refine.layout import open_dataset
    from uavdt_refine.scan import resolve_detections

    dataset = open_dataset(root)
    detections_dir = resolve_detections(dataset, None)
    ignore, detections = [], []
    for sequence in sequences:
        path = dataset.gt_path(sequence, "ignore")
        if path.is_file():
            ignore.append(read_gt(path, "ignore").assign(sequence=sequence))
        path = detections_dir / f"{sequence}.txt"
        if path.is_file():
            detections.append(read_detections(path).assign(sequence=sequence))
    empty = pd.DataFrame(columns=["sequence", "frame", *BOX])
    return (pd.concat(ignore, ignore_index=True) if ignore else empty,
            pd.concat(detections, ignore_index=True) if detections else empty)


def error_runs(truth: pd.DataFrame) -> np.ndarray:
    """Per injected box: the number of its error (a run of consecutive frames of one kind on one
    track of one sequence)."""
    sequence = truth["sequence"].astype(str).to_numpy()
    ident = truth["id"].to_numpy()
    kind = truth["kind"].astype(str).to_numpy()
    frame = truth["frame"].to_numpy()
    order = np.lexsort((frame, kind, ident, sequence))
    new = (run_starts(sequence[order], ident[order], kind[order])
           | np.r_[True, np.diff(frame[order]) != 1])
    run = np.empty(len(truth), dtype=np.int64)
    run[order] = np.cumsum(new) - 1
    return run


RUN_LENGTHS = ((1, 5), (6, 10), (11, 20), (21, 10**9))
SCORE_BANDS = (0.5, 0.55, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0)


def recall_by_run_length(found: np.ndarray, runs: np.ndarray, counted: np.ndarray) -> dict:
    """Box-level recall of the ``counted`` injected boxes (over-long ends) by the length of the
    error they belong to: {"1-5": [found, boxes], ...}. Short over-long ends are what a
    detector's run of misses explains as well."""
    length = np.bincount(runs)[runs]
    out = {}
    for low, high in RUN_LENGTHS:
        chosen = counted & (length >= low) & (length <= high)
        label = f"{low}-{high}" if high < 10**9 else f"{low}+"
        out[label] = [int(found[chosen].sum()), int(chosen.sum())]
    return out


def precision_by_score(scores: np.ndarray, correct: np.ndarray) -> dict:
    """Share of correct flags per score band from 0.5 up ({"0.50-0.55": [correct, flags], ...},
    the last band closed): how far a score reads as the chance that the flag is right."""
    out = {}
    for low, high in zip(SCORE_BANDS[:-1], SCORE_BANDS[1:], strict=True):
        chosen = (scores >= low) & ((scores < high) if high < 1.0 else (scores <= high))
        out[f"{low:.2f}-{high:.2f}"] = [int(correct[chosen].sum()), int(chosen.sum())]
    return out


def reliability(scores: np.ndarray, correct: np.ndarray, bins: int = 10) -> list[dict]:
    """Calibration by score tenth (0-0.1, ..., 0.9-1, the last closed): per tenth with flags,
    the flags' mean score (predicted share right), the share of them right (observed) and how
    many there are. A calibrated score has the two equal."""
    which = np.clip((np.asarray(scores) * bins).astype(np.int64), 0, bins - 1)
    out = []
    for band in range(bins):
        chosen = which == band
        if chosen.any():
            out.append({"band": f"{band / bins:.1f}-{(band + 1) / bins:.1f}",
                        "predicted": float(scores[chosen].mean()),
                        "observed": float(correct[chosen].mean()), "flags": int(chosen.sum())})
    return out


def curve(scores: np.ndarray, correct: np.ndarray, found_at: np.ndarray) -> dict:
    """Precision/recall at each threshold, and AP (flags ranked by score)."""
    total = len(found_at)
    points = []
    for threshold in THRESHOLDS:
        chosen = scores >= threshold
        flagged = int(chosen.sum())
        points.append({"threshold": float(threshold), "flags": flagged,
                       "precision": float(correct[chosen].mean()) if flagged else float("nan"),
                       "recall": float((found_at >= threshold).mean()) if total else float("nan")})
    # One step per distinct score, from the highest: the flags of a group share its score, and
    # their order among themselves must not matter.
    if len(scores) == 0:
        return {"ap": float("nan"), "points": points}
    order = np.argsort(-scores, kind="stable")
    ranked_scores = scores[order]
    last_of_score = np.r_[ranked_scores[1:] != ranked_scores[:-1], True]
    precision = (np.cumsum(correct[order]) / np.arange(1, len(order) + 1))[last_of_score]
    # Recall at each score: injected boxes found at a score >= it.
    found_sorted = np.sort(found_at[found_at >= 0])
    found_by_step = len(found_sorted) - np.searchsorted(found_sorted, ranked_scores[last_of_score],
                                                        side="left")
    recall = found_by_step / max(total, 1)
    recall = np.maximum.accumulate(recall) if len(recall) else recall
    previous = np.r_[0.0, recall[:-1]]
    ap = float(np.sum((recall - previous) * precision)) if len(order) else float("nan")
    return {"ap": ap, "points": points}


def match_parts(root: Path, flags: pd.DataFrame, defaults: RulesConfig, images: bool = False,
                sequences: list[str] | None = None) -> dict[str, dict]:
    """Match one scanned dataset's flags against its truth (see the module docstring), per part
    (missing, removal, drift): ``rows`` (the part's flags; excluded ones scored no lower than
    the floor), ``threshold`` (the default floor), ``truth`` and its error ``runs``,
    ``correct`` and ``neutral_hit`` per flag, ``found_at`` per injected box; for missing also
    ``ignored`` (dropped inside ignore regions), ``found_ignored``, ``detections``, ``codes``.
    ``sequences``: score these sequences alone (a scan of part of the dataset)."""
    injected = read_injected(root / "truth" / "injected.csv")
    if sequences is not None:
        injected = injected[injected["sequence"].astype(str).isin(sequences)]
    sequences = sorted(set(injected["sequence"].astype(str)) | set(flags["sequence"].astype(str)))
    codes = {name: index for index, name in enumerate(sequences)}
    in_clean_gt = clean_gt_keys(root, sequences)
    removed = injected[injected["kind"].isin(TO_ADD_KINDS)]
    removed = removed[pd.MultiIndex.from_arrays([removed["sequence"].astype(str), removed["frame"],
                                                 removed["id"]]).isin(in_clean_gt)]
    added = injected[injected["kind"].isin(ADDED_KINDS)]
    drifted = drift_truth(root, injected)
    neutral = pd.concat([neutral_boxes(root, sequences),
                         drifted[["sequence", "frame", "id", *BOX]]], ignore_index=True)
    drifted_keys = pd.MultiIndex.from_arrays([drifted["sequence"].astype(str), drifted["frame"],
                                              drifted["id"]])
    matched = {}
    thresholds = {
        "missing": defaults.min_missing_score_images if images else defaults.min_missing_score,
        "removal": defaults.min_removal_score_images if images else defaults.min_removal_score,
        "drift": defaults.min_drift_score}
    for name, kinds in PART_KINDS.items():
        threshold = thresholds[name]
        rows = flags[flags["kind"].isin(kinds)].reset_index(drop=True)
        # The scan writes every excluded flag (that kind has no floor): they count at the
        # default operating point whatever their score, and rank no lower than the floor.
        excluded = (rows["kind"] == "excluded").to_numpy()
        rows["score"] = np.where(excluded, np.maximum(rows["score"].to_numpy(), threshold),
                                 rows["score"].to_numpy())
        truth = {"missing": removed, "removal": added, "drift": drifted}[name]
        truth = truth.reset_index(drop=True)
        runs = error_runs(truth)
        extra: dict = {}
        if name == "missing":
            # Boxes dropped inside ignore regions are out of scope (see the module docstring):
            # flags on them count neither way. (An error crossing one stays one error.)
            ignore, detections = scan_inputs(root, sequences)
            in_ignore = inside_ignore_regions(truth, ignore, codes, defaults.ignore_overlap)
            ignored = truth[in_ignore].reset_index(drop=True)
            truth, runs = truth[~in_ignore].reset_index(drop=True), runs[~in_ignore]
            correct, neutral_hit, found_at = match_additions(
                rows, truth, pd.concat([neutral, ignored[neutral.columns]], ignore_index=True),
                codes)
            extra = {"ignored": ignored, "detections": detections, "codes": codes,
                     "found_ignored": match_additions(rows, ignored, neutral.iloc[:0],
                                                      codes)[2]}
        elif name == "removal":
            correct, found_at = match_removals(rows, truth)
            flagged = pd.MultiIndex.from_arrays(
                [rows["sequence"].astype(str), rows["frame"], rows["gt_id"]])
            neutral_hit = ~correct & (flagged.isin(drifted_keys) | flagged.isin(
                doubled_truth_keys(root, sequences, defaults.duplicate_iou)))
        else:
            correct, found_at = match_drift(rows, truth)
            neutral_hit = np.zeros(len(rows), dtype=bool)
            truth = truth[truth["wrong"]].reset_index(drop=True)
            runs = error_runs(truth)  # the stretches' wrong parts
        matched[name] = {"rows": rows, "threshold": threshold, "truth": truth, "runs": runs,
                         "correct": np.asarray(correct), "neutral_hit": np.asarray(neutral_hit),
                         "found_at": found_at, **extra}
    return matched


def evaluate(root: Path, out: Path, defaults: RulesConfig, images: bool = False,
             sequences: list[str] | None = None) -> dict:
    """Score one scanned dataset (see the module docstring); ``images``: it was scanned with
    images (the default score floors differ); ``sequences``: the part of it that was scanned."""
    flags = read_flags(out / "flags.parquet")
    result = {}
    for name, part in match_parts(root, flags, defaults, images, sequences).items():
        rows, threshold, truth, runs = part["rows"], part["threshold"], part["truth"], part["runs"]
        correct, neutral_hit, found_at = part["correct"], part["neutral_hit"], part["found_at"]
        kinds = PART_KINDS[name]
        keep = ~neutral_hit
        scores = rows["score"].to_numpy()[keep]
        correct_kept = correct[keep]
        at_default = scores >= threshold
        truth_kinds = truth["kind"].to_numpy()
        per_kind_recall = {str(kind): float((found_at[truth_kinds == kind] >= threshold).mean())
                           for kind in sorted(set(truth["kind"].astype(str)))}
        flag_kinds = rows["kind"].to_numpy()[keep]
        per_kind_precision = {
            str(kind): float(correct_kept[(flag_kinds == kind) & at_default].mean())
            for kind in kinds if ((flag_kinds == kind) & at_default).any()}
        found_share = pd.Series(found_at >= threshold).groupby(runs).mean()
        run_kind = pd.Series(truth_kinds).groupby(runs).first()
        errors_by_kind = {str(kind): [int((found_share[run_kind == kind] >= 0.5).sum()),
                                      int((run_kind == kind).sum())]
                          for kind in sorted(set(run_kind.astype(str)))}
        result[name] = {
            "injected_boxes": len(truth), "flags": int(at_default.sum()),
            "injected_errors": len(found_share),
            "error_recall": float((found_share >= 0.5).mean()) if len(truth) else float("nan"),
            "errors_found_by_injected_kind": errors_by_kind,
            "neutral_flags": int((neutral_hit & (rows["score"].to_numpy() >= threshold)).sum()),
            "recall": float((found_at >= threshold).mean()) if len(truth) else float("nan"),
            "precision": (float(correct_kept[at_default].mean()) if at_default.any()
                          else float("nan")),
            "recall_by_injected_kind": per_kind_recall,
            "precision_by_flag_kind": per_kind_precision,
            **curve(scores, correct_kept, found_at),
        }
        if name == "removal":
            result[name]["recall_by_run_length"] = recall_by_run_length(
                found_at >= threshold, runs, truth_kinds != "spurious_track")
            result[name]["precision_by_score"] = precision_by_score(scores, correct_kept)
            # The out-of-span and spurious scores are posteriors (duplicates have their own rule).
            posterior = np.isin(flag_kinds, ("out_of_span", "spurious"))
            result[name]["reliability"] = reliability(scores[posterior], correct_kept[posterior])
        if name == "missing":
            lost = found_at < threshold
            result[name]["missed_by_cause"] = missed_by_cause(
                truth[lost].reset_index(drop=True), rows, found_at[lost], part["detections"],
                part["codes"])
            result[name]["ignore_region_boxes"] = len(part["ignored"])
            result[name]["recall_counting_ignore_regions"] = float(
                ((found_at >= threshold).sum() + (part["found_ignored"] >= threshold).sum())
                / max(len(truth) + len(part["ignored"]), 1))
    return result


def drift_truth(root: Path, injected: pd.DataFrame) -> pd.DataFrame:
    """The injected drift boxes (true boxes) with ``wrong``: the published box overlaps the true
    one with IoU < 0.5."""
    true = injected[injected["kind"] == "drift"].reset_index(drop=True)
    shown = injected[injected["kind"] == "drifted"].set_index(["sequence", "frame", "id"])[BOX]
    key = pd.MultiIndex.from_frame(true[["sequence", "frame", "id"]])
    published = shown.reindex(key).to_numpy(dtype=np.float64)
    iou = iou_matrix_pairs(true[BOX].to_numpy(dtype=np.float64), published)
    return true.assign(wrong=np.nan_to_num(iou, nan=0.0) < 0.5)


def match_drift(flags: pd.DataFrame, truth: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(flag is correct, best correct flag score of each wrong drifted box or -1)."""
    index = pd.MultiIndex.from_arrays([truth["sequence"].astype(str), truth["frame"],
                                       truth["id"]])
    flag_index = pd.MultiIndex.from_arrays([flags["sequence"].astype(str), flags["frame"],
                                            flags["gt_id"]])
    where = index.get_indexer(flag_index)
    true_boxes = truth[BOX].to_numpy(dtype=np.float64)[np.maximum(where, 0)]
    correct = (where >= 0) & (iou_matrix_pairs(flags[BOX].to_numpy(dtype=np.float64),
                                               true_boxes) >= 0.5)
    best = np.full(len(truth), -1.0)
    np.maximum.at(best, where[correct], flags["score"].to_numpy()[correct])
    return correct, best[truth["wrong"].to_numpy()]
