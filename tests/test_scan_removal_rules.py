"""The out-of-span and spurious rules on hand-built tables: which GT boxes no detection or
proposal supports, and how sure the rule is."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
from scenes import as_detections, track

from uavdt_refine.rules import (
    RulesConfig,
    below_annotated_out_of_view,
    find_removals,
)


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


def test_an_over_long_start_drawn_onto_a_neighbour_takes_its_detections_only_as_a_twin():
    # Track 3 is real from frame 41; its over-long start (frames 1-40) was drawn onto track 7,
    # a vehicle annotated there, shifted by a few pixels (IoU about 0.7 with it): as twins the
    # two boxes share track 7's detections, which keep the start supported; without twins
    # those detections are track 7's alone and the run reaches back to frame 1.
    real = track(3, range(41, 101), 140, 100)
    early = track(3, range(1, 41), 104, 100)
    neighbour = track(7, range(1, 41), 100, 100)
    gt = pd.concat([early, real, neighbour], ignore_index=True)
    detections = as_detections(pd.concat([real, neighbour], ignore_index=True))
    none = pd.DataFrame(columns=["frame"] + list("ab"))
    twins = find_removals(gt, detections, none, RulesConfig(min_removal_score=0.0))
    assert 3 not in set(twins["gt_id"])
    alone = find_removals(gt, detections, none,
                          RulesConfig(min_removal_score=0.0, removal_twin_support=False))
    assert list(alone.loc[alone["gt_id"] == 3, "frame"]) == list(range(1, 41))
    assert 7 not in set(alone["gt_id"])
