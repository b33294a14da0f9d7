"""Step 5 of the proposals: following a segment past its ends by template matching."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scenes import CAR, FRAMES, IMAGE_SIZE, camera_pan, car_at, car_scene, render_car

from uavdt_refine.proposals import PROPOSAL_COLUMNS, ProposalConfig, extend_with_images


def _segment(frames: range, track_id: int = 1, pan: float = 0.0) -> pd.DataFrame:
    rows = []
    for frame in frames:
        x, y = car_at(frame)
        rows.append({"frame": frame, "track_id": track_id, "left": x - camera_pan(frame, pan),
                     "top": y,
                     "width": float(CAR[0]), "height": float(CAR[1]), "score": 0.4,
                     "category": 1, "detected": True, "detection_index": frame,
                     "image_matched": False})
    return pd.DataFrame(rows, columns=list(PROPOSAL_COLUMNS))


def test_extension_follows_the_car_until_it_disappears():
    proposals = _segment(range(15, 25))
    images = render_car(visible=range(8, 32))
    extended = extend_with_images(proposals, images, car_scene(), FRAMES)
    added = extended[extended["image_matched"]]
    assert sorted(added["frame"]) == list(range(8, 15)) + list(range(25, 32))
    assert not added["detected"].any() and (added["score"] == 0).all()
    assert (added["detection_index"] == -1).all()
    for _, row in added.iterrows():
        x, y = car_at(int(row["frame"]))
        assert abs(row["left"] - x) <= 1 and abs(row["top"] - y) <= 1
    # The original rows are kept as they were.
    original = extended[~extended["image_matched"]].reset_index(drop=True)
    pd.testing.assert_frame_equal(original, proposals.reset_index(drop=True))


def test_extension_uses_the_scene_motion():
    # The camera starts panning right after the segment ends: only the scene motion tells
    # where the car goes in the image.
    pan = 14.0
    proposals = _segment(range(15, 25), pan=pan)
    images = render_car(visible=range(10, 30), pan=pan)
    extended = extend_with_images(proposals, images, car_scene(pan), FRAMES)
    added = extended[extended["image_matched"]]
    assert sorted(added["frame"]) == list(range(10, 15)) + list(range(25, 30))
    for _, row in added.iterrows():
        x, y = car_at(int(row["frame"]))
        assert abs(row["left"] - (x - camera_pan(int(row["frame"]), pan))) <= 1
    unaware = extend_with_images(proposals, images, car_scene(), FRAMES)
    assert unaware.loc[unaware["image_matched"], "frame"].max() < 29


def test_extension_stops_at_the_limit_and_at_other_proposals():
    images = render_car(visible=range(0, FRAMES + 1))
    config = ProposalConfig(image_extension_frames=3)
    extended = extend_with_images(_segment(range(15, 25)), images, car_scene(), FRAMES, config)
    assert sorted(extended.loc[extended["image_matched"], "frame"]) == [12, 13, 14, 25, 26, 27]

    # A second proposal on the same car from frame 28: the forward extension stops there.
    two = pd.concat([_segment(range(15, 25)), _segment(range(28, 35), track_id=2)],
                    ignore_index=True)
    extended = extend_with_images(two, images, car_scene(), FRAMES)
    forward = extended[extended["image_matched"] & (extended["track_id"] == 1)
                       & (extended["frame"] > 24)]
    assert sorted(forward["frame"]) == [25, 26, 27]


def test_extension_can_be_switched_off_and_skips_flat_patches():
    images = render_car(visible=range(0, FRAMES + 1))
    off = extend_with_images(_segment(range(15, 25)), images, car_scene(), FRAMES,
                             ProposalConfig(image_extension_frames=0))
    assert not off["image_matched"].any()

    def flat(frame: int) -> np.ndarray:
        return np.full(IMAGE_SIZE, 128, np.uint8)

    extended = extend_with_images(_segment(range(15, 25)), flat, car_scene(), FRAMES)
    assert not extended["image_matched"].any()

    unreadable = extend_with_images(_segment(range(15, 25)), lambda frame: None, car_scene(),
                                    FRAMES)
    assert len(unreadable) == 10


@pytest.mark.parametrize("values", [{"image_extension_frames": -1},
                                    {"image_extension_similarity": 0.0},
                                    {"image_extension_search": 0},
                                    {"image_extension_velocity_frames": 1}])
def test_extension_settings_are_validated(values):
    with pytest.raises(ValueError, match="image_extension"):
        ProposalConfig(**values)
