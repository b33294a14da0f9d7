"""The discrepancy rules on hand-built tables: what each rule flags, where, with which box."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from scenes import track

from sftrack.boxes import intersection_over_area, iou_matrix
from uavdt_refine.rules import (
    BoxPairs,
    RulesConfig,
    add_appearance_evidence,
    below_annotated_out_of_view,
    best_overlap,
    crop_pair_similarities,
    find_discrepancies,
    find_missing,
    find_removals,
    owned_overlap,
    surroundings_similarity,
)
from uavdt_refine.rules.holes import hidden_border_logit
from uavdt_refine.rules.missing import missing_candidates
from uavdt_refine.rules.support import displaced_boxes, stray_support_rate


def as_proposal(table: pd.DataFrame, track_id: int, dx: float = 0.0, score: float = 0.6):
    out = table.rename(columns={"id": "track_id"}).copy()
    out["track_id"] = track_id
    out["left"] += dx
    out["score"] = score
    out["category"] = 1
    out["detected"] = True
    return out


def as_detections(table: pd.DataFrame, score: float = 0.6) -> pd.DataFrame:
    out = table.drop(columns="id").copy()
    out["score"] = score
    out["category"] = 1
    return out


def empty_detections() -> pd.DataFrame:
    return pd.DataFrame({c: np.zeros(0) for c in ("frame", "left", "top", "width", "height",
                                                   "score", "category")})


@pytest.mark.parametrize("measure", ["iou", "ioa"])
def test_best_overlap_equals_brute_force_per_frame(measure):
    # Boxes spread over several grid cells (and off the image), some of them large.
    rng = np.random.default_rng(3)
    frames_a = rng.integers(1, 6, 300)
    frames_b = rng.integers(1, 7, 200)
    boxes_a = np.c_[rng.uniform(-50, 600, (300, 2)), rng.uniform(5, 60, (300, 2))]
    boxes_b = np.c_[rng.uniform(-50, 600, (200, 2)), rng.uniform(5, 300, (200, 2))]
    value, index = best_overlap(frames_a, boxes_a, frames_b, boxes_b, measure)
    for i in range(300):
        same = np.flatnonzero(frames_b == frames_a[i])
        overlaps = (iou_matrix(boxes_a[i:i + 1], boxes_b[same])[0] if measure == "iou"
                    else intersection_over_area(boxes_a[i:i + 1], boxes_b[same])[0])
        if len(same) == 0 or overlaps.max() == 0:
            assert value[i] == 0 and index[i] == -1
            continue
        assert value[i] == pytest.approx(overlaps.max())
        assert frames_b[index[i]] == frames_a[i]
        assert overlaps[same.tolist().index(index[i])] == pytest.approx(overlaps.max())


def test_shared_box_pairs_give_the_best_overlap_both_ways_and_the_owned_overlap():
    """The rules comparing GT and proposals share one set of pairs: its best box per row of
    either side is :func:`best_overlap` of that side, ties included (boxes on a grid, so that
    equal IoUs occur), and ownership from it is the same as from fresh pairs."""
    rng = np.random.default_rng(5)

    def table(count: int, frames: int) -> pd.DataFrame:
        return pd.DataFrame({"frame": rng.integers(1, frames, count),
                             "left": rng.integers(0, 40, count) * 5.0,
                             "top": rng.integers(0, 8, count) * 5.0,
                             "width": rng.choice([10.0, 20.0], count),
                             "height": rng.choice([10.0, 20.0], count)})

    a, b = table(400, 5), table(300, 6)
    pairs = BoxPairs.of(a, b)
    boxes_a, boxes_b = a[["left", "top", "width", "height"]], b[["left", "top", "width", "height"]]
    for got, want in ((pairs.best_of_a, best_overlap(a["frame"], boxes_a, b["frame"], boxes_b)),
                      (pairs.best_of_b, best_overlap(b["frame"], boxes_b, a["frame"], boxes_a))):
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    assert (pairs.best_of_a[1] >= 0).sum() > 100  # the boxes do overlap
    # Ownership, brute force: b belongs to the a box it overlaps most (the first of equals) and
    # to any a box that overlaps that one by 0.5 or more.
    value, row = owned_overlap(a, b, pairs=pairs)
    ious = iou_matrix(boxes_a.to_numpy(), boxes_b.to_numpy())
    ious[a["frame"].to_numpy()[:, None] != b["frame"].to_numpy()[None, :]] = 0.0
    owner = np.where(ious.max(axis=0) > 0, ious.argmax(axis=0), -1)
    twins = iou_matrix(boxes_a.to_numpy(), boxes_a.to_numpy()) >= 0.5
    owns = (ious > 0) & (owner >= 0) & twins[:, np.maximum(owner, 0)]
    want = np.where(owns, ious, 0.0).max(axis=1)
    np.testing.assert_allclose(value, want)
    assert ((row >= 0) == (want > 0)).all() and (0 < want).sum() > 100
    np.testing.assert_allclose(ious[np.flatnonzero(row >= 0), row[row >= 0]], want[want > 0])


def test_hole_in_a_gt_track_bridged_by_a_proposal_is_a_gap_with_the_gt_style_box():
    full = track(7, range(1, 41), 100, 100)
    gt = full[(full["frame"] < 15) | (full["frame"] > 19)]
    # The proposal sits 3 px right of the annotation: the box to add must be the annotator's.
    proposals = as_proposal(full, track_id=1, dx=3.0)
    flags = find_missing(gt, proposals, None, RulesConfig())
    assert list(flags["frame"]) == [15, 16, 17, 18, 19]
    assert set(flags["kind"]) == {"gap"}
    assert set(flags["gt_id"]) == {7}
    assert flags["group"].nunique() == 1
    expected = full.set_index("frame").loc[15:19, ["left", "top", "width", "height"]].to_numpy()
    np.testing.assert_allclose(flags[["left", "top", "width", "height"]].to_numpy(), expected)


@pytest.mark.parametrize("images_used", [False, True])
def test_a_gap_next_to_a_box_annotated_as_largely_occluded_scores_lower(images_used):
    """Where the annotators marked the object vanishing behind something, a hole after it is
    likelier the object hidden than boxes forgotten."""
    full = track(7, range(1, 41), 100, 100)
    gt = full[(full["frame"] < 15) | (full["frame"] > 19)]
    proposals = as_proposal(full, track_id=1)
    config = RulesConfig(min_missing_score=0.0, hidden_border_weight=-2.0)
    clear = gt.assign(occlusion=1, out_of_view=1)
    # Only the box right before the hole counts, and only the level 'large'.
    far = clear.assign(occlusion=np.where(clear["frame"].to_numpy() == 13, 2, 1))
    medium = clear.assign(occlusion=np.where(clear["frame"].to_numpy() == 14, 3, 1))
    hidden = clear.assign(occlusion=np.where(clear["frame"].to_numpy() == 14, 2, 1))
    scores = {}
    for name, attributes in (("none", None), ("clear", clear), ("far", far), ("medium", medium),
                             ("hidden", hidden)):
        flags = find_missing(gt, proposals, None, config, images_used=images_used,
                             attributes=attributes)
        assert list(flags["frame"]) == [15, 16, 17, 18, 19] and set(flags["kind"]) == {"gap"}
        scores[name] = flags["score"].iloc[0]
        assert set(flags["evidence"].map(lambda e: json.loads(e)["hidden_border"])) == {
            name == "hidden"}
    assert scores["none"] == scores["clear"] == scores["far"] == scores["medium"]
    logit = np.log(scores["hidden"] / (1 - scores["hidden"]))
    # With images the weight is learnt from the sequence's own annotation: its one hole is
    # beside the occluded box, its 32 other steps hold none.
    weight = hidden_border_logit(gt, hidden) if images_used else -2.0
    assert weight < -3.0 or not images_used
    expected = np.log(scores["clear"] / (1 - scores["clear"])) + weight
    assert logit == pytest.approx(expected)


def test_with_images_a_forgotten_box_the_detector_missed_is_flagged_unless_the_object_hid():
    """A one-box hole with no detection in it, in a track the detector sees two frames in
    three: at the default image settings (before the appearance cues), forgotten if nothing
    borders it as largely occluded, the object hidden if something does."""
    full = track(7, range(1, 41), 100, 100)
    gt = full[full["frame"] != 20]
    proposals = as_proposal(full, track_id=1)
    proposals["detected"] = (proposals["frame"] % 3 != 0) & (proposals["frame"] != 20)
    proposals.loc[~proposals["detected"], "score"] = 0.0
    # As the scan with images scores them: unfloored, the image floor applied afterwards.
    config = RulesConfig(min_missing_score=0.0)
    clear = gt.assign(occlusion=1, out_of_view=1)
    hidden = clear.assign(occlusion=np.where(clear["frame"].to_numpy() == 21, 2, 1))
    scores = {}
    for name, attributes in (("clear", clear), ("hidden", hidden)):
        flags = find_missing(gt, proposals, None, config, images_used=True,
                             attributes=attributes)
        assert list(flags["frame"]) == [20] and list(flags["kind"]) == ["gap"]
        scores[name] = flags["score"].iloc[0]
    # By the occlusion the box is likelier the object hidden: the factor moves the logit by
    # exactly the weight learnt from the sequence's annotation, whatever scored the stretch.
    logit = {name: np.log(value / (1 - value)) for name, value in scores.items()}
    assert logit["clear"] - logit["hidden"] == pytest.approx(-hidden_border_logit(gt, hidden))
    assert scores["hidden"] < config.min_missing_score_images


def jittered(table: pd.DataFrame, seed: int, share: float = 0.04) -> pd.DataFrame:
    """Detector-like noise on the box centres (a share of the box size)."""
    rng = np.random.default_rng(seed)
    out = table.copy()
    out["left"] += rng.normal(0, share * 25, len(out))
    out["top"] += rng.normal(0, share * 25, len(out))
    return out


def test_proposal_with_no_gt_is_a_whole_missing_track_unless_inside_an_ignore_region():
    # The unannotated object looks to the detector like the annotated one does: same score,
    # same jitter, so it is a real missing track, not a false source.
    gt = pd.concat([track(i, range(1, 61), 50 + 100 * i, 50) for i in (1, 2, 3)])
    unannotated = jittered(track(99, range(1, 61), 400, 300, vx=2.0), seed=1)
    seen = jittered(gt, seed=2)
    detections = as_detections(pd.concat([seen, unannotated]), score=0.8)
    detections["detection_index"] = np.arange(len(detections))
    proposals = pd.concat([as_proposal(seen, 1, score=0.8),
                           as_proposal(unannotated, 2, score=0.8)], ignore_index=True)
    proposals["detection_index"] = np.arange(len(proposals))
    flags = find_missing(gt, proposals, None, RulesConfig(), detections)
    assert len(flags) == 60
    assert set(flags["kind"]) == {"missing"} and set(flags["gt_id"]) == {-1}
    assert set(flags["proposal_id"]) == {2}
    assert flags["score"].between(0, 1).all()
    ignore = pd.DataFrame({"frame": np.arange(1, 61), "id": 1, "left": 380.0, "top": 280.0,
                           "width": 300.0, "height": 100.0})
    assert len(find_missing(gt, proposals, ignore, RulesConfig(), detections)) == 0


def test_a_hole_of_a_gt_track_inside_an_ignore_region_is_left_alone():
    # The real UAVDT GT leaves holes in tracks that pass through ignore regions on purpose
    # (25 of its 117 holes); the same hole outside the region is a gap.
    full = track(7, range(1, 41), 100, 100)
    gt = full[(full["frame"] < 15) | (full["frame"] > 19)]
    ignore = pd.DataFrame({"frame": np.arange(1, 41), "id": 1, "left": 50.0, "top": 50.0,
                           "width": 300.0, "height": 150.0})
    rules = RulesConfig(min_missing_score=0.0)
    assert len(find_missing(gt, as_proposal(full, 1), ignore, rules)) == 0
    elsewhere = find_missing(gt, as_proposal(full, 1), ignore.assign(left=500.0), rules)
    assert list(elsewhere["frame"]) == [15, 16, 17, 18, 19]


def test_a_vehicle_overlapping_an_annotated_one_is_missing_but_a_duplicate_track_is_not():
    annotated = track(3, range(1, 41), 200, 200)
    # Alongside, 12 px over: IoU 0.43 with the annotated car, which its own proposal holds.
    alongside = track(99, range(1, 41), 212, 200)
    rules = RulesConfig(min_missing_score=0.0)
    proposals = pd.concat([as_proposal(annotated, 1), as_proposal(alongside, 2)],
                          ignore_index=True)
    flags = find_missing(annotated, proposals, None, rules)
    assert list(flags["frame"]) == list(range(1, 41)) and set(flags["proposal_id"]) == {2}
    np.testing.assert_allclose(flags["left"], alongside["left"])
    # A second track on the annotated car itself (IoU 0.6 with its proposal) is no new car.
    duplicate = pd.concat([as_proposal(annotated, 1), as_proposal(annotated, 2, dx=7.5)],
                          ignore_index=True)
    assert len(find_missing(annotated, duplicate, None, rules)) == 0
    # Nor is the car alongside missing where nobody's proposal holds the annotated box.
    assert len(find_missing(annotated, as_proposal(alongside, 2), None, rules)) == 0
    # Closer still (IoU 0.54 with the annotated box, which its own proposal, 4 px the other
    # way, holds at 0.76): the car alongside does not link to the annotated track either, so
    # where its own annotation ends, its proposal goes on as that track's missing end.
    beside = track(50, range(1, 41), 209, 200)
    gt = pd.concat([annotated, beside[beside["frame"] <= 20]], ignore_index=True)
    proposals = pd.concat([as_proposal(annotated, 1, dx=-4.0), as_proposal(beside, 2)],
                          ignore_index=True)
    flags = find_missing(gt, proposals, None, rules)
    assert list(flags["frame"]) == list(range(21, 41)) and set(flags["gt_id"]) == {50}


def test_the_prior_model_scores_a_stretch_scoring_unlike_the_annotated_objects_lower():
    # Too few annotated tracks and stretches to learn from: the prior model. The same
    # unannotated 12-frame stretch, detected throughout, scores like the annotated objects
    # (0.8) or unlike them (0.35, what a persistent false detection may do).
    gt = pd.concat([track(i, range(1, 61), 50 + 100 * i, 50) for i in (1, 2, 3)])
    seen = jittered(gt, seed=2)
    stretch = track(99, range(20, 32), 400, 300, vx=0.0)
    scores = {}
    for score in (0.8, 0.35):
        detections = pd.concat([as_detections(seen, score=0.8),
                                as_detections(stretch, score=score)])
        proposals = pd.concat([as_proposal(seen, 1, score=0.8),
                               as_proposal(stretch, 2, score=score)], ignore_index=True)
        flags, scorer = missing_candidates(gt, proposals, None, RulesConfig(min_missing_score=0.0),
                                           detections)
        assert scorer["scorer"] == "prior" and set(flags["proposal_id"]) == {2}
        scores[score] = flags["score"].iloc[0]
    assert scores[0.8] > scores[0.35]


def test_the_prior_model_is_the_support_likelihood_ratio_against_the_stray_rate():
    # A 5-frame hole in a lone GT track, bridged by a proposal detected throughout; no
    # detections table, so the detector's recall is the profile's neutral 0.8 and no score
    # says anything. The stray support rate: none of the displaced probes is supported, so it
    # is the prior 0.05 worth 20 probes against the probes measured.
    full = track(7, range(1, 41), 100, 100)
    gt = full[(full["frame"] < 15) | (full["frame"] > 19)]
    proposals = as_proposal(full, track_id=1)
    scores = {}
    for share in (0.2, 0.5):
        config = RulesConfig(min_missing_score=0.0, prior_real_share=share)
        flags, scorer = missing_candidates(gt, proposals, None, config)
        assert scorer["scorer"] == "prior" and list(flags["kind"]) == ["gap"] * 5
        assert json.loads(flags["evidence"].iloc[0])["scorer"] == "prior"
        scores[share] = flags["score"].iloc[0]
    _, stray, probes = stray_support_rate(gt.sort_values(["id", "frame"], ignore_index=True),
                                          empty_detections(), proposals, RulesConfig())
    assert stray == pytest.approx(20 * 0.05 / (probes + 20))
    r = RulesConfig().prior_miss_persistence
    evidence = 5 * np.log(0.8 / stray) * (1 - r) / (1 + r)
    for share, score in scores.items():
        assert np.log(score / (1 - score)) == pytest.approx(np.log(share / (1 - share))
                                                            + evidence)
    # A sequence whose ground gets stray support more often trusts the same support less.
    # (Detections on every other probe's place, on nothing.)
    noisy = displaced_boxes(gt, RulesConfig()).iloc[::2].assign(score=0.6, category=1)
    flags, _ = missing_candidates(gt, proposals, None, RulesConfig(min_missing_score=0.0),
                                  noisy)
    assert flags["score"].iloc[0] < scores[0.2]


def test_proposal_that_outlives_its_gt_track_flags_the_missing_end_of_that_track():
    full = track(4, range(1, 51), 200, 200)
    gt = full[full["frame"] <= 40]
    flags = find_missing(gt, as_proposal(full, 1), None, RulesConfig(min_missing_score=0.0))
    assert list(flags["frame"]) == list(range(41, 51))
    assert set(flags["kind"]) == {"missing"} and set(flags["gt_id"]) == {4}


def test_an_extension_the_detector_stops_backing_scores_lower_than_a_detected_one():
    # The proposal is detected in every annotated frame; past the GT end it is backed in every
    # frame (the object still there) or in 1 of 10 (the tracker coasting on something else).
    full = track(4, range(1, 51), 200, 200)
    gt = full[full["frame"] <= 40]
    detections = as_detections(full)
    coasting = as_proposal(full, 1)
    coasting.loc[(coasting["frame"] > 40) & (coasting["frame"] % 10 != 0), "detected"] = False
    scores = {}
    for name, proposals in (("backed", as_proposal(full, 1)), ("coasting", coasting)):
        flags = find_missing(gt, proposals, None, RulesConfig(min_missing_score=0.0), detections)
        assert list(flags["frame"]) == list(range(41, 51)) and set(flags["gt_id"]) == {4}
        scores[name] = flags["score"].iloc[0]
    assert scores["backed"] > RulesConfig().min_missing_score > scores["coasting"]


def test_proposal_that_leaves_its_gt_track_is_not_attached_to_it():
    gt = track(4, range(1, 51), 200, 200)
    wanderer = pd.concat([gt[gt["frame"] <= 25], track(4, range(26, 51), 600, 400)])
    flags = find_missing(gt, as_proposal(wanderer, 1), None, RulesConfig(min_missing_score=0.0))
    assert list(flags["frame"]) == list(range(26, 51))
    assert set(flags["gt_id"]) == {-1}


def test_short_unlinked_proposal_stretches_are_not_flagged():
    gt = track(1, range(1, 61), 50, 50)
    blip = track(9, range(10, 14), 500, 300)
    flags, scorer = missing_candidates(gt, as_proposal(blip, 3, score=0.9), None, RulesConfig())
    # The prior model: two of its four detections confirmed the track; two more are not
    # evidence worth odds of 4:1 against a stray source.
    assert scorer["scorer"] == "prior" and len(flags) == 0


@pytest.mark.parametrize("backed_by", [None, "detected", "image_matched"])
def test_an_unlinked_stretch_of_predicted_boxes_alone_scores_lower_than_a_backed_one(backed_by):
    # The tracker coasts off its (annotated) car for 20 frames and finds it again: nothing but
    # its own prediction says there is an object where it went, so the stretch gets the
    # unbacked prior factor (odds / 20). One detection or one template match in the stretch is
    # evidence again.
    gt = track(4, range(1, 61), 200, 200)
    excursion = gt["frame"].between(21, 40)
    wanderer = gt.copy()
    wanderer.loc[excursion, "top"] += 150.0
    proposals = as_proposal(wanderer, 1)
    proposals["image_matched"] = False
    proposals.loc[excursion, "detected"] = False
    if backed_by is not None:
        proposals.loc[proposals.index[excursion][10], backed_by] = True
    config = RulesConfig(min_missing_score=0.0)
    flags = find_missing(gt, proposals, None, config)
    assert list(flags["frame"]) == list(range(21, 41))
    assert set(flags["gt_id"]) == {-1}
    without = dataclasses.replace(config, unbacked_stretch_logit=0.0)
    plain = find_missing(gt, proposals, None, without)["score"].to_numpy()
    logit = np.log(flags["score"] / (1 - flags["score"])) - np.log(plain / (1 - plain))
    expected = config.unbacked_stretch_logit if backed_by is None else 0.0
    assert np.allclose(logit, expected)


def test_track_end_without_detections_is_out_of_span_and_surer_further_from_support():
    real = track(3, range(1, 61), 100, 100)
    extension = track(3, range(61, 81), 160, 100)
    gt = pd.concat([real, extension], ignore_index=True)
    flags = find_removals(gt, as_detections(real), pd.DataFrame(columns=["frame"] + list("ab")),
                          RulesConfig(min_removal_score=0.0))
    assert list(flags["frame"]) == list(range(61, 81))
    assert set(flags["kind"]) == {"out_of_span"} and set(flags["gt_id"]) == {3}
    assert flags["group"].nunique() == 1
    assert np.all(np.diff(flags["score"].to_numpy()) > 0)
    evidence = json.loads(flags["evidence"].iloc[0])
    assert evidence["distance_to_support"] == 1 and evidence["supported"] is False


def test_fully_detected_track_gives_no_removal_flags():
    gt = track(3, range(1, 61), 100, 100)
    assert len(find_removals(gt, as_detections(gt), as_detections(gt).iloc[:0], RulesConfig())) == 0


def test_track_nothing_supports_is_spurious_as_a_whole():
    seen = track(1, range(1, 61), 100, 100)
    ghost = track(2, range(5, 45), 600, 300)
    gt = pd.concat([seen, ghost], ignore_index=True)
    flags = find_removals(gt, as_detections(seen), as_detections(seen).iloc[:0], RulesConfig())
    assert set(flags["kind"]) == {"spurious"}
    assert len(flags) == 40 and set(flags["gt_id"]) == {2} and flags["group"].nunique() == 1


def test_boxes_mostly_outside_the_image_count_as_unsupported_even_when_detected():
    inside = track(5, range(1, 41), 900, 100, vx=2.0)
    leaving = track(5, range(41, 51), 1010, 100, vx=2.0)
    gt = pd.concat([inside, leaving], ignore_index=True)
    detections = as_detections(gt)
    flags = find_removals(gt, detections, detections.iloc[:0], RulesConfig())
    assert list(flags["frame"]) == list(range(41, 51))
    assert (flags["score"] >= 0.95).all()


def test_find_discrepancies_numbers_groups_uniquely_across_kinds():
    full = track(7, range(1, 41), 100, 100)
    gt = pd.concat([full[(full["frame"] < 15) | (full["frame"] > 19)],
                    track(8, range(1, 30), 600, 300)], ignore_index=True)
    flags = find_discrepancies(gt, as_detections(full), as_proposal(full, 1))
    assert set(flags["kind"]) == {"gap", "spurious"}
    gap_groups = set(flags.loc[flags["kind"] == "gap", "group"])
    spurious_groups = set(flags.loc[flags["kind"] == "spurious", "group"])
    assert not gap_groups & spurious_groups


@pytest.mark.parametrize("changes, name", [
    ({"cover_iou": 1.5}, "cover_iou"),
    ({"prior_real_share": 0.0}, "prior_real_share"),
    ({"prior_real_share": 1.0}, "prior_real_share"),
    ({"prior_miss_persistence": 1.0}, "prior_miss_persistence"),
    ({"stray_support_prior": 0.0}, "stray_support_prior"),
    ({"stray_sample_step": 0}, "stray_sample_step"),
    ({"stray_displacement": 0.5}, "stray_displacement"),
    ({"hidden_miss_probability": 1.5}, "hidden_miss_probability"),
    ({"scorer_min_sequence_folds": -1}, "scorer_min_sequence_folds"),
    ({"clipped_extent_ratio": -0.1}, "clipped_extent_ratio"),
    ({"image_cue_sample_frames": 0}, "image_cue_sample_frames"),
    ({"image_cue_min_samples": 2.5}, "image_cue_min_samples"),
    ({"keep_out_of_view_removals": 1}, "keep_out_of_view_removals"),
])
def test_bad_rules_settings_fail_with_their_name(changes, name):
    with pytest.raises(ValueError, match=name):
        RulesConfig(**changes)


def test_unknown_rules_setting_is_rejected():
    with pytest.raises(ValueError, match="cover_iuo"):
        RulesConfig.from_dict({"cover_iuo": 0.3})


def test_boxes_annotated_elsewhere_are_not_missing():
    # SEQ_gt.txt leaves partly out-of-view boxes out on purpose; the whole file has them.
    gt = track(1, range(1, 61), 50, 50)
    whole_only = track(2, range(1, 61), 400, 300)
    proposals = pd.concat([as_proposal(gt, 1), as_proposal(whole_only, 2)], ignore_index=True)
    config = RulesConfig(min_missing_score=0.0)
    assert set(find_missing(gt, proposals, None, config)["proposal_id"]) == {2}
    assert len(find_missing(gt, proposals, None, config, also_annotated=whole_only)) == 0


def test_annotated_occlusion_explains_an_undetected_track_end():
    real = track(3, range(1, 61), 100, 100)
    end = track(3, range(61, 71), 160, 100)
    gt = pd.concat([real, end], ignore_index=True)
    others = pd.concat([track(10 + i, range(1, 71), 300 + 60 * i, 300) for i in range(4)])
    everything = pd.concat([gt, others], ignore_index=True)
    detections = as_detections(pd.concat([real, others]))
    config = RulesConfig(min_removal_score=0.0)
    clear = find_removals(everything, detections, detections.iloc[:0], config)
    attributes = everything.assign(occlusion=1, out_of_view=1)
    hidden = attributes["frame"].gt(60) & attributes["id"].eq(3)
    attributes.loc[hidden, "occlusion"] = 2
    occluded = find_removals(everything, detections, detections.iloc[:0], config, attributes)
    assert len(clear) == len(occluded) == 10
    # Occlusion is evidence the object is there but hard to see: every box scores lower.
    assert (occluded["score"].to_numpy() < clear["score"].to_numpy()).all()


def test_a_sequence_with_empty_ground_truth_flags_every_proposal_as_missing():
    gt = track(1, range(1, 3), 50, 50).iloc[:0]
    proposals = as_proposal(track(2, range(1, 41), 300, 300), 1)
    flags = find_discrepancies(gt, as_detections(track(2, range(1, 41), 300, 300)), proposals,
                               config=RulesConfig(min_missing_score=0.0))
    assert len(flags) == 40 and set(flags["kind"]) == {"missing"}


def test_a_stray_detection_on_an_over_long_start_does_not_end_the_unsupported_run():
    # Frames 1-20 are an over-long start; one stray detection (a neighbour passing by) touches
    # frame 8. The run still reaches back to frame 1, and the stray box itself scores low.
    real = track(3, range(21, 81), 100, 100)
    early = track(3, range(1, 21), 80, 100)
    gt = pd.concat([early, real], ignore_index=True)
    detections = pd.concat([as_detections(real), as_detections(early[early["frame"] == 8])])
    none = pd.DataFrame(columns=["frame"] + list("ab"))
    flags = find_removals(gt, detections, none, RulesConfig(min_removal_score=0.0))
    assert list(flags["frame"]) == list(range(1, 21))
    scores = flags.set_index("frame")["score"]
    # An over-long end is one contiguous error: if frame 9 is wrong, so is frame 8 beyond it,
    # stray detection or not, so scores never fall going outward from the support.
    assert np.all(np.diff(scores.sort_index().to_numpy()) <= 1e-12)
    assert scores[8] >= scores[9]
    first_round = find_removals(gt, detections, none,
                                RulesConfig(min_removal_score=0.0, min_support_boxes=1))
    # The first round's rule: the stray detection bounds the track, frames 9-20 go unflagged.
    assert list(first_round["frame"]) == list(range(1, 8))


def test_an_extension_leaving_through_the_image_edge_scores_lower_at_the_edge():
    # The proposal follows the object out of the left edge after its GT track stops: the
    # annotation convention, so its boxes at the edge get the border factor (a lower score,
    # under the default floor, not a silent drop); mostly outside the image they are no
    # candidates at all.
    # Left edge at frame 41: 5 px, then 0, -5, -10 (a third outside), then mostly outside.
    full = track(4, range(1, 51), 205, 200, vx=-5.0)
    gt = full[full["frame"] <= 40]
    flags = find_missing(gt, as_proposal(full, 1), None, RulesConfig(min_missing_score=0.0))
    assert list(flags["frame"]) == [41, 42, 43, 44]
    score = flags.set_index("frame")["score"]
    assert np.allclose(score[[42, 43, 44]], score[41] * RulesConfig().border_box_share)
    assert (score[[42, 43, 44]] < RulesConfig().min_missing_score).all()
    evidence = [json.loads(e) for e in flags["evidence"]]
    assert [e["at_border"] for e in evidence] == [False, True, True, True]
    flags = find_missing(gt, as_proposal(full, 1), None,
                         RulesConfig(min_missing_score=0.0, border_margin=-1.0))
    assert list(flags["frame"]) == [41, 42, 43, 44]
    assert flags["score"].nunique() == 1
    inside = track(4, range(1, 51), 600, 200, vx=-5.0)
    flags = find_missing(inside[inside["frame"] <= 40], as_proposal(inside, 1), None,
                         RulesConfig(min_missing_score=0.0))
    assert list(flags["frame"]) == list(range(41, 51))


def test_image_measured_scene_motion_marks_a_world_fixed_source_as_static():
    # The camera pans 3 px/frame; a false source fixed in the world moves with it, an
    # unannotated car drives against it. With the image-measured motion the source is static.
    from uavdt_refine.proposals import scene_motion_from_matrices

    frames = range(1, 61)
    step = np.tile(np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 0.0]]), (61, 1, 1))
    scene = scene_motion_from_matrices(step)
    gt = pd.concat([track(i, frames, 50 + 100 * i, 50, vx=3.0 + i) for i in (1, 2, 3)])
    source = track(98, frames, 100, 300, vx=3.0)
    car = track(99, frames, 100, 420, vx=-2.0)
    proposals = pd.concat([as_proposal(source, 1), as_proposal(car, 2)], ignore_index=True)
    flags = find_missing(gt, proposals, None, RulesConfig(min_missing_score=0.0),
                         scene=scene, images_used=True)
    static = {int(p): json.loads(e)["static_fraction"]
              for p, e in zip(flags["proposal_id"], flags["evidence"], strict=True)}
    assert static[1] == 1.0 and static[2] == 0.0


def test_with_images_a_car_creeping_through_the_scene_is_not_taken_for_a_fixed_source():
    # The camera pans 3 px/frame and the measured motion is 0.05 px/frame short, so everything
    # fixed in the world seems to creep by 0.05 px/frame; an unannotated car in a slow lane
    # creeps 0.2 px/frame faster. Over 10-frame steps all of them keep still with the scene;
    # over the whole stretch only the car travels, against the drift the fixed ones share.
    from uavdt_refine.proposals import scene_motion_from_matrices

    frames = range(1, 121)
    step = np.tile(np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 0.0]]), (121, 1, 1))
    scene = scene_motion_from_matrices(step)
    gt = pd.concat([track(i, frames, 50 + 100 * i, 50, vx=3.0 + i) for i in (1, 2, 3)])
    sources = [track(90 + i, frames, 100 + 150 * i, 300, vx=3.05) for i in range(3)]
    car = track(99, frames, 100, 420, vx=3.25)
    proposals = pd.concat([as_proposal(table, number) for number, table
                           in enumerate([*sources, car], start=1)], ignore_index=True)
    detections = as_detections(pd.concat([*sources, car, gt]))
    config = RulesConfig(min_missing_score=0.0)

    def scan(config: RulesConfig) -> tuple[pd.Series, dict[int, dict]]:
        flags = find_missing(gt, proposals, None, config, detections=detections, scene=scene,
                             images_used=True)
        evidence = {int(p): json.loads(e) for p, e in zip(flags["proposal_id"],
                                                          flags["evidence"], strict=True)}
        return flags.groupby("proposal_id")["score"].max(), evidence

    score, evidence = scan(config)
    assert all(evidence[p]["static_fraction"] == 1.0 for p in (1, 2, 3, 4))
    assert all(evidence[p]["still_but_travels"] < 0.01 for p in (1, 2, 3))
    assert evidence[4]["still_but_travels"] == pytest.approx(0.2 / config.static_speed, abs=0.01)

    # The tracker carries one stretch from a fixed source to another 60 px off it: one jump,
    # no travel (a line through all its boxes would read 0.7 px/frame).
    other = track(98, range(61, 121), 100 + 3.05 * 60 + 60, 300, vx=3.05)
    jump = pd.concat([sources[0][sources[0]["frame"] <= 60], other])
    proposals = pd.concat([as_proposal(table, number) for number, table
                           in enumerate([*sources[1:], jump], start=1)], ignore_index=True)
    detections = as_detections(pd.concat([*sources, other, gt]))
    _, evidence = scan(config)
    assert evidence[3]["static_fraction"] > 0.9
    assert evidence[3]["still_but_travels"] < 0.05


def _track_with_end(extra: int, bursty: bool = False) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A detected track of 60 frames plus ``extra`` undetected boxes after it, among four
    fully detected neighbours (so the sequence's miss statistics are well defined).
    ``bursty``: the detector misses every box in frames 5-7 of every ten instead (a miss rate
    of 0.3 in bursts of three)."""
    real = track(3, range(1, 61), 100, 100)
    end = track(3, range(61, 61 + extra), 160, 100)
    others = pd.concat([track(10 + i, range(1, 61 + extra), 300 + 60 * i, 300)
                        for i in range(4)])
    gt = pd.concat([real, end, others], ignore_index=True)
    detected = pd.concat([real, others])
    if bursty:
        detected = detected[~np.isin(detected["frame"] % 10, (5, 6, 7))]
    return gt, as_detections(detected)


