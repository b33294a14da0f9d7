"""The discrepancy scan over a dataset: proposals and rules per sequence, outputs for the whole.

``run_scan`` reads a UAVDT-layout root, and for every selected sequence (independently, in a
process pool with ``jobs`` workers, :mod:`uavdt_refine.scan_pool`, so memory is bounded by one
sequence per worker):

1. reads the ground truth (``SEQ_gt.txt``, or ``SEQ_gt_whole.txt`` with ``gt_kind="whole"``),
   the ignore regions and the detections, mapped into the annotation's box convention
   where theirs differs (:mod:`uavdt_refine.box_convention`);
2. builds proposal tracks (:mod:`uavdt_refine.proposals`), with the frames as the tracker's
   appearance and camera-motion cues when the images exist and are wanted (without them, the
   tracker works in scene-stabilised coordinates, the scene motion read off the GT); with
   images the camera's motion is also measured on the frames as the tracker reads them;
3. applies the rules (:mod:`uavdt_refine.rules`), with the whole file's boxes and attributes
   when checking ``SEQ_gt.txt``, the scene motion (measured from the frames when there are
   any: it tells a world-fixed false source from a vehicle) and with images adds appearance
   evidence to the flags. Every candidate is scored, and returned unfloored with the feature
   rows of its missing and gap stretches. Once every sequence is done, the parent scores
   those stretches again with a positive-unlabelled model pooled over the sequences and
   cross-fitted by sequence, by proposal track where two or three sequences pool
   (:func:`uavdt_refine.scan_scoring.pooled_scores`, :mod:`uavdt_refine.rules.pu_scorer`); a
   single sequence keeps its own fit, a sequence with too few annotated tracks to learn from
   is scored by the models learnt on the others, and by the prior model only where no
   sequence could fit (``summary.json``: ``scorer``, and per sequence; a line on stderr). Then
   the score floors, which alone remove flags (:func:`finish_sequence`; ``summary.json``
   counts what each removed, ``floored``);
4. when checking ``SEQ_gt.txt`` and the whole file exists, flags the whole file's boxes that
   the evaluation file leaves out although they lie in the image (``excluded``,
   :mod:`uavdt_refine.rules.excluded`). They are never flagged ``missing`` as well: they count as
   annotated for the missing rule whatever ``cover_with_whole`` says.

A sequence that fails is reported (in ``summary.json`` and on the terminal) while the others
finish. Then it writes into ``OUT``: ``flags.parquet`` and ``flags.csv`` (the flags contract,
:mod:`uavdt_refine.flags`), ``proposals.parquet`` (sequence, frame, track_id, left, top, width,
height, score, category, detected, image_matched: for drawing proposal boxes), ``summary.json``
(counts per sequence and kind, settings, tool version, input checksums, failures) and
``report.html`` (:mod:`uavdt_refine.report`). Every file is written atomically; the dataset is
only read.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time
import tomllib
import traceback
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, fields
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.io import InputError, atomic_write_text
from uavdt_refine import __version__
from uavdt_refine.checksums import file_sha256, files_digest, gt_digest
from uavdt_refine.flags import FLAG_KINDS, empty_flags, normalise_flags, write_flags
from uavdt_refine.layout import DatasetRoot, check_sequence_name, open_dataset
from uavdt_refine.progress import ProgressBar
from uavdt_refine.proposals import ProposalConfig, empty_proposals
from uavdt_refine.rules import RulesConfig

PROPOSAL_FILE_COLUMNS = ("sequence", "frame", "track_id", "left", "top", "width", "height",
                         "score", "category", "detected", "image_matched")


@dataclass(frozen=True)
class ScanConfig:
    """Everything that decides a scan's result. Load one from a file with :func:`load_config`."""

    proposals: ProposalConfig = field(default_factory=ProposalConfig)
    rules: RulesConfig = field(default_factory=RulesConfig)
    gt_kind: str = "gt"
    """Which ground truth to check: ``gt`` (the evaluation boxes) or ``whole``."""
    frame_rate: float = 30.0
    """Frame rate of the sequences (UAVDT: 30); scales the tracker's lost-track buffer."""
    thumbnails_per_sequence: int = 4
    """How many of a sequence's top flag groups get a thumbnail in the report (with images)."""
    cover_with_whole: bool = True
    """When checking ``SEQ_gt.txt``: proposals covered by a box of ``SEQ_gt_whole.txt`` are not
    missing (the whole file annotates them; the evaluation file leaves partly out-of-view boxes
    out on purpose). Either way the boxes flagged ``excluded`` count as annotated there, so a
    box is never flagged both ``excluded`` and ``missing``."""
    excluded: bool = True
    """When checking ``SEQ_gt.txt`` and ``SEQ_gt_whole.txt`` exists: flag the whole file's boxes
    that the evaluation file leaves out although they lie in the image, outside the ignore
    regions (kind ``excluded``, :mod:`uavdt_refine.rules.excluded`)."""
    learn_box_convention: bool = True
    """Learn the detections' box convention against the annotation's per sequence and map them
    into it before tracking (:mod:`uavdt_refine.box_convention`); false leaves them as read."""
    learn_score_scale: bool = True
    """Learn the detections' score scale over the dataset and lift a lower one onto the scale
    the tracker's thresholds assume (:mod:`uavdt_refine.score_convention`); false leaves it."""
    frame_cache_mb: float = 512.0
    """With images: decoded frames each worker keeps for the scan's later passes (the tracker
    reads every frame in colour; following proposals reads many of them again in colour,
    following GT holes a few in grey, the appearance cues some in colour). A UAVDT frame
    takes 1.6 MB in colour and 0.55 MB in grey: the default holds the demo's 150-frame
    sequences whole, about 320 colour frames otherwise; past it the least recently used go
    first. 0 keeps none."""

    def __post_init__(self) -> None:
        if self.gt_kind not in ("gt", "whole"):
            raise ValueError(f"scan setting gt_kind must be 'gt' or 'whole', got {self.gt_kind!r}")
        if not self.frame_rate > 0:
            raise ValueError(f"scan setting frame_rate must be > 0, got {self.frame_rate!r}")
        if not isinstance(self.thumbnails_per_sequence, int) or self.thumbnails_per_sequence < 0:
            raise ValueError("scan setting thumbnails_per_sequence must be an integer >= 0")
        if not isinstance(self.frame_cache_mb, int | float) or not self.frame_cache_mb >= 0:
            raise ValueError("scan setting frame_cache_mb must be a number >= 0, got "
                             f"{self.frame_cache_mb!r}")

    def as_dict(self) -> dict:
        return {
            "proposals": self.proposals.as_dict(),
            "rules": asdict(self.rules),
            "scan": {"gt_kind": self.gt_kind, "frame_rate": self.frame_rate,
                     "thumbnails_per_sequence": self.thumbnails_per_sequence,
                     "cover_with_whole": self.cover_with_whole, "excluded": self.excluded,
                     "learn_box_convention": self.learn_box_convention,
                     "learn_score_scale": self.learn_score_scale,
                     "frame_cache_mb": self.frame_cache_mb},
        }

    @classmethod
    def from_dict(cls, values: dict) -> ScanConfig:
        unknown = sorted(set(values) - {"proposals", "rules", "scan"})
        if unknown:
            raise ValueError(f"unknown config sections: {', '.join(unknown)} "
                             "(expected proposals, rules, scan)")
        scan = dict(values.get("scan", {}))
        known = {f.name for f in fields(cls)} - {"proposals", "rules"}
        if set(scan) - known:
            raise ValueError(f"unknown scan settings: {', '.join(sorted(set(scan) - known))}")
        return cls(proposals=ProposalConfig.from_dict(values.get("proposals", {})),
                   rules=RulesConfig.from_dict(values.get("rules", {})), **scan)


