"""Step 5 of the proposals: following a segment past its ends by template matching."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest

from uavdt_refine.proposals import (
    PROPOSAL_COLUMNS,
    ProposalConfig,
    extend_with_images,
    scene_motion_from_steps,
)

FRAMES = 40
SIZE = (240, 320)  # height, width
CAR = (14, 10)  # width, height


def _ground(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (SIZE[0] // 4, SIZE[1] // 4)).astype(np.float32)
    ground = cv2.resize(noise, (SIZE[1], SIZE[0]), interpolation=cv2.INTER_CUBIC)
    return np.clip(ground * 0.5 + 60, 0, 255).astype(np.uint8)


def _car_patch() -> np.ndarray:
    patch = np.full((CAR[1], CAR[0]), 235, np.uint8)
    patch[2:-2, 3:6] = 30  # windscreen
    patch[:, -2:] = 120
    return patch


def _car_at(frame: int) -> tuple[float, float]:
    """Top-left corner of the car in the world: 3 px/frame right, 1 px/frame down."""
    return 40.0 + 3.0 * frame, 60.0 + 1.0 * frame


def _camera(frame: int, pan: float) -> float:
    """How far the camera has panned right by ``frame``: from frame 25 on, ``pan`` px/frame."""
    return pan * max(frame - 24, 0)


def _render(visible: range, pan: float = 0.0):
    """Frames where the car is drawn in ``visible`` frames; the camera pans (``_camera``), so
    the scene moves left in the image."""
    ground = _ground()
    patch = _car_patch()

    def frame_image(frame: int) -> np.ndarray:
        shift = np.float32([[1, 0, -_camera(frame, pan)], [0, 1, 0]])
        world = ground.copy()
        if frame in visible:
            x, y = _car_at(frame)
            world[int(y):int(y) + CAR[1], int(x):int(x) + CAR[0]] = patch
        return cv2.warpAffine(world, shift, (SIZE[1], SIZE[0]), borderMode=cv2.BORDER_REFLECT)

    return frame_image


def _segment(frames: range, track_id: int = 1, pan: float = 0.0) -> pd.DataFrame:
    rows = []
    for frame in frames:
        x, y = _car_at(frame)
        rows.append({"frame": frame, "track_id": track_id, "left": x - _camera(frame, pan),
                     "top": y,
                     "width": float(CAR[0]), "height": float(CAR[1]), "score": 0.4,
                     "category": 1, "detected": True, "detection_index": frame,
                     "image_matched": False})
    return pd.DataFrame(rows, columns=list(PROPOSAL_COLUMNS))


def _scene(pan: float = 0.0):
    steps = np.array([_camera(k - 1, pan) - _camera(k, pan) for k in range(FRAMES + 2)],
                     dtype=np.complex128)
    steps[0] = 0
    return scene_motion_from_steps(np.ones(FRAMES + 2, dtype=np.complex128), steps)


def test_extension_follows_the_car_until_it_disappears():
    proposals = _segment(range(15, 25))
    images = _render(visible=range(8, 32))
    extended = extend_with_images(proposals, images, _scene(), FRAMES)
    added = extended[extended["image_matched"]]
    assert sorted(added["frame"]) == list(range(8, 15)) + list(range(25, 32))
    assert not added["detected"].any() and (added["score"] == 0).all()
    assert (added["detection_index"] == -1).all()
    for _, row in added.iterrows():
        x, y = _car_at(int(row["frame"]))
        assert abs(row["left"] - x) <= 1 and abs(row["top"] - y) <= 1
    # The original rows are kept as they were.
    original = extended[~extended["image_matched"]].reset_index(drop=True)
    pd.testing.assert_frame_equal(original, proposals.reset_index(drop=True))


def test_extension_uses_the_scene_motion():
    # The camera starts panning right after the segment ends: only the scene motion tells
    # where the car goes in the image.
    pan = 14.0
    proposals = _segment(range(15, 25), pan=pan)
    images = _render(visible=range(10, 30), pan=pan)
    extended = extend_with_images(proposals, images, _scene(pan), FRAMES)
    added = extended[extended["image_matched"]]
    assert sorted(added["frame"]) == list(range(10, 15)) + list(range(25, 30))
    for _, row in added.iterrows():
        x, y = _car_at(int(row["frame"]))
        assert abs(row["left"] - (x - _camera(int(row["frame"]), pan))) <= 1
    unaware = extend_with_images(proposals, images, _scene(), FRAMES)
    assert unaware.loc[unaware["image_matched"], "frame"].max() < 29


def test_extension_stops_at_the_limit_and_at_other_proposals():
    images = _render(visible=range(0, FRAMES + 1))
    config = ProposalConfig(image_extension_frames=3)
    extended = extend_with_images(_segment(range(15, 25)), images, _scene(), FRAMES, config)
    assert sorted(extended.loc[extended["image_matched"], "frame"]) == [12, 13, 14, 25, 26, 27]

    # A second proposal on the same car from frame 28: the forward extension stops there.
    two = pd.concat([_segment(range(15, 25)), _segment(range(28, 35), track_id=2)],
                    ignore_index=True)
    extended = extend_with_images(two, images, _scene(), FRAMES)
    forward = extended[extended["image_matched"] & (extended["track_id"] == 1)
                       & (extended["frame"] > 24)]
    assert sorted(forward["frame"]) == [25, 26, 27]


def test_extension_can_be_switched_off_and_skips_flat_patches():
    images = _render(visible=range(0, FRAMES + 1))
    off = extend_with_images(_segment(range(15, 25)), images, _scene(), FRAMES,
                             ProposalConfig(image_extension_frames=0))
    assert not off["image_matched"].any()

    def flat(frame: int) -> np.ndarray:
        return np.full(SIZE, 128, np.uint8)

    extended = extend_with_images(_segment(range(15, 25)), flat, _scene(), FRAMES)
    assert not extended["image_matched"].any()

    unreadable = extend_with_images(_segment(range(15, 25)), lambda frame: None, _scene(),
                                    FRAMES)
    assert len(unreadable) == 10


@pytest.mark.parametrize("values", [{"image_extension_frames": -1},
                                    {"image_extension_similarity": 0.0},
                                    {"image_extension_search": 0},
                                    {"image_extension_velocity_frames": 1}])
def test_extension_settings_are_validated(values):
    with pytest.raises(ValueError, match="image_extension"):
        ProposalConfig(**values)
