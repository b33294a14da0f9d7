"""What the dataset says about each flag, measured by the re-ranker itself: the same evidence
the scan's rules weigh, for flags from any tool (the scan's, or a flagger that writes
nothing but its rule's name).

:func:`dataset_features` reads each flagged sequence's ground truth (``SEQ_gt.txt``), the
whole file (``SEQ_gt_whole.txt``: its boxes and attributes), the ignore regions and the
detections (in the annotation's box convention and on the tracker's score scale, as the scan
maps them, :func:`uavdt_refine.score_convention.conform_detections`: the scan's learnt
conventions where its ``summary.json`` is given and binds, else learnt again), and measures,
per flag (:data:`DATASET_FEATURES`, the group's stretch for the last ones):

* detection support of the flag's box: the best detection IoU, whether it reaches the scan's
  ``support_iou``, that detection's score and where it lies in the sequence's score
  distribution (the share of the sequence's detections scored lower);
* how often a box of that size with no object behind it is supported in this sequence (the
  scan's stray support rate, :func:`uavdt_refine.rules.support.stray_probes`);
* overlap with the annotation: the best IoU with a GT box of another track, with a box of the
  whole file that the evaluation file leaves out, the share inside an ignore region, and the
  whole file's occlusion and out-of-view levels of the flag's own GT box;
* the stretch the flag's group draws, as the scan's missing rule sees a candidate stretch
  (:func:`uavdt_refine.rules.features.whole_track_features`): its length, how still it keeps
  with the scene (world-fixed against moving), its hit rate and mean score against what the
  detector gives annotated objects of that size, its jitter, its size against the annotated
  boxes, its ends in mid-view; and its best detection score.

The code that measures them is the scan's (:mod:`uavdt_refine.rules`), imported, not copied.
No images are read: the scene's motion is read off the GT, as the scan does without frames.

:func:`image_features` adds, where the dataset has the frames, what they show
(:data:`IMAGE_FEATURES`): the scan's image cues of each flag tied to a GT track
(:func:`uavdt_refine.rules.appearance.add_appearance_evidence`: the box against its track's
box elsewhere, and against the ground around it) and the log likelihood ratio of those cues
on the sequence's own annotated boxes against empty ground beside them; and, for the flags
without a GT track (a flagger's missing tracks), the stretch's own cues
(:func:`stretch_cues`: how it stands out from the ground beside it, whether it leaves its
place in the scene, their log likelihood ratio learnt the same way, and how far it travels
against the scene, measured in the frames). It needs no decision: what the cues are worth is
learnt from the dataset's annotation, as the scan learns it.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.box_convention import BoxConvention
from uavdt_refine.flags import evidence_numbers
from uavdt_refine.formats import InputError, empty_detections, read_detections, read_gt
from uavdt_refine.layout import DatasetRoot, open_dataset
from uavdt_refine.rules.candidates import (
    BoxPairs,
    best_overlap,
    boxes_of,
    owned_overlap,
    run_starts,
)
from uavdt_refine.rules.config import WHOLE_TRACK_FEATURES, RulesConfig
from uavdt_refine.rules.features import (
    IMAGE_STRETCH_FEATURES,
    detector_profile,
    frame_id_keys,
    group_medians,
    stretch_image_features,
    visibility_class,
    whole_track_features,
)
from uavdt_refine.rules.support import stray_probes
from uavdt_refine.score_convention import (
    OFF,
    Conventions,
    ScoreScale,
    conform_detections,
    learn_conventions,
    scan_conventions,
)

PER_BOX_FEATURES = ("detection_iou", "detection_hit", "detection_score",
                    "detection_score_quantile", "stray_support_rate", "other_gt_iou",
                    "whole_only_iou", "ignore_share", "occlusion_level", "out_of_view_level")
STRETCH_FEATURES = (*(name for name in WHOLE_TRACK_FEATURES if name != "bias"),
                    "max_detection_score", "hit_rate_over_stray")
DATASET_FEATURES = (*PER_BOX_FEATURES, *STRETCH_FEATURES)
"""The columns of :func:`dataset_features`, in order."""
TRACK_CUE_FEATURES = ("image_log_ratio", "appearance_similarity", "scaled_image_similarity",
                      "template_similarity", "surroundings_similarity")
"""The image cues of flags tied to a GT track: the evidence keys the scan's image cues write."""
STRETCH_CUE_FEATURES = (*IMAGE_STRETCH_FEATURES, "stretch_image_log_ratio",
                        "log_scene_travel")
