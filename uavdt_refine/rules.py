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
    with around it (:mod:`uavdt_refine.drift`). It claims that proposal's boxes first, so they
    are not flagged as missing too.

Scores (``score`` in [0, 1], how sure the rule is that this is a real error):

- gaps: logistic in the stretch's hit rate and scores, and how far its hit rate falls below
  the rest of the proposal's (``attached_weights``);
- unlinked stretches and one-sided extensions: logistic in features that ask whether the
  stretch looks to the detector like the annotated vehicles do (:class:`DetectorProfile`: score
  for its size, hit rate, jitter, moving with the scene (unlike the annotated vehicles),
  size, whether it appears or vanishes in mid-view; ``whole_track_weights``). This
  is what tells a persistent false detection from an unannotated car. The weights were fitted
  with ``tools/bench_scan_quality.py --fit`` on the train sets only;
- out-of-span / spurious: the posterior share of errors given how unlikely the detector's miss
  run would be for a real object, each end run taken as a whole (:func:`find_removals`);
- with images, :func:`add_appearance_evidence` adds the colour-histogram similarity of the
  flagged box to its GT track elsewhere, and moves gap, extension (upwards only) and removal
  scores with it (removal boxes one by one, with the scaled-image similarity as a second cue
  and, upwards only, the box's likeness to the ground beside it as a third; gaps with the
  template match of the track's grey patch near the box as a second cue).

Every rule is vectorised over boxes: boxes of two tables are paired frame by frame
(:func:`best_overlap`), never in Python loops over pairs. Each flag carries an ``evidence``
JSON object with the numbers behind its score.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from functools import cached_property
from typing import NamedTuple

import numpy as np
import pandas as pd

from uavdt_refine.formats import IMAGE_HEIGHT, IMAGE_WIDTH

WHOLE_TRACK_FEATURES = ("bias", "log_length", "static_fraction", "score_residual",
                        "hit_rate_residual", "log_jitter_ratio", "size_outlier", "mean_score",
                        "ends_in_view", "static_unlike_annotated", "still_but_travels")
FLAG_ROW_COLUMNS = (
    "frame", "kind", "left", "top", "width", "height", "gt_id", "proposal_id", "group", "score",
    "category", "evidence",
)


@dataclass(frozen=True)
class RulesConfig:
    """Thresholds and score weights of the discrepancy rules.

    Overlaps are IoU unless named otherwise. Raising ``cover_iou`` flags proposals that sit
    loosely on a GT box as missing (more recall on sloppy boxes, more duplicates); lowering
    ``support_iou`` lets looser detections keep a GT box alive (fewer out-of-span flags).
    """

    cover_iou: float = 0.3
    """A proposal box overlapping some GT box at least this much counts as annotated, unless
    that GT box belongs to another proposal (overlapping it by ``attach_iou``, more than this
    one does, and distinct from this one: IoU of the two proposal boxes below ``attach_iou``).
    Two vehicles side by side overlap by 0.3-0.6; the unannotated one is still missing."""
    attach_iou: float = 0.5
    """A proposal box overlapping GT track g at least this much links the proposal to g (unless
    g's box there belongs to another proposal, as for ``cover_iou``)."""
    support_iou: float = 0.3
    """A detection or proposal box overlapping a GT box at least this much supports it."""
    out_of_view_tolerance: float = 0.0
    """Pixels by which a box annotated as in view may exceed, across the image edge it touches,
    the nearest box of its track annotated as out of view and still count as out of view itself
    (see :func:`below_annotated_out_of_view`). Negative disables the rule."""
    keep_out_of_view_removals: bool = True
    """With images: appearance cannot lower an out-of-span box that is out of view
    (:func:`mostly_out_of_view`, :func:`below_annotated_out_of_view`; evidence
    ``mostly_outside_image``): its crop still holds the vehicle's last visible pixels."""
    ignore_overlap: float = 0.5
    """Proposal boxes with at least this fraction of their area inside an ignore region are
    out of scope (UAVDT does not annotate inside ignore regions)."""
    outside_fraction: float = 0.5
    """GT boxes with more than this fraction of their area outside the image are unsupported."""
    clipped_extent_ratio: float = 0.55
    """A GT box held still at the image edge whose extent across that edge is below this share
    of its track's nearest box clear of the edges shows about half of its object or less: it
    counts as out of view like the boxes above (unsupported; an end of such boxes is flagged;
    see :func:`mostly_out_of_view`). 0 disables. Raising it to 0.6 finds more over-long ends on
    the synthetic sets but costs semi-real precision (real UAVDT keeps such boxes)."""
    border_margin: float = 1.0
    """A stretch that continues a GT track past its end, or fills a hole inside it, is not
    flagged in frames where its box reaches within this many pixels of the image edge (or
    beyond): there the object is leaving (or entering, or skirting) the view, and the
    annotation stops by convention once most of it is outside, which a clipped detection box
    cannot show. Negative disables the rule."""
    offset_rows: int = 5
    """Linked boxes whose proposal-to-GT offset is averaged to place a box to add (1: the
    boundary box alone)."""
    min_whole_track_length: int = 8
    """Proposal stretches not linked to any GT track need at least this many boxes, and at least
    one of them detected or found in the frames by template matching: a stretch of predicted
    boxes alone is the tracker coasting (typically off an annotated object it lost and found
    again), not evidence of an object."""
    support_window: int = 2
    """Rows either side of a supported GT box in which its support must be confirmed."""
    min_support_boxes: int = 3
    """Supported boxes (itself included) needed within ``support_window`` rows either side for
    a box to bound a track's supported part (see :func:`find_removals`); 1 disables."""
    stray_support_rate: float = 0.05
    """How often a box with no object behind it still gets a supporting detection (a neighbour
    or a false positive): a supported box in an end run counts (1 - miss) / this in favour of a
    real object."""
    max_spurious_support: float = 0.2
    """A GT track with at most this fraction of supported boxes is flagged spurious as a whole."""
    min_missing_score: float = 0.1
    """Without images: missing / gap flags scoring below this are not written. The default
    operating point is the lowest floor (in steps of 0.05) at which every semi-real train draw
    (injection seeds 0-8) keeps missing precision >= 0.90, a 0.1 margin over the target
    (0.907-0.983 there, recall 0.956-0.983; 0.05 gives 0.871). Raise it for fewer, surer
    flags: at 0.3 the same draws keep precision 0.968-0.988 and recall 0.950-0.982."""
    min_missing_score_images: float = 0.15
    """The same for scans with images (there the flags' scores include the appearance cues):
    the lowest floor (in steps of 0.05) at which the synthetic train seeds 0-2 keep missing
    precision >= 0.90 (0.15: 0.911-0.972; 0.1: 0.898 on seed 0). It was 0.3 before
    ``hidden_border_weight_images`` (there 0.25 gave 0.902), and 0.25 until proposals were
    filled in stabilised coordinates with images (there 0.2 gave 0.869). Raise it for surer
    flags: at 0.25 seeds 0-2 keep precision 0.963-0.981 at the same recall."""
    min_removal_score: float = 0.6
    """Without images: out-of-span / spurious / duplicate flags scoring below this are not
    written: the highest floor (in steps of 0.05) at which every semi-real train draw keeps
    removal recall >= 0.90 (0.906-0.947 there, precision 0.962-0.971; 0.65 gives 0.894). It was
    0.55 before the duplicate rule (0.911-0.942 at 0.959-0.967; 0.6 then gave 0.893)."""
    min_removal_score_images: float = 0.5
    """The same for scans with images (synthetic train seeds 0-2: recall 0.953-0.976 at
    precision 0.953-0.979; 0.55 leaves seed 0 at 0.950)."""
    prior_miss_rate: float = 0.3
    """Prior for the detector's per-frame miss rate inside tracks (blended with the sequence's)."""
    prior_miss_persistence: float = 0.7
    """Prior for P(miss at k+1 | miss at k) inside tracks: how bursty misses are."""
    prior_weight: float = 20.0
    """How many observed frames the two priors above are worth."""
    prior_end_error: float = 0.05
    """Prior share of GT track ends that go on past their object (or start before it)."""
    prior_spurious: float = 0.06
    """Prior share of GT tracks with no object at all."""
    hidden_miss_probability: float = 0.9
    """Least miss probability of a box whose whole-file attributes mark it occluded or partly
    out of view (the annotators judged it hidden, so a detector miss there says little)."""
    end_onset_decay: float = 0.85
    """How an over-long end's first wrong box is spread over the unsupported run: it lies j
    boxes beyond the last solid support with prior weight ``(1 - decay) * decay ** j`` (the
    detector may also miss a real object's last frames). Every box of the run is then scored
    with the whole run as evidence (see :func:`find_removals`); 0 puts the onset right at the
    support, values near 1 spread it evenly."""
    whole_track_weights: tuple[float, ...] = (0.976, 0.412, 16.362, -16.092, 2.573, 8.956, 0.470,
                                              2.181, -0.259, -25.554, 0.0)
    """Logistic weights scoring a proposal stretch linked to no GT track (a whole missing
    track, or a persistent false detection that looks like one), over ``WHOLE_TRACK_FEATURES``:
    bias, log10(length), moves-with-the-scene fraction, |score - expected score for its size|,
    hit rate - expected recall for its size, log(jitter / annotated objects' jitter), size
    outlier (|log area ratio| to the GT median), mean detection score, share of its two ends
    in mid-view (``end_in_view_margin``), and the moves-with-the-scene fraction times the share
    of the annotated vehicles' steps that do not (a still stretch is only unlike the annotated
    vehicles where they are rarely parked), and the moves-with-the-scene fraction times how fast
    the stretch creeps through the scene over its length (:func:`_scene_travel`, up to
    ``static_speed`` px/frame: a slow vehicle whose short steps keep still). The expectations
    come from the GT and the detections that match it in the same sequence: a false source
    does not look to the detector like the annotated vehicles do. Fitted
    (``tools/bench_scan_quality.py --fit --splits train --injection-seeds 0,1,2``) on the
    semi-real train split's three draws and the synthetic train seeds scanned without images,
    the two families weighing the same, before the last feature existed: without images its
    weight is 0 (the fit holds it there), as the scene motion read off the GT under review
    cannot tell a creep from its own drift."""
    whole_track_weights_images: tuple[float, ...] = (-0.899, 3.695, -14.784, -19.099, 7.781,
                                                     3.188, -1.954, 3.833, 0.0, 0.0, 14.830)
    """The same weights for scans with images, where moving with the scene is measured from the
    frames (camera-motion estimate) rather than read off the GT under review, so it is a far
    stronger cue: a false source fixed in the world keeps still in the stabilised frame, and a
    vehicle creeping along a slow lane still travels through it (``still_but_travels``).
    Fitted on the 21 synthetic train-side seeds scanned with images (0-2, 20-25, 32-43),
    holding ``ends_in_view`` and ``static_unlike_annotated`` at 0: the synthetic decoys are
    painted for whole sequences and the synthetic vehicles are almost never parked, so those
    seeds cannot teach either (fitted there, ``ends_in_view`` came out +1.5, against physical
    sense). The creep feature and this refit together: missing target met on 20 of the 21
    seeds (15 before; dropped slow-lane cars found, e.g. seed 43 recall 0.918 -> 0.990). Of the
    boxes of real unlinked stretches there, the weights before keep 0.982 over the floor with
    726 false boxes, these 0.995 with 324. They were fitted on an earlier form of the creep
    feature (a line through all the boxes, which reads a stretch carried from one false source
    to another as travel); refitted on the present form the fit went to far larger weights
    (``static_fraction`` -23.9, ``still_but_travels`` +34.2) and kept 0.999 for 497 false
    boxes, so these stay."""
    attached_weights: tuple[float, ...] = (-4.692, 5.658, 0.061, 1.679, 0.534)
    """Logistic weights for a gap (a hole inside a GT track that the proposal bridges): bias,
    hit rate in the stretch, mean detection score in it, log10(proposal length), and the drop
    of the hit rate in the stretch below the proposal's hit rate elsewhere (a hole the tracker
    bridges over an occlusion, which the annotation leaves out, is detected far less often than
    the rest of the track; a box the annotators forgot is not)."""
    attached_weights_images: tuple[float, ...] = (3.180, 1.795, 0.336, 0.503, -2.493)
    """The same for scans with images, fitted on the synthetic train seeds scanned with images
    (0-2, 20-25) together with ``hidden_border_weight_images``: there the tracker bridges
    occlusions that the annotation leaves out, and nearly all of those holes border a box
    annotated as largely occluded, so a hole that does not is very likely boxes forgotten, even
    with no detection in it (the bias), while the drop of the hole's hit rate below the track's
    still tells the rest."""
    hidden_border_weight: float = 0.0
    """Without images: logit added to a gap whose GT track's box on either side of the hole is
    marked largely occluded in the whole file (UAVDT occlusion level 2, :func:`hidden_border`):
    the annotators saw the object vanish behind something, so the hole is likelier the object
    hidden, which the annotation rightly leaves out, than boxes forgotten. Off (0) without
    images: there a gap's hit rate already reads the occlusion (a hidden object is rarely
    detected), and on the semi-real train draws 0-2 a weight of -2 to -3 costs 0.003-0.010 of
    the missing errors found for 0.001-0.005 of precision (on the synthetic seeds scanned
    without images it would add 0.01-0.11 of precision)."""
    hidden_border_weight_images: float = -6.785
    """The same with images (either gap rule: a bridged hole or a followed one, before the
    appearance cues), where the appearance of a small, partly hidden object is too noisy to tell
    hidden from forgotten. On the synthetic train seeds (0-2, 20-25, scanned with images) 391 of
    the 402 false gap groups have such a neighbour, and 25 of the 1,406 real ones. Fitted with
    ``attached_weights_images`` (``tools/bench_scan_quality.py --fit``). A hand-set -3 on top of
    the gap weights fitted without the term lifted missing precision by 0.007-0.045 at floor 0.3
    and let the floor down to 0.25 (``min_missing_score_images``); fitting the two together
    then found 0.000-0.012 more of the dropped boxes on eight of the nine seeds (0.014 fewer on
    seed 23: one 23-box hole by a large occlusion fell from 0.31 to 0.23), at precision -0.001
    to +0.008 and a higher AP on all nine."""
    extension_bonus: float = 1.0
    """Added to the whole-track logit of a stretch that continues a GT track past its end."""
    extension_drop_weight: float = 4.0
    """Logit taken off a stretch continuing a GT track per unit by which its detection hit rate
    falls below its proposal's elsewhere, beyond ``extension_drop_allowance``. A tracker that
    switched from the annotated vehicle onto background or a false source coasts on boxes the
    detector rarely backs, while the same proposal was well detected on the vehicle; a real
    continuation (even onto an unannotated vehicle, which looks unlike the GT track, so
    appearance cannot tell) is detected about as often as the track. On the synthetic train
    seeds with images it removes most false extensions (seed 0 extension precision) at no
    recall cost; without images and on semi-real train it changes next to nothing."""
    extension_drop_allowance: float = 0.2
    """How far an extension's hit rate may fall below its proposal's before it costs score (a
    few misses at a track's end are the detector losing a small object, not a switch)."""
    static_speed: float = 0.3
    """A stretch whose motion differs from the scene's by less than this many pixels per frame
    (over 5-frame steps) moves with the scene."""
    end_in_view_margin: float = 0.5
    """A stretch's first or last box counts as ending in view (the ``ends_in_view`` feature of
    unlinked stretches) unless it lies within this many box sizes (its larger side) of the image
    edge, within ``end_in_view_frames`` of the sequence's first or last frame, or its proposal
    goes on into frames that are not candidates (an ignore region, boxes annotated elsewhere).
    A vehicle enters and leaves at the edges or is there from the start to the end; a stretch
    that appears and vanishes in mid-view is likelier a false source."""
    end_in_view_frames: int = 3
    """How near (in frames) the sequence's first or last frame an end explains itself."""
    hole_max_frames: int = 20
    """With images: holes of up to this many frames inside a GT track are followed through the
    frames by template matching, and flagged as gaps where the object stays in view
    (:mod:`uavdt_refine.holes`). 0 disables."""
    hole_closure_iou: float = 0.5
    """A followed hole is flagged only if the patch lands on the track's box after the hole with
    at least this IoU."""
    hole_logit: float = 0.0
    """Logit of a followed hole's score before the appearance cues of gaps move it."""
    appearance_pivot: float = 0.75
    """With images: the colour-histogram similarity (flagged box vs. its GT track elsewhere) at
    which appearance is neutral evidence for gaps and extensions."""
    appearance_weight_missing: float = 12.0
    """Logit change per unit of similarity above the pivot for gap flags: a bridged hole that
    looks like its track is likelier a forgotten box, one that does not likelier a stretch
    where the object is hidden and the annotation rightly leaves it out (the detector may still
    fire on it now and then). On the synthetic train seeds real gaps have median similarity
    0.81, false ones 0.62."""
    detected_gap_hit_rate: float = 0.5
    """With images: a gap bridged by a proposal that detections back in at least this share of
    the hole's frames can only be lifted by the appearance cues, not lowered: the detector sees
    the object there, so a crop unlike the track's (a turn, a shadow, part of it hidden) says
    little against it. On the synthetic train-side seeds (0-2, 20-25) 16 of the 402 false gap
    groups are detected that often, and the rule finds 104 more dropped boxes for 3 false ones
    (seed 24's missing recall 0.944 -> 0.959); 0.6 and 0.7 find 73 and 54. Above 1 disables."""
    template_pivot: float = 0.8
    """With images: the template match (the GT track's grey patch searched for near the flagged
    box, best normalised cross-correlation) at which it is neutral evidence for a gap."""
    template_weight_missing: float = 7.5
    """Logit change per unit of template match above ``template_pivot`` for gap flags. The
    colour histogram of a 12-px box is noisy; whether the track's very patch is there is a
    second opinion (on the synthetic train seeds: real gaps median 0.93, false ones 0.77). It
    is what lifts the 1-3-box holes with no detection at all (forgotten boxes the hit-rate
    score puts near 0.2) over the floor; 7.5 was chosen on synthetic seeds 0-2 (4 left seed
    1's gap recall at 0.93, 8 and above let seed 0's occlusion holes in)."""
    gap_placement_similarity: float = 0.8
    """With images: a gap box is moved onto the best match of its GT track's grey patch nearby
    (within 0.3 box sizes) where that match reaches this normalised cross-correlation: the
    annotated patch of the very object places a small box better than the detector's box
    plus the track's offset. Above 1 disables."""
    appearance_weight_extension: float = 4.0
    """The same for a stretch continuing a GT track past its end, upwards only: one that looks
    like the track's object is likelier the object still there; one that does not may be the
    tracker having switched onto something else, a false source or an unannotated vehicle."""
    appearance_weight_removal: float = -12.0
    """The same for out-of-span / spurious boxes, each box against its track's nearest
    supported box (a box that looks like its track's object is likelier right; one showing
    background likelier wrong), around ``appearance_pivot_removal``. Measured on the synthetic
    train seeds: injected out-of-span boxes have median similarity 0.13, real ones 0.76."""
    appearance_pivot_removal: float = 0.6
    """With images: the colour-histogram similarity at which it is neutral for a removal box."""
    scaled_image_weight_removal: float = -120.0
    """Logit change per unit of scaled-image similarity (1 - MSE / 255^2 of the two crops at
    64 x 64, SFTrack's second cue) above ``scaled_image_pivot_removal`` for a removal box. The
    cue spans little (median 0.94 for injected boxes, 0.99 for real ones), hence the weight."""
    scaled_image_pivot_removal: float = 0.98
    """The scaled-image similarity at which it is neutral for a removal box."""
    surroundings_weight_removal: float = 12.0
    """Logit change per unit of a removal box's likeness to the ground around it
    (:func:`surroundings_similarity`) above ``surroundings_pivot_removal``, upwards only: a box
    that looks like what lies beside it holds no object, while one that stands out may show a
    neighbour, a marking or a shadow rather than its track's object. Unlike the two cues above
    it needs no box of the track to compare with, so it also judges whole spurious tracks and
    tracks whose only support is a stray detection on empty ground. Chosen on the removal
    flags of the 21 synthetic train-side seeds (0-2, 20-25, 32-43) with the floor held at
    ``min_removal_score_images`` (weights 4-24 and pivots 0.5-0.9 tried offline; lower pivots
    bought a little more recall for up to 0.02 of precision). Scanned with it, the removal
    target is met on 20 of them rather than 18: recall up on eleven (seed 32: 0.933 -> 0.961),
    precision within 0.001 everywhere."""
    surroundings_pivot_removal: float = 0.7
    """The surroundings similarity above which a removal box's score rises (injected boxes on
    no object: median 0.70; real ones: 0.38)."""
    drift_iou: float = 0.3
    """Drift (:mod:`uavdt_refine.drift`): a GT box overlapping its track's proposal (moved by
    the annotation's offset) less than this is far from it. Lower asks for grosser drift."""
    drift_agree_iou: float = 0.7
    """A GT box and a proposal box overlapping at least this much agree: they anchor a drift
    stretch and give the annotation's offset. Below ``attach_iou`` this would take the first
    boxes of a slow drift for agreement; near 1 only exact detections would anchor."""
    drift_min_far: int = 2
    """Far GT boxes facing a detected proposal box that a drift stretch needs. Fewer are
    detector noise on small boxes, or a turn that the proposal interpolated across."""
    drift_min_hit_rate: float = 0.25
    """Share of the proposal's boxes in a drift stretch that detections must back (the rest are
    interpolated); raising it trusts only well-detected proposals but loses drifts across
    bursts of detector misses."""
    drift_min_agree_run: int = 2
    """Consecutive agreeing boxes needed before agreement anchors a drift stretch: a drifting
    box that passes over another vehicle's proposal for a frame or two does not end it."""
    drift_anchor_boxes: int = 5
    """A stretch anchored on one side only (the GT track or the proposal ends) needs this many
    boxes there where GT and proposal agree (and no agreement with another proposal on the
    other side)."""
    drift_offset_boxes: int = 5
    """Agreeing boxes each side over which the proposal-to-GT offset (the annotation's style)
    is averaged."""
    drift_max_area_ratio: float = 2.0
    """A proposed drift correction whose area is more than this times the GT box's (or less
    than its inverse) is no correction: a box slides off its object without changing size
    much, while a proposal that grew onto a detection merging two cars side by side does.
    Injected drift boxes span area ratios 0.88-1.17 on the train draws."""
    min_drift_score: float = 0.5
    """Drift flags scoring below this are not written."""
    duplicate_iou: float = 0.5
    """Two GT boxes of different tracks in one frame overlapping at least this much annotate
    one object twice (:mod:`uavdt_refine.duplicates`; its score is their mean IoU over the
    stretch, so it is also the lowest score a duplicate flag can have)."""
    duplicate_min_frames: int = 3
    """Frames a stretch of two tracks annotating one object must last to be flagged: a box or
    two of overlap where two vehicles meet is no handover. 0 disables the rule."""
    duplicate_fit_margin: float = 0.1
    """Of two tracks annotating one object, the one that its detections fit worse (mean IoU
    over the stretch) by more than this is the duplicate; closer fits leave it to where the
    tracks end. On the nine semi-real train draws, 0.1 (and 0.05) found 362 of the 414 injected
    over-long boxes that lie on another track's object, with 43 wrong flags; deciding by the
    track ends alone found 332, with 73."""
    duplicate_apart_fraction: float = 0.25
    """A stretch in at least this fraction of whose frames the detector sees two objects (each
    box is the best GT box of a detection overlapping it by ``support_iou``,
    :func:`sole_detected`) is two vehicles close together, not one annotated twice, and is not
    flagged; 1.0 never leaves one out. A detector reports an object once (non-maximum
    suppression), so one object annotated twice has one detection at most. The demo's two cars
    at IoU 0.52-0.65 (S0102 ids 55 and 44) have one each in 4 of their 9 frames; a looser test
    (a detection owned by each box) cost right flags on the semi-real train draws."""
    drift_weights: tuple[float, ...] = (-2.36, 0.05, 4.73, 1.50, 1.67)
    """Logistic weights of a drift stretch's score over ``DRIFT_FEATURES`` of
    :mod:`uavdt_refine.drift`: bias, the proposal's detection hit rate in the stretch,
    log10(far boxes facing a detection), depth (1 - the lowest IoU) and anchored on both sides.
    Fitted (ridge 1) on the 178 candidate stretches with at least one far box facing a
    detection in the train sets (semi-real train, synthetic seeds 0-2 with and without
    images). Once the far boxes face detections, the hit rate adds nothing."""
    image_width: int = IMAGE_WIDTH
    image_height: int = IMAGE_HEIGHT

    def __post_init__(self) -> None:
        for name in ("cover_iou", "attach_iou", "support_iou", "ignore_overlap",
                     "outside_fraction", "clipped_extent_ratio", "max_spurious_support",
                     "stray_support_rate", "min_missing_score", "min_missing_score_images",
                     "min_removal_score", "min_removal_score_images", "prior_miss_rate",
                     "prior_miss_persistence",
                     "prior_end_error", "prior_spurious", "end_onset_decay",
                     "hidden_miss_probability", "appearance_pivot_removal", "template_pivot",
                     "extension_drop_allowance",
                     "scaled_image_pivot_removal", "surroundings_pivot_removal", "drift_iou",
                     "drift_agree_iou",
                     "drift_min_hit_rate",
                     "min_drift_score", "duplicate_iou", "duplicate_fit_margin",
                     "duplicate_apart_fraction"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
                raise ValueError(f"rules setting {name} must lie in [0, 1], got {value!r}")
        if not isinstance(self.keep_out_of_view_removals, bool):
            raise ValueError("rules setting keep_out_of_view_removals must be true or false, "
                             f"got {self.keep_out_of_view_removals!r}")
        if self.stray_support_rate <= 0.0:
            raise ValueError("rules setting stray_support_rate must be above 0")
        if self.end_onset_decay >= 1.0:
            raise ValueError("rules setting end_onset_decay must be below 1")
        if self.prior_miss_persistence >= 1.0:
            raise ValueError("rules setting prior_miss_persistence must be below 1")
        for name in ("support_window", "min_support_boxes", "offset_rows",
                     "duplicate_min_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (
                    0 if name in ("support_window", "duplicate_min_frames") else 1):
                raise ValueError(f"rules setting {name} must be a non-negative integer "
                                 f"(min_support_boxes, offset_rows >= 1), got {value!r}")
        if not isinstance(self.min_whole_track_length, int) or self.min_whole_track_length < 1:
            raise ValueError("rules setting min_whole_track_length must be an integer >= 1, "
                             f"got {self.min_whole_track_length!r}")
        if self.prior_weight < 0 or self.static_speed < 0:
            raise ValueError("rules settings prior_weight and static_speed must be >= 0")
        if not isinstance(self.detected_gap_hit_rate, int | float) or (
                self.detected_gap_hit_rate < 0):
            raise ValueError("rules setting detected_gap_hit_rate must be a number >= 0 (above 1 "
                             f"disables), got {self.detected_gap_hit_rate!r}")
        if self.hole_max_frames < 0 or not 0 <= self.hole_closure_iou <= 1:
            raise ValueError("rules settings hole_max_frames must be >= 0 and hole_closure_iou "
                             "within [0, 1]")
        if self.end_in_view_margin < 0 or self.end_in_view_frames < 0:
            raise ValueError("rules settings end_in_view_margin and end_in_view_frames must be "
                             ">= 0")
        if not isinstance(self.extension_drop_weight, int | float) or (
                self.extension_drop_weight < 0):
            raise ValueError("rules setting extension_drop_weight must be a number >= 0, got "
                             f"{self.extension_drop_weight!r}")
        if len(self.whole_track_weights) != len(WHOLE_TRACK_FEATURES):
            raise ValueError(f"rules setting whole_track_weights needs {len(WHOLE_TRACK_FEATURES)} "
                             f"numbers ({', '.join(WHOLE_TRACK_FEATURES)})")
        if len(self.whole_track_weights_images) != len(WHOLE_TRACK_FEATURES):
            raise ValueError("rules setting whole_track_weights_images needs "
                             f"{len(WHOLE_TRACK_FEATURES)} numbers")
        if len(self.attached_weights) != 5 or len(self.attached_weights_images) != 5:
            raise ValueError("rules settings attached_weights and attached_weights_images need "
                             "5 numbers each")
        if self.image_width < 1 or self.image_height < 1:
            raise ValueError("rules settings image_width and image_height must be >= 1")
        for name in ("drift_min_far", "drift_min_agree_run", "drift_anchor_boxes",
                     "drift_offset_boxes"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"rules setting {name} must be an integer >= 1, got {value!r}")
        if not self.drift_max_area_ratio >= 1:
            raise ValueError("rules setting drift_max_area_ratio must be >= 1, got "
                             f"{self.drift_max_area_ratio!r}")
        if len(self.drift_weights) != 5:
            raise ValueError("rules setting drift_weights needs 5 numbers (bias, hit_rate, "
                             "log_far_boxes, depth, both_sides)")

    @classmethod
    def from_dict(cls, values: dict) -> RulesConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown rules settings: {', '.join(unknown)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**values)


# ---------------------------------------------------------------------------------------------
# Box pairing, frame by frame


def _boxes(table: pd.DataFrame) -> np.ndarray:
    """The (N, 4) tlwh boxes of a table (column by column: a 4-column frame costs 4x more)."""
    return np.column_stack([table[name].to_numpy(dtype=np.float64)
                            for name in ("left", "top", "width", "height")]).reshape(-1, 4)


def best_overlap(frames_a: np.ndarray, boxes_a: np.ndarray, frames_b: np.ndarray,
                 boxes_b: np.ndarray, measure: str = "iou") -> tuple[np.ndarray, np.ndarray]:
    """For every box of ``a``, its largest overlap with a box of ``b`` in the same frame.

    Returns ``(value, index)``: value 0 and index -1 where no ``b`` box of the frame overlaps
    (of several ``b`` boxes reaching the largest value, the first). ``measure`` is ``"iou"`` or
    ``"ioa"`` (intersection over the area of the ``a`` box). ``frames`` may be any integer keys
    (e.g. sequence and frame combined). The same-frame pairs come from :mod:`sftrack.matching`
    (a sweep over sorted boxes: no pair that cannot overlap is ever formed).
    """
    from sftrack.matching import frame_pair_coverage, frame_pair_ious

    if measure not in ("iou", "ioa"):
        raise ValueError(f"unknown overlap measure {measure!r}")
    frames_a = np.asarray(frames_a, dtype=np.int64)
    boxes_a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    if len(frames_a) == 0 or len(frames_b) == 0:
        return _best_per_box(len(frames_a), *_NO_PAIRS)
    boxes_b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    pair = frame_pair_ious if measure == "iou" else frame_pair_coverage
    return _best_per_box(len(frames_a), *pair(frames_a, boxes_a,
                                              np.asarray(frames_b, dtype=np.int64), boxes_b))


_NO_PAIRS = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))


