"""What the dataset says about each flag, measured by the re-ranker itself: the same evidence
the scan's rules weigh, for flags from any tool (the scan's, or a flagger that writes
nothing but its rule's name).

:func:`dataset_features` reads each flagged sequence's ground truth (``SEQ_gt.txt``), the
whole file (``SEQ_gt_whole.txt``: its boxes and attributes), the ignore regions and the
detections, and measures, per flag (:data:`DATASET_FEATURES`, the group's stretch for the
last ones):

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
on the sequence's own annotated boxes against empty ground beside them. It needs no decision:
what the cues are worth is learnt from the dataset's annotation, as the scan learns it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.flags import evidence_numbers
from uavdt_refine.formats import InputError, empty_detections, read_detections, read_gt
from uavdt_refine.layout import DatasetRoot, open_dataset
from uavdt_refine.rules.candidates import BoxPairs, best_overlap, boxes_of, owned_overlap
from uavdt_refine.rules.config import WHOLE_TRACK_FEATURES, RulesConfig
from uavdt_refine.rules.features import (
    detector_profile,
    frame_id_keys,
    group_medians,
    visibility_class,
    whole_track_features,
)
from uavdt_refine.rules.support import stray_probes

PER_BOX_FEATURES = ("detection_iou", "detection_hit", "detection_score",
                    "detection_score_quantile", "stray_support_rate", "other_gt_iou",
                    "whole_only_iou", "ignore_share", "occlusion_level", "out_of_view_level")
STRETCH_FEATURES = (*(name for name in WHOLE_TRACK_FEATURES if name != "bias"),
                    "max_detection_score", "hit_rate_over_stray")
DATASET_FEATURES = (*PER_BOX_FEATURES, *STRETCH_FEATURES)
"""The columns of :func:`dataset_features`, in order."""
IMAGE_FEATURES = ("image_log_ratio", "appearance_similarity", "scaled_image_similarity",
                  "template_similarity", "surroundings_similarity")
"""The columns of :func:`image_features`, in order: the evidence keys the scan's image cues
write."""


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
                 pool=None, pending: dict | None = None):
        self._tasks, self._rows, self._count = tasks, rows, count
        self._pool, self._pending = pool, pending or {}

    @classmethod
    def start(cls, dataset: DatasetRoot | str | os.PathLike, flags: pd.DataFrame,
              detections: str | os.PathLike | None = None, config: RulesConfig | None = None,
              jobs: int = 1) -> MeasuredFeatures:
        """Start measuring (arguments as :func:`dataset_features`)."""
        import multiprocessing
        from concurrent import futures

        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        if not isinstance(dataset, DatasetRoot):
            dataset = open_dataset(dataset)
        config = config or RulesConfig()
        folder = detections_folder(dataset, detections)
        # Only the columns measured with, as plain arrays (cheap to slice, pickle and pair).
        columns = pd.DataFrame({name: flags[name].to_numpy(dtype) for name, dtype in (
            ("frame", np.int64), ("group", np.int64), ("gt_id", np.int64),
            ("left", np.float64), ("top", np.float64), ("width", np.float64),
            ("height", np.float64))})
        rows = pd.Series(np.arange(len(flags))).groupby(
            flags["sequence"].astype(str).to_numpy()).indices
        tasks = [(dataset, name, columns.iloc[chosen].reset_index(drop=True),
                  folder / f"{name}.txt" if folder is not None else None, config)
                 for name, chosen in sorted(rows.items())]
        if jobs == 1 or len(tasks) < 2 or "fork" not in multiprocessing.get_all_start_methods():
            return cls(tasks, rows, len(flags))
        _load_kernels()  # once, before the fork: the workers inherit them
        pool = futures.ProcessPoolExecutor(max_workers=min(jobs, len(tasks)),
                                           mp_context=multiprocessing.get_context("fork"))
        # The longest ground truth first: no worker is left alone with a long sequence at the
        # end.
        largest_first = sorted(range(len(tasks)), key=lambda index: -_gt_bytes(tasks[index]))
        pending = {index: pool.submit(_measured_or_error, tasks[index])
                   for index in largest_first}
        return cls(tasks, rows, len(flags), pool, pending)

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
    dataset, name, flags, detections_path, config = task
    found = read_detections(detections_path) if detections_path is not None and (
        detections_path.is_file()) else None
    return _sequence_features(dataset, name, flags, found, config)


def _sequence_features(dataset: DatasetRoot, sequence: str, flags: pd.DataFrame,
                       detections: pd.DataFrame | None, config: RulesConfig) -> np.ndarray:
    gt = read_gt(dataset.gt_path(sequence, "gt"), "gt")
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
                   config: RulesConfig | None = None) -> np.ndarray:
    """(len(flags), len(IMAGE_FEATURES)) image cues of ``flags`` (a flags table, any row order)
    in the frames of ``dataset`` (see the module docstring); NaN for a flag the cues do not
    judge (no GT track of its own, a sequence without frames) and for every flag of a root
    without images. Each frame asked for is decoded once."""
    from uavdt_refine.rules import add_appearance_evidence
    from uavdt_refine.scan import SequenceFrames

    if not isinstance(dataset, DatasetRoot):
        dataset = open_dataset(dataset)
    config = config or RulesConfig()
    folder = detections_folder(dataset, detections)
    out = np.full((len(flags), len(IMAGE_FEATURES)), np.nan)
    sequence = flags["sequence"].astype(str).to_numpy()
    linked = flags["gt_id"].to_numpy(np.int64) >= 0
    for name in sorted(set(sequence[linked])):
        if not dataset.has_images(name):
            continue
        chosen = np.flatnonzero(sequence == name)
        gt = read_gt(dataset.gt_path(name, "gt"), "gt")
        whole_path = dataset.gt_path(name, "whole")
        whole = read_gt(whole_path, "whole") if whole_path.is_file() else None
        found = None
        if folder is not None and (folder / f"{name}.txt").is_file():
            found = read_detections(folder / f"{name}.txt")
        part = flags.iloc[chosen].reset_index(drop=True)
        # The scan's cues of every group it can judge (its cap is for the scan's own speed).
        judged = add_appearance_evidence(part, gt, SequenceFrames(dataset, name, 512).read,
                                         config, max_groups=len(part) + 1, detections=found,
                                         annotated=whole)
        values = evidence_numbers(judged["evidence"])
        out[chosen] = np.column_stack([values.get(key, np.full(len(judged), np.nan))
                                       for key in IMAGE_FEATURES])
    return out
