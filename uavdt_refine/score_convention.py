"""The detector's score scale against the one the tracker's thresholds assume, learnt over the
dataset, and the scores mapped onto it; with the box convention
(:mod:`uavdt_refine.box_convention`), the one place where detections are made the scan's
(:func:`conform_detections`, for the scan and for ``rank``).

The tracker's thresholds are absolute (``ProposalConfig.tracker_overrides``: detections above
0.25 take part in the first association, above 0.30 start tracks, at most 0.02 are dropped),
and they assume a scale on which a detector scores the objects it sees well near the top of
[0, 1] and nearly all the annotated objects it finds well above its junk: nine in ten at least
``REFERENCE_SCORES[0]`` (0.4, above the new-track level), the best-seen twentieth at least
``REFERENCE_SCORES[1]``. Detectors differ in kind there: a model spreading its confidence over
many classes, a calibrated one that scores small objects 0.05-0.4, detectors of one benchmark
whose scales differ. On a lower scale the tracker would start few tracks and drop the small
objects' detections as junk, and every score the rules read would mean less than they assume.

The scale is the detector's, the same in every sequence, so it is learnt once over the
dataset (:func:`dataset_score_scale`: every sequence with a detections file, each on about
``LEARNING_BOXES`` annotated boxes, so that each counts about alike and a sequence of a few
tracks or of tiny objects alone does not set it) from the detections paired one-to-one with
annotated boxes (mutual best pairs at IoU ``LOOSE_IOU``,
:func:`~uavdt_refine.box_convention.mutual_pairs`, loose enough for a detector of another box
convention): the scores at the quantiles ``SCORE_LEVELS`` of these pairs (those of the
annotated objects the detector finds). Where the upper one (the best-seen twentieth) reaches
``SCALE_TOP`` (0.5) and the median ``SCALE_MEDIAN`` (0.2), or fewer than ``MIN_PAIRS``
detections pair, the scores are left as they are: the map lifts a lower scale, it never lowers
a higher one (the thresholds were set low, for evidence gathering, so a confident detector
loses nothing by them; a dataset of tiny objects scores low on any detector, hence the bounds
well below the reference). Else every score ``s`` (false detections too) becomes ``max(s,
min(SCORE_CEILING, factor * s ** power))``: monotone, so the detections keep their ranking,
with ``power`` and ``factor`` the log-linear map taking the lowest and the upper quantile onto
``REFERENCE_SCORES`` (``power`` at most 1: where the pairs' scores spread less than the
reference, the map is the scale factor of the upper quantile alone).

``rank`` reads the detections as the scan did: with the scale and the box conventions the
scan's ``summary.json`` holds (their ``exact`` maps, :func:`scan_conventions`) where it is the
scan of the same files, else learnt in one read of each file (:func:`learn_conventions`).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.box_convention import (
    LOOSE_IOU,
    MIN_PAIRS,
    BoxConvention,
    align_detections,
    announce_box_convention,
    learn_box_convention,
    learning_frames,
    mutual_pairs,
)
from uavdt_refine.formats import BOX_COLUMNS, InputError, read_detections, read_gt
from uavdt_refine.layout import DatasetRoot

SCORE_LEVELS = (0.10, 0.50, 0.95)
"""Quantiles of the paired detections' scores the scale is read at."""
REFERENCE_SCORES = (0.40, 0.95)
"""The lowest and the upper quantile's scores on the scale the tracker's thresholds assume."""
SCALE_MEDIAN = 0.2
"""Least median score of a scale left as it is."""
SCALE_TOP = 0.5
"""Least score at the upper quantile of a scale left as it is."""
SCORE_CEILING = 0.99
"""Highest mapped score (the top of the detection files' scores)."""
LEARNING_BOXES = 2000
"""Annotated boxes of a sequence learnt from at most (every k-th frame of a longer one)."""


