"""The ``out_of_span`` and ``spurious`` rule (:func:`find_removals`): GT boxes that no detection
or proposal supports.

Scores (``score`` in [0, 1], how sure the rule is that this is a real error): the posterior
share of errors given how unlikely the detector's miss run would be for a real object and how
likely its support would be on empty ground, both measured in the sequence under review, each
end run taken as a whole (:func:`find_removals`). A scan of a dataset learns the priors (the
shares of over-long ends and of spurious tracks) and the stray support rates over all its
sequences and scores every sequence's candidates again with them
(:func:`pooled_removal_scores`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import (
    EDGE_PIXEL,
    BoxPairs,
    at_image_edge,
    boxes_of,
    owned_overlap,
)
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import (
    DetectorProfile,
    below_annotated_out_of_view,
    detector_profile,
    gt_support,
    interior_miss_runs,
    miss_statistics,
    mostly_out_of_view,
    visibility_class,
)
from uavdt_refine.rules.rows import empty_rows, evidence_strings
from uavdt_refine.rules.scoring import (
    MissRunSurvival,
    box_miss_probability,
    end_run_onsets,
    end_run_posterior,
)
from uavdt_refine.rules.support import StrayProbes, pooled_stray_centre, stray_probes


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
                     onset: np.ndarray, continuation: np.ndarray, stray: np.ndarray
                     ) -> np.ndarray:
    """Per row (rows sorted by track, frame): log P(its track's support pattern | a real object)
    - log P(it | no object): for a real object, a box is missed with probability ``miss`` if it
    is its track's first, ``onset`` after a supported box and ``continuation`` (its miss run's
    going on, :class:`MissRunSurvival`) after a missed one; an empty box is supported at the
    ``stray`` rate."""
    first = np.r_[True, ident[1:] != ident[:-1]]
    after_miss = np.r_[False, ~supported[:-1]]
    missed = np.where(first, miss, np.where(after_miss, continuation, onset))
    real = np.where(supported, np.log1p(-np.minimum(missed, 0.999)),
                    np.log(np.maximum(missed, 1e-6)))
    empty = np.where(supported, np.log(stray), np.log1p(-stray))
    return pd.Series(real - empty).groupby(ident).transform("sum").to_numpy()


def _unsupported_in_a_row(ident: np.ndarray, supported: np.ndarray) -> np.ndarray:
    """Per row (rows grouped by track, in order): how many unsupported rows of its track end
    at it, itself included (0 if supported)."""
    if len(ident) == 0:
        return np.zeros(0, dtype=np.int64)
    # Counting restarts at a supported row (the misses after it count from 1) and at a track's
    # first row (which counts itself if unsupported).
    restart = supported | np.r_[True, ident[1:] != ident[:-1]]
    position = np.arange(len(ident))
    last_restart = np.maximum.accumulate(np.where(restart, position, 0))
    run = position - last_restart + np.where(supported[last_restart], 0, 1)
    return np.where(supported, 0, run).astype(np.int64)


def supported_part(ident: np.ndarray, supported: np.ndarray, config: RulesConfig
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per row (rows sorted by track, frame): the row positions where its track's supported
    part starts and ends (a track without support: past its end, -1). The part starts (ends)
    at the first (last) box whose support is solid: at least ``min_support_boxes`` supported
    boxes among it and its neighbours within ``support_window`` rows of the same track (a track
    with no solid box: its supported boxes). A stray detection of a neighbour or a false
    positive touching an over-long end does not end the unsupported run there."""
    position = np.arange(len(ident))
    solid = supported & (_windowed_count(ident, supported, config.support_window)
                         >= config.min_support_boxes)
    solid |= supported & ~pd.Series(solid).groupby(ident).transform("any").to_numpy()
    first = (pd.Series(np.where(solid, position, np.iinfo(np.int64).max)).groupby(ident)
             .transform("min").to_numpy())
    last = pd.Series(np.where(solid, position, -1)).groupby(ident).transform("max").to_numpy()
    return first, last


def _persistence_without_run(track: np.ndarray, length: np.ndarray, sequence_persistence: float,
                             config: RulesConfig) -> np.ndarray:
    """Per complete miss run inside a track (its track ``track``, ``length`` boxes): its
    track's miss persistence measured without the run itself (as
    :func:`uavdt_refine.rules.features.miss_statistics` measures it: the interior misses
    followed by a miss over all interior misses, blended with the sequence's persistence by
    ``prior_weight`` misses). A run's own length must not choose the persistence stratum whose
    survival it teaches: with it, long runs pick the persistent strata, whose tails then come
    out longer, and short runs the others."""
    if len(length) == 0:
        return np.zeros(0)
    misses = pd.Series(length).groupby(track).transform("sum").to_numpy()
    stays = misses - pd.Series(length).groupby(track).transform("size").to_numpy()
    weight = config.prior_weight
    persistence = ((stays - (length - 1) + weight * sequence_persistence)
                   / (misses - length + weight))
    return np.minimum(persistence, 0.995)


