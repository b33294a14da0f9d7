"""Re-rank the review queue from the reviewer's decisions: the scan's scores refitted with the
journal's decisions as labels (pure functions, no I/O).

:func:`labels_from_decisions` turns the journal's effective decisions into one label per
decided flag (True: a real error, False: not one). :func:`rank_flags` fits a model on those
labels and rescores the undecided flags; decided flags keep the scan's score (``score ==
prior_score`` for them), so the ranked table differs from the scan's only where the model had
something to say, and a decision undone later finds its flag where the scan put it.

The model (:data:`MODEL_NAME`) is a ridge-penalised logistic regression with the scan's score
as its starting point: the logit of the scan's score is an offset, so with no labels the order
is the scan's, and the features can move a flag only as far as the labels support (the
penalty ``RankConfig.ridge`` pulls every coefficient to 0). It is fitted on groups (the flags
of one group, one missing stretch or one track end, are decided together and share a score),
separately for the kinds that add a box, the kinds that remove one, and drift, since their
evidence differs. Its features:

* the flag's numeric evidence (the keys its kind writes; long-tailed counts on a log scale),
* the box geometry: log width and height, aspect, size against the sequence's flags, image
  position,
* the kind, the category and the sequence (one indicator each, penalised like the rest: a
  sequence whose flags the reviewer keeps rejecting sinks as a whole),
* the decided look-alikes nearby: how many accepted and how many rejected groups of the same
  sequence lie close in the image and in time (a false source the reviewer rejected once
  tends to come back at the same place),
* the scan's logit itself, so that a score scale the labels disagree with is stretched or
  squeezed.

A kind with no labels keeps the scan's scores: nothing can move it but noise.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from uavdt_refine.flags import ADDING_KINDS, FLAG_COLUMNS, REMOVING_KINDS, normalise_flags
from uavdt_refine.journal import FLAG_ACTIONS
from uavdt_refine.track_edits import TRACK_ACTIONS, named_flags

MODEL_NAME = "ridge-logit-offset"
MODEL_REVISION = 1
"""Raised whenever the model changes what it computes, so that a version names one model."""
KIND_FAMILIES = {"adding": ADDING_KINDS, "removing": REMOVING_KINDS, "drift": ("drift",)}
REAL_ACTIONS = ("accept", "edit") + TRACK_ACTIONS
SCORE_CLIP = 1e-4
TOP_OF_QUEUE = 100


@dataclass(frozen=True)
class RankConfig:
    """Settings of the re-ranking model.

    ``ridge``: the penalty on every coefficient, in units of one decided group; higher keeps
    the scan's order longer (more labels needed to move a flag), lower follows few labels
    further (and their noise). ``neighbour_pixels``: how far (centre distance, in box sizes)
    a decided group still counts as a look-alike nearby; ``neighbour_frames``: the same in
    frames between the two stretches.
    """

    ridge: float = 2.0
    neighbour_pixels: float = 3.0
    neighbour_frames: float = 150.0
    newton_steps: int = 25

    def __post_init__(self) -> None:
        for name in ("ridge", "neighbour_pixels", "neighbour_frames"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"RankConfig.{name} must be a positive number, got {value!r}")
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
    known = set(flags["flag_id"].astype("int64").tolist())
    latest: dict[int, tuple[int, bool]] = {}
    for row in decisions[["decision_id", "flag_id", "action", "payload"]].itertuples(
            index=False):
        action = str(row.action)
        if action not in FLAG_ACTIONS and action not in TRACK_ACTIONS:
            continue
        real = action in REAL_ACTIONS
        for flag_id in named_flags(action, int(row.flag_id), row.payload or {}):
            if flag_id not in known:
                raise ValueError(f"decision {int(row.decision_id)} ({action}) names flag "
                                 f"{flag_id}, which the flags table does not hold")
            if flag_id not in latest or latest[flag_id][0] < int(row.decision_id):
                latest[flag_id] = (int(row.decision_id), real)
    ids = sorted(latest)
    return pd.Series([latest[i][1] for i in ids], index=pd.Index(ids, dtype="int64",
                     name="flag_id"), dtype=bool, name="real")


# --- features ----------------------------------------------------------------------------------


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, SCORE_CLIP, 1 - SCORE_CLIP)
    return np.log(p / (1 - p))


def _evidence_matrix(evidence: pd.Series) -> np.ndarray:
    """The numeric (and boolean) evidence keys as columns, keys in name order; an absent key is
    the column's mean (0 after standardising). Non-negative long-tailed keys on log1p."""
    parsed = [json.loads(text or "{}") for text in evidence.tolist()]
    keys = sorted({key for item in parsed for key, value in item.items()
                   if isinstance(value, (bool, int, float))})
    if not keys:
        return np.zeros((len(parsed), 0))
    matrix = np.full((len(parsed), len(keys)), np.nan)
    column = {key: index for index, key in enumerate(keys)}
    for row, item in enumerate(parsed):
        for key, value in item.items():
            if isinstance(value, (bool, int, float)):
                matrix[row, column[key]] = float(value)
    matrix[~np.isfinite(matrix)] = np.nan
    with np.errstate(all="ignore"):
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


