"""The detector's box convention against the annotation's, learnt per sequence, and detections
mapped into the annotation's.

A detector trained elsewhere boxes objects its own way: larger (padding), smaller (the roof
only), lower (the shadow included), the gap depending on the object's size and category. The
scan compares annotated boxes with proposals by IoU everywhere (an annotated box's support, a
box leaving its proposal, duplicates, over-long ends), and adds boxes where proposals go
unannotated, so a fixed gap would read as errors all over and the added boxes would come in the
detector's convention. The scan therefore learns the gap from the sequence under review and
maps the detections once, where it reads them, so that tracking, rules and added boxes all see
boxes in the dataset's convention (:func:`align_detections`).

The gap is learnt from detections paired one-to-one with annotated boxes within each frame
(mutual best pairs by IoU, :func:`sftrack.matching.frame_pair_ious`; every k-th frame of a
sequence with more than ``LEARNING_BOXES`` annotated boxes): first at a loose IoU
(``LOOSE_IOU``), then, with the detections mapped by that first estimate, again at
``MATCH_IOU`` (a wrong pairing of neighbouring objects rarely survives both). Per pair: the
detection's centre offset in units of the annotated width and height, and the log ratios of
its width and height to the annotated ones. Their medians (robust against the annotation
errors the scan looks for) are taken per stratum: per detected category with at least
``MIN_PAIRS`` pairs and for all categories together, and within each in up to
``SIZE_STRATA`` bins of equal count by the annotated box's size (which the detector's noise
does not select on). A detection takes its category's strata (all categories' where its own
has too few pairs), interpolated over log size between the strata's median detection sizes.
Where every stratum lies within ``IDENTITY_TOLERANCE`` (plus three standard errors of its
median) of the identity, or the sequence has fewer than ``MIN_PAIRS`` pairs, the detections
are left as they are.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.formats import BOX_COLUMNS

LOOSE_IOU = 0.3
"""IoU of the first, loose pairing of detections with annotated boxes."""
MATCH_IOU = 0.5
"""IoU of the second pairing, with the detections mapped by the first estimate."""
MIN_PAIRS = 100
"""Pairs a stratum (and the sequence) needs for a transform of its own."""
SIZE_STRATA = 3
"""Size bins per category at most (fewer where the pairs do not fill them)."""
LEARNING_BOXES = 8000
"""Annotated boxes learnt from at most: a longer sequence is learnt from every k-th frame."""
IDENTITY_TOLERANCE = 0.02
"""Largest centre offset (box units) and log size ratio still read as the same convention."""

PARAMETERS = ("dx", "dy", "log_w", "log_h")
STRATUM_COLUMNS = ("category", "size", "pairs", *PARAMETERS, "error")
EXACT_COLUMNS = ("category", "size", *PARAMETERS)
"""A stratum's values that map detections (a summary's ``exact`` rows)."""


@dataclass(frozen=True)
class BoxConvention:
    """The learnt transform: per stratum (category, -1 for all), the median detection size and
    the detector's centre offset (dx, dy: box units) and log width / height ratios against the
    annotation. ``applied``: False where the detections are left as they are (``reason``)."""

    strata: pd.DataFrame
    pairs: int
    applied: bool
    reason: str = ""

    def summary(self) -> dict:
        """For ``summary.json``: the strata with their pairs, offsets and scale factors; where
        applied, ``exact``: per stratum (category, size, dx, dy, log_w, log_h) at full
        precision, the transform as it maps the detections (:meth:`from_summary`)."""
        rows = [{"category": int(row.category), "size": round(float(row.size), 1),
                 "pairs": int(row.pairs),
                 "centre_offset": [round(float(row.dx), 4), round(float(row.dy), 4)],
                 "scale": [round(float(np.exp(row.log_w)), 4),
                           round(float(np.exp(row.log_h)), 4)]}
                for row in self.strata.itertuples()]
        exact = [[int(row.category), *(float(getattr(row, name)) for name in EXACT_COLUMNS[1:])]
                 for row in self.strata.itertuples()] if self.applied else []
        return {"applied": self.applied, "pairs": self.pairs, "strata": rows,
                **({"exact": exact} if self.applied else {}),
                **({"reason": self.reason} if self.reason else {})}

    @classmethod
    def from_summary(cls, summary: dict) -> BoxConvention:
        """The convention a :meth:`summary` describes, mapping detections as the learnt one
        did; ValueError where it lacks the ``exact`` transform of an applied convention."""
        if not summary.get("applied"):
            return cls(pd.DataFrame(columns=STRATUM_COLUMNS), int(summary.get("pairs", 0)),
                       False, str(summary.get("reason", "")))
        exact = summary.get("exact")
        if not exact or any(len(row) != len(EXACT_COLUMNS) for row in exact):
            raise ValueError("an applied box convention without its exact transform")
        strata = pd.DataFrame(exact, columns=list(EXACT_COLUMNS)).astype(
            {name: np.int64 if name == "category" else np.float64 for name in EXACT_COLUMNS})
        strata = strata.assign(pairs=[int(row["pairs"]) for row in summary["strata"]],
                               error=np.nan)[list(STRATUM_COLUMNS)]
        return cls(strata, int(summary["pairs"]), True)

    def mapped(self, detections: pd.DataFrame) -> pd.DataFrame:
        """``detections`` in the annotation's convention (as they are where not applied)."""
        if not self.applied:
            return detections
        box = _mapped_boxes(_boxes(detections), detections["category"].to_numpy(), self.strata)
        # Rounded to 0.01 px, as in the detection files.
        return detections.assign(**{name: np.round(box[:, column], 2)
                                    for column, name in enumerate(BOX_COLUMNS)})


