"""All the rules of one sequence (:func:`find_discrepancies`): drift claims its proposal boxes
first, then missing boxes and gaps, removals (out_of_span, spurious) and duplicates.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from uavdt_refine.rules.candidates import BoxPairs, owned_overlap, sole_detected
from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.drift import find_drift
from uavdt_refine.rules.duplicates import find_duplicates
from uavdt_refine.rules.features import detector_profile
from uavdt_refine.rules.missing import find_missing
from uavdt_refine.rules.removals import find_removals
from uavdt_refine.rules.rows import empty_rows


def find_discrepancies(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                       ignore: pd.DataFrame | None = None, config: RulesConfig | None = None,
                       also_annotated: pd.DataFrame | None = None,
                       attributes: pd.DataFrame | None = None, scene=None,
                       images_used: bool = False) -> pd.DataFrame:
    """All flag rows of one sequence: missing, gap, out_of_span, spurious, duplicate and drift.

    ``scene``: the scene motion (:class:`uavdt_refine.proposals.SceneMotion`) that tells a
    world-fixed false source from a vehicle; measure it from the images when there are any
    (``scene_motion_from_matrices``), else it is fitted to the GT. ``images_used``: the scene
    motion was measured from images (selects ``whole_track_weights_images``).

    Columns: ``FLAG_ROW_COLUMNS`` (the flags table without ``flag_id`` and ``sequence``); groups
    are numbered from 0 within the sequence, missing/gap groups first, then removals
    (out_of_span, spurious), then duplicates, then drift. Rows are ordered by group, then frame.
    A GT box flagged as a removal is not flagged as a duplicate as well.
    """
    config = config or RulesConfig()
    gt = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    detection_pairs = BoxPairs.of(gt, detections)
    match = owned_overlap(gt, detections, pairs=detection_pairs)
    profile = detector_profile(gt, detections, config, match=match)
    proposals = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    pairs = BoxPairs.of(gt, proposals)
    # Drift claims its proposal boxes first: where a GT box slid off its object, the object's
    # proposal is left uncovered, and find_missing would flag it again as a missing box. Every
    # drift candidate claims, whatever its score, so the floor does not change the other kinds.
    drift = find_drift(gt, proposals, config, pairs)
    claimed = drift[["frame", "left", "top", "width", "height"]]
    if also_annotated is not None and len(also_annotated):
        claimed = pd.concat([also_annotated, claimed], ignore_index=True)
    missing = find_missing(gt, proposals, ignore, config, detections,
                           claimed if len(claimed) else None, profile, scene, images_used, pairs,
                           attributes)
    removals = find_removals(gt, detections, proposals, config, attributes, profile, match,
                             pairs)
    duplicates = find_duplicates(gt, config, match,
                                 sole_detected(detection_pairs, config.support_iou))
    duplicates = duplicates[duplicates["score"].to_numpy() >= config.min_removal_score]
    if len(duplicates) and len(removals):
        removed = pd.MultiIndex.from_arrays([removals["frame"], removals["gt_id"]])
        duplicates = duplicates[~pd.MultiIndex.from_arrays(
            [duplicates["frame"], duplicates["gt_id"]]).isin(removed)].reset_index(drop=True)
    drift = drift[drift["score"].to_numpy() >= config.min_drift_score].reset_index(drop=True)
    offset = 0
    parts = []
    for part in (missing, removals, duplicates, drift):
        if len(part):
            _, group = np.unique(part["group"].to_numpy(), return_inverse=True)
            part["group"] = group + offset
            offset += int(group.max()) + 1
            parts.append(part)
    if not parts:
        return empty_rows()
    result = pd.concat(parts, ignore_index=True)
    return result.sort_values(["group", "frame"], kind="stable", ignore_index=True)