"""The image cues of a stretch of flags without a GT track (:func:`stretch_cues`)."""
IMAGE_FEATURES = (*TRACK_CUE_FEATURES, *STRETCH_CUE_FEATURES)
"""The columns of :func:`image_features`, in order."""
UNIT_FLAGS = 30
"""A group of more flags than this is learnt from, and rescored, in runs of this many (in frame
order): a long stretch a tool flagged whole can be partly an error, and each run of it is one
decision's worth of labels."""
WORLD_LAG = 10
"""Frames between a stretch's first box and its place in the scene later (the world-fixed
cue), for the flags' stretches and the samples alike."""


def detections_folder(dataset: DatasetRoot, detections: str | os.PathLike | None
                      ) -> Path | None:
    """The folder of ``SEQ.txt`` detections to measure support with: ``detections`` (a path,
    or a ``RES_DET/det_NAME`` name, as ``scan --detections`` takes it), else the root's only
    detection set; None when the root has none (the detection features are then left out)."""
    from uavdt_refine.scan import resolve_detections

    if detections is None and not dataset.detections_dirs:
        return None
    return resolve_detections(dataset, detections)


def dataset_features(dataset: DatasetRoot | str | os.PathLike, flags: pd.DataFrame,
                     detections: str | os.PathLike | None = None,
                     config: RulesConfig | None = None, jobs: int = 1) -> np.ndarray:
    """(len(flags), len(DATASET_FEATURES)) features of ``flags`` (a flags table, any row
    order) measured in ``dataset`` (see the module docstring); NaN where a value cannot be
    measured (no detections, no whole file, no GT box of the flag's own). ``detections``: see
    :func:`detections_folder`. ``jobs`` > 1 measures the sequences in that many forked worker
    processes (where the platform forks; the same values as one process)."""
    with MeasuredFeatures.start(dataset, flags, detections, config, jobs) as measuring:
        return measuring.result()


