"""The scan's missing/gap scores learnt over the whole dataset, once every sequence is scanned
(:mod:`uavdt_refine.scan`): one positive-unlabelled fit pooled over the sequences with enough
annotated tracks to learn from (:func:`pooled_scores`), each sequence's own fit where they
cannot pool (:func:`own_fits`), and the fold models learnt on the others for a sequence with
too few annotated tracks to learn from (:func:`score_outside_pool`)."""

from __future__ import annotations

import numpy as np

from uavdt_refine.scan import ScanConfig, SequenceResult, finish_sequence


def pooled_scores(results: list[SequenceResult], config: ScanConfig) -> dict:
    """Score the missing/gap candidates of ``results`` (unfinished, in dataset order) with
    one positive-unlabelled fit pooled over the sequences that have enough annotated tracks
    and positive stretches, cross-fitted by sequence (``rules.scorer_pooled_folds`` folds:
    a sequence's scores come from the model fitted on the other folds), then finish every
    result (:func:`uavdt_refine.scan.finish_sequence`). Sequences with and without frames are
    pooled apart (their features differ). A pool of fewer than ``rules.scorer_min_sequence_folds``
    sequences is cross-fitted by proposal track instead (``rules.scorer_folds`` folds over the
    tracks of all its sequences). With fewer than ``rules.scorer_min_pooled_sequences`` such
    sequences (or ``rules.scorer`` not ``pooled``) each keeps its own fit's scores. A sequence
    with too little to learn from is scored by the fold models learnt on the others
    (:func:`score_outside_pool`); the prior model only where no sequence of its kind could
    fit. Returns what was done per pool, for ``summary.json``."""
    from uavdt_refine.rules.pu_scorer import pooled_probabilities

    rules = config.rules
    report = {}
    for images_used in (False, True):
        scored = [r for r in results if r.error is None and r.pending is not None
                  and r.pending.images_used == images_used and r.pending.stretches is not None]
        chosen = [r for r in scored if r.pending.stretches.poolable]
        outside = [r for r in scored if not r.pending.stretches.poolable]
        if not chosen:
            continue
        name = "with_images" if images_used else "without_images"
        if rules.scorer != "pooled":
            own_fits(chosen, config)
            continue
        if len(chosen) < rules.scorer_min_pooled_sequences:
            report[name] = _unpooled(chosen, outside, config,
                                     f"{len(chosen)} sequences with enough annotated tracks "
                                     f"(< {rules.scorer_min_pooled_sequences})")
            continue
        stretches = [r.pending.stretches for r in chosen]
        # Too few sequences to be folds of their own: folds of proposal tracks over the pool.
        by_track = len(chosen) < rules.scorer_min_sequence_folds
        try:
            probabilities, fit = pooled_probabilities(
                [s.positive for s in stretches], [s.candidate for s in stretches],
                [s.positive_weight for s in stretches], [s.candidate_weight for s in stretches],
                rules.scorer_folds if by_track else rules.scorer_pooled_folds,
                rules.scorer_regularisation, rules.scorer_random_state,
                [s.positive_group for s in stretches] if by_track else None,
                [s.candidate_group for s in stretches] if by_track else None)
        except ValueError as error:
            report[name] = _unpooled(chosen, outside, config, str(error))
            continue
        report[name] = {"pooled": True, "sequences": len(chosen), "cross_fitted_by": fit.by,
                        "folds": fit.folds, "c": [round(value, 4) for value in fit.c]}
        if not by_track:
            report[name]["sequences_per_fold"] = np.bincount(
                fit.fold, minlength=fit.folds).tolist()
        for result, probability, fold in zip(chosen, probabilities, fit.fold, strict=True):
            scorer = _pooled_scorer(result.stats["scorer"], cross_fitted_by=fit.by,
                                    folds=fit.folds)
            if by_track:
                scorer["c"] = [round(value, 4) for value in fit.c]
            else:
                scorer.update(fold=int(fold), c=round(fit.c[fold], 4))
            finish_sequence(result, config, probability, scorer)
        report[name].update(score_outside_pool(outside, fit.models, len(chosen), config))
    for result in results:
        finish_sequence(result, config)
    return report