def _end_onset_total(ident: np.ndarray, first_supported: np.ndarray,
                     last_supported: np.ndarray, onset: np.ndarray,
                     spurious: np.ndarray) -> float:
    """The onset rates of a miss run right after the support summed over the two ends of
    every track that is not a spurious candidate (rows sorted by track; each end's rate at
    its first box beyond the support, at its last supported box where there is none)."""
    first = np.flatnonzero(np.r_[True, ident[1:] != ident[:-1]] & ~spurious)
    if len(first) == 0:
        return 0.0
    stop = np.r_[np.flatnonzero(ident[1:] != ident[:-1]), len(ident) - 1]
    last = stop[np.searchsorted(stop, first)]
    lead = np.maximum(first_supported[first] - 1, first)
    trail = np.minimum(last_supported[first] + 1, last)
    return float(np.minimum(onset[lead], 0.999).sum() + np.minimum(onset[trail], 0.999).sum())


@dataclass(frozen=True)
class RemovalEvidence:
    """What one sequence's removal scores are made of, per scored row (a box of an unsupported
    end run or of a spurious candidate track, in (id, frame) order): its track, whether it is
    supported, whether its track is a spurious candidate, its distance from the track's
    supported part (rank among the track's unsupported boxes for a spurious one), its run
    (``group_key``), the detector's miss probability ``miss``, the onset rate of a miss run
    right after a supported box ``onset``, how many unsupported boxes in a row it ends
    (``run_index``: counted from the support for an end run, in frame order for a spurious
    track; 0 if supported), its stray support size bin, and whether it lies mostly out of view;
    which rows are flag rows (``candidate``, in the order :func:`find_removals` writes them)
    with their frames; the sequence's probes (``stray``, :class:`StrayProbes` over the scored
    rows); how many GT track ends (two per track that is not a spurious candidate) and tracks
    it has: what the priors are shares of; the complete miss runs inside its tracks
    (``run_length``, ``run_persistence``: the miss persistence of each run's track without the
    run), what the survival of a real object's miss run is learnt from
    (:class:`MissRunSurvival`), with each scored row's track's miss persistence
    (``persistence``); and the onset rates of a miss run right after the support summed over
    its ends (``end_onset_total``); per scored row where
    its end lies (``end_place``, :data:`END_PLACES`: the track's first box for a leading run,
    its last for a trailing one), and how many of the ends counted in ``ends`` lie at each
    place (``place_ends``)."""

    ident: np.ndarray
    supported: np.ndarray
    spurious: np.ndarray
    distance: np.ndarray
    group_key: np.ndarray
    miss: np.ndarray
    onset: np.ndarray
    run_index: np.ndarray
    out_of_view: np.ndarray
    candidate: np.ndarray
    frame: np.ndarray
    stray: StrayProbes
    ends: int
    tracks: int
    run_length: np.ndarray
    run_persistence: np.ndarray
    persistence: np.ndarray
    end_onset_total: float
    end_place: np.ndarray | None = None
    place_ends: np.ndarray | None = None


def miss_run_survival(evidences: list[RemovalEvidence], config: RulesConfig
                      ) -> MissRunSurvival:
    """The survival of real objects' miss runs learnt from the complete miss runs inside the
    tracks of all of ``evidences``' sequences."""
    return MissRunSurvival.fit(np.concatenate([e.run_length for e in evidences]),
                               np.concatenate([e.run_persistence for e in evidences]), config)


@dataclass(frozen=True)
class RemovalPriors:
    """The prior shares of over-long GT track ends and of spurious tracks, how long the wrong
    part of an over-long end is (``log_length[L]`` = log P(L boxes), the last entry for longer
    ones; None: equally likely to begin anywhere in its run, :func:`end_run_onsets`), and what
    they were learnt from (``ends``, ``tracks``; 0: the settings' priors as they are); the
    shares of over-long ends (``place_share_wrong``) and of real ends (``place_share_real``)
    whose annotated end lies at each of :data:`END_PLACES` (None: the place says nothing)."""

    end_error: float
    spurious: float
    log_length: np.ndarray | None = None
    ends: int = 0
    tracks: int = 0
    iterations: int = 0
    end_onset_scale: float = 1.0
    place_share_wrong: np.ndarray | None = None
    place_share_real: np.ndarray | None = None

    def log_place_ratio(self, place: np.ndarray | None) -> np.ndarray | None:
        """Per end run box (``place``: where its end lies, :data:`END_PLACES`): log P(its
        end's place | over-long) / P(it | real); None without learnt shares."""
        if place is None or self.place_share_wrong is None or self.place_share_real is None:
            return None
        return np.log(self.place_share_wrong / self.place_share_real)[place]