class MeasuredFeatures:
    """:func:`dataset_features` started in the background: :meth:`start` forks the workers and
    hands them the sequences, the caller does other work meanwhile, :meth:`result` waits for
    the features. With one job (or no fork) the sequences are measured in :meth:`result`.
    Use it as a context manager: leaving the block early stops the workers."""

    def __init__(self, tasks: list[tuple], rows: dict[str, np.ndarray], count: int,
                 pool=None, pending: dict | None = None, conventions: Conventions | None = None):
        self._tasks, self._rows, self._count = tasks, rows, count
        self._pool, self._pending = pool, pending or {}
        self.conventions = conventions
        """The detections' conventions the sequences are measured in (None: no detections)."""

    @classmethod
    def start(cls, dataset: DatasetRoot | str | os.PathLike, flags: pd.DataFrame,
              detections: str | os.PathLike | None = None, config: RulesConfig | None = None,
              jobs: int = 1, scan_summary: str | os.PathLike | None = None
              ) -> MeasuredFeatures:
        """Start measuring (arguments as :func:`dataset_features`). ``scan_summary``: the
        ``summary.json`` of the scan that wrote the flags, whose learnt score scale and box
        conventions are taken where it is the scan of these files
        (:func:`~uavdt_refine.score_convention.scan_conventions`; else they are learnt, with
        a line on stderr saying why): the same values, without learning them again."""
        import multiprocessing
        from concurrent import futures

        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        if not isinstance(dataset, DatasetRoot):
            dataset = open_dataset(dataset)
        config = config or RulesConfig()
        folder = detections_folder(dataset, detections)
        conventions = None
        if folder is not None and scan_summary is not None:
            conventions, why = scan_conventions(scan_summary, dataset, folder)
            if conventions is None:
                print(f"rank: the detections' score scale and box conventions learnt anew: {why}",
                      file=sys.stderr)
        # Only the columns measured with, as plain arrays (cheap to slice, pickle and pair).
        columns = pd.DataFrame({name: flags[name].to_numpy(dtype) for name, dtype in (
            ("frame", np.int64), ("group", np.int64), ("gt_id", np.int64),
            ("left", np.float64), ("top", np.float64), ("width", np.float64),
            ("height", np.float64))})
        rows = pd.Series(np.arange(len(flags))).groupby(
            flags["sequence"].astype(str).to_numpy()).indices
        names = sorted(rows)
        pool = None
        if jobs > 1 and len(names) > 1 and "fork" in multiprocessing.get_all_start_methods():
            _load_kernels()  # once, before the fork: the workers inherit them
            pool = futures.ProcessPoolExecutor(max_workers=min(jobs, len(names)),
                                               mp_context=multiprocessing.get_context("fork"))
        if folder is not None and conventions is None:
            # learnt over the dataset (by the workers where there are), handed to each
            # sequence's task
            conventions = learn_conventions(dataset, folder, names,
                                            mapper=map if pool is None else pool.map)
        tasks = [(dataset, name, columns.iloc[rows[name]].reset_index(drop=True),
                  folder / f"{name}.txt" if folder is not None else None, config,
                  conventions.score_scale if conventions else OFF,
                  conventions.boxes.get(name) if conventions else None)
                 for name in names]
        if pool is None:
            return cls(tasks, rows, len(flags), conventions=conventions)
        # The longest ground truth first: no worker is left alone with a long sequence at the
        # end.
        largest_first = sorted(range(len(tasks)), key=lambda index: -_gt_bytes(tasks[index]))
        pending = {index: pool.submit(_measured_or_error, tasks[index])
                   for index in largest_first}
        return cls(tasks, rows, len(flags), pool, pending, conventions)

    def result(self) -> np.ndarray:
        """The features (see :func:`dataset_features`); raises the first bad file's
        InputError, in sequence order, as one process would."""
        out = np.full((self._count, len(DATASET_FEATURES)), np.nan)
        for index, task in enumerate(self._tasks):
            if not self._pending:
                measured = _measure_sequence(task)
            else:
                measured = self._pending[index].result()
                if isinstance(measured, _Failure):
                    self.close()
                    raise InputError(measured.path, measured.line, measured.message,
                                     measured.value)
            out[self._rows[task[1]]] = measured
        self.close()
        return out

    def close(self) -> None:
        """Stop the workers (sequences not started are dropped)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> MeasuredFeatures:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


@dataclass(frozen=True)
class _Failure:
    """A worker's InputError, carried back to be raised as it was."""

    path: str
    line: int | None
    message: str
    value: object


def _measured_or_error(task: tuple) -> np.ndarray | _Failure:
    try:
        return _measure_sequence(task)
    except InputError as error:
        return _Failure(error.path, error.line, error.message, error.value)


def _load_kernels() -> None:
    """Import the box pairing and load its compiled kernel (one pair of boxes)."""
    one = np.ones((1, 4))
    best_overlap(np.ones(1, np.int64), one, np.ones(1, np.int64), one)


def _gt_bytes(task: tuple) -> int:
    path = task[0].gt_path(task[1], "gt")
    return path.stat().st_size if path.is_file() else 0


def _measure_sequence(task: tuple) -> np.ndarray:
    dataset, name, flags, detections_path, config, scale, boxes = task
    found = read_detections(detections_path) if detections_path is not None and (
        detections_path.is_file()) else None
    return _sequence_features(dataset, name, flags, found, config, scale, boxes)


