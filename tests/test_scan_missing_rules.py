"""The missing and gap rules on hand-built tables: what they flag, where, with which box, and how
the evidence moves the score."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from scenes import as_detections, as_proposal, empty_detections, jittered, track

from uavdt_refine.rules import (
    RulesConfig,
    find_discrepancies,
    find_missing,
)
from uavdt_refine.rules.holes import hidden_border_logit
from uavdt_refine.rules.missing import learnt_border_share, missing_candidates
from uavdt_refine.rules.support import displaced_boxes, stray_support_rate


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


def test_boxes_annotated_elsewhere_are_not_missing():
    # SEQ_gt.txt leaves partly out-of-view boxes out on purpose; the whole file has them.
    gt = track(1, range(1, 61), 50, 50)
    whole_only = track(2, range(1, 61), 400, 300)
    proposals = pd.concat([as_proposal(gt, 1), as_proposal(whole_only, 2)], ignore_index=True)
    config = RulesConfig(min_missing_score=0.0)
    assert set(find_missing(gt, proposals, None, config)["proposal_id"]) == {2}
    assert len(find_missing(gt, proposals, None, config, also_annotated=whole_only)) == 0


def test_a_sequence_with_empty_ground_truth_flags_every_proposal_as_missing():
    gt = track(1, range(1, 3), 50, 50).iloc[:0]
    proposals = as_proposal(track(2, range(1, 41), 300, 300), 1)
    flags = find_discrepancies(gt, as_detections(track(2, range(1, 41), 300, 300)), proposals,
                               config=RulesConfig(min_missing_score=0.0))
    assert len(flags) == 40 and set(flags["kind"]) == {"missing"}


def test_an_extension_leaving_through_the_image_edge_scores_lower_at_the_edge():
    # The proposal follows the object out of the left edge after its GT track stops: the
    # annotation stops there, so its boxes at the edge get the border factor (a lower score,
    # under the default floor, not a silent drop); mostly outside the image they are no
    # candidates at all.
    # Left edge at frame 41: 5 px, then 0, -5, -10 (a third outside), then mostly outside.
    full = track(4, range(1, 51), 205, 200, vx=-5.0)
    gt = full[full["frame"] <= 40]
    flags, scorer = missing_candidates(gt, as_proposal(full, 1), None,
                                       RulesConfig(min_missing_score=0.0))
    assert list(flags["frame"]) == [41, 42, 43, 44]
    score = flags.set_index("frame")["score"]
    # Learnt from the sequence: none of the 3 followed rows at the edge is annotated, 40 of
    # the 41 inside are.
    share = (0.5 / 4) / (40.5 / 42)
    assert scorer["border_box_share"] == pytest.approx(share, abs=1e-4)
    assert np.allclose(score[[42, 43, 44]], score[41] * share, rtol=1e-3)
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


def test_where_the_annotation_holds_its_objects_at_the_edge_the_border_factor_is_near_one():
    # Five annotated cars leave through the left edge and the annotation holds their boxes
    # there while half of the box is in view; a sixth track's annotation stops 10 frames
    # early, at the edge: its boxes there are likely forgotten too, and score nearly as its
    # box inside.
    leaving = [track(ident, range(1, 51), 190 + 2 * ident, 40 + 70 * ident, vx=-5.0)
               for ident in range(1, 6)]
    gt = pd.concat([table[table["left"] > -15] for table in leaving], ignore_index=True)
    last = track(6, range(1, 51), 205, 480, vx=-5.0)
    proposals = pd.concat([as_proposal(table, ident) for ident, table in
                           enumerate([*leaving, last], start=1)], ignore_index=True)
    flags, scorer = missing_candidates(pd.concat([gt, last[last["frame"] <= 40]],
                                                 ignore_index=True), proposals, None,
                                       RulesConfig(min_missing_score=0.0))
    assert scorer["border_box_share"] > 0.7
    score = flags[flags["proposal_id"] == 6].set_index("frame")["score"]
    assert list(score.index) == [41, 42, 43, 44]
    assert np.allclose(score[[42, 43, 44]], score[41] * scorer["border_box_share"], rtol=1e-3)


def test_the_border_factor_is_the_annotated_share_at_the_edge_over_the_share_inside():
    edge = np.array([True] * 10 + [False] * 30)
    annotated = np.r_[np.ones(6, bool), np.zeros(4, bool), np.ones(27, bool), np.zeros(3, bool)]
    followed = ~annotated
    assert learnt_border_share(edge, annotated, followed) == pytest.approx(
        (6.5 / 11) / (27.5 / 31))
    # Rows that follow no annotated object do not count; the factor never exceeds 1.
    assert learnt_border_share(edge, annotated, np.zeros(40, bool)) == pytest.approx(
        (6.5 / 7) / (27.5 / 28))
    assert learnt_border_share(~edge, annotated, followed) == 1.0