def load_config(path: str | os.PathLike) -> ScanConfig:
    """Read a scan config from JSON (``.json``) or TOML (anything else) with the optional
    sections ``[proposals]``, ``[rules]`` and ``[scan]``; unset values keep their defaults."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "config file not found") from None
    try:
        values = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        line = getattr(error, "lineno", None)
        raise InputError(path, line, f"cannot parse config: {error}") from None
    if not isinstance(values, dict):
        raise InputError(path, None, "config must be a table of sections")
    try:
        return ScanConfig.from_dict(values)
    except (TypeError, ValueError) as error:
        raise InputError(path, None, str(error)) from None


@dataclass
class PendingFlags:
    """A sequence's scored candidates before the floors (``flags``: the rules' rows, missing
    and gap rows first, then the holes the frames show, with the appearance cues applied),
    its excluded flags, and what a pooled fit needs to score the missing/gap rows again: their
    :class:`uavdt_refine.rules.missing.StretchRows` (None: too little to learn from) and, with
    frames, the appearance logit shift per row of ``flags`` and whether it applied;
    ``removals``: the removal rows' evidence, to score them over the dataset
    (:func:`uavdt_refine.rules.removals.pooled_removal_scores`); ``drift_runs``: its runs off
    the proposal, to score its drift rows with a mixture learnt over the dataset
    (:func:`pooled_drift`)."""

    flags: pd.DataFrame
    excluded: pd.DataFrame | None
    stretches: object
    shift: np.ndarray | None
    judged: np.ndarray | None
    images_used: bool
    removals: object = None
    drift_runs: object = None


@dataclass
class SequenceResult:
    """What one sequence's scan produced (``error`` set and tables empty when it failed).
    ``pending``: set while the flags wait for the floors (:func:`finish_sequence`)."""

    sequence: str
    flags: pd.DataFrame
    proposals: pd.DataFrame
    stats: dict
    error: str | None = None
    pending: PendingFlags | None = None


def _read_ignore(dataset: DatasetRoot, sequence: str) -> pd.DataFrame | None:
    from uavdt_refine.formats import read_gt

    path = dataset.gt_path(sequence, "ignore")
    return read_gt(path, "ignore") if path.is_file() else None


def _read_frame(dataset: DatasetRoot, sequence: str, frame: int,
                grey: bool = False) -> np.ndarray | None:
    """One frame in BGR colour (or decoded to grey levels), None if unreadable."""
    import cv2

    path = dataset.image_path(sequence, frame)
    return None if path is None else cv2.imread(
        str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)


class SequenceFrames:
    """The frames of one sequence as the scan's passes read them, in colour (the tracker,
    following proposals, the appearance cues) or grey (following GT holes): each is
    decoded once per form and kept (read-only) while the kept frames fit ``budget_mb``; past
    it the least recently used go first. A frame read again after it went is decoded again,
    to the same pixels, so the budget changes the speed only. Unreadable frames read as None."""

    def __init__(self, dataset: DatasetRoot, sequence: str, budget_mb: float):
        self._dataset, self._sequence = dataset, sequence
        self._budget = int(budget_mb * 2**20)
        self._kept: OrderedDict[tuple[int, bool], np.ndarray] = OrderedDict()
        self._kept_bytes = 0
        self.reads = 0
        self.decodes = 0

    def read(self, frame: int) -> np.ndarray | None:
        """Frame ``frame`` in BGR colour."""
        return self._read(frame, False)

    def read_grey(self, frame: int) -> np.ndarray | None:
        """Frame ``frame`` in grey levels (as the JPEG decoder gives them)."""
        return self._read(frame, True)

    def _read(self, frame: int, grey: bool) -> np.ndarray | None:
        self.reads += 1
        key = (frame, grey)
        image = self._kept.get(key)
        if image is not None:
            self._kept.move_to_end(key)
            return image
        image = _read_frame(self._dataset, self._sequence, frame, grey)
        self.decodes += 1
        if image is not None and image.nbytes <= self._budget:
            image.flags.writeable = False
            self._kept[key] = image
            self._kept_bytes += image.nbytes
            while self._kept_bytes > self._budget:
                self._kept_bytes -= self._kept.popitem(last=False)[1].nbytes
        return image


def scan_sequence(dataset: DatasetRoot, sequence: str, detections_path: str | os.PathLike,
                  config: ScanConfig, use_images: bool = True,
                  progress=None, finish: bool = True, defer_fit: bool = False
                  ) -> SequenceResult:
    """Scan one sequence. ``progress(frames_done, frames_total)`` is called now and then.
    ``finish=False`` leaves the scored candidates unfloored in ``pending`` (for a fit pooled
    over the dataset, :func:`uavdt_refine.scan_scoring.pooled_scores`); else the sequence's
    own fit's scores are final (:func:`finish_sequence`). ``defer_fit`` (with
    ``finish=False``, without frames): skip the sequence's own fit, which a fit pooled over
    the dataset will replace
    (:func:`uavdt_refine.scan_scoring.pooled_scores` fits it where it does not pool)."""
    from uavdt_refine.formats import read_detections, read_gt
    from uavdt_refine.proposals import build_proposals
    from uavdt_refine.rules import find_candidates
    from uavdt_refine.score_convention import conform_detections, dataset_score_scale

    started = time.perf_counter()
    check_sequence_name(sequence)
    gt_path = dataset.gt_path(sequence, config.gt_kind)
    gt = read_gt(gt_path, config.gt_kind)
    ignore = _read_ignore(dataset, sequence)
    also_annotated = None
    attributes = gt if config.gt_kind == "whole" else None
    whole_path = dataset.gt_path(sequence, "whole")
    if config.gt_kind == "gt" and whole_path.is_file():
        # The whole file's occlusion / out-of-view attributes explain detector misses, and its
        # boxes that the evaluation file leaves out are known objects, not missing ones.
        attributes = read_gt(whole_path, "whole")
        if config.cover_with_whole:
            in_gt = pd.MultiIndex.from_arrays([gt["frame"], gt["id"]])
            also_annotated = attributes[~pd.MultiIndex.from_arrays(
                [attributes["frame"], attributes["id"]]).isin(in_gt)]
    detections, conventions = conform_detections(
        read_detections(detections_path), gt, config.learn_box_convention,
        dataset_score_scale(dataset, Path(detections_path).parent, config.learn_score_scale))
    frames = int(max(gt["frame"].max() if len(gt) else 0,
                     detections["frame"].max() if len(detections) else 0,
                     dataset.image_frame_count(sequence) if use_images else 0))
    images = None
    tracker_motion = None  # receives the tracker's camera-motion estimate of each frame
    with_images = bool(use_images and dataset.has_images(sequence))
    if with_images:
        from sftrack.camera_motion import CameraMotionEstimator
        from uavdt_refine.proposals import tracker_config

        source = SequenceFrames(dataset, sequence, config.frame_cache_mb)

        # The scene's motion, as the tracker measures it on the frames it reads (in order): the
        # rules test whether a proposal stays fixed in the world (a false source) with it. A
        # tracker configured without camera-motion compensation measures none, so then the scan
        # measures it itself, with the same settings.
        tracking = tracker_config(config.proposals)
        estimator = (CameraMotionEstimator(tracking.camera) if tracking.camera_motion == "none"
                     else None)
        matrices = np.tile(np.eye(2, 3), (frames + 2, 1, 1))

        def record_motion(frame: int, estimate) -> None:
            if estimate is not None and estimate.measured and frame < len(matrices):
                matrices[frame] = estimate.matrix

        if estimator is None:
            tracker_motion = record_motion

        def images(frame: int) -> np.ndarray | None:
            image = source.read(frame)
            if estimator is not None:
                # track_detections asks for every frame in order; a missing one breaks the chain.
                if image is None:
                    estimator.reset()
                else:
                    record_motion(frame, estimator.update(image))
            return image

    tracker_progress = None
    if progress is not None:
        progress(0, frames)

        processed = [0]

        def tracker_progress(count: int) -> None:
            processed[0] += int(count)
            progress(min(processed[0], frames), frames)

    scene = None
    if not with_images and config.proposals.stabilize_without_images:
        from uavdt_refine.proposals import scene_motion_from_gt

        scene = scene_motion_from_gt(gt, frames)
    loaded = time.perf_counter()
    measured_scene = None
    if images is not None:
        from uavdt_refine.proposals import scene_motion_from_matrices

        @functools.cache
        def measured_scene():  # complete once the tracker has read every frame
            return scene_motion_from_matrices(matrices)

    proposals = build_proposals(detections, config.proposals, frame_rate=config.frame_rate,
                                images=images, progress=tracker_progress, scene=scene,
                                camera_motion=tracker_motion, measured_scene=measured_scene)
    if images is not None:
        from uavdt_refine.proposals import extend_with_images

        scene = measured_scene()
        proposals = extend_with_images(proposals, source.read, scene, frames, config.proposals)
    tracked = time.perf_counter()
    excluded = None
    if config.excluded and config.gt_kind == "gt" and whole_path.is_file():
        from uavdt_refine.rules.excluded import find_excluded

        excluded = find_excluded(gt, attributes, detections, ignore, config.rules)
        if also_annotated is None and len(excluded):
            # Flagged as excluded, so not missing too (cover_with_whole covers them anyway).
            also_annotated = excluded[["frame", "left", "top", "width", "height"]]
    excluded_seconds = time.perf_counter() - tracked
    found = find_candidates(gt, detections, proposals, ignore, config.rules, also_annotated,
                            attributes, scene, images_used=images is not None,
                            defer_fit=defer_fit and not finish and images is None,
                            image_of=source.read if images is not None else None)
    flags = found.flags
    shifts: dict = {}
    if images is not None:
        from uavdt_refine.rules import add_appearance_evidence

        # Appearance can lift a flag over the score floor or drop it below: score everything
        # first, then apply the floors.
        flags = _with_visible_holes(flags, gt, source, scene, config, ignore, also_annotated,
                                    attributes, found.scorer.get("border_box_share", 1.0))
        # The frames as such, without the camera-motion estimator (the tracker is done). The
        # missing rule's rows (first) that the learnt scorer scores have read the frames.
        learnt = np.zeros(len(flags), dtype=bool)
        if found.stretches is not None and found.stretches.poolable:
            learnt[:len(found.stretches.row_run)] = True
        flags = add_appearance_evidence(flags, gt, source.read, config.rules, shifts=shifts,
                                        learnt=learnt, detections=detections,
                                        annotated=attributes)
    if progress is not None:
        progress(frames, frames)
    finished = time.perf_counter()
    stats = {
        "frames": frames,
        "gt_boxes": len(gt), "gt_tracks": int(gt["id"].nunique()),
        "detections": len(detections), **conventions,
        "proposal_tracks": int(proposals["track_id"].nunique()), "proposal_boxes": len(proposals),
        "images_used": with_images,
        "frames_decoded": source.decodes if with_images else 0,
        "frame_reads": source.reads if with_images else 0,
        "unavailable_cues": list(dataset.unavailable_cues(sequence)) if not with_images else [],
        "candidates": len(flags),
        "scorer": found.scorer,
        **({"image_cues": shifts["image_cues"]} if "image_cues" in shifts else {}),
        "gt_sha256": file_sha256(gt_path),
        "detections_sha256": file_sha256(detections_path),
        "seconds": {"load": round(loaded - started, 3), "track": round(tracked - loaded, 3),
                    "rules": round(finished - tracked, 3), "excluded": round(excluded_seconds, 3),
                    "total": round(finished - started, 3)},
    }
    pending = PendingFlags(flags, excluded, found.stretches, shifts.get("shift"),
                           shifts.get("judged"), images is not None, found.removals,
                           found.drift_runs)
    result = SequenceResult(sequence, empty_flags(), proposals, stats, pending=pending)
    return finish_sequence(result, config) if finish else result


def finish_sequence(result: SequenceResult, config: ScanConfig,
                    probability: np.ndarray | None = None,
                    scorer: dict | None = None) -> SequenceResult:
    """The sequence's flags from its scored candidates (``result.pending``): the floors applied
    (:func:`uavdt_refine.rules.apply_floors`), the excluded flags added after, and the counts
    in ``result.stats``. ``probability``: P(real) per missing/gap candidate stretch from a
    fit pooled over the dataset (:func:`uavdt_refine.scan_scoring.pooled_scores`), which then
    sets those rows' scores again (the prior factors and, with frames, the appearance shift
    the worker measured are applied anew), ``scorer`` replacing ``stats["scorer"]``; None
    keeps the worker's scores."""
    from uavdt_refine.rules import apply_floors
    from uavdt_refine.rules.appearance import shifted_scores

    pending = result.pending
    if result.error is not None or pending is None:
        return result
    flags = pending.flags
    if probability is not None and pending.stretches is not None:
        rows = len(pending.stretches.row_run)
        score = pending.stretches.row_score(probability)
        if pending.shift is not None:
            # The learnt scorer read the frames: an extension keeps its score (the worker
            # moved those of a sequence it scored by the prior model).
            judged = pending.judged[:rows] & (flags["kind"].to_numpy()[:rows] != "missing")
            score = shifted_scores(score, pending.shift[:rows], judged)
        flags = flags.copy()
        scores = flags["score"].to_numpy(dtype=np.float64, copy=True)
        scores[:rows] = score
        flags["score"] = scores
        # Only the missing rule's rows (the first ``rows``) name their scorer.
        flags["evidence"] = flags["evidence"].str.replace(
            '"scorer":"fitted"', '"scorer":"pooled"', regex=False).str.replace(
            '"scorer":"prior"', '"scorer":"pooled"', regex=False)
    if scorer is not None:
        result.stats["scorer"] = scorer
    flags, floored = apply_floors(flags, config.rules, images_used=pending.images_used)
    excluded = pending.excluded
    if excluded is not None and len(excluded):
        # Their own groups, after the others; no score floor (each is a fact of the files).
        excluded = excluded.assign(group=excluded["group"].to_numpy()
                                   + (int(flags["group"].max()) + 1 if len(flags) else 0))
        flags = pd.concat([flags, excluded], ignore_index=True) if len(flags) else excluded
    flags.insert(0, "sequence", result.sequence)
    kinds = flags["kind"].astype(str).to_numpy()
    groups = flags["group"].to_numpy()
    result.stats["flags"] = {kind: int((kinds == kind).sum()) for kind in FLAG_KINDS}
    result.stats["flag_groups"] = {kind: len(np.unique(groups[kinds == kind]))
                                   for kind in FLAG_KINDS}
    result.stats["floored"] = floored
    result.flags = flags
    result.pending = None
    return result