def test_the_whole_unsupported_run_is_evidence_for_its_first_box():
    # For a detector that misses in bursts, two misses right after the last detection are
    # common for a real object; twenty-five in a row are not, and then the first box of the run
    # is as suspect as the run itself.
    config = RulesConfig(min_removal_score=0.0)
    first_scores = {}
    for extra in (2, 25):
        gt, detections = _track_with_end(extra, bursty=True)
        flags = find_removals(gt, detections, detections.iloc[:0], config)
        flags = flags[flags["gt_id"] == 3]
        assert list(flags["frame"]) == list(range(61, 61 + extra))
        first_scores[extra] = float(flags["score"].iloc[0])
        assert np.all(np.diff(flags["score"].to_numpy()) > 0)
    assert first_scores[25] > first_scores[2] + 0.2
    assert first_scores[25] >= RulesConfig().min_removal_score


def test_boxes_annotated_as_hidden_have_a_high_miss_probability():
    gt, detections = _track_with_end(10)
    attributes = gt.assign(occlusion=1, out_of_view=1)
    end = attributes["frame"].gt(60) & attributes["id"].eq(3)
    attributes.loc[end, "out_of_view"] = 2  # partly out of view, as the annotators marked it
    config = RulesConfig(min_removal_score=0.0)
    flags = find_removals(gt, detections, detections.iloc[:0], config, attributes)
    evidence = [json.loads(e) for e in flags["evidence"]]
    assert all(e["miss_probability"] >= config.hidden_miss_probability for e in evidence)
    assert (flags["score"] < RulesConfig().min_removal_score).all()
    clear = find_removals(gt, detections, detections.iloc[:0], config)
    assert (clear["score"] >= RulesConfig().min_removal_score).any()


