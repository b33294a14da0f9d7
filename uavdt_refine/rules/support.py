"""What support a GT box gets when no object is behind it, learnt from the sequence under
review (:func:`stray_support_rate`): the likelihood that the removal rule
(:mod:`uavdt_refine.rules.removals`) weighs a supported box of an end run against.

A box that the annotation drew where there is no object (an over-long end, a spurious track)
can still be supported: a false detection, a persistent false source or a neighbour's
detection may land on it. How often that happens depends on the detector and the scene, so it
is measured on the sequence's own ground: every ``stray_sample_step``-th GT box is displaced
off its object by ``stray_displacement`` box sizes (left, right, up and down in turn), the
displaced boxes ("probes") that overlap no annotated box (the whole file's, else the
evaluation file's) and lie mostly inside the image are kept, and a probe counts as supported
as a GT box does (:func:`uavdt_refine.rules.gt_support`): a detection or proposal box that
overlaps it by ``support_iou`` and overlaps no GT box more (the probe would own it). The share
of probes supported, by box size (the GT boxes' size quantiles), blended with the sequence's
overall share by ``prior_weight`` probes (and that with ``stray_support_prior``), is the stray
support rate of a box of that size. The probes stand where an over-long end stands: on the
same roads, beside the same neighbours and false sources, at the sizes of the objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, boxes_of
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import outside_fraction

_DIRECTIONS = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


def moved_off(boxes: np.ndarray, config: RulesConfig) -> tuple[np.ndarray, np.ndarray]:
    """``boxes`` (left, top, width, height rows) moved off their objects by
    ``stray_displacement`` times their width (left, right) or height (up, down), the four
    directions in turn; and which of them lie mostly inside the image."""
    moved = np.array(boxes, dtype=np.float64)
    direction = _DIRECTIONS[np.arange(len(moved)) % len(_DIRECTIONS)]
    moved[:, :2] += direction * config.stray_displacement * moved[:, 2:]
    inside = outside_fraction(moved, config.image_width, config.image_height) <= (
        config.outside_fraction)
    return moved, inside


def displaced_boxes(gt: pd.DataFrame, config: RulesConfig) -> pd.DataFrame:
    """Every ``stray_sample_step``-th GT box moved off its object (:func:`moved_off`), kept
    where it lies mostly inside the image. Columns: frame, left, top, width, height."""
    sample = gt.iloc[::config.stray_sample_step]
    boxes, inside = moved_off(boxes_of(sample), config)
    return pd.DataFrame({"frame": sample["frame"].to_numpy(dtype=np.int64)[inside],
                         "left": boxes[inside, 0], "top": boxes[inside, 1],
                         "width": boxes[inside, 2], "height": boxes[inside, 3]})


@dataclass(frozen=True)
class StrayProbes:
    """One sequence's probes (see the module docstring), counted by size bin: ``hits`` and
    ``probes`` per bin (the GT boxes' size quantiles), and ``row_bin``, the bin of each GT row
    (``gt_sorted`` order)."""

    row_bin: np.ndarray
    hits: np.ndarray
    probes: np.ndarray

    @property
    def total(self) -> int:
        return int(self.probes.sum())

    def rates(self, centre: float, weight: float, bin_weight: float
              ) -> tuple[np.ndarray, float]:
        """Per GT row, the stray support rate of its size, and the sequence's overall rate: the
        sequence's share of supported probes blended with ``centre`` by ``weight`` probes, each
        size bin's share blended with that by ``bin_weight`` probes (kept within 0.0001-0.5:
        no ground is known to be never or mostly supported)."""
        overall = float(np.clip((self.hits.sum() + weight * centre)
                                / (self.probes.sum() + weight), 1e-4, 0.5))
        if len(self.probes) < 2 or self.total == 0:
            return np.full(len(self.row_bin), overall), overall
        rate = (self.hits + bin_weight * overall) / (self.probes + bin_weight)
        return np.clip(rate[self.row_bin], 1e-4, 0.5), overall


def stray_probes(gt_sorted: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                 config: RulesConfig, annotated: pd.DataFrame | None = None,
                 detection_pairs: BoxPairs | None = None, proposal_pairs: BoxPairs | None = None,
                 bins: int = 6) -> StrayProbes:
    """The probes of one sequence and which of them are supported, by size (see the module
    docstring and :func:`stray_support_rate` for the arguments)."""
    no_bins = StrayProbes(np.zeros(len(gt_sorted), dtype=np.int64), np.zeros(1), np.zeros(1))
    probes = displaced_boxes(gt_sorted, config) if len(gt_sorted) else pd.DataFrame()
    if len(probes) == 0:
        return no_bins
    annotated = gt_sorted if annotated is None or len(annotated) == 0 else annotated
    columns = ["frame", "left", "top", "width", "height"]
    # One pairing of the probes with everything they meet: annotated boxes (0), detections (1)
    # and proposal boxes (2).
    empty = pd.DataFrame({name: np.zeros(0) for name in columns})
    others = [table[columns] if len(table) else empty
              for table in (annotated, detections, proposals)]
    source = np.repeat(np.arange(3), [len(table) for table in others])
    row = np.concatenate([np.arange(len(table)) for table in others])
    pairs = BoxPairs.of(probes, pd.concat(others, ignore_index=True))
    kind, other_row = source[pairs.b], row[pairs.b]
    clear = np.ones(len(probes), dtype=bool)
    clear[pairs.a[kind == 0]] = False
    # A detection (proposal box) supports the probe when the probe would own it: no GT box
    # overlaps it more.
    if detection_pairs is None:
        detection_pairs = BoxPairs.of(gt_sorted, detections)
    if proposal_pairs is None:
        proposal_pairs = BoxPairs.of(gt_sorted, proposals)
    best_gt = {1: detection_pairs.best_of_b[0], 2: proposal_pairs.best_of_b[0]}
    supported = np.zeros(len(probes), dtype=bool)
    for code, best in best_gt.items():
        chosen = (kind == code) & (pairs.iou >= config.support_iou)
        chosen[chosen] &= pairs.iou[chosen] > best[other_row[chosen]]
        supported[pairs.a[chosen]] = True
    supported = supported[clear]
    size = np.sqrt(np.maximum(gt_sorted["width"].to_numpy() * gt_sorted["height"].to_numpy(),
                              1.0))
    edges = np.unique(np.quantile(np.log(size), np.linspace(0, 1, bins + 1)))
    if len(edges) < 3 or len(supported) == 0:
        return StrayProbes(no_bins.row_bin, np.array([float(supported.sum())]),
                           np.array([float(len(supported))]))
    probe_size = np.sqrt(np.maximum(probes["width"].to_numpy() * probes["height"].to_numpy(),
                                    1.0))[clear]
    which = np.clip(np.searchsorted(edges, np.log(probe_size), side="right") - 1, 0,
                    len(edges) - 2)
    count = np.bincount(which, minlength=len(edges) - 1).astype(np.float64)
    hits = np.bincount(which, supported, minlength=len(edges) - 1)
    row_bin = np.clip(np.searchsorted(edges, np.log(size), side="right") - 1, 0, len(edges) - 2)
    return StrayProbes(row_bin, hits, count)


def stray_support_rate(gt_sorted: pd.DataFrame, detections: pd.DataFrame,
                       proposals: pd.DataFrame, config: RulesConfig,
                       annotated: pd.DataFrame | None = None,
                       detection_pairs: BoxPairs | None = None,
                       proposal_pairs: BoxPairs | None = None, bins: int = 6
                       ) -> tuple[np.ndarray, float, int]:
    """Per GT row (``gt_sorted``: sorted by id, frame): how often a box of its size with no
    object behind it is supported (see the module docstring); also the sequence's overall rate
    and how many probes it was measured on. ``annotated``: every annotated box (the whole
    file; None: ``gt_sorted``); ``detection_pairs`` / ``proposal_pairs``: ``BoxPairs.of``
    ``gt_sorted`` and the detections / proposals, if known. The sequence alone: its share is
    blended with ``stray_support_prior`` by ``prior_weight`` probes (a scan of several
    sequences blends it with theirs instead, :func:`pooled_stray_centre`)."""
    probes = stray_probes(gt_sorted, detections, proposals, config, annotated, detection_pairs,
                          proposal_pairs, bins)
    rate, overall = probes.rates(config.stray_support_prior, config.prior_weight,
                                 config.prior_weight)
    return rate, overall, probes.total


def pooled_stray_centre(sequences: list[StrayProbes]) -> tuple[float, float]:
    """The dataset's stray support rate and how many probes it is worth against one
    sequence's own (a beta-binomial fit by the method of moments over the sequences): the
    pooled share of supported probes, and ``mean (1 - mean) / between - 1`` with ``between``
    the variance of the sequences' true rates (their shares' spread less what their probe
    counts explain). Sequences that differ little lean on the pool, ones that differ much on
    their own probes. Raises ValueError with fewer than two sequences with probes."""
    hits = np.array([s.hits.sum() for s in sequences], dtype=np.float64)
    counts = np.array([s.probes.sum() for s in sequences], dtype=np.float64)
    hits, counts = hits[counts > 0], counts[counts > 0]
    if len(counts) < 2:
        raise ValueError("fewer than two sequences with stray support probes")
    total = counts.sum()
    mean = float(hits.sum() / total)
    if mean <= 0.0 or mean >= 1.0:
        return mean, float(total)
    spread = float(np.sum(counts * (hits / counts - mean) ** 2))
    between = (spread - (len(counts) - 1) * mean * (1.0 - mean)) / (
        total - np.sum(counts ** 2) / total)
    if between <= 0.0:
        return mean, float(total)
    return mean, float(min(max(mean * (1.0 - mean) / between - 1.0, 0.0), total))
