"""How well the scan finds injected annotation errors: recall, precision, AP and PR curves.

    .venv/bin/python tools/bench_scan_quality.py [--quick] [--work DIR] [--json FILE]
        [--seeds 0,1,2] [--splits train,test] [--injection-seeds 0] [--images-only]
    .venv/bin/python tools/bench_scan_quality.py --families default,fixed-sources,\
        skipped-parked,tiny-noisy,confident-small,synthetic [--split train|test] [--quick]
        [--work DIR] [--injection-seed N]

``--families``: the robustness table. Each family of semi-real sets
(``uavdt_refine.synth.families``: detectors and annotators that differ in kind) is built on
one split (injection seed 0, or ``--injection-seed N`` for another draw of the same family,
``family-NAME_SPLIT_iN`` under --work; ``--split test`` for the held-out sequences, never
tuned on),
scanned by the scan and flagged by the plain tracker flagger (``tools/plain_flagger.py``, the
yardstick), both scored by ``evaluate`` below; ``synthetic`` adds the rendered synthetic set
scanned with images (seed 0 on train, the held-out seed 3 on test; the plain flagger never
uses images). One row per family and flagger, then each flagger's worst family per column
over the families not held out (``HELD_OUT_FAMILIES``: ``loose-boxes``, a detector of another
box convention, which nothing is tuned on).

(the held-out synthetic seed 3 alone: ``--seeds 3 --splits ''``. The settings were tuned on
the train split's injection seeds 0-2 and synthetic seeds 0-2, later checked on the train
split's injection seeds 3-8 and synthetic seeds 20-25 and 32-43 (train side too); the test
split, whatever the injection seed, and synthetic seeds 3-19 and 26-31 are held out.)

``--subsets 1,2,4`` (with ``--families``): small datasets, as a user may bring one. Fixed
draws (``--draws``, seed ``SUBSET_DRAW_SEED``) of that many sequences of each semi-real family
are each scanned alone, as a dataset of their own, and plainly flagged; one row per family,
subset size and flagger (mean over the draws, the worst draw in brackets, and how many
sequences the prior model scored), then the full dataset's rows.

Datasets (built once under --work, reused on later runs):

- semi-real: the real UAVDT GT (``$UAVDT_SHARED_GT`` or /work/shared/data/uavdt/GT) as the
  truth, errors injected into a copy, detections simulated from the truth (size-dependent bursty
  misses, low scores for small objects, random false positives, persistent false sources moving
  with the scene), no images (``uavdt_refine.synth.build_semireal``). Train split (30 sequences,
  for tuning) and test split (20 sequences) are reported separately.
- synthetic: rendered sequences with images (``uavdt_refine.synth.synthesize_dataset``), several
  seeds, scanned with images and without.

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

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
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
from uavdt_refine.scan import ScanConfig, run_scan
from uavdt_refine.synth import (
    ADDED_KINDS,
    EXCLUDED_KINDS,
    FAMILY_NAMES,
    REMOVED_KINDS,
    build_semireal,
    read_injected,
    semireal_selection,
    synthesize_dataset,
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
    found_at = np.where(back >= 0.5, flags["score"].to_numpy()[np.maximum(row, 0)], -1.0)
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


def scan_config(base: ScanConfig) -> ScanConfig:
    """The configuration to scan with: the defaults, score floors at 0 (for the curve)."""
    return dataclasses.replace(base, rules=dataclasses.replace(
        base.rules, min_missing_score=0.0, min_removal_score=0.0, min_drift_score=0.0,
        min_missing_score_images=0.0, min_removal_score_images=0.0))


def seed_list(text: str) -> tuple[int, ...]:
    """Comma-separated seeds ('' for none)."""
    return tuple(int(value) for value in text.split(",") if value)


def prepare(work: Path, quick: bool, gt_dir: Path, seeds: tuple[int, ...] | None = None,
            splits: tuple[str, ...] = ("train", "test"), injection_seeds: tuple[int, ...] = (0,)
            ) -> list[tuple[str, str, Path, bool]]:
    """Build (or reuse) the datasets: (name, split, root, scan with images)."""
    work.mkdir(parents=True, exist_ok=True)
    datasets = []
    for split, injection_seed in itertools.product(splits, injection_seeds):
        names, frames = semireal_selection(gt_dir, split)
        if quick:
            names = names[:4] if split == "train" else names[:3]
        seeded = f"_i{injection_seed}" if injection_seed else ""
        root = work / f"semireal_{split}{seeded}{'_quick' if quick else ''}"
        if not root.exists():
            print(f"building {root.name} ({len(names)} sequences)", file=sys.stderr)
            build_semireal(gt_dir, root, names, seed=injection_seed, frame_counts=frames)
        label = f" (injection seed {injection_seed})" if injection_seed else ""
        datasets.append((f"semi-real {split}{label}", split, root, False))
    if seeds is None:
        seeds = (0,) if quick else (0, 1, 2)
    for seed in seeds:
        root = work / f"synthetic_s{seed}{'_quick' if quick else ''}"
        if not root.exists():
            print(f"building {root.name}", file=sys.stderr)
            synthesize_dataset(root, sequences=2 if quick else 4, frames=150 if quick else 300,
                               seed=seed)
        datasets.append((f"synthetic seed {seed} images", "train", root, True))
        datasets.append((f"synthetic seed {seed} no images", "train", root, False))
    return datasets


def family_root(work: Path, family: str, split: str, quick: bool, gt_dir: Path,
                injection_seed: int = 0) -> tuple[Path, bool, float]:
    """Build (or reuse) one family's dataset: (root, scan with images, seconds spent building).
    ``injection_seed``: the seed of a semi-real family's errors and detections (0: the sets
    the settings were tuned on; another, ``_i<N>`` in the folder's name, a fresh draw of the
    same family); for the synthetic family on train, the synthetic seed."""
    suffix = "_quick" if quick else ""
    started = time.perf_counter()
    if family == "synthetic":
        seed = injection_seed if split == "train" else 3
        root = work / f"synthetic_s{seed}{suffix}"
        if not root.exists():
            print(f"building {root.name}", file=sys.stderr)
            synthesize_dataset(root, sequences=2 if quick else 4, frames=150 if quick else 300,
                               seed=seed)
        return root, True, time.perf_counter() - started
    names, frames = semireal_selection(gt_dir, split)
    if quick:
        names = names[:4] if split == "train" else names[:3]
    seeded = f"_i{injection_seed}" if injection_seed else ""
    root = work / f"family-{family}_{split}{seeded}{suffix}"
    if not root.exists():
        print(f"building {root.name} ({len(names)} sequences)", file=sys.stderr)
        build_semireal(gt_dir, root, names, seed=injection_seed, frame_counts=frames,
                       family=family)
    return root, False, time.perf_counter() - started


HELD_OUT_FAMILIES = ("loose-boxes",)
"""Families nothing is tuned on: reported in their rows, left out of the worst-family row."""

FAMILY_COLUMNS = (("missing", "recall"), ("missing", "precision"), ("missing", "ap"),
                  ("removal", "recall"), ("removal", "precision"), ("removal", "ap"))


def scan_once(args: argparse.Namespace, defaults, name: str, root: Path, images: bool,
              sequences: list[str] | None = None, label: str = ""
              ) -> tuple[Path, dict, float]:
    """Scan ``root`` (``sequences`` of it; None: all) into the bench's output folder (named
    with ``label``): (the folder, the summary, seconds). Failed sequences are named on stderr;
    the caller stops then, since figures over the sequences that did not fail would look like
    a quality drop."""
    out = args.work / "out" / f"{root.name}{'_images' if images else ''}{label}"
    started = time.perf_counter()
    summary = run_scan(root, out, sequences=sequences, use_images=images, jobs=args.jobs,
                       config=scan_config(defaults), progress=False, report=False)
    seconds = time.perf_counter() - started
    for sequence, error in summary["failed"].items():
        print(f"{name}: {sequence} FAILED: {error}", file=sys.stderr)
    return out, summary, seconds


def run_families(args: argparse.Namespace) -> int:
    """The robustness table (see the module docstring)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from plain_flagger import plain_flags

    from uavdt_refine.flags import write_flags

    defaults = ScanConfig()
    results: dict[str, dict] = {}
    subsets: dict[str, dict] = {}
    for family in args.families:
        root, images, build_seconds = family_root(args.work, family, args.split, args.quick,
                                                  args.gt, args.injection_seed)
        out, summary, scan_seconds = scan_once(args, defaults, family, root, images)
        if summary["failed"]:
            return 1
        plain_out = args.work / "out" / f"{root.name}_plain"
        started = time.perf_counter()
        write_flags(plain_flags(root), plain_out)
        plain_seconds = time.perf_counter() - started
        for flagger, folder, seconds in (("scan", out, scan_seconds),
                                         ("plain flagger", plain_out, plain_seconds)):
            figures = evaluate(root, folder, defaults.rules, images)
            figures["seconds"] = round(seconds, 1)
            results.setdefault(flagger, {})[family] = figures
        print(f"{family}: built in {build_seconds:.1f} s (0 if reused), scan {scan_seconds:.1f} s,"
              f" plain flagger {plain_seconds:.1f} s", file=sys.stderr)
        model = summary.get("removal_model", {})
        if "prior_end_error" in model:
            print(f"{family}: removal priors learnt over {model['sequences']} sequences: "
                  f"over-long ends {model['prior_end_error']:.4f} of {model['ends']}, spurious "
                  f"tracks {model['prior_spurious']:.4f} of {model['tracks']}; stray support "
                  f"{model['stray_support']}", file=sys.stderr)
        if args.subsets and family != "synthetic":
            subsets[family] = subset_figures(args, defaults, root, summary["sequences"])
    print(f"\n{args.split} split{' (quick)' if args.quick else ''}; additions = missing + gap "
          "+ excluded; recall / precision / AP at the scan's default operating point\n")
    header = ("| family | flagger | add. R | add. P | add. AP | add. boxes | rem. R | rem. P | "
              "rem. AP | rem. boxes |")
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))

    def cell(value: float) -> str:
        return "-" if value != value else f"{value:.3f}"

    for flagger, by_family in results.items():
        for family, figures in by_family.items():
            m, r = figures["missing"], figures["removal"]
            held_out = " (held out)" if family in HELD_OUT_FAMILIES else ""
            print(f"| {family}{held_out} | {flagger} | {cell(m['recall'])} | "
                  f"{cell(m['precision'])} | {cell(m['ap'])} | {m['injected_boxes']} | "
                  f"{cell(r['recall'])} | {cell(r['precision'])} | {cell(r['ap'])} | "
                  f"{r['injected_boxes']} |")
    for flagger, by_family in results.items():
        worst = []
        for part, measure in FAMILY_COLUMNS:
            values = {family: figures[part][measure] for family, figures in by_family.items()
                      if figures[part][measure] == figures[part][measure]
                      and family not in HELD_OUT_FAMILIES}
            name = min(values, key=values.get) if values else None
            worst.append(f"{cell(values[name])} ({name})" if name else "-")
        print(f"| worst family | {flagger} | {' | '.join(worst[:3])} | | "
              f"{' | '.join(worst[3:])} | |")
    print("\nremoval scores' calibration (out_of_span + spurious candidates, the scan): per "
          "score tenth, mean score / share right (candidates)\n")
    for family, figures in results.get("scan", {}).items():
        print(f"{family}: " + ", ".join(
            f"{row['band']} {row['predicted']:.2f} / {row['observed']:.2f} ({row['flags']})"
            for row in figures["removal"]["reliability"]))
    print()
    for flagger, by_family in results.items():
        for family, figures in by_family.items():
            d = figures["drift"]
            print(f"{family}, {flagger}: drift (misplaced) recall / precision / AP "
                  f"{cell(d['recall'])} / {cell(d['precision'])} / {cell(d['ap'])} "
                  f"({d['injected_boxes']} boxes)")
            by_kind = figures["missing"]["recall_by_injected_kind"]
            for kind in EXCLUDED_KINDS:
                if kind in by_kind:
                    print(f"{family}, {flagger}: recall of the {kind} boxes alone "
                          f"{by_kind[kind]:.3f}")
    if subsets:
        print_subsets(subsets, results)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({**results, "subsets": subsets} if subsets else results,
                                        indent=2) + "\n")
    return 0