@dataclass
class _Groups:
    """One family's flags gathered by group: per group the mean features and the labels."""

    rows: np.ndarray          # per flag of the family: its group's row
    dense: np.ndarray         # per group: standardised numeric features
    indicators: np.ndarray    # per group: kind, category, sequence indicators
    prior_logit: np.ndarray   # per group
    real: np.ndarray          # per group: decided flags labelled real
    not_real: np.ndarray      # per group: decided flags labelled not real
    place: np.ndarray         # per group: centre x, centre y, size, first frame, last frame
    sequence: np.ndarray      # per group: sequence code
    kind: np.ndarray          # per group: kind


def _gather(part: pd.DataFrame, labels: pd.Series) -> _Groups:
    group_values, rows = np.unique(part["group"].to_numpy(np.int64), return_inverse=True)
    count = np.bincount(rows).astype(np.float64)

    def mean(values: np.ndarray) -> np.ndarray:
        values = values.reshape(len(rows), -1)
        out = np.empty((len(group_values), values.shape[1]))
        for column in range(values.shape[1]):
            present = np.isfinite(values[:, column])
            total = np.bincount(rows[present], values[present, column], len(group_values))
            seen = np.bincount(rows[present], minlength=len(group_values))
            out[:, column] = np.where(seen > 0, total / np.maximum(seen, 1), np.nan)
        return out

    evidence = _evidence_matrix(part["evidence"])
    geometry, place = _geometry(part)
    frame = part["frame"].to_numpy(np.float64)
    first = np.full(len(group_values), np.inf)
    last = np.full(len(group_values), -np.inf)
    np.minimum.at(first, rows, frame)
    np.maximum.at(last, rows, frame)
    dense = np.column_stack([mean(evidence), mean(geometry), np.log(count)])
    column_mean = np.nanmean(np.where(np.isfinite(dense), dense, np.nan), axis=0) if len(
        dense) else np.zeros(dense.shape[1])
    column_mean = np.nan_to_num(column_mean)
    dense = np.where(np.isfinite(dense), dense, column_mean)
    spread = dense.std(axis=0)
    dense = np.where(spread > 1e-9, (dense - column_mean) / np.where(spread > 1e-9, spread, 1),
                     0.0)
    first_row = np.unique(rows, return_index=True)[1]
    kind = part["kind"].astype(str).to_numpy()[first_row]
    sequence = part["sequence"].astype(str).to_numpy()[first_row]
    category = part["category"].to_numpy(np.int64)[first_row]
    indicators = np.column_stack([_indicators(kind), _indicators(category),
                                  _indicators(sequence)])
    label = labels.reindex(part["flag_id"].to_numpy(np.int64))
    decided = label.notna().to_numpy()
    is_real = decided & label.fillna(False).to_numpy(dtype=bool)
    real = np.bincount(rows[is_real], minlength=len(group_values)).astype(np.float64)
    not_real = np.bincount(rows[decided & ~is_real], minlength=len(group_values)).astype(
        np.float64)
    prior = mean(_logit(part["score"].to_numpy(np.float64)))[:, 0]
    return _Groups(rows=rows, dense=dense, indicators=indicators, prior_logit=prior, real=real,
                   not_real=not_real,
                   place=np.column_stack([mean(place), first, last]),
                   sequence=sequence, kind=kind)


