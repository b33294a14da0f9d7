"""What a drift candidate is worth, learnt from the dataset under review: a two-group mixture
over its runs off the proposal (:class:`DriftRuns`, :func:`fit_drift_mixture`).

Every stretch of a GT track that leaves its anchor proposal (the stretches of
:mod:`uavdt_refine.rules.drift`: below ``attach_iou``, detector-backed, before the
``drift_min_far`` floor) is a run. Many are the detector's own noise: a box drawn loose or on
part of the vehicle for a few frames while the annotation is right, a dip that seldom reaches
``drift_iou``. Others are annotations that slid off their object. The two kinds differ in how
many far boxes (IoU below ``drift_iou``, facing a detection) they hold and how deep they go.
So the scan fits, by
expectation-maximisation over all the runs of the dataset, a mixture of two groups,
**annotation right** and **annotation drifted**, each with

- a geometric distribution of the run's far boxes (``k >= 0``, each group with its own
  chance that a run reaches one more far box),
- for a run with far boxes, a histogram of its depth (its lowest IoU, ``DEPTH_BINS`` bins of
  ``[0, drift_iou)``; a run without far boxes is shallower than that by definition),

the two independent given the group, each smoothed by one run. The drifted group is the
one whose runs hold more far boxes. A candidate's score is its posterior P(drifted | its run),
calibrated under the model, so ``min_drift_score`` = 0.5 keeps the stretches likelier drifted
than right. Nothing is fitted to labels, here or on any generator: the groups are whatever
the dataset's runs separate into.

A dataset with fewer than ``drift_min_runs`` runs is too small to learn from: its runs are
scored by the prior mixture (:func:`prior_mixture`), which fits nothing. Even odds between the
groups, noise runs that reach one more far box with ``drift_prior_noise_continue``, drifts with
``drift_prior_continue``, and no opinion on depth: with the defaults a run with
``drift_min_far`` (2) far boxes scores 0.63, one with a single far box 0.32.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uavdt_refine.rules.config import RulesConfig

DEPTH_BINS = 5
_ITERATIONS = 300


@dataclass(frozen=True)
class DriftRuns:
    """The runs off the proposal of one sequence: per run, its far boxes facing a detection
    (``far``), its lowest IoU to the moved proposal
    (``lowest``) and whether it is a drift candidate (``candidate``: it passes
    ``drift_min_far``). The candidates, in run order, are the drift flag groups of the
    sequence's drift rows, in group order."""

    far: np.ndarray
    lowest: np.ndarray
    candidate: np.ndarray

    @classmethod
    def empty(cls) -> DriftRuns:
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool))

    @classmethod
    def concat(cls, runs: list[DriftRuns]) -> DriftRuns:
        if not runs:
            return cls.empty()
        return cls(*(np.concatenate([getattr(r, name) for r in runs])
                     for name in ("far", "lowest", "candidate")))

    def __len__(self) -> int:
        return len(self.far)


@dataclass(frozen=True)
class DriftMixture:
    """The two groups' parameters (index 0: annotation right, 1: drifted): ``share`` of drifted
    runs, per group the chance that a run reaches one more far box and the depth histogram of
    its runs with far boxes (``DEPTH_BINS`` bins of ``[0, depth_range)``); ``runs`` the runs
    it was learnt from, ``learnt`` False for the prior mixture (``reason`` says why)."""

    share: float
    continuation: tuple[float, float]
    depth: tuple[tuple[float, ...], tuple[float, ...]]
    depth_range: float
    runs: int
    learnt: bool
    reason: str = ""

    def _log_likelihoods(self, runs: DriftRuns) -> np.ndarray:
        """Per run and group, the log likelihood of its features."""
        k = runs.far.astype(np.float64)[:, None]
        r = np.asarray(self.continuation)[None]
        # The depth of a run with far boxes (below drift_iou by definition): a run without
        # any says nothing more about its depth than its far count does.
        bins = depth_bins(runs.lowest, self.depth_range)
        depth = np.where(k > 0, np.log(np.asarray(self.depth).T[bins]), 0.0)
        return np.log1p(-r) + k * np.log(r) + depth

    def probability(self, runs: DriftRuns) -> np.ndarray:
        """Per run, P(drifted | its far boxes and depth)."""
        if len(runs) == 0:
            return np.zeros(0)
        return _posterior(self._log_likelihoods(runs), self.share)

    def summary(self) -> dict:
        """For ``summary.json``: what was learnt (rounded), from how many runs, or why not."""
        out = {"learnt": self.learnt, "runs": self.runs,
               "drift_share": round(self.share, 4),
               "continuation": {"right": round(self.continuation[0], 4),
                                "drifted": round(self.continuation[1], 4)},
               "depth": {"right": [round(v, 4) for v in self.depth[0]],
                         "drifted": [round(v, 4) for v in self.depth[1]]}}
        if self.reason:
            out["reason"] = self.reason
        return out


