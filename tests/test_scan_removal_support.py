"""The removal rule's support likelihoods, measured in the sequence under review: how often a
box with no object behind it is supported (stray support, on GT boxes moved off their
objects) and how that weighs a supported box inside an over-long end."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scenes import track

from uavdt_refine.rules import RulesConfig, find_removals
from uavdt_refine.rules.support import displaced_boxes, stray_support_rate


def _detections(table: pd.DataFrame, score: float = 0.6) -> pd.DataFrame:
    out = table.drop(columns="id").copy()
    out["score"] = score
    out["category"] = 1
    return out


def _neighbours(frames: int) -> pd.DataFrame:
    return pd.concat([track(10 + i, range(1, frames + 1), 300 + 120 * i, 300)
                      for i in range(4)], ignore_index=True)


def _beside(table: pd.DataFrame, dx: float) -> pd.DataFrame:
    """False detections standing ``dx`` px right of every box of ``table`` (a busy ground)."""
    moved = table.copy()
    moved["left"] += dx
    return _detections(moved, score=0.4)


def test_probes_leave_their_objects_and_the_image_keeps_them():
    gt = _neighbours(40)
    config = RulesConfig()
    probes = displaced_boxes(gt, config)
    assert len(probes) == len(gt[::config.stray_sample_step])
    # Every probe lies two box sizes off a GT box of its frame, none on one.
    from uavdt_refine.rules import BoxPairs

    assert len(BoxPairs.of(probes, gt).a) == 0
    edge = track(1, range(1, 41), 5, 5)  # at the top left corner: half its probes leave
    assert len(displaced_boxes(edge, config)) < len(edge[::config.stray_sample_step])


def test_stray_support_is_measured_on_the_ground_beside_the_objects():
    gt = _neighbours(200).sort_values(["id", "frame"], ignore_index=True)
    clean = _detections(gt)
    config = RulesConfig()
    quiet, quiet_overall, probes = stray_support_rate(gt, clean, clean.iloc[:0], config)
    # False detections two box widths beside every vehicle: the probes moved that way meet them.
    busy = pd.concat([clean, _beside(gt, 60.0)], ignore_index=True)
    loud, loud_overall, _ = stray_support_rate(gt, busy, busy.iloc[:0], config)
    assert probes > 50
    assert quiet_overall < config.stray_support_prior
    assert loud_overall > quiet_overall + 0.1
    assert np.all(loud > quiet)


def _scattered(table: pd.DataFrame, share: float, seed: int = 0) -> pd.DataFrame:
    """False detections two box sizes off a random ``share`` of the boxes of ``table``, each in
    a random direction (a ground where stray detections are common but not persistent)."""
    rng = np.random.default_rng(seed)
    chosen = table[rng.random(len(table)) < share].copy()
    direction = rng.integers(0, 4, len(chosen))
    chosen["left"] += np.select([direction == 0, direction == 1], [-60.0, 60.0], 0.0)
    chosen["top"] += np.select([direction == 2, direction == 3], [-40.0, 40.0], 0.0)
    return _detections(chosen, score=0.4)


def _track_with_end(stray: bool, busy: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Track 3: 60 detected frames, then 20 boxes past its object, one of them (frame 70) with
    a stray detection (``stray``); four detected neighbours far from it, with (``busy``) or
    without stray detections scattered around them."""
    real = track(3, range(1, 61), 100, 100)
    end = track(3, range(61, 81), 160, 100)
    neighbours = _neighbours(80)
    gt = pd.concat([real, end, neighbours], ignore_index=True)
    parts = [_detections(real), _detections(neighbours)]
    if stray:
        parts.append(_detections(end[end["frame"] == 70], score=0.4))
    if busy:
        parts.append(_scattered(neighbours, 0.3))
    return gt, pd.concat(parts, ignore_index=True)


def test_a_stray_detection_in_an_end_run_says_less_where_stray_support_is_common():
    config = RulesConfig(min_removal_score=0.0)
    drop = {}
    for busy in (False, True):
        first = {}
        for stray in (False, True):
            gt, detections = _track_with_end(stray, busy)
            flags = find_removals(gt, detections, detections.iloc[:0], config)
            flags = flags[flags["gt_id"] == 3]
            assert set(flags["frame"]) == set(range(61, 81))
            first[stray] = float(flags.loc[flags["frame"] == 61, "score"].iloc[0])
        drop[busy] = first[False] - first[True]
    # The stray detection makes the run's first box look real (the object may have gone on
    # past it), but less so where detections often land on empty ground.
    assert drop[False] > 0
    assert 0 <= drop[True] < drop[False]
