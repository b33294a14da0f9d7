"""The discrepancy rules: where the ground truth disagrees with the detections and the tracker.

Three tables meet here, all for one sequence: the ground truth (``frame, id, left, top, width,
height``), the raw detections (``frame, left, top, width, height, score``) and the proposal
tracks that :mod:`uavdt_refine.proposals` built from them (``frame, track_id, left, top, width,
height, score, category, detected, image_matched``; ``detected`` is False for boxes filled in
between two detections or found in the frames by template matching, ``image_matched`` marks
the latter). The rules turn their disagreements into flag rows (see :mod:`uavdt_refine.flags`):

``missing``
    A proposal box that no GT box covers (IoU below ``cover_iou``, not counting a GT box that
    another proposal holds at ``attach_iou``: two vehicles overlap) and that lies outside the
    ignore regions. Contiguous uncovered boxes of one proposal form a group. When the proposal
    matches a GT track right before or after the stretch, and that track has no box in the
    stretch, the stretch is a missing part of that track (``gt_id`` set, the box shifted by the
    proposal-to-GT offset seen over the last ``offset_rows`` linked boxes at the boundary, so
    that it fits the annotation style); otherwise it is (part of) a whole missing track, if at
    least one of its boxes was detected or found by template matching (the tracker's predicted
    boxes alone are no evidence of an object).
``gap``
    The same, for a stretch that a GT track surrounds on both sides: a hole inside the track
    that the tracker bridges. The box to add interpolates the boundary offsets.
``out_of_span``
    GT boxes at the start or the end of a track that no detection or proposal supports: the
    track starts before its object appears or goes on after it left. Boxes lying mostly outside
    the image count as unsupported. Scored per box by how unlikely a detector miss run that long
    is, given the miss statistics inside this sequence's tracks.
``spurious``
    A whole GT track that (almost) nothing supports.
``drift``
    A stretch of a GT track whose box slid off a detector-backed proposal that the track agrees
    with around it (:mod:`uavdt_refine.rules.drift`). It claims that proposal's boxes first,
    so they are not flagged as missing too.
``duplicate``
    GT boxes of a track that, over a stretch reaching one of its ends, annotate an object
    another GT track already annotates there (:mod:`uavdt_refine.rules.duplicates`).
``excluded``
    A ``SEQ_gt_whole.txt`` box that ``SEQ_gt.txt`` leaves out as out of view although its object
    lies inside the image (:mod:`uavdt_refine.rules.excluded`; the scan runs it beside
    :func:`find_discrepancies`).

Scores (``score`` in [0, 1], how sure the rule is that this is a real error) are set by each
rule: :mod:`uavdt_refine.rules.missing` (gaps, unlinked stretches and one-sided extensions),
:mod:`uavdt_refine.rules.removals` (out-of-span, spurious) and, with images,
:mod:`uavdt_refine.rules.appearance` (the image cues' log likelihood ratio, learnt from the
sequence by :mod:`uavdt_refine.rules.image_cues`) say how.

Every rule is vectorised over boxes: boxes of two tables are paired frame by frame
(:func:`best_overlap`), never in Python loops over pairs. Each flag carries an ``evidence``
JSON object with the numbers behind its score.

The package's modules follow the stages of a scan: ``config`` (:class:`RulesConfig`),
``candidates`` (box pairing and runs), ``features`` (per-box and per-stretch features),
``scoring`` (logits, posteriors, hazards), the rules ``missing``, ``removals``, ``duplicates``,
``drift`` and ``excluded``, with images ``holes``, ``appearance`` and ``image_cues`` (what
the image cues are worth, learnt from the sequence), and ``discrepancies``
(:func:`find_discrepancies`, all rules of one sequence); ``rows`` builds the flag rows. This
module re-exports their public API.
"""

from uavdt_refine.rules.appearance import (
    PairCues,
    add_appearance_evidence,
    crop_pair_similarities,
    surroundings_similarity,
)
from uavdt_refine.rules.candidates import (
    BoxPairs,
    best_overlap,
    iou_matrix_pairs,
    marked_neighbours,
    owned_overlap,
    run_starts,
    sole_detected,
)
from uavdt_refine.rules.config import WHOLE_TRACK_FEATURES, RulesConfig
from uavdt_refine.rules.discrepancies import (
    Candidates,
    apply_floors,
    find_candidates,
    find_discrepancies,
)
from uavdt_refine.rules.features import (
    LARGE_OCCLUSION,
    DetectorProfile,
    below_annotated_out_of_view,
    detector_profile,
    gt_support,
    hidden_border,
    miss_statistics,
    mostly_out_of_view,
    outside_fraction,
    visibility_class,
)
from uavdt_refine.rules.missing import STRETCH_FEATURES, find_missing, missing_candidates
from uavdt_refine.rules.removals import find_removals
from uavdt_refine.rules.rows import FLAG_ROW_COLUMNS
from uavdt_refine.rules.scoring import box_miss_probability, miss_hazard

__all__ = [
    "FLAG_ROW_COLUMNS",
    "STRETCH_FEATURES",
    "LARGE_OCCLUSION",
    "WHOLE_TRACK_FEATURES",
    "BoxPairs",
    "Candidates",
    "DetectorProfile",
    "PairCues",
    "RulesConfig",
    "add_appearance_evidence",
    "apply_floors",
    "below_annotated_out_of_view",
    "best_overlap",
    "box_miss_probability",
    "crop_pair_similarities",
    "detector_profile",
    "find_candidates",
    "find_discrepancies",
    "find_missing",
    "find_removals",
    "missing_candidates",
    "gt_support",
    "hidden_border",
    "iou_matrix_pairs",
    "marked_neighbours",
    "miss_hazard",
    "miss_statistics",
    "mostly_out_of_view",
    "outside_fraction",
    "owned_overlap",
    "run_starts",
    "sole_detected",
    "surroundings_similarity",
    "visibility_class",
]
