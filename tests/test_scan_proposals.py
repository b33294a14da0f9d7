"""Proposal tracks: tracker output cleaned into evidence (detections only, holes filled)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.proposals import ProposalConfig, build_proposals, proposals_from_tracks


def linear_detections(frames, left0=100.0, vx=2.0, score=0.8) -> pd.DataFrame:
    frames = np.asarray(list(frames))
    return pd.DataFrame({"frame": frames, "left": left0 + vx * (frames - 1), "top": 200.0,
                         "width": 30.0, "height": 20.0, "score": score, "category": 1})


def tracks_for(detections: pd.DataFrame, track_id: int, predicted_frames=()) -> pd.DataFrame:
    table = detections.assign(track_id=track_id, detection_index=np.arange(len(detections)))
    if predicted_frames:
        extra = pd.DataFrame({"frame": list(predicted_frames), "track_id": track_id, "left": 0.0,
                              "top": 0.0, "width": 5.0, "height": 5.0, "score": 0.0,
                              "category": 1, "detection_index": -1})
        table = pd.concat([table, extra], ignore_index=True)
    return table


def test_holes_are_filled_by_interpolation_and_predictions_dropped():
    frames = [f for f in range(1, 31) if not 10 <= f <= 14]
    detections = linear_detections(frames)
    tracks = tracks_for(detections, 5, predicted_frames=range(31, 40))
    proposals = proposals_from_tracks(tracks, detections, ProposalConfig(smooth_window=1))
    assert list(proposals["frame"]) == list(range(1, 31))
    assert proposals["track_id"].nunique() == 1
    filled = proposals[~proposals["detected"]]
    assert list(filled["frame"]) == [10, 11, 12, 13, 14]
    assert (filled["score"] == 0).all()
    np.testing.assert_allclose(proposals["left"], 100.0 + 2.0 * (proposals["frame"] - 1))


def test_long_holes_cut_a_track_and_short_segments_are_dropped():
    frames = list(range(1, 21)) + list(range(60, 63)) + list(range(100, 120))
    detections = linear_detections(frames)
    config = ProposalConfig(max_fill_gap=10, min_detections=5)
    proposals = proposals_from_tracks(tracks_for(detections, 1), detections, config)
    assert proposals["track_id"].nunique() == 2
    spans = proposals.groupby("track_id")["frame"].agg(["min", "max"]).to_numpy().tolist()
    assert spans == [[1, 20], [100, 119]]


def test_smoothing_keeps_straight_motion_and_removes_jitter():
    detections = linear_detections(range(1, 41))
    jitter = np.random.default_rng(0).normal(0, 2.0, len(detections))
    noisy = detections.assign(left=detections["left"] + jitter)
    smooth = proposals_from_tracks(tracks_for(noisy, 1), noisy, ProposalConfig(smooth_window=5))
    truth = 100.0 + 2.0 * (smooth["frame"] - 1)
    assert np.abs(smooth["left"] - truth).mean() < np.abs(jitter).mean()
    clean = proposals_from_tracks(tracks_for(detections, 1), detections, ProposalConfig())
    np.testing.assert_allclose(clean["left"], 100.0 + 2.0 * (clean["frame"] - 1))


@pytest.mark.parametrize("changes", [{"min_detections": 0}, {"smooth_window": 4},
                                     {"max_fill_gap": -1}, {"tracker_preset": ""}])
def test_bad_proposal_settings_are_rejected(changes):
    with pytest.raises(ValueError, match="proposals setting"):
        ProposalConfig(**changes)


def weak_object_proposals(weak: pd.DataFrame, config: ProposalConfig | None = None,
                          frames=range(1, 81)) -> pd.DataFrame:
    """The real tracker's proposals for ``weak`` (at top 200) beside a strong object (top 400)."""
    strong = linear_detections(frames, left0=600.0, vx=-1.0, score=0.9).assign(top=400.0)
    proposals = build_proposals(pd.concat([weak, strong], ignore_index=True),
                                config or ProposalConfig())
    return proposals[proposals["top"] < 300]


