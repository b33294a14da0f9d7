"""Re-rank the review queue from the reviewer's decisions: the scan's scores refitted with the
journal's decisions as labels (no I/O but reading the flags' dataset, in
:func:`flag_features`).

:func:`labels_from_decisions` turns the journal's effective decisions into one label per
decided flag (True: a real error, False: not one). :func:`rank_flags` fits a model on those
labels and rescores the undecided flags; decided flags keep the scan's score (``score ==
prior_score`` for them), so the ranked table differs from the scan's only where the model had
something to say, and a decision undone later finds its flag where the scan put it.

The model (:data:`MODEL_NAME`) is a ridge-penalised logistic regression with the scan's score
as its starting point: the logit of the scan's score is an offset, so with no labels the order
is the scan's, and the features can move a flag only as far as the labels support (the
penalty ``RankConfig.ridge`` pulls every coefficient to 0). It is fitted on units, the flags
of a group (one missing stretch or one track end, decided together) or, of a group longer than
:data:`UNIT_FLAGS`, each run of that many in frame order, separately for the kinds that add a
box, the kinds that remove one, and drift, since their evidence differs. Its features, per
unit:

* what the dataset says about the flags, measured by the ranking itself in the flags' dataset
  (:mod:`uavdt_refine.rank_features`: detection support, stray support, overlap with the
  annotation, the stretch's motion against the scene, its ends; with ``images``, what the
  frames show of the flags tied to a GT track, and of the stretches of those without one),
  so that flags from any tool can be ranked, not only the scan's;
* the flag's numeric evidence (the keys its kind writes; long-tailed counts on a log scale),
* the box geometry: log width and height, aspect, size against the sequence's flags, image
  position, and the unit's and its group's number of flags,
* the kind, the category and the sequence (one indicator each, penalised like the rest: a
  sequence whose flags the reviewer keeps rejecting sinks as a whole),
* the decided look-alikes nearby: how many accepted and how many rejected units of other
  groups of the same sequence lie close in the image and in time (a false source the
  reviewer rejected once tends to come back at the same place),
* the scan's logit itself, so that a score scale the labels disagree with is stretched or
  squeezed.

A kind with fewer than ``RankConfig.min_groups`` decided units keeps the scan's scores: so
few decisions cannot tell a pattern from chance (and the flags that move keep the scan's
order against that kind's undecided flags: no held-out pair checked the refit against them);
and a family's refit is used only where it orders held-out decisions better than the scan by
more than chance explains, and only as far as they support it (a share of its change in
logit; see :class:`RankConfig`).
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from statistics import NormalDist
from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from uavdt_refine.flags import (
    ADDING_KINDS,
    FLAG_COLUMNS,
    REMOVING_KINDS,
    evidence_numbers,
    normalise_flags,
)
from uavdt_refine.journal import FLAG_ACTIONS
from uavdt_refine.layout import DatasetRoot
from uavdt_refine.rank_features import (  # UNIT_FLAGS: the units' size, named here too
    UNIT_FLAGS,  # noqa: F401
    MeasuredFeatures,
    flag_units,
    image_features,
)
from uavdt_refine.track_edits import TRACK_ACTIONS, named_flags

MODEL_NAME = "ridge-logit-offset"
MODEL_REVISION = 6
"""Raised whenever the model changes what it computes, so that a version names one model."""
KIND_FAMILIES = {"adding": ADDING_KINDS, "removing": REMOVING_KINDS, "drift": ("drift",)}
SCORE_CLIP = 1e-4
TOP_OF_QUEUE = 100
MIRRORED_TEST_GROUPS = 3
"""Where the queue ranks nothing, the decided groups of each label from which a refit that
orders held-out pairs worse than ties is kept unless the loss is more than chance explains."""
REFIT_WEIGHTS = (0.125, 0.25, 0.5, 1.0)
"""The shares of the refit's change in logit a family's flags may take (the rest: the scan's
logit kept); the held-out decisions choose one, or none (see :class:`RankConfig`)."""
HELD_OUT_WEIGHTS = (0.0, *REFIT_WEIGHTS)
"""The weights the held-out pairs are scored at: the scan's order (0), then each refit weight."""