END_PLACES = ("inside", "image_edge", "sequence_bound")
"""Where a GT track's end lies: its outermost box inside the image, touching an image edge
(within a pixel), or in the sequence's first (last) annotated frame, where the video cuts the
track off whatever the object does (the image edge too)."""


def end_places(boxes: np.ndarray, frame: np.ndarray, config: RulesConfig) -> np.ndarray:
    """Per box (of a track's end): its place, the index into :data:`END_PLACES`, for boxes of
    one sequence (``frame``: their frames; the sequence's bounds are its first and last
    annotated frames)."""
    edge = at_image_edge(boxes, EDGE_PIXEL, config.image_width, config.image_height)
    place = np.where(edge, 1, 0)
    if len(frame):
        place = np.where((frame == frame.min()) | (frame == frame.max()), 2, place)
    return place.astype(np.int64)


def _likelihoods(evidence: RemovalEvidence, stray: np.ndarray, survival: MissRunSurvival,
                 end_onset_scale: float = 1.0):
    """Per scored row, what the posteriors need: the end runs' rows in run order (``order``,
    by run and distance), log C_k along them (the likelihood ratio real / wrong of a run's
    first k boxes) and where each run starts; and per row of a spurious candidate, the log
    likelihood ratio real / empty of its track's whole support pattern (see
    :func:`find_removals`). A miss run's k-th box (k >= 2) goes on missing with the chance
    ``survival`` gives, at least its own miss probability; a real end's misses begin right
    after its support at ``end_onset_scale`` times the onset rate inside tracks. Also per end
    run row, the onset rate of its run's first box if that is unsupported (else 0), and
    where its end lies (None if the evidence does not say)."""
    supported, miss = evidence.supported, evidence.miss
    spurious = evidence.spurious
    continuation = np.maximum(
        np.exp(survival.log_continue(evidence.run_index, evidence.persistence)), miss)
    factor = np.where((evidence.distance == 1) | (evidence.run_index <= 1),
                      np.where(spurious, miss, evidence.onset), continuation)
    end_onset = np.where((evidence.distance == 1) & ~supported & ~spurious,
                         np.minimum(evidence.onset, 0.999), 0.0)
    factor = np.where(end_onset > 0, np.minimum(end_onset * end_onset_scale, 0.999), factor)
    factor = np.where(supported & ~spurious, (1.0 - miss) / stray, factor / (1.0 - stray))
    rows = np.flatnonzero((evidence.distance > 0) & ~spurious)
    order = rows[np.lexsort((evidence.distance[rows], evidence.group_key[rows]))]
    logs = np.cumsum(np.log(factor[order]))
    starts = np.r_[True, evidence.group_key[order][1:] != evidence.group_key[order][:-1]][
        :len(order)]
    base = np.maximum.accumulate(np.where(starts, np.arange(len(order)), 0))
    log_chance = logs - np.r_[0.0, logs][base] if len(order) else logs
    track_log = np.zeros(len(supported))
    if spurious.any():
        track_log[spurious] = np.minimum(_track_log_ratio(
            evidence.ident[spurious], supported[spurious], miss[spurious],
            evidence.onset[spurious], continuation[spurious], stray[spurious]), 50.0)
    place = None if evidence.end_place is None else evidence.end_place[order]
    return order, log_chance, starts, track_log, end_onset[order], place


def _scores(evidence: RemovalEvidence, stray: np.ndarray, priors: RemovalPriors,
            survival: MissRunSurvival) -> tuple[np.ndarray, np.ndarray]:
    """Per scored row, its score and the chance of its support pattern if real (its end
    run's first boxes up to it, or its whole spurious track), given per-row stray support
    rates, the priors and the miss runs' survival."""
    order, log_chance, starts, track_log, _, place = _likelihoods(
        evidence, stray, survival, priors.end_onset_scale)
    end_score = np.zeros(len(stray))
    chance = np.exp(track_log)
    if len(order):
        end_score[order] = end_run_posterior(log_chance, starts, priors.end_error,
                                             priors.log_length,
                                             priors.log_place_ratio(place))
        chance[order] = np.exp(log_chance)
    prior = priors.spurious
    score = np.where(evidence.spurious, prior / (prior + (1.0 - prior) * chance), end_score)
    score = np.where(evidence.out_of_view & ~evidence.spurious, np.maximum(score, 0.95), score)
    return score, chance