def _sequence_features(dataset: DatasetRoot, sequence: str, flags: pd.DataFrame,
                       detections: pd.DataFrame | None, config: RulesConfig,
                       score_scale: ScoreScale = OFF, boxes: BoxConvention | None = None
                       ) -> np.ndarray:
    gt = read_gt(dataset.gt_path(sequence, "gt"), "gt")
    if detections is not None:
        detections, _ = conform_detections(detections, gt, score_scale=score_scale,
                                           box_convention=boxes)
    gt_sorted = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    whole_path = dataset.gt_path(sequence, "whole")
    whole = read_gt(whole_path, "whole") if whole_path.is_file() else None
    ignore_path = dataset.gt_path(sequence, "ignore")
    ignore = read_gt(ignore_path, "ignore") if ignore_path.is_file() else None
    have_detections = detections is not None
    no_boxes = empty_detections()
    detections = detections if have_detections else no_boxes

    # The flags as stretches: rows sorted by group, then frame (the order the rules use).
    order = np.lexsort((flags["frame"].to_numpy(), flags["group"].to_numpy()))
    table = flags.iloc[order].reset_index(drop=True)
    frame = table["frame"].to_numpy(np.int64)
    boxes = boxes_of(table)
    run = np.unique(table["group"].to_numpy(np.int64), return_inverse=True)[1]
    count = int(run.max()) + 1 if len(run) else 0
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3], 1.0))
    per_box = np.full((len(table), len(PER_BOX_FEATURES)), np.nan)
    column = {name: index for index, name in enumerate(PER_BOX_FEATURES)}

    det_frame = detections["frame"].to_numpy(np.int64)
    det_iou, det_row = best_overlap(frame, boxes, det_frame, boxes_of(detections))
    hit = det_iou >= config.support_iou
    det_scores = detections["score"].to_numpy(np.float64)
    score = np.where(hit, det_scores[np.maximum(det_row, 0)] if len(det_scores) else 0.0, 0.0)
    if have_detections:
        per_box[:, column["detection_iou"]] = det_iou
        per_box[:, column["detection_hit"]] = hit
        per_box[:, column["detection_score"]] = score
        ordered_scores = np.sort(det_scores)
        quantile = np.searchsorted(ordered_scores, score, side="left") / max(len(det_scores), 1)
        per_box[:, column["detection_score_quantile"]] = np.where(hit, quantile, np.nan)

    # The sequence's stray support rate at each flag's size (the rate of its size bin).
    gt_size = np.sqrt(np.maximum(gt_sorted["width"].to_numpy() * gt_sorted["height"].to_numpy(),
                                 1.0))
    # One pairing of the GT with the detections, for the detector's profile and the probes.
    detection_pairs = BoxPairs.of(gt_sorted, detections)
    if have_detections and len(gt_sorted):
        probes = stray_probes(gt_sorted, detections, no_boxes, config,
                              annotated=whole, detection_pairs=detection_pairs)
        rate, _ = probes.rates(config.stray_support_prior, config.prior_weight,
                               config.prior_weight)
        by_size = np.argsort(np.log(gt_size), kind="stable")
        per_box[:, column["stray_support_rate"]] = np.interp(
            np.log(size), np.log(gt_size)[by_size], rate[by_size])

    # Overlap with the annotation (another track's GT box: the flag's own is left out).
    if len(gt_sorted):
        pairs = BoxPairs.of(table, gt_sorted)
        own = table["gt_id"].to_numpy(np.int64)[pairs.a] == gt_sorted["id"].to_numpy(
            np.int64)[pairs.b]
        other = np.zeros(len(table))
        np.maximum.at(other, pairs.a[~own], pairs.iou[~own])
        per_box[:, column["other_gt_iou"]] = other
    if whole is not None:
        # membership by one binary search per box in the GT's sorted (frame, id) keys
        gt_keys, whole_keys = np.sort(frame_id_keys(gt_sorted)), frame_id_keys(whole)
        at = np.searchsorted(gt_keys, whole_keys)
        in_gt = at < len(gt_keys)
        in_gt[in_gt] = gt_keys[at[in_gt]] == whole_keys[in_gt]
        whole_only = ~in_gt
        per_box[:, column["whole_only_iou"]] = best_overlap(
            frame, boxes, whole["frame"].to_numpy(np.int64)[whole_only],
            boxes_of(whole)[whole_only])[0]
        has_own = table["gt_id"].to_numpy(np.int64) >= 0
        if has_own.any():
            level = visibility_class(pd.DataFrame({
                "frame": frame[has_own], "id": table["gt_id"].to_numpy(np.int64)[has_own]}),
                whole)
            per_box[has_own, column["occlusion_level"]] = level // 10
            per_box[has_own, column["out_of_view_level"]] = level % 10
    per_box[:, column["ignore_share"]] = 0.0 if ignore is None else best_overlap(
        frame, boxes, ignore["frame"].to_numpy(np.int64), boxes_of(ignore), "ioa")[0]

    stretch = np.full((count, len(STRETCH_FEATURES)), np.nan)
    if count:
        length = np.bincount(run).astype(np.float64)
        hits = np.bincount(run, hit, minlength=count).astype(np.float64)
        hit_rate = hits / np.maximum(length, 1)
        mean_score = np.bincount(run, score, minlength=count) / np.maximum(hits, 1)
        run_size = group_medians(run, size, count)
        props = pd.DataFrame({"detection_index": np.where(hit, det_row, -1)})
        whole_track = whole_track_features(
            run, np.arange(len(table)), frame, run, boxes, size, hit, length, hit_rate,
            mean_score, run_size, gt_sorted, boxes_of(gt_sorted), props,
            detections if have_detections else None,
            detector_profile(gt_sorted, detections, config, match=owned_overlap(
                gt_sorted, detections, pairs=detection_pairs)), config)
        stretch[:, :len(WHOLE_TRACK_FEATURES) - 1] = whole_track[:, 1:]
        if have_detections:
            best = np.zeros(count)
            np.maximum.at(best, run, score)
            stretch[:, -2] = best
            stray = pd.Series(per_box[:, column["stray_support_rate"]]).groupby(run).mean()
            stretch[:, -1] = hit_rate - stray.to_numpy()
        else:
            # without detections the detector's part of the stretch features says nothing
            detector_part = [STRETCH_FEATURES.index(name) for name in (
                "score_residual", "hit_rate_residual", "log_jitter_ratio", "mean_score")]
            stretch[:, detector_part] = np.nan
    features = np.column_stack([per_box, stretch[run]]) if count else np.zeros(
        (0, len(DATASET_FEATURES)))
    result = np.empty_like(features)
    result[order] = features
    return result


