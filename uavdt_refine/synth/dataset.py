"""Writing a dataset root in the UAVDT layout, and the rendered synthetic builder.

:func:`synthesize_dataset` renders sequences of the synthetic world
(:mod:`~uavdt_refine.synth.world`, :mod:`~uavdt_refine.synth.render`), simulates their
detections (:mod:`~uavdt_refine.synth.detector`) and writes them in the UAVDT layout with
annotation errors (:mod:`~uavdt_refine.synth.inject`) in the published GT.

Both builders, this one and :func:`~uavdt_refine.synth.semireal.build_semireal`, build the root
in a sibling folder that takes its place only when complete (:class:`Staging`) and write
``OUT/truth/`` next to the dataset (:func:`write_truth_tables`)::

    truth/GT/SEQ_gt*.txt          the clean ground truth (what the published GT should be)
    truth/injected.csv            sequence, kind, frame, id, left, top, width, height
    truth/camera_motion.csv       sequence, frame, a00 .. a12 (image affine frame k-1 -> k)
    truth/detection_sources.csv   sequence, line, source: what each detection line came from
    truth/README.txt              the above, in words
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.config import require
from sftrack.io import atomic_write_text
from uavdt_refine.formats import (
    Attributes,
    empty_gt,
    gt_file_name,
    gt_table_from_values,
    sort_gt,
    write_attributes,
    write_detections,
    write_gt,
)
from uavdt_refine.layout import (
    ATTRIBUTES_FOLDER,
    DETECTIONS_FOLDER,
    GT_FOLDER,
    IMAGES_FOLDER,
    MOTD_FOLDER,
    image_file_name,
)
from uavdt_refine.synth.detector import camera_motion_array, simulate_detections
from uavdt_refine.synth.inject import InjectionConfig, apply_injection, inject_errors
from uavdt_refine.synth.render import render_frame
from uavdt_refine.synth.world import SceneConfig, simulate_scene

DETECTOR_NAME = "synth"
TRUTH_FOLDER = "truth"
MOTION_COLUMNS = ("a00", "a01", "a02", "a10", "a11", "a12")


# --------------------------------------------------------------------------------------------
# writing a dataset root


def sequence_names(count: int) -> list[str]:
    """S0101, S0102, ... S0199, S0201, ...: UAVDT-like names that cannot clash with M-names."""
    return [f"S{index // 99 + 1:02d}{index % 99 + 1:02d}" for index in range(count)]


class Staging:
    """Build a dataset in a temporary sibling folder and move it into place only when complete."""

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out).expanduser().resolve()
        if self.out.exists() and (not self.out.is_dir() or any(self.out.iterdir())):
            raise ValueError(
                f"{self.out} already exists and is not an empty folder; choose a new output folder"
            )
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(
            tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=self.out.parent)
        )

    def __enter__(self) -> Path:
        return self.path

    def __exit__(self, error_type, error, traceback) -> None:
        if error_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        if self.out.exists():
            self.out.rmdir()
        os.replace(self.path, self.out)


def published_gt_dir(root: Path) -> Path:
    """The folder of a dataset root's published GT files (``UAV-benchmark-MOTD_v1.0/GT``)."""
    return root / MOTD_FOLDER / GT_FOLDER


def _write_csv(table: pd.DataFrame, path: Path) -> None:
    atomic_write_text(path, table.to_csv(index=False, lineterminator="\n"))


def motion_table(sequence: str, motion: np.ndarray) -> pd.DataFrame:
    """A sequence's (frames, 2, 3) camera motion as ``camera_motion.csv`` rows: sequence,
    frame, then the affine's entries ``MOTION_COLUMNS`` row by row."""
    flat = motion.reshape(len(motion), 6)
    table = pd.DataFrame(
        {"sequence": sequence, "frame": np.arange(1, len(motion) + 1, dtype=np.int64)}
    )
    for index, name in enumerate(MOTION_COLUMNS):
        table[name] = flat[:, index]
    return table