def _parked_at_the_right_edge(moving: bool) -> pd.DataFrame:
    """Track 4 drives right into the edge (x = 1024); from frame 41 its last 10 boxes are cut to
    12 of their 30 pixels, held still (the annotator parked the box) or still moving."""
    inside = track(4, range(1, 41), 950, 100, vx=1.0)
    cut = track(4, range(41, 51), 1012, 100, vx=0.0, w=12.0)
    if moving:
        cut["top"] += np.arange(10) * 0.5
    return pd.concat([inside, cut], ignore_index=True)


def test_a_box_parked_at_the_image_edge_is_out_of_view_even_when_detected():
    for moving in (False, True):
        gt = _parked_at_the_right_edge(moving)
        detections = as_detections(gt)  # the detector still sees the visible part
        flags = find_removals(gt, detections, detections.iloc[:0], RulesConfig())
        if moving:  # a real box cut by the edge changes from frame to frame: left alone
            assert len(flags) == 0
        else:
            assert list(flags["frame"]) == list(range(41, 51))
            assert (flags["score"] >= 0.95).all()
            assert all(json.loads(e)["mostly_outside_image"] for e in flags["evidence"])
    gt = _parked_at_the_right_edge(False)
    off = find_removals(gt, as_detections(gt), as_detections(gt).iloc[:0],
                        RulesConfig(clipped_extent_ratio=0.0))
    assert len(off) == 0


