"""The image cues of the rules on painted frames: removal boxes judged by how they look, the
surroundings, the crop-pair and template cues, gaps whose patch is seen."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scenes import as_detections, as_proposal, track

from uavdt_refine.rules import (
    RulesConfig,
    add_appearance_evidence,
    crop_pair_similarities,
    find_missing,
    find_removals,
    surroundings_similarity,
)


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


def test_crop_pairs_sharing_their_crops_get_the_cues_of_each_pair_alone():
    # Crops are measured once and a pair of the same two crops is matched once: every row of a
    # table with repeated and shared crops has the cues it has on its own, in any order.
    rng = np.random.default_rng(6)
    frames = {f: rng.integers(0, 256, size=(120, 200, 3), dtype=np.uint8) for f in (1, 2, 3)}
    frames[2][52:64, 93:109] = frames[1][30:42, 40:56]
    pairs = pd.DataFrame({"frame": [2, 3, 2, 2, 3], "left": [90, 60, 90, 10, 60],
                          "top": [50, 40, 50, 10, 40], "width": [16, 20, 16, 16, 20],
                          "height": [12, 14, 12, 12, 14], "ref_frame": [1, 1, 1, 1, 2],
                          "ref_left": [40, 40, 40, 40, 90], "ref_top": [30, 30, 30, 30, 50],
                          "ref_width": [16, 16, 16, 16, 16], "ref_height": [12, 12, 12, 12, 12]})
    together = crop_pair_similarities(pairs, frames.get)
    for k in range(len(pairs)):
        alone = crop_pair_similarities(pairs.iloc[[k]].reset_index(drop=True), frames.get)
        for name in together._fields:
            np.testing.assert_array_equal(getattr(together, name)[k], getattr(alone, name)[0])
    reversed_order = crop_pair_similarities(pairs.iloc[::-1].reset_index(drop=True), frames.get)
    np.testing.assert_array_equal(reversed_order.template[::-1], together.template)
    assert together.template[0] == together.template[2] == pytest.approx(1.0, abs=1e-4)


def test_surroundings_with_the_boxes_own_histograms_given_equal_those_measured_alone():
    from sftrack.appearance import colour_histograms

    image = _painted_frames({1}, (400, 200, 30, 20))(1)
    boxes = np.array([[400.0, 200, 30, 20], [600.0, 300, 30, 20], [0.0, 0, 30, 20],
                      [2000.0, 0, 30, 20]])
    np.testing.assert_array_equal(
        surroundings_similarity(image, boxes, colour_histograms(image, boxes)),
        surroundings_similarity(image, boxes))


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
