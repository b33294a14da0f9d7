"""Semi-real datasets: real UAVDT ground truth as the truth, no images.

:func:`build_semireal` takes real ground truth as the truth, injects errors into it
(:mod:`~uavdt_refine.synth.inject`) and simulates detections from it
(:mod:`~uavdt_refine.synth.detector`, the scene motion estimated from the boxes), in the layout
and with the truth folder of :mod:`~uavdt_refine.synth.dataset`. :func:`semireal_selection`
picks a UAVDT split's sequences and their frame counts.

The detector simulation needs a detector's view of the GT: :func:`detector_truth_from_whole`
turns the occlusion and out-of-view levels into a visibility, :func:`one_box_per_object` keeps
one box where the GT annotates one object twice, :func:`detections_of` keeps the detections of
the boxes kept.
"""

from __future__ import annotations

import os
import shutil
import zlib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.config import require
from uavdt_refine.formats import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    empty_gt,
    gt_file_name,
    read_gt,
    write_detections,
    write_gt,
)
from uavdt_refine.layout import (
    DETECTIONS_FOLDER,
    GT_FOLDER,
    MOTD_FOLDER,
    check_sequence_name,
    open_dataset,
)
from uavdt_refine.synth.dataset import (
    DETECTOR_NAME,
    TRUTH_FOLDER,
    SequenceTruth,
    Staging,
    motion_table,
    published_gt_dir,
    sources_table,
    write_truth_tables,
)
from uavdt_refine.synth.detector import (
    scene_motion_from_tracks,
    scene_similarity_from_tracks,
    simulate_detections,
)
from uavdt_refine.synth.families import family as family_named
from uavdt_refine.synth.inject import InjectionConfig, apply_injection, inject_errors

_OCCLUSION_VISIBILITY = {1: 1.0, 4: 0.85, 3: 0.5, 2: 0.2}
_MOTION_NOTES = {
    "translation": "Estimated, not measured: translation only, the median frame-to-frame "
    "displacement of the GT boxes (there are no images). It moves the false sources.",
    "similarity": "Estimated, not measured: the frame-to-frame similarity (zoom, rotation, "
    "shift) of the GT boxes' centres, fitted on the tracks that stand still in the scene "
    "where there are two or more (there are no images). It moves the false sources.",
}
_OUT_OF_VIEW_SHARE = {1: 1.0, 3: 0.85, 2: 0.6}


def detector_truth_from_whole(whole: pd.DataFrame) -> pd.DataFrame:
    """A detector-simulation truth table (frame, id, boxes, category, visibility) from a 'whole'
    GT table: the occlusion and out-of-view levels become a visibility."""
    occlusion = whole["occlusion"].map(_OCCLUSION_VISIBILITY).fillna(1.0).to_numpy(dtype=np.float64)
    in_view = whole["out_of_view"].map(_OUT_OF_VIEW_SHARE).fillna(1.0).to_numpy(dtype=np.float64)
    return pd.DataFrame(
        {
            "frame": whole["frame"].to_numpy(),
            "id": whole["id"].to_numpy(),
            "left": whole["left"].to_numpy(),
            "top": whole["top"].to_numpy(),
            "width": whole["width"].to_numpy(),
            "height": whole["height"].to_numpy(),
            "category": whole["category"].to_numpy(),
            "visibility": occlusion * in_view,
        }
    ).sort_values(["frame", "id"], kind="stable", ignore_index=True)