def sources_table(sequence: str, detections: pd.DataFrame) -> pd.DataFrame:
    """``detection_sources.csv`` rows of a sequence: the ``source`` of each detection, by its
    1-based line in the written detection file (the detections in the order written)."""
    return pd.DataFrame(
        {
            "sequence": sequence,
            "line": np.arange(1, len(detections) + 1, dtype=np.int64),
            "source": detections["source"].to_numpy(dtype=np.int64),
        }
    )


@dataclass(frozen=True)
class SequenceTruth:
    """What one sequence adds to the truth tables: its rows of ``injected.csv``,
    ``camera_motion.csv`` (:func:`motion_table`) and ``detection_sources.csv``
    (:func:`sources_table`)."""

    injected: pd.DataFrame
    motion: pd.DataFrame
    sources: pd.DataFrame


_TRUTH_README = """\
Truth for the dataset one folder up ({what}).

GT/SEQ_gt.txt, SEQ_gt_whole.txt, SEQ_gt_ignore.txt
    The clean ground truth, in the UAVDT formats. The published GT under
    UAV-benchmark-MOTD_v1.0/GT/ is this plus the injected annotation errors.

injected.csv  (sequence, kind, frame, id, left, top, width, height)
    One row per box of an injected error.
    missing_box, missing_track, gap: boxes of the clean truth that the published GT lacks
        (single boxes or short runs; a whole track; a hole of 5-20 frames inside a track).
    early_start, late_end: boxes the published GT adds before a track's true start or after its
        true end, with the track's id (its motion extrapolated; held at the image border).
    spurious_track: boxes of a track the published GT adds where there is no object (a fresh id).
    drift, drifted: a stretch of 8-40 frames inside a track where the published box slides away
        from the object and back (a lagging interpolated annotation); per frame, drift holds the
        true box and drifted (same frame and id) the published one.
    published = clean - (missing_box + missing_track + gap + drift)
                      + (early_start + late_end + spurious_track + drifted),
    box for box, in SEQ_gt_whole.txt; SEQ_gt.txt holds the same change restricted to its boxes.

camera_motion.csv  (sequence, frame, a00, a01, a02, a10, a11, a12)
    {motion}
    Row for frame k: the 2x3 affine [[a00 a01 a02] [a10 a11 a12]] mapping image coordinates of
    frame k-1 to frame k (frame 1 holds the identity).

detection_sources.csv  (sequence, line, source)
    For each line (1-based) of RES_DET/det_{detector}/SEQ.txt, where the detection came from:
    a GT id (a true object), -1 (a random false positive) or -2, -3, ... (one persistent
    false source each: a place fixed in the scene that the detector keeps firing on).{parked}
"""


def write_truth_tables(
    root: Path, results: Iterable[SequenceTruth], what: str, motion: str, parked: str
) -> None:
    """Write ``root/truth/``'s tables from every sequence's :class:`SequenceTruth`, and its
    README: ``what`` the dataset is, how its camera ``motion`` was found, and a note on
    ``parked`` sources (may be empty)."""
    results = list(results)
    truth = root / TRUTH_FOLDER
    injected = pd.concat([r.injected for r in results], ignore_index=True)
    _write_csv(injected, truth / "injected.csv")
    _write_csv(
        pd.concat([r.motion for r in results], ignore_index=True), truth / "camera_motion.csv"
    )
    _write_csv(
        pd.concat([r.sources for r in results], ignore_index=True), truth / "detection_sources.csv"
    )
    atomic_write_text(
        truth / "README.txt",
        _TRUTH_README.format(what=what, motion=motion, parked=parked, detector=DETECTOR_NAME),
    )


def read_camera_motion(
    path: str | os.PathLike, sequence: str, frames: int | None = None
) -> np.ndarray:
    """The (frames, 2, 3) camera motion of ``sequence`` from a truth ``camera_motion.csv``."""
    table = pd.read_csv(path, dtype={"sequence": "string"})
    rows = table[table["sequence"] == sequence]
    if rows.empty:
        raise ValueError(f"{path}: no camera motion for sequence {sequence!r}")
    return camera_motion_array(rows, int(frames or rows["frame"].max()))


# --------------------------------------------------------------------------------------------
# the rendered builder