def pooled_removals(results: list[SequenceResult], config: ScanConfig) -> dict:
    """Score the removal candidates of the unfinished ``results`` again with the priors and
    stray support rates learnt over all of them
    (:func:`uavdt_refine.rules.removals.pooled_removal_scores`); returns what was learnt."""
    from uavdt_refine.rules.removals import pooled_removal_scores, with_removal_scores

    chosen = [r for r in results if r.error is None and r.pending is not None
              and r.pending.removals is not None]
    scores, report = pooled_removal_scores([r.pending.removals for r in chosen], config.rules)
    for result, sequence_scores in zip(chosen, scores, strict=True):
        pending = result.pending
        pending.flags = with_removal_scores(pending.flags, sequence_scores, pending.shift,
                                            pending.judged)
    return report


def pooled_drift(results: list[SequenceResult], config: ScanConfig) -> dict:
    """Score the drift rows of the unfinished ``results`` again with the mixture learnt from the
    runs off the proposal of all of them
    (:func:`uavdt_refine.rules.drift_scorer.fit_drift_mixture`; the prior mixture where they
    are too few); returns its summary."""
    from uavdt_refine.rules.drift_scorer import DriftRuns, fit_drift_mixture, with_drift_scores

    chosen = [r for r in results if r.error is None and r.pending is not None
              and r.pending.drift_runs is not None]
    mixture = fit_drift_mixture(DriftRuns.concat([r.pending.drift_runs for r in chosen]),
                                config.rules)
    for result in chosen:
        pending = result.pending
        pending.flags = with_drift_scores(pending.flags, pending.drift_runs, mixture)
    return {**mixture.summary(), "sequences": len(chosen)}