def one_box_per_object(truth: pd.DataFrame, same_object_iou: float = 0.5) -> pd.DataFrame:
    """``truth`` without the boxes that annotate, in their frame, an object another box already
    annotates (IoU >= ``same_object_iou``, as the scan's ``duplicate_iou``): what a detector
    sees is objects, once each (its non-maximum suppression), not annotations. The real UAVDT
    GT holds such doubles where tracks were handed over to a new id: 1,085 of the 798,795
    boxes of the 50 ``SEQ_gt_whole.txt`` files go. Of two, the box of the longer track stays
    (then the lower id): greedy suppression in that order, frame by frame. Row order is kept."""
    from uavdt_refine.rules.duplicates import twin_pairs

    if len(truth) < 2:
        return truth
    a, b, _ = twin_pairs(truth, same_object_iou)
    if len(a) == 0:
        return truth
    ident = truth["id"].to_numpy(dtype=np.int64)
    _, track, boxes_of_track = np.unique(ident, return_inverse=True, return_counts=True)
    length = boxes_of_track[track]
    rank = np.empty(len(truth), dtype=np.int64)
    rank[np.lexsort((ident, -length))] = np.arange(len(truth))
    # Each close pair, from the side that yields (the lower priority) to the other.
    yielding = np.where(rank[a] > rank[b], a, b)
    keeping = np.where(rank[a] > rank[b], b, a)
    order = np.argsort(rank[yielding], kind="stable")
    suppressed = np.zeros(len(truth), dtype=bool)
    for low, high in zip(yielding[order], keeping[order], strict=True):
        if not suppressed[high]:  # ranks ascend, so ``high`` is already decided
            suppressed[low] = True
    return truth[~suppressed]