@dataclass(frozen=True)
class ScoreScale:
    """The learnt scale: the paired detections' scores at ``SCORE_LEVELS`` (``quantiles``) and
    the map ``factor * s ** power``; ``applied``: False where the scores are left as they are
    (``reason``)."""

    pairs: int
    quantiles: tuple[float, ...]
    factor: float = 1.0
    power: float = 1.0
    applied: bool = False
    reason: str = ""
    sequences: int = 0
    """Sequences learnt from."""

    def summary(self) -> dict:
        """For ``summary.json``: the pairs, the quantiles read and the map (where applied,
        ``exact``: its factor and power at full precision, :meth:`from_summary`)."""
        return {"applied": self.applied, "sequences": self.sequences, "pairs": self.pairs,
                "quantiles": {f"{level:g}": round(value, 4) if np.isfinite(value) else None
                              for level, value in zip(SCORE_LEVELS, self.quantiles,
                                                      strict=True)},
                **({"factor": round(self.factor, 4), "power": round(self.power, 4),
                    "exact": [self.factor, self.power]}
                   if self.applied else {"reason": self.reason})}

    @classmethod
    def from_summary(cls, summary: dict) -> ScoreScale:
        """The scale a :meth:`summary` describes, mapping scores as the learnt one did;
        ValueError where it lacks the ``exact`` map of an applied scale."""
        quantiles = tuple(float("nan") if value is None else float(value)
                          for value in summary["quantiles"].values())
        common = {"pairs": int(summary["pairs"]), "quantiles": quantiles,
                  "sequences": int(summary["sequences"])}
        if not summary["applied"]:
            return cls(**common, reason=str(summary.get("reason", "")))
        exact = summary.get("exact")
        if not isinstance(exact, list) or len(exact) != 2:
            raise ValueError("an applied score scale without its exact map")
        return cls(**common, factor=float(exact[0]), power=float(exact[1]), applied=True)

    def mapped(self, score: np.ndarray) -> np.ndarray:
        """Scores on the reference scale (as they are where the map is not applied), rounded
        to 1e-4 as in the detection files."""
        score = np.asarray(score, dtype=np.float64)
        if not self.applied:
            return score
        lifted = np.minimum(self.factor * np.maximum(score, 0.0) ** self.power, SCORE_CEILING)
        return np.round(np.maximum(score, lifted), 4)


OFF = ScoreScale(0, (float("nan"),) * len(SCORE_LEVELS),
                 reason="off (learn_score_scale = false)")
"""The scale of the scan setting ``learn_score_scale = false``: scores as read."""


def paired_scores(gt: pd.DataFrame, detections: pd.DataFrame) -> np.ndarray:
    """The scores of the detections paired with annotated boxes of one sequence (mutual best
    pairs at ``LOOSE_IOU`` in every k-th frame, about ``LEARNING_BOXES`` annotated boxes)."""
    gt_frame, det_frame = gt["frame"].to_numpy(), detections["frame"].to_numpy()
    kept_gt, kept_det = learning_frames(gt_frame, det_frame, LEARNING_BOXES)
    gt_box, det_box = (table[list(BOX_COLUMNS)].to_numpy(dtype=np.float64).reshape(-1, 4)
                       for table in (gt, detections))
    _, det_rows = mutual_pairs(gt_frame[kept_gt], gt_box[kept_gt], det_frame[kept_det],
                               det_box[kept_det], LOOSE_IOU)
    return detections["score"].to_numpy(dtype=np.float64)[kept_det][det_rows]


def learn_score_scale(sequences: Iterable[tuple[pd.DataFrame, pd.DataFrame]]) -> ScoreScale:
    """The score scale of the detections of ``sequences`` ((annotated boxes, detections) per
    sequence) against the reference (see the module docstring)."""
    return scale_of_paired([paired_scores(gt, detections) for gt, detections in sequences
                            if len(gt) and len(detections)])


def scale_of_paired(parts: list[np.ndarray]) -> ScoreScale:
    """The score scale from the paired detections' scores of each sequence learnt from
    (:func:`paired_scores`)."""
    scores = np.concatenate(parts) if parts else np.zeros(0)
    if len(scores) < MIN_PAIRS:
        return ScoreScale(len(scores), (float("nan"),) * len(SCORE_LEVELS), sequences=len(parts),
                          reason=f"{len(scores)} detections paired with annotated boxes, "
                                 f"under {MIN_PAIRS}")
    low, median, top = (float(value) for value in np.quantile(scores, SCORE_LEVELS))
    if top >= SCALE_TOP and median >= SCALE_MEDIAN:
        return ScoreScale(len(scores), (low, median, top), sequences=len(parts), reason=(
            f"the paired detections' scores reach {SCALE_MEDIAN} at the median and "
            f"{SCALE_TOP} at the {SCORE_LEVELS[2]:g} quantile"))
    reference_low, reference_top = REFERENCE_SCORES
    spread = np.log(top / low) if low > 0 else np.inf
    power = float(min(1.0, np.log(reference_top / reference_low) / spread))
    return ScoreScale(len(scores), (low, median, top), float(reference_top / top ** power),
                      power, applied=True, sequences=len(parts))