SUBSET_DRAW_SEED = 23
"""Seed of the subsets' draws (``--subsets``): the same sequences on every run."""


def subset_draws(sequences: list[str], size: int, draws: int) -> list[list[str]]:
    """``draws`` fixed draws of ``size`` of ``sequences`` (sorted), distinct where the dataset
    holds enough sequences for that."""
    rng = np.random.default_rng(SUBSET_DRAW_SEED + 1000 * size)
    names = sorted(sequences)
    chosen: list[list[str]] = []
    for _ in range(50 * draws):
        draw = sorted(rng.choice(names, size=min(size, len(names)), replace=False).tolist())
        if draw not in chosen:
            chosen.append(draw)
        if len(chosen) == draws:
            break
    return chosen


def subset_figures(args: argparse.Namespace, defaults: ScanConfig, root: Path,
                   sequences: list[str]) -> dict:
    """Scan and plainly flag fixed draws of ``args.subsets`` sequences of ``root`` (a small
    dataset as a user may bring one), each scanned on its own as a dataset: per subset size
    and flagger, the figures of each draw (``evaluate`` over the draw's sequences)."""
    from plain_flagger import plain_flags

    from uavdt_refine.flags import write_flags

    figures: dict = {}
    for size in args.subsets:
        for index, draw in enumerate(subset_draws(sequences, size, args.draws)):
            label = f"_sub{size}_d{index}"
            out, summary, _ = scan_once(args, defaults, f"{root.name}{label}", root, False,
                                        draw, label)
            if summary["failed"]:
                raise SystemExit(1)
            plain_out = args.work / "out" / f"{root.name}{label}_plain"
            write_flags(plain_flags(root, sequences=draw), plain_out)
            for flagger, folder in (("scan", out), ("plain flagger", plain_out)):
                result = evaluate(root, folder, defaults.rules, False, draw)
                figures.setdefault(str(size), {}).setdefault(flagger, []).append(
                    {"sequences": draw, **{part: {key: result[part][key] for key in (
                        "recall", "precision", "ap", "injected_boxes")}
                        for part in ("missing", "removal", "drift")},
                     "scorer": summary["scorer"] if flagger == "scan" else None,
                     "drift_model": summary.get("drift_model") if flagger == "scan" else None})
    return figures


