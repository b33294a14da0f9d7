"""From features to scores: the logistic function, how likely the detector misses a box of a
real object (:func:`box_miss_probability`, :func:`miss_hazard`), how long its miss runs last
(:class:`MissRunSurvival`), and the posterior of each box of an unsupported end run
(:func:`end_run_onsets`, :func:`end_run_posterior`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import DetectorProfile


def sigmoid(x: np.ndarray) -> np.ndarray:
    """The logistic function 1 / (1 + exp(-x)), elementwise."""
    return 1.0 / (1.0 + np.exp(-x))


def box_miss_probability(gt_sorted: pd.DataFrame, detected: np.ndarray, classes: np.ndarray,
                         track_rate: np.ndarray, profile: DetectorProfile,
                         config: RulesConfig) -> np.ndarray:
    """Per GT row: how likely the detector misses this box if the object is really there.

    The larger of the track's own miss rate and what the box's size and annotated visibility
    predict: 1 - expected recall for the size x the recall ratio of its visibility class (e.g.
    boxes annotated as heavily occluded are found less often, measured in this sequence).
    """
    size = np.sqrt(np.maximum(gt_sorted["width"].to_numpy() * gt_sorted["height"].to_numpy(), 1.0))
    clear = classes == 0
    if clear.any():
        clear_recall = detected[clear].mean()
    else:
        clear_recall = detected.mean() if len(detected) else 1.0
    clear_recall = max(float(clear_recall), 1e-3)
    counts = pd.DataFrame({"c": classes, "d": detected}).groupby("c")["d"].agg(["sum", "size"])
    weight = config.prior_weight
    ratio = ((counts["sum"] + weight * clear_recall) / (counts["size"] + weight)) / clear_recall
    ratio = np.minimum(ratio.reindex(classes).fillna(1.0).to_numpy(), 1.0)
    ratio[clear] = 1.0
    expected = profile.expected_recall(size) * ratio
    # A box the annotators marked as occluded or partly out of view was looked at and judged
    # hidden: its miss is no evidence against the object, whatever the class's pooled recall.
    floor = np.where(clear, 0.0, config.hidden_miss_probability)
    return np.clip(np.maximum.reduce([track_rate, 1.0 - expected, floor]), 1e-4, 0.999)


def miss_hazard(ident: np.ndarray, detected: np.ndarray, det_score: np.ndarray,
                first_supported: np.ndarray, last_supported: np.ndarray, config: RulesConfig,
                bins: int = 6):
    """P(the next box is missed | this box was detected with score s), as a function of s,
    from consecutive box pairs inside the tracks of one sequence (binned by score quantiles,
    each bin blended with the overall rate by ``prior_weight`` pairs)."""
    position = np.arange(len(ident))
    interior = (position >= first_supported) & (position <= last_supported)
    pair = np.zeros(len(ident), dtype=bool)
    pair[:-1] = detected[:-1] & interior[:-1] & interior[1:] & (ident[1:] == ident[:-1])
    if pair.sum() < 10:
        return lambda score: np.full(np.shape(score), config.prior_miss_rate)
    rows = np.flatnonzero(pair)
    scores = det_score[rows]
    missed = ~detected[rows + 1]
    overall = float(missed.mean())
    edges = np.unique(np.quantile(scores, np.linspace(0, 1, bins + 1)))
    if len(edges) < 3:
        return lambda score: np.full(np.shape(score), overall)
    which = np.clip(np.searchsorted(edges, scores, side="right") - 1, 0, len(edges) - 2)
    count = np.bincount(which, minlength=len(edges) - 1)
    misses = np.bincount(which, missed, minlength=len(edges) - 1)
    rate = (misses + config.prior_weight * overall) / (count + config.prior_weight)
    centres = (edges[:-1] + edges[1:]) / 2

    def hazard(score: np.ndarray) -> np.ndarray:
        return np.interp(score, centres, rate)

    return hazard


def _smoothed_hazard(length: np.ndarray, prior: np.ndarray, weight: float) -> np.ndarray:
    """Per run length k = 1..len(prior): P(a miss run ends at its k-th box | it reached k),
    from the complete runs ``length``, each k's figure shrunk by ``weight`` runs towards the
    rate of the runs' ends from k on per box at risk there (a geometric tail; past the
    lengths with ``weight`` boxes at risk the tail measured there). Where fewer than
    ``weight`` boxes are at risk at all, ``prior`` (per k) makes up the rest."""
    size = len(prior)
    ended = np.bincount(np.minimum(length, size), minlength=size + 1)[1:].astype(np.float64)
    at_risk = np.cumsum(ended[::-1])[::-1]  # runs of length >= k
    steps = np.cumsum(at_risk[::-1])[::-1]  # boxes at risk at k or beyond
    deep = np.flatnonzero(steps >= weight)
    last = int(deep[-1]) if len(deep) else 0
    tail_index = np.minimum(np.arange(size), last)
    missing = np.maximum(weight - steps[tail_index], 0.0)
    tail = (at_risk[tail_index] + missing * prior) / (steps[tail_index] + missing)
    return np.clip((ended + weight * tail) / (at_risk + weight), 1e-4, 1.0 - 1e-4)


@dataclass(frozen=True)
class MissRunSurvival:
    """How long the detector's miss runs on real objects last, learnt from the complete miss
    runs inside a dataset's GT tracks (:func:`uavdt_refine.rules.features.interior_miss_runs`)
    by their track's miss persistence (:func:`uavdt_refine.rules.features.miss_statistics`):
    ``log_continuation[s, k]`` = log P(run >= k | run >= k - 1) for runs of stratum ``s``
    (``edges``: the strata's bounds on the persistence, quantiles of the runs'), lengths past
    the table at its last column. Each stratum's hazards come from its own runs, where they
    are too few from the pooled runs' (:func:`_smoothed_hazard`), and the pooled ones, where
    too few, from the two-state chain's constant hazard ``1 - prior_miss_persistence``. Miss
    runs are heavy-tailed, a mix of tracks that lose their object for a frame or two and
    tracks that lose it for twenty, which one persistence per track as a geometric run
    length cannot express."""

    edges: np.ndarray
    log_continuation: np.ndarray
    runs: int

    STRATA = 4
    """Persistence strata (quartiles of the runs) at most: enough to tell the tracks that lose
    their object briefly from those that lose it long, few enough for each to hold a quarter
    of the runs."""
    RUNS_PER_STRATUM = 250
    """Runs each stratum needs (fewer runs: fewer strata, down to the pooled runs alone): with
    250 runs a share such as P(run >= 5) of about 0.2 is known to within 0.025 (one standard
    error), well under the spread between the strata; with a few dozen a stratum's tail is
    noise, and a real end that lost its object for five frames would read as over-long."""

    @classmethod
    def fit(cls, length: np.ndarray, persistence: np.ndarray, config: RulesConfig
            ) -> MissRunSurvival:
        """From runs of ``length`` boxes in tracks of miss persistence ``persistence``."""
        length = np.asarray(length, dtype=np.int64)
        persistence = np.asarray(persistence, dtype=np.float64)
        weight = config.prior_weight
        size = int(length.max()) + 2 if len(length) else 2
        prior = np.full(size, 1.0 - config.prior_miss_persistence)
        pooled = _smoothed_hazard(length, prior, weight)
        strata = int(np.clip(len(length) // cls.RUNS_PER_STRATUM, 1, cls.STRATA))
        edges = (np.unique(np.quantile(persistence, np.linspace(0, 1, strata + 1))[1:-1])
                 if len(length) else np.zeros(0))
        stratum = np.searchsorted(edges, persistence, side="left")
        hazards = np.stack([_smoothed_hazard(length[stratum == s], pooled, weight)
                            for s in range(len(edges) + 1)])
        # Column k: continuing from k - 1 missed boxes to k (k >= 2; columns 0, 1 unused).
        table = np.zeros((len(hazards), size + 2))
        table[:, 2:] = np.log1p(-hazards)
        return cls(edges, table, int(len(length)))

    def summary(self) -> dict:
        """For ``summary.json``: the runs learnt from, and per stratum (upper bound of its
        persistence) P(run >= 5 | run >= 1) and P(run >= 20 | run >= 1)."""
        width = self.log_continuation.shape[1]

        def at(k: int) -> list[float]:
            columns = np.clip(np.arange(2, k + 1), 2, width - 1)
            return [round(float(v), 4) for v in
                    np.exp(self.log_continuation[:, columns].sum(axis=1))]

        return {"runs": self.runs, "strata_below": [round(float(e), 4) for e in self.edges],
                "survival_5": at(5), "survival_20": at(20)}

    def log_continue(self, run_index: np.ndarray, persistence: np.ndarray) -> np.ndarray:
        """Per box k >= 2 into a miss run (``run_index``) of a track of miss persistence
        ``persistence``: log P(its run goes on to it | it reached the box before)."""
        stratum = np.searchsorted(self.edges, persistence, side="left")
        column = np.clip(run_index, 2, self.log_continuation.shape[1] - 1)
        return self.log_continuation[stratum, column]


def end_run_onsets(log_chance: np.ndarray, starts: np.ndarray, prior_end_error: float,
                   log_length: np.ndarray | None = None,
                   log_place_ratio: np.ndarray | None = None) -> np.ndarray:
    """Per box of unsupported end runs (concatenated, each in order of distance from the
    support, ``starts`` marking each run's first box; ``log_chance`` = log C_k, the likelihood
    ratio real / wrong of the run's first k boxes): P(the end's wrong part begins at this box
    | the whole run).

    Hypotheses: the object really ends j boxes into the run (0 <= j < D; the D - j boxes
    beyond are wrong), with prior ``prior_end_error x g(D - j)``, or the whole run of D boxes
    is real and missed (prior ``1 - prior_end_error``); ``prior_end_error`` is the share of GT
    track ends that go on past their object, ``g`` how long such a wrong part is
    (``log_length[L]`` = log g(L), lengths beyond the table's at its last entry; None: 1 / D
    for each j, the wrong part equally likely to begin anywhere in the run; both learnt by
    :func:`uavdt_refine.rules.removals.learn_removal_priors`). Their likelihood ratios are
    C_j (C_0 = 1). ``log_place_ratio`` (per box, the same along a run; None: 0): log P(where
    the annotated end lies | over-long) / P(it | real), which weighs every over-long
    hypothesis of the run alike.
    """
    count = len(log_chance)
    if count == 0:
        return np.zeros(0)
    run = np.cumsum(starts) - 1
    first = np.flatnonzero(starts)
    last = np.r_[first[1:], count] - 1
    length = (last - first + 1)[run]
    # log C_{k-1}: the chance of the boxes before this one (0 for the run's first box).
    previous = np.where(starts, 0.0, np.r_[0.0, log_chance[:-1]])
    if log_length is None:
        log_wrong = -np.log(length)
    else:
        # This box begins a wrong part of D - k + 1 boxes (k: its place in the run, from 1).
        wrong_boxes = length - (np.arange(count) - first[run])
        log_wrong = log_length[np.minimum(wrong_boxes, len(log_length) - 1)]
    log_term = np.log(prior_end_error) + log_wrong + previous  # pi g(D - j) C_j, j = k - 1
    if log_place_ratio is not None:
        log_term = log_term + log_place_ratio
    log_all_real = np.log1p(-prior_end_error) + log_chance[last]
    # Normalise per run in log space (shift by the run's largest term) to avoid underflow.
    peak = np.maximum(np.maximum.reduceat(log_term, first)[run], log_all_real[run])
    terms = np.exp(log_term - peak)
    cumulative = np.cumsum(terms)
    before = np.r_[0.0, cumulative][first][run]
    total = (cumulative - before)[last][run] + np.exp(log_all_real[run] - peak)
    return terms / total


def end_run_posterior(log_chance: np.ndarray, starts: np.ndarray, prior_end_error: float,
                      log_length: np.ndarray | None = None,
                      log_place_ratio: np.ndarray | None = None) -> np.ndarray:
    """Per box of unsupported end runs (see :func:`end_run_onsets`): P(box k is wrong | the
    whole run), the posterior share of the wrong parts that begin at it or before. The last
    box's is the chance that the end is over-long at all. Pooling the run matters: the first
    box beyond the support is not suspicious on its own (one miss is common), but it is when
    twenty more misses follow it."""
    onsets = end_run_onsets(log_chance, starts, prior_end_error, log_length, log_place_ratio)
    cumulative = np.cumsum(onsets)
    first = np.flatnonzero(starts)
    run = np.cumsum(starts) - 1
    return cumulative - np.r_[0.0, cumulative][first][run]
