"""All the rules of one sequence: :func:`find_candidates` scores every candidate (drift claims
its proposal boxes first, then missing boxes and gaps, removals (out_of_span, spurious) and
duplicates), :func:`apply_floors` keeps those reaching their kind's score floor (the only step
that removes a scored candidate) and counts the others; :func:`find_discrepancies` does both.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, owned_overlap
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.drift import drift_candidates
from uavdt_refine.rules.duplicates import find_duplicates
from uavdt_refine.rules.features import detector_profile
from uavdt_refine.rules.missing import missing_candidates
from uavdt_refine.rules.removals import find_removals
from uavdt_refine.rules.rows import empty_rows
from uavdt_refine.rules.support import stray_probes


def find_discrepancies(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                       ignore: pd.DataFrame | None = None, config: RulesConfig | None = None,
                       also_annotated: pd.DataFrame | None = None,
                       attributes: pd.DataFrame | None = None, scene=None,
                       images_used: bool = False) -> pd.DataFrame:
    """All flag rows of one sequence: missing, gap, out_of_span, spurious, duplicate and drift,
    the candidates of :func:`find_candidates` that pass :func:`apply_floors`.

    ``scene``: the scene motion (:class:`uavdt_refine.proposals.SceneMotion`) that tells a
    world-fixed false source from a vehicle; measure it from the images when there are any
    (``scene_motion_from_matrices``), else it is fitted to the GT. ``images_used``: the scene
    motion was measured from images (selects the ``_images`` weights and floors).

    Columns: ``FLAG_ROW_COLUMNS`` (the flags table without ``flag_id`` and ``sequence``); groups
    are numbered from 0 within the sequence, missing/gap groups first, then removals
    (out_of_span, spurious), then duplicates, then drift. Rows are ordered by group, then frame.
    A GT box flagged as a removal is not flagged as a duplicate as well.
    """
    config = config or RulesConfig()
    found = find_candidates(gt, detections, proposals, ignore, config, also_annotated,
                            attributes, scene, images_used)
    return apply_floors(found.flags, config, images_used)[0]


@dataclass(frozen=True)
class Candidates:
    """Every scored candidate of one sequence (``flags``: ``FLAG_ROW_COLUMNS``, no floor
    applied) and which model scored its missing and gap stretches (``scorer``, see
    :func:`uavdt_refine.rules.missing.missing_candidates`). ``stretches``: the missing and
    gap rows' :class:`uavdt_refine.rules.missing.StretchRows` (they are the first rows of
    ``flags``, in order), None where the sequence has too little to learn from. ``removals``:
    the out-of-span and spurious rows' :class:`uavdt_refine.rules.removals.RemovalEvidence`
    (None: no GT), to score them again over a dataset. ``drift_runs``: the sequence's far runs
    (:class:`uavdt_refine.rules.drift_scorer.DriftRuns`), to score its drift rows again with
    a mixture learnt over a dataset."""

    flags: pd.DataFrame
    scorer: dict
    stretches: object = None
    removals: object = None
    drift_runs: object = None


def find_candidates(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                    ignore: pd.DataFrame | None = None, config: RulesConfig | None = None,
                    also_annotated: pd.DataFrame | None = None,
                    attributes: pd.DataFrame | None = None, scene=None,
                    images_used: bool = False, defer_fit: bool = False,
                    image_of=None) -> Candidates:
    """Every candidate flag of one sequence with its score, before any score floor (see
    :func:`find_discrepancies` for the arguments and the group order). ``defer_fit``: leave
    the missing rule's own fit to a caller that fits over the whole dataset
    (:func:`uavdt_refine.rules.missing.missing_candidates`). ``image_of(frame)``: the frames,
    for the learnt scorer's image features."""
    config = dataclasses.replace(config or RulesConfig(), min_missing_score=0.0,
                                 min_removal_score=0.0, min_drift_score=0.0)
    gt = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    detection_pairs = BoxPairs.of(gt, detections)
    match = owned_overlap(gt, detections, pairs=detection_pairs)
    profile = detector_profile(gt, detections, config, match=match)
    proposals = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    pairs = BoxPairs.of(gt, proposals)
    # Drift claims its proposal boxes first: where a GT box slid off its object, the object's
    # proposal is left uncovered, and find_missing would flag it again as a missing box. Every
    # drift candidate claims, whatever its score, so the floor does not change the other kinds.
    drift, drift_runs = drift_candidates(gt, proposals, config, pairs)
    claimed = drift[["frame", "left", "top", "width", "height"]]
    if also_annotated is not None and len(also_annotated):
        claimed = pd.concat([also_annotated, claimed], ignore_index=True)
    # How often empty ground near the annotated objects gets support: the removal rule's
    # likelihood and the missing rule's prior model share one measurement.
    probes = stray_probes(gt, detections, proposals, config, attributes, detection_pairs, pairs)
    pool: list = []
    missing, scorer = missing_candidates(gt, proposals, ignore, config, detections,
                                         claimed if len(claimed) else None, profile, scene,
                                         images_used, pairs, attributes, pool, defer_fit,
                                         image_of, probes)
    stretches = pool[0] if pool else None
    removal_pool: list = []
    removals = find_removals(gt, detections, proposals, config, attributes, profile, match,
                             pairs, detection_pairs, removal_pool, probes)
    removal_evidence = removal_pool[0] if removal_pool else None
    duplicates = find_duplicates(gt, config, match, detection_pairs)
    offset = 0
    parts = []
    for part in (missing, removals, duplicates, drift):
        if len(part):
            _, group = np.unique(part["group"].to_numpy(), return_inverse=True)
            part["group"] = group + offset
            offset += int(group.max()) + 1
            parts.append(part)
    if not parts:
        return Candidates(empty_rows(), scorer, stretches, removal_evidence, drift_runs)
    result = pd.concat(parts, ignore_index=True)
    return Candidates(result.sort_values(["group", "frame"], kind="stable", ignore_index=True),
                      scorer, stretches, removal_evidence, drift_runs)


