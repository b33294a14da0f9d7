"""What a UAVDT copy must contain: sequences, splits, frame counts, and each GT file's box count,
track count and sha256 (``data_manifests/uavdt.json``), and checking a copy against it."""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from uavdt_refine.checksums import file_sha256
from uavdt_refine.formats import GT_KINDS, IMAGE_HEIGHT, IMAGE_WIDTH, gt_file_name, read_gt
from uavdt_refine.layout import DatasetRoot

DEFAULT_MANIFEST = Path(__file__).resolve().parents[1] / "data_manifests" / "uavdt.json"
TEST_SEQUENCES = (
    "M0203 M0205 M0208 M0209 M0403 M0601 M0602 M0606 M0701 M0801 M0802 M1001 "
    "M1004 M1007 M1009 M1101 M1301 M1302 M1303 M1401"
).split()


def describe_gt_file(path: str | os.PathLike) -> dict:
    """Box count, track (id) count and sha256 of one ground-truth file."""
    table = read_gt(path)
    return {
        "boxes": int(len(table)),
        "tracks": int(table["id"].nunique()),
        "sha256": file_sha256(path),
    }


def build_manifest(
    gt_dir: str | os.PathLike,
    frames_tsv: str | os.PathLike,
    test_sequences: tuple[str, ...] | list[str] = TEST_SEQUENCES,
) -> dict:
    """The manifest of a pristine copy: every sequence in ``frames_tsv`` with its GT files."""
    gt_dir = Path(gt_dir)
    with open(frames_tsv, newline="", encoding="utf-8") as handle:
        frames = {
            row["sequence"]: int(row["frames"]) for row in csv.DictReader(handle, delimiter="\t")
        }
    sequences = {}
    for sequence in sorted(frames):
        sequences[sequence] = {
            "split": "test" if sequence in test_sequences else "train",
            "frames": frames[sequence],
            "files": {
                gt_file_name(sequence, kind): describe_gt_file(
                    gt_dir / gt_file_name(sequence, kind)
                )
                for kind in GT_KINDS
            },
        }
    return {
        "dataset": "UAVDT (UAV-benchmark-M, MOT ground truth UAV-benchmark-MOTD_v1.0)",
        "image_size": [IMAGE_WIDTH, IMAGE_HEIGHT],
        "splits": {
            "train": sorted(s for s in sequences if sequences[s]["split"] == "train"),
            "test": sorted(s for s in sequences if sequences[s]["split"] == "test"),
        },
        "sequences": sequences,
    }


def load_manifest(path: str | os.PathLike = DEFAULT_MANIFEST) -> dict:
    with open(path, encoding="utf-8") as handle:
        return json.load(handle)


def split_of(sequence: str, manifest: dict | None = None) -> str | None:
    """'train' or 'test' for a UAVDT sequence, None for a sequence the manifest does not know."""
    manifest = manifest or load_manifest()
    entry = manifest["sequences"].get(sequence)
    return entry["split"] if entry else None


@dataclass
class VerifyReport:
    """The outcome of checking a copy: lists of human-readable lines, empty when all is well."""

    missing: list[str] = field(default_factory=list)
    extra: list[str] = field(default_factory=list)
    altered: list[str] = field(default_factory=list)
    frame_counts: list[str] = field(default_factory=list)
    checked_files: int = 0

    @property
    def ok(self) -> bool:
        return not (self.missing or self.extra or self.altered or self.frame_counts)

    def lines(self) -> list[str]:
        out = []
        for title, items in (
            ("missing", self.missing),
            ("extra", self.extra),
            ("altered", self.altered),
            ("frame count", self.frame_counts),
        ):
            out.extend(f"{title}: {item}" for item in items)
        return out


def verify_dataset(dataset: DatasetRoot, manifest: dict) -> VerifyReport:
    """Compare a dataset root's GT files (and frame counts, where images exist) with a manifest."""
    report = VerifyReport()
    expected = {
        name: (sequence, info)
        for sequence, entry in manifest["sequences"].items()
        for name, info in entry["files"].items()
    }
    present = {p.name for p in dataset.gt_dir.glob("*.txt")}
    for name in sorted(set(expected) - present):
        report.missing.append(str(dataset.gt_dir / name))
    for name in sorted(present - set(expected)):
        report.extra.append(str(dataset.gt_dir / name))
    for name in sorted(set(expected) & present):
        path = dataset.gt_dir / name
        info = expected[name][1]
        report.checked_files += 1
        if file_sha256(path) == info["sha256"]:
            continue
        try:
            actual = describe_gt_file(path)
            detail = (
                f"boxes {info['boxes']} -> {actual['boxes']}, "
                f"tracks {info['tracks']} -> {actual['tracks']}"
            )
        except ValueError as error:
            detail = f"unreadable: {error}"
        report.altered.append(f"{path} (sha256 differs; {detail})")
    if dataset.images_dir is not None:
        for sequence, entry in manifest["sequences"].items():
            if dataset.sequence_images_dir(sequence) is None:
                continue
            count = dataset.image_frame_count(sequence)
            if count != entry["frames"]:
                report.frame_counts.append(
                    f"{sequence}: {count} frames, manifest says {entry['frames']}"
                )
    return report