def detections_of(detections: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """The simulated ``detections`` of the boxes in ``truth`` (by frame and ``source`` = true
    id) and every false one (``source`` < 0), in their order."""
    source = detections["source"].to_numpy(dtype=np.int64)
    kept = pd.MultiIndex.from_arrays([detections["frame"].to_numpy(dtype=np.int64), source]).isin(
        pd.MultiIndex.from_arrays([truth["frame"].to_numpy(dtype=np.int64),
                                   truth["id"].to_numpy(dtype=np.int64)]))
    return detections[kept | (source < 0)].reset_index(drop=True)


def _find_gt_files(path: str | os.PathLike) -> tuple[Path, tuple[str, ...]]:
    """The GT folder and its sequences: a dataset root, a GT folder, or any folder of
    ``SEQ_gt.txt`` files (such as a test fixture)."""
    folder = Path(path).expanduser().resolve()
    if folder.is_dir() and any(folder.glob("*_gt.txt")):
        return folder, tuple(sorted(p.name[: -len("_gt.txt")] for p in folder.glob("*_gt.txt")))
    dataset = open_dataset(folder)
    return dataset.gt_dir, dataset.sequences


def build_semireal(
    gt_dir: str | os.PathLike,
    out: str | os.PathLike,
    sequences: Iterable[str] | None = None,
    seed: int = 0,
    *,
    frame_counts: dict[str, int] | None = None,
    detection_config=None,
    injection_config: InjectionConfig | None = None,
    progress: Callable[[str], None] | None = None,
    family: str = "default",
) -> Path:
    """Write a UAVDT-layout root without images from real ground truth taken as the truth.

    ``gt_dir``: a GT folder or dataset root with ``SEQ_gt*.txt`` (never modified). ``sequences``:
    which to use (default: all). ``frame_counts``: sequence lengths (default: the last frame
    with a box or ignore region). Writes the published GT (errors injected into the whole file,
    the same change applied to the gt file, ignore regions unchanged), simulated detections in
    ``RES_DET/det_synth/`` whose persistent false sources move with the scene motion estimated
    from the boxes (the family's ``scene_motion``), and ``OUT/truth/``. The detector sees each
    object once: of the boxes that annotate one object twice in a frame, one is detected
    (:func:`one_box_per_object`).
    Deterministic for ``seed``.

    ``family``: the detector and the errors (:mod:`~uavdt_refine.synth.families`), 'default'
    being the sets above; ``detection_config`` / ``injection_config``, when given, replace the
    family's.
    """
    chosen = family_named(family)
    if family != "default":
        detection_config = detection_config or chosen.detection
        injection_config = injection_config or chosen.injection
    source_dir, present = _find_gt_files(gt_dir)
    names = list(sequences) if sequences is not None else list(present)
    require(len(names) > 0, "no sequences to build")
    for name in names:
        check_sequence_name(name)
        if name not in present:
            raise ValueError(f"{source_dir}: no ground truth for sequence {name!r}")
    staging = Staging(out)
    results = []
    with staging as root:
        for name in names:
            if progress:
                progress(f"{name}: injecting errors and simulating detections")
            whole = read_gt(source_dir / gt_file_name(name, "whole"), "whole")
            gt = read_gt(source_dir / gt_file_name(name, "gt"), "gt")
            ignore_path = source_dir / gt_file_name(name, "ignore")
            ignore = read_gt(ignore_path, "ignore") if ignore_path.is_file() else empty_gt("ignore")
            last = max(
                int(whole["frame"].max()) if len(whole) else 1,
                int(ignore["frame"].max()) if len(ignore) else 1,
            )
            frame_count = int((frame_counts or {}).get(name, last))
            published_whole, injected = inject_errors(
                whole, seed, injection_config, sequence=name, frame_count=frame_count, ignore=ignore
            )
            published_gt = apply_injection(gt, injected, "gt")
            motion = (scene_similarity_from_tracks(whole, frame_count)
                      if chosen.scene_motion == "similarity"
                      else scene_motion_from_tracks(whole, frame_count))
            sequence_seed = int(
                np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]).generate_state(1)[0]
            )
            detector_truth = detector_truth_from_whole(whole)
            # Simulated from every box (so the random draws are those of the whole truth),
            # then a detector's view: each object once.
            detections = detections_of(
                simulate_detections(
                    detector_truth,
                    detection_config,
                    sequence_seed,
                    (IMAGE_WIDTH, IMAGE_HEIGHT),
                    motion,
                    frames=frame_count,
                ),
                one_box_per_object(detector_truth),
            )
            gt_out, truth_gt = published_gt_dir(root), root / TRUTH_FOLDER / GT_FOLDER
            write_gt(published_whole, gt_out / gt_file_name(name, "whole"), "whole")
            write_gt(published_gt, gt_out / gt_file_name(name, "gt"), "gt")
            truth_gt.mkdir(parents=True, exist_ok=True)
            for kind in ("whole", "gt", "ignore"):
                path = source_dir / gt_file_name(name, kind)
                if path.is_file():
                    shutil.copyfile(path, truth_gt / path.name)
                    if kind == "ignore":
                        shutil.copyfile(path, gt_out / path.name)
                elif kind == "ignore":
                    write_gt(ignore, gt_out / gt_file_name(name, "ignore"), "ignore")
                    write_gt(ignore, truth_gt / gt_file_name(name, "ignore"), "ignore")
            write_detections(
                detections,
                root / MOTD_FOLDER / DETECTIONS_FOLDER / f"det_{DETECTOR_NAME}" / f"{name}.txt",
            )
            results.append(
                SequenceTruth(
                    injected, motion_table(name, motion), sources_table(name, detections)
                )
            )
        write_truth_tables(
            root,
            results,
            f"a semi-real dataset: real ground truth from {source_dir} as the truth, no images"
            + ("" if family == "default" else f"; family {family}: {chosen.stands_for}"),
            _MOTION_NOTES[chosen.scene_motion],
            "",
        )
    return staging.out


def semireal_selection(
    gt_dir: str | os.PathLike, split: str = "all"
) -> tuple[list[str], dict[str, int]]:
    """Sequences of ``gt_dir`` in a UAVDT split ('train', 'test' or 'all') and their frame
    counts from the shipped manifest (sequences the manifest does not know keep their GT length).
    """
    from uavdt_refine.manifest import load_manifest

    require(
        split in ("train", "test", "all"), f"split must be 'train', 'test' or 'all', got {split!r}"
    )
    manifest = load_manifest()
    known = manifest["sequences"]
    present = _find_gt_files(gt_dir)[1]
    names = [
        name
        for name in present
        if split == "all" or (name in known and known[name]["split"] == split)
    ]
    if not names:
        raise ValueError(f"{gt_dir}: no {split} sequences found")
    return names, {name: int(known[name]["frames"]) for name in names if name in known}
