"""The ``out_of_span`` and ``spurious`` rule (:func:`find_removals`): GT boxes that no detection
or proposal supports.

Scores (``score`` in [0, 1], how sure the rule is that this is a real error): the posterior
share of errors given how unlikely the detector's miss run would be for a real object and how
likely its support would be on empty ground, both measured in the sequence under review, each
end run taken as a whole (:func:`find_removals`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, boxes_of, owned_overlap
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import (
    DetectorProfile,
    below_annotated_out_of_view,
    detector_profile,
    gt_support,
    miss_statistics,
    mostly_out_of_view,
    visibility_class,
)
from uavdt_refine.rules.rows import empty_rows, evidence_strings
from uavdt_refine.rules.scoring import box_miss_probability, end_run_posterior
from uavdt_refine.rules.support import stray_support_rate


def _windowed_count(ident: np.ndarray, flag: np.ndarray, half: int) -> np.ndarray:
    """Per row (rows sorted by track): how many rows of the same track within ``half`` rows
    either side (the row included) have ``flag`` set."""
    count = len(flag)
    padded = np.r_[0, np.cumsum(flag.astype(np.int64))]
    position = np.arange(count)
    start = pd.Series(position).groupby(ident).transform("min").to_numpy()
    stop = pd.Series(position).groupby(ident).transform("max").to_numpy()
    lo = np.maximum(position - half, start)
    hi = np.minimum(position + half, stop)
    return padded[hi + 1] - padded[lo]


def _track_log_ratio(ident: np.ndarray, supported: np.ndarray, miss: np.ndarray,
                     onset: np.ndarray, persistence: np.ndarray, stray: np.ndarray) -> np.ndarray:
    """Per row (rows sorted by track, frame): log P(its track's support pattern | a real object)
    - log P(it | no object), the detector two-state for a real object (``miss`` for a track's
    first box, then ``onset`` after a supported box and ``persistence`` after a missed one) and
    supporting an empty box at the ``stray`` rate."""
    first = np.r_[True, ident[1:] != ident[:-1]]
    after_miss = np.r_[False, ~supported[:-1]]
    missed = np.where(first, miss, np.where(after_miss, persistence, onset))
    real = np.where(supported, np.log1p(-np.minimum(missed, 0.999)),
                    np.log(np.maximum(missed, 1e-6)))
    empty = np.where(supported, np.log(stray), np.log1p(-stray))
    return pd.Series(real - empty).groupby(ident).transform("sum").to_numpy()


def find_removals(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                  config: RulesConfig, attributes: pd.DataFrame | None = None,
                  profile: DetectorProfile | None = None,
                  match: tuple[np.ndarray, np.ndarray] | None = None,
                  proposal_pairs: BoxPairs | None = None,
                  detection_pairs: BoxPairs | None = None) -> pd.DataFrame:
    """Out-of-span and spurious flag rows (without flag_id / sequence), groups from 0.

    Scoring: the k-th unsupported box beyond a track's supported part is legitimate only if the
    detector missed the real object k frames running. Its chance under the sequence's miss model
    is ``C_k = q_1 q_2 ... q_k``: ``q_1`` the chance that the detector's misses begin right
    after a supported box (the onset rate of a two-state detector with the box's miss
    probability, :func:`box_miss_probability`, and the track's miss persistence), later factors
    at least the miss persistence (misses come in bursts), each over the chance that a box with
    no object behind it goes unsupported; a supported box in the run counts its chance of
    support if real over the stray support rate measured on the sequence's empty ground
    (:func:`uavdt_refine.rules.support.stray_support_rate`). An end run's boxes are scored
    together (:func:`end_run_posterior`): box k is wrong when the object really stopped before
    it, which the misses of the boxes beyond k make likelier too, so a long run lifts its first
    boxes (one miss after the last detection is common; twenty are not). Spurious tracks:
    ``prior / (prior + (1 - prior) x chance)`` with their own prior and the chance over the
    whole track. ``attributes`` (frame, id, occlusion, out_of_view: the whole file) let
    annotated occlusion explain misses. ``proposal_pairs`` / ``detection_pairs``: ``BoxPairs.of``
    the GT sorted by (id, frame) and ``proposals`` / ``detections``, if known.
    """
    if len(gt) == 0:
        return empty_rows()
    gt_sorted = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    if detection_pairs is None:
        detection_pairs = BoxPairs.of(gt_sorted, detections)
    if proposal_pairs is None:
        proposal_pairs = BoxPairs.of(gt_sorted, proposals)
    if match is None:
        match = owned_overlap(gt_sorted, detections, pairs=detection_pairs)
    if profile is None:
        profile = detector_profile(gt_sorted, detections, config, match=match)
    # Boxes out of view by the annotation's own measure are unsupported, but not floored like
    # the boxes that show half of their object or less (real UAVDT attributes are noisy).
    out_of_view = mostly_out_of_view(gt_sorted, config)
    outside = out_of_view | below_annotated_out_of_view(gt_sorted, attributes, config)
    supported, detected, det_iou, det_score = gt_support(gt_sorted, detections, proposals, config,
                                                         match, outside, proposal_pairs)
    rate, persistence, sequence_rate, _ = miss_statistics(gt_sorted, detected, config)
    classes = visibility_class(gt_sorted, attributes)
    miss = box_miss_probability(gt_sorted, detected, classes, rate, profile, config)
    ident = gt_sorted["id"].to_numpy(dtype=np.int64)
    frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    boxes = boxes_of(gt_sorted)
    position = np.arange(len(gt_sorted))
    grouped = pd.Series(supported).groupby(ident)
    support_fraction = grouped.transform("mean").to_numpy()
    track_length = grouped.transform("size").to_numpy()
    big = np.iinfo(np.int64).max
    # A track's supported part starts (ends) at the first (last) box whose support is solid:
    # at least ``min_support_boxes`` supported boxes among it and its neighbours within
    # ``support_window`` rows of the same track. A stray detection of a neighbour or a false
    # positive touching an over-long end does not end the unsupported run there.
    solid = supported & (_windowed_count(ident, supported, config.support_window)
                         >= config.min_support_boxes)
    solid |= supported & ~pd.Series(solid).groupby(ident).transform("any").to_numpy()
    first_supported = (pd.Series(np.where(solid, position, big)).groupby(ident)
                       .transform("min").to_numpy())
    last_supported = (pd.Series(np.where(solid, position, -1)).groupby(ident)
                      .transform("max").to_numpy())

    spurious = support_fraction <= config.max_spurious_support
    leading = ~spurious & (position < first_supported)
    trailing = ~spurious & (position > last_supported)
    distance = np.where(leading, first_supported - position,
                        np.where(trailing, position - last_supported, 0))
    # Spurious tracks: one run over all the track's unsupported boxes, in frame order.
    spurious_rank = (pd.Series(~supported & spurious).groupby(ident).cumsum().to_numpy())
    distance = np.where(spurious, np.where(supported, 0, spurious_rank), distance)
    end_code = np.where(spurious, 0, np.where(leading, 1, 2))
    group_key = ident * 3 + end_code

    # The first miss of a run right after a supported box: the detector's misses come in bursts
    # (persistence p), so a box of stationary miss rate m is missed after a detected one with
    # probability m (1 - p) / (1 - m), the onset rate of a two-state Markov detector with those
    # figures (both measured inside this sequence's tracks, m by the box's size and visibility).
    first_miss = np.clip(miss * (1.0 - persistence) / (1.0 - miss), 1e-4, 0.999)
    factor = np.where(distance == 1, np.where(spurious, miss, first_miss),
                      np.maximum(miss, persistence))
    # A supported box inside an end run (support too sparse to bound the track) is evidence
    # for a real object: its likelihood ratio (1 - miss) / stray enters the chance, with stray
    # the share of boxes on this sequence's empty ground near its annotated objects that get
    # support (:func:`stray_support_rate`); an unsupported box's (miss factor) / (1 - stray).
    stray, _, _ = stray_support_rate(gt_sorted, detections, proposals, config, attributes,
                                     detection_pairs, proposal_pairs)
    factor = np.where(supported & ~spurious & (leading | trailing),
                      (1.0 - miss) / stray, factor / (1.0 - stray))
    log_chance = np.zeros(len(gt_sorted))
    end_score = np.zeros(len(gt_sorted))
    in_run = distance > 0
    rows = np.flatnonzero(in_run)
    if len(rows):
        order = rows[np.lexsort((distance[rows], group_key[rows]))]
        logs = np.cumsum(np.log(factor[order]))
        starts = np.r_[True, group_key[order][1:] != group_key[order][:-1]]
        base = np.maximum.accumulate(np.where(starts, np.arange(len(order)), 0))
        offset = np.r_[0.0, logs][base]
        log_chance[order] = logs - offset
        end_score[order] = end_run_posterior(log_chance[order], starts, config)
    chance = np.exp(log_chance)
    # A spurious track: the likelihood ratio of its whole support pattern, real against empty.
    # Real, the detector is the two-state one of the end runs (a first box missed with its miss
    # probability; then a miss follows a supported box at the onset rate and a miss at the
    # persistence); empty, each box is supported at the stray rate, independently.
    track_chance = np.exp(np.minimum(_track_log_ratio(
        ident, supported, miss, first_miss, np.maximum(miss, persistence), stray), 50.0))
    chance = np.where(spurious, track_chance, chance)

    prior = np.where(spurious, config.prior_spurious, config.prior_end_error)
    score = np.where(spurious, prior / (prior + (1.0 - prior) * chance), end_score)
    score = np.where(out_of_view & (leading | trailing), np.maximum(score, 0.95), score)

    kind = np.where(spurious, "spurious", np.where(leading | trailing, "out_of_span", ""))
    keep = (kind != "") & ~(spurious & supported) & (score >= config.min_removal_score)
    _, group = np.unique(group_key, return_inverse=True)
    kept = np.flatnonzero(keep)
    evidence = evidence_strings({
        "detection_iou": det_iou[kept], "detection_score": det_score[kept],
        "supported": supported[kept], "track_length": track_length[kept].astype(np.int64),
        "support_fraction": support_fraction[kept],
        "distance_to_support": distance[kept].astype(np.int64),
        "mostly_outside_image": outside[kept], "miss_probability": miss[kept],
        "chance_if_real": chance[kept], "visibility_class": classes[kept],
        "track_miss_rate": rate[kept], "miss_persistence": persistence[kept],
        "sequence_miss_rate": np.full(len(kept), sequence_rate),
        "stray_support_rate": stray[kept],
    })
    category = (gt_sorted["category"].to_numpy(dtype=np.int64) if "category" in gt_sorted
                else np.full(len(gt_sorted), -1, dtype=np.int64))
    result = pd.DataFrame({
        "frame": frame[kept], "kind": kind[kept], "left": boxes[kept, 0], "top": boxes[kept, 1],
        "width": boxes[kept, 2], "height": boxes[kept, 3], "gt_id": ident[kept],
        "proposal_id": np.full(len(kept), -1, dtype=np.int64), "group": group[kept],
        "score": np.clip(score[kept], 0.0, 1.0), "category": category[kept],
        "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result
