"""Frame-level detection failures: episodes of motion blur that hit every object of a frame.

When the drone turns or speeds up, the whole image smears; video compression bursts and
exposure changes do the same now and then whatever the camera does. In such frames most
objects lose their detections together, the small ones most, and the boxes that survive are
the smear's: longer along the motion and scoring lower. :func:`blur_episodes` draws the
frames, their rate and length following how fast the scene moves in the image (the camera
motion the detector simulator is given, read off the boxes for the semi-real sets);
:func:`blurred_detections` applies them to a detection table. Used by
:func:`~uavdt_refine.synth.detector.simulate_detections` when the detector's
``blur_episode_rate`` is set (off by default).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from uavdt_refine.synth.geometry import apply_affine

if TYPE_CHECKING:
    from uavdt_refine.synth.detector import DetectionConfig


def scene_speed(motion: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(frames,) how far the scene moves in the image from frame k - 1 to k (entry k - 1):
    the mean displacement, in pixels, of a 5 x 3 grid of image points under the camera
    motion (frames, 2, 3), so a turn or a zoom counts as well as a pan."""
    width, height = image_size
    grid = np.stack(np.meshgrid(np.linspace(0, width, 5), np.linspace(0, height, 3)),
                    -1).reshape(-1, 2)
    moved = apply_affine(motion[:, None], grid[None]) - grid[None]
    return np.hypot(moved[..., 0], moved[..., 1]).mean(axis=1)


def _fast_share(speed: np.ndarray, config: DetectionConfig) -> np.ndarray:
    """0 (camera still) .. 1 (camera fast) per frame: a sigmoid of the scene speed about
    ``blur_speed``."""
    return 1.0 / (1.0 + np.exp(-(speed - config.blur_speed) / config.blur_speed_scale))


def blur_episodes(motion: np.ndarray, config: DetectionConfig, image_size: tuple[int, int],
                  rng: np.random.Generator) -> np.ndarray:
    """(frames + 1,) bool, True at the blurred frames (index = 1-based frame; entry 0 unused).

    An episode starts in a frame with the chance ``blur_episode_rate`` gives between a still
    and a fast camera, and once started ends after each frame with chance 1 / the mean length
    ``blur_frames`` gives at that frame's speed: so it lasts while the camera keeps moving
    fast, a few frames when the camera is still (a compression burst, an exposure change).
    """
    fast = _fast_share(scene_speed(motion, image_size), config)
    (rate_still, rate_fast), (long_still, long_fast) = config.blur_episode_rate, config.blur_frames
    start = rate_still + (rate_fast - rate_still) * fast
    end = 1.0 / (long_still + (long_fast - long_still) * fast)
    draws = rng.random((len(motion), 2))
    blurred = np.zeros(len(motion) + 1, dtype=bool)
    on = False
    for index in range(len(motion)):
        on = draws[index, 1] >= end[index] if on else draws[index, 0] < start[index]
        blurred[index + 1] = on
    return blurred


def blurred_detections(table: pd.DataFrame, blurred: np.ndarray, motion: np.ndarray,
                       config: DetectionConfig, rng: np.random.Generator) -> pd.DataFrame:
    """``table`` (frame, left, top, width, height, score, ...) with its rows in blurred frames
    cut or smeared: a box survives with chance ``blur_keep * sigmoid((size - blur_size_mid) /
    blur_size_scale)`` (size sqrt(width * height)); a survivor is stretched about its centre
    by ``blur_streak`` times the scene's displacement at it in that frame (width by the x
    part, height by the y part) and its score is multiplied by ``blur_score``."""
    draws = rng.random(len(table))
    frame = table["frame"].to_numpy(dtype=np.int64)
    hit = blurred[np.clip(frame, 0, len(blurred) - 1)]
    if not hit.any():
        return table
    box = table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    size = np.sqrt(np.maximum(box[:, 2] * box[:, 3], 0.0))
    survive = config.blur_keep / (1.0 + np.exp(-(size - config.blur_size_mid)
                                                / config.blur_size_scale))
    centre = box[:, :2] + box[:, 2:] / 2
    step = motion[np.clip(frame - 1, 0, len(motion) - 1)]
    streak = np.abs(apply_affine(step, centre) - centre) * config.blur_streak
    smeared = np.where(hit[:, None], np.hstack([centre - (box[:, 2:] + streak) / 2,
                                                box[:, 2:] + streak]), box)
    score = table["score"].to_numpy(dtype=np.float64)
    out = table.assign(left=smeared[:, 0], top=smeared[:, 1], width=smeared[:, 2],
                       height=smeared[:, 3], score=np.where(hit, score * config.blur_score, score))
    return out[~hit | (draws < survive)].reset_index(drop=True)
