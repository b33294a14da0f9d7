"""A scorer learnt from the dataset under review: positive-unlabelled learning over proposal
stretches (:class:`ElkanNotoClassifier`, :func:`cross_fitted_probabilities`).

The positives are proposal stretches that match GT tracks: annotated objects, as this detector
and tracker see them. The candidates (stretches no GT track explains) are unlabelled: some are
objects the annotators missed, some are false sources, tracker drift or hidden objects. Under
the usual assumption that the annotated objects are a random sample of the real ones (as far
as the features can tell), a classifier g(x) = P(labelled | x) of labelled against unlabelled
is proportional to P(real | x): g(x) = c P(real | x), c the share of real stretches that are
labelled, which is the mean of g over held-out positives (Elkan and Noto, 2008). So
P(real | x) = g(x) / c, clipped to [0, 1].

No stretch is scored by a model that saw it: the stretches are dealt into folds by group (the
proposal track they come from: the pieces of one track share its features), each fold's
stretches are scored by a model fitted on the other folds, with that model's own c from the
fold's held-out positives (the out-of-sample rule of cleanlab's ``find_label_issues``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class ElkanNotoClassifier:
    """P(real | x) from labelled positives and unlabelled examples, scikit-learn style.

    ``fit(X, labelled, sample_weight)`` fits g(x) = P(labelled | x) (a logistic regression on
    standardised features, ridge ``C``: lower trusts the features less and pulls g towards
    the labelled share; ``sample_weight``: how many units each example stands for, e.g. the
    boxes of a stretch); ``calibrate(X_positive, sample_weight)`` sets c = the (weighted) mean
    of g over positives the fit did not see; ``predict_proba(X)`` is then clip(g / c, 0, 1).
    Deterministic for a given ``random_state`` (the solver is deterministic; it is passed on
    for form).
    """

    def __init__(self, C: float = 1.0, random_state: int = 0):
        self.C = C
        self.random_state = random_state

    def fit(self, X: np.ndarray, labelled: np.ndarray,
            sample_weight: np.ndarray | None = None) -> ElkanNotoClassifier:
        from sklearn.linear_model import LogisticRegression

        labelled = np.asarray(labelled, dtype=bool)
        if labelled.all() or not labelled.any():
            raise ValueError("ElkanNotoClassifier.fit needs labelled and unlabelled examples")
        X = np.asarray(X, dtype=np.float64)
        weight = np.ones(len(labelled)) if sample_weight is None else np.asarray(
            sample_weight, dtype=np.float64)
        weight = weight / weight.mean()
        # Standardised with the weighted moments (a constant feature stays 0).
        self.mean_ = np.average(X, axis=0, weights=weight)
        spread = np.sqrt(np.average((X - self.mean_) ** 2, axis=0, weights=weight))
        self.scale_ = np.where(spread > 1e-12, spread, 1.0)
        self.model_ = LogisticRegression(C=self.C, solver="newton-cholesky", max_iter=100,
                                         random_state=self.random_state)
        self.model_.fit((X - self.mean_) / self.scale_, labelled, sample_weight=weight)
        self.c_ = float(np.average(labelled, weights=weight))
        return self

    def labelled_probability(self, X: np.ndarray) -> np.ndarray:
        """g(x) = P(labelled | x)."""
        z = (np.asarray(X, dtype=np.float64) - self.mean_) / self.scale_
        logit = z @ self.model_.coef_[0] + self.model_.intercept_[0]
        return 1.0 / (1.0 + np.exp(-logit))

    def calibrate(self, X_positive: np.ndarray,
                  sample_weight: np.ndarray | None = None) -> ElkanNotoClassifier:
        if len(X_positive):
            self.c_ = max(float(np.average(self.labelled_probability(X_positive),
                                           weights=sample_weight)), 1e-6)
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """P(real | x), clipped to [0, 1]."""
        return np.clip(self.labelled_probability(X) / self.c_, 0.0, 1.0)


@dataclass(frozen=True)
class CrossFit:
    """What :func:`cross_fitted_probabilities` did: the folds it used, each fold's c and each
    fold's calibrated model (for :func:`unseen_probabilities`)."""

    folds: int
    c: tuple[float, ...]
    models: tuple[ElkanNotoClassifier, ...] = field(default=(), compare=False, repr=False)