def image_features(dataset: DatasetRoot | str | os.PathLike, flags: pd.DataFrame,
                   detections: str | os.PathLike | None = None,
                   config: RulesConfig | None = None, conventions: Conventions | None = None
                   ) -> np.ndarray:
    """(len(flags), len(IMAGE_FEATURES)) image cues of ``flags`` (a flags table, any row order)
    in the frames of ``dataset`` (see the module docstring): the track cues of the flags tied
    to a GT track, the stretch cues of the others (:func:`stretch_cues`); NaN where a cue does
    not apply (the other half of the columns, a sequence without frames) and for every flag of
    a root without images. Each frame asked for is decoded once. ``conventions``: the
    detections' (:attr:`MeasuredFeatures.conventions`; None: learnt here)."""
    from uavdt_refine.rules import add_appearance_evidence
    from uavdt_refine.scan import SequenceFrames

    if not isinstance(dataset, DatasetRoot):
        dataset = open_dataset(dataset)
    config = config or RulesConfig()
    folder = detections_folder(dataset, detections)
    out = np.full((len(flags), len(IMAGE_FEATURES)), np.nan)
    sequence = flags["sequence"].astype(str).to_numpy()
    linked = flags["gt_id"].to_numpy(np.int64) >= 0
    track_columns = slice(0, len(TRACK_CUE_FEATURES))
    with_images = [name for name in sorted(set(sequence)) if dataset.has_images(name)]
    if folder is not None and conventions is None and with_images:
        conventions = learn_conventions(dataset, folder, with_images)
    for name in with_images:
        chosen = np.flatnonzero(sequence == name)
        gt = read_gt(dataset.gt_path(name, "gt"), "gt")
        whole_path = dataset.gt_path(name, "whole")
        whole = read_gt(whole_path, "whole") if whole_path.is_file() else None
        found = None
        if folder is not None and (folder / f"{name}.txt").is_file():
            found, _ = conform_detections(read_detections(folder / f"{name}.txt"), gt,
                                          score_scale=conventions.score_scale,
                                          box_convention=conventions.boxes.get(name))
        part = flags.iloc[chosen].reset_index(drop=True)
        frames = SequenceFrames(dataset, name, 512)
        if linked[chosen].any():
            # The scan's cues of every group it can judge (its cap is for the scan's own
            # speed).
            judged = add_appearance_evidence(part, gt, frames.read, config,
                                             max_groups=len(part) + 1, detections=found,
                                             annotated=whole)
            values = evidence_numbers(judged["evidence"])
            out[chosen, track_columns] = np.column_stack([
                values.get(key, np.full(len(judged), np.nan)) for key in TRACK_CUE_FEATURES])
        unlinked = ~linked[chosen]
        if unlinked.any() and len(gt):
            out[chosen[unlinked], len(TRACK_CUE_FEATURES):] = stretch_cues(
                part[unlinked].reset_index(drop=True), part[~unlinked], gt, frames.read,
                config, found, whole)
    return out


