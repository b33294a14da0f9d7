"""The ``missing`` and ``gap`` rule (:func:`find_missing`, :func:`missing_candidates`):
proposal stretches that no GT box covers.

Every such stretch is a candidate with a score and evidence; the only ones never considered
are UAVDT's conventions (boxes in ignore regions, boxes mostly outside the image, boxes the
whole file annotates). A stretch's score (``score`` in [0, 1], how sure the rule is that it is
a real error) is P(real | its features):

- **fitted** (``scorer = "fitted"``, and ``"pooled"`` here: a fit pooled over the sequences of
  a dataset is the scan's, :func:`uavdt_refine.scan.pooled_scores`, from the
  :class:`StretchRows` this rule returns): learnt from the sequence under review by
  positive-unlabelled learning (:mod:`uavdt_refine.rules.pu_scorer`). The positives are
  stretches of proposal rows linked to GT tracks (the annotated objects as this detector and
  tracker see them), cut to the candidates' lengths; the candidates are unlabelled. The
  features (``STRETCH_FEATURES``) ask whether a stretch looks to this detector like the
  annotated objects do: score for its size, hit rate, jitter, keeping still with the scene,
  size, appearing or vanishing in mid-view. Cross-fitted over the proposal tracks, so no
  stretch is scored by a model that saw it.
- **prior** (where a sequence has fewer than ``scorer_min_gt_tracks`` GT tracks or
  ``scorer_min_positive_stretches`` positive stretches, or ``scorer = "prior"``; no weights
  fitted anywhere): the log likelihood ratio of the stretch's support, detections and their
  scores, under "a real object as this detector sees the annotated ones" against "no visible
  object, only the support a box gets where no object is" (the stray rate of
  :mod:`uavdt_refine.rules.support`), with the prior share ``prior_real_share``
  (:func:`prior_logit`).

Either way, documented prior factors move the logit: an unlinked stretch of the tracker's
predictions alone (``unbacked_stretch_logit``), a gap beside a box the annotators marked
largely occluded (``hidden_border_weight`` without images; with images learnt from the
sequence's annotation, :func:`uavdt_refine.rules.holes.hidden_border_logit`), and, box by
box, a box of a gap or extension reaching the image edge (a factor on the probability, the
share of the tracker's rows at the edge on annotated objects that the annotation holds over
that share inside, :func:`learnt_border_share`: a real object there is still no annotation
error where the convention leaves it out).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import (
    BoxPairs,
    at_image_edge,
    best_overlap,
    boxes_of,
    iou_matrix_pairs,
    marked_neighbours,
)
from uavdt_refine.rules.config import WHOLE_TRACK_FEATURES, RulesConfig
from uavdt_refine.rules.features import (
    IMAGE_STRETCH_FEATURES,
    DetectorProfile,
    detector_profile,
    filled_image_features,
    hidden_border,
    outside_fraction,
    stretch_ends_in_view,
    stretch_image_features,
    whole_track_features,
)
from uavdt_refine.rules.holes import hidden_border_logit
from uavdt_refine.rules.pu_scorer import cross_fitted_probabilities
from uavdt_refine.rules.rows import empty_rows, evidence_strings
from uavdt_refine.rules.scoring import sigmoid
from uavdt_refine.rules.support import StrayProbes, stray_probes


def _boundary_offsets(track: np.ndarray, linked: np.ndarray, offsets: np.ndarray,
                      rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The proposal-to-GT offset to carry from each linked row into a stretch after it (the
    mean over it and up to ``rows - 1`` linked rows before it, same track) and into a stretch
    before it (it and the ones after). One row's offset carries that frame's detector jitter;
    a few rows' mean carries how the annotators drew the object. ``track`` is sorted, rows of
    a track in frame order; ``offsets`` holds one row per linked row."""
    before = np.zeros((len(track), 4))
    after = np.zeros((len(track), 4))
    positions = np.flatnonzero(linked)
    if len(positions) == 0:
        return before, after
    owner = track[positions]
    rank = np.arange(len(positions))
    first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    last = np.r_[first[1:] - 1, len(positions) - 1]
    counts = last - first + 1
    track_first = np.repeat(first, counts)
    track_last = np.repeat(last, counts)
    total = np.vstack([np.zeros((1, 4)), np.cumsum(offsets, axis=0)])
    low = np.maximum(rank - rows + 1, track_first)
    high = np.minimum(rank + rows - 1, track_last)
    before[positions] = (total[rank + 1] - total[low]) / (rank + 1 - low)[:, None]
    after[positions] = (total[high + 1] - total[rank]) / (high + 1 - rank)[:, None]
    return before, after


def find_missing(gt: pd.DataFrame, proposals: pd.DataFrame, ignore: pd.DataFrame | None,
                 config: RulesConfig, detections: pd.DataFrame | None = None,
                 also_annotated: pd.DataFrame | None = None,
                 profile: DetectorProfile | None = None, scene=None,
                 images_used: bool = False, pairs: BoxPairs | None = None,
                 attributes: pd.DataFrame | None = None) -> pd.DataFrame:
    """Missing and gap flag rows (without flag_id / sequence), groups numbered from 0: the
    rows of :func:`missing_candidates` scoring at least ``min_missing_score``."""
    return missing_candidates(gt, proposals, ignore, config, detections, also_annotated,
                              profile, scene, images_used, pairs, attributes)[0]