@dataclass(frozen=True)
class RankConfig:
    """Settings of the re-ranking model.

    ``ridge``: the penalty on every coefficient, in units of one decided unit (a group, or
    ``UNIT_FLAGS`` flags of a longer one); higher keeps the scan's order longer (more labels
    needed to move a flag), lower follows few labels further (and their noise).
    ``min_groups``: a kind's flags move once this many of its units are decided (before, they
    keep the scan's score: a handful of decisions is too little to tell a pattern from
    chance). ``neighbour_pixels``: how far (centre distance, in box sizes) a decided unit of
    another group still counts as a look-alike nearby; ``neighbour_frames``: the same in
    frames between the two stretches.

    ``confidence``, ``folds``, ``max_groups_left_out``: whether, and how far, a family's flags
    move is decided on decided units the refit did not see. Each is scored by a model fitted
    without its group: with more than ``max_groups_left_out`` decided groups, the groups are
    cut in ``folds`` folds and the pairs (one unit with a real error, one with a false flag)
    are those within a fold; with fewer, every pair is scored by a model fitted without both
    units' groups (leave-group-pair-out). Of the shares :data:`REFIT_WEIGHTS` of the refit's
    change, the one that orders the held-out pairs best is used if it orders them better than
    the scan's score by more than chance explains: its gain in the area under the ROC curve
    must exceed the one-sided ``confidence`` quantile of Student's t (degrees of freedom: the
    decided groups of the rarer label) times the gain's standard error had the refit been no
    better, the decided groups taken as the independent draws. Else the family keeps the
    scan's order. Where the queue ranks nothing (the family's flags all have one score) there
    is no order to keep: the refit is used once the held-out pairs hold two groups of each
    label and it orders them no worse than ties (from three of each: no worse by more than
    chance explains, the same t test mirrored), and before that (nothing to check on) on
    false flags of at least a unit's worth, as with rejects alone (a few false flags inside
    an accepted stretch are not enough). With one label there are no
    pairs to check on: rejects alone move the flags (their look-alikes sink), accepts alone do
    not (they say nothing about what a false flag looks like). Higher ``confidence`` keeps the
    scan's order until the decisions show the refit better more clearly (more decisions
    before the queue moves); lower follows a refit that is better on fewer groups, and more
    often one that is worse.
    """

    ridge: float = 2.0
    neighbour_pixels: float = 3.0
    neighbour_frames: float = 150.0
    newton_steps: int = 25
    min_groups: int = 5
    confidence: float = 0.9
    folds: int = 5
    max_groups_left_out: int = 12

    def __post_init__(self) -> None:
        for name in ("ridge", "neighbour_pixels", "neighbour_frames"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"RankConfig.{name} must be a positive number, got {value!r}")
        if self.min_groups < 1:
            raise ValueError(f"RankConfig.min_groups must be >= 1, got {self.min_groups}")
        if self.folds < 2:
            raise ValueError(f"RankConfig.folds must be >= 2, got {self.folds}")
        if not 0.5 <= self.confidence < 1:
            raise ValueError(f"RankConfig.confidence must lie in [0.5, 1), got "
                             f"{self.confidence!r}")
        if self.max_groups_left_out < 0:
            raise ValueError(f"RankConfig.max_groups_left_out must be >= 0, got "
                             f"{self.max_groups_left_out}")
        if self.newton_steps < 1:
            raise ValueError(f"RankConfig.newton_steps must be >= 1, got {self.newton_steps}")


@dataclass(frozen=True)
class Ranking:
    """The flags rescored. ``table``: the flags' columns in order and dtypes, ``score`` the new
    score, then ``prior_score`` (the scan's); rows in the input's order. ``version``: names the
    model, its settings, the flags and the labels (same inputs, same version). ``summary``:
    labels used per kind, how far the top of the undecided queue moved, the version."""

    table: pd.DataFrame
    version: str
    summary: dict[str, Any] = field(default_factory=dict)


def labels_from_decisions(flags: pd.DataFrame, decisions: pd.DataFrame) -> pd.Series:
    """One bool per decided flag (index ``flag_id``, ascending): True for a real error
    (accepted, edited, accepted with its group, or fixed by a track edit made from it or
    covering it), False for a rejected flag. ``decisions`` is
    :meth:`~uavdt_refine.journal.Journal.effective_decisions`: undone decisions are already
    gone; of the decisions naming one flag the latest counts. Undecided flags are absent.
    Raises ValueError when a decision names a flag the table does not hold."""
    action = decisions["action"].astype(str).to_numpy()
    direct = np.isin(action, FLAG_ACTIONS)
    ids = [decisions["decision_id"].to_numpy(np.int64)[direct]]
    named = [decisions["flag_id"].to_numpy(np.int64)[direct]]
    real = [action[direct] != "reject"]
    edits = decisions[np.isin(action, TRACK_ACTIONS)]
    for row in edits[["decision_id", "flag_id", "action", "payload"]].itertuples(index=False):
        covered = named_flags(str(row.action), int(row.flag_id), row.payload or {})
        ids.append(np.full(len(covered), int(row.decision_id), dtype=np.int64))
        named.append(np.asarray(covered, dtype=np.int64))
        real.append(np.ones(len(covered), dtype=bool))
    claims = pd.DataFrame({"decision_id": np.concatenate(ids), "flag_id": np.concatenate(named),
                           "real": np.concatenate(real)})
    unknown = claims[~claims["flag_id"].isin(flags["flag_id"].to_numpy(np.int64))]
    if len(unknown):
        first = unknown.sort_values("decision_id").iloc[0]
        raise ValueError(f"decision {int(first['decision_id'])} names flag "
                         f"{int(first['flag_id'])}, which the flags table does not hold")
    latest = claims.sort_values(["flag_id", "decision_id"], kind="stable").drop_duplicates(
        "flag_id", keep="last")
    return pd.Series(latest["real"].to_numpy(bool), index=pd.Index(
        latest["flag_id"].to_numpy(np.int64), dtype="int64", name="flag_id"), name="real")