def test_real_tracker_follows_a_low_score_object_through_misses():
    # Small objects score below the tracker's high threshold and the detector misses frames:
    # the proposals must still cover the object's whole life.
    frames = [f for f in range(1, 81) if f % 7 != 0]
    weak = weak_object_proposals(linear_detections(frames, score=0.35))
    assert weak["track_id"].nunique() == 1
    assert weak["frame"].max() - weak["frame"].min() >= 70
    assert (~weak["detected"]).sum() >= 5


def test_scene_motion_from_matrices_composes_camera_steps():
    from uavdt_refine.proposals import scene_motion_from_matrices

    angle, zoom = 0.01, 1.002
    rotation = zoom * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    step = np.concatenate([rotation, [[2.0], [-1.0]]], axis=1)
    matrices = np.tile(step, (21, 1, 1))
    scene = scene_motion_from_matrices(matrices)
    point = np.array([300.0, 200.0])
    expected = point.copy()
    for _ in range(20):
        expected = rotation @ expected + step[:, 2]
    z = scene.scale[20] * (point[0] + 1j * point[1]) + scene.shift[20]
    assert abs(z.real - expected[0]) < 1e-6 and abs(z.imag - expected[1]) < 1e-6
    boxes = pd.DataFrame({"frame": [20], "left": [expected[0] - 5], "top": [expected[1] - 5],
                          "width": [10.0], "height": [10.0]})
    back = scene.to_reference(boxes)
    assert np.allclose([back["left"][0] + back["width"][0] / 2,
                        back["top"][0] + back["height"][0] / 2], point)


def test_scan_proposals_enable_the_persistence_options_with_images():
    from uavdt_refine.proposals import tracker_config

    config = tracker_config(ProposalConfig())
    assert config.low_init_persistence_with_images and config.low_reattach_lost_with_images
    assert config.camera_motion == "similarity"


def test_real_tracker_follows_an_object_scored_below_bytetracks_low_threshold():
    # A tiny car the detector reports at 0.03-0.09 (ByteTrack ignores everything <= 0.1): its
    # persistence over frames is the evidence, so the proposals must still follow it.
    frames = [f for f in range(1, 61) if f % 5 != 0]
    faint = linear_detections(frames, score=0.0)
    faint["score"] = np.random.default_rng(1).uniform(0.03, 0.09, len(faint))
    weak = weak_object_proposals(faint, frames=range(1, 61))
    assert weak["track_id"].nunique() == 1
    assert weak["frame"].max() - weak["frame"].min() >= 50
    ignored = ProposalConfig(tracker_overrides=(*ProposalConfig().tracker_overrides,
                                                ("low_threshold", 0.1)))
    assert len(weak_object_proposals(faint, ignored, frames=range(1, 61))) == 0


def test_with_a_measured_scene_holes_follow_the_camera_not_a_straight_line_in_the_image():
    """A parked car under an accelerating pan: in the image it moves on a parabola, in the
    scene it keeps still, so a hole filled in the scene's coordinates lands on it."""
    from uavdt_refine.proposals import scene_motion_from_steps

    frames = np.arange(1, 41)
    # Frame k shows reference point z at z + shift(k), shift(k) = 0.1 k^2 (to the right).
    step_shift = np.r_[0.0, 0.1 * (2 * np.arange(1, 41) - 1)]
    scene = scene_motion_from_steps(np.ones(41, dtype=complex), step_shift.astype(complex))
    truth = 100.0 + 0.1 * frames.astype(float) ** 2
    seen = (frames < 15) | (frames > 22)
    detections = pd.DataFrame({"frame": frames[seen], "left": truth[seen], "top": 200.0,
                               "width": 30.0, "height": 20.0, "score": 0.9, "category": 1})
    hole = ~seen
    # A straight line between frames 14 and 23 misses the middle by 0.1 x 4.5^2 = 2 px.
    for measured, error in ((None, (1.5, 2.5)), (lambda: scene, (0.0, 1e-6))):
        proposals = build_proposals(detections, measured_scene=measured)
        assert proposals["track_id"].nunique() == 1 and len(proposals) == 40
        filled = proposals.set_index("frame").loc[frames[hole], "left"].to_numpy()
        worst = np.abs(filled - truth[hole]).max()
        assert error[0] <= worst <= error[1]