def _with_visible_holes(flags: pd.DataFrame, gt: pd.DataFrame, source: SequenceFrames,
                        scene, config: ScanConfig, ignore, also_annotated,
                        attributes, border_share: float) -> pd.DataFrame:
    """``flags`` plus the gap flags of GT holes the frames show the object in
    (:mod:`uavdt_refine.rules.holes`), numbered after the existing groups."""
    from uavdt_refine.rules.holes import find_visible_holes

    holes = find_visible_holes(
        gt, flags, source.read_grey, scene, config.rules, config.proposals, ignore,
        also_annotated, attributes, border_share)
    if len(holes) == 0:
        return flags
    holes["group"] += int(flags["group"].max()) + 1 if len(flags) else 0
    return pd.concat([flags, holes], ignore_index=True)


def _single_threaded_opencv() -> None:
    import cv2

    cv2.setNumThreads(1)


def _worker(root: str, sequence: str, detections_path: str, config: ScanConfig,
            use_images: bool, updates, defer_fit: bool = False) -> SequenceResult:
    """Process-pool entry point: never raises, so one sequence's failure stays its own.
    ``defer_fit``: see :func:`scan_sequence`."""
    last = [0.0]

    def progress(done: int, total: int) -> None:
        now = time.monotonic()
        if updates is not None and (now - last[0] > 0.2 or done >= total):
            last[0] = now
            updates.put((sequence, done, total))

    try:
        dataset = open_dataset(root)
        return scan_sequence(dataset, sequence, detections_path, config, use_images, progress,
                             finish=False, defer_fit=defer_fit)
    except Exception as error:  # noqa: BLE001 - reported per sequence, the scan goes on
        message = str(error) if isinstance(error, InputError | ValueError) else (
            f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=6)}")
        return SequenceResult(sequence, empty_flags(), empty_proposals(), {}, message.strip())