# --- features ----------------------------------------------------------------------------------


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, SCORE_CLIP, 1 - SCORE_CLIP)
    return np.log(p / (1 - p))


def _evidence_matrix(evidence: pd.Series) -> np.ndarray:
    """The numeric (and boolean) evidence keys as columns, keys in name order (NaN where a flag
    lacks the key); non-negative long-tailed keys on log1p."""
    values = evidence_numbers(evidence)
    if not values:
        return np.zeros((len(evidence), 0))
    matrix = np.column_stack([values[name] for name in sorted(values)]).astype(np.float64)
    matrix[~np.isfinite(matrix)] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column: no rows have it
        low, high = np.nanmin(matrix, axis=0), np.nanmax(matrix, axis=0)
    long_tailed = (low >= 0) & (high > 10)
    matrix[:, long_tailed] = np.log1p(matrix[:, long_tailed])
    return matrix


def _geometry(part: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Per flag: (features, [centre x, centre y, size]) from its box."""
    width = np.maximum(part["width"].to_numpy(np.float64), 1e-3)
    height = np.maximum(part["height"].to_numpy(np.float64), 1e-3)
    cx = part["left"].to_numpy(np.float64) + width / 2
    cy = part["top"].to_numpy(np.float64) + height / 2
    size = np.sqrt(width * height)
    sequence = part["sequence"].astype(str)
    median_size = pd.Series(size).groupby(sequence.to_numpy()).transform("median").to_numpy()
    extent_x = pd.Series(cx + width / 2).groupby(sequence.to_numpy()).transform("max")
    extent_y = pd.Series(cy + height / 2).groupby(sequence.to_numpy()).transform("max")
    features = np.column_stack([
        np.log(width), np.log(height), np.log(width / height), np.log(size / median_size),
        cx / np.maximum(extent_x.to_numpy(), 1.0), cy / np.maximum(extent_y.to_numpy(), 1.0)])
    return features, np.column_stack([cx, cy, size])


def _indicators(values: np.ndarray) -> np.ndarray:
    levels = np.unique(values)
    return (values[:, None] == levels[None, :]).astype(np.float64)


@dataclass(frozen=True)
class _Groups:
    """One family's flags gathered in units (label-free): a unit is a group's flags, or, of a
    longer group, each run of ``UNIT_FLAGS`` of them in frame order; per unit the mean
    features."""

    flag_ids: np.ndarray      # per flag of the family
    prior: np.ndarray         # per flag: the scan's score
    rows: np.ndarray          # per flag: its unit's row
    dense: np.ndarray         # per unit: standardised numeric features
    indicators: np.ndarray    # per unit: kind, category, sequence indicators
    prior_logit: np.ndarray   # per unit
    place: np.ndarray         # per unit: centre x, centre y, size, first frame, last frame
    sequence: np.ndarray      # per unit
    kind: np.ndarray          # per unit
    group: np.ndarray         # per unit: its group's number (0 ..)


def _gather(part: pd.DataFrame, evidence: np.ndarray) -> Callable[[np.ndarray], _Groups]:
    """The family's units from its flags and their evidence (:func:`_evidence_matrix`): all
    but the dataset's measured features, which the returned function takes (per flag, as
    :func:`~uavdt_refine.rank_features.dataset_features` gives them) to finish the
    :class:`_Groups`; so the flags' part is done while the dataset is being measured."""
    group_of_flag, group_values, rows = flag_units(part)
    count = np.bincount(rows).astype(np.float64)
    group_count = np.bincount(group_of_flag).astype(np.float64)[group_values]

    def mean(values: np.ndarray) -> np.ndarray:
        values = values.reshape(len(rows), -1)
        out = np.empty((len(group_values), values.shape[1]))
        for column in range(values.shape[1]):
            present = np.isfinite(values[:, column])
            total = np.bincount(rows[present], values[present, column], len(group_values))
            seen = np.bincount(rows[present], minlength=len(group_values))
            out[:, column] = np.where(seen > 0, total / np.maximum(seen, 1), np.nan)
        return out

    geometry, place = _geometry(part)
    frame = part["frame"].to_numpy(np.float64)
    first = np.full(len(group_values), np.inf)
    last = np.full(len(group_values), -np.inf)
    np.minimum.at(first, rows, frame)
    np.maximum.at(last, rows, frame)
    own = np.column_stack([mean(evidence), mean(geometry), np.log(count), np.log(group_count)])
    first_row = np.unique(rows, return_index=True)[1]
    kind = part["kind"].astype(str).to_numpy()[first_row]
    sequence = part["sequence"].astype(str).to_numpy()[first_row]
    category = part["category"].to_numpy(np.int64)[first_row]
    prior = part["score"].to_numpy(np.float64)
    flag_ids = part["flag_id"].to_numpy(np.int64)
    indicators = np.column_stack([_indicators(kind), _indicators(category),
                                  _indicators(sequence)])
    prior_logit = mean(_logit(prior))[:, 0]
    unit_place = np.column_stack([mean(place), first, last])

    def with_measured(measured: np.ndarray) -> _Groups:
        dense = np.column_stack([own, mean(measured)])
        finite = np.isfinite(dense)
        seen = finite.sum(axis=0)
        column_mean = np.where(finite, dense, 0.0).sum(axis=0) / np.maximum(seen, 1)
        dense = np.where(finite, dense, column_mean)
        spread = dense.std(axis=0)
        dense = np.where(spread > 1e-9, (dense - column_mean) / np.where(spread > 1e-9, spread,
                                                                         1), 0.0)
        return _Groups(flag_ids=flag_ids, prior=prior, rows=rows, dense=dense,
                       indicators=indicators, prior_logit=prior_logit, place=unit_place,
                       sequence=sequence, kind=kind, group=group_values)

    return with_measured