_LEARNT: dict[tuple, ScoreScale] = {}
"""The scales :func:`dataset_score_scale` learnt in this process, by the files learnt from."""


def dataset_score_scale(dataset: DatasetRoot, detections_dir: str | os.PathLike,
                        learn: bool = True, mapper: Callable = map) -> ScoreScale:
    """The score scale of the detections in ``detections_dir`` (``SEQ.txt`` files) against
    the reference, learnt over every sequence of ``dataset`` with a detections file and an
    annotation (``SEQ_gt.txt``, else ``SEQ_gt_whole.txt``); a sequence whose files do not read
    is left out (its own scan reports them). Learnt once per process for the same files;
    ``mapper``: how the sequences' files are read and paired (``map``, or a process pool's
    ``map`` to read them in parallel). ``learn=False`` (the scan setting
    ``learn_score_scale``): :data:`OFF`."""
    if not learn:
        return OFF
    files = _learning_files(dataset, detections_dir)
    key = tuple((str(path), path.stat().st_size, path.stat().st_mtime_ns)
                for pair in files for path in pair)
    if key not in _LEARNT:
        parts = [part for part in mapper(_file_paired_scores, files) if part is not None]
        _LEARNT[key] = scale_of_paired(parts)
    return _LEARNT[key]


def _learning_files(dataset: DatasetRoot, detections_dir: str | os.PathLike
                    ) -> list[tuple[Path, Path]]:
    """(annotation, detections) files of every sequence the score scale is learnt from."""
    files = []
    for sequence in dataset.sequences:
        detections = Path(detections_dir) / f"{sequence}.txt"
        annotated = next((path for path in (dataset.gt_path(sequence, kind)
                                            for kind in ("gt", "whole")) if path.is_file()),
                         None)
        if detections.is_file() and annotated is not None:
            files.append((annotated, detections))
    return files


def _read_pair(files: tuple[Path, Path]) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """One sequence's (annotation, detections) files read; None where they do not read."""
    annotated, detections = files
    try:
        kind = "whole" if annotated.name.endswith("_gt_whole.txt") else "gt"
        return read_gt(annotated, kind), read_detections(detections)
    except (InputError, ValueError):
        return None


def _file_paired_scores(files: tuple[Path, Path]) -> np.ndarray | None:
    """:func:`paired_scores` of one sequence's (annotation, detections) files; None where they
    do not read or either is empty."""
    tables = _read_pair(files)
    if tables is None or not len(tables[0]) or not len(tables[1]):
        return None
    return paired_scores(*tables)


@dataclass(frozen=True)
class Conventions:
    """What makes a dataset's detections the scan's: the score scale, learnt over the dataset,
    and the box convention of each sequence (where known: a sequence without one learns its
    own where its detections are read)."""

    score_scale: ScoreScale
    boxes: dict[str, BoxConvention]


def learn_conventions(dataset: DatasetRoot, detections_dir: str | os.PathLike,
                      sequences: Iterable[str], mapper: Callable = map) -> Conventions:
    """The conventions of the detections in ``detections_dir``, learnt as the scan learns
    them: the score scale over the dataset (:func:`dataset_score_scale`) and, in the same read
    of each file, the box convention of each of ``sequences``
    (:func:`~uavdt_refine.box_convention.learn_box_convention`, against ``SEQ_gt.txt``).
    ``mapper``: as :func:`dataset_score_scale`'s."""
    wanted = set(sequences)
    files = _learning_files(dataset, detections_dir)
    tasks = [(*pair, pair[1].stem in wanted and pair[0].name.endswith("_gt.txt"))
             for pair in files]
    parts, boxes = [], {}
    for (_, detections, _), (paired, convention) in zip(tasks, mapper(_file_conventions, tasks),
                                                        strict=True):
        if paired is not None:
            parts.append(paired)
        if convention is not None:
            boxes[detections.stem] = convention
    return Conventions(scale_of_paired(parts), boxes)


def _file_conventions(task: tuple[Path, Path, bool]
                      ) -> tuple[np.ndarray | None, BoxConvention | None]:
    """One sequence's paired scores (:func:`_file_paired_scores`) and, where asked, its box
    convention; None for either where the files do not read."""
    annotated, detections, with_boxes = task
    tables = _read_pair((annotated, detections))
    if tables is None:
        return None, None
    gt, found = tables
    paired = paired_scores(gt, found) if len(gt) and len(found) else None
    return paired, learn_box_convention(gt, found) if with_boxes else None


