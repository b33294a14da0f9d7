"""A plain tracker flagger: the yardstick for the scan. No scores, no learning, fixed rules.

    .venv/bin/python tools/plain_flagger.py ROOT --out OUT [--detections NAME]

Tracks the root's detections with ByteTrack (``sftrack``'s ``bytetrack`` preset, with low
detections, score > 0.1, allowed to re-attach lost tracks) and applies three rules to
``SEQ_gt.txt``:

- missing: a run of at least ``MIN_RUN`` consecutive boxes of one track that no GT box covers
  at IoU >= 0.5, none of them inside an ignore region (half its area in one), is flagged box
  by box (the tracked detection's box, one group per run).
- spurious: a GT track with a detection at IoU >= 0.3 in under 10% of its frames is flagged
  whole.
- out_of_span: the other GT tracks' runs of at least ``MIN_RUN`` boxes at their start or end
  without a detection at IoU >= 0.3 are flagged box by box.

Writes ``OUT/flags.parquet`` and ``OUT/flags.csv`` in the contract of ``uavdt_refine.flags``,
every score 1.0. It is a baseline to measure the scan against, not a competitor to tune.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.tracker import preset_config, track_detections
from uavdt_refine.flags import empty_flags, normalise_flags, write_flags
from uavdt_refine.formats import empty_gt, read_detections, read_gt
from uavdt_refine.layout import open_dataset
from uavdt_refine.rules import best_overlap
from uavdt_refine.scan import resolve_detections

MIN_RUN = 5
COVER_IOU = 0.5
SUPPORT_IOU = 0.3
IGNORE_SHARE = 0.5
SPURIOUS_SUPPORT = 0.1
LOW_SCORE = 0.1
BOX = ["left", "top", "width", "height"]
TRACKER = preset_config("bytetrack").replace(low_threshold=LOW_SCORE,
                                             motion_only_reattach_lost=True)


def runs(flagged: np.ndarray, group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For rows sorted by group: the run number of each row (runs of True within a group, -1
    for False rows) and each run's length."""
    start = flagged & ~np.r_[False, flagged[:-1] & (group[1:] == group[:-1])]
    number = np.where(flagged, np.cumsum(start) - 1, -1)
    return number, np.bincount(number[flagged], minlength=int(start.sum()))


def flag_rows(sequence: str, kind: str, table: pd.DataFrame, gt_id, proposal_id, group,
              category, rule: str) -> pd.DataFrame:
    count = len(table)
    return pd.DataFrame({
        "sequence": sequence, "frame": table["frame"].to_numpy(dtype=np.int64), "kind": kind,
        **{name: table[name].to_numpy(dtype=np.float64) for name in BOX},
        "gt_id": np.broadcast_to(gt_id, count), "proposal_id": np.broadcast_to(proposal_id, count),
        "group": np.broadcast_to(group, count), "score": 1.0,
        "category": np.broadcast_to(category, count),
        "evidence": json.dumps({"rule": rule})})


def missing_flags(sequence: str, tracks: pd.DataFrame, gt: pd.DataFrame,
                  ignore: pd.DataFrame) -> pd.DataFrame:
    """Runs of >= MIN_RUN tracked boxes that no GT box covers, outside the ignore regions."""
    tracks = tracks.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    frames, boxes = tracks["frame"].to_numpy(), tracks[BOX].to_numpy(dtype=np.float64)
    covered = best_overlap(frames, boxes, gt["frame"].to_numpy(), gt[BOX].to_numpy())[0]
    ignored = best_overlap(frames, boxes, ignore["frame"].to_numpy(), ignore[BOX].to_numpy(),
                           "ioa")[0]
    number, length = runs((covered < COVER_IOU) & (ignored < IGNORE_SHARE),
                          tracks["track_id"].to_numpy())
    chosen = (number >= 0) & (length[np.maximum(number, 0)] >= MIN_RUN)
    rows = tracks[chosen]
    return flag_rows(sequence, "missing", rows, -1, rows["track_id"].to_numpy(dtype=np.int64),
                     number[chosen], rows["category"].to_numpy(dtype=np.int64),
                     "tracked run no GT box covers")