def learn_removal_priors(evidences: list[RemovalEvidence], strays: list[np.ndarray],
                         config: RulesConfig, survival: MissRunSurvival | None = None,
                         iterations: int = 300) -> RemovalPriors:
    """The shares of over-long GT track ends and of spurious tracks in the sequences
    ``evidences`` (with their per-row stray support rates ``strays``) by expectation-
    maximisation: given the shares, each end run's posterior of where its wrong part begins
    (:func:`end_run_onsets`; an end without a run is not over-long) and each spurious
    candidate's of having no object; the posteriors' means over all ends (tracks) give the
    next shares, until they settle. ``prior_end_error`` and ``prior_spurious`` enter as beta
    priors worth ``prior_weight`` ends (tracks): a small dataset leans on them, a large one
    on itself. With ``removal_learn_lengths``, a second stage learns how long the wrong parts
    are too (from the first stage's posterior mass by length, spread with ``prior_weight``
    ends over the lengths up to the longest run). With ``removal_learn_end_place``, where the
    annotated ends lie too (:data:`END_PLACES`): the shares of over-long ends at each place
    (from the end runs' posterior mass) and of real ends (all the other ends), each blended
    with the shares over all ends by ``prior_weight`` ends (a Dirichlet prior).
    ``survival``: how long real objects' miss runs last (None: learnt from ``evidences``,
    :func:`miss_run_survival`)."""
    if survival is None:
        survival = miss_run_survival(evidences, config)
    runs, starts, tracks_log, run_onsets, places = [], [], [], [], []
    for evidence, stray in zip(evidences, strays, strict=True):
        _, log_chance, start, track_log, run_onset, place = _likelihoods(evidence, stray,
                                                                         survival)
        runs.append(log_chance)
        starts.append(start)
        run_onsets.append(run_onset)
        places.append(place)
        first = evidence.spurious & np.r_[True, evidence.ident[1:] != evidence.ident[:-1]]
        tracks_log.append(track_log[first])
    base_log_chance, start = np.concatenate(runs), np.concatenate(starts).astype(bool)
    run_onset = np.concatenate(run_onsets)
    track_chance = np.exp(np.concatenate(tracks_log))
    run = np.cumsum(start) - 1
    first = np.flatnonzero(start)
    length = np.r_[first[1:], len(start)] - first
    wrong_boxes = length[run] - (np.arange(len(start)) - first[run]) if len(start) else run
    longest = int(length.max()) if len(length) else 1
    # A real end's miss run begins right after its support at scale x the onset rate inside
    # tracks (near their ends, objects leave, shrink and hide more often than in between):
    # the expected real ends with a miss run over the onset rates summed over all ends.
    opened = run_onset[first] > 0 if len(start) else np.zeros(0, dtype=bool)
    onset_total = sum(evidence.end_onset_total for evidence in evidences)
    opened_onset = np.where(run_onset > 0, run_onset, 1.0)
    learn_scale = config.removal_learn_end_onset and onset_total > 0
    scale = 1.0
    ends = sum(evidence.ends for evidence in evidences)
    tracks = sum(evidence.tracks for evidence in evidences)
    weight = config.prior_weight
    end_error, spurious = config.prior_end_error, config.prior_spurious
    # Where the annotated ends lie: the shares over all ends to start from, each place then
    # as likely for an over-long end as for a real one.
    learn_place = (config.removal_learn_end_place and ends > 0
                   and all(place is not None for place in places)
                   and all(evidence.place_ends is not None for evidence in evidences))
    slots = len(END_PLACES)
    place_ends = (sum(evidence.place_ends for evidence in evidences) if learn_place
                  else np.zeros(slots))
    place_all = (place_ends + 1.0) / (place_ends.sum() + slots)
    share_wrong = share_real = place_all
    run_place = (np.concatenate(places)[first] if learn_place and len(start)
                 else np.zeros(len(first), dtype=np.int64))
    place = np.zeros(len(start))
    # The wrong part equally likely to begin anywhere in its run; with lengths learnt, once
    # the shares settle, the lengths they give start the second stage. (Lengths spread evenly
    # from the start would call every short run real.)
    log_length, done, settled = None, 0, False
    learn_lengths = config.removal_learn_lengths
    while done < iterations and not settled:
        done += 1
        shift = np.where(run_onset > 0, np.log(np.minimum(opened_onset * scale, 0.999))
                         - np.log(opened_onset), 0.0)
        log_chance = base_log_chance + shift[first][run] if len(start) else base_log_chance
        onsets = (end_run_onsets(log_chance, start, end_error, log_length, place)
                  if len(start) else np.zeros(0))
        if learn_place and len(start):
            over = np.bincount(run, onsets, minlength=len(first))  # P(over-long) per end
            over_at = np.bincount(run_place, over, minlength=slots)
            share_wrong = (over_at + weight * place_all) / (over.sum() + weight)
            share_real = (np.maximum(place_ends - over_at, 0.0) + weight * place_all) / (
                max(ends - over.sum(), 0.0) + weight)
            new_place = np.log(share_wrong / share_real)[run_place][run]
            place_moved = float(np.abs(new_place - place).max())
            place = new_place
        else:
            place_moved = 0.0
        if learn_scale:
            real_runs = float(np.sum(1.0 - onsets[first][opened]))
            mean_onset = onset_total / max(ends, 1)
            new_scale = float(np.clip((real_runs + weight * mean_onset)
                                      / (onset_total + weight * mean_onset), 0.1, 10.0))
        else:
            new_scale = scale
        wrong = np.sum(spurious / (spurious + (1.0 - spurious) * track_chance))
        by_length = np.bincount(wrong_boxes, onsets, minlength=longest + 1)[1:]
        share = (by_length + weight / longest) / (by_length.sum() + weight)
        new_log_length = np.log(np.r_[share[0], share])
        new_end = float(np.clip((onsets.sum() + weight * config.prior_end_error)
                                / (ends + weight), 1e-4, 0.5))
        new_spurious = float(np.clip((wrong + weight * config.prior_spurious)
                                     / (tracks + weight), 1e-4, 0.5))
        settled = (abs(new_end - end_error) < 1e-6 and abs(new_spurious - spurious) < 1e-6
                   and abs(new_scale - scale) < 1e-5 and place_moved < 1e-5)
        scale = new_scale
        first_stage_done = log_length is None and settled
        if log_length is not None:
            settled &= bool(np.abs(np.exp(new_log_length) - np.exp(log_length)).max() < 1e-6)
        elif settled and learn_lengths:
            settled = False
        end_error, spurious = new_end, new_spurious
        if learn_lengths and (log_length is not None or first_stage_done):
            log_length = new_log_length
    return RemovalPriors(end_error, spurious, log_length, int(ends), int(tracks), done, scale,
                         share_wrong if learn_place else None,
                         share_real if learn_place else None)


