"""The whole workflow on built-in demo data: synthesise, scan, report, auto-accept export, diff.

Each stage writes plain files into its own folder under ``out``, so any stage can be rerun alone
with the command the summary prints.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PLACEMENT_IOU = 0.7
"""A box held for a true box at a lower IoU than this is misplaced (UAVDT's detection benchmark
counts a match from IoU 0.7)."""

DEMO_MARKER = ".uavdt-refine-demo"
"""The file that marks a folder as the demo's own output, which a later demo may replace."""


@dataclass(frozen=True)
class DemoOutputs:
    dataset: Path
    scan: Path
    journal: Path
    refined: Path
    summary: dict
    diff_vs_published: str
    errors_before: dict
    errors_after: dict


def run_demo(
    out: str | os.PathLike,
    *,
    sequences: int = 2,
    frames: int = 150,
    seed: int = 0,
    auto_accept: float = 0.5,
    jobs: int = 2,
    say: Callable[[str], None] = print,
) -> DemoOutputs:
    """Run every stage into ``out``: a new or empty folder, or an earlier demo's output (marked
    by ``DEMO_MARKER``), which is deleted first; any other folder is refused."""
    from uavdt_refine.diff import diff_gt_dirs, format_diff_text
    from uavdt_refine.export import export_from_journal
    from uavdt_refine.scan import run_scan
    from uavdt_refine.synth import synthesize_dataset

    out = Path(out).expanduser().resolve()
    if out.exists() and any(out.iterdir()):
        if not (out / DEMO_MARKER).is_file():
            raise ValueError(f"{out} exists, is not empty and holds no earlier demo output; "
                             "choose a new folder for the demo")
        say(f"replacing the earlier demo output in {out} ...")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    # Marked before the first stage, so that an interrupted run is replaced by the next one too.
    (out / DEMO_MARKER).write_text("written by `uavdt-refine demo`; a later demo replaces this "
                                   "folder\n")
    dataset = out / "dataset"
    scan_dir = out / "scan"
    journal = out / "review.db"
    refined = out / "refined"

    say(f"1/4 synthesising {sequences} sequences x {frames} frames (seed {seed}) ...")
    synthesize_dataset(dataset, sequences=sequences, frames=frames, seed=seed)
    say("2/4 scanning with SFTrack proposals ...")
    summary = run_scan(dataset, scan_dir, jobs=jobs)
    say(f"3/4 exporting with every flag scored >= {auto_accept} accepted ...")
    export_from_journal(
        dataset,
        journal,
        refined,
        flags_path=scan_dir / "flags.parquet",
        auto_accept_score=auto_accept,
    )
    say("4/4 comparing ...")
    published = diff_gt_dirs(dataset, refined)
    return DemoOutputs(
        dataset,
        scan_dir,
        journal,
        refined,
        summary,
        format_diff_text(published),
        annotation_errors(dataset / "truth", dataset),
        annotation_errors(dataset / "truth", refined),
    )


def annotation_errors(truth: Path, annotation: Path, placement_iou: float = PLACEMENT_IOU
                      ) -> dict:
    """Annotation errors left, against the truth (both GT folders or roots; ``SEQ_gt.txt``
    files): ``missing`` true boxes the annotation lacks, ``extra`` boxes it has that the truth
    does not, ``misplaced`` boxes it holds for a true box but at IoU below ``placement_iou``
    with it, and ``inexact`` ones at or above that, yet not identical (an added box drawn where
    the tracker saw the object); ``inexact_median_iou``: their median IoU (NaN if none)."""
    from uavdt_refine.diff import diff_gt_dirs, gt_folder, paired_boxes
    from uavdt_refine.formats import BOX_COLUMNS, gt_file_name, read_gt
    from uavdt_refine.rules import iou_matrix_pairs

    versus_truth = diff_gt_dirs(truth, annotation)
    folder_truth, folder_annotation = gt_folder(truth), gt_folder(annotation)
    overlaps = []
    for item in versus_truth.per_sequence:
        path_truth = folder_truth / gt_file_name(item.sequence, "gt")
        path_annotation = folder_annotation / gt_file_name(item.sequence, "gt")
        if not item.boxes_moved or not (path_truth.is_file() and path_annotation.is_file()):
            continue
        table_truth, table_annotation = read_gt(path_truth, "gt"), read_gt(path_annotation, "gt")
        index_truth, index_annotation = paired_boxes(table_truth, table_annotation)
        boxes_truth = table_truth[list(BOX_COLUMNS)].to_numpy(np.float64)[index_truth]
        boxes_annotation = table_annotation[list(BOX_COLUMNS)].to_numpy(np.float64)[
            index_annotation]
        moved = np.any(boxes_truth != boxes_annotation, axis=1)
        overlaps.append(iou_matrix_pairs(boxes_truth[moved], boxes_annotation[moved]))
    iou = np.concatenate(overlaps) if overlaps else np.zeros(0)  # of the moved pairs
    inexact = iou[iou >= placement_iou]
    total = versus_truth.total()
    return {
        "missing": total.boxes_removed,
        "extra": total.boxes_added,
        "misplaced": int((iou < placement_iou).sum()),
        "inexact": len(inexact),
        "inexact_median_iou": float(np.median(inexact)) if len(inexact) else float("nan"),
    }
