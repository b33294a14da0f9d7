"""The detector simulator: size- and visibility-dependent scores and recall, bursty misses,
random false positives and persistent false sources that move with the scene."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.synth import (
    DetectionConfig,
    SceneConfig,
    camera_motion_array,
    scene_motion_from_tracks,
    simulate_detections,
    simulate_scene,
)


def static_truth(frames: int, sizes, visibility=1.0) -> pd.DataFrame:
    """One track per size, standing still for ``frames`` frames, laid out on a grid."""
    rows = []
    for track, size in enumerate(sizes, start=1):
        left, top = 20 + (track % 20) * 48, 20 + (track // 20) * 48
        for frame in range(1, frames + 1):
            rows.append((frame, track, left, top, size, size, 1, visibility))
    return pd.DataFrame(
        rows, columns=["frame", "id", "left", "top", "width", "height", "category", "visibility"]
    )


def true_part(detections):
    return detections[detections["source"] > 0]


def test_small_objects_mostly_score_low_and_large_ones_high():
    config = DetectionConfig(false_positives_per_frame=0, false_sources=0)
    small = true_part(simulate_detections(static_truth(100, [10] * 40), config, seed=1))
    large = true_part(simulate_detections(static_truth(100, [40] * 40), config, seed=1))
    assert (small["score"] < 0.5).mean() > 0.85
    assert (large["score"] > 0.5).mean() > 0.85
    # Small objects are found less often too.
    assert len(small) < 0.85 * len(large)


def test_occluded_objects_score_lower_and_are_missed_more():
    config = DetectionConfig(false_positives_per_frame=0, false_sources=0)
    clear = true_part(simulate_detections(static_truth(100, [30] * 40, 1.0), config, seed=2))
    hidden = true_part(simulate_detections(static_truth(100, [30] * 40, 0.3), config, seed=2))
    assert hidden["score"].median() < clear["score"].median() - 0.15
    assert len(hidden) < 0.7 * len(clear)


def miss_runs(detections, truth):
    """Lengths of runs of consecutive missed frames, over all tracks."""
    found = set(zip(detections["frame"], detections["source"], strict=True))
    runs = []
    for _, rows in truth.groupby("id"):
        missed = np.array(
            [(f, i) not in found for f, i in zip(rows["frame"], rows["id"], strict=True)]
        )
        edges = np.diff(np.r_[0, missed.astype(int), 0])
        runs.extend(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))
    return np.array(runs)


def test_misses_come_in_bursts():
    truth = static_truth(200, [11] * 30)
    bursty = DetectionConfig(false_positives_per_frame=0, false_sources=0, mean_miss_run=5.0)
    independent = bursty.replace(mean_miss_run=1.0)
    bursty_runs = miss_runs(true_part(simulate_detections(truth, bursty, seed=3)), truth)
    independent_runs = miss_runs(true_part(simulate_detections(truth, independent, seed=3)), truth)
    assert bursty_runs.mean() > 3.0
    assert bursty_runs.mean() > 2 * independent_runs.mean()


def test_random_false_positives_follow_the_configured_rate():
    config = DetectionConfig(false_positives_per_frame=3.0, false_sources=0)
    detections = simulate_detections(static_truth(200, [20]), config, seed=4)
    fps = detections[detections["source"] == -1]
    assert 2.5 < len(fps) / 200 < 3.5
    assert fps["score"].median() < 0.4


def test_persistent_false_sources_last_hundreds_of_frames_and_move_with_the_scene():
    frames = 300
    motion = np.tile(np.array([[1.0, 0, 1.5], [0, 1.0, -0.5]]), (frames, 1, 1))
    motion[0] = np.eye(2, 3)
    config = DetectionConfig(false_positives_per_frame=0, false_sources=3, source_frames=(150, 250))
    truth = static_truth(frames, [20])
    detections = simulate_detections(truth, config, seed=5, camera_motion=motion, frames=frames)
    sources = detections[detections["source"] <= -2]
    assert sorted(sources["source"].unique()) == [-4, -3, -2]
    for _, rows in sources.groupby("source"):
        span = rows["frame"].max() - rows["frame"].min() + 1
        assert span >= 100
        assert len(rows) >= 0.5 * span
        centre_x = rows["left"] + rows["width"] / 2
        slope_x = np.polyfit(rows["frame"], centre_x, 1)[0]
        slope_y = np.polyfit(rows["frame"], rows["top"] + rows["height"] / 2, 1)[0]
        assert slope_x == pytest.approx(1.5, abs=0.1)
        assert slope_y == pytest.approx(-0.5, abs=0.1)


def test_without_camera_motion_false_sources_stay_put():
    config = DetectionConfig(false_positives_per_frame=0, false_sources=2)
    detections = simulate_detections(static_truth(200, [20]), config, seed=6, frames=200)
    for _, rows in detections[detections["source"] <= -2].groupby("source"):
        assert (rows["left"] + rows["width"] / 2).std() < 1.0


def test_rendered_decoys_become_false_sources():
    scene = simulate_scene(SceneConfig(frames=120, decoys=2), seed=7)
    config = DetectionConfig(source_frames=(100, 120))
    detections = simulate_detections(
        scene.truth, config, seed=7, frames=120, false_source_boxes=scene.decoys
    )
    sources = detections[detections["source"] <= -2]
    assert sources["source"].nunique() == 2
    first = sources[sources["source"] == -2]
    decoy = scene.decoys[scene.decoys["decoy"] == 1].drop(columns="decoy")
    joined = first.merge(decoy, on="frame", suffixes=("", "_decoy"))
    assert len(joined) == len(first)
    assert (np.abs(joined["left"] - joined["left_decoy"]) < 0.5 * joined["width_decoy"] + 1).all()


def test_same_seed_same_detections_and_output_shape():
    truth = static_truth(50, [12, 25, 40])
    first = simulate_detections(truth, seed=8)
    assert first.equals(simulate_detections(truth, seed=8))
    assert not first.equals(simulate_detections(truth, seed=9))
    assert list(first.columns) == [
        "frame",
        "left",
        "top",
        "width",
        "height",
        "score",
        "category",
        "source",
    ]
    assert first["frame"].is_monotonic_increasing
    assert first["score"].between(0, 1).all()
    assert (first["left"] >= 0).all() and (first["left"] + first["width"] <= 1024 + 1e-9).all()


def test_scene_motion_from_tracks_recovers_a_common_translation():
    truth = static_truth(30, [20] * 5)
    truth["left"] = truth["left"] + 2.0 * truth["frame"]
    motion = scene_motion_from_tracks(truth, 30)
    assert motion.shape == (30, 2, 3)
    assert np.allclose(motion[1:, 0, 2], 2.0) and np.allclose(motion[1:, 1, 2], 0.0)
    table = pd.DataFrame(
        {
            "frame": [2],
            "a00": [1.0],
            "a01": [0.0],
            "a02": [3.0],
            "a10": [0.0],
            "a11": [1.0],
            "a12": [0.0],
        }
    )
    assert camera_motion_array(table, 3)[1, 0, 2] == 3.0


@pytest.mark.parametrize(
    "change, name",
    [
        ({"recall_max": 1.5}, "recall_max"),
        ({"mean_miss_run": 0.5}, "mean_miss_run"),
        ({"source_frames": (50, 10)}, "source_frames"),
        ({"false_sources": -1}, "false_sources"),
    ],
)
def test_bad_detector_settings_are_refused_by_name(change, name):
    with pytest.raises(ValueError, match=name):
        DetectionConfig(**change)


def test_bad_scene_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="zoom"):
        SceneConfig(zoom=(2.0, 1.0))
    with pytest.raises(ValueError, match="frames"):
        SceneConfig(frames=1)