@dataclass(frozen=True)
class FlagFeatures:
    """What :func:`rank_flags` derives from the flags alone (not from the labels): compute it
    once with :func:`flag_features` to re-rank the same flags often (the review app, a
    benchmark); :func:`rank_flags` builds it itself when not given one."""

    flags: pd.DataFrame
    digest: str
    families: dict[str, _Groups]
    positions: dict[str, np.ndarray]


def flag_features(flags: pd.DataFrame, dataset: DatasetRoot | str | os.PathLike | None = None,
                  detections: str | os.PathLike | None = None, jobs: int = 1,
                  images: bool = False,
                  measuring: MeasuredFeatures | None = None) -> FlagFeatures:
    """The label-free part of the ranking for ``flags`` (a flags table). ``dataset``: the
    flags' dataset (root or :class:`~uavdt_refine.layout.DatasetRoot`), in which the
    ranking measures its own features of every flag
    (:func:`uavdt_refine.rank_features.dataset_features`; ``detections``: which detections,
    see :func:`~uavdt_refine.rank_features.detections_folder`; ``jobs``: worker processes
    measuring the sequences); None: the flags' own columns only. ``images``: also the image
    cues in the dataset's frames (:func:`~uavdt_refine.rank_features.image_features`; each
    frame a flag asks for is decoded once, some 10 ms a frame; nothing where there are no
    frames). ``measuring``: the dataset's measurement already started on these flags (the
    dataset's arguments then serve the image cues alone)."""
    flags = normalise_flags(flags)
    if measuring is None and dataset is not None:
        measuring = MeasuredFeatures.start(dataset, flags, detections, jobs=jobs)
    # The flags' own part first: the workers measure the dataset's meanwhile.
    with measuring or contextlib.nullcontext():
        digest = hashlib.sha256(pd.util.hash_pandas_object(flags, index=False).to_numpy()
                                .tobytes())
        kinds = flags["kind"].astype(str).to_numpy()
        chosen = {name: np.flatnonzero(np.isin(kinds, family))
                  for name, family in KIND_FAMILIES.items()}
        gathered = {name: _gather(flags.iloc[rows], _evidence_matrix(flags["evidence"].iloc[
                    rows])) for name, rows in chosen.items() if len(rows)}
        cues = (image_features(dataset, flags, detections, conventions=(
                    measuring.conventions if measuring is not None else None))
                if images and dataset is not None else None)
        if measuring is None:
            measured = np.zeros((len(flags), 0))
        else:
            measured = measuring.result()
            if cues is not None:
                measured = np.column_stack([measured, cues])
            digest.update(np.ascontiguousarray(measured).tobytes())
    families = {name: finish(measured[chosen[name]]) for name, finish in gathered.items()}
    positions = {name: chosen[name] for name in gathered}
    return FlagFeatures(flags=flags, digest=digest.hexdigest(), families=families,
                        positions=positions)


def _label_counts(groups: _Groups, labels: pd.Series) -> tuple[np.ndarray, np.ndarray,
                                                               np.ndarray]:
    """Per group: decided flags labelled real, not real; per flag: decided."""
    label = labels.reindex(groups.flag_ids)
    decided = label.notna().to_numpy()
    is_real = decided & label.fillna(False).to_numpy(dtype=bool)
    size = len(groups.kind)
    real = np.bincount(groups.rows[is_real], minlength=size).astype(np.float64)
    not_real = np.bincount(groups.rows[decided & ~is_real], minlength=size).astype(np.float64)
    return real, not_real, decided