def resolve_detections(dataset: DatasetRoot, detections: str | os.PathLike | None) -> Path:
    """The folder of ``SEQ.txt`` detection files: ``detections`` as a path, or as the NAME (or
    ``det_NAME``) of a ``RES_DET/det_NAME`` folder of the root; by default the root's only
    detection set."""
    if detections is not None:
        path = Path(detections).expanduser()
        if path.is_dir():
            return path.resolve()
        name = str(detections).removeprefix("det_")
        if name in dataset.detections_dirs:
            return dataset.detections_dirs[name]
        known = ", ".join(f"det_{known}" for known in sorted(dataset.detections_dirs)) or "none"
        raise InputError(path, None, f"detections folder not found (the root has: {known})")
    found = dataset.detections_dir()
    if found is None:
        raise InputError(dataset.root, None, "no detections: the root has no RES_DET/det_* "
                         "folder; pass --detections DIR")
    return found


def select_sequences(dataset: DatasetRoot, sequences: list[str] | None) -> list[str]:
    if not sequences:
        return list(dataset.sequences)
    unknown = [s for s in sequences if s not in dataset.sequences]
    if unknown:
        raise InputError(dataset.gt_dir, None, "no ground truth for sequences", ", ".join(unknown))
    return list(dict.fromkeys(sequences))