@dataclass(frozen=True)
class RemovalScores:
    """A sequence's removal flag rows scored again (:func:`pooled_removal_scores`): per flag
    row (in :func:`find_removals`' order) its frame, score, chance if real and stray support
    rate."""

    frame: np.ndarray
    score: np.ndarray
    chance: np.ndarray
    stray: np.ndarray


def pooled_removal_scores(evidences: list[RemovalEvidence], config: RulesConfig
                          ) -> tuple[list[RemovalScores], dict]:
    """Score the removal candidates of a dataset's sequences with what the whole dataset
    says: each sequence's stray support rate shrunk towards the dataset's
    (:func:`uavdt_refine.rules.support.pooled_stray_centre`; with one sequence, towards
    ``stray_support_prior`` by ``prior_weight`` probes), then the shares of over-long ends and
    spurious tracks learnt over all of them (:func:`learn_removal_priors`). Returns the new
    scores per sequence and what was learnt, for ``summary.json``."""
    report: dict = {"sequences": len(evidences)}
    if not evidences:
        return [], report
    try:
        centre, worth = pooled_stray_centre([evidence.stray for evidence in evidences])
        report["stray_support"] = {"dataset_rate": round(centre, 5),
                                   "worth_probes": round(worth, 1)}
    except ValueError as error:
        centre, worth = config.stray_support_prior, config.prior_weight
        report["stray_support"] = {"dataset_rate": None, "reason": f"{error}: each sequence "
                                   "blended with stray_support_prior"}
    strays, overall = [], []
    for evidence in evidences:
        rate, sequence_rate = evidence.stray.rates(centre, worth, config.prior_weight)
        strays.append(rate)
        overall.append(sequence_rate)
    report["stray_support"]["sequence_rates"] = [round(float(v), 5) for v in
                                                 np.quantile(overall, [0.0, 0.5, 1.0])]
    survival = miss_run_survival(evidences, config)
    report["miss_runs"] = survival.summary()
    priors = learn_removal_priors(evidences, strays, config, survival)
    # How long the wrong parts are: the learnt lengths' median and share of 1-5 boxes.
    report.update(prior_end_error=round(priors.end_error, 5),
                  end_onset_scale=round(priors.end_onset_scale, 4),
                  prior_spurious=round(priors.spurious, 5), ends=priors.ends,
                  tracks=priors.tracks, iterations=priors.iterations)
    if priors.place_share_wrong is not None:
        report["end_places"] = {
            kind: dict(zip(END_PLACES, (round(float(v), 4) for v in shares), strict=True))
            for kind, shares in (("over_long", priors.place_share_wrong),
                                 ("real", priors.place_share_real))}
    if priors.log_length is not None:
        cumulative = np.cumsum(np.exp(priors.log_length[1:]))
        cumulative /= cumulative[-1]
        report["wrong_part_boxes"] = {
            "median": int(np.searchsorted(cumulative, 0.5)) + 1,
            "share_1_to_5": round(float(cumulative[min(4, len(cumulative) - 1)]), 4)}
    out = []
    for evidence, stray in zip(evidences, strays, strict=True):
        score, chance = _scores(evidence, stray, priors, survival)
        chosen = evidence.candidate
        out.append(RemovalScores(evidence.frame[chosen], np.clip(score[chosen], 0.0, 1.0),
                                 chance[chosen], stray[chosen]))
    return out, report