def _neighbours(groups: _Groups, real: np.ndarray, not_real: np.ndarray,
                config: RankConfig) -> np.ndarray:
    """Per group: log1p of the kernel-weighted count of decided real / not-real groups of the
    same sequence nearby in the image and in time (itself excluded)."""
    out = np.zeros((len(groups.kind), 2))
    share = real + not_real
    decided = np.flatnonzero(share > 0)
    if len(decided) == 0:
        return out
    real_share = real[decided] / share[decided]
    for sequence in np.unique(groups.sequence[decided]):
        mine = np.flatnonzero(groups.sequence == sequence)
        theirs = decided[groups.sequence[decided] == sequence]
        a, b = groups.place[mine], groups.place[theirs]
        scale = config.neighbour_pixels * (a[:, None, 2] + b[None, :, 2]) / 2
        distance = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
        apart = np.maximum(0.0, np.maximum(a[:, None, 3] - b[None, :, 4],
                                           b[None, :, 3] - a[:, None, 4]))
        kernel = np.exp(-0.5 * (distance / scale) ** 2 - apart / config.neighbour_frames)
        kernel[groups.group[mine][:, None] == groups.group[theirs][None, :]] = 0.0
        weights = real_share[groups.sequence[decided] == sequence]
        out[mine, 0] = kernel @ weights
        out[mine, 1] = kernel @ (1 - weights)
    return np.log1p(out)


def _fit(design: np.ndarray, offset: np.ndarray, positive: np.ndarray, negative: np.ndarray,
         ridge: float, steps: int) -> np.ndarray:
    """Newton's method, with step halving, on the ridge-penalised logistic log-loss with an
    offset; each example stands for ``positive`` real and ``negative`` not-real decisions."""
    total = positive + negative

    def loss(beta: np.ndarray) -> float:
        z = offset + design @ beta
        return float(np.sum(total * np.logaddexp(0, z) - positive * z)
                     + ridge / 2 * beta @ beta)

    beta = np.zeros(design.shape[1])
    penalty = ridge * np.eye(design.shape[1])
    current = loss(beta)
    for _ in range(steps):
        p = 1 / (1 + np.exp(-(offset + design @ beta)))
        gradient = design.T @ (total * p - positive) + ridge * beta
        hessian = (design * (total * p * (1 - p))[:, None]).T @ design + penalty
        step = np.linalg.solve(hessian, gradient)
        length = 1.0
        while length > 1e-4:
            trial = beta - length * step
            value = loss(trial)
            if value <= current:
                break
            length /= 2
        else:
            break
        beta, improvement, current = trial, current - value, value
        if improvement < 1e-6 * (1 + abs(current)):
            break
    return beta


def _t_quantile(level: float, df: int) -> float:
    """Student's t quantile: exact for 1 and 2 degrees of freedom, else the Cornish-Fisher
    expansion about the normal quantile (within 0.1% from 3 on; no SciPy import in the
    ranking's path)."""
    if df == 1:
        return math.tan(math.pi * (level - 0.5))
    if df == 2:
        return (2 * level - 1) / math.sqrt(2 * level * (1 - level))
    z = NormalDist().inv_cdf(level)
    return (z + (z ** 3 + z) / (4 * df) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * df ** 2)
            + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * df ** 3)
            + (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z)
            / (92160 * df ** 4))