def print_subsets(subsets: dict, results: dict) -> None:
    """Per family and subset size: additions and removals recall / precision / AP, the mean
    over the draws and the worst draw, then the full dataset's rows."""
    print("\nsmall datasets: fixed draws of n sequences, each scanned alone; mean over draws "
          "(worst draw)\n")
    header = ("| family | n | flagger | add. R | add. P | add. AP | rem. R | rem. P | rem. AP "
              "| drift R | drift P | drift AP | prior-scored seqs | drift prior draws |")
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))

    def cell(values: list[float]) -> str:
        values = [value for value in values if value == value]
        return f"{np.mean(values):.3f} ({min(values):.3f})" if values else "-"

    for family, by_size in subsets.items():
        for size, by_flagger in by_size.items():
            for flagger, draws in by_flagger.items():
                parts = [cell([draw[part][measure] for draw in draws])
                         for part in ("missing", "removal", "drift")
                         for measure in ("recall", "precision", "ap")]
                prior = ("-" if flagger != "scan" else
                         str(sum(len(draw["scorer"].get("prior", [])) for draw in draws)))
                drift_prior = ("-" if flagger != "scan" else str(sum(
                    not (draw["drift_model"] or {}).get("learnt", True) for draw in draws)))
                print(f"| {family} | {size} | {flagger} | {' | '.join(parts)} | {prior} | "
                      f"{drift_prior} |")
        for flagger, by_family in results.items():
            figures = by_family[family]
            parts = [f"{figures[part][measure]:.3f}" for part in ("missing", "removal", "drift")
                     for measure in ("recall", "precision", "ap")]
            print(f"| {family} | all | {flagger} | {' | '.join(parts)} | | |")