_REMOVAL_KINDS = ("out_of_span", "spurious")


def with_removal_scores(flags: pd.DataFrame, scores: RemovalScores,
                        shift: np.ndarray | None = None,
                        judged: np.ndarray | None = None) -> pd.DataFrame:
    """``flags`` (one sequence's candidate rows) with its out-of-span and spurious rows'
    scores, chance and stray rate set to ``scores`` (and, with frames, the appearance logit
    ``shift`` applied again where ``judged``). Raises ValueError if its removal rows are not
    the rows ``scores`` was made for."""
    from uavdt_refine.rules.appearance import shifted_scores

    rows = np.flatnonzero(flags["kind"].astype(str).isin(_REMOVAL_KINDS).to_numpy())
    if len(rows) != len(scores.score) or not np.array_equal(
            flags["frame"].to_numpy()[rows], scores.frame):
        raise ValueError(f"{len(rows)} removal rows, but {len(scores.score)} scores for them")
    if len(rows) == 0:
        return flags
    score = scores.score
    if shift is not None:
        score = shifted_scores(score, shift[rows], judged[rows])
    flags = flags.copy()
    values = flags["score"].to_numpy(dtype=np.float64, copy=True)
    values[rows] = np.clip(score, 0.0, 1.0)
    flags["score"] = values
    text = flags["evidence"].to_numpy(dtype=object, copy=True)
    text[rows] = [_set_field(_set_field(body, "chance_if_real", chance), "stray_support_rate",
                             stray)
                  for body, chance, stray in zip(text[rows], scores.chance, scores.stray,
                                                 strict=True)]
    flags["evidence"] = pd.array(text, dtype="string")
    return flags


def _set_field(body: str, name: str, value: float) -> str:
    """The JSON object ``body`` with its number field ``name`` set to ``value`` (4 places)."""
    return re.sub(f'"{name}":[^,}}]*', f'"{name}":{float(value):.4g}', body, count=1)


@dataclass(frozen=True)
class RemovalSupport:
    """What supports each GT box of one sequence (rows sorted by id, frame), as the removal
    rule sees it: ``supported`` and ``detected`` (:func:`uavdt_refine.rules.gt_support`), the
    owned detection's IoU, score and row (-1: none), the boxes out of view by the annotation's
    measure (``out_of_view``: mostly outside the image; ``outside``: that or beyond boxes
    marked out of view), and where each track's supported part starts and ends
    (:func:`supported_part`)."""

    supported: np.ndarray
    detected: np.ndarray
    detection_iou: np.ndarray
    detection_score: np.ndarray
    detection_row: np.ndarray
    out_of_view: np.ndarray
    outside: np.ndarray
    first_supported: np.ndarray
    last_supported: np.ndarray


def _own_best_iou(gt_sorted: pd.DataFrame, other: pd.DataFrame,
                  pairs: BoxPairs | None = None) -> np.ndarray:
    """Per GT row: the largest IoU with a box of ``other`` that overlaps no GT box of its frame
    more (without :func:`owned_overlap`'s twins: a box overlapping this one by
    ``same_object_iou`` does not share its detections with it)."""
    pairs = pairs if pairs is not None else BoxPairs.of(gt_sorted, other)
    own = pairs.best_of_b[1][pairs.b] == pairs.a
    iou = np.zeros(len(gt_sorted))
    np.maximum.at(iou, pairs.a[own], pairs.iou[own])
    return iou