def _pair_wins(scores: np.ndarray, positive: np.ndarray,
               negative: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per unit, the weight of the pairs (one real unit, one not) it is ordered right in, ties
    half: as a real one, against the not-real weight scored below it; as a not-real one,
    against the real weight scored above it (each pair weighted by both units' decisions)."""
    scores = np.round(scores, 9)  # equal scores whose means differ in the last bits tie
    levels, at = np.unique(scores, return_inverse=True)
    at = at.reshape(-1)
    negative_at = np.bincount(at, negative, len(levels))
    positive_at = np.bincount(at, positive, len(levels))
    negative_below = np.cumsum(negative_at) - negative_at
    positive_above = positive_at.sum() - np.cumsum(positive_at)
    return (positive * (negative_below + negative_at / 2)[at],
            negative * (positive_above + positive_at / 2)[at])


@dataclass(frozen=True)
class _HeldOut:
    """Held-out pairs of decided units: per unit and per refit weight (0 first: the scan's
    order), the pairs' weight it is ordered right in, as a real unit (``wins_real``) and as a
    not-real one (``wins_false``); per unit the pairs' weight it takes part in (``pairs_real``,
    ``pairs_false``)."""

    wins_real: np.ndarray    # (weights, units)
    wins_false: np.ndarray
    pairs_real: np.ndarray   # (units,)
    pairs_false: np.ndarray

    @classmethod
    def empty(cls, units: int) -> _HeldOut:
        """No pairs yet, for ``units`` units and the weights of :data:`HELD_OUT_WEIGHTS`."""
        return cls(np.zeros((len(HELD_OUT_WEIGHTS), units)),
                   np.zeros((len(HELD_OUT_WEIGHTS), units)), np.zeros(units), np.zeros(units))


def _groups_left_out(design: np.ndarray, offset: np.ndarray, positive: np.ndarray,
                     negative: np.ndarray, group: np.ndarray, config: RankConfig) -> _HeldOut:
    """The held-out pairs on few decided groups: every pair of a unit with a real error and
    one with a false flag, scored by a model fitted on the units of the other groups (neither
    unit's group seen: leave-group-pair-out; the two scores of a pair come from one model, so
    its order is a fair test of it)."""
    held_out = _HeldOut.empty(len(offset))
    wins_real, wins_false = held_out.wins_real, held_out.wins_false
    pairs_real, pairs_false = held_out.pairs_real, held_out.pairs_false
    real_units, false_units = np.flatnonzero(positive > 0), np.flatnonzero(negative > 0)
    i, j = np.meshgrid(real_units, false_units, indexing="ij")
    i, j = i.ravel(), j.ravel()
    keep = i != j
    i, j = i[keep], j[keep]
    held_of_pair = np.stack([np.minimum(group[i], group[j]), np.maximum(group[i], group[j])],
                            axis=1)
    left_out, pair_set = np.unique(held_of_pair, axis=0, return_inverse=True)
    pair_set = pair_set.reshape(-1)
    for number, held in enumerate(left_out):
        train = ~np.isin(group, held)
        beta = _fit(design[train], offset[train], positive[train], negative[train],
                    config.ridge, config.newton_steps)
        shift = design @ beta
        mine = pair_set == number
        a, b = i[mine], j[mine]
        weight = positive[a] * negative[b]
        np.add.at(pairs_real, a, weight)
        np.add.at(pairs_false, b, weight)
        for row, share in enumerate(HELD_OUT_WEIGHTS):
            score = np.round(offset + share * shift, 9)
            right = weight * ((score[a] > score[b]) + 0.5 * (score[a] == score[b]))
            np.add.at(wins_real[row], a, right)
            np.add.at(wins_false[row], b, right)
    return held_out


def _held_out_check(design: np.ndarray, offset: np.ndarray, positive: np.ndarray,
                    negative: np.ndarray, group: np.ndarray, config: RankConfig) -> _HeldOut:
    """The held-out pairs on many decided groups: the groups in ``config.folds`` folds (by
    position: every k-th group, all units of a group in one fold), each fold's units scored by
    a model fitted on the others; the pairs are those of units within a fold (a fold's model
    is compared with itself only: pooling the folds' scores would rank each fold's
    intercept, which leaving labels out shifts against them)."""
    held_out = _HeldOut.empty(len(offset))
    wins_real, wins_false = held_out.wins_real, held_out.wins_false
    pairs_real, pairs_false = held_out.pairs_real, held_out.pairs_false
    fold = np.unique(group, return_inverse=True)[1].reshape(-1) % config.folds
    for k in range(config.folds):
        test = fold == k
        if positive[test].sum() <= 0 or negative[test].sum() <= 0:
            continue
        train = ~test
        beta = _fit(design[train], offset[train], positive[train], negative[train],
                    config.ridge, config.newton_steps)
        shift = design[test] @ beta
        pairs_real[test] = positive[test] * negative[test].sum()
        pairs_false[test] = negative[test] * positive[test].sum()
        for row, share in enumerate(HELD_OUT_WEIGHTS):
            wins_real[row, test], wins_false[row, test] = _pair_wins(
                offset[test] + share * shift, positive[test], negative[test])
    return held_out


def _refit_weight(held: _HeldOut, positive: np.ndarray, negative: np.ndarray,
                  group: np.ndarray, unordered: bool, config: RankConfig) -> dict[str, Any]:
    """How far the refit moves the family's flags: the weight of :data:`REFIT_WEIGHTS` whose
    held-out pairs it orders best (the largest of equals), if its gain over the scan's order
    (in the area under the ROC curve over the held-out pairs) is more than chance explains;
    else 0 (the scan's order). Chance: the decided groups are the independent draws, each
    group's part of the gain (the pairs of its units, on the side of their label: DeLong's
    projection, a group's units together) as likely to be a loss had the refit been no
    better; the gain must exceed the one-sided ``config.confidence`` quantile of Student's t
    (degrees of freedom: the rarer label's groups) times the root of those parts' sum of
    squares. So a few groups of one label cannot carry the refit however well it orders
    them: two false groups give each half the gain. ``unordered``: the family's flags all
    have one score (the queue ranks nothing): there is no order to keep, and the refit is
    used unless it orders the held-out pairs worse than ties, once they hold two groups of
    each label (a model fitted without one group then still sees both), and from
    :data:`MIRRORED_TEST_GROUPS` of each unless worse by more than chance explains (the same
    t test, mirrored); before, on false flags of at least a unit's worth (as rejects alone
    are)."""
    total = held.pairs_real.sum()
    if total <= 0:
        return {"refit": False, "weight": 0.0}
    accuracy = held.wins_real.sum(axis=1) / total
    gains = accuracy[1:] - accuracy[0]
    best = int(np.flatnonzero(gains == gains.max())[-1])
    gain = float(gains[best])
    spread = 0.0
    real_groups = np.unique(group[positive > 0])
    false_groups = np.unique(group[negative > 0])
    for groups_of_label, wins, pairs in ((real_groups, held.wins_real, held.pairs_real),
                                         (false_groups, held.wins_false, held.pairs_false)):
        taking_part = pairs > 0
        per_group = np.bincount(np.searchsorted(groups_of_label, group[taking_part]),
                                (wins[best + 1] - wins[0])[taking_part], len(groups_of_label))
        spread += float(per_group @ per_group)
    error = math.sqrt(spread) / total
    freedom = min(len(real_groups), len(false_groups))
    if unordered:
        # Ties are no order to fall back on: the refit is dropped only where it orders the
        # held-out pairs worse than ties by more than chance explains (the mirror of the
        # test below), from MIRRORED_TEST_GROUPS groups of each label; with two, no worse
        # than ties (any loss is within chance there). One group of a label leaves nothing
        # to check on (a model fitted without it has never seen that label): as with rejects
        # alone, the false flags' look-alikes sink, once they are a decision's worth (a unit;
        # a few false flags inside an accepted stretch are not).
        needed = (-_t_quantile(config.confidence, freedom) * error
                  if freedom >= MIRRORED_TEST_GROUPS else 0.0)
        used = bool(gain >= needed if freedom >= 2 else negative.sum() >= 1)
    else:
        needed = _t_quantile(config.confidence, freedom) * error
        used = bool(gain > needed)
    return {"refit": used, "weight": REFIT_WEIGHTS[best] if used else 0.0,
            "scan_auc": round(float(accuracy[0]), 4),
            "refit_auc": round(float(accuracy[best + 1]), 4),
            "needed_gain": round(float(needed), 4), "rarer_label_groups": freedom}


def _rescore_family(groups: _Groups, labels: pd.Series,
                    config: RankConfig) -> tuple[np.ndarray, dict[str, Any]]:
    """New scores for one family's flags (decided flags and unlabelled kinds: the scan's), and
    the held-out check that decided whether the refit is used (see :class:`RankConfig`)."""
    real, not_real, flag_decided = _label_counts(groups, labels)
    share = real + not_real
    decided = share > 0
    if not decided.any():
        return groups.prior, {"groups": 0, "refit": False}
    near = _neighbours(groups, real, not_real, config)
    design = np.column_stack([np.ones(len(decided)), groups.dense, near, groups.indicators,
                              groups.prior_logit])
    # A decided unit counts as one decision however many flags it has; its labels split it.
    weight = 1 / np.maximum(share[decided], 1)
    positive, negative = real[decided] * weight, not_real[decided] * weight
    decided_groups = len(np.unique(groups.group[decided]))
    # With one label there are no pairs to check on: rejects alone are used (they say where
    # false flags are: their look-alikes sink), accepts alone are not (they say nothing about
    # what a false flag looks like).
    rejects_alone = bool(positive.sum() == 0 and negative.sum() > 0)
    check: dict[str, Any] = {"groups": decided_groups, "units": int(decided.sum()),
                             "refit": rejects_alone, "weight": float(rejects_alone)}
    if positive.sum() > 0 and negative.sum() > 0:
        held_out = (_groups_left_out if decided_groups <= config.max_groups_left_out
                    else _held_out_check)
        check.update(_refit_weight(
            held_out(design[decided], groups.prior_logit[decided], positive, negative,
                     groups.group[decided], config),
            positive, negative, groups.group[decided], bool(np.ptp(groups.prior) == 0),
            config))
    if not check["refit"]:
        return groups.prior, check
    beta = _fit(design[decided], groups.prior_logit[decided], positive, negative,
                config.ridge, config.newton_steps)
    kinds, counts = np.unique(groups.kind[decided], return_counts=True)
    labelled_kinds = kinds[counts >= config.min_groups]
    moved = np.isin(groups.kind, labelled_kinds)[groups.rows] & ~flag_decided
    # Each flag moves by its unit's change in logit, so the flags of a unit keep their order.
    shift = check["weight"] * (design @ beta)[groups.rows]
    new = 1 / (1 + np.exp(-(_logit(groups.prior) + shift)))
    return np.where(moved, _kept_between(new, groups.prior, moved, ~moved & ~flag_decided),
                    groups.prior), check


def _kept_between(new: np.ndarray, prior: np.ndarray, moved: np.ndarray,
                  fixed: np.ndarray) -> np.ndarray:
    """The moved flags' new scores held strictly between the scores of the undecided flags the
    refit leaves (``fixed``: kinds with too few decisions) next above and below their own:
    no held-out pair checked the refit against those kinds, so it keeps the scan's order
    against them, except against fixed flags of a moved flag's own score (the scan ordered
    those by nothing). Where the queue ranks nothing this changes nothing."""
    levels = np.unique(prior[fixed])
    if not len(levels):
        return new
    below = np.searchsorted(levels, prior, "left") - 1
    above = np.searchsorted(levels, prior, "right")
    low = np.where(below >= 0, np.nextafter(levels[np.maximum(below, 0)], np.inf), -np.inf)
    high = np.where(above < len(levels),
                    np.nextafter(levels[np.minimum(above, len(levels) - 1)], -np.inf), np.inf)
    return np.where(moved, np.clip(new, low, high), new)


# --- the entry point ---------------------------------------------------------------------------


def _version(features: FlagFeatures, labels: pd.Series, config: RankConfig,
             random_state: int) -> str:
    digest = hashlib.sha256()
    digest.update(f"{MODEL_NAME}/{MODEL_REVISION}/{config!r}/{random_state}/"
                  f"{features.digest}\n".encode())
    digest.update(labels.index.to_numpy(np.int64).tobytes())
    digest.update(labels.to_numpy(bool).tobytes())
    return f"{MODEL_NAME}-{MODEL_REVISION}-{digest.hexdigest()[:12]}"


def _queue(table: pd.DataFrame, column: str) -> np.ndarray:
    """Flag ids in queue order by ``column`` (the review app's order: score, then sequence,
    frame, flag id)."""
    sequence = pd.Categorical(table["sequence"].astype(str)).codes  # codes in name order
    flag_id = table["flag_id"].to_numpy()
    return flag_id[np.lexsort((flag_id, table["frame"].to_numpy(), sequence,
                               -table[column].to_numpy()))]


def rank_flags(flags: pd.DataFrame, labels: pd.Series, *, random_state: int = 0,
               config: RankConfig | None = None, features: FlagFeatures | None = None,
               dataset: DatasetRoot | str | os.PathLike | None = None,
               detections: str | os.PathLike | None = None) -> Ranking:
    """Rescore ``flags`` (a flags table) with ``labels`` (:func:`labels_from_decisions`).

    ``features``: :func:`flag_features` of these flags, computed earlier (they are checked to
    be for the same flags); else they are computed here, measured in ``dataset`` with
    ``detections`` (see :func:`flag_features`). Deterministic: the same flags, dataset, labels
    and settings give an identical table and version (``random_state`` is part of the version;
    the fit itself draws nothing at random)."""
    config = config or RankConfig()
    if features is None:
        features = flag_features(flags, dataset, detections)
    elif not np.array_equal(features.flags["flag_id"].to_numpy(),
                            flags["flag_id"].to_numpy(np.int64)) or not np.array_equal(
            features.flags["score"].to_numpy(), flags["score"].to_numpy(np.float64)):
        raise ValueError("rank_flags: the features were computed for other flags")
    flags = features.flags
    labels = labels[labels.index.isin(flags["flag_id"])].sort_index()
    score = flags["score"].to_numpy(np.float64).copy()
    # One BLAS thread: the matrices are small, threads only contend with the caller's (30x
    # slower on a busy machine), and one thread sums in the same order on every machine.
    checks = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for name, groups in features.families.items():
            score[features.positions[name]], checks[name] = _rescore_family(groups, labels,
                                                                            config)
    table = flags.assign(score=score, prior_score=flags["score"].to_numpy(np.float64))
    table = table[[*FLAG_COLUMNS, "prior_score"]]
    version = _version(features, labels, config, random_state)
    summary = _summary(table, labels, version)
    summary["families"] = checks
    return Ranking(table=table, version=version, summary=summary)


def _summary(table: pd.DataFrame, labels: pd.Series, version: str) -> dict[str, Any]:
    kind = table.set_index("flag_id")["kind"].astype(str)
    per_kind: dict[str, dict[str, int]] = {}
    for flag_kind, real in zip(kind.reindex(labels.index).tolist(), labels.tolist(),
                               strict=True):
        entry = per_kind.setdefault(flag_kind, {"real": 0, "not_real": 0})
        entry["real" if real else "not_real"] += 1
    undecided = table[~table["flag_id"].isin(labels.index)]
    before, after = _queue(undecided, "prior_score"), _queue(undecided, "score")
    top = min(TOP_OF_QUEUE, len(undecided))
    rank_before = pd.Series(np.arange(len(before)), index=before)
    shift = np.abs(rank_before.reindex(after[:top]).to_numpy() - np.arange(top))
    return {"version": version, "labels": dict(sorted(per_kind.items())),
            "undecided": len(undecided),
            "top": {"size": top,
                    "new_in_top": int(top - len(np.intersect1d(before[:top], after[:top]))),
                    "median_places_moved": float(np.median(shift)) if top else 0.0}}
