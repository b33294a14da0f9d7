"""Hand-built GT tables and rendered frames shared by the scan tests."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd

from uavdt_refine.proposals import scene_motion_from_steps


def track(ident: int, frames, left0: float, top0: float, vx: float = 1.0, vy: float = 0.0,
          w: float = 30.0, h: float = 20.0) -> pd.DataFrame:
    """A GT track (frame, id, left, top, width, height) moving at a constant (vx, vy) px/frame."""
    frames = np.asarray(list(frames), dtype=np.int64)
    k = frames - frames[0]
    return pd.DataFrame({"frame": frames, "id": ident, "left": left0 + vx * k,
                         "top": top0 + vy * k, "width": w, "height": h})


# A car crossing a textured ground, seen by a camera that may pan: frames for the image cues.

FRAMES = 40
IMAGE_SIZE = (240, 320)  # height, width
CAR = (14, 10)  # width, height


def textured_ground(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, (IMAGE_SIZE[0] // 4, IMAGE_SIZE[1] // 4)).astype(np.float32)
    ground = cv2.resize(noise, (IMAGE_SIZE[1], IMAGE_SIZE[0]), interpolation=cv2.INTER_CUBIC)
    return np.clip(ground * 0.5 + 60, 0, 255).astype(np.uint8)


def car_patch() -> np.ndarray:
    patch = np.full((CAR[1], CAR[0]), 235, np.uint8)
    patch[2:-2, 3:6] = 30  # windscreen
    patch[:, -2:] = 120
    return patch


def car_at(frame: int) -> tuple[float, float]:
    """Top-left corner of the car in the world: 3 px/frame right, 1 px/frame down."""
    return 40.0 + 3.0 * frame, 60.0 + 1.0 * frame


def camera_pan(frame: int, pan: float) -> float:
    """How far the camera has panned right by ``frame``: from frame 25 on, ``pan`` px/frame."""
    return pan * max(frame - 24, 0)


def render_car(visible: range, pan: float = 0.0):
    """Frames where the car is drawn in ``visible`` frames; the camera pans (``camera_pan``), so
    the scene moves left in the image."""
    ground = textured_ground()
    patch = car_patch()

    def frame_image(frame: int) -> np.ndarray:
        shift = np.float32([[1, 0, -camera_pan(frame, pan)], [0, 1, 0]])
        world = ground.copy()
        if frame in visible:
            x, y = car_at(frame)
            world[int(y):int(y) + CAR[1], int(x):int(x) + CAR[0]] = patch
        return cv2.warpAffine(world, shift, (IMAGE_SIZE[1], IMAGE_SIZE[0]),
                              borderMode=cv2.BORDER_REFLECT)

    return frame_image


def car_scene(pan: float = 0.0):
    """The camera motion of :func:`render_car`'s frames, as the scan would measure it."""
    steps = np.array([camera_pan(k - 1, pan) - camera_pan(k, pan) for k in range(FRAMES + 2)],
                     dtype=np.complex128)
    steps[0] = 0
    return scene_motion_from_steps(np.ones(FRAMES + 2, dtype=np.complex128), steps)


# Tables shaped as the rules take them: proposals and detections built from GT boxes.

def as_proposal(table: pd.DataFrame, track_id: int, dx: float = 0.0, score: float = 0.6):
    out = table.rename(columns={"id": "track_id"}).copy()
    out["track_id"] = track_id
    out["left"] += dx
    out["score"] = score
    out["category"] = 1
    out["detected"] = True
    return out


def as_detections(table: pd.DataFrame, score: float = 0.6) -> pd.DataFrame:
    out = table.drop(columns="id").copy()
    out["score"] = score
    out["category"] = 1
    return out


def empty_detections() -> pd.DataFrame:
    return pd.DataFrame({c: np.zeros(0) for c in ("frame", "left", "top", "width", "height",
                                                   "score", "category")})


def jittered(table: pd.DataFrame, seed: int, share: float = 0.04) -> pd.DataFrame:
    """Detector-like noise on the box centres (a share of the box size)."""
    rng = np.random.default_rng(seed)
    out = table.copy()
    out["left"] += rng.normal(0, share * 25, len(out))
    out["top"] += rng.normal(0, share * 25, len(out))
    return out