def removal_flags(sequence: str, gt: pd.DataFrame, detections: pd.DataFrame) -> pd.DataFrame:
    """Whole GT tracks without detection support (spurious) and unsupported runs at the start
    or end of the others (out_of_span)."""
    gt = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    ident = gt["id"].to_numpy()
    support = best_overlap(gt["frame"].to_numpy(), gt[BOX].to_numpy(dtype=np.float64),
                           detections["frame"].to_numpy(), detections[BOX].to_numpy())[0]
    supported = support >= SUPPORT_IOU
    share = pd.Series(supported).groupby(ident).transform("mean").to_numpy()
    spurious = share < SPURIOUS_SUPPORT
    number, length = runs(~supported, ident)
    first = np.r_[True, ident[1:] != ident[:-1]]
    last = np.r_[ident[1:] != ident[:-1], True]
    at_end = np.zeros(len(length), dtype=bool)
    at_end[number[(first | last) & (number >= 0)]] = True
    end_run = (number >= 0) & at_end[np.maximum(number, 0)] & (length[np.maximum(number, 0)]
                                                                 >= MIN_RUN) & ~spurious
    parts = [flag_rows(sequence, "spurious", gt[spurious], ident[spurious], -1,
                       ident[spurious] * 2, -1, "GT track without detection support"),
             flag_rows(sequence, "out_of_span", gt[end_run], ident[end_run], -1,
                       number[end_run] * 2 + 1, -1, "GT track end without detection support")]
    return pd.concat(parts, ignore_index=True)


def flag_sequence(sequence: str, gt: pd.DataFrame, detections: pd.DataFrame,
                  ignore: pd.DataFrame) -> pd.DataFrame:
    """The plain flags of one sequence (groups numbered within it)."""
    detections = detections[detections["score"] > LOW_SCORE].reset_index(drop=True)
    tracks = track_detections(detections, TRACKER)
    matched = tracks["detection_index"].to_numpy() >= 0
    tracks = tracks[matched].reset_index(drop=True)
    # The detection's own box and category, not the filter's estimate.
    source = detections.iloc[tracks["detection_index"].to_numpy()]
    tracks[BOX] = source[BOX].to_numpy(dtype=np.float64)
    tracks["category"] = source["category"].to_numpy() if "category" in source else -1
    missing = missing_flags(sequence, tracks, gt, ignore)
    removals = removal_flags(sequence, gt, detections)
    removals["group"] += int(missing["group"].max()) + 1 if len(missing) else 0
    return pd.concat([missing, removals], ignore_index=True)


def plain_flags(root: str | Path, detections: str | None = None,
                sequences: list[str] | None = None) -> pd.DataFrame:
    """The plain flags of a dataset root (every sequence with detections by default)."""
    dataset = open_dataset(root)
    folder = resolve_detections(dataset, detections)
    parts, offset = [], 0
    for sequence in sequences or dataset.sequences:
        path = folder / f"{sequence}.txt"
        if not path.is_file():
            continue
        ignore_path = dataset.gt_path(sequence, "ignore")
        ignore = read_gt(ignore_path, "ignore") if ignore_path.is_file() else empty_gt("ignore")
        flags = flag_sequence(sequence, read_gt(dataset.gt_path(sequence, "gt"), "gt"),
                              read_detections(path), ignore)
        flags["group"] += offset
        offset = int(flags["group"].max()) + 1 if len(flags) else offset
        parts.append(flags)
    parts = [part for part in parts if len(part)]
    return normalise_flags(pd.concat(parts, ignore_index=True)) if parts else empty_flags()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="dataset root in the UAVDT layout")
    parser.add_argument("--out", type=Path, required=True, help="folder for flags.parquet/csv")
    parser.add_argument("--detections", help="detection set (NAME or folder; default the only)")
    args = parser.parse_args(argv)
    flags = plain_flags(args.root, args.detections)
    write_flags(flags, args.out)
    counts = flags["kind"].value_counts().to_dict()
    print(f"{len(flags)} flags ({', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}) "
          f"in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