def removal_support(gt_sorted: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                    config: RulesConfig, attributes: pd.DataFrame | None = None,
                    match: tuple[np.ndarray, np.ndarray] | None = None,
                    proposal_pairs: BoxPairs | None = None) -> RemovalSupport:
    """The support of ``gt_sorted``'s boxes (sorted by id, frame) by ``detections`` and
    ``proposals`` (see :class:`RemovalSupport`; ``match``: ``owned_overlap(gt_sorted,
    detections)`` and ``proposal_pairs``: ``BoxPairs.of(gt_sorted, proposals)``, if known)."""
    if match is None:
        match = owned_overlap(gt_sorted, detections)
    if proposal_pairs is None:
        proposal_pairs = BoxPairs.of(gt_sorted, proposals)
    # Boxes out of view by the annotation's own measure are unsupported, but not floored like
    # the boxes that show half of their object or less (real UAVDT attributes are noisy).
    out_of_view = mostly_out_of_view(gt_sorted, config)
    outside = out_of_view | below_annotated_out_of_view(gt_sorted, attributes, config)
    supported, detected, det_iou, det_score = gt_support(gt_sorted, detections, proposals, config,
                                                         match, outside, proposal_pairs)
    if not config.removal_twin_support:
        supported = ((_own_best_iou(gt_sorted, detections) >= config.support_iou)
                     | (_own_best_iou(gt_sorted, proposals, proposal_pairs)
                        >= config.support_iou)) & ~outside
    ident = gt_sorted["id"].to_numpy(dtype=np.int64)
    first, last = supported_part(ident, supported, config)
    return RemovalSupport(supported, detected, det_iou, det_score, match[1], out_of_view,
                          outside, first, last)


