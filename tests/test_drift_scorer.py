"""The drift scorer: a two-group mixture learnt from a dataset's runs off the proposal separates
the detector's shallow noise dips from deep, long drifts and gives calibrated posteriors; too
few runs fall back to the documented prior mixture; a pooled fit rescores each sequence's
drift rows group by group."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.rules import RulesConfig
from uavdt_refine.rules.drift_scorer import (
    DriftRuns,
    fit_drift_mixture,
    prior_mixture,
    with_drift_scores,
)


def drawn_runs(noise: int, drifts: int, seed: int = 0) -> tuple[DriftRuns, np.ndarray]:
    """Noise dips (rarely a far box: lowest IoU 0.3-0.5 without one, 0.15-0.3 with) and drifts
    (8 far boxes on average, lowest IoU below 0.15), and which runs drifted."""
    rng = np.random.default_rng(seed)
    noise_far = rng.geometric(0.9, noise) - 1
    far = np.r_[noise_far, rng.geometric(1 / 8, drifts)]
    lowest = np.r_[np.where(noise_far == 0, rng.uniform(0.3, 0.5, noise),
                            rng.uniform(0.15, 0.3, noise)), rng.uniform(0.0, 0.15, drifts)]
    drifted = np.r_[np.zeros(noise, bool), np.ones(drifts, bool)]
    return DriftRuns(far.astype(np.int64), lowest, far >= 2), drifted


def test_the_mixture_separates_drifts_from_noise_dips_and_learns_their_share():
    runs, drifted = drawn_runs(80, 40)
    mixture = fit_drift_mixture(runs, RulesConfig())
    assert mixture.learnt and mixture.runs == 120
    # The few noise dips that reach a far box are as deep as drifts: the mixture may count
    # them drifted (they are no candidates: drift_min_far), the others it may not.
    reaching = (~drifted & (runs.far > 0)).sum()
    assert 40 / 120 - 0.05 <= mixture.share <= (40 + reaching) / 120 + 0.05
    assert mixture.continuation[1] > 0.7 > 0.2 > mixture.continuation[0]
    probability = mixture.probability(runs)
    assert (probability[drifted & (runs.far >= 3)] > 0.9).all()
    assert probability[drifted & runs.candidate].mean() > 0.8
    assert (probability[~drifted & (runs.far == 0)] < 0.5).all()
    # Calibrated: over the candidates the posteriors sum to about the drifts among them.
    candidates = runs.candidate
    assert probability[candidates].sum() == pytest.approx(
        (drifted & candidates).sum(), abs=0.1 * candidates.sum())
    # Deterministic, and the order of the runs does not matter.
    order = np.random.default_rng(1).permutation(len(runs))
    shuffled = DriftRuns(*(getattr(runs, n)[order] for n in
                           ("far", "lowest", "candidate")))
    again = fit_drift_mixture(shuffled, RulesConfig())
    np.testing.assert_allclose(again.probability(runs), probability, atol=1e-6)
    assert fit_drift_mixture(runs, RulesConfig()) == mixture


def test_a_dataset_without_drifts_learns_almost_no_drifted_runs():
    runs, _ = drawn_runs(120, 0, seed=2)
    mixture = fit_drift_mixture(runs, RulesConfig())
    assert mixture.learnt and mixture.share < 0.05
    # The mixture's drifted group is whatever the dataset's deepest, longest runs are: here a
    # sliver of the noise, so at most a run or two score over 0.5.
    assert (mixture.probability(runs) >= 0.5).sum() <= 2


def test_too_few_runs_are_scored_by_the_prior_mixture():
    config = RulesConfig()
    runs, _ = drawn_runs(10, 5)
    mixture = fit_drift_mixture(runs, config)
    assert not mixture.learnt and mixture == prior_mixture(config, 15, mixture.reason)
    assert "15 runs" in mixture.reason and str(config.drift_min_runs) in mixture.reason
    summary = mixture.summary()
    assert summary["learnt"] is False and summary["runs"] == 15 and summary["reason"]
    # Even odds, no opinion on depth: the far boxes alone decide, two of them (drift_min_far)
    # make a run likelier drifted, one does not.
    probe = DriftRuns(np.array([0, 1, 2, 8]), np.array([0.4, 0.0, 0.2, 0.1]),
                      np.array([False, False, True, True]))
    np.testing.assert_allclose(mixture.probability(probe), [0.12, 0.32, 0.63, 1.0], atol=0.01)
    assert fit_drift_mixture(runs, RulesConfig(drift_min_runs=10)).learnt


def test_pooled_scores_replace_each_drift_group_and_nothing_else():
    runs = DriftRuns(np.array([0, 6, 1, 3]), np.array([0.45, 0.05, 0.2, 0.1]),
                     np.array([False, True, False, True]))
    flags = pd.DataFrame({
        "kind": pd.array(["missing", "drift", "drift", "drift"], dtype="string"),
        "group": [0, 4, 4, 7], "score": [0.3, 0.0, 0.0, 0.0]})
    mixture = prior_mixture(RulesConfig())
    scored = with_drift_scores(flags, runs, mixture)
    expected = mixture.probability(DriftRuns(np.array([6, 3]), np.array([0.05, 0.1]),
                                             np.array([True, True])))
    np.testing.assert_allclose(scored["score"], [0.3, expected[0], expected[0], expected[1]])
    assert flags["score"].tolist() == [0.3, 0.0, 0.0, 0.0]  # the input is left alone
