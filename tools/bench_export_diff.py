"""Benchmark: export and diff of the full UAVDT ground truth (target: <= 10 s on one core).

Builds a dataset root from the real GT ($UAVDT_SHARED_GT or --gt) in a temporary folder, with a
decision set that touches every sequence (the worst case for export: nothing can be copied):
per sequence, accepted missing stretches (new tracks), out-of-span removals, drift moves, edits,
and add / delete / modify decisions. Then times, on one thread:

* ``export``: :func:`uavdt_refine.export.export_dataset` (refine, write, diff, provenance);
* ``diff``: :func:`uavdt_refine.diff.diff_gt_dirs` of the source against the export;

and, as baselines measured in the same run: the floor of reading and rewriting every GT file
(``read_gt`` + ``format_gt``), and a naive diff (one IoU matrix and one Hungarian solve per frame,
no exact pre-pairing). ``--quick`` uses 10 sequences and finishes well under a minute.

    .venv/bin/python tools/bench_export_diff.py [--quick] [--gt /path/to/GT]
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

from sftrack.boxes import iou_matrix  # noqa: E402
from uavdt_refine.diff import diff_gt_dirs, format_diff_text  # noqa: E402
from uavdt_refine.export import export_dataset  # noqa: E402
from uavdt_refine.flags import normalise_flags  # noqa: E402
from uavdt_refine.formats import GT_KINDS, format_gt, gt_file_name, read_gt  # noqa: E402


def build_root(gt_source: Path, folder: Path, sequences: list[str]) -> Path:
    root = folder / "root"
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    gt_dir.mkdir(parents=True)
    for name in sequences:
        for suffix in ("_gt.txt", "_gt_whole.txt", "_gt_ignore.txt"):
            shutil.copyfile(gt_source / f"{name}{suffix}", gt_dir / f"{name}{suffix}")
    return root


def decision_set(root: Path, sequences: list[str], per_sequence: int, seed: int = 0
                 ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Flags and effective decisions touching every sequence: per_sequence accepted flags of
    each kind mix, plus a few direct add / delete / modify decisions."""
    rng = np.random.default_rng(seed)
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    flags, decisions = [], []
    flag_id = group = 0

    def decide(sequence, action, flag=-1, payload=None):
        decisions.append({"decision_id": len(decisions) + 1, "flag_id": flag,
                          "sequence": sequence, "action": action, "payload": payload or {},
                          "reviewer": "bench", "decided_at": "2026-01-01T00:00:00+00:00"})

    for sequence in sequences:
        whole = read_gt(gt_dir / f"{sequence}_gt_whole.txt")
        frames = int(whole["frame"].max())
        picks = whole.iloc[rng.choice(len(whole), per_sequence, replace=False)]
        half = per_sequence // 2
        # New tracks: stretches of 20 frames, 1 group each (half of the flags).
        for start in rng.integers(1, max(frames - 20, 2), half // 20 + 1):
            for frame in range(int(start), int(start) + 20):
                flags.append({"flag_id": flag_id, "sequence": sequence, "frame": frame,
                              "kind": "missing", "left": 5.0 + frame % 50, "top": 5.0,
                              "width": 20.0, "height": 12.0, "gt_id": -1, "group": group})
                decide(sequence, "accept", flag_id)
                flag_id += 1
            group += 1
        for number, row in enumerate(picks.itertuples()):
            kind = ("out_of_span", "drift")[number % 2]
            flags.append({"flag_id": flag_id, "sequence": sequence, "frame": int(row.frame),
                          "kind": kind, "left": row.left + (number % 2) * 2, "top": row.top,
                          "width": row.width, "height": row.height, "gt_id": int(row.id),
                          "group": group})
            decide(sequence, "accept", flag_id)
            flag_id += 1
            group += 1
        decide(sequence, "add", payload={"frame": 1, "left": 1.0, "top": 1.0, "width": 9.0,
                                         "height": 9.0})
        decide(sequence, "modify", payload={"frame": int(picks.iloc[1].frame),
                                            "id": int(picks.iloc[1].id), "top": 3.0})
        decide(sequence, "delete", payload={"frame": int(picks.iloc[3].frame),
                                            "id": int(picks.iloc[3].id)})
    table = pd.DataFrame(flags).assign(proposal_id=-1, score=0.9, category=-1, evidence="{}")
    return normalise_flags(table), pd.DataFrame(decisions)


def rewrite_floor(root: Path, sequences: list[str]) -> None:
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    for sequence in sequences:
        for kind in GT_KINDS:
            format_gt(read_gt(gt_dir / gt_file_name(sequence, kind), kind), kind)


def naive_diff(original: Path, refined: Path, sequences: list[str]) -> tuple[int, int]:
    """Per-frame IoU matrix + Hungarian, frame by frame: the obvious implementation."""
    added = removed = 0
    for sequence in sequences:
        a = read_gt(original / f"{sequence}_gt.txt")
        b = read_gt(refined / f"{sequence}_gt.txt")
        groups_b = {frame: part for frame, part in b.groupby("frame")}
        for frame, part_a in a.groupby("frame"):
            part_b = groups_b.pop(frame, None)
            if part_b is None:
                removed += len(part_a)
                continue
            iou = iou_matrix(part_a[["left", "top", "width", "height"]].to_numpy(),
                             part_b[["left", "top", "width", "height"]].to_numpy())
            rows, cols = linear_sum_assignment(1.0 - iou)
            matched = int((iou[rows, cols] >= 0.5).sum())
            removed += len(part_a) - matched
            added += len(part_b) - matched
        added += sum(len(part) for part in groups_b.values())
    return added, removed


def timed(label: str, function, *args):
    """Run once; print wall-clock and CPU seconds (CPU time is what "one core" means when other
    processes share the machine). Returns (value, cpu seconds)."""
    start, start_cpu = time.perf_counter(), time.process_time()
    value = function(*args)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    print(f"{label:<50} {elapsed:7.2f} s wall {cpu:7.2f} s cpu")
    return value, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gt", type=Path, default=os.environ.get("UAVDT_SHARED_GT"),
                        help="UAVDT GT folder (default: $UAVDT_SHARED_GT)")
    parser.add_argument("--quick", action="store_true", help="10 sequences only")
    parser.add_argument("--per-sequence", type=int, default=400,
                        help="accepted flags per sequence besides the new-track stretches")
    args = parser.parse_args()
    if args.gt is None or not Path(args.gt).is_dir():
        print("give --gt or set UAVDT_SHARED_GT to the real UAVDT GT folder", file=sys.stderr)
        return 2
    gt_source = Path(args.gt)
    sequences = sorted(p.name[:-7] for p in gt_source.glob("*_gt.txt"))
    if args.quick:
        sequences = sequences[::5]
    with tempfile.TemporaryDirectory(prefix="bench_export_") as folder:
        folder = Path(folder)
        root = build_root(gt_source, folder, sequences)
        flags, decisions = decision_set(root, sequences, args.per_sequence)
        boxes = sum(len(read_gt(root / "UAV-benchmark-MOTD_v1.0/GT" / f"{s}_gt_whole.txt"))
                    for s in sequences)
        print(f"{len(sequences)} sequences, {boxes:,} whole boxes, {len(decisions):,} decisions "
              f"touching every sequence; one thread")
        _, floor = timed("baseline: read + format every GT file", rewrite_floor, root, sequences)
        result, export_time = timed("export_dataset (refine, write, diff, provenance)",
                                    export_dataset, root, folder / "out", flags, decisions)
        diff, diff_time = timed("diff_gt_dirs (exact pre-pairing + Hungarian)", diff_gt_dirs,
                                root, folder / "out")
        naive, naive_time = timed("baseline: naive per-frame Hungarian diff", naive_diff,
                                  root / "UAV-benchmark-MOTD_v1.0/GT", folder / "out/GT",
                                  sequences)
        total = diff.total()
        skipped = result.provenance["decisions_skipped"]
        print(format_diff_text(diff), end="")
        print(f"decisions applied {result.provenance['decisions_applied']:,}, skipped {skipped:,}")
        agrees = naive == (total.boxes_added, total.boxes_removed)
        print(f"naive diff agrees on added/removed: {agrees}")
        print(f"export + diff: {export_time + diff_time:.2f} s cpu (target <= 10 s; floor "
              f"{floor:.2f} s; diff {naive_time / max(diff_time, 1e-9):.1f}x faster than naive)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