def run_scan(root: str | os.PathLike, out: str | os.PathLike, *,
             detections: str | os.PathLike | None = None, sequences: list[str] | None = None,
             use_images: bool = True, jobs: int = 1, config: ScanConfig | None = None,
             progress: bool = True, report: bool = True) -> dict:
    """Scan a dataset and write the outputs into ``out``; returns the summary dict.

    ``jobs`` > 1 runs sequences in that many worker processes. Sequences that fail are listed
    under ``failed`` in the summary; the outputs hold the others.
    """
    config = config or ScanConfig()
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    started = time.perf_counter()
    dataset = open_dataset(root)
    detections_dir = resolve_detections(dataset, detections)
    selected = select_sequences(dataset, sequences)
    out = Path(out).expanduser().resolve()
    if out == dataset.gt_dir or dataset.gt_dir in out.parents:
        raise ValueError(f"refusing to write scan outputs inside the ground-truth folder {out}")
    out.mkdir(parents=True, exist_ok=True)

    def detections_path(sequence: str) -> Path:
        return detections_dir / f"{sequence}.txt"

    # Biggest sequences first, so the pool does not end waiting on one long straggler.
    def size(sequence: str) -> int:
        path = detections_path(sequence)
        return path.stat().st_size if path.is_file() else 0

    order = sorted(selected, key=size, reverse=True)
    # Enough sequences that the pooled fit will likely replace each one's own: the workers
    # leave their own fits (without frames) to the parent, which makes them where it must.
    defer_fit = (config.rules.scorer == "pooled"
                 and len(order) >= config.rules.scorer_min_pooled_sequences)
    bar = ProgressBar(selected, enabled=progress)
    results: dict[str, SequenceResult] = {}
    inputs, closing = None, None
    if jobs == 1 or len(order) == 1:
        for sequence in order:
            results[sequence] = _worker(str(dataset.root), sequence, str(detections_path(sequence)),
                                        config, use_images, None, defer_fit)
            bar.finish_sequence(results[sequence])
    else:
        from uavdt_refine.scan_pool import scan_in_pool

        inputs, closing = scan_in_pool(dataset, detections_dir, selected, order, config,
                                        use_images, jobs, defer_fit, bar, results)
    try:
        return _finish_scan(dataset, detections_dir, selected, results, config, use_images, jobs,
                            started, inputs, out, bar, report)
    finally:
        if closing is not None:
            closing.join()


