"""Rendering: frame ``k`` of a :class:`~uavdt_refine.synth.world.Scene` as a BGR image.

The ground texture is warped by the frame's camera pose; the vehicles in view are drawn over it
(shadow, body, windscreen, and a cargo bed for trucks and buses); then the pixels of trees and
bridges are put back where they cover a vehicle, since they lie above the traffic. The same
scene and frame give the same image.
"""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np

from uavdt_refine.synth.geometry import apply_affine, footprint_corners
from uavdt_refine.synth.ground import draw_vehicle, fill_polygon
from uavdt_refine.synth.world import Scene


def render_frame(scene: Scene, frame: int) -> np.ndarray:
    """The BGR image (height, width, 3) uint8 of ``frame`` (1-based)."""
    config = scene.config
    if not 1 <= frame <= config.frames:
        raise ValueError(f"frame must lie in 1..{config.frames}, got {frame}")
    size = (config.image_width, config.image_height)
    pose = scene.world_to_image[frame - 1]
    image = cv2.warpAffine(
        scene.texture, pose, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )
    rows = scene.drawn_vehicles(frame)
    if rows.empty:
        return image
    background = image.copy()
    values = rows[[f"{a}{i}" for i in range(4) for a in "xy"]].to_numpy().reshape(-1, 4, 2)
    bodies = apply_affine(pose[None, None], values)
    directions = rows[["dx", "dy"]].to_numpy()
    lengths = rows["length"].to_numpy()
    centres_world = values.mean(axis=1)
    fronts_world = footprint_corners(
        centres_world + directions * (lengths * 0.22)[:, None],
        directions,
        lengths * 0.18,
        rows["width"].to_numpy() * 0.8,
    )
    fronts = apply_affine(pose[None, None], fronts_world)
    cargo = rows["category"].to_numpy() > 1
    backs_world = footprint_corners(
        centres_world - directions * (lengths * 0.12)[:, None],
        directions,
        lengths * 0.6,
        rows["width"].to_numpy() * 0.85,
    )
    backs = apply_affine(pose[None, None], backs_world)
    shadow = pose[:, :2] @ np.array([1.5, 1.5])
    colours = rows[["b", "g", "r"]].to_numpy()
    for index in range(len(rows)):
        draw_vehicle(image, bodies[index], fronts[index], colours[index], shadow)
        if cargo[index]:
            fill_polygon(image, backs[index], np.minimum(colours[index] * 1.1 + 20, 255))
    # Trees and bridges lie above the traffic: put their pixels back where they cover a vehicle.
    low = np.floor(bodies.min(axis=1) - 4).astype(int)
    high = np.ceil(bodies.max(axis=1) + 4).astype(int)
    low = np.clip(low, 0, [config.image_width, config.image_height])
    high = np.clip(high, 0, [config.image_width, config.image_height])
    for (x1, y1), (x2, y2) in zip(low, high, strict=True):
        if x2 <= x1 or y2 <= y1:
            continue
        shifted = pose.copy()
        shifted[:, 2] -= (x1, y1)
        mask = cv2.warpAffine(
            scene.occluder_mask, shifted, (int(x2 - x1), int(y2 - y1)), flags=cv2.INTER_NEAREST
        )
        if mask.any():
            patch = image[y1:y2, x1:x2]
            np.copyto(patch, background[y1:y2, x1:x2], where=mask[:, :, None] > 0)
    return image


def render_frames(scene: Scene) -> Iterator[np.ndarray]:
    """The scene's frames 1, 2, ... as :func:`render_frame` draws them."""
    for frame in range(1, scene.frames + 1):
        yield render_frame(scene, frame)
