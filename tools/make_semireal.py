"""Build a semi-real UAVDT-layout dataset: real GT as truth, injected errors, simulated detections.

    .venv/bin/python tools/make_semireal.py GT_DIR OUT --split train|test|all [--seed 0]

GT_DIR is a folder of real UAVDT ``SEQ_gt*.txt`` files (e.g. /work/shared/data/uavdt/GT); it is
only read. OUT must not exist (or be empty). See uavdt_refine.synth.build_semireal.
"""

from __future__ import annotations

import argparse
import sys
import time

from uavdt_refine.synth import build_semireal, semireal_selection


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("gt_dir", help="folder with the real SEQ_gt*.txt files (read only)")
    parser.add_argument("out", help="output dataset root to create")
    parser.add_argument(
        "--split",
        choices=("train", "test", "all"),
        default="all",
        help="UAVDT split to use (from data_manifests/uavdt.json)",
    )
    parser.add_argument(
        "--sequences", nargs="*", default=None, help="explicit sequence names (overrides --split)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (same seed, same bytes)")
    args = parser.parse_args(argv)
    names, frame_counts = semireal_selection(args.gt_dir, args.split)
    if args.sequences:
        names = args.sequences
    started = time.perf_counter()
    try:
        path = build_semireal(
            args.gt_dir,
            args.out,
            names,
            args.seed,
            frame_counts=frame_counts,
            progress=lambda message: print(message, file=sys.stderr),
        )
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"{path} ({len(names)} sequences, {time.perf_counter() - started:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
