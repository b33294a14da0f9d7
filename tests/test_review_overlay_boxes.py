"""How GT boxes of a frame are drawn in the review app, given review edits and drift flags."""

from __future__ import annotations

import pandas as pd

from uavdt_refine.review.app import gt_overlay_boxes


def _rows() -> pd.DataFrame:
    return pd.DataFrame({"id": [1, 2, 3, 4], "left": [10.0, 50, 90, 130], "top": 20.0,
                         "width": 30.0, "height": 20.0})


def test_gt_boxes_show_review_edits_and_the_box_a_drift_flag_moves():
    edits = [{"action": "delete", "payload": {"id": 1}},
             {"action": "modify", "payload": {"id": 2, "left": 55.0, "new_id": 7}},
             {"action": "add", "payload": {"left": 200.0, "top": 5.0, "width": 10.0,
                                           "height": 8.0, "id": 9}}]
    boxes = gt_overlay_boxes(_rows(), edits, drifted={3})
    styles = {box.label: box.style for box in boxes}
    assert styles == {"1 deleted": "gt_deleted", "2->7": "gt_modified", "3 (drift)": "gt_drifted",
                      "4": "gt", "+9": "gt_added"}
    moved = next(box for box in boxes if box.label == "2->7")
    assert moved.left == 55.0 and moved.top == 20.0
    # Without a drift flag (or once it is rejected, which the caller leaves out) box 3 is plain.
    plain = gt_overlay_boxes(_rows(), [], drifted=set())
    assert [box.style for box in plain] == ["gt"] * 4
