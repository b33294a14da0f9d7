"""The duplicate rule: a GT track annotated on top of another track's object at one of its ends
is flagged there (the side the detections fit worse frame by frame, as this detector fits the
boxes annotated once; a handover split between the starting and the ending track); vehicles
crossing mid-track, vehicles the detector sees apart, stretches cut by the sequence and
one-frame touches are not. On the real UAVDT GT it finds the tracks doubled at the seams of
the annotation work."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scenes import track

from uavdt_refine.formats import read_gt
from uavdt_refine.proposals import empty_proposals
from uavdt_refine.rules import (
    BoxPairs,
    RulesConfig,
    find_discrepancies,
    owned_overlap,
    sole_detected,
)
from uavdt_refine.rules.duplicates import (
    FIT_BINS,
    double_posterior,
    doubled_stretches,
    find_duplicates,
    fit_log_density,
)

BOX = ["left", "top", "width", "height"]


def sorted_gt(*tracks: pd.DataFrame) -> pd.DataFrame:
    return pd.concat(tracks, ignore_index=True).sort_values(
        ["id", "frame"], kind="stable", ignore_index=True)


def frame_span(first: int = 1, last: int = 100) -> pd.DataFrame:
    """A far-away track over the whole sequence, so that its first and last frames are known."""
    return track(9, range(first, last + 1), 900.0, 400.0, vx=0.0)


def detections_on(table: pd.DataFrame, shift: float = 0.0) -> pd.DataFrame:
    out = table[["frame", *BOX]].copy()
    out["left"] += shift
    out["score"], out["category"] = 0.8, 1
    return out.reset_index(drop=True)


def with_detections(gt: pd.DataFrame, detections: pd.DataFrame,
                    config: RulesConfig | None = None) -> pd.DataFrame:
    """The duplicate candidates of ``gt`` as a scan finds them with ``detections``."""
    pairs = BoxPairs.of(gt, detections)
    return find_duplicates(gt, config or RulesConfig(), owned_overlap(gt, detections, pairs=pairs),
                           pairs)


def flagged(flags: pd.DataFrame, floor: float = 0.5) -> dict[int, list[int]]:
    """The boxes likelier doubles than not (the default floor), per GT id."""
    flags = flags[flags["score"] >= floor]
    return {int(i): sorted(part["frame"].tolist()) for i, part in flags.groupby("gt_id")}


def test_a_handover_flags_the_side_its_detections_fit_worse():
    # Car 1 is annotated over frames 1-60; a new track, 2, is begun on it at frame 41, a few
    # pixels off, and goes on to frame 100: frames 41-60 hold the car twice.
    old = track(1, range(1, 61), 100.0, 100.0, vx=2.0)
    new = track(2, range(41, 101), 100.0 + 2.0 * 40 + 4.0, 100.0, vx=2.0)
    gt = sorted_gt(old, new, frame_span())
    car = pd.concat([old, new[new["frame"] > 60]], ignore_index=True)
    flags = with_detections(gt, detections_on(car))
    assert flagged(flags) == {2: list(range(41, 61))}
    chosen = flags[flags["gt_id"] == 2]
    evidence = json.loads(chosen["evidence"].iloc[0])
    assert evidence["twin_id"] == 1 and evidence["stretch_frames"] == 20
    assert evidence["detection_iou"] < evidence["twin_detection_iou"]
    assert evidence["one_object"] > 0.95  # the detector never sees two objects there
    # Every box of track 2 there fits the detections as the once-annotated boxes never do:
    # track 2 is the double for all but certain, as sure as the stretch is one object.
    assert chosen["score"].to_numpy() == pytest.approx(evidence["one_object"], abs=1e-3)
    assert flags[flags["gt_id"] == 1]["score"].max() < 0.01
    assert flags.groupby("gt_id")["group"].nunique().tolist() == [1, 1]

    # Detections that fit the new track instead make the old track's end the duplicate.
    detections = detections_on(pd.concat([old[old["frame"] <= 40], new], ignore_index=True))
    assert flagged(with_detections(gt, detections)) == {1: list(range(41, 61))}
    # Without detections the ends alone speak: the first half is the new track's early start,
    # the second the old one's over-long end.
    assert flagged(find_duplicates(gt, RulesConfig())) == {2: list(range(41, 51)),
                                                           1: list(range(51, 61))}


def test_an_early_start_meeting_an_over_long_end_is_split_where_the_detections_change_sides():
    # One car moves 0.5 px a frame. Track 1 annotates it until frame 50, then holds its box for
    # ten more frames; track 2 annotates it from frame 51 on, but was begun ten frames early
    # with the box of frame 51. Frames 41-60 hold it twice: 41-50 track 2's early start, 51-60
    # track 1's over-long end.
    car = track(0, range(1, 101), 100.0, 100.0, vx=0.5)
    old = car[car["frame"] <= 60].assign(id=1)
    old.loc[old["frame"] > 50, BOX] = car.loc[car["frame"] == 50, BOX].to_numpy()
    new = car[car["frame"] >= 41].assign(id=2)
    new.loc[new["frame"] < 51, BOX] = car.loc[car["frame"] == 51, BOX].to_numpy()
    gt = sorted_gt(old, new, frame_span())
    flags = with_detections(gt, detections_on(car))
    assert flagged(flags) == {2: list(range(41, 51)), 1: list(range(51, 61))}
    assert flags.groupby("gt_id")["group"].nunique().tolist() == [1, 1]


def test_the_split_posterior_sums_the_explanations_the_track_ends_allow():
    # A stretch only track a's end reaches is all a's, whatever the detections say.
    assert double_posterior(np.full(5, 3.0), False, True, False, False).tolist() == [0.0] * 5
    # No end reached: no explanation.
    assert np.isnan(double_posterior(np.zeros(3), False, False, False, False)).all()
    # b starts in the stretch and a ends there: without evidence the three explanations of two
    # frames (all a, all b, b then a) are even.
    assert double_posterior(np.zeros(2), False, True, True, False) == pytest.approx(
        [2 / 3, 1 / 3])
    # The detections move the split: strong odds for b in the first three frames, for a after.
    posterior = double_posterior(np.r_[np.full(3, 4.0), np.full(3, -4.0)], False, True, True,
                                 False)
    assert (posterior[:3] > 0.99).all() and (posterior[3:] < 0.01).all()


def test_the_fit_density_is_learnt_from_the_boxes_annotated_once():
    fit = np.r_[np.full(90, 0.85), np.full(10, 0.55), np.zeros(50)]  # 50 undetected boxes
    density = np.exp(fit_log_density(fit))
    assert density.mean() == pytest.approx(1.0)  # a density over [0, 1]
    assert density[int(0.85 * FIT_BINS)] == pytest.approx(91 / 120 * FIT_BINS)
    assert density[int(0.55 * FIT_BINS)] == pytest.approx(11 / 120 * FIT_BINS)
    assert density[0] == pytest.approx(1 / 120 * FIT_BINS)  # the misses do not count


def test_an_end_drawn_onto_a_neighbour_is_flagged_on_the_track_it_ends():
    # Car 3 drives on through frames 1-100; track 4 should end at frame 50, but its last ten
    # boxes were dragged onto car 3, which is in the middle of its own track there.
    neighbour = track(3, range(1, 101), 100.0, 200.0, vx=2.0)
    late = track(4, range(1, 61), 160.0, 240.0, vx=1.0)
    on_neighbour = neighbour[neighbour["frame"].between(51, 60)]
    late.loc[late["frame"] > 50, BOX] = on_neighbour[BOX].to_numpy() + [1.0, 1.0, 0.0, 0.0]
    gt = sorted_gt(neighbour, late, frame_span())
    flags = find_duplicates(gt, RulesConfig())
    assert flagged(flags) == {4: list(range(51, 61))}
    assert (flags["gt_id"] == 4).all()  # the neighbour, mid-track, is never the double


def test_two_cars_the_detector_sees_apart_are_not_one_object_annotated_twice():
    # Track 12's last ten boxes lie over car 11's (IoU 0.58): by the boxes alone an end drawn
    # onto a neighbour, one object annotated twice.
    lead = track(11, range(1, 101), 100.0, 100.0, vx=2.0)
    parked = track(12, range(1, 61), 300.0, 100.0, vx=0.0)
    parked.loc[parked["frame"] > 50, "left"] = lead.loc[lead["frame"].between(51, 60),
                                                        "left"].to_numpy() + 8.0
    gt = sorted_gt(lead, parked, frame_span())
    twice = flagged(find_duplicates(gt, RulesConfig()))
    assert twice == {12: list(range(51, 61))}

    def one_object(flags: pd.DataFrame) -> float:
        return json.loads(flags["evidence"].iloc[0])["one_object"]

    # The detector sees both cars (each box is the best of a detection of its own) in three of
    # the ten frames, where it sees each of the cars annotated once in about half of their
    # frames and never draws two detections on one: two objects, left alone.
    both = with_detections(gt, detections_on(pd.concat(
        [lead, parked[parked["frame"] <= 53]], ignore_index=True)))
    assert flagged(both) == {} and one_object(both) < 0.01
    # When it sees one object only, as it would one object annotated twice, the end is flagged.
    alone = with_detections(gt, detections_on(lead))
    assert flagged(alone) == twice and one_object(alone) > 0.5
    # A detector that often draws two detections on one object says less by seeing two.
    doubled = detections_on(pd.concat([lead, parked[parked["frame"] <= 53]], ignore_index=True))
    doubled = pd.concat([doubled, detections_on(lead[lead["frame"] <= 50], shift=3.0)],
                        ignore_index=True)
    assert one_object(with_detections(gt, doubled)) > one_object(both)


def test_a_detection_is_the_sole_detection_of_the_gt_box_it_overlaps_most():
    gt = sorted_gt(track(1, [5], 100.0, 100.0), track(2, [5], 104.0, 100.0),
                   track(3, [5], 300.0, 100.0))
    # One detection between boxes 1 and 2 (nearer 2), one on box 3 but off by half its width.
    detections = pd.DataFrame({"frame": [5, 5], "left": [103.0, 315.0], "top": 100.0,
                               "width": 30.0, "height": 20.0})
    assert sole_detected(BoxPairs.of(gt, detections), 0.5).tolist() == [False, True, False]
    assert sole_detected(BoxPairs.of(gt, detections), 0.3).tolist() == [False, True, True]


def test_crossings_sequence_cuts_and_short_touches_are_not_duplicates():
    config = RulesConfig()
    # Two vehicles overlapping for ten frames in the middle of both of their tracks.
    a = track(1, range(1, 101), 100.0, 100.0, vx=2.0)
    b = track(2, range(1, 101), 300.0, 102.0, vx=-2.0)
    gt = sorted_gt(a, b, frame_span())
    overlap = find_duplicates(gt, RulesConfig(duplicate_iou=0.0))
    assert len(overlap) == 0  # even with any overlap counting, no track end is reached
    # Two tracks that overlap from the sequence's first frame and part later: the sequence, not
    # the annotator, cut them there.
    c = track(5, range(1, 101), 500.0, 100.0, vx=0.0)
    d = track(6, range(1, 101), 502.0, 100.0, vx=1.0)
    assert len(find_duplicates(sorted_gt(c, d, frame_span()), config)) == 0
    # Two frames of a handover are under duplicate_min_frames (3).
    old = track(7, range(1, 52), 100.0, 300.0, vx=2.0)
    new = track(8, range(50, 101), 100.0 + 2.0 * 49, 300.0, vx=2.0)
    gt = sorted_gt(old, new, frame_span())
    assert len(find_duplicates(gt, config)) == 0
    # At two frames, either track may be the double: b's early start, a's over-long end, or
    # the first frame one and the second the other (without detections: even).
    assert flagged(find_duplicates(gt, RulesConfig(duplicate_min_frames=2))) == {
        7: [51], 8: [50]}
    with pytest.raises(ValueError, match="duplicate_min_frames"):
        RulesConfig(duplicate_min_frames=-1)


def test_duplicates_join_the_other_flags_once_per_box():
    old = track(1, range(1, 61), 100.0, 100.0, vx=2.0)
    new = track(2, range(41, 101), 100.0 + 2.0 * 40 + 4.0, 100.0, vx=2.0)
    gt = sorted_gt(old, new, frame_span())
    car = pd.concat([old, new[new["frame"] > 60]], ignore_index=True)
    detections = pd.concat([detections_on(car), detections_on(frame_span())],
                           ignore_index=True)
    proposals = empty_proposals()
    flags = find_discrepancies(gt, detections, proposals)
    duplicate = flags[flags["kind"] == "duplicate"]
    assert flagged(duplicate) == {2: list(range(41, 61))}
    assert not flags[["frame", "gt_id"]].duplicated().any()
    assert (flags["group"].diff().fillna(0) >= 0).all()
    off = find_discrepancies(gt, detections, proposals, config=RulesConfig(duplicate_min_frames=0))
    assert (off["kind"] != "duplicate").all()


@pytest.mark.realdata
def test_the_real_uavdt_gt_doubles_tracks_at_the_seams_of_its_annotation(shared_gt_dir):
    table = pd.concat([doubled_stretches(read_gt(path, "gt")).assign(sequence=path.name[:5])
                       for path in sorted(shared_gt_dir.glob("*_gt.txt"))], ignore_index=True)
    groups = set(zip(table["sequence"], table["id"], table["boxes"], table["first"],
                     table["twin_id"], strict=True))
    # Track 25 of M0403 doubles track 71 over all of its 322 frames.
    assert ("M0403", 25, 322, 1, 71) in groups
    # Most stretches start in the first 22 frames of a 300-frame block (301, 601, ...).
    seam = ((table["first"] - 1) % 300 < 22) & (table["first"] > 1)
    assert len(table) >= 40 and seam.mean() >= 0.8


def test_check_lists_the_stretches_annotated_twice_with_their_lines(tmp_path):
    from typer.testing import CliRunner

    from uavdt_refine.cli import app
    from uavdt_refine.formats import write_gt

    # A handover at frames 41-60; the file lists the far track first, then 2, then 1.
    old = track(1, range(1, 61), 100.0, 100.0, vx=2.0)
    new = track(2, range(41, 111), 100.0 + 2.0 * 40 + 4.0, 100.0, vx=2.0)
    gt = pd.concat([frame_span(1, 120), new, old], ignore_index=True).assign(
        flag=1, flag2=1, flag3=-1)
    folder = tmp_path / "GT"
    folder.mkdir()
    write_gt(gt, folder / "M0101_gt.txt", "gt")
    result = CliRunner().invoke(app, ["check", str(tmp_path)])
    assert result.exit_code == 0, result.output
    # Without detections the ends say which track is the double: the first half of the
    # handover is the new track's early start, the rest the old track's over-long end.
    lines = [text for text in result.output.splitlines() if text.startswith("annotated twice")]
    assert len(lines) == 2
    assert lines[0].endswith("M0101_gt.txt:121: id 2 frames 41-50 (10 boxes) on the object "
                             "of id 1 (mean IoU 0.76)")
    first = 120 + 70 + 51  # the line of track 1's box in frame 51
    assert lines[1].endswith(f"M0101_gt.txt:{first}: id 1 frames 51-60 (10 boxes) on the "
                             "object of id 2 (mean IoU 0.76)")
    assert "2 stretches (20 boxes) of one object annotated twice" in result.output


def test_the_review_caption_names_the_track_a_duplicate_doubles():
    from uavdt_refine.review.app import describe_flag

    flag = pd.Series({"flag_id": 7, "kind": "duplicate", "score": 0.834, "group": 3,
                      "gt_id": 31, "evidence": json.dumps({"twin_id": 21, "twin_iou": 0.85})})
    assert describe_flag(flag, "undecided") == (
        "flag 7: duplicate, score 0.83, group 3, GT id 31 (the object of GT id 21, annotated "
        "twice), undecided")
    other = flag.copy()
    other["kind"] = "out_of_span"
    assert describe_flag(other, "accept") == ("flag 7: out_of_span, score 0.83, group 3, "
                                              "GT id 31, accepted")


def test_the_report_names_the_track_a_duplicate_doubles():
    from uavdt_refine.report import group_table

    old = track(1, range(1, 61), 100.0, 100.0, vx=2.0)
    new = track(2, range(41, 101), 100.0 + 2.0 * 40 + 4.0, 100.0, vx=2.0)
    flags = find_duplicates(sorted_gt(old, new, frame_span()), RulesConfig()).assign(
        sequence="M0101")
    flags = pd.concat([flags, flags.iloc[:2].assign(kind="out_of_span", group=7)],
                      ignore_index=True)
    table = group_table(flags).set_index("group")
    assert table.loc[0, "twin_id"] == 2 and table.loc[7, "twin_id"] == -1