def _unpooled(chosen: list[SequenceResult], outside: list[SequenceResult], config: ScanConfig,
              why: str) -> dict:
    """Finish ``chosen`` by their own fits (they do not pool: ``why``) and ``outside`` by those
    fits' fold models; the pool's entry in ``summary.json``."""
    models = own_fits(chosen, config, bool(outside))
    return {"pooled": False, "sequences": len(chosen),
            "reason": f"{why}: each scored by its own fit",
            **score_outside_pool(outside, models, len(chosen), config)}


def score_outside_pool(results: list[SequenceResult], models: tuple, pooled: int,
                       config: ScanConfig) -> dict:
    """Finish the unfinished ``results`` (sequences with too few annotated tracks or positive
    stretches to learn from) with P(real) per candidate stretch from the mean of ``models``,
    the calibrated fold models learnt on the ``pooled`` other sequences
    (:func:`uavdt_refine.rules.pu_scorer.unseen_probabilities`; none saw these stretches).
    Without models they keep the prior model's scores. Returns the sequences so scored, for
    the pool's entry in ``summary.json``."""
    from uavdt_refine.rules.pu_scorer import unseen_probabilities

    if not results or not models:
        return {}
    for result in results:
        own = result.stats["scorer"]
        scorer = _pooled_scorer(own, outside_pool=own.get("reason", ""), models=len(models),
                                learnt_on_sequences=pooled)
        finish_sequence(result, config,
                        unseen_probabilities(models, result.pending.stretches.candidate), scorer)
    return {"outside_pool": [r.sequence for r in results]}


def _pooled_scorer(own: dict, **fields) -> dict:
    """The ``scorer`` entry of a sequence scored by models learnt over the pool: what its own
    rows counted (``own``, the worker's entry), then ``fields``."""
    scorer = {"scorer": "pooled", "gt_tracks": own["gt_tracks"],
              "candidate_stretches": own["candidate_stretches"],
              "positive_stretches": own["positive_stretches"], **fields}
    if "border_box_share" in own:
        scorer["border_box_share"] = own["border_box_share"]
    return scorer


def own_fits(results: list[SequenceResult], config: ScanConfig,
             want_models: bool = False) -> tuple:
    """Finish the unfinished ``results`` whose worker left its own fit to the parent
    (``"deferred"`` in its scorer): each scored by its own fit
    (:func:`uavdt_refine.rules.missing.own_fit`), by the prior model where that cannot fit.
    Returns the fold models of the fits made here, with ``want_models`` also of the fits the
    workers made (with frames; made again from the same rows, so the same models)."""
    from uavdt_refine.rules.missing import own_fit

    models: list = []
    for result in results:
        own = result.stats.get("scorer", {})
        if result.pending is None:
            continue
        if not own.pop("deferred", False):
            if want_models and own.get("scorer") == "fitted":
                fit = own_fit(result.pending.stretches, config.rules)[1]
                models.extend(fit.models if fit is not None else ())
            continue
        probability, fit = own_fit(result.pending.stretches, config.rules)
        if fit is None:  # the worker's rows already carry the prior model's scores
            result.stats["scorer"] = {**own, "scorer": "prior", "reason": probability}
            finish_sequence(result, config)
            result.flags["evidence"] = result.flags["evidence"].str.replace(
                '"scorer":"fitted"', '"scorer":"prior"', regex=False)
            continue
        models.extend(fit.models)
        scorer = {**own, "folds": fit.folds, "c": [round(value, 4) for value in fit.c]}
        finish_sequence(result, config, probability, scorer)
        result.flags["evidence"] = result.flags["evidence"].str.replace(
            '"scorer":"pooled"', '"scorer":"fitted"', regex=False)
    return tuple(models)