def _finish_scan(dataset: DatasetRoot, detections_dir: Path, selected: list[str],
                 results: dict[str, SequenceResult], config: ScanConfig, use_images: bool,
                 jobs: int, started: float, inputs: dict | None, out: Path, bar: ProgressBar,
                 report: bool) -> dict:
    """The pooled steps over the scanned sequences, then the output files; returns the
    summary (see :func:`run_scan`)."""
    from uavdt_refine.scan_scoring import pooled_scores
    from uavdt_refine.score_convention import announce_conventions

    bar.close()

    ordered = [results[s] for s in selected]
    # The proposals need no pooled step: assembled and written in a thread (Arrow's writer
    # leaves the interpreter free) while the scores are pooled.
    with ThreadPoolExecutor(max_workers=1) as writer:
        written = writer.submit(_write_proposals, ordered, out / "proposals.parquet")
        removal_model = pooled_removals(ordered, config)
        drift_model = pooled_drift(ordered, config)
        if not drift_model["learnt"]:
            print(f"scan: drift flags: {drift_model['reason']}", file=sys.stderr)
        pooled = pooled_scores(ordered, config)
        prior = [(r.sequence, r.stats["scorer"].get("reason", "")) for r in ordered
                 if r.error is None and r.stats.get("scorer", {}).get("scorer") == "prior"]
        if prior:
            # The learnt scorer needs annotated tracks to learn from; say where it had too few.
            print(f"scan: {len(prior)} of {len(ordered)} sequences scored by the prior model "
                  "(missing/gap stretches): "
                  + "; ".join(f"{name} ({why})" for name, why in prior), file=sys.stderr)
        outside = [(r.sequence, r.stats["scorer"]) for r in ordered if r.error is None
                   and "outside_pool" in r.stats.get("scorer", {})]
        if outside:
            print(f"scan: {len(outside)} of {len(ordered)} sequences with too little to learn "
                  "from scored by the model learnt on the others (missing/gap stretches): "
                  + "; ".join(f"{name} ({why['outside_pool']}; {why['models']} fold models of "
                              f"{why['learnt_on_sequences']} sequences)"
                              for name, why in outside), file=sys.stderr)
        flags = assemble_flags(ordered)
        write_flags(flags, out)
        proposals = written.result()
    summary = build_summary(dataset, detections_dir, selected, ordered, flags, config, use_images,
                            jobs, time.perf_counter() - started, inputs, pooled,
                            removal_model, drift_model)
    announce_conventions(summary)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    if report:
        from uavdt_refine.report import write_report

        write_report(out / "report.html", flags, summary, proposals=proposals,
                     dataset=dataset if use_images else None, gt_kind=config.gt_kind,
                     thumbnails_per_sequence=config.thumbnails_per_sequence)
    return summary


def assemble_flags(results: list[SequenceResult]) -> pd.DataFrame:
    """One flags table from per-sequence rows: groups renumbered to be unique across the file,
    rows ordered by sequence, group and frame, ``flag_id`` = row number."""
    parts = []
    offset = 0
    for result in results:
        rows = result.flags
        if result.error is not None or len(rows) == 0:
            continue
        rows = rows.copy()
        _, local = np.unique(rows["group"].to_numpy(), return_inverse=True)
        rows["group"] = local + offset
        offset += int(local.max()) + 1
        parts.append(rows)
    if not parts:
        return empty_flags()
    table = pd.concat(parts, ignore_index=True)
    table = table.sort_values(["group", "frame"], kind="stable", ignore_index=True)
    table["flag_id"] = np.arange(len(table), dtype=np.int64)
    return normalise_flags(table)


def assemble_proposals(results: list[SequenceResult]) -> pd.DataFrame:
    parts = [r.proposals.assign(sequence=r.sequence) for r in results
             if r.error is None and len(r.proposals)]
    if not parts:
        table = empty_proposals().assign(sequence=pd.Series([], dtype="string"))
    else:
        table = pd.concat(parts, ignore_index=True)
    table = table[list(PROPOSAL_FILE_COLUMNS)]
    return table.astype({"sequence": "string", "frame": "int64", "track_id": "int64",
                         "score": "float64", "category": "int64", "detected": "bool",
                         "image_matched": "bool"})