def depth_bins(lowest: np.ndarray, depth_range: float) -> np.ndarray:
    """The depth bin of each run's lowest IoU (``DEPTH_BINS`` bins of ``[0, depth_range)``;
    0: deepest)."""
    scaled = np.asarray(lowest, dtype=np.float64) / max(depth_range, 1e-9) * DEPTH_BINS
    return np.clip(scaled.astype(np.int64), 0, DEPTH_BINS - 1)


def _posterior(log_likelihood: np.ndarray, share: float) -> np.ndarray:
    logit = (log_likelihood[:, 1] - log_likelihood[:, 0]
             + np.log(share) - np.log1p(-share))
    # Never certain: within [1e-6, 1 - 1e-6], as every score the image cues may move.
    return 1.0 / (1.0 + np.exp(-np.clip(logit, -13.8, 13.8)))


def prior_mixture(config: RulesConfig, runs: int = 0, reason: str = "") -> DriftMixture:
    """The mixture that fits nothing (see the module docstring)."""
    uniform = tuple(1.0 / DEPTH_BINS for _ in range(DEPTH_BINS))
    noise, drifted = np.clip([config.drift_prior_noise_continue, config.drift_prior_continue],
                             1e-6, 1 - 1e-6)
    return DriftMixture(0.5, (float(noise), float(drifted)), (uniform, uniform),
                        config.drift_iou, runs, False, reason)


def fit_drift_mixture(runs: DriftRuns, config: RulesConfig) -> DriftMixture:
    """The mixture learnt by expectation-maximisation from ``runs`` (see the module
    docstring); the prior mixture where they are fewer than ``drift_min_runs``.
    Deterministic: it starts from responsibilities set by the runs' lengths alone."""
    if len(runs) < config.drift_min_runs:
        return prior_mixture(config, len(runs), f"{len(runs)} runs off the proposal, fewer "
                             f"than drift_min_runs ({config.drift_min_runs}): the prior "
                             "mixture")
    k = runs.far.astype(np.float64)
    bins = depth_bins(runs.lowest, config.drift_iou)
    onehot = np.eye(DEPTH_BINS)[bins] * (k > 0)[:, None]
    # Start: the longer a run, the likelier drifted.
    drifted = np.clip(k / 4.0, 0.05, 0.95)
    previous = None
    for _ in range(_ITERATIONS):
        weight = np.column_stack([1.0 - drifted, drifted])
        total = weight.sum(axis=0)
        share = float(np.clip(total[1] / len(k), 1e-4, 1 - 1e-4))
        # Geometric from 0: continuation = (sum of k) / (sum of k + runs), one run's smoothing.
        continuation = ((weight * k[:, None]).sum(axis=0) + 0.5) / (
            (weight * k[:, None]).sum(axis=0) + total + 1.0)
        depth = (weight.T @ onehot + 1.0 / DEPTH_BINS) / (
            (weight * (k > 0)[:, None]).sum(axis=0)[:, None] + 1.0)
        if continuation[1] < continuation[0]:  # the drifted group is the longer-lasting
            continuation, depth = continuation[::-1], depth[::-1]
            share = 1.0 - share
        model = DriftMixture(share, tuple(map(float, continuation)),
                             (tuple(map(float, depth[0])), tuple(map(float, depth[1]))),
                             config.drift_iou, len(k), True)
        drifted = _posterior(model._log_likelihoods(runs), share)
        if previous is not None and np.max(np.abs(drifted - previous)) < 1e-9:
            break
        previous = drifted
    return model


def with_drift_scores(flags, runs: DriftRuns, mixture: DriftMixture):
    """``flags`` (one sequence's rows) with its drift rows scored by ``mixture``: the drift
    groups, in group order, are the candidate runs of ``runs``, in run order."""
    drift = (flags["kind"] == "drift").to_numpy()
    if not drift.any():
        return flags
    _, group = np.unique(flags["group"].to_numpy()[drift], return_inverse=True)
    candidates = DriftRuns(*(getattr(runs, name)[runs.candidate] for name in
                             ("far", "lowest", "candidate")))
    scores = flags["score"].to_numpy(dtype=np.float64, copy=True)
    scores[drift] = mixture.probability(candidates)[group]
    return flags.assign(score=scores)


__all__ = ["DEPTH_BINS", "DriftMixture", "DriftRuns", "depth_bins", "fit_drift_mixture",
           "prior_mixture", "with_drift_scores"]