def unseen_probabilities(models: tuple[ElkanNotoClassifier, ...], X: np.ndarray) -> np.ndarray:
    """P(real | x) of examples no fold's fit saw (e.g. the stretches of a sequence outside a
    pooled fit): the mean over the cross-fit's fold models (``CrossFit.models``), each
    calibrated on positives it did not see, so the scores are out-of-sample as the folds'
    own are. Needs at least one model (else ``ValueError``)."""
    if not models:
        raise ValueError("unseen_probabilities needs the fold models of a fit")
    X = np.asarray(X, dtype=np.float64)
    return np.mean([model.predict_proba(X) for model in models], axis=0)


def fold_of_groups(labelled_groups: np.ndarray, unlabelled_groups: np.ndarray, folds: int,
                   random_state: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """Per labelled and unlabelled example, its fold (0 .. k-1), and k = min(``folds``, the
    number of groups holding unlabelled examples).

    Groups holding unlabelled examples are dealt round-robin first (in an order shuffled by
    ``random_state``), then the others, so every fold's training part holds unlabelled
    examples. A group's fold depends on the set of groups only: adding an example to an
    existing group moves no example to another fold."""
    unlabelled_set = np.unique(unlabelled_groups)
    others = np.setdiff1d(np.unique(labelled_groups), unlabelled_set)
    k = int(min(folds, len(unlabelled_set)))
    rng = np.random.default_rng(random_state)
    ordered = np.r_[rng.permutation(unlabelled_set), rng.permutation(others)]
    fold = np.arange(len(ordered)) % max(k, 1)
    order = np.argsort(ordered, kind="stable")
    keys = ordered[order]

    def lookup(groups: np.ndarray) -> np.ndarray:
        return fold[order[np.searchsorted(keys, groups)]]

    return lookup(np.asarray(labelled_groups)), lookup(np.asarray(unlabelled_groups)), k


def cross_fitted_probabilities(labelled: np.ndarray, unlabelled: np.ndarray,
                               labelled_groups: np.ndarray, unlabelled_groups: np.ndarray,
                               folds: int = 5, C: float = 1.0, random_state: int = 0,
                               labelled_weight: np.ndarray | None = None,
                               unlabelled_weight: np.ndarray | None = None
                               ) -> tuple[np.ndarray, CrossFit]:
    """P(real | x) of every unlabelled example (rows of ``unlabelled``), each from an
    :class:`ElkanNotoClassifier` fitted on the folds (:func:`fold_of_groups`) its group is not
    in and calibrated on the labelled examples of its own fold (on all held-out labelled
    examples where its fold holds none). ``*_weight``: how many units (boxes) each example
    stands for (1 each by default). Needs unlabelled examples in at least two groups."""
    labelled = np.asarray(labelled, dtype=np.float64)
    unlabelled = np.asarray(unlabelled, dtype=np.float64)
    labelled_weight = (np.ones(len(labelled)) if labelled_weight is None
                       else np.asarray(labelled_weight, dtype=np.float64))
    unlabelled_weight = (np.ones(len(unlabelled)) if unlabelled_weight is None
                         else np.asarray(unlabelled_weight, dtype=np.float64))
    labelled_fold, unlabelled_fold, k = fold_of_groups(labelled_groups, unlabelled_groups,
                                                       folds, random_state)
    if k < 2 or len(labelled) == 0:
        raise ValueError("cross-fitting needs labelled examples and unlabelled examples in at "
                         "least two groups")
    models = []
    held_out = np.zeros(len(labelled))
    for fold in range(k):
        train_l, train_u = labelled_fold != fold, unlabelled_fold != fold
        if not train_l.any():
            raise ValueError("cross-fitting needs labelled examples outside every fold")
        model = ElkanNotoClassifier(C, random_state).fit(
            np.vstack([labelled[train_l], unlabelled[train_u]]),
            np.r_[np.ones(train_l.sum(), bool), np.zeros(train_u.sum(), bool)],
            np.r_[labelled_weight[train_l], unlabelled_weight[train_u]])
        if (~train_l).any():
            held_out[~train_l] = model.labelled_probability(labelled[~train_l])
        models.append(model)
    pooled_c = max(float(np.average(held_out, weights=labelled_weight)), 1e-6)
    probability = np.zeros(len(unlabelled))
    constants = []
    for fold, model in enumerate(models):
        own = labelled_fold == fold
        model.c_ = (max(float(np.average(held_out[own], weights=labelled_weight[own])), 1e-6)
                    if own.any() else pooled_c)
        constants.append(model.c_)
        chosen = unlabelled_fold == fold
        if chosen.any():
            probability[chosen] = model.predict_proba(unlabelled[chosen])
    return probability, CrossFit(k, tuple(constants), tuple(models))


@dataclass(frozen=True)
class PooledFit:
    """What :func:`pooled_probabilities` did: what it cross-fitted by (``"sequence"`` or
    ``"proposal track"``), per sequence its fold (-1 where the folds are of proposal tracks),
    the folds used, each fold's c and each fold's calibrated model (for
    :func:`unseen_probabilities`)."""

    fold: tuple[int, ...]
    folds: int
    c: tuple[float, ...]
    by: str = "sequence"
    models: tuple[ElkanNotoClassifier, ...] = field(default=(), compare=False, repr=False)


def pooled_probabilities(positives: list[np.ndarray], candidates: list[np.ndarray],
                         positive_weights: list[np.ndarray], candidate_weights: list[np.ndarray],
                         folds: int = 5, C: float = 1.0, random_state: int = 0,
                         positive_groups: list[np.ndarray] | None = None,
                         candidate_groups: list[np.ndarray] | None = None
                         ) -> tuple[list[np.ndarray], PooledFit]:
    """P(real | x) of every candidate of every sequence (item i of each list: sequence i's
    feature rows and weights), from one positive-unlabelled fit pooled over the sequences and
    cross-fitted (:func:`cross_fitted_probabilities`). By default by sequence: no sequence's
    candidates are scored by a model that saw any row of that sequence, so a sequence's scores
    do not depend on its own rows. With ``*_groups`` (per sequence, the proposal track of each
    row) by proposal track within the pool instead, ``folds`` folds over the (sequence, track)
    pairs: for a pool of too few sequences to be folds, each stretch is scored by a model that
    saw the other tracks of every pooled sequence, its own sequence's too, but not its own
    track. Needs candidates in at least two groups (else ``ValueError``)."""
    width = next((len(block[0]) for block in positives + candidates if len(block)), 0)

    def stacked(blocks: list[np.ndarray]) -> np.ndarray:
        blocks = [np.asarray(block, dtype=np.float64).reshape(-1, width) for block in blocks]
        return np.vstack(blocks) if blocks else np.zeros((0, width))

    groups_l = np.repeat(np.arange(len(positives)), [len(block) for block in positives])
    groups_u = np.repeat(np.arange(len(candidates)), [len(block) for block in candidates])
    by_track = positive_groups is not None and candidate_groups is not None
    if by_track:
        # One group per (sequence, proposal track): the track ids, made unique across sequences.
        span = 1 + max((int(np.max(g)) for g in [*positive_groups, *candidate_groups]
                        if len(g)), default=0)
        groups_l = groups_l * span + np.concatenate(
            [np.asarray(g, np.int64) for g in positive_groups] or [np.zeros(0, np.int64)])
        groups_u = groups_u * span + np.concatenate(
            [np.asarray(g, np.int64) for g in candidate_groups] or [np.zeros(0, np.int64)])
    probability, fit = cross_fitted_probabilities(
        stacked(positives), stacked(candidates), groups_l, groups_u, folds, C, random_state,
        np.concatenate([np.asarray(w, np.float64) for w in positive_weights] or [np.zeros(0)]),
        np.concatenate([np.asarray(w, np.float64) for w in candidate_weights] or [np.zeros(0)]))
    ends = np.cumsum([len(block) for block in candidates])
    parts = np.split(probability, ends[:-1]) if len(candidates) else []
    if by_track:
        return parts, PooledFit(tuple(-1 for _ in positives), fit.folds, fit.c,
                                "proposal track", fit.models)
    # Every sequence holds positives, so this deals the groups as the fit did.
    sequence_fold, _, _ = fold_of_groups(np.arange(len(positives)), np.unique(groups_u), folds,
                                         random_state)
    return parts, PooledFit(tuple(int(f) for f in sequence_fold), fit.folds, fit.c,
                            models=fit.models)


__all__ = ["CrossFit", "ElkanNotoClassifier", "PooledFit", "cross_fitted_probabilities",
           "fold_of_groups", "pooled_probabilities", "unseen_probabilities"]