def _write_proposals(results: list[SequenceResult], path: Path) -> pd.DataFrame:
    """Write ``proposals.parquet`` (:func:`assemble_proposals`); returns the table."""
    proposals = assemble_proposals(results)
    _write_parquet(proposals, path)
    return proposals


def _write_parquet(table: pd.DataFrame, path: Path) -> None:
    temporary = path.with_name(f".{path.name}.tmp")
    table.to_parquet(temporary, index=False)
    os.replace(temporary, path)


def summary_inputs(dataset: DatasetRoot, detections_dir: Path, selected: list[str],
                   config: ScanConfig) -> dict:
    """The parts of ``summary.json`` known before any sequence is scanned: input checksums and
    the tracker's settings (which import the tracker: the parent process of a parallel scan
    does this while its workers run)."""
    from uavdt_refine.proposals import tracker_config

    try:
        tracker = _jsonable(asdict(tracker_config(config.proposals)))
    except Exception as error:  # noqa: BLE001 - the summary must not fail on a bad preset
        tracker = {"error": str(error)}
    detection_files = [detections_dir / f"{s}.txt" for s in selected
                       if (detections_dir / f"{s}.txt").is_file()]
    return {"inputs": {"gt_sha256": gt_digest(dataset.gt_dir),
                       "detections_sha256": files_digest(detection_files)},
            "tracker": tracker}


def build_summary(dataset: DatasetRoot, detections_dir: Path, selected: list[str],
                  results: list[SequenceResult], flags: pd.DataFrame, config: ScanConfig,
                  use_images: bool, jobs: int, seconds: float, inputs: dict | None = None,
                  pooled: dict | None = None, removal_model: dict | None = None,
                  drift_model: dict | None = None) -> dict:
    """The ``summary.json`` content: counts, settings, tool version, input checksums, failures.
    ``inputs``: :func:`summary_inputs`, if already known; ``pooled``: what
    :func:`uavdt_refine.scan_scoring.pooled_scores` did; ``removal_model`` / ``drift_model``: what
    :func:`pooled_removals` / :func:`pooled_drift` learnt."""
    from uavdt_refine.box_convention import box_convention_summary
    from uavdt_refine.score_convention import score_scale_summary

    inputs = inputs or summary_inputs(dataset, detections_dir, selected, config)
    counts = {kind: int((flags["kind"] == kind).sum()) for kind in FLAG_KINDS}
    groups = {kind: int(flags.loc[flags["kind"] == kind, "group"].nunique()) for kind in FLAG_KINDS}
    scanned = [r for r in results if r.error is None]
    floored = {part: {kind: sum(r.stats.get("floored", {}).get(part, {}).get(kind, 0)
                                for r in scanned) for kind in FLAG_KINDS}
               for part in ("boxes", "groups")}
    scorers = {r.sequence: r.stats["scorer"] for r in scanned if "scorer" in r.stats}
    return {
        "tool": "uavdt-refine scan",
        "version": __version__,
        "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "dataset_root": str(dataset.root),
        "gt_kind": config.gt_kind,
        "detections_dir": str(detections_dir),
        "use_images": use_images,
        "jobs": jobs,
        "seconds": round(seconds, 3),
        "sequences": selected,
        "failed": {r.sequence: r.error for r in results if r.error is not None},
        "counts": {"boxes": counts, "groups": groups,
                   "per_sequence": {r.sequence: r.stats["flags"] for r in results
                                    if r.error is None}},
        "per_sequence": {r.sequence: r.stats for r in results if r.error is None},
        "floored": floored,
        "scorer": {"pooled": sorted(s for s, v in scorers.items() if v["scorer"] == "pooled"),
                   "fitted": sorted(s for s, v in scorers.items() if v["scorer"] == "fitted"),
                   "prior": sorted(s for s, v in scorers.items() if v["scorer"] == "prior"),
                   "outside_pool": sorted(s for s, v in scorers.items() if "outside_pool" in v),
                   "pooled_fit": pooled or {}},
        "removal_model": removal_model or {},
        "drift_model": drift_model or {},
        "box_convention": box_convention_summary([(r.sequence, r.stats) for r in scanned]),
        "score_scale": score_scale_summary([(r.sequence, r.stats) for r in scanned]),
        "inputs": inputs["inputs"],
        "settings": _jsonable({**config.as_dict(), "tracker": inputs["tracker"]}),
        "outputs": {"flags": "flags.parquet", "flags_csv": "flags.csv",
                    "proposals": "proposals.parquet", "report": "report.html"},
    }


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, str | int | float | bool) or value is None:
        return value
    return str(value)