def missing_candidates(gt: pd.DataFrame, proposals: pd.DataFrame, ignore: pd.DataFrame | None,
                       config: RulesConfig, detections: pd.DataFrame | None = None,
                       also_annotated: pd.DataFrame | None = None,
                       profile: DetectorProfile | None = None, scene=None,
                       images_used: bool = False, pairs: BoxPairs | None = None,
                       attributes: pd.DataFrame | None = None,
                       pool: list | None = None, defer_fit: bool = False,
                       image_of=None, probes: StrayProbes | None = None
                       ) -> tuple[pd.DataFrame, dict]:
    """Missing and gap flag rows scoring at least ``min_missing_score`` (0 keeps every
    candidate), and which model scored them (``{"scorer": "fitted" | "prior", "gt_tracks",
    "candidate_stretches", "positive_stretches", ...}``, with a ``reason`` for the prior).

    Every proposal stretch that no GT box covers is a candidate, except by UAVDT's
    conventions: boxes at least ``ignore_overlap`` inside an ignore region, boxes mostly
    outside the image, and boxes that ``also_annotated`` covers. ``detections`` (the table the
    proposals were built from; needed for the jitter cue, via the proposals'
    ``detection_index``) and ``profile`` feed the score. ``also_annotated``: boxes annotated
    elsewhere that the checked GT leaves out on purpose (e.g. the partly out-of-view boxes of
    ``SEQ_gt_whole.txt`` that ``SEQ_gt.txt`` omits). ``pairs``: ``BoxPairs.of(gt, proposals
    sorted by (track_id, frame))``, if known. ``attributes``: the whole file's occlusion levels
    (:func:`hidden_border`), if known. ``pool``: a list to which the sequence's
    :class:`StretchRows` are appended (what a fit pooled over sequences needs to score the
    returned rows again), where the sequence has enough annotated tracks and positive
    stretches to learn from and ``scorer`` is not ``prior``. ``defer_fit`` (with ``pool``):
    leave such a sequence's own fit to the caller, who fits pooled over the dataset (or, where
    it cannot pool, with :func:`own_fit`); its rows carry the prior model's scores meanwhile
    and its scorer says ``"deferred": true``. ``image_of(frame)``: the sequence's frames (BGR,
    None where unreadable), for the learnt scorer's image features
    (:func:`stretch_image_features`). ``probes``: the sequence's
    :func:`uavdt_refine.rules.support.stray_probes` (the prior model's stray support rate), if
    known.
    """
    no_scorer = {"scorer": "prior", "gt_tracks": int(gt["id"].nunique()),
                 "candidate_stretches": 0, "positive_stretches": 0,
                 "reason": "no candidate stretches"}
    if len(proposals) == 0:
        return empty_rows(), no_scorer
    if profile is None:
        profile = detector_profile(gt, detections if detections is not None else gt.iloc[:0],
                                   config)
    props = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    frame = props["frame"].to_numpy(dtype=np.int64)
    track = props["track_id"].to_numpy(dtype=np.int64)
    boxes = boxes_of(props)
    detected = props["detected"].to_numpy(dtype=bool)
    det_score = props["score"].to_numpy(dtype=np.float64)
    gt_frame = gt["frame"].to_numpy(dtype=np.int64)
    gt_ids = gt["id"].to_numpy(dtype=np.int64)
    gt_boxes = boxes_of(gt)

    pairs = pairs if pairs is not None else BoxPairs.of(gt, props)
    iou, gt_row = pairs.best_of_b
    attached_id = np.full(len(props), -1, dtype=np.int64)
    covered, best_held = _gt_coverage(pairs, gt_row, boxes, config)
    linked_rows = (iou >= config.attach_iou) & (gt_row >= 0) & ~best_held
    attached_id[linked_rows] = gt_ids[gt_row[linked_rows]]
    in_ignore = np.zeros(len(props), dtype=bool)
    if ignore is not None and len(ignore):
        # Inside a GT track's hole too: 25 of the 117 holes in the tracks of the real UAVDT GT
        # pass through an ignore region (which holds 0.35% of the boxes); annotators stop
        # there on purpose.
        ioa, _ = best_overlap(frame, boxes, ignore["frame"].to_numpy(), boxes_of(ignore), "ioa")
        in_ignore = ioa >= config.ignore_overlap
    if also_annotated is not None and len(also_annotated):
        other, _ = best_overlap(frame, boxes, also_annotated["frame"].to_numpy(),
                                boxes_of(also_annotated))
        in_ignore |= other >= config.cover_iou
    outside = outside_fraction(boxes, config.image_width, config.image_height)
    candidate = ~covered & ~in_ignore & (outside < 0.5)

    linked = attached_id >= 0
    before, after = marked_neighbours(linked, track)

    rows = np.flatnonzero(candidate)
    if len(rows) == 0:
        return empty_rows(), no_scorer
    # Runs of consecutive candidate rows of one track.
    new_run = np.ones(len(rows), dtype=bool)
    new_run[1:] = (rows[1:] != rows[:-1] + 1) | (track[rows[1:]] != track[rows[:-1]])
    run = np.cumsum(new_run) - 1
    run_first = rows[new_run]
    run_last = rows[np.append(np.flatnonzero(new_run)[1:] - 1, len(rows) - 1)]
    run_before = before[run_first]
    run_after = after[run_last]
    before_id = np.where(run_before >= 0, attached_id[np.maximum(run_before, 0)], -1)
    after_id = np.where(run_after >= 0, attached_id[np.maximum(run_after, 0)], -1)

    # A GT track can only have lost a stretch if it has no box in any frame of the stretch.
    gt_keys = np.unique(gt_ids * 1_000_000 + gt_frame)

    def absent_throughout(candidate_id: np.ndarray) -> np.ndarray:
        per_row = candidate_id[run]
        present = np.isin(per_row * 1_000_000 + frame[rows], gt_keys) & (per_row >= 0)
        return (candidate_id >= 0) & (np.bincount(run, present, minlength=len(run_first)) == 0)

    before_ok = absent_throughout(before_id)
    after_ok = absent_throughout(after_id)
    is_gap = before_ok & after_ok & (before_id == after_id)
    # The nearer side wins for an extension; a gap uses both.
    use_before = before_ok & (~after_ok | (frame[run_first] - frame[np.maximum(run_before, 0)]
                                          <= frame[np.maximum(run_after, 0)] - frame[run_last]))
    link_id = np.where(is_gap | use_before, before_id, np.where(after_ok, after_id, -1))

    # Box to add: the proposal box plus the proposal->GT offset at the boundary (interpolated
    # across a gap), so the added box matches how the annotators drew this object.
    offset_before, offset_after = _boundary_offsets(
        track, linked, gt_boxes[gt_row[linked]] - boxes[linked], config.offset_rows)
    run_of_row = run
    off_before = offset_before[np.maximum(run_before, 0)][run_of_row]
    off_after = offset_after[np.maximum(run_after, 0)][run_of_row]
    f_before = frame[np.maximum(run_before, 0)][run_of_row].astype(np.float64)
    f_after = frame[np.maximum(run_after, 0)][run_of_row].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((frame[rows] - f_before) / np.maximum(f_after - f_before, 1), 0, 1)[:, None]
    row_gap = is_gap[run_of_row][:, None]
    row_before = use_before[run_of_row][:, None]
    row_after = (~use_before & after_ok)[run_of_row][:, None]
    row_offset = np.where(row_gap, off_before * (1 - t) + off_after * t,
                          np.where(row_before, off_before, np.where(row_after, off_after, 0.0)))
    out_boxes = boxes[rows] + row_offset
    out_boxes[:, 2:] = np.maximum(out_boxes[:, 2:], 1.0)

    # Every candidate stretch gets a score; only the final floor removes flags.
    backed = detected.copy()
    if "image_matched" in props:
        backed |= props["image_matched"].to_numpy(dtype=bool)
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3], 1.0))
    track_length_all = np.bincount(track - track.min()).astype(np.float64)
    track_hits_all = np.bincount(track - track.min(), detected).astype(np.float64)
    inside = _inside_other_annotation(pairs, boxes, gt_boxes, gt_ids, attached_id)
    relative_size = _size_relative_to_annotated(size, props["category"].to_numpy(np.int64),
                                                linked)
    context = _StretchContext(frame, track, boxes, size, detected, det_score, backed,
                              track_length_all, track_hits_all, inside, relative_size, gt,
                              gt_boxes, props, detections, profile, config, scene, images_used)
    stats = context.stats(run, rows)
    run_length, run_hit_rate, run_mean_score = (stats.length, stats.hit_rate,
                                                 stats.mean_score)
    track_length, track_hit_rate = stats.track_length, stats.track_hit_rate
    features = stats.features
    hidden = np.zeros(len(run_first), dtype=bool)
    gaps = np.flatnonzero(is_gap)
    hidden[gaps] = hidden_border(gt, attributes, gt_row[run_before[gaps]],
                                 gt_row[run_after[gaps]])
    hidden_logit = hidden * (hidden_border_logit(gt, attributes) if images_used
                             else config.hidden_border_weight)
    extension = (link_id >= 0) & ~is_gap
    unlinked = link_id < 0
    unbacked = unlinked & (stats.backed_fraction == 0)

    positive_run, positive_rows = _positive_stretches(track, attached_id, linked, run_length,
                                                      config)
    scorer = _choose_scorer(config, gt_ids, int(positive_run.max(initial=-1)) + 1,
                            len(run_first), track[run_first])
    # Enough to learn from, pooled with other sequences (which need no candidates here).
    poolable = (config.scorer != "prior" and scorer["gt_tracks"] >= config.scorer_min_gt_tracks
                and scorer["positive_stretches"] >= config.scorer_min_positive_stretches)
    # Too little to learn from: its stretches, for the model learnt on the rest of a dataset.
    featured = poolable or (config.scorer == "pooled" and pool is not None)
    positive = context.stats(positive_run, positive_rows) if featured else None
    rows_out = None
    if featured:
        # Each positive stretch's first row (none where the sequence has no positives).
        positive_first = positive_rows[np.r_[True, positive_run[1:] != positive_run[:-1]][
            :len(positive_rows)]]
        length_cap = _typical_linked_length(track, attached_id, linked)
        looks = (None, None) if image_of is None else filled_image_features(
            stretch_image_features(run, rows, frame, boxes, image_of, scene),
            stretch_image_features(positive_run, positive_rows, frame, boxes, image_of, scene))
        candidate_matrix = stretch_feature_matrix(stats, images_used, length_cap,
                                                  image_features=looks[0])
        positive_matrix = stretch_feature_matrix(
            positive, images_used, length_cap,
            _annotated_ends_in_view(gt, gt_boxes, attached_id[positive_first], config), looks[1])
        rows_out = StretchRows(
            positive_matrix, positive.length, candidate_matrix, run_length,
            track[positive_first], track[run_first],
            np.where(unbacked, config.unbacked_stretch_logit, 0.0) + hidden_logit,
            np.zeros(0, np.int64), np.zeros(0), images_used, poolable)
    deferred = scorer["scorer"] == "fitted" and defer_fit and pool is not None
    if deferred:
        scorer["deferred"] = True
    elif scorer["scorer"] == "fitted":
        probability, fit = own_fit(rows_out, config)
        if fit is None:
            scorer.update(scorer="prior", reason=probability)
        else:
            scorer.update(folds=fit.folds, c=[round(value, 4) for value in fit.c])
    if scorer["scorer"] == "fitted" and not deferred:
        clipped = np.clip(probability, 1e-4, 1 - 1e-4)
        run_logit = np.log(clipped / (1 - clipped))
    else:
        if probes is None:
            gt_sorted = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
            probes = stray_probes(gt_sorted, props.iloc[:0] if detections is None
                                  else detections, props, config, attributes,
                                  proposal_pairs=pairs)
        _, stray_rate = probes.rates(config.stray_support_prior, config.prior_weight,
                                     config.prior_weight)
        evidence = ScoreEvidence.of(gt, detections, config)
        # Per proposal track, the bins of its detected rows on no annotated box.
        bins = len(evidence.overall)
        nothing = detected & (iou <= 0.0)
        track_index = track - track.min()
        own = np.zeros((int(track_index.max()) + 1, bins))
        np.add.at(own, (track_index[nothing], ScoreEvidence.bin_of(det_score[nothing], bins)),
                  1.0)
        row_score_ratio = evidence.log_ratio(det_score[rows], own[track_index[rows]])
        run_logit = prior_logit(config, stats, run, detected[rows], row_score_ratio, unlinked,
                                profile, stray_rate)
    # Documented prior factors, whichever model scored the stretch: an unlinked stretch of the
    # tracker's predictions alone, and a gap beside a box the annotators marked hidden.
    run_offset = np.where(unbacked, config.unbacked_stretch_logit, 0.0) + hidden_logit
    run_logit = run_logit + run_offset
    row_logit = run_logit[run]
    at_border = np.zeros(len(rows), dtype=bool)
    border_share = 1.0
    if config.border_margin >= 0:
        edge = (config.border_margin, config.image_width, config.image_height)
        followed = np.zeros(len(props), dtype=bool)
        followed[rows[(link_id >= 0)[run]]] = True
        border_share = learnt_border_share(
            at_image_edge(boxes, *edge), linked & ~in_ignore & (outside < 0.5), followed)
        at_border = at_image_edge(out_boxes, *edge) & (extension | is_gap)[run]
    scorer["border_box_share"] = round(border_share, 4)
    # A real object's box at the edge is still no annotation error where the convention leaves
    # it out: the score is P(real) x the share of such boxes the annotation holds.
    row_factor = np.where(at_border, border_share, 1.0)
    row_score = sigmoid(row_logit) * row_factor
    kinds = np.where(is_gap, "gap", "missing")
    kept = np.flatnonzero(row_score >= config.min_missing_score)
    if rows_out is not None and pool is not None:
        pool.append(dataclasses.replace(rows_out, row_run=run[kept], row_factor=row_factor[kept]))
    kept_run = run[kept]
    kept_rows = rows[kept]
    row_detected = detected[rows]
    evidence = evidence_strings({
        "detected": row_detected[kept],
        "detection_score": np.where(row_detected[kept], det_score[kept_rows], 0.0),
        "iou_nearest_gt": iou[kept_rows], "run_length": run_length[kept_run].astype(np.int64),
        "run_hit_rate": run_hit_rate[kept_run], "run_mean_score": run_mean_score[kept_run],
        "track_length": track_length[kept_run].astype(np.int64),
        "track_hit_rate": track_hit_rate[kept_run],
        "linked_gt_id": link_id[kept_run], "hidden_border": hidden[kept_run],
        "backed_fraction": stats.backed_fraction[kept_run], "at_border": at_border[kept],
        "scorer": np.full(len(kept), scorer["scorer"]),
        **{name: features[kept_run, column] for column, name in enumerate(WHOLE_TRACK_FEATURES)
           if name not in ("bias", "mean_score")},
    })
    result = pd.DataFrame({
        "frame": frame[kept_rows], "kind": kinds[kept_run],
        "left": out_boxes[kept, 0], "top": out_boxes[kept, 1],
        "width": out_boxes[kept, 2], "height": out_boxes[kept, 3],
        "gt_id": link_id[kept_run], "proposal_id": track[kept_rows], "group": kept_run,
        "score": row_score[kept],
        "category": props["category"].to_numpy(dtype=np.int64)[kept_rows],
        "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result, scorer


@dataclass(frozen=True)
class StretchRows:
    """What a scorer fitted over many sequences needs from one (:mod:`uavdt_refine.scan`):
    the learnt scorer's feature rows (``STRETCH_FEATURES``) and box counts of its positive and
    its candidate stretches, the proposal track each comes from (``*_group``: the folds of a
    fit over this sequence alone, :func:`own_fit`), and how a candidate stretch's P(real)
    becomes its rows' scores:
    the prior factors' logit per stretch (``run_offset``: unbacked, hidden border) and, per
    returned flag row (in order), its stretch and its probability factor (``row_factor``:
    the border share or 1). ``row_score`` is the score of :func:`missing_candidates`, given
    a P(real) per stretch. ``poolable``: the sequence has enough annotated tracks and positive
    stretches to learn from (else its candidates are scored by a model learnt on other
    sequences, which its positives do not join)."""

    positive: np.ndarray
    positive_weight: np.ndarray
    candidate: np.ndarray
    candidate_weight: np.ndarray
    positive_group: np.ndarray
    candidate_group: np.ndarray
    run_offset: np.ndarray
    row_run: np.ndarray
    row_factor: np.ndarray
    images_used: bool
    poolable: bool = True

    def row_score(self, probability: np.ndarray) -> np.ndarray:
        clipped = np.clip(np.asarray(probability, dtype=np.float64), 1e-4, 1 - 1e-4)
        run_logit = np.log(clipped / (1 - clipped)) + self.run_offset
        return sigmoid(run_logit[self.row_run]) * self.row_factor


def own_fit(stretches: StretchRows, config: RulesConfig):
    """P(real) per candidate stretch of one sequence from its own positive-unlabelled fit,
    cross-fitted over its proposal tracks (``scorer_folds`` folds), and the fit's
    :class:`~uavdt_refine.rules.pu_scorer.CrossFit`; (the reason, None) where it cannot fit."""
    try:
        return cross_fitted_probabilities(
            stretches.positive, stretches.candidate, stretches.positive_group,
            stretches.candidate_group, config.scorer_folds, config.scorer_regularisation,
            config.scorer_random_state, stretches.positive_weight, stretches.candidate_weight)
    except ValueError as error:
        return str(error), None


@dataclass(frozen=True)
class StretchStats:
    """Per stretch of proposal rows: its length, detector hit rate, mean detection score,
    share of rows backed by a detection or a template match, its proposal's length and hit
    rate elsewhere (and how far the stretch's falls below it), median size, mean score less
    the score the detector gives annotated objects of that size, the share of its boxes more
    than half inside another GT track's box, its median log size relative to the annotated
    objects of its category (see ``STRETCH_FEATURES``), and the ``WHOLE_TRACK_FEATURES``
    matrix."""

    length: np.ndarray
    hit_rate: np.ndarray
    mean_score: np.ndarray
    backed_fraction: np.ndarray
    size: np.ndarray
    track_length: np.ndarray
    track_hit_rate: np.ndarray
    hit_rate_drop: np.ndarray
    score_excess: np.ndarray
    inside_annotated: np.ndarray
    relative_size: np.ndarray
    features: np.ndarray


@dataclass(frozen=True)
class _StretchContext:
    """The per-row tables of one sequence's proposals (sorted by track, frame) from which any
    set of stretches' :class:`StretchStats` is computed, candidates and positives alike."""

    frame: np.ndarray
    track: np.ndarray
    boxes: np.ndarray
    size: np.ndarray
    detected: np.ndarray
    det_score: np.ndarray
    backed: np.ndarray
    track_length: np.ndarray
    track_hits: np.ndarray
    inside: np.ndarray
    relative_size: np.ndarray
    gt: pd.DataFrame
    gt_boxes: np.ndarray
    props: pd.DataFrame
    detections: pd.DataFrame | None
    profile: DetectorProfile
    config: RulesConfig
    scene: object
    images_used: bool

    def stats(self, run: np.ndarray, rows: np.ndarray) -> StretchStats:
        """``run``: per row of ``rows`` (proposal rows, sorted by run then frame) its stretch
        (0 .. n-1)."""
        length = np.bincount(run).astype(np.float64)
        count = len(length)
        row_detected = self.detected[rows]
        hits = np.bincount(run, row_detected, minlength=count).astype(np.float64)
        hit_rate = hits / np.maximum(length, 1)
        mean_score = (np.bincount(run, np.where(row_detected, self.det_score[rows], 0.0),
                                  minlength=count) / np.maximum(hits, 1))
        backed_fraction = np.bincount(run, self.backed[rows], minlength=count) / np.maximum(
            length, 1)
        run_size = pd.Series(self.size[rows]).groupby(run).median().to_numpy()
        relative_size = pd.Series(self.relative_size[rows]).groupby(run).median().to_numpy()
        inside_annotated = np.bincount(run, self.inside[rows] > 0.5, minlength=count) / (
            np.maximum(length, 1))
        first = rows[np.r_[True, run[1:] != run[:-1]]] if len(rows) else rows
        owner = self.track[first] - self.track.min()
        track_length = self.track_length[owner]
        elsewhere = track_length - length
        track_hit_rate = np.where(elsewhere > 0, (self.track_hits[owner] - hits)
                                  / np.maximum(elsewhere, 1), hit_rate)
        features = whole_track_features(
            run, rows, self.frame, self.track, self.boxes, self.size, self.detected, length,
            hit_rate, mean_score, run_size, self.gt, self.gt_boxes, self.props, self.detections,
            self.profile, self.config, self.scene, self.images_used, ends_in_motion=True)
        return StretchStats(length, hit_rate, mean_score, backed_fraction, run_size,
                            track_length, track_hit_rate,
                            np.maximum(track_hit_rate - hit_rate, 0.0),
                            mean_score - self.profile.expected_score(run_size),
                            inside_annotated, relative_size, features)


STRETCH_FEATURES = ("log_length", "static_fraction", "score_residual", "hit_rate_residual",
                    "log_jitter_ratio", "size_outlier", "mean_score", "ends_in_view",
                    "still_but_travels", "hit_rate", "backed_fraction", "hit_rate_drop",
                    "log_size", "score_excess", "inside_annotated", "relative_size",
                    *IMAGE_STRETCH_FEATURES)
"""The features of the learnt stretch scorer: ``WHOLE_TRACK_FEATURES`` but the bias and
``static_unlike_annotated`` (the scorer learns how often this sequence's annotated vehicles
keep still), and the stretch's hit rate, share of backed rows, hit-rate drop below its
proposal's elsewhere, log median size and mean score less the score the detector gives
annotated objects of its size, the share of its boxes lying more than half inside a box of
another GT track of the frame (a second box on an annotated vehicle) and its median log size
less that of the proposal rows on GT tracks of its category (sizes relative to this
sequence's annotated objects, so sequences filmed from other heights pool). A stretch's
length counts up to the typical length of its sequence's linked runs, and the positives carry
their GT track's ends in mid-view (they are pieces of annotated objects; see
:func:`stretch_feature_matrix`). ``still_but_travels`` only with images (without them the
scene motion is read off the GT under review and cannot tell a creep from its own drift);
last, with frames, the stretch's ``IMAGE_STRETCH_FEATURES``
(:func:`uavdt_refine.rules.features.stretch_image_features`, measured alike on positives and
candidates; 0 without frames)."""


def stretch_feature_matrix(stats: StretchStats, images_used: bool,
                           length_cap: float = np.inf,
                           ends_in_view: np.ndarray | None = None,
                           image_features: np.ndarray | None = None) -> np.ndarray:
    """(stretches, len(STRETCH_FEATURES)) matrix of the learnt scorer's features.
    ``length_cap``: lengths beyond it count as it (:func:`_typical_linked_length`);
    ``ends_in_view``: the column to use instead of the stretches' own ends (for the positives,
    :func:`_annotated_ends_in_view`); ``image_features``: the stretches'
    :func:`stretch_image_features` (zeros if None)."""
    column = {name: stats.features[:, index] for index, name in enumerate(WHOLE_TRACK_FEATURES)}
    return np.column_stack([
        np.log10(np.clip(stats.length, 1, max(length_cap, 1))), column["static_fraction"],
        column["score_residual"],
        column["hit_rate_residual"], column["log_jitter_ratio"], column["size_outlier"],
        column["mean_score"], column["ends_in_view"] if ends_in_view is None else ends_in_view,
        column["still_but_travels"] if images_used else np.zeros(len(stats.length)),
        stats.hit_rate, stats.backed_fraction, stats.hit_rate_drop,
        np.log(np.maximum(stats.size, 1.0)), stats.score_excess, stats.inside_annotated,
        stats.relative_size,
        np.zeros((len(stats.length), len(IMAGE_STRETCH_FEATURES))) if image_features is None
        else image_features,
    ]) if len(stats.length) else np.zeros((0, len(STRETCH_FEATURES)))


def _typical_linked_length(track: np.ndarray, attached_id: np.ndarray, linked: np.ndarray
                           ) -> float:
    """The median length of the runs of proposal rows linked to one GT track: the positives
    are pieces of such runs, so a candidate stretch longer than that has few positives of its
    length to be compared with, and the learnt scorer reads its length as that."""
    rows = np.flatnonzero(linked)
    if len(rows) == 0:
        return np.inf
    new_link = np.r_[True, (rows[1:] != rows[:-1] + 1) | (track[rows[1:]] != track[rows[:-1]])
                     | (attached_id[rows[1:]] != attached_id[rows[:-1]])]
    return float(np.median(np.diff(np.r_[np.flatnonzero(new_link), len(rows)])))


def _annotated_ends_in_view(gt: pd.DataFrame, gt_boxes: np.ndarray, gt_id: np.ndarray,
                            config: RulesConfig) -> np.ndarray:
    """Per positive stretch (``gt_id``: the GT track it is a piece of), the share of that
    track's two ends that lie in mid-view (:func:`stretch_ends_in_view` over the GT tracks):
    a positive is a piece of an annotated object, a candidate a whole stretch with its own
    ends, so the positives carry their object's ends, whether an annotated object appears or
    vanishes in mid-view."""
    order = np.lexsort((gt["frame"].to_numpy(), gt["id"].to_numpy()))
    ids = gt["id"].to_numpy(dtype=np.int64)[order]
    unique, track_index = np.unique(ids, return_inverse=True)
    ends = stretch_ends_in_view(track_index, np.arange(len(order)),
                                gt["frame"].to_numpy(dtype=np.int64)[order], ids,
                                gt_boxes[order], gt, config)
    position = np.clip(np.searchsorted(unique, gt_id), 0, max(len(unique) - 1, 0))
    return np.where(unique[position] == gt_id, ends[position], 0.0) if len(unique) else (
        np.zeros(len(gt_id)))


def _inside_other_annotation(pairs: BoxPairs, boxes: np.ndarray, gt_boxes: np.ndarray,
                             gt_ids: np.ndarray, attached_id: np.ndarray) -> np.ndarray:
    """Per proposal row: the largest share of its box's area inside one GT box of its frame
    that belongs to another track than the one the row is linked to (``attached_id``, -1: any
    track). A second detector box on an annotated vehicle (a cab, half a bus, a shifted copy)
    lies inside that vehicle's box; an unannotated vehicle rarely lies inside another's."""
    inside = np.zeros(len(boxes))
    other = gt_ids[pairs.a] != attached_id[pairs.b]
    a, b, iou = pairs.a[other], pairs.b[other], pairs.iou[other]
    if len(a) == 0:
        return inside
    area_a = gt_boxes[a, 2] * gt_boxes[a, 3]
    area_b = boxes[b, 2] * boxes[b, 3]
    # IoU = I / (A + B - I), so I = IoU (A + B) / (1 + IoU).
    share = np.where(area_b > 0, iou * (area_a + area_b) / (1 + iou) / np.maximum(area_b, 1e-9),
                     0.0)
    np.maximum.at(inside, b, np.clip(share, 0.0, 1.0))
    return inside


def _size_relative_to_annotated(size: np.ndarray, category: np.ndarray, linked: np.ndarray
                                ) -> np.ndarray:
    """Per proposal row: log of its size less the median log size of the proposal rows linked
    to GT tracks with its category (all linked rows where its category has none; 0 where no
    row is linked): how big it is next to the annotated objects of its kind in this sequence."""
    log_size = np.log(np.maximum(size, 1.0))
    if not linked.any():
        return np.zeros(len(size))
    reference = np.full(len(size), np.median(log_size[linked]))
    for value in np.unique(category[linked]):
        reference[category == value] = np.median(log_size[linked & (category == value)])
    return log_size - reference


def _positive_stretches(track: np.ndarray, attached_id: np.ndarray, linked: np.ndarray,
                        candidate_length: np.ndarray, config: RulesConfig
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The labelled stretches: runs of consecutive proposal rows linked to one GT track, cut
    into pieces whose lengths are drawn from the candidates' lengths (so that length does not
    tell the two apart by construction), at most ``scorer_max_positive_stretches`` of them
    (drawn at random, ``scorer_random_state``). Returns (run per row, rows), rows sorted by
    run then frame."""
    rows = np.flatnonzero(linked)
    if len(rows) == 0 or len(candidate_length) == 0:
        return np.zeros(0, np.int64), rows
    new_link = np.r_[True, (rows[1:] != rows[:-1] + 1) | (track[rows[1:]] != track[rows[:-1]])
                     | (attached_id[rows[1:]] != attached_id[rows[:-1]])]
    rng = np.random.default_rng(config.scorer_random_state)
    lengths = rng.choice(candidate_length.astype(np.int64), size=len(rows))
    # Cut points where the drawn lengths add up, and at every linked run's start.
    ends = np.cumsum(lengths)
    cut = new_link.copy()
    cut[ends[ends < len(rows)]] = True
    piece = np.cumsum(cut) - 1
    count = int(piece[-1]) + 1
    if count > config.scorer_max_positive_stretches:
        chosen = np.zeros(count, dtype=bool)
        chosen[rng.choice(count, config.scorer_max_positive_stretches, replace=False)] = True
        keep = chosen[piece]
        rows, piece = rows[keep], piece[keep]
        _, piece = np.unique(piece, return_inverse=True)
    return piece.astype(np.int64), rows


def _choose_scorer(config: RulesConfig, gt_ids: np.ndarray, positives: int,
                   candidates: int, candidate_tracks: np.ndarray) -> dict:
    """Which model scores this sequence's stretches, and why: the learnt one unless the
    settings ask for the prior or the sequence has too few annotated tracks to learn from."""
    tracks = int(len(np.unique(gt_ids)))
    report = {"scorer": "fitted", "gt_tracks": tracks, "candidate_stretches": int(candidates),
              "positive_stretches": int(positives)}
    if config.scorer == "prior":
        return {**report, "scorer": "prior", "reason": "rules.scorer = prior"}
    if tracks < config.scorer_min_gt_tracks:
        return {**report, "scorer": "prior",
                "reason": f"{tracks} GT tracks (< {config.scorer_min_gt_tracks})"}
    if positives < config.scorer_min_positive_stretches:
        return {**report, "scorer": "prior", "reason": f"{positives} positive stretches "
                f"(< {config.scorer_min_positive_stretches})"}
    if candidates < config.scorer_min_candidate_stretches or len(np.unique(candidate_tracks)) < 2:
        return {**report, "scorer": "prior", "reason": f"{candidates} candidate stretches "
                f"(< {config.scorer_min_candidate_stretches}) or all on one proposal"}
    return report


TRACKER_CONFIRM_HITS = 2
"""Detections SFTrack needs to confirm a track (:mod:`sftrack.track_table`): an unlinked
stretch has them because the tracker made it, so they are no evidence of an object."""


def prior_logit(config: RulesConfig, stats: StretchStats, run: np.ndarray,
                rows_detected: np.ndarray, rows_score_ratio: np.ndarray, unlinked: np.ndarray,
                profile: DetectorProfile, stray_rate: float) -> np.ndarray:
    """The prior model's logit per stretch (``run``: per candidate row its stretch), learnt
    from nothing but what the scan measures on the sequence itself, no annotation errors
    labelled anywhere: the log odds ``prior_real_share`` plus the log likelihood ratio of the
    stretch's support under two hypotheses,

    - *a real object as this detector sees the annotated ones*: each row detected with the
      detector's recall on annotated objects of the stretch's size
      (:meth:`DetectorProfile.expected_recall`), a detection's score as likely as among the
      detections on annotated boxes;
    - *no visible object* (a false source, the tracker coasting, or an object hidden behind
      something): each row supported with the stray support rate
      (:func:`uavdt_refine.rules.support.stray_support_rate`: how often a box where no object
      is gets a detection on this sequence's own ground), a score as likely as among the
      detections that overlap no annotated box;

    (``rows_score_ratio``: per row the log ratio of its detection's score under the two,
    :class:`ScoreEvidence`). Misses and scores come in bursts, so the rows are not
    independent: the log ratio counts as (1 - r) / (1 + r) of its sum, the effective share of
    independent rows of a chain with lag-one correlation r = ``prior_miss_persistence``. An
    unlinked stretch's first ``TRACKER_CONFIRM_HITS`` detections are what made the tracker
    start it, no evidence that an object is there: they are left out. Every kind of stretch
    (gap, extension, whole track) is judged alike."""
    recall = np.clip(profile.expected_recall(stats.size), stray_rate + 0.01, 0.99)
    hit_ratio = np.log(recall / stray_rate)
    miss_ratio = np.log((1 - recall) / (1 - stray_rate))
    count = len(stats.length)
    hits = np.bincount(run, rows_detected, minlength=count).astype(np.float64)
    misses = stats.length - hits
    score_sum = np.bincount(run, np.where(rows_detected, rows_score_ratio, 0.0), minlength=count)
    confirming = np.where(unlinked, np.minimum(hits, TRACKER_CONFIRM_HITS), 0.0)
    evidence = ((hits - confirming) * (hit_ratio + score_sum / np.maximum(hits, 1))
                + misses * miss_ratio)
    persistence = config.prior_miss_persistence
    share = config.prior_real_share
    return np.log(share / (1 - share)) + evidence * (1 - persistence) / (1 + persistence)


def learnt_border_share(edge: np.ndarray, annotated: np.ndarray, followed: np.ndarray
                        ) -> float:
    """The factor on a gap's or an extension's box at the image edge, learnt from the sequence
    under review: of the proposal rows that follow an annotated object (``annotated``: linked
    to its GT track; ``followed``: a candidate row of a gap in it or an extension of it), the
    share the GT annotates among those at the image edge (``edge``) over the share among the
    others (each count + 1/2 over rows + 1), at most 1. Where the annotation stops once an
    object is leaving the view, which a detection box clipped to the image cannot show, the
    tracker's rows at the edge are annotated less often than its rows inside, and this says
    how much less; the sequence's own missing boxes lower both shares alike."""
    def share(where: np.ndarray) -> float:
        return (float(np.sum(annotated & where)) + 0.5) / (
            float(np.sum((annotated | followed) & where)) + 1.0)

    return min(share(edge) / share(~edge), 1.0)


@dataclass(frozen=True)
class ScoreEvidence:
    """How likely a detection score is on an annotated object against on nothing, measured on
    one sequence's detections (:meth:`of`): a detection is on an annotated box where it
    overlaps one by ``support_iou``, on nothing where it overlaps none at all; scores in
    ``bins`` equal bins of [0, 1], each side's counts smoothed towards all detections' by
    ``prior_weight`` detections (a side with few detections says little)."""

    on_object: np.ndarray
    on_nothing: np.ndarray
    overall: np.ndarray
    weight: float

    @staticmethod
    def bin_of(score: np.ndarray, bins: int) -> np.ndarray:
        return np.clip((np.asarray(score, dtype=np.float64) * bins).astype(np.int64), 0,
                       bins - 1)

    @classmethod
    def of(cls, gt: pd.DataFrame, detections: pd.DataFrame | None, config: RulesConfig,
           bins: int = 10) -> ScoreEvidence:
        if detections is None or len(detections) == 0 or len(gt) == 0:
            empty = np.zeros(bins)
            return cls(empty, empty, np.full(bins, 1.0 / bins), config.prior_weight)
        scores = detections["score"].to_numpy(dtype=np.float64)
        overlap, _ = best_overlap(detections["frame"].to_numpy(dtype=np.int64),
                                  boxes_of(detections), gt["frame"].to_numpy(dtype=np.int64),
                                  boxes_of(gt))
        which = cls.bin_of(scores, bins)
        return cls(np.bincount(which[overlap >= config.support_iou], minlength=bins),
                   np.bincount(which[overlap <= 0.0], minlength=bins),
                   np.bincount(which, minlength=bins) / len(scores), config.prior_weight)

    def log_ratio(self, score: np.ndarray, own_nothing: np.ndarray | None = None) -> np.ndarray:
        """Per score: log P(score | on an object) / P(score | on nothing). ``own_nothing``:
        per score, the on-nothing counts (bins) of the detections of its own stretch's
        proposal, left out (an unannotated object's own detections are on nothing and must not
        make its scores look like stray ones). 0 where either side has no detection."""
        which = self.bin_of(score, len(self.overall))
        if self.on_object.sum() == 0 or self.on_nothing.sum() == 0:
            return np.zeros(len(which))
        nothing = np.broadcast_to(self.on_nothing, (len(which), len(self.overall)))
        if own_nothing is not None:
            nothing = np.maximum(nothing - own_nothing, 0)
        smooth = self.weight * self.overall
        p_object = (self.on_object[which] + smooth[which]) / (self.on_object.sum() + self.weight)
        rows = np.arange(len(which))
        p_nothing = (nothing[rows, which] + smooth[which]) / (nothing.sum(axis=1) + self.weight)
        return np.log(np.maximum(p_object, 1e-9) / np.maximum(p_nothing, 1e-9))


def _gt_coverage(pairs: BoxPairs, gt_row: np.ndarray, boxes: np.ndarray, config: RulesConfig
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per proposal row (``pairs``: ``BoxPairs.of(gt, proposals)``; ``gt_row``: each row's
    best-overlapping GT row, ``pairs.best_of_b``; ``boxes``: the proposals' boxes): whether a
    GT box covers it (``cover_iou``) that no other, distinct proposal box holds, and whether its
    best-overlapping GT box is so held (then it may not link to that track either).

    A GT box is held by another proposal box when that box overlaps it by ``attach_iou`` and
    more than this one does, and overlaps this one by less than ``attach_iou`` (see
    ``RulesConfig.cover_iou``)."""
    close = pairs.iou >= config.cover_iou
    gt_of, row, iou = pairs.a[close], pairs.b[close], pairs.iou[close]
    holder_iou, holder = pairs.best_of_a
    holder_iou, holder = holder_iou[gt_of], holder[gt_of]
    held = ((holder != row) & (holder_iou >= config.attach_iou) & (holder_iou > iou)
            & (iou_matrix_pairs(boxes[row], boxes[np.maximum(holder, 0)]) < config.attach_iou))
    covered = np.zeros(len(boxes), dtype=bool)
    covered[row[~held]] = True
    best_held = np.zeros(len(boxes), dtype=bool)
    best_held[row[held & (gt_of == gt_row[row])]] = True
    return covered, best_held
