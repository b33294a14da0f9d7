"""A dataset root in the UAVDT layout: discovery and validation.

The full layout::

    ROOT/
      UAV-benchmark-M/SEQ/img000001.jpg ...          frames (optional)
      UAV-benchmark-MOTD_v1.0/GT/SEQ_gt.txt ...      ground truth (required)
      UAV-benchmark-MOTD_v1.0/RES_DET/det_NAME/SEQ.txt   detections (optional; a folder each)
      M_attr/{train,test}/SEQ_attr.txt               sequence attributes (optional)

A folder holding ``GT/`` directly, or a ``GT`` folder itself, is accepted too (that is how the
ground truth alone is often distributed). Images are optional: without them the tools run in
motion-only mode and say which cues are unavailable.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from uavdt_refine.formats import GT_FILE_SUFFIX, gt_file_name

IMAGES_FOLDER = "UAV-benchmark-M"
MOTD_FOLDER = "UAV-benchmark-MOTD_v1.0"
GT_FOLDER = "GT"
DETECTIONS_FOLDER = "RES_DET"
ATTRIBUTES_FOLDER = "M_attr"
SEQUENCE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
UNAVAILABLE_WITHOUT_IMAGES = (
    "appearance cues (colour histogram, scaled-image MSE, embeddings)",
    "camera motion compensation",
    "thumbnails in the report",
)


class DatasetError(ValueError):
    """A folder that is not a usable UAVDT-layout dataset root, with the reason."""


def image_file_name(frame: int) -> str:
    return f"img{frame:06d}.jpg"


def check_sequence_name(name: str) -> str:
    """Return ``name`` if it is a safe sequence name (letters, digits, '_' and '-'), else raise."""
    if not isinstance(name, str) or not SEQUENCE_NAME.match(name):
        raise DatasetError(f"not a valid sequence name: {name!r}")
    return name


@dataclass(frozen=True)
class DatasetRoot:
    """Where each part of a UAVDT-layout dataset lives. Build it with :func:`open_dataset`."""

    root: Path
    gt_dir: Path
    images_dir: Path | None
    detections_dirs: dict[str, Path] = field(default_factory=dict)
    attributes_dir: Path | None = None
    sequences: tuple[str, ...] = ()

    def gt_path(self, sequence: str, kind: str = "gt") -> Path:
        return self.gt_dir / gt_file_name(check_sequence_name(sequence), kind)

    def sequence_images_dir(self, sequence: str) -> Path | None:
        if self.images_dir is None:
            return None
        folder = self.images_dir / check_sequence_name(sequence)
        return folder if folder.is_dir() else None

    def image_path(self, sequence: str, frame: int) -> Path | None:
        folder = self.sequence_images_dir(sequence)
        return None if folder is None else folder / image_file_name(int(frame))

    def has_images(self, sequence: str) -> bool:
        folder = self.sequence_images_dir(sequence)
        return folder is not None and (folder / image_file_name(1)).is_file()

    def image_frame_count(self, sequence: str) -> int:
        """Number of ``img*.jpg`` frames of a sequence (0 without images)."""
        folder = self.sequence_images_dir(sequence)
        if folder is None:
            return 0
        return sum(
            1
            for entry in os.scandir(folder)
            if entry.name.startswith("img") and entry.name.endswith(".jpg")
        )

    def detections_dir(self, name: str | None = None) -> Path | None:
        """The ``det_NAME`` folder; without a name, the only one (None if there are none)."""
        if name is not None:
            if name not in self.detections_dirs:
                known = ", ".join(sorted(self.detections_dirs)) or "none"
                raise DatasetError(
                    f"no detections named {name!r} under {self.root} (found: {known})"
                )
            return self.detections_dirs[name]
        if not self.detections_dirs:
            return None
        if len(self.detections_dirs) > 1:
            raise DatasetError(
                f"{self.root} has several detection sets "
                f"({', '.join(sorted(self.detections_dirs))}); "
                "choose one with --detections"
            )
        return next(iter(self.detections_dirs.values()))

    def attributes_path(self, sequence: str) -> Path | None:
        if self.attributes_dir is None:
            return None
        for split in ("train", "test"):
            path = self.attributes_dir / split / f"{check_sequence_name(sequence)}_attr.txt"
            if path.is_file():
                return path
        return None

    def unavailable_cues(self, sequence: str) -> tuple[str, ...]:
        """What the tools cannot use for ``sequence`` (empty when its frames are present)."""
        return () if self.has_images(sequence) else UNAVAILABLE_WITHOUT_IMAGES


def _find_gt_dir(path: Path) -> tuple[Path, Path]:
    """(dataset root, GT folder) for any of the accepted shapes."""
    for root, gt in ((path, path / MOTD_FOLDER / GT_FOLDER), (path, path / GT_FOLDER)):
        if gt.is_dir():
            return root, gt
    if path.name == GT_FOLDER and path.is_dir():
        root = path.parent.parent if path.parent.name == MOTD_FOLDER else path.parent
        return root, path
    raise DatasetError(
        f"{path}: no ground truth found; expected {MOTD_FOLDER}/{GT_FOLDER}/ (UAVDT layout), "
        f"{GT_FOLDER}/, or a {GT_FOLDER} folder holding SEQ_gt.txt files"
    )


def open_dataset(path: str | os.PathLike) -> DatasetRoot:
    """Discover a UAVDT-layout dataset root; raises DatasetError with the reason if it is not."""
    path = Path(path).expanduser().resolve()
    if not path.exists():
        raise DatasetError(f"{path}: no such folder")
    if not path.is_dir():
        raise DatasetError(f"{path}: not a folder")
    root, gt_dir = _find_gt_dir(path)
    sequences = sorted(
        entry.name[: -len(GT_FILE_SUFFIX["gt"])]
        for entry in os.scandir(gt_dir)
        if entry.name.endswith(GT_FILE_SUFFIX["gt"])
    )
    if not sequences:
        raise DatasetError(f"{gt_dir}: no SEQ_gt.txt files")
    for sequence in sequences:
        check_sequence_name(sequence)
    detections_root = gt_dir.parent / DETECTIONS_FOLDER
    detections_dirs = {}
    if detections_root.is_dir():
        detections_dirs = {
            entry.name[len("det_") :] if entry.name.startswith("det_") else entry.name: Path(
                entry.path
            )
            for entry in sorted(os.scandir(detections_root), key=lambda e: e.name)
            if entry.is_dir()
        }
    images_dir = root / IMAGES_FOLDER
    attributes_dir = root / ATTRIBUTES_FOLDER
    return DatasetRoot(
        root=root,
        gt_dir=gt_dir,
        images_dir=images_dir if images_dir.is_dir() else None,
        detections_dirs=detections_dirs,
        attributes_dir=attributes_dir if attributes_dir.is_dir() else None,
        sequences=tuple(sequences),
    )


def validate_dataset(dataset: DatasetRoot) -> list[str]:
    """Problems with the layout (not the file contents): missing GT kinds, image folders or
    detection files for sequences that have no ground truth, and the reverse."""
    problems = []
    for sequence in dataset.sequences:
        for kind in ("whole", "ignore"):
            if not dataset.gt_path(sequence, kind).is_file():
                problems.append(f"{sequence}: missing {dataset.gt_path(sequence, kind).name}")
    known = set(dataset.sequences)
    if dataset.images_dir is not None:
        for entry in os.scandir(dataset.images_dir):
            if entry.is_dir() and entry.name not in known:
                problems.append(f"{entry.path}: images for a sequence without ground truth")
    for name, folder in dataset.detections_dirs.items():
        present = {p.stem for p in folder.glob("*.txt")}
        for sequence in dataset.sequences:
            if sequence not in present:
                problems.append(f"det_{name}: no detections for {sequence}")
        for extra in sorted(present - known):
            problems.append(
                f"det_{name}/{extra}.txt: detections for a sequence without ground truth"
            )
    return problems