def find_removals(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                  config: RulesConfig, attributes: pd.DataFrame | None = None,
                  profile: DetectorProfile | None = None,
                  match: tuple[np.ndarray, np.ndarray] | None = None,
                  proposal_pairs: BoxPairs | None = None,
                  detection_pairs: BoxPairs | None = None,
                  evidence_pool: list | None = None,
                  probes: StrayProbes | None = None) -> pd.DataFrame:
    """Out-of-span and spurious flag rows (without flag_id / sequence), groups from 0.

    Scoring: the k-th unsupported box beyond a track's supported part is legitimate only if the
    detector missed the real object k frames running. Its chance under the sequence's miss model
    is ``C_k = q_1 q_2 ... q_k``: ``q_1`` the chance that the detector's misses begin right
    after a supported box (the onset rate of a two-state detector with the box's miss
    probability, :func:`box_miss_probability`, and the track's miss persistence), later factors
    the chance that a miss run of the track's persistence stratum goes on (the survival learnt
    from the complete miss runs inside this sequence's tracks, :class:`MissRunSurvival`; at
    least the box's miss probability), each over the chance that a box with no object behind
    it goes unsupported; a supported box in the run counts its chance of
    support if real over the stray support rate measured on the sequence's empty ground
    (:func:`uavdt_refine.rules.support.stray_support_rate`). An end run's boxes are scored
    together (:func:`end_run_posterior`): box k is wrong when the object really stopped before
    it, which the misses of the boxes beyond k make likelier too, so a long run lifts its first
    boxes (one miss after the last detection is common; twenty are not). Spurious tracks:
    ``prior / (prior + (1 - prior) x chance)`` with their own prior and the chance over the
    whole track. ``attributes`` (frame, id, occlusion, out_of_view: the whole file) let
    annotated occlusion explain misses. ``proposal_pairs`` / ``detection_pairs``: ``BoxPairs.of``
    the GT sorted by (id, frame) and ``proposals`` / ``detections``, if known. ``evidence_pool``,
    if given, receives the sequence's :class:`RemovalEvidence` (to score it again over a dataset,
    :func:`pooled_removal_scores`); the scores here use the settings' priors
    (``prior_end_error``, ``prior_spurious``) and the sequence's own stray support rates.
    ``probes``: the sequence's :func:`uavdt_refine.rules.support.stray_probes`, if known.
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
    support = removal_support(gt_sorted, detections, proposals, config, attributes, match,
                              proposal_pairs)
    supported, detected = support.supported, support.detected
    det_iou, det_score = support.detection_iou, support.detection_score
    out_of_view, outside = support.out_of_view, support.outside
    rate, persistence, sequence_rate, sequence_persistence = miss_statistics(gt_sorted, detected,
                                                                             config)
    classes = visibility_class(gt_sorted, attributes)
    miss = box_miss_probability(gt_sorted, detected, classes, rate, profile, config)
    run_length, run_first = interior_miss_runs(gt_sorted, detected)
    ident = gt_sorted["id"].to_numpy(dtype=np.int64)
    frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    boxes = boxes_of(gt_sorted)
    position = np.arange(len(gt_sorted))
    grouped = pd.Series(supported).groupby(ident)
    support_fraction = grouped.transform("mean").to_numpy()
    track_length = grouped.transform("size").to_numpy()
    first_supported, last_supported = support.first_supported, support.last_supported

    spurious = support_fraction <= config.max_spurious_support
    leading = ~spurious & (position < first_supported)
    trailing = ~spurious & (position > last_supported)
    distance = np.where(leading, first_supported - position,
                        np.where(trailing, position - last_supported, 0))
    # Spurious tracks: one run over all the track's unsupported boxes, in frame order.
    spurious_rank = (pd.Series(~supported & spurious).groupby(ident).cumsum().to_numpy())
    distance = np.where(spurious, np.where(supported, 0, spurious_rank), distance)
    # How many unsupported boxes in a row each box ends, counted away from the support: in
    # frame order, backwards for a leading run.
    forward = _unsupported_in_a_row(ident, supported)
    backward = _unsupported_in_a_row(ident[::-1], supported[::-1])[::-1]
    run_index = np.where(leading, backward, forward)
    end_code = np.where(spurious, 0, np.where(leading, 1, 2))
    # Where each end lies: the place of the track's first (last) box.
    place = end_places(boxes, frame, config)
    track_first = pd.Series(position).groupby(ident).transform("min").to_numpy()
    track_last = pd.Series(position).groupby(ident).transform("max").to_numpy()
    end_place = np.where(leading, place[track_first], place[track_last])
    opens = ~spurious & (position == track_first)
    closes = ~spurious & (position == track_last)
    place_ends = (np.bincount(place[opens], minlength=len(END_PLACES))
                  + np.bincount(place[closes], minlength=len(END_PLACES))).astype(np.float64)
    group_key = ident * 3 + end_code

    # The first miss of a run right after a supported box: the detector's misses come in bursts
    # (persistence p), so a box of stationary miss rate m is missed after a detected one with
    # probability m (1 - p) / (1 - m), the onset rate of a two-state Markov detector with those
    # figures (both measured inside this sequence's tracks, m by the box's size and visibility).
    first_miss = np.clip(miss * (1.0 - persistence) / (1.0 - miss), 1e-4, 0.999)
    # A supported box inside an end run (support too sparse to bound the track) is evidence
    # for a real object: its likelihood ratio (1 - miss) / stray enters the chance, with stray
    # the share of boxes on this sequence's empty ground near its annotated objects that get
    # support (:mod:`uavdt_refine.rules.support`); an unsupported box's (miss factor) /
    # (1 - stray).
    if probes is None:
        probes = stray_probes(gt_sorted, detections, proposals, config, attributes,
                              detection_pairs, proposal_pairs)
    kind = np.where(spurious, "spurious", np.where(leading | trailing, "out_of_span", ""))
    scored = np.flatnonzero((distance > 0) | spurious)
    candidate = (kind != "") & ~(spurious & supported)
    spurious_tracks = len(np.unique(ident[spurious]))
    tracks = len(np.unique(ident))
    evidence_rows = RemovalEvidence(
        ident[scored], supported[scored], spurious[scored], distance[scored],
        group_key[scored], miss[scored], first_miss[scored], run_index[scored],
        out_of_view[scored], candidate[scored],
        frame[scored], StrayProbes(probes.row_bin[scored], probes.hits, probes.probes),
        2 * (tracks - spurious_tracks), tracks, run_length,
        _persistence_without_run(ident[run_first], run_length, sequence_persistence, config),
        persistence[scored],
        _end_onset_total(ident, first_supported, last_supported, first_miss, spurious),
        end_place[scored], place_ends)
    if evidence_pool is not None:
        evidence_pool.append(evidence_rows)
    stray_scored, _ = evidence_rows.stray.rates(config.stray_support_prior,
                                                config.prior_weight, config.prior_weight)
    score_scored, chance_scored = _scores(evidence_rows, stray_scored,
                                          RemovalPriors(config.prior_end_error,
                                                        config.prior_spurious),
                                          miss_run_survival([evidence_rows], config))
    score = np.zeros(len(gt_sorted))
    chance = np.ones(len(gt_sorted))
    stray = np.full(len(gt_sorted), config.stray_support_prior)
    score[scored], chance[scored], stray[scored] = score_scored, chance_scored, stray_scored

    keep = candidate & (score >= config.min_removal_score)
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
