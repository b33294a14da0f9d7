"""Coordinates and shapes the stages of the synthetic world share.

Conventions: boxes are tlwh in image pixels; frames are 1-based; a camera motion is an array of
shape (frames, 2, 3) whose entry ``k - 1`` maps image coordinates of frame ``k - 1`` to frame
``k`` (entry 0 is the identity). World coordinates are texture pixels, x right, y down; a camera
pose is the (2, 3) affine from world to image coordinates of one frame.

Here: the vehicle categories with their footprints and body colours; the affine helpers (camera
motion from poses, motion chained from frame 1, affines applied to points); and the shapes the
world is built from (oriented rectangles, vehicle footprints) with the image boxes they land
on. numpy only, so the detector simulator needs no image library.
"""

from __future__ import annotations

import math

import numpy as np

CATEGORIES = (1, 2, 3)  # car, truck, bus
# Footprint (length, width) ranges in world pixels; 1 world pixel is about 0.25 m, so a car is
# 4-5 m long. At the default zooms (0.7-2.2 image px per world px, times the zoom oscillation)
# a car box is about 8-45 px long.
FOOTPRINTS = {
    1: ((16.0, 20.0), (8.0, 9.5)),
    2: ((26.0, 36.0), (9.5, 10.5)),
    3: ((40.0, 48.0), (10.0, 11.0)),
}
BODY_COLOURS = np.array(
    [  # BGR: white, silver, black, dark grey, red, blue, green, yellow, beige
        (235, 235, 235),
        (190, 192, 195),
        (30, 30, 32),
        (90, 90, 95),
        (40, 40, 190),
        (170, 90, 40),
        (60, 120, 50),
        (40, 200, 230),
        (150, 190, 210),
    ],
    dtype=np.float64,
)


def to_3x3(affines: np.ndarray) -> np.ndarray:
    """(..., 2, 3) affines as (..., 3, 3) matrices (last row 0, 0, 1), to chain or invert."""
    out = np.zeros((*affines.shape[:-2], 3, 3))
    out[..., :2, :] = affines
    out[..., 2, 2] = 1.0
    return out


def camera_motion_from_poses(world_to_image: np.ndarray) -> np.ndarray:
    """Frame-to-frame image motion (frames, 2, 3) from per-frame world-to-image affines."""
    poses = to_3x3(np.asarray(world_to_image, dtype=np.float64))
    motion = poses[1:] @ np.linalg.inv(poses[:-1])
    identity = np.eye(3)[None]
    return np.concatenate([identity, motion])[:, :2, :]


def cumulative_motion(camera_motion: np.ndarray) -> np.ndarray:
    """(frames, 3, 3): entry k-1 maps image coordinates of frame 1 to frame k."""
    motion = to_3x3(np.asarray(camera_motion, dtype=np.float64))
    out = np.empty_like(motion)
    out[0] = np.eye(3)
    for index in range(1, len(motion)):
        out[index] = motion[index] @ out[index - 1]
    return out


def apply_affine(affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (..., 2, 3) affines to (..., 2) points (broadcasting)."""
    return np.einsum("...ij,...j->...i", affine[..., :, :2], points) + affine[..., :, 2]


def unit_vector(angle: float) -> np.ndarray:
    """The direction (cos, sin) of ``angle`` radians (clockwise on screen: y points down)."""
    return np.array([math.cos(angle), math.sin(angle)])


def rectangle(centre: np.ndarray, direction: np.ndarray, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of a rectangle ``length`` long along the unit ``direction`` and
    ``width`` across it, around ``centre``."""
    normal = np.array([-direction[1], direction[0]])
    half_l, half_w = direction * length / 2, normal * width / 2
    return np.array(
        [
            centre + half_l + half_w,
            centre + half_l - half_w,
            centre - half_l - half_w,
            centre - half_l + half_w,
        ]
    )


def footprint_corners(centres, directions, lengths, widths) -> np.ndarray:
    """(N, 4, 2) corners of N vehicle footprints: :func:`rectangle` for arrays of centres,
    unit directions, lengths and widths, corners in the same order."""
    normals = np.stack([-directions[:, 1], directions[:, 0]], -1)
    half_l = directions * (lengths / 2)[:, None]
    half_w = normals * (widths / 2)[:, None]
    return np.stack(
        [
            centres + half_l + half_w,
            centres + half_l - half_w,
            centres - half_l - half_w,
            centres - half_l + half_w,
        ],
        axis=1,
    )


def image_boxes(corners_image: np.ndarray, width: int, height: int):
    """Amodal xyxy boxes of projected corners, their clipped tlwh boxes and the share inside."""
    x1, y1 = corners_image[..., 0].min(-1), corners_image[..., 1].min(-1)
    x2, y2 = corners_image[..., 0].max(-1), corners_image[..., 1].max(-1)
    cx1, cy1 = np.clip(x1, 0, width), np.clip(y1, 0, height)
    cx2, cy2 = np.clip(x2, 0, width), np.clip(y2, 0, height)
    area = np.maximum((x2 - x1) * (y2 - y1), 1e-9)
    inside = np.clip((cx2 - cx1) * (cy2 - cy1) / area, 0.0, 1.0)
    return np.stack([cx1, cy1, cx2 - cx1, cy2 - cy1], -1), inside