def synthesize_dataset(
    out: str | os.PathLike,
    sequences: int = 2,
    frames: int = 150,
    seed: int = 0,
    *,
    fast_fraction: float = 0.5,
    images: bool = True,
    jpeg_quality: int = 90,
    scene_config=None,
    detection_config=None,
    injection_config: InjectionConfig | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Write a synthetic UAVDT-layout dataset root at ``out`` (which must not exist or be empty).

    Per sequence (S0101, S0102, ...): rendered frames ``UAV-benchmark-M/SEQ/img000001.jpg``
    (unless ``images`` is False), the published GT with injected errors
    (``UAV-benchmark-MOTD_v1.0/GT/``), simulated detections (``RES_DET/det_synth/SEQ.txt``),
    attributes (``M_attr/train`` for even, ``M_attr/test`` for odd sequence numbers), and the
    truth folder (see the module docstring). ``fast_fraction`` of the sequences get a fast,
    rotating, zooming camera. ``scene_config`` / ``detection_config`` are a
    :class:`~uavdt_refine.synth.world.SceneConfig` (its ``frames`` and ``fast`` are set per
    sequence) and a :class:`~uavdt_refine.synth.detector.DetectionConfig`. The same arguments
    give the same bytes. The folder appears only when complete.
    """
    from dataclasses import replace

    require(
        isinstance(sequences, int) and 1 <= sequences <= 99 * 99,
        f"sequences must be 1..9801, got {sequences!r}",
    )
    require(
        isinstance(frames, int) and frames >= 2, f"frames must be an integer >= 2, got {frames!r}"
    )
    require(0.0 <= fast_fraction <= 1.0, f"fast_fraction must lie in [0, 1], got {fast_fraction!r}")
    require(1 <= jpeg_quality <= 100, f"jpeg_quality must lie in 1..100, got {jpeg_quality!r}")
    base = scene_config or SceneConfig()
    require(isinstance(base, SceneConfig), "scene_config must be a uavdt_refine.synth.SceneConfig")
    staging = Staging(out)
    results = []
    with staging as root:
        for index, name in enumerate(sequence_names(sequences)):
            if progress:
                progress(f"{name}: simulating")
            config = replace(base, frames=frames, fast=_is_fast(index, fast_fraction))
            results.append(
                _synthesize_sequence(
                    root,
                    name,
                    index,
                    seed,
                    config,
                    detection_config,
                    injection_config,
                    images,
                    jpeg_quality,
                    workers,
                    progress,
                )
            )
        write_truth_tables(
            root,
            results,
            "a synthetic dataset rendered by uavdt_refine.synth",
            "The true camera motion used to render the frames.",
            "\n    Ids from 1000001 are "
            "parked vehicles in the dense areas (not annotated; see SEQ_gt_ignore.txt).",
        )
    return staging.out


def _synthesize_sequence(
    root: Path,
    name: str,
    index: int,
    seed: int,
    config,
    detection_config,
    injection_config,
    images: bool,
    jpeg_quality: int,
    workers,
    progress,
) -> SequenceTruth:
    sequence_seed = int(np.random.SeedSequence([int(seed), index]).generate_state(1)[0])
    scene = simulate_scene(config, sequence_seed)
    whole, gt = _gt_from_truth(scene.annotated())
    ignore = _ignore_from_areas(scene.dense_areas)
    image_size = (config.image_width, config.image_height)
    published_whole, injected = inject_errors(
        whole,
        seed,
        injection_config,
        sequence=name,
        frame_count=config.frames,
        image_size=image_size,
        ignore=ignore,
    )
    published_gt = apply_injection(gt, injected, "gt")

    detector_truth = pd.concat([scene.truth, scene.parked], ignore_index=True)
    detections = simulate_detections(
        detector_truth,
        detection_config,
        sequence_seed,
        image_size,
        scene.camera_motion,
        frames=config.frames,
        false_source_boxes=scene.decoys,
    )

    gt_dir, truth_gt = published_gt_dir(root), root / TRUTH_FOLDER / GT_FOLDER
    for table, kind in ((published_whole, "whole"), (published_gt, "gt"), (ignore, "ignore")):
        write_gt(table, gt_dir / gt_file_name(name, kind), kind)
    for table, kind in ((whole, "whole"), (gt, "gt"), (ignore, "ignore")):
        write_gt(table, truth_gt / gt_file_name(name, kind), kind)
    write_detections(
        detections, root / MOTD_FOLDER / DETECTIONS_FOLDER / f"det_{DETECTOR_NAME}" / f"{name}.txt"
    )
    split = "train" if index % 2 == 0 else "test"
    write_attributes(
        _attributes(scene.zoom, config.frames),
        root / ATTRIBUTES_FOLDER / split / f"{name}_attr.txt",
    )

    if images:
        if progress:
            progress(f"{name}: rendering {config.frames} frames")
        folder = root / IMAGES_FOLDER / name
        folder.mkdir(parents=True, exist_ok=True)
        parameters = [int(__import__("cv2").IMWRITE_JPEG_QUALITY), int(jpeg_quality)]

        def write(frame: int) -> None:
            import cv2

            ok, encoded = cv2.imencode(".jpg", render_frame(scene, frame), parameters)
            if not ok:
                raise OSError(f"could not encode frame {frame} of {name}")
            (folder / image_file_name(frame)).write_bytes(encoded.tobytes())

        with ThreadPoolExecutor(max_workers=workers or min(4, os.cpu_count() or 1)) as pool:
            list(pool.map(write, range(1, config.frames + 1)))
    return SequenceTruth(
        injected, motion_table(name, scene.camera_motion), sources_table(name, detections)
    )


def _gt_from_truth(annotated: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Clean 'whole' and 'gt' tables from a scene's annotated truth (``Scene.annotated()``):
    integer boxes, UAVDT out-of-view and occlusion levels; gt keeps the fully-in-view boxes."""
    rows = annotated
    out = 1.0 - rows["in_view"].to_numpy()
    out_of_view = np.where(out <= 0.01, 1, np.where(out <= 0.3, 3, 2))
    visible = rows["occlusion_visibility"].to_numpy()
    occlusion = np.where(
        visible >= 0.99, 1, np.where(visible >= 0.7, 4, np.where(visible >= 0.3, 3, 2))
    )
    values = np.column_stack(
        [
            rows["frame"],
            rows["id"],
            *_integral_boxes(rows),
            out_of_view,
            occlusion,
            rows["category"],
        ]
    )
    whole = sort_gt(gt_table_from_values(values, "whole"))
    in_gt = whole["out_of_view"].to_numpy() == 1
    gt_values = whole.to_numpy(dtype=np.float64)[in_gt]
    gt_values[:, 6:] = (1, 1, -1)
    return whole, sort_gt(gt_table_from_values(gt_values, "gt"))


def _integral_boxes(rows: pd.DataFrame) -> tuple[np.ndarray, ...]:
    """(left, top, width, height) rounded the way an annotation tool snaps a box to pixels:
    both corners rounded, at least 1 px wide and high."""
    x1, y1 = np.round(rows["left"].to_numpy()), np.round(rows["top"].to_numpy())
    x2 = np.round(rows["left"].to_numpy() + rows["width"].to_numpy())
    y2 = np.round(rows["top"].to_numpy() + rows["height"].to_numpy())
    return x1, y1, np.maximum(x2 - x1, 1), np.maximum(y2 - y1, 1)


def _ignore_from_areas(areas: pd.DataFrame) -> pd.DataFrame:
    if areas.empty:
        return empty_gt("ignore")
    count = len(areas)
    values = np.column_stack(
        [
            areas["frame"],
            areas["region"],
            *_integral_boxes(areas),
            np.ones(count),
            -np.ones(count),
            -np.ones(count),
        ]
    )
    return sort_gt(gt_table_from_values(values, "ignore"))


def _attributes(zoom: float, frames: int) -> Attributes:
    altitude = (1, 0, 0) if zoom >= 1.6 else (0, 1, 0) if zoom >= 1.0 else (0, 0, 1)
    return Attributes((1, 0, 0, *altitude, 0, 0, 1, int(frames >= 1500)))


def _is_fast(index: int, fast_fraction: float) -> bool:
    """Spread the fast sequences evenly: index i is fast when floor((i+1)f) > floor(i f)."""
    return math.floor((index + 1) * fast_fraction + 1e-9) > math.floor(index * fast_fraction + 1e-9)