def _boxes(table: pd.DataFrame) -> np.ndarray:
    """The table's boxes, (N, 4) tlwh."""
    return table[list(BOX_COLUMNS)].to_numpy(dtype=np.float64).reshape(-1, 4)


def _centres_and_sizes(box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return box[:, :2] + box[:, 2:] / 2, np.maximum(box[:, 2:], 1e-6)


def learning_frames(gt_frame: np.ndarray, det_frame: np.ndarray, boxes: int = LEARNING_BOXES
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the annotated boxes and detections a sequence's detector is learnt from: every
    k-th frame of a sequence with more than ``boxes`` annotated boxes (the detector is the same
    in every frame), else all."""
    step = max(-(-len(gt_frame) // boxes), 1)
    return gt_frame % step == 0, det_frame % step == 0


def mutual_pairs(gt_frame: np.ndarray, gt_box: np.ndarray, det_frame: np.ndarray,
            det_box: np.ndarray, iou: float) -> tuple[np.ndarray, np.ndarray]:
    """(annotated rows, detection rows) of the mutual best pairs within each frame with IoU of
    at least ``iou``: each is the other's highest-IoU partner (one-to-one)."""
    from sftrack.matching import frame_pair_ious

    gt_rows, det_rows, overlap = frame_pair_ious(gt_frame, gt_box, det_frame, det_box,
                                                 min_iou=iou * (1 - 1e-9))
    best = np.argsort(-overlap, kind="stable")
    _, first_of_gt = np.unique(gt_rows[best], return_index=True)
    _, first_of_det = np.unique(det_rows[best], return_index=True)
    mutual = np.intersect1d(best[first_of_gt], best[first_of_det])
    return gt_rows[mutual].astype(np.int64), det_rows[mutual].astype(np.int64)


def _pair_measures(gt_box: np.ndarray, det_box: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Of paired boxes: sqrt(w * h) of the annotated ones and of the detections, and each
    detection's (dx, dy, log_w, log_h) against its annotated box."""
    gt_centre, gt_size = _centres_and_sizes(gt_box)
    det_centre, det_size = _centres_and_sizes(det_box)
    values = np.column_stack([(det_centre - gt_centre) / gt_size, np.log(det_size / gt_size)])
    return np.sqrt(np.prod(gt_size, axis=1)), np.sqrt(np.prod(det_size, axis=1)), values


def _strata(category: np.ndarray, annotated_size: np.ndarray, detected_size: np.ndarray,
            values: np.ndarray) -> pd.DataFrame:
    """Median parameters per (category, size bin), the categories with at least ``MIN_PAIRS``
    pairs and all of them together (category -1). The bins split the pairs by the annotated
    box's size, which the detector's noise does not select on; a bin's ``size`` is the median
    size of its detections, where a detection's transform is read."""
    rows = []
    chosen = [(-1, np.ones(len(annotated_size), dtype=bool))] + [
        (int(c), category == c) for c in np.unique(category)
        if c >= 0 and (category == c).sum() >= MIN_PAIRS]
    for name, mask in chosen:
        bins = int(min(SIZE_STRATA, mask.sum() // MIN_PAIRS))
        members = np.flatnonzero(mask)
        by_size = members[np.argsort(annotated_size[members], kind="stable")]
        for inside in np.array_split(by_size, bins):
            median = np.median(values[inside], axis=0)
            spread = np.median(np.abs(values[inside] - median), axis=0)
            rows.append({"category": name, "size": float(np.median(detected_size[inside])),
                         "pairs": len(inside), **dict(zip(PARAMETERS, median, strict=True)),
                         # The standard error of a median: 1.2533 sigma / sqrt(n), sigma from
                         # the median absolute deviation.
                         "error": float(np.max(1.2533 * 1.4826 * spread)
                                        / np.sqrt(len(inside)))})
    return pd.DataFrame(rows, columns=STRATUM_COLUMNS)


def _stratum_parameters(strata: pd.DataFrame, category: np.ndarray, size: np.ndarray
                        ) -> np.ndarray:
    """Each detection's (dx, dy, log_w, log_h): its category's strata (all categories' where
    its own has none), interpolated over log size."""
    out = np.zeros((len(size), len(PARAMETERS)))
    own = set(strata["category"].to_numpy().tolist())
    lookup = np.where(np.isin(category, list(own - {-1})), category, -1)
    log_size = np.log(np.maximum(size, 1e-6))
    names = strata["category"].to_numpy()
    sizes = np.log(strata["size"].to_numpy(dtype=np.float64))
    values = strata[list(PARAMETERS)].to_numpy(dtype=np.float64)
    for name in np.unique(lookup):
        rows = np.flatnonzero(names == name)
        rows = rows[np.argsort(sizes[rows], kind="stable")]
        mask = lookup == name
        for column in range(len(PARAMETERS)):
            out[mask, column] = np.interp(log_size[mask], sizes[rows], values[rows, column])
    return out


def _mapped_boxes(box: np.ndarray, category: np.ndarray, strata: pd.DataFrame) -> np.ndarray:
    """Detection boxes (tlwh) in the annotation's convention: each box's learnt offset and
    scale undone (sizes at least 1 px)."""
    centre, dims = _centres_and_sizes(box)
    parameters = _stratum_parameters(strata, category, np.sqrt(dims[:, 0] * dims[:, 1]))
    annotated = np.maximum(dims / np.exp(parameters[:, 2:]), 1.0)
    centre = centre - parameters[:, :2] * annotated
    return np.column_stack([centre - annotated / 2, annotated])


def learn_box_convention(gt: pd.DataFrame, detections: pd.DataFrame) -> BoxConvention:
    """The detections' box convention against ``gt``'s (see the module docstring)."""
    empty = pd.DataFrame(columns=STRATUM_COLUMNS)
    if len(gt) == 0 or len(detections) == 0:
        return BoxConvention(empty, 0, False, "no annotated boxes or no detections")
    gt_frame, det_frame = gt["frame"].to_numpy(), detections["frame"].to_numpy()
    gt_box, det_box = _boxes(gt), _boxes(detections)
    category = detections["category"].to_numpy()
    kept_gt, kept_det = learning_frames(gt_frame, det_frame)
    if not kept_gt.all() or not kept_det.all():
        gt_frame, gt_box = gt_frame[kept_gt], gt_box[kept_gt]
        det_frame, det_box, category = (det_frame[kept_det], det_box[kept_det],
                                        category[kept_det])
    gt_rows, det_rows = mutual_pairs(gt_frame, gt_box, det_frame, det_box, LOOSE_IOU)
    if len(det_rows) < MIN_PAIRS:
        return BoxConvention(empty, len(det_rows), False, _too_few(len(det_rows)))
    first = _strata(np.full(len(det_rows), -1),
                    *_pair_measures(gt_box[gt_rows], det_box[det_rows]))
    # The second pairing is made with the detections mapped by the first estimate; the
    # parameters are measured on the detections as they are.
    gt_rows, det_rows = mutual_pairs(gt_frame, gt_box, det_frame,
                                _mapped_boxes(det_box, category, first), MATCH_IOU)
    if len(det_rows) < MIN_PAIRS:
        return BoxConvention(first, len(det_rows), False, _too_few(len(det_rows)))
    strata = _strata(category[det_rows], *_pair_measures(gt_box[gt_rows], det_box[det_rows]))
    margin = IDENTITY_TOLERANCE + 3.0 * strata["error"].to_numpy()[:, None]
    off = bool((np.abs(strata[list(PARAMETERS)].to_numpy()) > margin).any())
    return BoxConvention(strata, len(det_rows), off, "" if off else (
        f"every stratum within {IDENTITY_TOLERANCE} (and three standard errors) of the "
        "annotation's convention"))


def _too_few(pairs: int) -> str:
    return f"{pairs} detections paired with annotated boxes, under {MIN_PAIRS}"


def align_detections(detections: pd.DataFrame, gt: pd.DataFrame, learn: bool,
                     convention: BoxConvention | None = None) -> tuple[pd.DataFrame, dict]:
    """``detections`` in ``gt``'s box convention, learnt from the two
    (:func:`learn_box_convention`; ``convention``: the one already learnt from them), and the
    transform's summary; ``learn=False`` (the scan setting ``learn_box_convention``) leaves
    them as they are."""
    if not learn:
        return detections, {"applied": False, "reason": "off (learn_box_convention = false)"}
    convention = convention or learn_box_convention(gt, detections)
    return convention.mapped(detections), convention.summary()


def box_convention_summary(stats: list[dict]) -> dict:
    """For ``summary.json``: the sequences whose detections were mapped, and the pairs-weighted
    mean scale and centre offset of their strata of all categories."""
    learnt = {name: found["box_convention"] for name, found in stats
              if found.get("box_convention", {}).get("applied")}
    strata = [row for found in learnt.values() for row in found["strata"]
              if row["category"] == -1]
    weights = np.array([row["pairs"] for row in strata], dtype=np.float64)
    mean = {key: [round(float(np.average([row[key][axis] for row in strata], weights=weights)),
                        3) for axis in (0, 1)] for key in ("scale", "centre_offset")
            } if len(strata) else {}
    return {"mapped": sorted(learnt), "sequences": len(stats), **mean}


def announce_box_convention(summary: dict) -> None:
    """A line on stderr when the detections of some sequence were mapped."""
    if summary["mapped"]:
        print(f"scan: the detections' box convention differs from the annotation's in "
              f"{len(summary['mapped'])} of {summary['sequences']} sequences (their boxes "
              f"{summary['scale'][0]:.2f}x as wide and {summary['scale'][1]:.2f}x as tall, "
              f"the centre off by {summary['centre_offset'][0]:+.2f} w, "
              f"{summary['centre_offset'][1]:+.2f} h): mapped into the annotation's "
              "(scan setting learn_box_convention = false leaves them)", file=sys.stderr)