def _neighbours(groups: _Groups, config: RankConfig) -> np.ndarray:
    """Per group: log1p of the kernel-weighted count of decided real / not-real groups of the
    same sequence nearby in the image and in time (itself excluded)."""
    out = np.zeros((len(groups.kind), 2))
    share = groups.real + groups.not_real
    decided = np.flatnonzero(share > 0)
    if len(decided) == 0:
        return out
    real_share = groups.real[decided] / share[decided]
    for sequence in np.unique(groups.sequence[decided]):
        mine = np.flatnonzero(groups.sequence == sequence)
        theirs = decided[groups.sequence[decided] == sequence]
        a, b = groups.place[mine], groups.place[theirs]
        scale = config.neighbour_pixels * (a[:, None, 2] + b[None, :, 2]) / 2
        distance = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
        apart = np.maximum(0.0, np.maximum(a[:, None, 3] - b[None, :, 4],
                                           b[None, :, 3] - a[:, None, 4]))
        kernel = np.exp(-0.5 * (distance / scale) ** 2 - apart / config.neighbour_frames)
        kernel[mine[:, None] == theirs[None, :]] = 0.0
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
        beta, current = trial, value
        if np.max(np.abs(length * step)) < 1e-8:
            break
    return beta


def _rescore_family(part: pd.DataFrame, labels: pd.Series, config: RankConfig) -> np.ndarray:
    """New scores for one family's flags (decided flags and unlabelled kinds: the scan's)."""
    prior = part["score"].to_numpy(np.float64)
    groups = _gather(part, labels)
    decided = (groups.real + groups.not_real) > 0
    if not decided.any():
        return prior
    near = _neighbours(groups, config)
    design = np.column_stack([np.ones(len(decided)), groups.dense, near, groups.indicators,
                              groups.prior_logit])
    # A decided group counts as one decision however many flags it has; its labels split it.
    share = groups.real + groups.not_real
    weight = np.where(decided, 1 / np.maximum(share, 1), 0.0)
    beta = _fit(design[decided], groups.prior_logit[decided], (groups.real * weight)[decided],
                (groups.not_real * weight)[decided], config.ridge, config.newton_steps)
    score = 1 / (1 + np.exp(-(groups.prior_logit + design @ beta)))
    labelled_kinds = set(groups.kind[decided])
    moved = np.isin(groups.kind, sorted(labelled_kinds))[groups.rows]
    label = labels.reindex(part["flag_id"].to_numpy(np.int64))
    moved &= label.isna().to_numpy()
    # Each flag moves by its group's change in logit, so flags of one group keep their order.
    shift = (_logit(score) - groups.prior_logit)[groups.rows]
    new = 1 / (1 + np.exp(-(_logit(prior) + shift)))
    return np.where(moved, np.clip(new, 0.0, 1.0), prior)


# --- the entry point ---------------------------------------------------------------------------


def _digest(flags: pd.DataFrame, labels: pd.Series, config: RankConfig,
            random_state: int) -> str:
    digest = hashlib.sha256()
    digest.update(f"{MODEL_NAME}/{MODEL_REVISION}/{config!r}/{random_state}\n".encode())
    digest.update(pd.util.hash_pandas_object(flags, index=False).to_numpy().tobytes())
    digest.update(labels.index.to_numpy(np.int64).tobytes())
    digest.update(labels.to_numpy(bool).tobytes())
    return digest.hexdigest()


def _queue(table: pd.DataFrame, column: str) -> np.ndarray:
    """Flag ids in queue order by ``column`` (the review app's order)."""
    return table.sort_values([column, "sequence", "frame", "flag_id"],
                             ascending=[False, True, True, True],
                             kind="stable")["flag_id"].to_numpy()


def rank_flags(flags: pd.DataFrame, labels: pd.Series, *, random_state: int = 0,
               config: RankConfig | None = None) -> Ranking:
    """Rescore ``flags`` (a flags table) with ``labels`` (:func:`labels_from_decisions`).
    Deterministic: the same flags, labels and settings give an identical table and version
    (``random_state`` is part of the version; the fit itself draws nothing at random)."""
    config = config or RankConfig()
    flags = normalise_flags(flags)
    labels = labels[labels.index.isin(flags["flag_id"])].sort_index()
    score = flags["score"].to_numpy(np.float64).copy()
    kinds = flags["kind"].astype(str).to_numpy()
    for family in KIND_FAMILIES.values():
        chosen = np.isin(kinds, family)
        if chosen.any():
            score[chosen] = _rescore_family(flags[chosen], labels, config)
    table = flags.assign(score=score, prior_score=flags["score"].to_numpy(np.float64))
    table = table[[*FLAG_COLUMNS, "prior_score"]]
    version = f"{MODEL_NAME}-{MODEL_REVISION}-{_digest(flags, labels, config, random_state)[:12]}"
    return Ranking(table=table, version=version, summary=_summary(table, labels, version))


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