def _dragged_along_the_top_edge(shrinking: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(GT, whole file) of track 6: clear of the edges in frames 1-20, leaving through the top
    edge in frames 21-27 (marked out of view, so not in the GT file), then 20 boxes marked in
    view at the edge, creeping right a pixel every 3 frames: 19 pixels high throughout (an
    annotator dragging the box along the border) or still shrinking (a real object)."""
    clear = track(6, range(1, 21), 300, 50, vx=1.0, w=20.0, h=34.0)
    leaving = track(6, range(21, 28), 320, 0, vx=1.0, w=20.0, h=34.0)
    leaving["height"] = np.arange(33, 19, -2, dtype=float)
    dragged = track(6, range(28, 48), 327, 0, vx=0.0, w=19.0, h=19.0)
    dragged["left"] += np.arange(20) // 3
    if shrinking:
        dragged["height"] = 19.0 - 0.75 * np.arange(20)
    gt = pd.concat([clear, dragged], ignore_index=True)
    whole = pd.concat([clear.assign(out_of_view=1), leaving.assign(out_of_view=3),
                       dragged.assign(out_of_view=1)], ignore_index=True)
    return gt, whole.assign(occlusion=1, category=1)


def test_boxes_dragged_along_the_edge_past_boxes_marked_out_of_view_are_removed():
    config = RulesConfig()
    gt, whole = _dragged_along_the_top_edge(shrinking=False)
    hit = below_annotated_out_of_view(gt.sort_values(["id", "frame"]), whole, config)
    assert list(gt["frame"][hit]) == list(range(28, 48))
    # Something still overlaps the dragged boxes (a neighbour leaving, the object's last pixels).
    detections = as_detections(gt)
    flags = find_removals(gt, detections, detections.iloc[:0], config, whole)
    assert list(flags["frame"]) == list(range(28, 48)) and set(flags["kind"]) == {"out_of_span"}
    assert (flags["score"] >= config.min_removal_score).all()
    assert len(find_removals(gt, detections, detections.iloc[:0], config)) == 0
    off = RulesConfig(out_of_view_tolerance=-1.0)
    assert len(find_removals(gt, detections, detections.iloc[:0], off, whole)) == 0
    # A box that keeps shrinking across the edge is a real object going out: left alone.
    gt, whole = _dragged_along_the_top_edge(shrinking=True)
    assert not below_annotated_out_of_view(gt, whole, config).any()


def test_cut_boxes_before_the_marked_ones_are_not_out_of_view():
    # A real exit: in view, cut and still marked in view (frames 21-23), marked out of view
    # (24-27). The cut in-view boxes lie between the clear part and the marked ones.
    _, whole = _dragged_along_the_top_edge(shrinking=False)
    whole = whole[whole["frame"] <= 27].copy()
    whole.loc[whole["frame"].between(21, 23), "out_of_view"] = 1
    whole.loc[whole["frame"].between(21, 23), "height"] = 19.0  # held at one size
    gt = whole[whole["out_of_view"] == 1][["frame", "id", "left", "top", "width", "height"]]
    assert not below_annotated_out_of_view(gt.reset_index(drop=True), whole, RulesConfig()).any()


def _painted_frames(car_frames: set[int], car_box: tuple[int, int, int, int]):
    """Frames of textured grey ground with a red car painted at ``car_box`` in ``car_frames``."""
    rng = np.random.default_rng(0)
    ground = rng.integers(90, 140, size=(540, 1024, 3), dtype=np.uint8)
    left, top, width, height = car_box

    def image_of(frame: int) -> np.ndarray:
        image = ground.copy()
        if frame in car_frames:
            image[top:top + height, left:left + width] = (30, 40, 200)
            image[top + 5:top + 9, left + 4:left + width - 4] = (220, 220, 220)
        return image

    return image_of


def test_a_group_whose_track_is_flagged_throughout_keeps_its_score_without_a_reference():
    # GT track 4 (frames 1-10) is flagged spurious box by box; a proposal continues it in
    # frames 11-14 (a missing extension linked to it), and track 5 has a gap at frames 15-16.
    # Track 4 has no unflagged box to compare with, so only track 5's gap gets appearance.
    gt = pd.concat([track(4, range(1, 11), 400, 200, vx=0.0),
                    track(5, [*range(1, 15), *range(17, 25)], 100, 100, vx=0.0)],
                   ignore_index=True)
    box = {"left": 400.0, "top": 200.0, "width": 30.0, "height": 20.0, "proposal_id": 1,
           "category": 1, "evidence": "{}"}
    flags = pd.DataFrame([
        *({"frame": f, "kind": "spurious", "gt_id": 4, "group": 0, "score": 0.9, **box}
          for f in range(1, 11)),
        *({"frame": f, "kind": "missing", "gt_id": 4, "group": 1, "score": 0.5, **box}
          for f in range(11, 15)),
        *({"frame": f, "kind": "gap", "gt_id": 5, "group": 2, "score": 0.5,
           **{**box, "left": 100.0, "top": 100.0}} for f in (15, 16))])
    images = _painted_frames(set(range(1, 25)), (100, 100, 30, 20))
    judged = add_appearance_evidence(flags, gt, images, RulesConfig())
    extension = judged[judged["group"] == 1]
    assert (extension["score"] == 0.5).all()
    assert not extension["evidence"].str.contains("appearance_similarity").any()
    gap = judged[judged["group"] == 2]
    assert gap["evidence"].str.contains("template_similarity").all()
    assert (gap["score"] > 0.5).all()


def test_removal_appearance_is_judged_box_by_box():
    # A still car (frames 1-48) whose track end runs on 12 frames past it: the detector missed
    # the car in frames 41-48, and in frames 49-60 the box shows bare ground.
    gt = track(3, range(1, 61), 400, 200, vx=0.0)
    image_of = _painted_frames(set(range(1, 49)), (400, 200, 30, 20))
    detections = as_detections(gt[gt["frame"] <= 40])
    flags = find_removals(gt, detections, detections.iloc[:0], RulesConfig(min_removal_score=0.0))
    assert list(flags["frame"]) == list(range(41, 61)) and flags["group"].nunique() == 1
    # The cues' worth is learnt on the track's 40 unflagged boxes and the ground beside them.
    judged = add_appearance_evidence(flags, gt, image_of, RulesConfig(image_cue_sample_frames=40))
    evidence = [json.loads(e) for e in judged["evidence"]]
    similarity = np.array([e["appearance_similarity"] for e in evidence])
    scaled = np.array([e["scaled_image_similarity"] for e in evidence])
    car = judged["frame"].to_numpy() <= 48
    assert similarity[car].min() > 0.9 and similarity[~car].max() < 0.5
    assert scaled[car].min() > scaled[~car].max()
    before, after = flags["score"].to_numpy(), judged["score"].to_numpy()
    # One run, two verdicts: the car's boxes fall below the floor, the bare ones rise above it.
    assert (after[car] < before[car]).all() and (after[car] < 0.5).all()
    assert (after[~car] > before[~car]).all() and (after[~car] >= 0.5).all()


def test_appearance_does_not_lower_an_out_of_view_end_box():
    # The boxes of frames 41-50 are out of view (evidence mostly_outside_image) but still show
    # the car's last pixels, which look like the track's object.
    gt = track(3, range(1, 51), 400, 200, vx=0.0)
    image_of = _painted_frames(set(range(1, 51)), (400, 200, 30, 20))
    box = {"left": 400.0, "top": 200.0, "width": 30.0, "height": 20.0, "proposal_id": -1,
           "category": 1, "gt_id": 3, "group": 0, "kind": "out_of_span", "score": 0.95}
    flags = pd.DataFrame([{"frame": f, **box, "evidence": '{"mostly_outside_image":true}'}
                          for f in range(41, 51)])
    kept = add_appearance_evidence(flags, gt, image_of, RulesConfig())
    assert kept["score"].to_numpy() == pytest.approx(0.95)
    assert kept["evidence"].str.contains("appearance_similarity").all()
    lowered = add_appearance_evidence(flags, gt, image_of,
                                      RulesConfig(keep_out_of_view_removals=False))
    assert (lowered["score"] < 0.9).all()
    inside = flags.assign(evidence='{"mostly_outside_image":false}')
    assert (add_appearance_evidence(inside, gt, image_of, RulesConfig())["score"] < 0.9).all()


def test_a_box_on_bare_ground_looks_like_its_surroundings_and_one_on_a_car_does_not():
    image = _painted_frames({1}, (400, 200, 30, 20))(1)
    similarity = surroundings_similarity(image, np.array([[400.0, 200, 30, 20],
                                                          [600.0, 300, 30, 20]]))
    assert similarity[0] < 0.3 and similarity[1] > 0.9
    # At the image's corner two of the four neighbours are outside; the others still count.
    assert surroundings_similarity(image, np.array([[0.0, 0, 30, 20]]))[0] > 0.85
    assert np.isnan(surroundings_similarity(image, np.array([[2000.0, 0, 30, 20]]))[0])


def test_a_spurious_track_with_nothing_to_compare_with_is_judged_by_its_surroundings():
    # Two GT tracks that nothing supports, flagged spurious throughout: no box of either is
    # left to compare with, so only the surroundings speak, weighed as a third, unflagged
    # track (a car) and the ground beside it teach. The one on bare ground goes up; the one on
    # a car goes down.
    gt = pd.concat([track(7, range(1, 21), 600, 300, vx=0.0),
                    track(8, range(1, 21), 400, 200, vx=0.0),
                    track(9, range(1, 21), 200, 100, vx=0.0)], ignore_index=True)
    box = {"width": 30.0, "height": 20.0, "proposal_id": -1, "category": 1, "kind": "spurious",
           "score": 0.45, "evidence": "{}"}
    flags = pd.DataFrame([{"frame": f, "gt_id": ident, "group": ident, "left": left,
                           "top": top, **box}
                          for ident, left, top in ((7, 600.0, 300.0), (8, 400.0, 200.0))
                          for f in range(1, 21)])
    cars = _painted_frames(set(range(1, 21)), (400, 200, 30, 20))
    third = _painted_frames(set(range(1, 21)), (200, 100, 30, 20))

    def image_of(frame: int) -> np.ndarray:
        image = cars(frame)
        image[100:120, 200:230] = third(frame)[100:120, 200:230]
        return image

    judged = add_appearance_evidence(flags, gt, image_of, RulesConfig(image_cue_sample_frames=20))
    bare, car = judged[judged["gt_id"] == 7], judged[judged["gt_id"] == 8]
    assert (bare["score"] > 0.5).all() and (car["score"] < 0.45).all()
    evidence = [json.loads(e) for e in judged["evidence"]]
    assert all(e["surroundings_similarity"] > 0.9 for e in evidence[:20])
    assert not any("appearance_similarity" in e for e in evidence)
    # With nothing unflagged to learn from, the cues are evidence only.
    alone = add_appearance_evidence(flags, gt[gt["id"] != 9], image_of)
    assert alone["score"].to_numpy() == pytest.approx(0.45)
    assert alone["evidence"].str.contains("surroundings_similarity").all()


def test_crop_pair_similarities_equal_the_pairwise_cues():
    from sftrack.appearance import (
        bhattacharyya_similarity,
        colour_histograms,
        mse_similarity,
        scaled_images,
    )

    rng = np.random.default_rng(1)
    frames = {f: rng.integers(0, 256, size=(120, 200, 3), dtype=np.uint8) for f in (1, 2, 3)}
    pairs = pd.DataFrame({"frame": [1, 1, 2, 3], "left": [10, 50, 0, 190],
                          "top": [10, 20, 100, 5], "width": [30, 20, 40, 30],
                          "height": [20, 20, 30, 10], "ref_frame": [2, 3, 2, 1],
                          "ref_left": [12, 60, 0, 40], "ref_top": [8, 30, 100, 50],
                          "ref_width": [30, 25, 40, 16], "ref_height": [20, 15, 30, 12]})
    histogram, scaled, _, _, _ = crop_pair_similarities(pairs, frames.get)
    for k, row in pairs.iterrows():
        a = np.array([[row.left, row.top, row.width, row.height]], dtype=float)
        b = np.array([[row.ref_left, row.ref_top, row.ref_width, row.ref_height]], dtype=float)
        ia, ib = frames[row.frame], frames[row.ref_frame]
        expected = bhattacharyya_similarity(colour_histograms(ia, a), colour_histograms(ib, b))
        assert histogram[k] == pytest.approx(expected[0, 0], abs=1e-9)
        sa, va = scaled_images(ia, a)
        sb, vb = scaled_images(ib, b)
        assert scaled[k] == pytest.approx(mse_similarity(sa, va, sb, vb)[0, 0], abs=1e-6)
    missing, _, _, _, _ = crop_pair_similarities(pairs.assign(frame=9), frames.get)
    assert np.isnan(missing).all()


def test_template_cue_finds_the_reference_patch_near_the_box():
    rng = np.random.default_rng(4)
    first = rng.integers(0, 256, size=(120, 200, 3), dtype=np.uint8)
    second = rng.integers(0, 256, size=(120, 200, 3), dtype=np.uint8)
    # The patch at (40, 30) in frame 1 reappears 3 px right and 2 px down of (90, 50) in frame 2.
    second[52:64, 93:109] = first[30:42, 40:56]
    frames = {1: first, 2: second}
    pairs = pd.DataFrame({"frame": [2, 2], "left": [90, 10], "top": [50, 10], "width": [16, 16],
                          "height": [12, 12], "ref_frame": [1, 1], "ref_left": [40, 40],
                          "ref_top": [30, 30], "ref_width": [16, 16], "ref_height": [12, 12]})
    cues = crop_pair_similarities(pairs, frames.get)
    assert cues.template[0] == pytest.approx(1.0, abs=1e-4)
    assert cues.template[1] < 0.6
    # Placed farther than the search radius (0.3 x 16 px, at least 4), the patch is not found.
    far = crop_pair_similarities(pairs.assign(left=[80, 10]), frames.get)
    assert far.template[0] < 0.6
    flat = {1: np.full_like(first, 100), 2: second}
    assert np.isnan(crop_pair_similarities(pairs, flat.get).template).all()


def test_a_gap_where_the_tracks_patch_is_seen_scores_higher_than_one_where_it_is_not():
    # A still car annotated in frames 1-40 but for 19-22; the proposal bridges the hole. In one
    # film the car is there in the hole (a forgotten box), in the other it is hidden.
    full = track(5, range(1, 41), 400, 200, vx=0.0)
    gt = full[~full["frame"].between(19, 22)].reset_index(drop=True)
    proposals = as_proposal(full, 1)
    proposals.loc[proposals["frame"].between(19, 22), "detected"] = False
    config = RulesConfig(min_missing_score=0.0)
    flags = find_missing(gt, proposals, None, config)
    assert set(flags["kind"]) == {"gap"} and list(flags["frame"]) == [19, 20, 21, 22]
    seen = _painted_frames(set(range(1, 41)), (400, 200, 30, 20))
    hidden = _painted_frames(set(range(1, 41)) - set(range(19, 23)), (400, 200, 30, 20))
    scores = {}
    for name, images in (("seen", seen), ("hidden", hidden)):
        judged = add_appearance_evidence(flags, gt, images, config)
        scores[name] = judged["score"].to_numpy()
        evidence = json.loads(judged["evidence"].iloc[0])
        template, ratio = evidence["template_similarity"], evidence["image_log_ratio"]
        assert (template > 0.99 and ratio > 0) if name == "seen" else (
            template < 0.5 and ratio < 0)
    # The cues lift the gap where the car is seen and lower the one where it is not, each by
    # the log ratio the sequence's own boxes teach.
    before = flags["score"].to_numpy()
    assert (scores["seen"] > before).all() and (scores["hidden"] < before).all()


def test_ends_in_view_counts_the_stretch_ends_no_edge_sequence_end_or_ignore_region_explains():
    gt = pd.concat([track(i, range(1, 61), 50 + 100 * i, 50) for i in (1, 2, 3)])
    whole_sequence = track(90, range(1, 61), 400, 300)
    mid_view = track(91, range(20, 41), 600, 300)
    from_the_edge = track(92, range(20, 41), 0, 400)          # enters at the left edge
    into_ignore = track(93, range(20, 41), 200, 400)          # goes on into an ignore region
    into_ignore = pd.concat([into_ignore, track(93, range(41, 51), 221, 400)])
    ignore = pd.DataFrame({"frame": np.arange(41, 51), "id": 1, "left": 210.0, "top": 390.0,
                           "width": 100.0, "height": 60.0})
    proposals = pd.concat([as_proposal(t, t["id"].iloc[0])
                           for t in (whole_sequence, mid_view, from_the_edge, into_ignore)],
                          ignore_index=True)
    flags = find_missing(gt, proposals, ignore, RulesConfig(min_missing_score=0.0))
    ends = {int(row.proposal_id): json.loads(row.evidence)["ends_in_view"]
            for row in flags.groupby("proposal_id").head(1).itertuples()}
    assert ends == {90: 0.0, 91: 1.0, 92: 0.5, 93: 0.5}


def test_a_still_stretch_is_marked_unlike_the_annotated_only_where_they_move():
    from uavdt_refine.proposals import scene_motion_from_steps

    still_camera = scene_motion_from_steps(np.ones(62), np.zeros(62))
    still = track(90, range(1, 61), 400, 300, vx=0.0)
    proposals = as_proposal(still, 90)
    unlike = {}
    for name, speed in (("moving", 2.0), ("parked", 0.0)):
        gt = pd.concat([track(i, range(1, 61), 50 + 100 * i, 50, vx=speed) for i in (1, 2, 3)])
        flags = find_missing(gt, proposals, None, RulesConfig(min_missing_score=0.0),
                             scene=still_camera)
        unlike[name] = json.loads(flags["evidence"].iloc[0])["static_unlike_annotated"]
    assert unlike == {"moving": pytest.approx(1.0), "parked": pytest.approx(0.0)}
