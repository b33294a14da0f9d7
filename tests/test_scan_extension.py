"""Step 5 of the proposals: following a segment past its ends by template matching."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
from scenes import (
    CAR,
    FRAMES,
    IMAGE_SIZE,
    camera_pan,
    car_at,
    car_patch,
    car_scene,
    render_car,
    textured_ground,
)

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


def _recoloured_car(visible: range, change_at: int):
    """BGR frames of the car, reddish before ``change_at`` and bluish from it on, with the same
    grey levels throughout: what the grey-level template sees does not change."""
    ground = cv2.cvtColor(textured_ground(), cv2.COLOR_GRAY2BGR)
    grey = car_patch().astype(np.float64)[..., None] * 0.5 + 60
    # Tints that keep 0.114 B + 0.587 G + 0.299 R (cv2.COLOR_BGR2GRAY) unchanged.
    reddish = np.clip(grey + np.array([-25.6, -25.6, 60.0]), 0, 255).astype(np.uint8)
    bluish = np.clip(grey + np.array([60.0, -7.7, -7.7]), 0, 255).astype(np.uint8)

    def frame_image(frame: int) -> np.ndarray:
        world = ground.copy()
        if frame in visible:
            x, y = (int(v) for v in car_at(frame))
            world[y:y + CAR[1], x:x + CAR[0]] = reddish if frame < change_at else bluish
        return world

    return frame_image


def test_extension_stops_where_the_colours_are_no_longer_the_objects():
    # From frame 28 on, the box holds something of the same grey pattern but other colours
    # (a leaving car's patch matched on a like texture): grey correlation alone goes on.
    images = _recoloured_car(visible=range(8, 32), change_at=28)
    grey = cv2.cvtColor(images(30), cv2.COLOR_BGR2GRAY)
    assert abs(int(grey[int(car_at(30)[1]) + 5, int(car_at(30)[0]) + 1]) - 177) <= 1
    extended = extend_with_images(_segment(range(15, 25)), images, car_scene(), FRAMES)
    assert sorted(extended.loc[extended["image_matched"], "frame"]) == (
        list(range(8, 15)) + [25, 26, 27])
    blind = extend_with_images(_segment(range(15, 25)), images, car_scene(), FRAMES,
                               ProposalConfig(image_extension_colour_similarity=0.0))
    assert sorted(blind.loc[blind["image_matched"], "frame"]) == (
        list(range(8, 15)) + list(range(25, 32)))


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
                                    {"image_extension_velocity_frames": 1},
                                    {"image_extension_colour_similarity": 1.5}])
def test_extension_settings_are_validated(values):
    with pytest.raises(ValueError, match="image_extension"):
        ProposalConfig(**values)
