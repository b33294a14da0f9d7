"""The whole workflow on built-in demo data: synthesise, scan, report, auto-accept export, diff.

Each stage writes plain files into its own folder under ``out``, so any stage can be rerun alone
with the command the summary prints.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path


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
    """Run every stage into ``out`` (which must not exist yet, or be empty)."""
    from uavdt_refine.diff import diff_gt_dirs, format_diff_text
    from uavdt_refine.export import export_from_journal
    from uavdt_refine.scan import run_scan
    from uavdt_refine.synth import synthesize_dataset

    out = Path(out).expanduser().resolve()
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} exists and is not empty; choose a new folder for the demo")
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
    before = diff_gt_dirs(dataset / "truth", dataset).total()
    after = diff_gt_dirs(dataset / "truth", refined).total()
    return DemoOutputs(
        dataset,
        scan_dir,
        journal,
        refined,
        summary,
        format_diff_text(published),
        _errors(before),
        _errors(after),
    )


def _errors(versus_truth) -> dict:
    """Annotation errors left, from a diff truth -> annotation: boxes the annotation lacks,
    boxes it has that the truth does not, and boxes it places differently."""
    return {
        "missing": versus_truth.boxes_removed,
        "extra": versus_truth.boxes_added,
        "misplaced": versus_truth.boxes_moved,
    }