def floors_of(kinds: np.ndarray, config: RulesConfig, images_used: bool) -> np.ndarray:
    """Per flag row, the score floor of its kind (``min_missing_score``, ``min_removal_score``,
    ``min_drift_score``; the ``_images`` variants with images)."""
    kinds = np.asarray(kinds, dtype=object)
    return np.select(
        [np.isin(kinds, ("missing", "gap")), kinds == "drift"],
        [config.min_missing_score_images if images_used else config.min_missing_score,
         config.min_drift_score],
        config.min_removal_score_images if images_used else config.min_removal_score)


def apply_floors(flags: pd.DataFrame, config: RulesConfig, images_used: bool = False
                 ) -> tuple[pd.DataFrame, dict]:
    """The flags scoring at least their kind's floor (:func:`floors_of`), groups renumbered
    from 0 in order, without the duplicate boxes a kept removal flag already names; and per
    kind, how many candidate boxes and groups the floor removed
    (``{"boxes": {kind: n}, "groups": {kind: n}}``, a group counting when none of its boxes
    is left)."""
    if len(flags) == 0:
        return flags, {"boxes": {}, "groups": {}}
    kind = flags["kind"].astype(str).to_numpy()
    kept = flags["score"].to_numpy(dtype=np.float64) >= floors_of(kind, config, images_used)
    group = flags["group"].to_numpy()
    group_kept = pd.Series(kept).groupby(group).transform("any").to_numpy()
    first = ~pd.Series(group).duplicated().to_numpy()
    floored = {"boxes": {}, "groups": {}}
    for name in pd.unique(kind):
        chosen = kind == name
        floored["boxes"][name] = int((chosen & ~kept).sum())
        floored["groups"][name] = int((chosen & first & ~group_kept).sum())
    result = flags[kept]
    removal = result["kind"].isin(["out_of_span", "spurious"]).to_numpy()
    duplicate = (result["kind"] == "duplicate").to_numpy()
    if removal.any() and duplicate.any():
        removed = pd.MultiIndex.from_arrays([result["frame"][removal], result["gt_id"][removal]])
        named = duplicate & pd.MultiIndex.from_arrays(
            [result["frame"], result["gt_id"]]).isin(removed)
        result = result[~named]
    result = result.reset_index(drop=True)
    if len(result):
        _, renumbered = np.unique(result["group"].to_numpy(), return_inverse=True)
        result["group"] = renumbered.astype(np.int64)
    return result, floored