def _best_per_box(count: int, pa: np.ndarray, pb: np.ndarray, overlap: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`best_overlap` from its pairs, grouped by ``pa`` (each group ordered by ``pb``)."""
    value = np.zeros(count, dtype=np.float64)
    index = np.full(count, -1, dtype=np.int64)
    if len(pa) == 0:
        return value, index
    # The best of each group by a segmented max, then the first pair reaching it.
    starts = np.flatnonzero(np.r_[True, pa[1:] != pa[:-1]])
    best_value = np.maximum.reduceat(overlap, starts)
    sizes = np.diff(np.r_[starts, len(pa)])
    reaching = np.flatnonzero(overlap == np.repeat(best_value, sizes))
    first = reaching[np.r_[True, pa[reaching][1:] != pa[reaching][:-1]]]
    value[pa[first]] = overlap[first]
    index[pa[first]] = pb[first]
    return value, index


@dataclass(frozen=True, eq=False)
class BoxPairs:
    """Every same-frame pair of boxes of two tables that overlap (IoU > 0): row positions ``a``
    and ``b`` and their IoU, ordered by frame, then ``a``, then ``b``
    (:func:`sftrack.matching.frame_pair_ious`).

    The rules that compare GT and proposals (drift, missing, support) share one, of the GT
    sorted by (id, frame) and the proposals by (track_id, frame), the order each of them sorts
    its tables in.
    """

    a: np.ndarray
    b: np.ndarray
    iou: np.ndarray
    size_a: int
    size_b: int

    @classmethod
    def of(cls, table_a: pd.DataFrame, table_b: pd.DataFrame) -> BoxPairs:
        from sftrack.matching import frame_pair_ious

        pairs = _NO_PAIRS if len(table_a) == 0 or len(table_b) == 0 else frame_pair_ious(
            table_a["frame"].to_numpy(dtype=np.int64), _boxes(table_a),
            table_b["frame"].to_numpy(dtype=np.int64), _boxes(table_b))
        return cls(*pairs, len(table_a), len(table_b))

    @cached_property
    def best_of_a(self) -> tuple[np.ndarray, np.ndarray]:
        """Per ``a`` row: :func:`best_overlap` with the ``b`` boxes (IoU, row)."""
        return _best_per_box(self.size_a, self.a, self.b, self.iou)

    @cached_property
    def best_of_b(self) -> tuple[np.ndarray, np.ndarray]:
        """Per ``b`` row: :func:`best_overlap` with the ``a`` boxes (IoU, row)."""
        from sftrack.matching import order_by

        order = order_by(self.b, self.a, unique=True)
        return _best_per_box(self.size_b, self.b[order], self.a[order], self.iou[order])


def run_starts(*keys: np.ndarray) -> np.ndarray:
    """Boolean array: True where a new run starts (any key differs from the previous row)."""
    count = len(keys[0])
    start = np.ones(count, dtype=bool)
    for key in keys:
        start[1:] &= key[1:] == key[:-1]
    start[1:] = ~start[1:]
    start[0] = True
    return start


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def outside_fraction(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """Fraction of each tlwh box's area that lies outside a ``width`` x ``height`` image."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    inside_w = np.clip(boxes[:, 0] + boxes[:, 2], 0, width) - np.clip(boxes[:, 0], 0, width)
    inside_h = np.clip(boxes[:, 1] + boxes[:, 3], 0, height) - np.clip(boxes[:, 1], 0, height)
    area = boxes[:, 2] * boxes[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area > 0, 1.0 - inside_w * inside_h / area, 1.0)


def _evidence_strings(columns: dict[str, np.ndarray]) -> list[str]:
    """One compact JSON object per row from equal-length columns (floats to 4 decimals)."""
    table = pd.DataFrame({name: np.asarray(values) for name, values in columns.items()})
    if len(table) == 0:
        return []
    text = table.to_json(orient="records", lines=True, double_precision=4)
    return text.rstrip("\n").split("\n")


def _empty_rows() -> pd.DataFrame:
    return pd.DataFrame({
        "frame": np.zeros(0, np.int64), "kind": pd.Series([], dtype="string"),
        **{c: np.zeros(0) for c in ("left", "top", "width", "height")},
        "gt_id": np.zeros(0, np.int64), "proposal_id": np.zeros(0, np.int64),
        "group": np.zeros(0, np.int64), "score": np.zeros(0),
        "category": np.zeros(0, np.int64), "evidence": pd.Series([], dtype="string"),
    })


# ---------------------------------------------------------------------------------------------
# How the detector sees annotated objects


@dataclass(frozen=True)
class DetectorProfile:
    """How the detector sees the annotated objects of one sequence, by box size.

    Built from the detections that match GT boxes: the median score and the recall (share of
    GT boxes detected) per size bin, and the typical frame-to-frame jitter of a matched
    detection's centre relative to its size. A proposal that scores, fires or jitters unlike
    these is unlike the annotated vehicles.
    """

    sizes: np.ndarray
    scores: np.ndarray
    recalls: np.ndarray
    jitter: float

    def expected_score(self, size: np.ndarray) -> np.ndarray:
        return np.interp(np.log(np.maximum(size, 1.0)), self.sizes, self.scores)

    def expected_recall(self, size: np.ndarray) -> np.ndarray:
        return np.interp(np.log(np.maximum(size, 1.0)), self.sizes, self.recalls)


def _second_difference_jitter(ident: np.ndarray, frame: np.ndarray, centre: np.ndarray,
                              size: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per row k: |c[k-1] - 2 c[k] + c[k+1]| / size[k] where rows k-1, k, k+1 are consecutive
    frames of one track and all valid; NaN elsewhere. (Smooth motion cancels; noise stays.)"""
    out = np.full(len(ident), np.nan)
    if len(ident) < 3:
        return out
    ok = ((ident[2:] == ident[:-2]) & (frame[2:] == frame[:-2] + 2)
          & (frame[1:-1] == frame[:-2] + 1) & valid[2:] & valid[1:-1] & valid[:-2])
    second = centre[:-2] - 2 * centre[1:-1] + centre[2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.hypot(second[:, 0], second[:, 1]) / np.maximum(size[1:-1], 1.0)
    out[1:-1] = np.where(ok, value, np.nan)
    return out


def detector_profile(gt: pd.DataFrame, detections: pd.DataFrame, config: RulesConfig,
                     bins: int = 8,
                     match: tuple[np.ndarray, np.ndarray] | None = None) -> DetectorProfile:
    """The :class:`DetectorProfile` of one sequence (neutral defaults when there is no data).

    ``match``: :func:`owned_overlap` of ``gt`` sorted by (id, frame) and ``detections``, if
    already known."""
    default = DetectorProfile(np.array([0.0, 1.0]), np.array([0.5, 0.5]), np.array([0.8, 0.8]),
                              0.1)
    if len(gt) < 10 or len(detections) == 0:
        return default
    ordered = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    boxes = _boxes(ordered)
    frame = ordered["frame"].to_numpy(dtype=np.int64)
    iou, row = match if match is not None else owned_overlap(ordered, detections)
    detected = iou >= config.support_iou
    matched = iou >= 0.5
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3], 1.0))
    log_size = np.log(size)
    edges = np.unique(np.quantile(log_size, np.linspace(0, 1, bins + 1)))
    if len(edges) < 2:
        edges = np.array([log_size.min() - 0.5, log_size.min() + 0.5])
    which = np.clip(np.searchsorted(edges, log_size, side="right") - 1, 0, len(edges) - 2)
    centres = (edges[:-1] + edges[1:]) / 2
    det_scores = detections["score"].to_numpy(dtype=np.float64)
    score_of_row = np.where(matched, det_scores[np.maximum(row, 0)], np.nan)
    table = pd.DataFrame({"bin": which, "detected": detected, "score": score_of_row})
    per_bin = table.groupby("bin").agg(recall=("detected", "mean"), score=("score", "median"))
    per_bin = per_bin.reindex(np.arange(len(centres)))
    recall = per_bin["recall"].to_numpy()
    score = per_bin["score"].to_numpy()
    known = ~np.isnan(score) & ~np.isnan(recall)
    if not known.any():
        return default
    det_boxes = _boxes(detections)[np.maximum(row, 0)]
    det_centre = det_boxes[:, :2] + det_boxes[:, 2:] / 2
    jitter = _second_difference_jitter(ordered["id"].to_numpy(), frame, det_centre, size, matched)
    typical = float(np.nanmedian(jitter)) if np.isfinite(jitter).any() else default.jitter
    return DetectorProfile(centres[known], score[known], recall[known], max(typical, 1e-3))


# ---------------------------------------------------------------------------------------------
# Missing boxes and gaps


def _whole_track_features(run, rows, frame, track, boxes, size, detected, run_length,
                          run_hit_rate, run_mean_score, run_size, gt, gt_boxes, props,
                          detections, profile: DetectorProfile, config: RulesConfig,
                          scene=None, images_used: bool = False) -> np.ndarray:
    """(runs, len(WHOLE_TRACK_FEATURES)) feature matrix of candidate stretches. ``scene``: the
    scene motion (:class:`uavdt_refine.proposals.SceneMotion`; measured from the images when
    there are any), else it is read off the GT."""
    count = len(run_length)
    row_frame = frame[rows]
    # Moves with the scene: compare displacements over `lag` frames with the scene's. With the
    # image-measured scene motion, 10 frames (long enough that detector jitter on a fixed false
    # source averages below static_speed); with the GT-fitted one, 5 (its weights' setting).
    gt_frame = gt["frame"].to_numpy(dtype=np.int64)
    last_frame = max(int(frame.max()) if len(frame) else 1,
                     int(gt_frame.max()) if len(gt_frame) else 1)
    if scene is None or len(scene.scale) <= last_frame:
        from uavdt_refine.proposals import scene_motion_from_gt

        scene = scene_motion_from_gt(gt, last_frame)
    centre = boxes[rows, 0] + boxes[rows, 2] / 2 + 1j * (boxes[rows, 1] + boxes[rows, 3] / 2)
    lag = 10 if images_used else 5
    steps, still = _still_steps(run, row_frame, centre, count, scene, lag, config)
    static = np.where(steps > 0, still / np.maximum(steps, 1), 0.0)
    travel = _scene_travel(run, row_frame, centre, count, scene, static)
    # How often the annotated vehicles of this sequence keep still with the scene (parked
    # cars): a still stretch is only unlike them where they rarely do.
    order = np.lexsort((gt_frame, gt["id"].to_numpy()))
    gt_centre = ((gt_boxes[order, 0] + gt_boxes[order, 2] / 2)
                 + 1j * (gt_boxes[order, 1] + gt_boxes[order, 3] / 2))
    gt_steps, gt_still = _still_steps(np.zeros(len(order), dtype=np.int64), gt_frame[order],
                                      gt_centre, 1, scene, lag, config,
                                      gt["id"].to_numpy()[order])
    annotated_static = float(gt_still[0] / gt_steps[0]) if gt_steps[0] > 0 else 0.0

    jitter_ratio = np.ones(count)
    if detections is not None and len(detections) and "detection_index" in props:
        index = props["detection_index"].to_numpy(dtype=np.int64)[rows]
        raw = _boxes(detections)[np.maximum(index, 0)]
        raw_centre = raw[:, :2] + raw[:, 2:] / 2
        jitter = _second_difference_jitter(run, row_frame, raw_centre, size[rows],
                                           detected[rows] & (index >= 0))
        per_run = pd.Series(jitter).groupby(run).agg(["median", "count"]).reindex(range(count))
        enough = per_run["count"].fillna(0).to_numpy() >= 5
        jitter_ratio = np.where(enough, per_run["median"].to_numpy() / profile.jitter, 1.0)

    ends_in_view = _ends_in_view(run, rows, frame, track, boxes, gt, config)
    gt_area = float(np.median(gt_boxes[:, 2] * gt_boxes[:, 3])) if len(gt_boxes) else 0.0
    size_outlier = np.abs(np.log(run_size ** 2 / gt_area)) if gt_area > 0 else np.zeros(count)
    score_residual = np.abs(run_mean_score - profile.expected_score(run_size))
    hit_residual = run_hit_rate - profile.expected_recall(run_size)
    return np.column_stack([
        np.ones(count), np.log10(np.maximum(run_length, 1)), static, score_residual,
        hit_residual, np.log(np.clip(jitter_ratio, 0.05, 20.0)), size_outlier, run_mean_score,
        ends_in_view, static * (1.0 - annotated_static),
        static * np.minimum(travel / config.static_speed, 1.0),
    ])


def _scene_travel(run: np.ndarray, frame: np.ndarray, centre: np.ndarray, count: int, scene,
                  static: np.ndarray, reference_static: float = 0.8, reference_length: int = 30,
                  window: int = 30) -> np.ndarray:
    """Per run (rows sorted by run and frame), how fast it creeps through the scene (px per
    frame): how fast its boxes' offsets from where a point fixed in the scene at its first box
    would be grow, the median over the pairs of its boxes ``window`` boxes apart (a third of
    its length apart if shorter), less the sequence's common drift (the median rate of the
    other runs of at least ``reference_length`` boxes that keep still with the scene on at
    least ``reference_static`` of their steps, the false sources fixed in the world). A vehicle
    creeping along a slow lane travels over the whole stretch though its short steps keep
    still with the scene; a source fixed in the world does not, but the measured camera motion
    drifts by some hundredths of a pixel per frame, alike for everything in view. The median
    of pairs, not a line through all the boxes: a stretch that the tracker carried from one
    false source to another jumps once, which moves only the pairs across the jump."""
    if count == 0:
        return np.zeros(0)
    starts = np.flatnonzero(np.r_[True, run[1:] != run[:-1]])
    first = np.repeat(starts, np.diff(np.r_[starts, len(run)]))
    offset = centre - scene.carry(centre[first], frame[first], frame)
    boxes = np.bincount(run, minlength=count)
    apart = np.minimum(window, np.maximum((boxes - 1) // 3, 1))[run]
    early = np.flatnonzero(np.arange(len(run)) + apart < len(run))
    early = early[run[early + apart[early]] == run[early]]
    late = early + apart[early]
    rate = (offset[late] - offset[early]) / (frame[late] - frame[early])
    medians = (pd.DataFrame({"run": run[early], "x": rate.real, "y": rate.imag})
               .groupby("run").median().reindex(range(count)))
    paired = medians["x"].notna().to_numpy()
    slope = medians["x"].fillna(0.0).to_numpy() + 1j * medians["y"].fillna(0.0).to_numpy()
    reference = (static >= reference_static) & (boxes >= reference_length)

    def median(values: np.ndarray) -> complex:
        # No drift at all (the measured motion is right) counts as one more fixed source: one
        # creeping vehicle alone does not set the drift for the rest.
        values = np.r_[values, 0.0]
        return complex(np.median(values.real), np.median(values.imag))

    drift = np.full(count, median(slope[reference]), dtype=np.complex128)
    for index in np.flatnonzero(reference):  # each against the others (a handful a sequence)
        drift[index] = median(slope[reference & (np.arange(count) != index)])
    return np.where(paired, np.abs(slope - drift), 0.0)


def _still_steps(group: np.ndarray, frame: np.ndarray, centre: np.ndarray, count: int, scene,
                 lag: int, config: RulesConfig, track: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per group, the number of ``lag``-frame steps of one track (rows sorted by track and
    frame; ``track`` defaults to ``group``) and how many of them moved with the scene (a point
    fixed in the scene would have moved to within ``static_speed`` px/frame of the box)."""
    track = group if track is None else track
    if len(frame) <= lag:
        return np.zeros(count), np.zeros(count)
    same = (track[lag:] == track[:-lag]) & (frame[lag:] == frame[:-lag] + lag)
    carried = scene.carry(centre[:-lag], frame[:-lag], frame[lag:])
    residual = np.abs(centre[lag:] - carried) / lag
    steps = np.bincount(group[lag:][same], minlength=count).astype(np.float64)
    still = np.bincount(group[lag:][same], residual[same] < config.static_speed,
                        minlength=count).astype(np.float64)
    return steps, still


def _ends_in_view(run: np.ndarray, rows: np.ndarray, frame: np.ndarray, track: np.ndarray,
                  boxes: np.ndarray, gt: pd.DataFrame, config: RulesConfig) -> np.ndarray:
    """Per run of candidate rows (``rows`` index proposal rows sorted by track and frame), the
    share of its two ends that lie in mid-view (see ``RulesConfig.end_in_view_margin``)."""
    count = int(run.max()) + 1 if len(run) else 0
    if count == 0:
        return np.zeros(0)
    starts = np.r_[True, run[1:] != run[:-1]]
    first, last = rows[starts], rows[np.r_[starts[1:], True]]
    frames = np.concatenate([frame, gt["frame"].to_numpy(dtype=np.int64)])
    sequence_first, sequence_last = int(frames.min()), int(frames.max())
    edge = config.end_in_view_margin * np.maximum(boxes[:, 2], boxes[:, 3])
    clear = ((boxes[:, 0] > edge) & (boxes[:, 1] > edge)
             & (boxes[:, 0] + boxes[:, 2] < config.image_width - edge)
             & (boxes[:, 1] + boxes[:, 3] < config.image_height - edge))
    previous_same = np.r_[False, track[1:] == track[:-1]]
    next_same = np.r_[track[1:] == track[:-1], False]
    start_in_view = (clear[first] & ~previous_same[first]
                     & (frame[first] > sequence_first + config.end_in_view_frames))
    end_in_view = (clear[last] & ~next_same[last]
                   & (frame[last] < sequence_last - config.end_in_view_frames))
    return (start_in_view.astype(np.float64) + end_in_view) / 2


def _boundary_offsets(track: np.ndarray, linked: np.ndarray, offsets: np.ndarray,
                      rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The proposal-to-GT offset to carry from each linked row into a stretch after it (the
    mean over it and up to ``rows - 1`` linked rows before it, same track) and into a stretch
    before it (it and the ones after). One row's offset carries that frame's detector jitter;
    a few rows' mean carries how the annotators drew the object. ``track`` is sorted, rows of
    a track in frame order; ``offsets`` holds one row per linked row."""
    before = np.zeros((len(track), 4))
    after = np.zeros((len(track), 4))
    positions = np.flatnonzero(linked)
    if len(positions) == 0:
        return before, after
    owner = track[positions]
    rank = np.arange(len(positions))
    first = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    last = np.r_[first[1:] - 1, len(positions) - 1]
    counts = last - first + 1
    track_first = np.repeat(first, counts)
    track_last = np.repeat(last, counts)
    total = np.vstack([np.zeros((1, 4)), np.cumsum(offsets, axis=0)])
    low = np.maximum(rank - rows + 1, track_first)
    high = np.minimum(rank + rows - 1, track_last)
    before[positions] = (total[rank + 1] - total[low]) / (rank + 1 - low)[:, None]
    after[positions] = (total[high + 1] - total[rank]) / (high + 1 - rank)[:, None]
    return before, after


def find_missing(gt: pd.DataFrame, proposals: pd.DataFrame, ignore: pd.DataFrame | None,
                 config: RulesConfig, detections: pd.DataFrame | None = None,
                 also_annotated: pd.DataFrame | None = None,
                 profile: DetectorProfile | None = None, scene=None,
                 images_used: bool = False, pairs: BoxPairs | None = None,
                 attributes: pd.DataFrame | None = None) -> pd.DataFrame:
    """Missing and gap flag rows (without flag_id / sequence), groups numbered from 0.

    ``detections`` (the table the proposals were built from; needed for the jitter cue, via the
    proposals' ``detection_index``) and ``profile`` feed the score of unlinked stretches.
    ``also_annotated``: boxes annotated elsewhere that the checked GT leaves out on purpose
    (e.g. the partly out-of-view boxes of ``SEQ_gt_whole.txt`` that ``SEQ_gt.txt`` omits); a
    proposal they cover is not missing. ``pairs``: ``BoxPairs.of(gt, proposals sorted by
    (track_id, frame))``, if known. ``attributes``: the whole file's occlusion levels
    (:func:`hidden_border`), if known.
    """
    if len(proposals) == 0:
        return _empty_rows()
    if profile is None:
        profile = detector_profile(gt, detections if detections is not None else gt.iloc[:0],
                                   config)
    props = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    frame = props["frame"].to_numpy(dtype=np.int64)
    track = props["track_id"].to_numpy(dtype=np.int64)
    boxes = _boxes(props)
    detected = props["detected"].to_numpy(dtype=bool)
    det_score = props["score"].to_numpy(dtype=np.float64)
    gt_frame = gt["frame"].to_numpy(dtype=np.int64)
    gt_ids = gt["id"].to_numpy(dtype=np.int64)
    gt_boxes = _boxes(gt)

    pairs = pairs if pairs is not None else BoxPairs.of(gt, props)
    iou, gt_row = pairs.best_of_b
    attached_id = np.full(len(props), -1, dtype=np.int64)
    covered, best_held = _gt_coverage(pairs, gt_row, boxes, config)
    linked_rows = (iou >= config.attach_iou) & (gt_row >= 0) & ~best_held
    attached_id[linked_rows] = gt_ids[gt_row[linked_rows]]
    in_ignore = np.zeros(len(props), dtype=bool)
    if ignore is not None and len(ignore):
        # Inside a GT track's hole too: 25 of the 117 holes in the tracks of the real UAVDT GT
        # pass through an ignore region (which holds 0.35% of the boxes); annotators stop
        # there on purpose.
        ioa, _ = best_overlap(frame, boxes, ignore["frame"].to_numpy(), _boxes(ignore), "ioa")
        in_ignore = ioa >= config.ignore_overlap
    if also_annotated is not None and len(also_annotated):
        other, _ = best_overlap(frame, boxes, also_annotated["frame"].to_numpy(),
                                _boxes(also_annotated))
        in_ignore |= other >= config.cover_iou
    outside = outside_fraction(boxes, config.image_width, config.image_height)
    candidate = ~covered & ~in_ignore & (outside < 0.5)

    linked = attached_id >= 0
    before, after = marked_neighbours(linked, track)

    rows = np.flatnonzero(candidate)
    if len(rows) == 0:
        return _empty_rows()
    # Runs of consecutive candidate rows of one track.
    new_run = np.ones(len(rows), dtype=bool)
    new_run[1:] = (rows[1:] != rows[:-1] + 1) | (track[rows[1:]] != track[rows[:-1]])
    run = np.cumsum(new_run) - 1
    run_first = rows[new_run]
    run_last = rows[np.append(np.flatnonzero(new_run)[1:] - 1, len(rows) - 1)]
    run_before = before[run_first]
    run_after = after[run_last]
    before_id = np.where(run_before >= 0, attached_id[np.maximum(run_before, 0)], -1)
    after_id = np.where(run_after >= 0, attached_id[np.maximum(run_after, 0)], -1)

    # A GT track can only have lost a stretch if it has no box in any frame of the stretch.
    gt_keys = np.unique(gt_ids * 1_000_000 + gt_frame)

    def absent_throughout(candidate_id: np.ndarray) -> np.ndarray:
        per_row = candidate_id[run]
        present = np.isin(per_row * 1_000_000 + frame[rows], gt_keys) & (per_row >= 0)
        return (candidate_id >= 0) & (np.bincount(run, present, minlength=len(run_first)) == 0)

    before_ok = absent_throughout(before_id)
    after_ok = absent_throughout(after_id)
    is_gap = before_ok & after_ok & (before_id == after_id)
    # The nearer side wins for an extension; a gap uses both.
    use_before = before_ok & (~after_ok | (frame[run_first] - frame[np.maximum(run_before, 0)]
                                          <= frame[np.maximum(run_after, 0)] - frame[run_last]))
    link_id = np.where(is_gap | use_before, before_id, np.where(after_ok, after_id, -1))

    # Box to add: the proposal box plus the proposal->GT offset at the boundary (interpolated
    # across a gap), so the added box matches how the annotators drew this object.
    offset_before, offset_after = _boundary_offsets(
        track, linked, gt_boxes[gt_row[linked]] - boxes[linked], config.offset_rows)
    run_of_row = run
    off_before = offset_before[np.maximum(run_before, 0)][run_of_row]
    off_after = offset_after[np.maximum(run_after, 0)][run_of_row]
    f_before = frame[np.maximum(run_before, 0)][run_of_row].astype(np.float64)
    f_after = frame[np.maximum(run_after, 0)][run_of_row].astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((frame[rows] - f_before) / np.maximum(f_after - f_before, 1), 0, 1)[:, None]
    row_gap = is_gap[run_of_row][:, None]
    row_before = use_before[run_of_row][:, None]
    row_after = (~use_before & after_ok)[run_of_row][:, None]
    row_offset = np.where(row_gap, off_before * (1 - t) + off_after * t,
                          np.where(row_before, off_before, np.where(row_after, off_after, 0.0)))
    out_boxes = boxes[rows] + row_offset
    out_boxes[:, 2:] = np.maximum(out_boxes[:, 2:], 1.0)

    # Per-run statistics for the score.
    run_length = np.bincount(run).astype(np.float64)
    row_detected = detected[rows]
    run_hits = np.bincount(run, row_detected).astype(np.float64)
    run_hit_rate = run_hits / run_length
    run_mean_score = (np.bincount(run, np.where(row_detected, det_score[rows], 0.0))
                      / np.maximum(run_hits, 1))
    size = np.sqrt(np.maximum(boxes[:, 2] * boxes[:, 3], 1.0))
    run_size = pd.Series(size[rows]).groupby(run).median().to_numpy()
    track_length = np.bincount(track - track.min())[track[run_first] - track.min()].astype(float)
    features = _whole_track_features(run, rows, frame, track, boxes, size, detected, run_length,
                                     run_hit_rate, run_mean_score, run_size, gt, gt_boxes,
                                     props, detections, profile, config, scene, images_used)

    track_hits = np.bincount(track - track.min(), detected)[track[run_first] - track.min()]
    elsewhere = track_length - run_length
    track_hit_rate = np.where(elsewhere > 0, (track_hits - run_hits) / np.maximum(elsewhere, 1),
                              run_hit_rate)
    hit_rate_drop = np.maximum(track_hit_rate - run_hit_rate, 0.0)
    weights = np.asarray(config.attached_weights_images if images_used
                         else config.attached_weights)
    hidden = np.zeros(len(run_first), dtype=bool)
    gaps = np.flatnonzero(is_gap)
    hidden[gaps] = hidden_border(gt, attributes, gt_row[run_before[gaps]],
                                 gt_row[run_after[gaps]])
    attached_logit = (weights[0] + weights[1] * run_hit_rate + weights[2] * run_mean_score
                      + weights[3] * np.log10(np.maximum(track_length, 1))
                      + weights[4] * hit_rate_drop
                      + hidden * (config.hidden_border_weight_images if images_used
                                  else config.hidden_border_weight))
    whole_logit = features @ np.asarray(config.whole_track_weights_images if images_used
                                        else config.whole_track_weights)
    # A hole both sides of which the tracker ties to one GT track is very likely a real gap;
    # a stretch continuing a GT track on one side only must also look like a real object (a
    # tracker can drift from a vehicle onto a false source), so it gets the whole-track score
    # with a bonus for the continuation.
    # An extension the detector backs far less often than its proposal elsewhere is likelier
    # the tracker coasting on something else after the annotated object ended.
    extension = (link_id >= 0) & ~is_gap
    extension_drop = np.maximum(hit_rate_drop - config.extension_drop_allowance, 0.0)
    extension_logit = config.extension_bonus - config.extension_drop_weight * extension_drop
    run_score = np.where(is_gap, _sigmoid(attached_logit),
                         _sigmoid(whole_logit + np.where(extension, extension_logit, 0.0)))
    backed = row_detected.copy()
    if "image_matched" in props:
        backed |= props["image_matched"].to_numpy(dtype=bool)[rows]
    run_evidence = np.bincount(run, backed, minlength=len(run_first))
    keep_run = (run_score >= config.min_missing_score) & (
        (link_id >= 0) | ((run_length >= config.min_whole_track_length) & (run_evidence > 0)))

    keep_row = keep_run[run]
    if config.border_margin >= 0:
        margin = config.border_margin
        at_border = ((out_boxes[:, 0] <= margin) | (out_boxes[:, 1] <= margin)
                     | (out_boxes[:, 0] + out_boxes[:, 2] >= config.image_width - margin)
                     | (out_boxes[:, 1] + out_boxes[:, 3] >= config.image_height - margin))
        keep_row &= ~(at_border & (extension | is_gap)[run])
    kinds = np.where(is_gap, "gap", "missing")
    kept = np.flatnonzero(keep_row)
    kept_run = run[kept]
    kept_rows = rows[kept]
    evidence = _evidence_strings({
        "detected": row_detected[kept],
        "detection_score": np.where(row_detected[kept], det_score[kept_rows], 0.0),
        "iou_nearest_gt": iou[kept_rows], "run_length": run_length[kept_run].astype(np.int64),
        "run_hit_rate": run_hit_rate[kept_run], "run_mean_score": run_mean_score[kept_run],
        "track_length": track_length[kept_run].astype(np.int64),
        "track_hit_rate": track_hit_rate[kept_run],
        "linked_gt_id": link_id[kept_run], "hidden_border": hidden[kept_run],
        **{name: features[kept_run, column] for column, name in enumerate(WHOLE_TRACK_FEATURES)
           if name not in ("bias", "mean_score")},
    })
    result = pd.DataFrame({
        "frame": frame[kept_rows], "kind": kinds[kept_run],
        "left": out_boxes[kept, 0], "top": out_boxes[kept, 1],
        "width": out_boxes[kept, 2], "height": out_boxes[kept, 3],
        "gt_id": link_id[kept_run], "proposal_id": track[kept_rows], "group": kept_run,
        "score": run_score[kept_run],
        "category": props["category"].to_numpy(dtype=np.int64)[kept_rows],
        "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result


def _gt_coverage(pairs: BoxPairs, gt_row: np.ndarray, boxes: np.ndarray, config: RulesConfig
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per proposal row (``pairs``: ``BoxPairs.of(gt, proposals)``; ``gt_row``: each row's
    best-overlapping GT row, ``pairs.best_of_b``; ``boxes``: the proposals' boxes): whether a
    GT box covers it (``cover_iou``) that no other, distinct proposal box holds, and whether its
    best-overlapping GT box is so held (then it may not link to that track either).

    A GT box is held by another proposal box when that box overlaps it by ``attach_iou`` and
    more than this one does, and overlaps this one by less than ``attach_iou`` (see
    ``RulesConfig.cover_iou``)."""
    close = pairs.iou >= config.cover_iou
    gt_of, row, iou = pairs.a[close], pairs.b[close], pairs.iou[close]
    holder_iou, holder = pairs.best_of_a
    holder_iou, holder = holder_iou[gt_of], holder[gt_of]
    held = ((holder != row) & (holder_iou >= config.attach_iou) & (holder_iou > iou)
            & (iou_matrix_pairs(boxes[row], boxes[np.maximum(holder, 0)]) < config.attach_iou))
    covered = np.zeros(len(boxes), dtype=bool)
    covered[row[~held]] = True
    best_held = np.zeros(len(boxes), dtype=bool)
    best_held[row[held & (gt_of == gt_row[row])]] = True
    return covered, best_held


# ---------------------------------------------------------------------------------------------
# Out-of-span ends and spurious tracks


def owned_overlap(gt: pd.DataFrame, other: pd.DataFrame, same_object_iou: float = 0.5,
                  pairs: BoxPairs | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per GT row: the largest IoU with a box of ``other`` (detections, proposals) that belongs
    to this GT box, and that box's row (-1 if none).

    A box belongs to the GT box it overlaps most in its frame, or to any GT box that overlaps
    that one by ``same_object_iou`` (two annotations of one object). Ownership keeps one
    object's detections from vouching for a neighbour: a car driving into the place where an
    over-long GT track of another car goes on does not support it. ``pairs``:
    ``BoxPairs.of(gt, other)``, if known.
    """
    pairs = pairs if pairs is not None else BoxPairs.of(gt, other)
    pa, pb, iou = pairs.a, pairs.b, pairs.iou
    # Each other box's owner: the GT box it overlaps most (every paired box has one).
    owner_of_pair = pairs.best_of_b[1][pb]
    own = owner_of_pair == pa
    shared = ~own
    if shared.any():
        gt_boxes = _boxes(gt)
        twin = iou_matrix_pairs(gt_boxes[pa[shared]], gt_boxes[owner_of_pair[shared]])
        own[np.flatnonzero(shared)[twin >= same_object_iou]] = True
    return _best_per_box(len(gt), pa[own], pb[own], iou[own])


def sole_detected(pairs: BoxPairs, min_iou: float) -> np.ndarray:
    """Per ``a`` row (GT) of ``pairs`` (GT against detections): some detection overlaps it by
    at least ``min_iou`` and overlaps no other GT box of the frame more (its best GT box is
    this one, the first of several equal). Two boxes on one object share their detection, so
    at most one of them is sole-detected; two objects close together each have their own."""
    detected = np.zeros(pairs.size_a, dtype=bool)
    value, row = pairs.best_of_b
    detected[row[(row >= 0) & (value >= min_iou)]] = True
    return detected


def iou_matrix_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Elementwise IoU of two (K, 4) tlwh arrays (row k of ``a`` with row k of ``b``)."""
    width = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    height = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    intersection = np.clip(width, 0, None) * np.clip(height, 0, None)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - intersection
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, intersection / union, 0.0)


def gt_support(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
               config: RulesConfig, match: tuple[np.ndarray, np.ndarray] | None = None,
               out_of_view: np.ndarray | None = None, proposal_pairs: BoxPairs | None = None,
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per GT row (in ``gt``'s order): (supported, detected, best detection IoU, its score).

    A GT box is detected when a detection it owns (:func:`owned_overlap`) overlaps it by at
    least ``support_iou``; supported when it is detected or an owned proposal box (including
    boxes the tracker filled between detections) overlaps it that much. Boxes that show less
    than half of their object (:func:`mostly_out_of_view`; ``gt`` sorted by id, frame) are
    neither. ``match``: ``owned_overlap(gt, detections)`` if known. ``out_of_view``: the
    per-row mask of boxes that are neither, if known (else :func:`mostly_out_of_view`).
    ``proposal_pairs``: ``BoxPairs.of(gt, proposals)``, if known.
    """
    det_iou, det_row = match if match is not None else owned_overlap(gt, detections)
    det_score = np.where(det_row >= 0,
                         detections["score"].to_numpy(dtype=np.float64)[np.maximum(det_row, 0)]
                         if len(detections) else 0.0, 0.0)
    prop_iou, _ = owned_overlap(gt, proposals, pairs=proposal_pairs)
    inside = ~(mostly_out_of_view(gt, config) if out_of_view is None else out_of_view)
    detected = (det_iou >= config.support_iou) & inside
    supported = detected | ((prop_iou >= config.support_iou) & inside)
    return supported, detected, det_iou, det_score


def _edge_extents(boxes: np.ndarray, config: RulesConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per box and image edge (left, top, right, bottom): whether it touches that edge (within a
    pixel: boxes snap to the pixel grid), and its extent across it (width or height)."""
    margin = 1.0
    touches = np.stack([boxes[:, 0] <= margin, boxes[:, 1] <= margin,
                        boxes[:, 0] + boxes[:, 2] >= config.image_width - margin,
                        boxes[:, 1] + boxes[:, 3] >= config.image_height - margin], axis=1)
    extent = boxes[:, [2, 3, 2, 3]]
    return touches, extent


def marked_neighbours(marked: np.ndarray, ident: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a table sorted by (id, frame): the nearest ``marked`` row of the same id at or
    before it, and at or after it (-1 if none), by a forward and a backward fill."""
    count = len(ident)
    position = np.arange(count)
    before = np.maximum.accumulate(np.where(marked, position, -1))
    before = np.where((before >= 0) & (ident[np.maximum(before, 0)] == ident), before, -1)
    after = np.minimum.accumulate(np.where(marked, position, count)[::-1])[::-1]
    after = np.where((after < count) & (ident[np.minimum(after, count - 1)] == ident), after, -1)
    return before, after


def _nearest_marked(ident: np.ndarray, frame: np.ndarray, marked: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per row of a table sorted by (id, frame): the nearest ``marked`` row of the same id (-1
    if none) and its signed frame offset (inf if none)."""
    before, after = marked_neighbours(marked, ident)
    gap_before = np.where(before >= 0, frame - frame[np.maximum(before, 0)], np.inf)
    gap_after = np.where(after >= 0, frame[np.maximum(after, 0)] - frame, np.inf)
    nearest = np.where(gap_before <= gap_after, before, after)
    offset = np.where(gap_before <= gap_after, -gap_before, gap_after)
    return nearest, offset


def below_annotated_out_of_view(gt_sorted: pd.DataFrame, attributes: pd.DataFrame | None,
                                config: RulesConfig) -> np.ndarray:
    """Per GT row (sorted by id, frame): the box is annotated as in view, yet it lies beyond
    boxes of its track that the same annotation marks as out of view, shows no more of the
    object than they do, and stays that size.

    Precisely: the nearest box of the track (whole file) marked out of view (``out_of_view``
    >= 2) touches an image edge the box touches, is no more than ``out_of_view_tolerance``
    pixels smaller across it, and lies between the box and the track's nearest box clear of
    the edges; and the box has the same extent across the edge as the box of an adjacent frame.
    A real vehicle leaving the view goes in view, cut, marked out of view, gone (one coming in
    the other way round), and shrinks across the edge as it goes; an annotator who dragged the
    box along the border after the object left (or before it came in) leaves boxes of one size
    past the marked ones. They may creep along the edge, so they need not be held still. In the
    real UAVDT GT (50 sequences, 763,817 boxes) 25 boxes of 8 tracks fit.
    """
    result = np.zeros(len(gt_sorted), dtype=bool)
    if (attributes is None or len(attributes) == 0 or "out_of_view" not in attributes
            or config.out_of_view_tolerance < 0 or len(gt_sorted) == 0):
        return result
    level = attributes["out_of_view"].to_numpy(dtype=np.int64)
    if not (level >= 2).any():
        return result
    from sftrack.matching import order_by

    # Each GT box's own level (1, in view, where the whole file lacks the box).
    gt_id = gt_sorted["id"].to_numpy(dtype=np.int64)
    gt_frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    attr_id = attributes["id"].to_numpy(dtype=np.int64)
    attr_frame = attributes["frame"].to_numpy(dtype=np.int64)
    span = int(max(gt_frame.max(), attr_frame.max())) + 1
    keys, first = np.unique(attr_id * span + attr_frame, return_index=True)
    gt_keys = gt_id * span + gt_frame
    slot = np.minimum(np.searchsorted(keys, gt_keys), len(keys) - 1)
    own = np.where(keys[slot] == gt_keys, level[first[slot]], 1)
    # The GT boxes and the whole file's boxes of each track, in frame order (GT first on ties).
    order = order_by(np.r_[gt_id, attr_id], np.r_[gt_frame, attr_frame])
    ident = np.r_[gt_id, attr_id][order]
    frame = np.r_[gt_frame, attr_frame][order]
    gt_boxes = _boxes(gt_sorted)
    table_boxes = np.concatenate([gt_boxes, _boxes(attributes)])[order]
    table_level = np.r_[own, level][order]
    row = np.r_[np.arange(len(gt_sorted)), np.full(len(attributes), -1)][order]
    touches, extent = _edge_extents(table_boxes, config)
    reference, offset = _nearest_marked(ident, frame, table_level >= 2)
    _, clear_offset = _nearest_marked(ident, frame, ~touches.any(axis=1))
    ref = np.maximum(reference, 0)
    small = touches & touches[ref] & (extent <= extent[ref] + config.out_of_view_tolerance)
    between = ((np.sign(offset) == np.sign(clear_offset))
               & (np.abs(offset) < np.abs(clear_offset)))
    hit = (reference >= 0) & (row >= 0) & small.any(axis=1) & between
    # Held across the edge: the same extent across it as in an adjacent frame of the track.
    touches_gt, extent_gt = _edge_extents(gt_boxes, config)
    across = np.where(touches_gt, extent_gt, np.inf).min(axis=1)
    same = ((gt_id[1:] == gt_id[:-1]) & (gt_frame[1:] == gt_frame[:-1] + 1)
            & np.isfinite(across[1:]) & (across[1:] == across[:-1]))
    held = np.r_[False, same] | np.r_[same, False]
    hit &= held[np.maximum(row, 0)]
    result[row[hit]] = True
    return result & (own <= 1)


def mostly_out_of_view(gt_sorted: pd.DataFrame, config: RulesConfig) -> np.ndarray:
    """Per GT row (sorted by id, frame): the box shows about half of its object or less, by
    convention an out-of-view box that the evaluation file should not hold.

    Either more than ``outside_fraction`` of the box lies outside the image, or the box is
    parked at the image edge: it touches the edge, its extent across that edge is below
    ``clipped_extent_ratio`` of the same extent of the nearest box of its track clear of the
    edges, and it is held still (the same box as in an adjacent frame: a real box cut by the
    edge changes from frame to frame as its object moves across the edge). That is the box
    of an annotator who dragged it to the border and kept it there after the object left; a
    detector that still sees the visible part of the leaving vehicle cannot tell it from a real
    box. In the real UAVDT GT (50 sequences), 359 track-end boxes are cut below 0.55 of their
    object's extent, and 6 of them are held.
    """
    boxes = _boxes(gt_sorted)
    width, height = config.image_width, config.image_height
    outside = outside_fraction(boxes, width, height) > config.outside_fraction
    if config.clipped_extent_ratio <= 0 or len(gt_sorted) == 0:
        return outside
    margin = 1.0  # a box within a pixel of the edge touches it (boxes snap to the pixel grid)
    cut_x = (boxes[:, 0] <= margin) | (boxes[:, 0] + boxes[:, 2] >= width - margin)
    cut_y = (boxes[:, 1] <= margin) | (boxes[:, 1] + boxes[:, 3] >= height - margin)
    clear = ~(cut_x | cut_y)
    ident = gt_sorted["id"].to_numpy()
    frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    # The nearest clear box of the same track.
    reference, _ = _nearest_marked(ident, frame, clear)
    known = reference >= 0
    full = boxes[np.maximum(reference, 0), 2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.minimum(np.where(cut_x, boxes[:, 2] / full[:, 0], np.inf),
                           np.where(cut_y, boxes[:, 3] / full[:, 1], np.inf))
    same = (ident[1:] == ident[:-1]) & (frame[1:] == frame[:-1] + 1) & np.all(
        boxes[1:] == boxes[:-1], axis=1)
    held = np.r_[False, same] | np.r_[same, False]
    return outside | (known & held & (ratio < config.clipped_extent_ratio))


def miss_statistics(gt_sorted: pd.DataFrame, detected: np.ndarray,
                    config: RulesConfig) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The detector's miss behaviour inside each GT track: per row (rate, persistence) of its
    track, and the sequence's pooled (rate, persistence).

    ``detected`` is per-row detector support (detections only: proposals are filled between
    detections, so they would hide exactly the misses measured here). Only rows between a
    track's first and last detected box count, so the numbers describe the detector on real
    objects, not the end runs under test. ``rate`` = P(miss); ``persistence`` = P(miss at k+1 |
    miss at k), i.e. how bursty the misses are. The sequence's figures are blended with the
    configured priors, each track's with the sequence's (``prior_weight`` frames' worth).
    """
    ident = gt_sorted["id"].to_numpy()
    position = np.arange(len(ident))
    big = np.iinfo(np.int64).max
    first = pd.Series(np.where(detected, position, big)).groupby(ident).transform("min").to_numpy()
    last = pd.Series(np.where(detected, position, -1)).groupby(ident).transform("max").to_numpy()
    interior = (position > first) & (position < last)
    miss = ~detected & interior
    pair = np.zeros(len(ident), dtype=bool)  # row k and k+1 both interior, same track
    pair[:-1] = interior[1:] & interior[:-1] & (ident[1:] == ident[:-1])
    from_miss = miss & pair
    stays = np.zeros(len(ident), dtype=bool)
    stays[:-1] = from_miss[:-1] & miss[1:]
    weight = config.prior_weight
    sums = pd.DataFrame({"id": ident, "interior": interior, "miss": miss, "from_miss": from_miss,
                         "stays": stays}).groupby("id").sum()
    rate = ((sums["miss"].sum() + weight * config.prior_miss_rate)
            / (sums["interior"].sum() + weight))
    persistence = (sums["stays"].sum() + weight * config.prior_miss_persistence) / (
        sums["from_miss"].sum() + weight)
    track_rate = (sums["miss"] + weight * rate) / (sums["interior"] + weight)
    track_persistence = (sums["stays"] + weight * persistence) / (sums["from_miss"] + weight)
    row_rate = track_rate.reindex(ident).to_numpy()
    row_persistence = np.minimum(track_persistence.reindex(ident).to_numpy(), 0.995)
    return row_rate, row_persistence, float(rate), float(min(persistence, 0.995))


def visibility_class(gt_sorted: pd.DataFrame, attributes: pd.DataFrame | None) -> np.ndarray:
    """Per GT row: 0 for a box annotated as fully in view and not occluded (or without
    attributes), else ``10 * occlusion + out_of_view`` from the whole file's attributes."""
    if attributes is None or len(attributes) == 0 or "occlusion" not in attributes:
        return np.zeros(len(gt_sorted), dtype=np.int64)
    code = attributes["occlusion"].to_numpy(dtype=np.int64) * 10 + attributes[
        "out_of_view"].to_numpy(dtype=np.int64)
    lookup = pd.Series(code, index=pd.MultiIndex.from_arrays(
        [attributes["frame"].to_numpy(np.int64), attributes["id"].to_numpy(np.int64)]))
    lookup = lookup[~lookup.index.duplicated()]
    found = lookup.reindex(pd.MultiIndex.from_arrays([gt_sorted["frame"].to_numpy(np.int64),
                                                      gt_sorted["id"].to_numpy(np.int64)]))
    code = found.fillna(11).to_numpy(dtype=np.int64)
    return np.where(code == 11, 0, code)


LARGE_OCCLUSION = 2
"""The whole file's occlusion level 'large' (UAVDT: 1 no, 2 large, 3 medium, 4 small)."""


def hidden_border(gt: pd.DataFrame, attributes: pd.DataFrame | None, before_row: np.ndarray,
                  after_row: np.ndarray) -> np.ndarray:
    """Per hole of a GT track (``before_row`` / ``after_row``: the positions in ``gt`` of its
    boxes either side): whether the whole file's ``attributes`` mark either of those boxes
    largely occluded (:func:`visibility_class`). False throughout without attributes."""
    rows = np.r_[np.asarray(before_row, dtype=np.int64), np.asarray(after_row, dtype=np.int64)]
    level = visibility_class(gt.iloc[rows], attributes) // 10
    large = (level == LARGE_OCCLUSION).reshape(2, -1)
    return large[0] | large[1]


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


def _windowed_count(ident: np.ndarray, flag: np.ndarray, half: int) -> np.ndarray:
    """Per row (rows sorted by track): how many rows of the same track within ``half`` rows
    either side (the row included) have ``flag`` set."""
    count = len(flag)
    padded = np.r_[0, np.cumsum(flag.astype(np.int64))]
    position = np.arange(count)
    start = pd.Series(position).groupby(ident).transform("min").to_numpy()
    stop = pd.Series(position).groupby(ident).transform("max").to_numpy()
    lo = np.maximum(position - half, start)
    hi = np.minimum(position + half, stop)
    return padded[hi + 1] - padded[lo]


def _end_run_posterior(log_chance: np.ndarray, starts: np.ndarray,
                       config: RulesConfig) -> np.ndarray:
    """Per box of unsupported end runs (concatenated, each in order of distance from the
    support, ``starts`` marking each run's first box; ``log_chance`` = log C_k, the likelihood
    ratio real / wrong of the run's first k boxes): P(box k is wrong | the whole run).

    Hypotheses: the object really ends j boxes into the run (0 <= j < D, prior
    ``prior_end_error * (1 - decay) * decay ** j``; boxes beyond j are wrong), or the whole run
    of D boxes is real and missed (prior ``1 - prior_end_error``). Their likelihood ratios are
    C_j (C_0 = 1), so box k is wrong with probability ``sum_{j<k} pi_j C_j / sum_j pi_j C_j``.
    Pooling the run matters: the first box beyond the support is not suspicious on its own (one
    miss is common), but it is when twenty more misses follow it.
    """
    count = len(log_chance)
    run = np.cumsum(starts) - 1
    first = np.flatnonzero(starts)
    index = np.arange(count) - first[run]  # k - 1
    # log C_{k-1}: the chance of the boxes before this one (0 for the run's first box).
    previous = np.where(starts, 0.0, np.r_[0.0, log_chance[:-1]])
    decay = config.end_onset_decay
    with np.errstate(divide="ignore", invalid="ignore"):  # decay 0: onsets beyond j = 0 weigh 0
        log_decay = np.log(decay)
    log_onset = (np.log(config.prior_end_error) + np.log1p(-decay)
                     + np.where(index == 0, 0.0, index * log_decay))
    log_term = np.where(index == 0, log_onset, log_onset + previous)  # pi_{k-1} C_{k-1}
    last = np.r_[first[1:], count] - 1
    log_all_real = np.log1p(-config.prior_end_error) + log_chance[last]
    # Normalise per run in log space (shift by the run's largest term) to avoid underflow.
    peak = np.maximum(pd.Series(log_term).groupby(run).transform("max").to_numpy(),
                      log_all_real[run])
    terms = np.exp(log_term - peak)
    cumulative = np.cumsum(terms)
    before = np.r_[0.0, cumulative][first][run]
    numerator = cumulative - before
    total = numerator[last][run] + np.exp(log_all_real[run] - peak)
    return numerator / total


def find_removals(gt: pd.DataFrame, detections: pd.DataFrame, proposals: pd.DataFrame,
                  config: RulesConfig, attributes: pd.DataFrame | None = None,
                  profile: DetectorProfile | None = None,
                  match: tuple[np.ndarray, np.ndarray] | None = None,
                  proposal_pairs: BoxPairs | None = None) -> pd.DataFrame:
    """Out-of-span and spurious flag rows (without flag_id / sequence), groups from 0.

    Scoring: the k-th unsupported box beyond a track's supported part is legitimate only if the
    detector missed the real object k frames running. Its chance under the sequence's miss
    model is ``C_k = q_1 q_2 ... q_k`` with ``q_1`` the box's miss probability
    (:func:`box_miss_probability`) and later factors at least the miss persistence (misses come
    in bursts). An end run's boxes are scored together (:func:`_end_run_posterior`): box k is
    wrong when the object really stopped before it, which the misses of the boxes beyond k
    make likelier too, so a long run lifts its first boxes (one miss after the last detection
    is common; twenty are not). Spurious tracks: ``prior / (prior + (1 - prior) x chance)`` with
    their own prior and the chance over the whole track. ``attributes`` (frame, id, occlusion,
    out_of_view: the whole file) let annotated occlusion explain misses. ``proposal_pairs``:
    ``BoxPairs.of`` the GT sorted by (id, frame) and ``proposals``, if known.
    """
    if len(gt) == 0:
        return _empty_rows()
    gt_sorted = gt.sort_values(["id", "frame"], kind="stable", ignore_index=True)
    if match is None:
        match = owned_overlap(gt_sorted, detections)
    if profile is None:
        profile = detector_profile(gt_sorted, detections, config, match=match)
    # Boxes out of view by the annotation's own measure are unsupported, but not floored like
    # the boxes that show half of their object or less (real UAVDT attributes are noisy).
    out_of_view = mostly_out_of_view(gt_sorted, config)
    outside = out_of_view | below_annotated_out_of_view(gt_sorted, attributes, config)
    supported, detected, det_iou, det_score = gt_support(gt_sorted, detections, proposals, config,
                                                         match, outside, proposal_pairs)
    rate, persistence, sequence_rate, _ = miss_statistics(gt_sorted, detected, config)
    classes = visibility_class(gt_sorted, attributes)
    miss = box_miss_probability(gt_sorted, detected, classes, rate, profile, config)
    ident = gt_sorted["id"].to_numpy(dtype=np.int64)
    frame = gt_sorted["frame"].to_numpy(dtype=np.int64)
    boxes = _boxes(gt_sorted)
    position = np.arange(len(gt_sorted))
    grouped = pd.Series(supported).groupby(ident)
    support_fraction = grouped.transform("mean").to_numpy()
    track_length = grouped.transform("size").to_numpy()
    big = np.iinfo(np.int64).max
    # A track's supported part starts (ends) at the first (last) box whose support is solid:
    # at least ``min_support_boxes`` supported boxes among it and its neighbours within
    # ``support_window`` rows of the same track. A stray detection of a neighbour or a false
    # positive touching an over-long end does not end the unsupported run there.
    solid = supported & (_windowed_count(ident, supported, config.support_window)
                         >= config.min_support_boxes)
    solid |= supported & ~pd.Series(solid).groupby(ident).transform("any").to_numpy()
    first_supported = (pd.Series(np.where(solid, position, big)).groupby(ident)
                       .transform("min").to_numpy())
    last_supported = (pd.Series(np.where(solid, position, -1)).groupby(ident)
                      .transform("max").to_numpy())

    spurious = support_fraction <= config.max_spurious_support
    leading = ~spurious & (position < first_supported)
    trailing = ~spurious & (position > last_supported)
    distance = np.where(leading, first_supported - position,
                        np.where(trailing, position - last_supported, 0))
    # Spurious tracks: one run over all the track's unsupported boxes, in frame order.
    spurious_rank = (pd.Series(~supported & spurious).groupby(ident).cumsum().to_numpy())
    distance = np.where(spurious, np.where(supported, 0, spurious_rank), distance)
    end_code = np.where(spurious, 0, np.where(leading, 1, 2))
    group_key = ident * 3 + end_code

    # The first miss of a run is likelier right after a weak detection (the object fading out
    # of the detector's reach): the miss hazard after the boundary detection's score, measured
    # inside this sequence's tracks.
    hazard = miss_hazard(ident, detected, det_score, first_supported, last_supported, config)
    boundary = np.where(leading, first_supported, np.where(trailing, last_supported, position))
    boundary = np.clip(boundary, 0, len(gt_sorted) - 1)
    boundary_score = np.where(detected[boundary], det_score[boundary], 0.0)
    first_miss = np.maximum(miss, hazard(boundary_score))
    factor = np.where(distance == 1, np.where(spurious, miss, first_miss),
                      np.maximum(miss, persistence))
    # A supported box inside an end run (support too sparse to bound the track) is evidence
    # for a real object: its likelihood ratio (1 - miss) / stray_support_rate enters the chance.
    factor = np.where(supported & ~spurious & (leading | trailing),
                      (1.0 - miss) / config.stray_support_rate, factor)
    log_chance = np.zeros(len(gt_sorted))
    end_score = np.zeros(len(gt_sorted))
    in_run = distance > 0
    rows = np.flatnonzero(in_run)
    if len(rows):
        order = rows[np.lexsort((distance[rows], group_key[rows]))]
        logs = np.cumsum(np.log(factor[order]))
        starts = np.r_[True, group_key[order][1:] != group_key[order][:-1]]
        base = np.maximum.accumulate(np.where(starts, np.arange(len(order)), 0))
        offset = np.r_[0.0, logs][base]
        log_chance[order] = logs - offset
        end_score[order] = _end_run_posterior(log_chance[order], starts, config)
    chance = np.exp(log_chance)
    # A spurious track: how likely is so little support for a real object this detector would
    # find at the recall its boxes predict? Misses come in bursts, so the track's boxes count as
    # fewer independent trials (one per expected burst length); binomial tail.
    # (scipy.special's binomial CDF: scipy.stats would add half a second to every worker's start.)
    from scipy.special import bdtr

    trials = np.maximum(track_length * (1.0 - persistence), 1.0)
    expected_recall = pd.Series(1.0 - miss).groupby(ident).transform("mean").to_numpy()
    count = np.round(trials).astype(np.int64)
    seen = np.minimum(np.floor(support_fraction * trials + 1e-9), count)  # bdtr: NaN for k > n
    track_chance = bdtr(seen, count, np.clip(expected_recall, 1e-6, 1.0))
    chance = np.where(spurious, track_chance, chance)

    prior = np.where(spurious, config.prior_spurious, config.prior_end_error)
    score = np.where(spurious, prior / (prior + (1.0 - prior) * chance), end_score)
    score = np.where(out_of_view & (leading | trailing), np.maximum(score, 0.95), score)

    kind = np.where(spurious, "spurious", np.where(leading | trailing, "out_of_span", ""))
    keep = (kind != "") & ~(spurious & supported) & (score >= config.min_removal_score)
    _, group = np.unique(group_key, return_inverse=True)
    kept = np.flatnonzero(keep)
    evidence = _evidence_strings({
        "detection_iou": det_iou[kept], "detection_score": det_score[kept],
        "supported": supported[kept], "track_length": track_length[kept].astype(np.int64),
        "support_fraction": support_fraction[kept],
        "distance_to_support": distance[kept].astype(np.int64),
        "mostly_outside_image": outside[kept], "miss_probability": miss[kept],
        "chance_if_real": chance[kept], "visibility_class": classes[kept],
        "track_miss_rate": rate[kept], "miss_persistence": persistence[kept],
        "sequence_miss_rate": np.full(len(kept), sequence_rate),
    })
    category = (gt_sorted["category"].to_numpy(dtype=np.int64) if "category" in gt_sorted
                else np.full(len(gt_sorted), -1, dtype=np.int64))
    result = pd.DataFrame({
        "frame": frame[kept], "kind": kind[kept], "left": boxes[kept, 0], "top": boxes[kept, 1],
        "width": boxes[kept, 2], "height": boxes[kept, 3], "gt_id": ident[kept],
        "proposal_id": np.full(len(kept), -1, dtype=np.int64), "group": group[kept],
        "score": np.clip(score[kept], 0.0, 1.0), "category": category[kept],
        "evidence": evidence,
    })
    result["kind"] = result["kind"].astype("string")
    result["evidence"] = result["evidence"].astype("string")
    return result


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
    from uavdt_refine.drift import find_drift
    from uavdt_refine.duplicates import find_duplicates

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
        return _empty_rows()
    result = pd.concat(parts, ignore_index=True)
    return result.sort_values(["group", "frame"], kind="stable", ignore_index=True)



def add_appearance_evidence(flags: pd.DataFrame, gt: pd.DataFrame,
                            image_of: Callable[[int], np.ndarray | None],
                            config: RulesConfig | None = None,
                            max_groups: int = 1000) -> pd.DataFrame:
    """With images: add ``appearance_similarity`` to the evidence of flags tied to a GT track,
    and let it move their score.

    Gap and missing groups (the ``max_groups`` best-scored ones): the colour-histogram
    similarity (1 - Bhattacharyya distance, :mod:`sftrack.appearance`) between the flagged box
    at the group's middle frame and the nearest box of the same GT track outside the group; a
    bridged hole that looks like its track is likelier real. The logit of a gap moves by
    ``appearance_weight_missing x (similarity - appearance_pivot)`` plus ``template_weight_missing
    x (template match - template_pivot)`` (upwards only where detections back the hole in at
    least ``detected_gap_hit_rate`` of its frames); that of an extension by
    ``appearance_weight_extension x (similarity - appearance_pivot)`` when positive.

    Out-of-span and spurious boxes are judged one by one (:func:`removal_appearance_logit`): an end
    run often holds real boxes the detector missed next to the over-long ones, so one
    similarity per run would pull both the same way; a removal box whose track has no box to
    compare with (a whole spurious track) is judged by its surroundings alone. Gap boxes are
    moved onto the best match of their track's grey patch nearby where it reaches
    ``gap_placement_similarity`` (evidence ``placed_by_template``). Each frame is read once.
    """
    config = config or RulesConfig()
    if len(flags) == 0 or len(gt) == 0:
        return flags
    kind = flags["kind"].to_numpy()
    linked = flags["gt_id"].to_numpy() >= 0
    removal = np.isin(kind, ("out_of_span", "spurious")) & linked
    gap = (kind == "gap") & linked
    pairs = [_group_middle_pairs(flags[linked & ~removal], flags[linked], gt, max_groups),
             _box_pairs(flags, removal, gt, keep_unreferenced=True),
             _box_pairs(flags, gap, gt, "place")]
    pairs = pd.concat([p for p in pairs if len(p)], ignore_index=True) if any(
        len(p) for p in pairs) else None
    if pairs is None:
        return flags
    histogram, scaled, template, template_centre, surroundings = crop_pair_similarities(
        pairs, image_of, surroundings_for=(pairs["role"] == "box").to_numpy())
    placed = _placed_boxes(flags, pairs, template, template_centre, config)
    boxes_alone = pairs.assign(surroundings=surroundings)
    boxes_alone = boxes_alone[boxes_alone["role"] == "box"].set_index("key")["surroundings"]
    row_surroundings = pd.Series(np.arange(len(flags))).map(boxes_alone).to_numpy(np.float64)
    cues = pairs.assign(histogram=histogram, scaled=scaled,
                        template=template).dropna(subset=["histogram"])
    by_group = cues[cues["role"] == "group"].set_index("key")["histogram"]
    group_template = flags["group"].map(
        cues[cues["role"] == "group"].set_index("key")["template"]).to_numpy(dtype=np.float64)
    by_row = cues[cues["role"] == "box"].set_index("key")
    flags = flags.copy()
    moved = ~np.isnan(placed[:, 0])
    flags.loc[moved, ["left", "top", "width", "height"]] = placed[moved]
    group_value = flags["group"].map(by_group).to_numpy(dtype=np.float64)
    row_value = pd.Series(np.arange(len(flags))).map(by_row["histogram"]).to_numpy(np.float64)
    row_scaled = pd.Series(np.arange(len(flags))).map(by_row["scaled"]).to_numpy(np.float64)
    value = np.where(removal, row_value, group_value)
    has = ~np.isnan(value) | (removal & ~np.isnan(row_surroundings))
    # A drift flag's box is its proposal's, which looks like the track's object whether the
    # annotation drifted or not: its similarity is evidence only.
    weight = np.select([kind == "gap", kind == "missing", kind == "drift"],
                       [config.appearance_weight_missing, config.appearance_weight_extension,
                        0.0], config.appearance_weight_removal)
    score = np.clip(flags["score"].to_numpy(dtype=np.float64), 1e-6, 1 - 1e-6)
    lift = weight * (np.nan_to_num(value, nan=config.appearance_pivot) - config.appearance_pivot)
    lift += np.where(kind == "gap", config.template_weight_missing * (
        np.nan_to_num(group_template, nan=config.template_pivot) - config.template_pivot), 0.0)
    # An extension that does not look like its track's object may still be a real one: the
    # tracker can switch from an annotated vehicle onto an unannotated one. Nor do looks count
    # against a gap that the detector sees in most of its frames.
    detected = pd.Series(flags["evidence"].astype(str).str.contains('"detected":true',
                                                                    regex=False).to_numpy())
    group_hit_rate = detected.groupby(flags["group"].to_numpy()).transform("mean").to_numpy()
    upward_only = (kind == "missing") | ((kind == "gap")
                                         & (group_hit_rate >= config.detected_gap_hit_rate))
    lift = np.where(upward_only, np.maximum(lift, 0.0), lift)
    shift = np.where(removal, removal_appearance_logit(row_value, row_scaled, row_surroundings,
                                                       config), lift)
    # An end box out of view goes by convention, whatever it shows: the crop of a box parked
    # at the border still holds the vehicle's last visible pixels.
    out_of_view = (kind == "out_of_span") & flags["evidence"].astype(str).str.contains(
        '"mostly_outside_image":true', regex=False).to_numpy()
    shift = np.where(out_of_view & config.keep_out_of_view_removals, np.maximum(shift, 0.0),
                     shift)
    flags["score"] = np.where(has, _sigmoid(np.log(score / (1 - score)) + shift),
                              flags["score"].to_numpy())
    text = flags["evidence"].astype(str).to_numpy(dtype=object)
    judged = np.flatnonzero(has)
    template_kind = np.isin(kind, ("gap", "missing"))[judged]
    removal_judged = removal[judged]
    text[judged] = _with_fields(text[judged], [
        _number_field("appearance_similarity", value[judged]),
        np.where(moved[judged], ',"placed_by_template":true', ""),
        _number_field("scaled_image_similarity",
                      np.where(removal_judged, row_scaled[judged], np.nan)),
        _number_field("surroundings_similarity",
                      np.where(removal_judged, row_surroundings[judged], np.nan)),
        _number_field("template_similarity",
                      np.where(template_kind, group_template[judged], np.nan))])
    flags["evidence"] = pd.Series(text, index=flags.index, dtype="string")
    return flags


def _number_field(name: str, values: np.ndarray) -> np.ndarray:
    """Per value, ``,"name":value`` (rounded to 4 places), or "" where it is NaN."""
    return np.array([f',"{name}":{round(float(v), 4)}' if np.isfinite(v) else ""
                     for v in np.asarray(values, dtype=np.float64)], dtype=object)


def _with_fields(text: np.ndarray, fields: list[np.ndarray]) -> np.ndarray:
    """JSON object strings ``text`` with the ``,"name":value`` fields added at their end."""
    added = np.full(len(text), "", dtype=object)
    for field in fields:
        added = added + np.asarray(field, dtype=object)
    return np.array([(body[:-1] + (extra if body != "{}" else extra[1:]) + "}") if extra
                     else body for body, extra in zip(text, added, strict=True)], dtype=object)


def removal_appearance_logit(histogram: np.ndarray, scaled: np.ndarray,
                             surroundings: np.ndarray, config: RulesConfig) -> np.ndarray:
    """Logit change of an out-of-span / spurious box from how it looks next to its track's
    object and next to the ground around it: ``appearance_weight_removal x (histogram -
    appearance_pivot_removal) + scaled_image_weight_removal x (scaled -
    scaled_image_pivot_removal) + max(surroundings_weight_removal x (surroundings -
    surroundings_pivot_removal), 0)``, each term 0 where unknown.

    The first two cues fail differently: the colour histogram ignores layout (a grey road patch
    and a grey car share colours), the scaled-image MSE ignores nothing but is easily moved by
    a slightly shifted box, so together they separate an empty box from the object better. Both
    trust the track's supported box to show its object; the third asks the box alone."""
    def term(values, weight: float, pivot: float) -> np.ndarray:
        return weight * (np.nan_to_num(np.asarray(values, dtype=np.float64), nan=pivot) - pivot)

    return (term(histogram, config.appearance_weight_removal, config.appearance_pivot_removal)
            + term(scaled, config.scaled_image_weight_removal, config.scaled_image_pivot_removal)
            + np.maximum(term(surroundings, config.surroundings_weight_removal,
                              config.surroundings_pivot_removal), 0.0))


def _group_middle_pairs(chosen: pd.DataFrame, linked: pd.DataFrame, gt: pd.DataFrame,
                        max_groups: int) -> pd.DataFrame:
    """(key=group, frame, box, reference frame and box) for the middle box of each of the
    ``max_groups`` best-scored groups against the nearest box of its GT track outside every
    flag linked to that track. A group whose track has no such box (e.g. the whole track is
    flagged spurious) gets no pair, so its score stays as the rules set it."""
    if len(chosen) == 0:
        return _pair_table([], [], [], [], [], "group")
    best = chosen.groupby("group")["score"].max().sort_values(ascending=False).head(max_groups)
    chosen = chosen[chosen["group"].isin(best.index)].sort_values(["group", "frame"])
    position = chosen.groupby("group").cumcount().to_numpy()
    size = chosen.groupby("group")["frame"].transform("size").to_numpy()
    middle = chosen[position == size // 2]
    reference = _nearest_unflagged(middle, linked, gt)
    return _pair_table(reference["group"].to_numpy(), reference["frame"].to_numpy(),
                       _boxes(reference),
                       reference["ref_frame"].to_numpy(), reference[["ref_left", "ref_top",
                       "ref_width", "ref_height"]].to_numpy(np.float64), "group")


def _box_pairs(flags: pd.DataFrame, chosen: np.ndarray, gt: pd.DataFrame,
               role: str = "box", keep_unreferenced: bool = False) -> pd.DataFrame:
    """(key=row of ``flags``, frame, box, reference) for every ``chosen`` box (out-of-span /
    spurious boxes; gap boxes to place): the reference is the nearest box of its GT track
    that no chosen flag names (for removals, a box of the track's supported part, so its
    object is there). A box whose track has no such box is left out, or with
    ``keep_unreferenced`` kept with reference frame 0 and a NaN box (its own cues only)."""
    rows = flags[chosen]
    if len(rows) == 0:
        return _pair_table([], [], [], [], [], role)
    keys = np.flatnonzero(chosen)
    reference = _nearest_unflagged(rows.assign(_key=keys), rows, gt)
    if keep_unreferenced:
        alone = rows.assign(_key=keys)[~np.isin(keys, reference["_key"].to_numpy())]
        reference = pd.concat([reference, alone.assign(ref_frame=0, ref_left=np.nan,
                                                       ref_top=np.nan, ref_width=np.nan,
                                                       ref_height=np.nan)], ignore_index=True)
    return _pair_table(reference["_key"].to_numpy(), reference["frame"].to_numpy(),
                       _boxes(reference),
                       reference["ref_frame"].to_numpy(),
                       reference[["ref_left", "ref_top", "ref_width", "ref_height"]]
                       .to_numpy(np.float64), role)


def _placed_boxes(flags: pd.DataFrame, pairs: pd.DataFrame, template: np.ndarray,
                  template_centre: np.ndarray, config: RulesConfig) -> np.ndarray:
    """Per flag row, its box moved onto the template match of its "place" pair where that
    match reaches ``gap_placement_similarity`` (size kept); NaN rows elsewhere."""
    placed = np.full((len(flags), 4), np.nan)
    place = (pairs["role"] == "place").to_numpy() & (template >= config.gap_placement_similarity)
    rows = pairs["key"].to_numpy()[place]
    size = flags[["width", "height"]].to_numpy(np.float64)[rows]
    centre = template_centre[place]
    placed[rows] = np.column_stack([centre.real - size[:, 0] / 2, centre.imag - size[:, 1] / 2,
                                    size])
    return placed


def _nearest_unflagged(rows: pd.DataFrame, flagged: pd.DataFrame,
                       gt: pd.DataFrame) -> pd.DataFrame:
    """``rows`` (with gt_id, frame) joined with the nearest-in-time box of the same GT track
    whose frame no row of ``flagged`` for that track names (``ref_*`` columns); rows whose
    track has no such box are dropped."""
    named = pd.MultiIndex.from_arrays([flagged["gt_id"].to_numpy(np.int64),
                                       flagged["frame"].to_numpy(np.int64)])
    clean = gt[~pd.MultiIndex.from_arrays([gt["id"].to_numpy(np.int64),
                                           gt["frame"].to_numpy(np.int64)]).isin(named)]
    clean = pd.DataFrame({"gt_id": clean["id"].to_numpy(np.int64),
                          "ref_frame": clean["frame"].to_numpy(np.int64),
                          **{f"ref_{c}": clean[c].to_numpy(np.float64)
                             for c in ("left", "top", "width", "height")}})
    query = rows.assign(gt_id=rows["gt_id"].to_numpy(np.int64),
                        frame=rows["frame"].to_numpy(np.int64))
    query = query.assign(_order=np.arange(len(query))).sort_values("frame", kind="stable")
    joined = pd.merge_asof(query, clean.sort_values("ref_frame", kind="stable"),
                           left_on="frame", right_on="ref_frame", by="gt_id",
                           direction="nearest")
    joined = joined.dropna(subset=["ref_frame"]).sort_values("_order", kind="stable")
    return joined.astype({"ref_frame": np.int64}).drop(columns="_order").reset_index(drop=True)


def _pair_table(key, frame, box, ref_frame, ref_box, role: str) -> pd.DataFrame:
    box = np.asarray(box, dtype=np.float64).reshape(-1, 4)
    ref_box = np.asarray(ref_box, dtype=np.float64).reshape(-1, 4)
    return pd.DataFrame({"key": np.asarray(key, dtype=np.int64), "role": role,
                         "frame": np.asarray(frame, dtype=np.int64),
                         **{c: box[:, i] for i, c in enumerate(("left", "top", "width",
                                                                "height"))},
                         "ref_frame": np.asarray(ref_frame, dtype=np.int64),
                         **{f"ref_{c}": ref_box[:, i] for i, c in enumerate(
                             ("left", "top", "width", "height"))}})


class PairCues(NamedTuple):
    """Per crop pair: how alike the two crops look, by three cues (NaN where unknown)."""

    histogram: np.ndarray
    """Colour-histogram similarity (1 - Bhattacharyya distance)."""
    scaled: np.ndarray
    """Scaled-image similarity (1 - MSE of the 64 x 64 resized crops / 255^2)."""
    template: np.ndarray
    """Best normalised cross-correlation of the reference crop's grey patch placed near the
    box (within ``template_radius`` of its size): is that very object there, give or take a
    few pixels? Unlike the other two it is blind to a slightly misplaced box. NaN where the
    reference patch is flat or not wholly inside its frame."""
    template_centre: np.ndarray
    """Where that best placement puts the reference patch's centre in the box's frame, as
    x + iy (NaN where ``template`` is)."""
    surroundings: np.ndarray
    """The box's own likeness to the ground around it (:func:`surroundings_similarity`),
    whatever its reference; measured for BGR frames only (and only for the pairs asked)."""


def surroundings_similarity(image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Per tlwh box of BGR frame ``image``: the colour-histogram similarity (1 - Bhattacharyya
    distance) of its crop to the most alike of the four same-size crops beside it (one box
    width to the left and right, one height up and down; the parts inside the image). Near 1
    where the box holds what lies around it, road or roof; a vehicle stands out from the
    ground. On the removal flags of synthetic train seeds 20, 23 and 32: median 0.70 for boxes
    on no object, 0.38 for boxes on one. NaN where the box's crop is empty."""
    from sftrack.appearance import colour_histograms, paired_bhattacharyya_similarity

    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    steps = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float64)
    # The box and its four neighbours, all measured in one pass over their pixels.
    shifted = boxes[None] + np.concatenate([steps[:, None] * boxes[None, :, 2:],
                                            np.zeros((5, len(boxes), 2))], axis=2)
    histograms = colour_histograms(image, shifted.reshape(-1, 4)).reshape(5, len(boxes), -1)
    own = histograms[0]
    best = np.max([paired_bhattacharyya_similarity(own, beside)
                   for beside in histograms[1:]], axis=0)
    return np.where(own.sum(axis=1) > 0, best, np.nan)


def crop_pair_similarities(pairs: pd.DataFrame, image_of: Callable[[int], np.ndarray | None],
                           scaled_size: int = 64, template_radius: float = 0.3,
                           surroundings_for: np.ndarray | None = None) -> PairCues:
    """Per pair (``frame`` + tlwh box against ``ref_frame`` + ``ref_`` box): the colour-histogram
    and the scaled-image similarity (SFTrack's two second-association cues,
    :mod:`sftrack.appearance`), the template match and the box's likeness to its surroundings
    (:class:`PairCues`); NaN where a frame cannot be read or the reference box is NaN. Every
    frame is read once and each distinct crop is measured once (a track's reference box serves
    its whole run). ``surroundings_for``: the pairs whose box's surroundings are measured
    (default all; NaN for the others)."""
    import cv2

    from sftrack.appearance import (
        best_template_match,
        colour_histograms,
        grey_template,
        paired_bhattacharyya_similarity,
        scaled_images,
    )

    count = len(pairs)
    sides = pd.DataFrame({
        "frame": np.r_[pairs["frame"].to_numpy(), pairs["ref_frame"].to_numpy()],
        **{c: np.r_[pairs[c].to_numpy(), pairs[f"ref_{c}"].to_numpy()]
           for c in ("left", "top", "width", "height")}})
    crops = sides.drop_duplicates(ignore_index=True)
    crop_of = pd.MultiIndex.from_frame(crops).get_indexer(pd.MultiIndex.from_frame(sides))
    histograms = np.zeros((len(crops), 512))
    scaled = np.zeros((len(crops), scaled_size * scaled_size * 3), dtype=np.uint8)
    valid = np.zeros(len(crops), dtype=bool)
    readable = np.zeros(len(crops), dtype=bool)
    crop_boxes = _boxes(crops)
    radius = np.maximum(template_radius * crop_boxes[:, 2:].max(axis=1), 4.0)
    templates: dict[int, np.ndarray | None] = {}
    windows: dict[int, tuple[np.ndarray, int, int]] = {}
    around = np.full(len(crops), np.nan)
    is_box = np.zeros(len(crops), dtype=bool)
    is_box[crop_of[:count] if surroundings_for is None
           else crop_of[:count][np.asarray(surroundings_for, dtype=bool)]] = True
    for frame, rows in crops.groupby("frame").indices.items():
        rows = rows[np.isfinite(crop_boxes[rows]).all(axis=1)]
        image = image_of(int(frame)) if len(rows) else None
        if image is None:
            continue
        boxes = crop_boxes[rows]
        histograms[rows] = colour_histograms(image, boxes)
        if image.ndim == 3 and is_box[rows].any():
            around[rows[is_box[rows]]] = surroundings_similarity(image, boxes[is_box[rows]])
        scaled[rows], valid[rows] = scaled_images(image, boxes, scaled_size)
        readable[rows] = True
        corners = [(max(int(np.floor(box[0] - radius[row])), 0),
                    max(int(np.floor(box[1] - radius[row])), 0),
                    int(np.ceil(box[0] + box[2] + radius[row])),
                    int(np.ceil(box[1] + box[3] + radius[row])))
                   for row, box in zip(rows, boxes, strict=True)]
        if image.ndim == 3:
            # Grey levels only inside the search windows (each holds its box): converting the
            # whole frame was most of this loop's time. cvtColor works pixel by pixel, so the
            # values are those of the whole frame's conversion.
            grey = np.zeros(image.shape[:2], dtype=np.uint8)
            for x0, y0, x1, y1 in corners:
                grey[y0:y1, x0:x1] = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY)
        else:
            grey = image
        for row, box, (x0, y0, x1, y1) in zip(rows, boxes, corners, strict=True):
            templates[row] = grey_template(grey, box)
            windows[row] = (grey[y0:y1, x0:x1], x0, y0)
    a, b = crop_of[:count], crop_of[count:]
    template = np.full(count, np.nan)
    template_centre = np.full(count, np.nan, dtype=np.complex128)
    for k in range(count):
        patch = templates.get(b[k])
        if patch is None or a[k] not in windows:
            continue
        window, x0, y0 = windows[a[k]]
        box = crop_boxes[a[k]]
        found = best_template_match(window, patch, (box[0] + box[2] / 2 - x0,
                                                    box[1] + box[3] / 2 - y0), radius[a[k]])
        if found is not None:
            template[k] = found[0]
            template_centre[k] = complex(found[1] + x0, found[2] + y0)
    ok = readable[a] & readable[b]
    histogram = paired_bhattacharyya_similarity(histograms[a], histograms[b])
    # Row-wise form of mse_similarity (pair k with pair k only).
    difference = scaled[a].astype(np.float32) - scaled[b].astype(np.float32)
    mse = 1.0 - (difference * difference).mean(axis=1) / 255.0**2
    mse = np.where(valid[a] & valid[b], mse, 0.0)
    return PairCues(np.where(ok, histogram, np.nan), np.where(ok, mse, np.nan), template,
                    template_centre, around[a])
