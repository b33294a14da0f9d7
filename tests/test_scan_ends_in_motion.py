"""Proposal ends near the image edge: the ``ends_in_view`` of proposal stretches judged at
their velocities (:func:`stretch_ends_in_view`)."""

import numpy as np
import pandas as pd

from uavdt_refine.rules.config import RulesConfig
from uavdt_refine.rules.features import stretch_ends_in_view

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


def boxes_of(frame: pd.DataFrame) -> np.ndarray:
    return frame[["left", "top", "width", "height"]].to_numpy(np.float64)


def stretch_ends(proposals: pd.DataFrame, in_motion: bool) -> np.ndarray:
    proposals = proposals.sort_values(["track_id", "frame"], ignore_index=True)
    track = proposals["track_id"].to_numpy(np.int64)
    rows = np.arange(len(proposals))
    _, run = np.unique(track, return_inverse=True)
    gt = pd.DataFrame({"frame": [1, FRAMES]})
    return stretch_ends_in_view(run, rows, proposals["frame"].to_numpy(np.int64), track,
                                boxes_of(proposals), gt, CONFIG, in_motion)


def test_a_fast_stretch_begun_just_inside_the_edge_came_in_there():
    frames = np.arange(30, 61)
    fast = (1, frames, moving_boxes(frames, 9.0, 14.0))
    still = (2, frames, moving_boxes(frames, 9.0, 0.0, y=300.0))
    proposals = table([fast, still], "track_id")
    # Judged where they are, both begin and end clear of the edges, in mid-view.
    assert list(stretch_ends(proposals, False)) == [1.0, 1.0]
    # A frame earlier the fast one was cut by the edge: its start explains itself. The still
    # one has been there all along.
    assert list(stretch_ends(proposals, True)) == [0.5, 1.0]


def test_a_start_further_from_the_edge_than_its_motion_carries_stays_in_mid_view():
    frames = np.arange(30, 61)
    # 30 px inside the left edge at 6 px/frame: 3 frames back it is still clear of the margin.
    proposals = table([(1, frames, moving_boxes(frames, 30.0, 6.0))], "track_id")
    assert stretch_ends(proposals, True)[0] == 1.0
    faster = table([(1, frames, moving_boxes(frames, 30.0, 10.0))], "track_id")
    assert stretch_ends(faster, True)[0] == 0.5


def test_an_end_near_the_sequence_bounds_explains_itself_either_way():
    frames = np.arange(2, 40)
    still = table([(1, frames, moving_boxes(frames, 300.0, 0.0))], "track_id")
    assert stretch_ends(still, False)[0] == 0.5
    assert stretch_ends(still, True)[0] == 0.5
