"""Proposal ends near the image edge: the tracker's end lag learnt from the annotated objects
(:func:`tracker_end_lag`) and the ``ends_in_view`` of stretches judged with it
(:func:`stretch_ends_in_view`)."""

import numpy as np
import pandas as pd

from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import (
    TRACKER_END_LAG_SHARE,
    TrackerEndLag,
    stretch_ends_in_view,
    tracker_end_lag,
)

CONFIG = RulesConfig()
FRAMES = 100


def moving_boxes(frames: np.ndarray, start_x: float, speed: float, y: float = 200.0,
                 size: float = 12.0) -> np.ndarray:
    return np.column_stack([start_x + speed * (frames - frames[0]), np.full(len(frames), y),
                            np.full(len(frames), size), np.full(len(frames), size)])


def table(rows: list[tuple[int, np.ndarray, np.ndarray]], key: str) -> pd.DataFrame:
    """(id, frames, boxes) per track -> a GT or proposal table (``key``: its id column)."""
    parts = [pd.DataFrame({"frame": frames, key: ident, "left": boxes[:, 0],
                           "top": boxes[:, 1], "width": boxes[:, 2], "height": boxes[:, 3]})
             for ident, frames, boxes in rows]
    return pd.concat(parts, ignore_index=True).sort_values([key, "frame"], ignore_index=True)


def entering_scene(late_by: list[int]):
    """Cars entering at the left edge at frame 10 (one per lag), each followed by a proposal
    that begins ``late_by`` frames later and ends with it, and a parked car in mid-view
    throughout; and the GT track each proposal row is linked to."""
    parked = np.arange(1, FRAMES + 1)
    gt_rows = [(99, parked, moving_boxes(parked, 500.0, 0.0))]
    proposal_rows = [(99, parked, moving_boxes(parked, 500.0, 0.0))]
    for index, late in enumerate(late_by):
        frames = np.arange(10, 60)
        boxes = moving_boxes(frames, 0.0, 6.0, y=60.0 + 40 * index)
        gt_rows.append((index + 1, frames, boxes))
        proposal_rows.append((index + 1, frames[late:], boxes[late:]))
    gt = table(gt_rows, "id")
    proposals = table(proposal_rows, "track_id")
    attached = proposals["track_id"].to_numpy(np.int64)
    return gt, proposals, attached


def boxes_of(frame: pd.DataFrame) -> np.ndarray:
    return frame[["left", "top", "width", "height"]].to_numpy(np.float64)


def test_the_start_lag_is_the_share_of_edge_entering_objects_the_tracker_begins_within():
    late_by = [0, 2, 4, 6, 9]
    gt, proposals, attached = entering_scene(late_by)
    lag = tracker_end_lag(proposals["frame"].to_numpy(np.int64),
                          proposals["track_id"].to_numpy(np.int64), attached, gt, boxes_of(gt),
                          CONFIG)
    assert lag.start == np.quantile(late_by, TRACKER_END_LAG_SHARE)
    # The cars leave in mid-view, so no end lag is learnt.
    assert lag.end == 0.0


def test_no_lag_is_learnt_without_proposals_on_annotated_objects():
    gt, proposals, attached = entering_scene([3, 5])
    lag = tracker_end_lag(proposals["frame"].to_numpy(np.int64),
                          proposals["track_id"].to_numpy(np.int64), np.full(len(attached), -1),
                          gt, boxes_of(gt), CONFIG)
    assert lag == TrackerEndLag()


def stretch_ends(proposals: pd.DataFrame, lag: TrackerEndLag | None) -> np.ndarray:
    proposals = proposals.sort_values(["track_id", "frame"], ignore_index=True)
    track = proposals["track_id"].to_numpy(np.int64)
    rows = np.arange(len(proposals))
    _, run = np.unique(track, return_inverse=True)
    gt = pd.DataFrame({"frame": [1, FRAMES]})
    return stretch_ends_in_view(run, rows, proposals["frame"].to_numpy(np.int64), track,
                                boxes_of(proposals), gt, CONFIG, lag)


def test_a_fast_stretch_begun_just_inside_the_edge_came_in_there():
    frames = np.arange(30, 61)
    fast = (1, frames, moving_boxes(frames, 9.0, 14.0))
    still = (2, frames, moving_boxes(frames, 9.0, 0.0, y=300.0))
    proposals = table([fast, still], "track_id")
    # Judged where they are, both begin and end clear of the edges, in mid-view.
    assert list(stretch_ends(proposals, None)) == [1.0, 1.0]
    # A frame earlier the fast one was cut by the edge: its start explains itself. The still
    # one has been there all along.
    assert list(stretch_ends(proposals, TrackerEndLag())) == [0.5, 1.0]


def test_a_start_beyond_the_learnt_lag_of_the_edge_stays_in_mid_view():
    frames = np.arange(30, 61)
    # 60 px inside the left edge, moving right at 6 px/frame: 9 frames from its margin.
    proposals = table([(1, frames, moving_boxes(frames, 60.0, 6.0))], "track_id")
    assert stretch_ends(proposals, TrackerEndLag(start=4.0))[0] == 1.0
    assert stretch_ends(proposals, TrackerEndLag(start=9.0))[0] == 0.5


def test_the_lag_learnt_at_the_edges_leaves_the_sequence_bounds_alone():
    frames = np.arange(8, 40)
    still = table([(1, frames, moving_boxes(frames, 300.0, 0.0))], "track_id")
    assert stretch_ends(still, TrackerEndLag(start=5.0, end=70.0))[0] == 1.0
    frames = np.arange(2, 40)
    assert stretch_ends(table([(1, frames, moving_boxes(frames, 300.0, 0.0))], "track_id"),
                        TrackerEndLag())[0] == 0.5