def flag_units(flags: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ranking's units of ``flags`` (any row order): a group, or each run of
    :data:`UNIT_FLAGS` flags of a longer one in frame order. Per flag its group's index (of the
    sorted groups), per unit its group's index, and per flag its unit's index (units sorted by
    group, then frame)."""
    group_of_flag = np.unique(flags["group"].to_numpy(np.int64), return_inverse=True)[1]
    order = np.lexsort((flags["flag_id"].to_numpy(), flags["frame"].to_numpy(), group_of_flag))
    position = np.arange(len(order))
    first_of_group = np.maximum.accumulate(np.where(run_starts(group_of_flag[order]), position,
                                                    0))
    piece = np.empty(len(order), dtype=np.int64)
    piece[order] = (position - first_of_group) // UNIT_FLAGS
    units, unit_of_flag = np.unique(np.column_stack([group_of_flag, piece]), axis=0,
                                    return_inverse=True)
    return group_of_flag, units[:, 0], unit_of_flag.reshape(-1)


def stretch_cues(flags: pd.DataFrame, linked: pd.DataFrame, gt: pd.DataFrame, image_of,
                 config: RulesConfig, detections: pd.DataFrame | None = None,
                 annotated: pd.DataFrame | None = None) -> np.ndarray:
    """(len(flags), len(STRETCH_CUE_FEATURES)) image cues of one sequence's flags without a GT
    track, per unit of the ranking (:func:`flag_units`; each flag gets its unit's):

    * the scan's learnt scorer's image features of the unit's stretch
      (:func:`uavdt_refine.rules.features.stretch_image_features`): its middle box against the
      ground beside it (``ground_contrast``: an object stands out, a road patch does not), its
      first box against the same place in the scene ``WORLD_LAG`` frames later
      (``log_world_fixed_mse``: a vehicle has left it, a false source is still there);
    * ``stretch_image_log_ratio``: the log likelihood ratio of those two on the sequence's
      annotated boxes against empty ground beside them, learnt as the scan's image cues learn
      theirs (the samples of :func:`uavdt_refine.rules.image_cues.reference_pairs`, each box
      and its place ``WORLD_LAG`` frames later;
      :func:`~uavdt_refine.rules.image_cues.cue_log_ratios`);
    * ``log_scene_travel``: how far its box moves against the scene (:func:`_scene_travel`).

    The scene's motion is measured in the frames (:class:`PairedFrameMotion`). ``linked``: the
    sequence's flags tied to a GT track (the boxes they name are left out of the samples);
    ``image_of``: frame -> BGR image or None; ``detections`` (the sequence's) and
    ``annotated`` (the whole file) choose the samples as the scan's cues do."""
    from uavdt_refine.rules.image_cues import cue_log_ratios, reference_pairs

    order = np.lexsort((flags["flag_id"].to_numpy(), flags["frame"].to_numpy(),
                        flags["group"].to_numpy()))
    table = flags.iloc[order]
    run = flag_units(flags)[2][order]  # sorted by unit, then frame
    frame = table["frame"].to_numpy(np.int64)
    scene = PairedFrameMotion(image_of)
    boxes = boxes_of(table)
    looks = stretch_image_features(run, np.arange(len(table)), frame, boxes, image_of, scene,
                                   WORLD_LAG)
    named = pd.MultiIndex.from_arrays([linked["gt_id"].to_numpy(np.int64),
                                       linked["frame"].to_numpy(np.int64)])
    samples = reference_pairs(gt, named, np.full(1, WORLD_LAG), config, detections, annotated)
    # Each sample a stretch of two boxes: its box, and the frame its place is seen again in.
    sample_frame = samples["frame"].to_numpy(np.int64)
    later = np.minimum(sample_frame + WORLD_LAG, int(gt["frame"].max()))
    two = np.repeat(np.arange(len(samples)), 2)
    sampled = stretch_image_features(
        two, np.arange(len(two)), np.column_stack([sample_frame, later]).reshape(-1),
        np.repeat(boxes_of(samples), 2, axis=0), image_of, scene, WORLD_LAG)
    is_object = samples["object"].to_numpy(dtype=bool)
    ratio, _ = cue_log_ratios(sampled[is_object], sampled[~is_object], looks, config,
                              IMAGE_STRETCH_FEATURES)
    ratio = np.where(np.isfinite(looks).any(axis=1), ratio, np.nan)
    travel = _scene_travel(run, frame, boxes, scene)
    result = np.empty((len(flags), len(STRETCH_CUE_FEATURES)))
    result[order] = np.column_stack([looks, ratio, travel])[run]
    return result


def _scene_travel(run: np.ndarray, frame: np.ndarray, boxes: np.ndarray, scene
                  ) -> np.ndarray:
    """Per stretch (rows sorted by stretch, then frame): log10 of how far its box moves
    against the scene (``scene.carry``) from its first frame to its last box at most
    ``WORLD_LAG`` frames later, in box sizes per frame (at least 1e-3: a source fixed in the
    world keeps still, a vehicle on the road does not); NaN for a stretch of one frame."""
    starts = np.flatnonzero(run_starts(run))
    span = int(frame.max(initial=0)) + WORLD_LAG + 2
    key = run.astype(np.int64) * span + frame
    later = np.searchsorted(key, key[starts] + WORLD_LAG, side="right") - 1
    centre = boxes[:, 0] + boxes[:, 2] / 2 + 1j * (boxes[:, 1] + boxes[:, 3] / 2)
    frames = frame[later] - frame[starts]
    moved = later > starts
    travel = np.full(len(starts), np.nan)
    if moved.any():
        first, last = starts[moved], later[moved]
        carried = scene.carry(centre[first], frame[first], frame[last])
        size = np.sqrt(np.maximum(boxes[first, 2] * boxes[first, 3], 1.0))
        travel[moved] = np.log10(np.maximum(np.abs(centre[last] - carried) / size
                                            / frames[moved], 1e-3))
    return travel


class PairedFrameMotion:
    """The scene's motion between two frames, measured in them (SFTrack's camera-motion
    estimate, :func:`sftrack.camera_motion.estimate_camera_motion`, of the one pair, not a
    chain of consecutive frames: only the pairs asked are decoded); the identity where a frame
    cannot be read or the estimate fails. Each pair is measured once."""

    def __init__(self, image_of):
        self._image_of = image_of
        self._matrices: dict[tuple[int, int], np.ndarray] = {}

    def carry(self, points: np.ndarray, then: np.ndarray, now: np.ndarray) -> np.ndarray:
        """Where points (complex) seen in frames ``then`` would be in frames ``now`` if they
        were fixed in the scene (as :meth:`uavdt_refine.proposals.SceneMotion.carry`)."""
        points = np.asarray(points, dtype=np.complex128)
        pairs = np.column_stack([np.broadcast_to(then, points.shape),
                                 np.broadcast_to(now, points.shape)]).astype(np.int64)
        carried = points.copy()
        for index, (first, second) in enumerate(pairs):
            matrix = self._matrix(int(first), int(second))
            x, y = points[index].real, points[index].imag
            carried[index] = complex(matrix[0, 0] * x + matrix[0, 1] * y + matrix[0, 2],
                                     matrix[1, 0] * x + matrix[1, 1] * y + matrix[1, 2])
        return carried

    def _matrix(self, first: int, second: int) -> np.ndarray:
        from sftrack.camera_motion import IDENTITY, estimate_camera_motion

        key = (first, second)
        if key not in self._matrices:
            before, after = self._image_of(first), self._image_of(second)
            self._matrices[key] = (IDENTITY if before is None or after is None or first == second
                                   else estimate_camera_motion(before, after))
        return self._matrices[key]
