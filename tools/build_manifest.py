"""Rebuild data_manifests/uavdt.json from a pristine copy of the UAVDT ground truth.

Usage: python tools/build_manifest.py GT_DIR FRAMES_TSV [--out data_manifests/uavdt.json]
(e.g. ../shared/data/uavdt/GT ../shared/data/uavdt/frames.tsv). Only run it on an unmodified copy:
the manifest is what `uavdt-refine manifest verify` checks other copies against.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sftrack.io import atomic_write_text
from uavdt_refine.manifest import DEFAULT_MANIFEST, build_manifest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("gt_dir", type=Path)
    parser.add_argument("frames_tsv", type=Path)
    parser.add_argument("--out", type=Path, default=DEFAULT_MANIFEST)
    args = parser.parse_args()
    manifest = build_manifest(args.gt_dir, args.frames_tsv)
    atomic_write_text(args.out, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    boxes = sum(
        f["boxes"]
        for s in manifest["sequences"].values()
        for n, f in s["files"].items()
        if n.endswith("_gt.txt")
    )
    print(f"{args.out}: {len(manifest['sequences'])} sequences, {boxes} evaluation boxes")


if __name__ == "__main__":
    main()
