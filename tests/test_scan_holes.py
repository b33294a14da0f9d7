"""Holes in a GT track that the frames show the object in (uavdt_refine.rules.holes)."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from scenes import CAR, FRAMES, camera_pan, car_at, car_scene, render_car

from uavdt_refine.rules import FLAG_ROW_COLUMNS, RulesConfig
from uavdt_refine.rules.holes import find_visible_holes, gt_holes

HOLE = range(15, 18)


def car_track(frames, pan: float = 0.0) -> pd.DataFrame:
    """The GT track of the rendered car (id 1) in ``frames``."""
    rows = [{"frame": f, "id": 1, "left": car_at(f)[0] - camera_pan(f, pan), "top": car_at(f)[1],
             "width": float(CAR[0]), "height": float(CAR[1])} for f in frames]
    return pd.DataFrame(rows)


def in_colour(frames):
    """The scan reads frames in colour (BGR) for the appearance cues."""
    return lambda frame: cv2.cvtColor(frames(frame), cv2.COLOR_GRAY2BGR)


def no_flags() -> pd.DataFrame:
    return pd.DataFrame({column: [] for column in FLAG_ROW_COLUMNS})


def annotated_frames(hole: range) -> list[int]:
    return [f for f in range(5, 36) if f not in hole]


def test_gt_holes_lists_the_short_holes_of_each_track():
    gt = pd.concat([car_track([1, 2, 5, 6, 30]), car_track([3, 4]).assign(id=2)])
    holes = gt_holes(gt, max_frames=5)
    assert holes[["id", "before", "after"]].values.tolist() == [[1, 2, 5]]


def test_a_hole_the_car_stays_visible_in_is_a_gap_placed_on_the_car():
    gt = car_track(annotated_frames(HOLE))
    flags = find_visible_holes(gt, no_flags(), render_car(range(0, FRAMES + 1)), car_scene())
    assert flags["frame"].tolist() == list(HOLE)
    assert set(flags["kind"]) == {"gap"} and set(flags["gt_id"]) == {1}
    assert flags["group"].nunique() == 1
    for row in flags.itertuples():
        x, y = car_at(row.frame)
        assert abs(row.left - x) <= 1 and abs(row.top - y) <= 1
    assert flags["score"].between(0, 1).all()


def test_a_followed_hole_after_a_box_annotated_as_largely_occluded_scores_lower():
    gt = car_track(annotated_frames(HOLE))
    frames, scene = render_car(range(0, FRAMES + 1)), car_scene()
    clear = find_visible_holes(gt, no_flags(), frames, scene,
                               attributes=gt.assign(occlusion=1, out_of_view=1))
    attributes = gt.assign(occlusion=np.where(gt["frame"] == HOLE.stop, 2, 1), out_of_view=1)
    hidden = find_visible_holes(gt, no_flags(), frames, scene, attributes=attributes)
    assert hidden["frame"].tolist() == clear["frame"].tolist() == list(HOLE)
    assert (hidden["score"] < clear["score"]).all()
    assert hidden["evidence"].str.contains('"hidden_border":true').all()


def test_a_hole_where_the_car_is_hidden_is_left_alone():
    hidden = set(range(0, FRAMES + 1)) - set(HOLE)
    gt = car_track(annotated_frames(HOLE))
    assert len(find_visible_holes(gt, no_flags(), render_car(hidden), car_scene())) == 0


def test_the_hole_is_followed_through_a_camera_pan():
    hole = range(27, 31)
    gt = car_track(annotated_frames(hole), pan=4.0)
    flags = find_visible_holes(gt, no_flags(), render_car(range(0, FRAMES + 1), pan=4.0),
                               car_scene(pan=4.0))
    assert flags["frame"].tolist() == list(hole)
    for row in flags.itertuples():
        assert abs(row.left - (car_at(row.frame)[0] - camera_pan(row.frame, 4.0))) <= 1


@pytest.mark.parametrize("already", ["same track", "same place"])
def test_a_hole_a_flag_already_holds_is_not_flagged_again(already):
    gt = car_track(annotated_frames(HOLE))
    existing = car_track(HOLE).assign(kind="gap", gt_id=1 if already == "same track" else -1,
                                      proposal_id=7, group=0, score=0.9, category=1,
                                      evidence="{}")
    flags = find_visible_holes(gt, existing[list(FLAG_ROW_COLUMNS)],
                               render_car(range(0, FRAMES + 1)), car_scene())
    assert len(flags) == 0


def test_holes_longer_than_the_setting_and_in_ignore_regions_are_left_alone():
    gt = car_track(annotated_frames(HOLE))
    frames, scene = render_car(range(0, FRAMES + 1)), car_scene()
    short = RulesConfig(hole_max_frames=len(HOLE) - 1)
    assert len(find_visible_holes(gt, no_flags(), frames, scene, short)) == 0
    ignore = pd.DataFrame({"frame": np.array(HOLE), "id": 1, "left": 0.0, "top": 0.0,
                           "width": 320.0, "height": 240.0})
    assert len(find_visible_holes(gt, no_flags(), frames, scene, ignore=ignore)) == 0


def test_a_gap_box_off_the_car_is_moved_onto_it_where_the_tracks_patch_is_found():
    from uavdt_refine.rules import add_appearance_evidence

    gt = car_track(annotated_frames(HOLE))
    off = car_track(HOLE).assign(left=lambda t: t["left"] + 3, top=lambda t: t["top"] - 2)
    flags = off.assign(kind="gap", gt_id=1, proposal_id=7, group=0, score=0.6, category=1,
                       evidence="{}")[list(FLAG_ROW_COLUMNS)]
    placed = add_appearance_evidence(flags, gt, in_colour(render_car(range(0, FRAMES + 1))))
    for row in placed.itertuples():
        x, y = car_at(row.frame)
        assert abs(row.left - x) <= 1 and abs(row.top - y) <= 1
        assert '"placed_by_template":true' in row.evidence
    hidden = set(range(0, FRAMES + 1)) - set(HOLE)
    kept = add_appearance_evidence(flags, gt, in_colour(render_car(hidden)))
    assert np.allclose(kept[["left", "top"]].to_numpy(), flags[["left", "top"]].to_numpy())