def scan_conventions(summary_path: str | os.PathLike, dataset: DatasetRoot,
                     detections_dir: str | os.PathLike) -> tuple[Conventions | None, str]:
    """The conventions a scan learnt, read from its ``summary.json`` where it is the scan of
    this dataset's ground truth and these detections (its ``inputs`` digests: the GT folder,
    and the detection files of every sequence, which the score scale is learnt over) with
    the conventions learnt (its settings): (the conventions, "") or (None, why not). The box
    conventions are kept where the scan learnt them against ``SEQ_gt.txt`` (its
    ``gt_kind``), as the features read them."""
    from uavdt_refine.checksums import files_digest, gt_digest

    path = Path(summary_path)
    if not path.is_file():
        return None, f"no {path.name} beside the flags"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
        settings = summary["settings"]["scan"]
        inputs = summary["inputs"]
        if summary.get("tool") != "uavdt-refine scan":
            return None, f"{path} is not a scan's summary"
        if not settings.get("learn_score_scale", False):
            return None, f"the scan of {path} did not learn the score scale"
        files = [Path(detections_dir) / f"{name}.txt" for name in dataset.sequences]
        if inputs["gt_sha256"] != gt_digest(dataset.gt_dir) or inputs[
                "detections_sha256"] != files_digest(file for file in files if file.is_file()):
            return None, (f"{path} is the scan of other ground truth or detections (or of "
                          "some sequences only)")
        scale = ScoreScale.from_summary(summary["score_scale"])
        boxes = {}
        if settings.get("learn_box_convention", False) and summary.get("gt_kind") == "gt":
            boxes = {name: BoxConvention.from_summary(stats["box_convention"])
                     for name, stats in summary.get("per_sequence", {}).items()
                     if "box_convention" in stats}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError,
            AttributeError, ValueError) as error:
        return None, f"{path} does not hold the learnt conventions ({error})"
    return Conventions(scale, boxes), ""


def conform_detections(detections: pd.DataFrame, gt: pd.DataFrame, learn_boxes: bool = True,
                       score_scale: ScoreScale = OFF,
                       box_convention: BoxConvention | None = None
                       ) -> tuple[pd.DataFrame, dict]:
    """``detections`` made the scan's: in ``gt``'s box convention
    (:func:`~uavdt_refine.box_convention.align_detections`, learnt from the two unless
    ``box_convention`` is given; ``learn_boxes`` False, the scan setting
    ``learn_box_convention``, leaves the boxes), their scores on the reference scale by
    ``score_scale`` (:func:`dataset_score_scale`); and what was learnt (the ``box_convention``
    and ``score_scale`` summaries)."""
    detections, boxes = align_detections(detections, gt, learn_boxes, box_convention)
    if score_scale.applied:
        detections = detections.assign(score=score_scale.mapped(detections["score"].to_numpy()))
    return detections, {"box_convention": boxes, "score_scale": score_scale.summary()}


def score_scale_summary(stats: list[tuple[str, dict]]) -> dict:
    """For ``summary.json``: the scale learnt over the dataset (as each sequence's stats hold
    it) and the sequences whose scores were mapped."""
    learnt = next((found["score_scale"] for _, found in stats if "score_scale" in found), {})
    mapped = sorted(name for name, found in stats
                    if found.get("score_scale", {}).get("applied"))
    return {**learnt, "mapped": mapped}


def announce_conventions(summary: dict) -> None:
    """Lines on stderr where the detections were mapped: their boxes
    (:func:`~uavdt_refine.box_convention.announce_box_convention`), their scores."""
    announce_box_convention(summary["box_convention"])
    scale = summary["score_scale"]
    if scale.get("mapped"):
        print(f"scan: the detections' scores sit on a lower scale than the tracker's thresholds "
              f"assume (learnt over {scale['sequences']} sequences: the annotated objects' "
              f"detections score {scale['quantiles']['0.5']:.3f} at the median, "
              f"{scale['quantiles']['0.95']:.3f} at the 0.95 quantile): lifted onto it as "
              f"{scale['factor']:.2f} * s ** {scale['power']:.2f} in {len(scale['mapped'])} "
              "sequences (scan setting learn_score_scale = false leaves them)", file=sys.stderr)
