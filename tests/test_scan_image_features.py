"""The learnt stretch scorer's image features (rules.features.stretch_image_features) and the
appearance shift they replace for extensions (rules.appearance.add_appearance_evidence)."""

import numpy as np
import pandas as pd

from uavdt_refine.rules import RulesConfig, add_appearance_evidence
from uavdt_refine.rules.features import (
    IMAGE_STRETCH_FEATURES,
    filled_image_features,
    stretch_image_features,
)
from uavdt_refine.rules.missing import STRETCH_FEATURES

GROUND = np.random.default_rng(0).integers(90, 140, size=(240, 480, 3), dtype=np.uint8)
CAR = (30, 40, 200)


def _frames(painted: dict[int, list[tuple[int, int]]], size=(24, 16)):
    """Frames of textured grey ground, with a red 24 x 16 patch at each (left, top) listed for
    the frame (frames 1-40)."""
    width, height = size

    def image_of(frame: int) -> np.ndarray | None:
        if not 1 <= frame <= 40:
            return None
        image = GROUND.copy()
        for left, top in painted.get(frame, []):
            image[top:top + height, left:left + width] = CAR
        return image

    return image_of


def _stretches(*tracks: list[tuple[int, float, float]]):
    """(run, rows, frame, boxes) of stretches given as lists of (frame, left, top)."""
    frame = np.array([f for t in tracks for f, _, _ in t], dtype=np.int64)
    boxes = np.array([[x, y, 24.0, 16.0] for t in tracks for _, x, y in t])
    run = np.repeat(np.arange(len(tracks)), [len(t) for t in tracks])
    return run, np.arange(len(frame)), frame, boxes


def test_a_source_fixed_in_the_world_looks_the_same_later_and_a_moving_vehicle_does_not():
    fixed = [(f, 100.0, 50.0) for f in range(1, 21)]
    moving = [(f, 200.0 + 4 * f, 150.0) for f in range(1, 21)]
    painted = {f: [(100, 50), (200 + 4 * f, 150)] for f in range(1, 21)}
    features = stretch_image_features(*_stretches(fixed, moving), _frames(painted))
    column = IMAGE_STRETCH_FEATURES.index("log_world_fixed_mse")
    assert features.shape == (2, len(IMAGE_STRETCH_FEATURES))
    # The fixed patch and its ground are the same pixels 10 frames later; the moving car has
    # left its first place for the ground.
    assert features[0, column] <= -4.9
    assert features[1, column] > features[0, column] + 2


def test_a_vehicle_stands_out_from_the_ground_and_an_empty_box_does_not():
    car = [(f, 100.0, 50.0) for f in range(1, 6)]
    ground = [(f, 300.0, 150.0) for f in range(1, 6)]
    painted = {f: [(100, 50)] for f in range(1, 6)}
    features = stretch_image_features(*_stretches(car, ground), _frames(painted))
    column = IMAGE_STRETCH_FEATURES.index("ground_contrast")
    assert features[0, column] > features[1, column] + 0.3


def test_unreadable_frames_give_nan_which_the_positives_median_fills():
    outside = [(f, 100.0, 50.0) for f in range(50, 53)]  # no frames there
    inside = [(f, 100.0, 50.0) for f in range(1, 4)]
    features = stretch_image_features(*_stretches(outside, inside), _frames({}))
    assert np.isnan(features[0]).all() and np.isfinite(features[1]).all()
    positives = np.array([[0.2, -2.0], [0.4, -1.0], [np.nan, -3.0]])
    candidates, filled_positives = filled_image_features(features, positives)
    np.testing.assert_allclose(candidates[0], [0.3, -2.0])
    np.testing.assert_allclose(candidates[1], features[1])
    np.testing.assert_allclose(filled_positives[2], [0.3, -3.0])
    assert STRETCH_FEATURES[-len(IMAGE_STRETCH_FEATURES):] == IMAGE_STRETCH_FEATURES


def test_an_extension_the_learnt_scorer_scores_keeps_its_score_and_a_gap_still_moves():
    # GT track 5: frames 1-14 and 17-24 at one place; a gap at 15-16 and an extension at
    # 25-28, the car painted there throughout (so both look like their track).
    frames = [*range(1, 15), *range(17, 25)]
    gt = pd.DataFrame({"frame": frames, "id": 5, "left": 100.0, "top": 50.0, "width": 24.0,
                       "height": 16.0})
    box = {"left": 100.0, "top": 50.0, "width": 24.0, "height": 16.0, "gt_id": 5,
           "proposal_id": 1, "category": 1, "evidence": '{"detected":true}'}
    flags = pd.DataFrame([
        *({"frame": f, "kind": "gap", "group": 0, "score": 0.5, **box} for f in (15, 16)),
        *({"frame": f, "kind": "missing", "group": 1, "score": 0.5, **box}
          for f in range(25, 29))])
    image_of = _frames({f: [(100, 50)] for f in range(1, 29)})
    shifts: dict = {}
    before = add_appearance_evidence(flags, gt, image_of, RulesConfig())
    after = add_appearance_evidence(flags, gt, image_of, RulesConfig(), shifts=shifts,
                                    learnt=np.ones(len(flags), dtype=bool))
    extension = (flags["kind"] == "missing").to_numpy()
    assert (before["score"].to_numpy()[extension] > 0.5).all()
    np.testing.assert_array_equal(after["score"].to_numpy()[extension], 0.5)
    assert after["evidence"][extension].str.contains("appearance_similarity").all()
    np.testing.assert_allclose(after["score"].to_numpy()[~extension],
                               before["score"].to_numpy()[~extension])
    assert (after["score"].to_numpy()[~extension] > 0.5).all()
    assert not shifts["judged"][extension].any() and shifts["judged"][~extension].all()