def family_list(text: str) -> tuple[str, ...]:
    names = tuple(name for name in text.split(",") if name)
    unknown = [name for name in names if name not in (*FAMILY_NAMES, "synthetic")]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown families {', '.join(unknown)}; known: {', '.join(FAMILY_NAMES)}, synthetic")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small datasets (< 1 min once built)")
    parser.add_argument("--work", type=Path, default=Path("artifacts/bench_scan"),
                        help="folder for the datasets and scan outputs (reused)")
    parser.add_argument("--gt", type=Path,
                        default=Path(os.environ.get("UAVDT_SHARED_GT", DEFAULT_GT)),
                        help="real UAVDT GT folder for the semi-real sets")
    parser.add_argument("--jobs", type=int, default=2, help="scan worker processes")
    parser.add_argument("--json", type=Path, help="also write all figures to this JSON file")
    parser.add_argument("--curves", action="store_true", help="print the full PR curves")
    parser.add_argument("--seeds", type=seed_list,
                        help="synthetic seeds, comma-separated (default 0,1,2; 3 is held out; "
                        "'' none)")
    parser.add_argument("--splits", type=lambda text: tuple(text.split(",")),
                        default=("train", "test"),
                        help="semi-real splits, comma-separated (default train,test; '' none)")
    parser.add_argument("--injection-seeds", type=seed_list, default=(0,),
                        help="seeds of the semi-real errors and detections, comma-separated "
                        "(default 0)")
    parser.add_argument("--images-only", action="store_true",
                        help="scan the synthetic seeds with images only (not also without)")
    parser.add_argument("--families", type=family_list,
                        help="the robustness table over these families instead (comma-separated:"
                        f" {', '.join(FAMILY_NAMES)}, synthetic)")
    parser.add_argument("--split", choices=("train", "test"), default="train",
                        help="with --families: the semi-real split (default train)")
    parser.add_argument("--injection-seed", type=int, default=0,
                        help="with --families: the seed of the semi-real families' errors and "
                        "detections (default 0, the tuned draw; on train, the synthetic seed "
                        "too)")
    parser.add_argument("--subsets", type=seed_list, default=(),
                        help="with --families: also scan fixed draws of this many sequences of "
                        "each semi-real family, each draw alone (comma-separated, e.g. 1,2,4)")
    parser.add_argument("--draws", type=int, default=3,
                        help="with --subsets: draws per subset size (default 3)")
    args = parser.parse_args(argv)
    if args.injection_seed and not args.families:
        parser.error("--injection-seed goes with --families (the other datasets take "
                     "--injection-seeds)")
    if args.families:
        return run_families(args)

    defaults = ScanConfig()
    results = {}
    splits = tuple(split for split in args.splits if split)
    for name, _split, root, images in prepare(args.work, args.quick, args.gt, args.seeds, splits,
                                              args.injection_seeds):
        if args.images_only and name.startswith("synthetic") and not images:
            continue
        out, summary, seconds = scan_once(args, defaults, name, root, images)
        if summary["failed"]:
            return 1
        figures = evaluate(root, out, defaults.rules, images)
        figures["seconds"] = round(seconds, 1)
        results[name] = figures
        m, r, d = figures["missing"], figures["removal"], figures["drift"]
        print(f"{name:32s} missing R {m['recall']:.3f} P {m['precision']:.3f} AP {m['ap']:.3f} "
              f"({m['injected_boxes']} inj, {m['flags']} flags) | removal R {r['recall']:.3f} "
              f"P {r['precision']:.3f} AP {r['ap']:.3f} ({r['injected_boxes']} inj, "
              f"{r['flags']} flags) | drift R {d['recall']:.3f} P {d['precision']:.3f} "
              f"AP {d['ap']:.3f} ({d['injected_boxes']} inj, {d['flags']} flags) | "
              f"{seconds:.1f} s")
        print(f"    missing/gap scorer: pooled on {len(summary['scorer'].get('pooled', []))} "
              f"sequences, fitted on {len(summary['scorer']['fitted'])}, "
              f"prior on {len(summary['scorer']['prior'])}")
        print("    errors found (>= half of their boxes): " + "; ".join(
            f"{part} {figures[part]['error_recall']:.3f} of {figures[part]['injected_errors']} ("
            + ", ".join(f"{kind} {found}/{total}" for kind, (found, total)
                        in figures[part]["errors_found_by_injected_kind"].items()) + ")"
            for part in ("missing", "removal", "drift")))
        print("    missing boxes not found: " + ", ".join(
            f"{cause.replace('_', ' ')} {count}"
            for cause, count in m["missed_by_cause"].items())
            + f"; {m['ignore_region_boxes']} dropped inside ignore regions not counted (recall "
            f"counting them {m['recall_counting_ignore_regions']:.3f})")
        print("    removal boxes of over-long ends found, by the length of their error: "
              + ", ".join(f"{length} {found}/{total}"
                          for length, (found, total) in r["recall_by_run_length"].items())
            + "; removal flags right, by score: " + ", ".join(
            f"{band} {right}/{total}" for band, (right, total)
            in r["precision_by_score"].items()))
        for part in ("missing", "removal", "drift"):
            by_kind = figures[part]
            recall = ", ".join(f"{k} {v:.3f}"
                               for k, v in by_kind["recall_by_injected_kind"].items())
            precision = ", ".join(f"{k} {v:.3f}"
                                  for k, v in by_kind["precision_by_flag_kind"].items())
            print(f"    {part}: recall by kind: {recall}; precision by flag kind: {precision}")
            if args.curves:
                for point in figures[part]["points"]:
                    print(f"      score >= {point['threshold']:.2f}: P {point['precision']:.3f} "
                          f"R {point['recall']:.3f} ({point['flags']} flags)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
