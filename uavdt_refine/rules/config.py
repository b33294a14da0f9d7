"""The settings of the discrepancy rules (:class:`RulesConfig`): thresholds, priors and fitted
weights, each attribute's docstring saying what it does and where its value came from.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from uavdt_refine.formats import IMAGE_HEIGHT, IMAGE_WIDTH

WHOLE_TRACK_FEATURES = ("bias", "log_length", "static_fraction", "score_residual",
                        "hit_rate_residual", "log_jitter_ratio", "size_outlier", "mean_score",
                        "ends_in_view", "static_unlike_annotated", "still_but_travels")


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
    see :func:`mostly_out_of_view`). 0 disables. The UAVDT annotators' convention, measured in
    the real GT (50 sequences): the tracks that end at the image edge with a box that still
    moves end at an extent ratio of 0.77 (median), 0.55 being their tenth percentile (819
    ends); of the 6,536 boxes held still at the edge, 32 (0.5%, in 5 sequences) are cut below
    it. Raising it keeps more of the real annotators' last boxes at the edge as out of view."""
    border_margin: float = 1.0
    """A box of a stretch that continues a GT track past its end, or fills a hole inside it,
    reaching within this many pixels of the image edge (or beyond) has its score multiplied
    by the share of such boxes the sequence's annotation holds, learnt from the sequence
    (:func:`uavdt_refine.rules.missing.learnt_border_share`): there the object is leaving (or
    entering, or skirting) the view, and the annotation may stop once most of it is outside,
    which a clipped detection box cannot show. The UAVDT convention: the annotation snaps
    boxes to the pixel grid and clamps them to the image, so a box within a pixel of an edge
    touches it. Negative disables the factor."""
    offset_rows: int = 5
    """Linked boxes whose proposal-to-GT offset is averaged to place a box to add (1: the
    boundary box alone)."""
    unbacked_stretch_logit: float = -3.0
    """Prior factor (logit added, either scorer) of an unlinked stretch none of whose boxes a
    detection or a template match backs: a stretch of predicted boxes alone is typically the
    tracker coasting off an annotated object it lost and found again, not evidence of an
    object. Odds / 20."""
    scorer: str = "pooled"
    """How missing, gap and extension stretches are scored: ``pooled`` (the scan) learns
    P(real | x) from every sequence of the dataset that has enough annotated tracks
    (positive-unlabelled, :mod:`uavdt_refine.rules.pu_scorer`), cross-fitted by sequence over
    ``scorer_pooled_folds`` folds, so no sequence is scored by a model that saw it; with fewer
    than ``scorer_min_pooled_sequences`` such sequences (and outside the scan: one sequence
    alone) it falls back to ``fitted``; ``fitted`` learns from the sequence under review alone,
    falling back to the prior where it has too little to learn from; ``prior`` always uses the
    prior model (:func:`uavdt_refine.rules.missing.prior_logit`: the stretch's support
    against the stray rate, ``prior_real_share``)."""
    scorer_pooled_folds: int = 5
    """With ``scorer = "pooled"``: cross-fitting folds over the sequences."""
    scorer_min_pooled_sequences: int = 2
    """With ``scorer = "pooled"``: fewest sequences with enough annotated tracks and positive
    stretches (``scorer_min_gt_tracks``, ``scorer_min_positive_stretches``) for the pooled fit;
    with fewer (one), it is scored by its own fit (``fitted``)."""
    scorer_min_sequence_folds: int = 4
    """With ``scorer = "pooled"``: fewest pooled sequences for cross-fitting by sequence (each
    sequence scored by a model that saw none of its rows); with fewer, the pool is cross-fitted
    by proposal track (``scorer_folds`` folds over the tracks of all pooled sequences), as a
    sequence's own fit is: a fold of one of two or three sequences would be fitted on too
    little."""
    scorer_min_gt_tracks: int = 3
    """Fewest GT tracks a sequence needs for the learnt scorer (else the prior scores it)."""
    scorer_min_positive_stretches: int = 8
    """Fewest positive stretches (proposal stretches on GT tracks) the learnt scorer needs."""
    scorer_min_candidate_stretches: int = 8
    """Fewest candidate stretches (on at least two proposals) the learnt scorer needs: with
    fewer it cannot learn what the unannotated stretches look like, and a stretch unlike the
    annotated ones and the other candidates alike would get whatever the fit extrapolates."""
    scorer_max_positive_stretches: int = 1500
    """At most this many positive stretches per sequence (drawn at random): more cost time
    and teach little more."""
    scorer_folds: int = 10
    """Cross-fitting folds over the proposal tracks: more folds fit each model on more of the
    sequence, and cost one fit each."""
    scorer_regularisation: float = 0.1
    """Inverse ridge strength (scikit-learn's ``C``) of the learnt scorer's logistic
    regression on standardised features: lower trusts the features less."""
    scorer_random_state: int = 0
    """Seed of the positive stretches' cuts, their draw and the folds."""
    support_window: int = 2
    """Rows either side of a supported GT box in which its support must be confirmed."""
    min_support_boxes: int = 3
    """Supported boxes (itself included) needed within ``support_window`` rows either side for
    a box to bound a track's supported part (see :func:`find_removals`); 1 disables."""
    stray_support_prior: float = 0.05
    """Prior for how often a box with no object behind it still gets a supporting detection (a
    neighbour or a false positive), worth ``prior_weight`` boxes against the rate measured on
    the sequence's own ground (:mod:`uavdt_refine.rules.support`): a supported box in an end
    run counts (1 - miss) / that rate in favour of a real object."""
    stray_sample_step: int = 8
    """Every this-many-th GT box is displaced off its object to measure the stray support rate
    (:mod:`uavdt_refine.rules.support`): lower measures on more probes (1: one per GT box) and
    costs more time. The semi-real UAVDT sequences give some 750 probes each, and rates of
    0.001-0.08 (median 0.012), known to about 0.004."""
    stray_displacement: float = 2.0
    """How far (in box widths / heights) a GT box is moved off its object to measure the stray
    support rate: far enough to overlap its object no more, near enough to stand on the same
    road among the same neighbours and false sources."""
    removal_twin_support: bool = True
    """The removal rule lets a GT box share the detections of a GT box it overlaps by
    ``same_object_iou`` (two annotations of one object); off: a box is supported only by
    detections and proposal boxes that overlap no GT box of the frame more (an over-long end
    extrapolated onto a neighbour does not take the neighbour's detections)."""
    max_spurious_support: float = 0.2
    """A GT track with at most this fraction of supported boxes is flagged spurious as a whole."""
    min_missing_score: float = 0.5
    """Without images: missing / gap flags scoring below this are not written. The score is
    the learnt scorer's calibrated P(real | x) (see ``scorer``), so 0.5 writes the stretches
    likelier real than not; lower sends more flags, down the queue, for more recall."""
    min_missing_score_images: float = 0.5
    """The same for scans with images (there the flags' scores include the appearance cues)."""
    min_removal_score: float = 0.5
    """Without images: out-of-span / spurious / duplicate flags scoring below this are not
    written. An out-of-span, spurious or duplicate score is the posterior P(wrong box) under
    the priors and likelihoods a scan learns from its own dataset, so 0.5 writes the boxes
    likelier wrong than right; lower sends more flags, down the queue, for more recall."""
    min_removal_score_images: float = 0.5
    """The same for scans with images (there the scores include the appearance cues)."""
    prior_real_share: float = 0.2
    """The prior model (``scorer``; :func:`uavdt_refine.rules.missing.prior_logit`): the share
    of candidate stretches taken to be real objects before their support is weighed. Set by
    hand, not measured: most stretches a tracker forms that no annotation explains are false
    sources and blips, so a stretch must earn odds of 4:1 from its support to reach 0.5."""
    prior_miss_rate: float = 0.3
    """Prior for the detector's per-frame miss rate inside tracks (blended with the sequence's)."""
    prior_miss_persistence: float = 0.7
    """Prior for P(miss at k+1 | miss at k) inside tracks: how bursty misses are."""
    prior_weight: float = 20.0
    """How many observed frames the two priors above are worth."""
    prior_end_error: float = 0.05
    """Prior share of GT track ends that go on past their object (or start before it): a scan
    learns the share from its dataset (:func:`uavdt_refine.rules.removals.learn_removal_priors`),
    with this worth ``prior_weight`` ends; a sequence scored alone uses it as it is."""
    prior_spurious: float = 0.06
    """Prior share of GT tracks with no object at all (learnt the same way, worth
    ``prior_weight`` tracks)."""
    removal_learn_end_onset: bool = True
    """A scan of a dataset also learns how much likelier a real GT track end's detections stop
    early than its interior misses predict (:func:`uavdt_refine.rules.removals.
    learn_removal_priors`); off: as likely."""
    removal_learn_lengths: bool = True
    """A scan of a dataset also learns how long the wrong part of an over-long end is (off:
    equally likely to begin anywhere in its run, which reads a real end that lost its last
    one or two detections as likely over-long)."""
    removal_learn_end_place: bool = True
    """A scan of a dataset also learns how often over-long and real ends lie at an image edge
    and weighs each end run by where its annotated end lies (off: the place says nothing)."""
    hidden_miss_probability: float = 0.9
    """Least miss probability of a box whose whole-file attributes mark it occluded or partly
    out of view (the annotators judged it hidden, so a detector miss there says little)."""
    hidden_border_weight: float = 0.0
    """Without images: logit added to a gap whose GT track's box on either side of the hole is
    marked largely occluded in the whole file (UAVDT occlusion level 2, :func:`hidden_border`):
    the annotators saw the object vanish behind something, so the hole is likelier the object
    hidden, which the annotation rightly leaves out, than boxes forgotten. Off (0): a gap's hit
    rate already reads the occlusion (a hidden object is rarely detected), and on the
    semi-real train draws 0-2 a weight of -2 to -3 costs 0.003-0.010 of the missing errors
    found for 0.001-0.005 of precision. With images the logit is learnt from the sequence's
    own annotation instead (:func:`uavdt_refine.rules.holes.hidden_border_logit`): there the
    image cues of a partly hidden object look like an object."""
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
    """How near (in frames) the sequence's first or last frame an end explains itself, and, for
    a proposal stretch, the image edge at the stretch's own velocity."""
    hole_max_frames: int = 20
    """With images: holes of up to this many frames inside a GT track are followed through the
    frames by template matching, and flagged as gaps where the object stays in view
    (:mod:`uavdt_refine.rules.holes`). 0 disables."""
    hole_closure_iou: float = 0.5
    """A followed hole is flagged only if the patch lands on the track's box after the hole with
    at least this IoU."""
    hole_logit: float = 0.0
    """Logit of a followed hole's score before its image cues move it: even odds, the cues of
    the frames decide."""
    image_cue_sample_frames: int = 16
    """With images: frames of each sequence whose annotated boxes, and the empty ground beside
    them, teach what the image cues are worth (:mod:`uavdt_refine.rules.image_cues`). More
    learn from more samples and cost two frame reads each."""
    image_cue_min_samples: int = 8
    """With images: fewest object and empty-ground samples (each) from which the image cues'
    likelihood ratio is learnt; with fewer, the cues are evidence only."""
    gap_placement_similarity: float = 0.8
    """With images: a gap box is moved onto the best match of its GT track's grey patch nearby
    (within 0.3 box sizes) where that match reaches this normalised cross-correlation: the
    annotated patch of the very object places a small box better than the detector's box
    plus the track's offset. Above 1 disables."""
    drift_iou: float = 0.3
    """Drift (:mod:`uavdt_refine.rules.drift`): a GT box overlapping its track's proposal (moved by
    the annotation's offset) less than this is far from it. Lower asks for grosser drift."""
    drift_agree_iou: float = 0.7
    """A GT box and a proposal box overlapping at least this much agree: they anchor a drift
    stretch and give the annotation's offset. Below ``attach_iou`` this would take the first
    boxes of a slow drift for agreement; near 1 only exact detections would anchor."""
    drift_min_far: int = 2
    """Far GT boxes facing a detected proposal box that a drift stretch needs (a definition: one
    box off its proposal is a misplaced box, not a stretch that slid). The drift score
    (:mod:`uavdt_refine.rules.drift_scorer`) learns from the shorter runs too."""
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
    than its inverse) is no correction (a definition): a box slides off its object without
    changing size much, while a proposal that grew onto a detection merging two cars side by
    side does."""
    min_drift_score: float = 0.5
    """Drift flags scoring below this are not written. The score is P(drifted) under the
    mixture learnt from the dataset's far runs (:mod:`uavdt_refine.rules.drift_scorer`), so
    0.5 keeps the stretches likelier drifted than right."""
    drift_min_runs: int = 30
    """Fewest runs off the proposal (the stretches of :mod:`uavdt_refine.rules.drift` before
    the ``drift_min_far`` floor) the drift mixture is learnt from; a dataset with fewer scores
    them by the prior mixture. The mixture has 11 parameters, each smoothed by one run."""
    drift_prior_noise_continue: float = 0.25
    """The prior mixture (for datasets with fewer than ``drift_min_runs`` runs): a run of the
    detector's noise reaches one more far box with this chance (a third of a far box on
    average: noise dips rarely cross ``drift_iou``)."""
    drift_prior_continue: float = 0.9
    """The prior mixture: a drifted run reaches one more far box with this chance (10 far boxes
    on average, a third of a second at 30 fps). With even odds and the noise chance above, a
    run with ``drift_min_far`` (2) far boxes is likelier drifted, one with a single far box is
    not."""
    duplicate_iou: float = 0.5
    """Two GT boxes of different tracks in one frame overlapping at least this much annotate
    one object twice (:mod:`uavdt_refine.rules.duplicates`, which learns from the sequence's
    detections which of the two boxes is the double)."""
    duplicate_min_frames: int = 3
    """Frames a stretch of two tracks annotating one object must last to be flagged: a box or
    two of overlap where two vehicles meet is no handover. 0 disables the rule."""
    image_width: int = IMAGE_WIDTH
    image_height: int = IMAGE_HEIGHT

    def __post_init__(self) -> None:
        for name in ("cover_iou", "attach_iou", "support_iou", "ignore_overlap",
                     "outside_fraction", "clipped_extent_ratio", "max_spurious_support",
                     "stray_support_prior", "min_missing_score", "min_missing_score_images",
                     "min_removal_score", "min_removal_score_images", "prior_miss_rate",
                     "prior_miss_persistence",
                     "prior_end_error", "prior_spurious",
                     "hidden_miss_probability", "drift_iou",
                     "drift_agree_iou",
                     "drift_min_hit_rate",
                     "min_drift_score", "drift_prior_noise_continue", "drift_prior_continue",
                     "duplicate_iou"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
                raise ValueError(f"rules setting {name} must lie in [0, 1], got {value!r}")
        if not isinstance(self.removal_learn_end_onset, bool):
            raise ValueError("rules setting removal_learn_end_onset must be true or false, "
                             f"got {self.removal_learn_end_onset!r}")
        if not isinstance(self.removal_learn_lengths, bool):
            raise ValueError("rules setting removal_learn_lengths must be true or false, "
                             f"got {self.removal_learn_lengths!r}")
        if not isinstance(self.removal_twin_support, bool):
            raise ValueError("rules setting removal_twin_support must be true or false, "
                             f"got {self.removal_twin_support!r}")
        if not isinstance(self.removal_learn_end_place, bool):
            raise ValueError("rules setting removal_learn_end_place must be true or false, "
                             f"got {self.removal_learn_end_place!r}")
        if not isinstance(self.keep_out_of_view_removals, bool):
            raise ValueError("rules setting keep_out_of_view_removals must be true or false, "
                             f"got {self.keep_out_of_view_removals!r}")
        if self.stray_support_prior <= 0.0:
            raise ValueError("rules setting stray_support_prior must be above 0")
        if not isinstance(self.stray_sample_step, int) or self.stray_sample_step < 1:
            raise ValueError("rules setting stray_sample_step must be an integer >= 1, got "
                             f"{self.stray_sample_step!r}")
        if not self.stray_displacement >= 1.0:
            raise ValueError("rules setting stray_displacement must be >= 1 (box sizes), got "
                             f"{self.stray_displacement!r}")
        if self.prior_miss_persistence >= 1.0:
            raise ValueError("rules setting prior_miss_persistence must be below 1")
        if not 0.0 < self.prior_real_share < 1.0:
            raise ValueError("rules setting prior_real_share must lie in (0, 1), got "
                             f"{self.prior_real_share!r}")
        for name in ("support_window", "min_support_boxes", "offset_rows",
                     "duplicate_min_frames"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < (
                    0 if name in ("support_window", "duplicate_min_frames") else 1):
                raise ValueError(f"rules setting {name} must be a non-negative integer "
                                 f"(min_support_boxes, offset_rows >= 1), got {value!r}")
        if self.scorer not in ("pooled", "fitted", "prior"):
            raise ValueError(f"rules setting scorer must be 'pooled', 'fitted' or 'prior', got "
                             f"{self.scorer!r}")
        for name in ("scorer_min_gt_tracks", "scorer_min_positive_stretches",
                     "scorer_min_candidate_stretches",
                     "scorer_max_positive_stretches", "scorer_folds", "scorer_random_state",
                     "scorer_pooled_folds", "scorer_min_pooled_sequences",
                     "scorer_min_sequence_folds"):
            value = getattr(self, name)
            least = 2 if name in ("scorer_folds", "scorer_pooled_folds") else 0
            if not isinstance(value, int) or value < least:
                raise ValueError(f"rules setting {name} must be an integer >= "
                                 f"{least}, got {value!r}")
        if not self.scorer_regularisation > 0:
            raise ValueError("rules setting scorer_regularisation must be > 0, got "
                             f"{self.scorer_regularisation!r}")
        if self.prior_weight < 0 or self.static_speed < 0:
            raise ValueError("rules settings prior_weight and static_speed must be >= 0")
        for name in ("image_cue_sample_frames", "image_cue_min_samples"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"rules setting {name} must be an integer >= 1, got {value!r}")
        if self.hole_max_frames < 0 or not 0 <= self.hole_closure_iou <= 1:
            raise ValueError("rules settings hole_max_frames must be >= 0 and hole_closure_iou "
                             "within [0, 1]")
        if self.end_in_view_margin < 0 or self.end_in_view_frames < 0:
            raise ValueError("rules settings end_in_view_margin and end_in_view_frames must be "
                             ">= 0")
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
        if not isinstance(self.drift_min_runs, int) or self.drift_min_runs < 2:
            raise ValueError("rules setting drift_min_runs must be an integer >= 2, got "
                             f"{self.drift_min_runs!r}")

    @classmethod
    def from_dict(cls, values: dict) -> RulesConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown rules settings: {', '.join(unknown)}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**values)
