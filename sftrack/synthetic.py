"""Synthetic aerial traffic: a world, a moving camera, rendered frames and a detector simulator.

Nothing here knows about UAVDT. The pieces, in the order they are used:

1. :func:`simulate_scene` builds one sequence: a textured ground plane (fields, roofs, roads with
   lane markings, trees, bridges, parking lots), vehicles (car, truck, bus) driving along the
   lanes, and a camera that pans, rotates, zooms and jitters over it. It returns a
   :class:`Scene` holding the per-frame truth boxes in image coordinates, with a visibility
   0..1 per box (trees, bridges and other vehicles hide parts of a vehicle), the dense areas
   (parking lots, where parked vehicles are not annotated), the decoys (world-fixed vehicle-like
   marks a detector keeps firing on) and the true camera motion.
2. :func:`render_frame` draws frame ``k`` of a scene as a BGR image with OpenCV.
3. :func:`simulate_detections` turns any truth table (boxes with ids, categories and optionally
   visibility) into detector output: size- and visibility-dependent recall with bursty misses
   (a two-state Markov chain per track), scores that are low for small or occluded objects,
   localisation noise, random false positives and persistent false sources that stay at a fixed
   place of the scene, so they move with the camera. It works without images, which is how the
   "semi-real" sets are made from real ground truth.

Conventions: boxes are tlwh in image pixels; frames are 1-based; a camera motion is an array of
shape (frames, 2, 3) whose entry ``k - 1`` maps image coordinates of frame ``k - 1`` to frame
``k`` (entry 0 is the identity). World coordinates are texture pixels, x right, y down.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, fields

import cv2
import numpy as np
import pandas as pd

from sftrack.config import require, require_fractions

CATEGORIES = (1, 2, 3)  # car, truck, bus
# Footprint (length, width) ranges in world pixels; 1 world pixel is about 0.25 m, so a car is
# 4-5 m long. At the default zooms (0.7-2.2 image px per world px, times the zoom oscillation)
# a car box is about 8-45 px long.
_FOOTPRINT = {
    1: ((16.0, 20.0), (8.0, 9.5)),
    2: ((26.0, 36.0), (9.5, 10.5)),
    3: ((40.0, 48.0), (10.0, 11.0)),
}
_BODY_COLOURS = np.array(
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
_LANE_WIDTH = 11.0
_TRUTH_COLUMNS = ("frame", "id", "left", "top", "width", "height", "category", "visibility")


def _check_range(config: object, name: str, low: float, high: float | None = None) -> None:
    """Validate a (min, max) pair field lying within [low, high]."""
    value = getattr(config, name)
    require(
        len(value) == 2 and value[0] <= value[1],
        f"{name} must be a (min, max) pair with min <= max, got {value!r}",
    )
    require(
        value[0] >= low and (high is None or value[1] <= high),
        f"{name} must lie within [{low}, {high if high is not None else 'inf'}], got {value!r}",
    )


@dataclass(frozen=True)
class SceneConfig:
    """How one synthetic sequence looks and moves.

    The defaults give UAVDT-like footage: 15-35 vehicles in view, mostly cars, 10-40 px boxes
    (down to about 8 px at the highest altitude), a slowly drifting camera. ``fast=True`` uses
    the ``fast_*`` ranges: quick pans, strong rotation and zoom changes and more jitter, which is
    what breaks trackers without camera-motion compensation.
    """

    frames: int = 150
    image_width: int = 1024
    image_height: int = 540
    fast: bool = False
    zoom: tuple[float, float] = (0.7, 2.2)
    """Base zoom (image px per world px) is drawn log-uniformly from this range per sequence;
    lower means higher altitude and smaller vehicles."""
    vehicles_in_view: tuple[float, float] = (15.0, 35.0)
    """Target mean number of moving vehicles in view (sets the traffic headway)."""
    category_weights: tuple[float, float, float] = (0.88, 0.07, 0.05)
    """Share of car, truck, bus among moving vehicles."""
    pan_speed: tuple[float, float] = (0.5, 2.5)
    fast_pan_speed: tuple[float, float] = (6.0, 14.0)
    """Typical camera pan speed in image px per frame (the path is a smooth Lissajous curve)."""
    rotation_amplitude: tuple[float, float] = (0.03, 0.25)
    fast_rotation_amplitude: tuple[float, float] = (0.25, 0.7)
    """Amplitude (radians) of the slow camera rotation."""
    zoom_amplitude: tuple[float, float] = (0.03, 0.12)
    fast_zoom_amplitude: tuple[float, float] = (0.12, 0.3)
    """Amplitude of the zoom oscillation, as a log factor (0.1 = +-10 %)."""
    jitter: float = 0.3
    fast_jitter: float = 1.2
    """Standard deviation (image px) of the per-frame translation jitter (platform shake)."""
    slow_lane_probability: float = 0.15
    """Chance that a lane is congested (vehicles crawl at 0.1-0.5 world px per frame)."""
    bridge_probability: float = 0.7
    parking_lot_probability: float = 0.6
    decoys: int = 4
    """World-fixed vehicle-like marks (road arrows, roof units) that a detector fires on."""
    min_visibility: float = 0.1
    """Boxes less visible than this are not annotated (e.g. a car under a bridge)."""

    def __post_init__(self) -> None:
        require(
            isinstance(self.frames, int) and self.frames >= 2,
            f"frames must be an integer >= 2, got {self.frames!r}",
        )
        require(
            self.image_width >= 64 and self.image_height >= 64,
            f"image size must be at least 64x64, got {self.image_width}x{self.image_height}",
        )
        _check_range(self, "zoom", 0.1, 10.0)
        _check_range(self, "vehicles_in_view", 0.0)
        for name in (
            "pan_speed",
            "fast_pan_speed",
            "rotation_amplitude",
            "fast_rotation_amplitude",
            "zoom_amplitude",
            "fast_zoom_amplitude",
        ):
            _check_range(self, name, 0.0)
        weights = self.category_weights
        require(
            len(weights) == 3 and min(weights) >= 0 and sum(weights) > 0,
            f"category_weights must be three non-negative shares, got {weights!r}",
        )
        require_fractions(self, (
            "slow_lane_probability",
            "bridge_probability",
            "parking_lot_probability",
            "min_visibility",
        ))
        require(self.jitter >= 0 and self.fast_jitter >= 0, "jitter must be >= 0")
        require(
            isinstance(self.decoys, int) and self.decoys >= 0,
            f"decoys must be an integer >= 0, got {self.decoys!r}",
        )


@dataclass
class Scene:
    """One simulated sequence: build it with :func:`simulate_scene`, draw with :func:`render_frame`.

    Tables (image coordinates, 1-based frames; boxes are the full object extent clipped to the
    image):

    - ``truth``: frame, id, left, top, width, height, category, visibility, occlusion_visibility,
      in_view: every moving vehicle overlapping the image. ``occlusion_visibility`` is the share
      of its footprint not hidden by trees, bridges or vehicles drawn over it; ``in_view`` the
      share of its box inside the image; ``visibility`` their product. Ids are numbered 1.. in
      order of first appearance.
    - ``parked``: the same columns for the parked vehicles in dense areas (ids from 1,000,001).
    - ``dense_areas``: frame, region, left, top, width, height: boxes around the parking lots.
    - ``decoys``: frame, decoy, left, top, width, height: the vehicle-like marks.
    """

    config: SceneConfig
    texture: np.ndarray
    occluder_mask: np.ndarray
    world_to_image: np.ndarray
    truth: pd.DataFrame
    parked: pd.DataFrame
    dense_areas: pd.DataFrame
    decoys: pd.DataFrame
    zoom: float
    _draw: pd.DataFrame
    _draw_starts: np.ndarray

    @property
    def frames(self) -> int:
        return self.config.frames

    def annotated(self, max_out_of_view: float = 0.5) -> pd.DataFrame:
        """The truth rows an annotator labels: at most ``max_out_of_view`` of the box outside the
        image and at least ``config.min_visibility`` of the vehicle visible (UAVDT's rules)."""
        truth = self.truth
        keep = (truth["in_view"].to_numpy() >= 1.0 - max_out_of_view) & (
            truth["occlusion_visibility"].to_numpy() >= self.config.min_visibility
        )
        return truth[keep].reset_index(drop=True)

    @property
    def camera_motion(self) -> np.ndarray:
        """(frames, 2, 3): entry k-1 maps image coordinates of frame k-1 to frame k."""
        return camera_motion_from_poses(self.world_to_image)


# --------------------------------------------------------------------------------------------
# affine helpers


def _to3(affines: np.ndarray) -> np.ndarray:
    out = np.zeros((*affines.shape[:-2], 3, 3))
    out[..., :2, :] = affines
    out[..., 2, 2] = 1.0
    return out


def camera_motion_from_poses(world_to_image: np.ndarray) -> np.ndarray:
    """Frame-to-frame image motion (frames, 2, 3) from per-frame world-to-image affines."""
    poses = _to3(np.asarray(world_to_image, dtype=np.float64))
    motion = poses[1:] @ np.linalg.inv(poses[:-1])
    identity = np.eye(3)[None]
    return np.concatenate([identity, motion])[:, :2, :]


def cumulative_motion(camera_motion: np.ndarray) -> np.ndarray:
    """(frames, 3, 3): entry k-1 maps image coordinates of frame 1 to frame k."""
    motion = _to3(np.asarray(camera_motion, dtype=np.float64))
    out = np.empty_like(motion)
    out[0] = np.eye(3)
    for index in range(1, len(motion)):
        out[index] = motion[index] @ out[index - 1]
    return out


def _apply(affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (..., 2, 3) affines to (..., 2) points (broadcasting)."""
    return np.einsum("...ij,...j->...i", affine[..., :, :2], points) + affine[..., :, 2]


# --------------------------------------------------------------------------------------------
# camera


def _camera_poses(config: SceneConfig, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Per-frame world-to-image affines (frames, 2, 3) around a world origin, and the base zoom."""
    fast = config.fast
    frames = np.arange(config.frames, dtype=np.float64)
    low, high = config.zoom
    zoom0 = math.exp(rng.uniform(math.log(low), math.log(high)))
    zoom_amp = rng.uniform(*(config.fast_zoom_amplitude if fast else config.zoom_amplitude))
    zoom_period = rng.uniform(150, 400) if fast else rng.uniform(300, 900)
    zoom = zoom0 * np.exp(
        zoom_amp * np.sin(2 * np.pi * frames / zoom_period + rng.uniform(0, 2 * np.pi))
    )

    rot_amp = rng.uniform(*(config.fast_rotation_amplitude if fast else config.rotation_amplitude))
    rot_period = rng.uniform(150, 450) if fast else rng.uniform(400, 1200)
    angle = rng.uniform(0, 2 * np.pi) + rot_amp * np.sin(
        2 * np.pi * frames / rot_period + rng.uniform(0, 2 * np.pi)
    )

    speed = rng.uniform(*(config.fast_pan_speed if fast else config.pan_speed)) / zoom0
    centre = np.zeros((config.frames, 2))
    for axis in range(2):
        period = rng.uniform(200, 500) if fast else rng.uniform(500, 1400)
        omega = 2 * np.pi / period
        # amplitude * omega = speed, so the pan speed peaks at ``speed`` world px per frame
        amplitude = speed / omega * rng.uniform(0.6, 1.0)
        centre[:, axis] = amplitude * np.sin(omega * frames + rng.uniform(0, 2 * np.pi))

    jitter = (config.fast_jitter if fast else config.jitter) * rng.standard_normal(
        (config.frames, 2)
    )
    cos, sin = np.cos(angle), np.sin(angle)
    linear = (
        np.stack([np.stack([cos, -sin], -1), np.stack([sin, cos], -1)], -2) * zoom[:, None, None]
    )
    image_centre = np.array([config.image_width / 2, config.image_height / 2])
    translation = image_centre + jitter - np.einsum("fij,fj->fi", linear, centre)
    return np.concatenate([linear, translation[:, :, None]], axis=2), zoom0


def _view_corners_world(poses: np.ndarray, width: int, height: int) -> np.ndarray:
    corners = np.array([[0, 0], [width, 0], [width, height], [0, height]], dtype=np.float64)
    inverse = np.linalg.inv(_to3(poses))[:, :2, :]
    return _apply(inverse[:, None], corners[None])  # (frames, 4, 2)


# --------------------------------------------------------------------------------------------
# world: roads, lanes, texture


@dataclass(frozen=True)
class _Road:
    point: np.ndarray
    direction: np.ndarray
    lanes: int  # per direction

    @property
    def normal(self) -> np.ndarray:  # right-hand side when facing ``direction`` (y down)
        return np.array([-self.direction[1], self.direction[0]])

    @property
    def half_width(self) -> float:
        return self.lanes * _LANE_WIDTH + 3.0


def _unit(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def _make_roads(rng: np.random.Generator, centre: np.ndarray, extent: float) -> list[_Road]:
    base = rng.uniform(0, np.pi)
    roads = []
    for angle, count in (
        (base, int(rng.integers(2, 4))),
        (base + np.pi / 2, int(rng.integers(1, 3))),
    ):
        direction = _unit(angle)
        normal = np.array([-direction[1], direction[0]])
        offsets = np.cumsum(rng.uniform(280, 650, count))
        offsets -= offsets.mean() + rng.uniform(-120, 120)
        for offset in offsets:
            roads.append(_Road(centre + normal * offset, direction, int(rng.integers(1, 3))))
    if rng.random() < 0.5:
        direction = _unit(base + rng.uniform(0.5, 1.0) * rng.choice([-1, 1]))
        roads.append(_Road(centre + rng.uniform(-0.2, 0.2, 2) * extent, direction, 1))
    return roads


def _distance_to_roads(points: np.ndarray, roads: list[_Road]) -> np.ndarray:
    """(N, roads) distance of each point to each road's centre line."""
    if not roads:
        return np.full((len(points), 0), np.inf)
    normals = np.stack([road.normal for road in roads])
    anchors = np.stack([road.point for road in roads])
    return np.abs(np.einsum("nrk,rk->nr", points[:, None, :] - anchors[None], normals))


def _noise(
    rng: np.random.Generator, shape: tuple[int, int], cell: int, amplitude: float
) -> np.ndarray:
    small = rng.standard_normal(
        (max(2, shape[0] // cell + 2), max(2, shape[1] // cell + 2))
    ).astype(np.float32)
    return cv2.resize(small, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC) * amplitude


def _poly(points: np.ndarray) -> np.ndarray:
    """Float polygon -> OpenCV fixed-point (shift 4) int32 points, for sub-pixel drawing."""
    return np.round(np.asarray(points) * 16).astype(np.int32).reshape(-1, 1, 2)


def _rect(centre: np.ndarray, direction: np.ndarray, length: float, width: float) -> np.ndarray:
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


def _fill(image: np.ndarray, polygon: np.ndarray, colour) -> None:
    cv2.fillConvexPoly(image, _poly(polygon), tuple(float(c) for c in colour), cv2.LINE_AA, 4)


def _paint_ground(
    rng: np.random.Generator, size: tuple[int, int], roads: list[_Road]
) -> np.ndarray:
    height, width = size
    # Fields: a blocky patchwork (many straight edges and corners for optical flow) with texture.
    field_colours = np.array(
        [
            (60, 110, 80),
            (70, 130, 110),
            (80, 140, 150),
            (60, 100, 120),
            (90, 150, 130),
            (110, 150, 160),
            (50, 90, 70),
        ],
        dtype=np.float32,
    )
    cells = rng.integers(0, len(field_colours), (height // 90 + 2, width // 130 + 2))
    patch = field_colours[cells] + rng.uniform(-12, 12, (*cells.shape, 3)).astype(np.float32)
    ground = cv2.resize(patch, (width, height), interpolation=cv2.INTER_NEAREST)
    ground += (_noise(rng, size, 24, 9.0) + _noise(rng, size, 4, 6.0))[:, :, None]
    ground = np.clip(ground, 0, 255).astype(np.uint8)

    # Roofs: rectangles with a ridge, away from the roads.
    count = int(width * height / 40000)
    centres = rng.uniform([0, 0], [width, height], (count, 2))
    dims = rng.uniform([30, 20], [90, 60], (count, 2))
    clearance = _distance_to_roads(centres, roads) - np.array([r.half_width for r in roads])[None]
    keep = (clearance.min(axis=1) if roads else np.full(count, np.inf)) > dims.max(axis=1) * 0.6 + 8
    roof_colours = np.array(
        [(70, 70, 150), (150, 150, 150), (60, 80, 110), (200, 200, 205), (90, 110, 130)],
        dtype=np.float64,
    )
    for centre, (length, breadth), angle, colour in zip(
        centres[keep],
        dims[keep],
        rng.uniform(0, np.pi, count)[keep],
        roof_colours[rng.integers(0, len(roof_colours), count)][keep],
        strict=True,
    ):
        direction = _unit(angle)
        _fill(ground, _rect(centre, direction, length + 4, breadth + 4), (40, 40, 45))
        _fill(ground, _rect(centre, direction, length, breadth), colour)
        _fill(
            ground,
            _rect(
                centre + np.array([-direction[1], direction[0]]) * breadth / 4,
                direction,
                length,
                breadth / 2,
            ),
            colour * 0.8,
        )
    # Roads: asphalt, edge lines, dashed lane lines, a solid centre line.
    reach = float(np.hypot(width, height))
    for road in roads:
        d, n = road.direction, road.normal
        start, end = road.point - d * reach, road.point + d * reach
        _fill(
            ground,
            np.array(
                [
                    start + n * road.half_width,
                    end + n * road.half_width,
                    end - n * road.half_width,
                    start - n * road.half_width,
                ]
            ),
            (88, 90, 92),
        )
        for side in (-1, 1):
            offset = n * side * (road.half_width - 1.5)
            cv2.line(
                ground,
                tuple(_poly(start + offset).ravel()),
                tuple(_poly(end + offset).ravel()),
                (215, 215, 215),
                1,
                cv2.LINE_AA,
                4,
            )
        cv2.line(
            ground,
            tuple(_poly(start).ravel()),
            tuple(_poly(end).ravel()),
            (60, 200, 230),
            1,
            cv2.LINE_AA,
            4,
        )
        if road.lanes > 1:
            marks = np.arange(-reach, reach, 24.0)
            for side in (-1, 1):
                offset = n * side * _LANE_WIDTH
                for s in marks:
                    a, b = road.point + d * s + offset, road.point + d * (s + 10) + offset
                    cv2.line(
                        ground,
                        tuple(_poly(a).ravel()),
                        tuple(_poly(b).ravel()),
                        (225, 225, 225),
                        1,
                        cv2.LINE_AA,
                        4,
                    )
    return ground


# --------------------------------------------------------------------------------------------
# traffic


def _lane_distance(
    frames: np.ndarray, speed: float, wave: float, period: float, phase: float
) -> np.ndarray:
    """Distance driven by frame ``t`` when the lane's speed is speed * (1 + wave * sin(...))."""
    omega = 2 * np.pi / period
    return speed * (frames + wave / omega * (np.cos(phase) - np.cos(omega * frames + phase)))


def _simulate_traffic(
    rng, config: SceneConfig, roads: list[_Road], poses: np.ndarray, reach: float
):
    """Per-vehicle static attributes and per-(vehicle, frame) world poses of the moving traffic."""
    frames = np.arange(config.frames, dtype=np.float64)
    # Lane length in view, averaged over a few frames, sets the headway for the target density.
    probes = poses[np.linspace(0, config.frames - 1, 5).round().astype(int)]
    lanes = []
    for road in roads:
        speed_forward, speed_backward = rng.uniform(1.0, 3.5, 2)
        for side, base_speed in ((1, speed_forward), (-1, speed_backward)):
            for lane in range(road.lanes):
                direction = road.direction * side
                offset = road.normal * side * (lane + 0.5) * _LANE_WIDTH
                slow = rng.random() < config.slow_lane_probability
                speed = rng.uniform(0.1, 0.5) if slow else base_speed * rng.uniform(0.85, 1.1)
                travel = _lane_distance(
                    frames,
                    speed,
                    rng.uniform(0.05, 0.2),
                    rng.uniform(150, 500),
                    rng.uniform(0, 2 * np.pi),
                )
                samples = road.point + offset + direction * np.arange(-reach, reach, 8.0)[:, None]
                image = _apply(probes[:, None], samples[None])
                inside = (
                    (image[..., 0] >= 0)
                    & (image[..., 0] < config.image_width)
                    & (image[..., 1] >= 0)
                    & (image[..., 1] < config.image_height)
                )
                lanes.append((road.point + offset, direction, travel, 8.0 * inside.sum() / 5))
    in_view = sum(lane[3] for lane in lanes)
    target = rng.uniform(*config.vehicles_in_view)
    headway = in_view / max(target, 1e-6)

    weights = np.asarray(config.category_weights, dtype=np.float64)
    weights /= weights.sum()
    records, paths = [], []
    for anchor, direction, travel, _ in lanes:
        start = -reach - travel[-1] - 60
        count = int((2 * reach + travel[-1] + 60) / max(headway * 0.3, 20.0)) + 4
        categories = rng.choice(CATEGORIES, size=count, p=weights)
        lengths = np.array([rng.uniform(*_FOOTPRINT[c][0]) for c in categories])
        widths = np.array([rng.uniform(*_FOOTPRINT[c][1]) for c in categories])
        minimum = np.maximum(lengths, np.roll(lengths, 1)) + 6.0
        gaps = minimum + rng.exponential(max(headway - minimum.mean(), 1.0), count)
        positions = start + np.cumsum(gaps)
        keep = positions < reach
        colours = _BODY_COLOURS[rng.integers(0, len(_BODY_COLOURS), count)] * rng.uniform(
            0.85, 1.1, (count, 1)
        )
        for index in np.flatnonzero(keep):
            records.append(
                (categories[index], lengths[index], widths[index], *np.clip(colours[index], 0, 255))
            )
            paths.append((anchor, direction, positions[index], travel))
    vehicles = pd.DataFrame(records, columns=["category", "length", "width", "b", "g", "r"])
    count = len(paths)
    centres = np.empty((count, config.frames, 2))
    directions = np.empty((count, 2))
    for index, (anchor, direction, position, travel) in enumerate(paths):
        centres[index] = anchor + direction * (position + travel)[:, None]
        directions[index] = direction
    return vehicles, centres, directions


# --------------------------------------------------------------------------------------------
# boxes, visibility


_SAMPLE_U = np.repeat(np.linspace(-0.4, 0.4, 5), 3)
_SAMPLE_V = np.tile(np.linspace(-0.33, 0.33, 3), 5)


def _footprint_corners(centres, directions, lengths, widths) -> np.ndarray:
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


def _image_boxes(corners_image: np.ndarray, width: int, height: int):
    """Amodal xyxy boxes of projected corners, their clipped tlwh boxes and the share inside."""
    x1, y1 = corners_image[..., 0].min(-1), corners_image[..., 1].min(-1)
    x2, y2 = corners_image[..., 0].max(-1), corners_image[..., 1].max(-1)
    cx1, cy1 = np.clip(x1, 0, width), np.clip(y1, 0, height)
    cx2, cy2 = np.clip(x2, 0, width), np.clip(y2, 0, height)
    area = np.maximum((x2 - x1) * (y2 - y1), 1e-9)
    inside = np.clip((cx2 - cx1) * (cy2 - cy1) / area, 0.0, 1.0)
    return np.stack([cx1, cy1, cx2 - cx1, cy2 - cy1], -1), inside


def _lookup(mask: np.ndarray, points: np.ndarray) -> np.ndarray:
    x = np.clip(np.round(points[..., 0]).astype(np.int64), 0, mask.shape[1] - 1)
    y = np.clip(np.round(points[..., 1]).astype(np.int64), 0, mask.shape[0] - 1)
    return mask[y, x] > 0


def _sample_points(centres, directions, lengths, widths) -> np.ndarray:
    normals = np.stack([-directions[:, 1], directions[:, 0]], -1)
    return (
        centres[:, None]
        + directions[:, None] * (_SAMPLE_U[None] * lengths[:, None])[..., None]
        + normals[:, None] * (_SAMPLE_V[None] * widths[:, None])[..., None]
    )


def _vehicle_cover(
    frames, boxes_xyxy, order, centres, directions, lengths, widths, points
) -> np.ndarray:
    """(rows, samples) True where a sample point of a row is under a vehicle drawn after it."""
    covered = np.zeros(points.shape[:2], dtype=bool)
    boundaries = np.flatnonzero(np.diff(frames)) + 1
    pairs_i, pairs_j = [], []
    for rows in np.split(np.arange(len(frames)), boundaries):
        if len(rows) < 2:
            continue
        box = boxes_xyxy[rows]
        overlap = (
            np.minimum(box[:, None, 2], box[None, :, 2])
            > np.maximum(box[:, None, 0], box[None, :, 0])
        ) & (
            np.minimum(box[:, None, 3], box[None, :, 3])
            > np.maximum(box[:, None, 1], box[None, :, 1])
        )
        overlap &= order[rows][None, :] > order[rows][:, None]
        i, j = np.nonzero(overlap)
        pairs_i.append(rows[i])
        pairs_j.append(rows[j])
    if not pairs_i:
        return covered
    i, j = np.concatenate(pairs_i), np.concatenate(pairs_j)
    if len(i) == 0:
        return covered
    relative = points[i] - centres[j][:, None]
    along = np.einsum("psk,pk->ps", relative, directions[j])
    normals = np.stack([-directions[j, 1], directions[j, 0]], -1)
    across = np.einsum("psk,pk->ps", relative, normals)
    inside = (np.abs(along) <= lengths[j][:, None] / 2) & (np.abs(across) <= widths[j][:, None] / 2)
    np.logical_or.at(covered, i, inside)
    return covered


# --------------------------------------------------------------------------------------------
# the scene


def simulate_scene(config: SceneConfig | None = None, seed: int = 0) -> Scene:
    """Simulate one sequence: world, traffic, camera and per-frame truth (no pixels yet).

    Deterministic for ``(config, seed)``. Rendering happens on demand in :func:`render_frame`.
    """
    config = config or SceneConfig()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5F7A]))
    width, height = config.image_width, config.image_height
    poses, zoom0 = _camera_poses(config, rng)

    # Place the world so that every view lies inside the texture with a margin.
    corners = _view_corners_world(poses, width, height).reshape(-1, 2)
    margin = 80.0
    low = corners.min(0) - margin
    poses = poses.copy()
    poses[:, :, 2] += np.einsum("fij,j->fi", poses[:, :, :2], low)
    world_w, world_h = (np.ceil(corners.max(0) - low + margin)).astype(int)
    world_size = (int(world_h), int(world_w))
    centre = np.array([world_w / 2, world_h / 2])
    reach = float(np.hypot(world_w, world_h)) / 2 + 60

    roads = _make_roads(rng, centre, float(min(world_w, world_h)))
    texture = _paint_ground(rng, world_size, roads)
    occluders = np.zeros(world_size, dtype=np.uint8)
    lots = _add_parking_lots(rng, config, texture, roads, world_size)
    parked_world = _park_vehicles(rng, texture, lots)
    _add_occluders(rng, config, texture, occluders, roads, world_size, reach)

    vehicles, centres, directions = _simulate_traffic(rng, config, roads, poses, reach)
    truth, draw = _moving_truth(config, poses, vehicles, centres, directions, occluders)
    parked = _static_truth(config, poses, parked_world, occluders)
    dense = _dense_area_boxes(config, poses, lots)
    decoys = _add_decoys(rng, config, texture, poses, roads)
    starts = np.searchsorted(draw["frame"].to_numpy(), np.arange(1, config.frames + 2))
    return Scene(
        config=config,
        texture=texture,
        occluder_mask=occluders,
        world_to_image=poses,
        truth=truth,
        parked=parked,
        dense_areas=dense,
        decoys=decoys,
        zoom=zoom0,
        _draw=draw,
        _draw_starts=starts,
    )


def _moving_truth(config, poses, vehicles, centres, directions, occluders):
    width, height = config.image_width, config.image_height
    count = len(vehicles)
    if count == 0:
        empty = pd.DataFrame(
            {name: np.zeros(0) for name in (*_TRUTH_COLUMNS, "occlusion_visibility", "in_view")}
        )
        return empty.astype(
            {"frame": np.int32, "id": np.int32, "category": np.int16}
        ), _empty_draw()
    image_centres = _apply(poses[None], centres)
    zoom = np.sqrt(np.abs(np.linalg.det(poses[:, :, :2])))
    reach = zoom[None] * vehicles["length"].to_numpy()[:, None]
    near = (
        (image_centres[..., 0] > -reach)
        & (image_centres[..., 0] < width + reach)
        & (image_centres[..., 1] > -reach)
        & (image_centres[..., 1] < height + reach)
    )
    vehicle, frame = np.nonzero(near)
    order = np.lexsort((vehicle, frame))
    vehicle, frame = vehicle[order], frame[order]
    lengths = vehicles["length"].to_numpy()[vehicle]
    widths = vehicles["width"].to_numpy()[vehicle]
    world_centres = centres[vehicle, frame]
    dirs = directions[vehicle]
    corners = _footprint_corners(world_centres, dirs, lengths, widths)
    corners_image = _apply(poses[frame][:, None], corners)
    boxes, in_view = _image_boxes(corners_image, width, height)
    touching = in_view > 0
    points = _sample_points(world_centres, dirs, lengths, widths)
    hidden = _lookup(occluders, points)
    xyxy = np.concatenate([boxes[:, :2], boxes[:, :2] + boxes[:, 2:]], 1)
    hidden |= _vehicle_cover(frame, xyxy, vehicle, world_centres, dirs, lengths, widths, points)
    occlusion_visibility = 1.0 - hidden.mean(axis=1)

    draw = pd.DataFrame({"frame": frame + 1, "vehicle": vehicle})
    for axis in range(4):
        draw[f"x{axis}"] = corners[:, axis, 0]
        draw[f"y{axis}"] = corners[:, axis, 1]
    draw["dx"], draw["dy"] = dirs[:, 0], dirs[:, 1]
    draw["length"], draw["width"] = lengths, widths
    for channel in "bgr":
        draw[channel] = vehicles[channel].to_numpy()[vehicle]
    draw["category"] = vehicles["category"].to_numpy()[vehicle]
    draw = draw[touching].reset_index(drop=True)

    keep = touching
    first_frame = pd.Series(frame[keep]).groupby(vehicle[keep]).min()
    first_left = pd.Series(boxes[keep, 0]).groupby(vehicle[keep]).first()
    ranking = pd.DataFrame({"first": first_frame, "left": first_left}).sort_values(
        ["first", "left"], kind="stable"
    )
    new_id = np.zeros(count, dtype=np.int32)
    new_id[ranking.index.to_numpy()] = np.arange(1, len(ranking) + 1)
    truth = pd.DataFrame(
        {
            "frame": (frame[keep] + 1).astype(np.int32),
            "id": new_id[vehicle[keep]],
            "left": boxes[keep, 0],
            "top": boxes[keep, 1],
            "width": boxes[keep, 2],
            "height": boxes[keep, 3],
            "category": vehicles["category"].to_numpy()[vehicle[keep]].astype(np.int16),
            "visibility": occlusion_visibility[keep] * in_view[keep],
            "occlusion_visibility": occlusion_visibility[keep],
            "in_view": in_view[keep],
        }
    )
    draw["id"] = new_id[draw["vehicle"].to_numpy()]
    truth = truth.sort_values(["frame", "id"], kind="stable", ignore_index=True)
    return truth, draw


def _empty_draw() -> pd.DataFrame:
    columns = [
        "frame",
        "vehicle",
        *[f"{a}{i}" for i in range(4) for a in "xy"],
        "dx",
        "dy",
        "length",
        "width",
        "b",
        "g",
        "r",
        "category",
        "id",
    ]
    return pd.DataFrame(
        {name: np.zeros(0, dtype=np.int64 if name == "frame" else np.float64) for name in columns}
    )


def _add_parking_lots(
    rng, config: SceneConfig, texture, roads, world_size
) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """Paint parking lots next to roads; returns (centre, direction, length, depth) per lot."""
    lots = []
    if not roads or rng.random() >= config.parking_lot_probability:
        return lots
    height, width = world_size
    for _ in range(int(rng.integers(1, 3))):
        for _attempt in range(12):
            road = roads[int(rng.integers(0, len(roads)))]
            length, depth = rng.uniform(110, 220), rng.uniform(55, 80)
            side = rng.choice([-1.0, 1.0])
            along = rng.uniform(-0.3, 0.3) * min(width, height)
            lot_centre = (
                road.point
                + road.direction * along
                + road.normal * side * (road.half_width + 6 + depth / 2)
            )
            corners = _rect(lot_centre, road.direction, length, depth)
            others = [r for r in roads if r is not road]
            if not (0 < lot_centre[0] < width and 0 < lot_centre[1] < height):
                continue
            if others:
                distance = _distance_to_roads(np.vstack([corners, lot_centre]), others)
                if (distance < np.array([r.half_width for r in others])[None] + 6).any():
                    continue
            _fill(texture, corners, (80, 82, 84))
            stalls = np.arange(-length / 2 + 6, length / 2 - 6, 12.0)
            for s in stalls:
                for row in (-1, 1):
                    base = lot_centre + road.direction * s + road.normal * row * depth / 4
                    a, b = base - road.normal * depth / 5, base + road.normal * depth / 5
                    cv2.line(
                        texture,
                        tuple(_poly(a).ravel()),
                        tuple(_poly(b).ravel()),
                        (220, 220, 220),
                        1,
                        cv2.LINE_AA,
                        4,
                    )
            lots.append((lot_centre, road.direction.copy(), length, depth))
            break
    return lots


def _park_vehicles(rng, texture, lots) -> pd.DataFrame:
    """Paint parked cars into the lots (they are part of the ground: static in the world)."""
    records = []
    for centre, direction, length, depth in lots:
        normal = np.array([-direction[1], direction[0]])
        for s in np.arange(-length / 2 + 12, length / 2 - 6, 12.0):
            for row in (-1, 1):
                if rng.random() > 0.85:
                    continue
                car_length, car_width = (
                    rng.uniform(*_FOOTPRINT[1][0]),
                    rng.uniform(*_FOOTPRINT[1][1]),
                )
                car_centre = (
                    centre + direction * s + normal * row * depth / 4 + rng.normal(0, 0.8, 2)
                )
                heading = normal if rng.random() < 0.5 else -normal
                colour = _BODY_COLOURS[rng.integers(0, len(_BODY_COLOURS))]
                _draw_vehicle(
                    texture,
                    _rect(car_centre, heading, car_length, car_width),
                    _rect(
                        car_centre + heading * car_length * 0.22,
                        heading,
                        car_length * 0.18,
                        car_width * 0.8,
                    ),
                    colour,
                    np.array([1.5, 1.5]),
                )
                records.append((*car_centre, *heading, car_length, car_width))
    return pd.DataFrame(records, columns=["cx", "cy", "dx", "dy", "length", "width"])


def _add_occluders(rng, config: SceneConfig, texture, occluders, roads, world_size, reach) -> None:
    """Trees along the roads and in the fields, and bridges across roads (texture and mask)."""
    height, width = world_size
    tree_centres = [rng.uniform([0, 0], [width, height], (int(width * height / 25000), 2))]
    for road in roads:
        count = int(2 * reach / 90)
        along = rng.uniform(-reach, reach, count)
        side = rng.choice([-1.0, 1.0], count)
        offset = road.half_width + rng.uniform(-4, 18, count)
        tree_centres.append(
            road.point + road.direction * along[:, None] + road.normal * (side * offset)[:, None]
        )
    centres = np.vstack(tree_centres)
    inside = (
        (centres[:, 0] > -20)
        & (centres[:, 0] < width + 20)
        & (centres[:, 1] > -20)
        & (centres[:, 1] < height + 20)
    )
    centres = centres[inside]
    radii = rng.uniform(5, 13, len(centres))
    shades = rng.uniform(0.7, 1.2, len(centres))
    for (x, y), radius, shade in zip(centres, radii, shades, strict=True):
        point = (int(round(x * 16)), int(round(y * 16)))
        cv2.circle(
            texture,
            (point[0] + 40, point[1] + 40),
            int(radius * 16),
            (30, 45, 35),
            -1,
            cv2.LINE_AA,
            4,
        )
        cv2.circle(
            texture,
            point,
            int(radius * 16),
            (40 * shade, 95 * shade, 55 * shade),
            -1,
            cv2.LINE_AA,
            4,
        )
        cv2.circle(
            texture,
            (point[0] - int(radius * 5), point[1] - int(radius * 5)),
            int(radius * 7),
            (60 * shade, 130 * shade, 80 * shade),
            -1,
            cv2.LINE_AA,
            4,
        )
        cv2.circle(occluders, point, int(radius * 16), 1, -1, cv2.LINE_8, 4)
    if roads and rng.random() < config.bridge_probability:
        road = roads[int(rng.integers(0, len(roads)))]
        along = rng.uniform(-0.25, 0.25) * min(width, height)
        bridge_centre = road.point + road.direction * along
        span = road.half_width * 2 + 70
        breadth = rng.uniform(22, 40)
        corners = _rect(bridge_centre, road.normal, span, breadth)
        _fill(
            texture,
            _rect(bridge_centre + np.array([3, 3]), road.normal, span, breadth),
            (40, 40, 45),
        )
        _fill(texture, corners, (165, 170, 172))
        for side in (-1, 1):
            edge = road.direction * side * (breadth / 2 - 2)
            a, b = (
                bridge_centre - road.normal * span / 2 + edge,
                bridge_centre + road.normal * span / 2 + edge,
            )
            cv2.line(
                texture,
                tuple(_poly(a).ravel()),
                tuple(_poly(b).ravel()),
                (90, 95, 100),
                2,
                cv2.LINE_AA,
                4,
            )
        cv2.fillConvexPoly(occluders, _poly(corners), 1, cv2.LINE_8, 4)


def _static_truth(config, poses, parked: pd.DataFrame, occluders) -> pd.DataFrame:
    """Per-frame image boxes of world-fixed vehicles (the parked ones)."""
    columns = (*_TRUTH_COLUMNS, "occlusion_visibility", "in_view")
    if parked.empty:
        return pd.DataFrame({name: np.zeros(0) for name in columns}).astype(
            {"frame": np.int32, "id": np.int32, "category": np.int16}
        )
    centres = parked[["cx", "cy"]].to_numpy()
    dirs = parked[["dx", "dy"]].to_numpy()
    lengths, widths = parked["length"].to_numpy(), parked["width"].to_numpy()
    corners = _footprint_corners(centres, dirs, lengths, widths)
    corners_image = _apply(poses[:, None, None], corners[None])  # (frames, cars, 4, 2)
    boxes, in_view = _image_boxes(corners_image, config.image_width, config.image_height)
    occlusion = 1.0 - _lookup(occluders, _sample_points(centres, dirs, lengths, widths)).mean(
        axis=1
    )
    frame, car = np.nonzero(in_view > 0)
    return pd.DataFrame(
        {
            "frame": (frame + 1).astype(np.int32),
            "id": (1_000_001 + car).astype(np.int32),
            "left": boxes[frame, car, 0],
            "top": boxes[frame, car, 1],
            "width": boxes[frame, car, 2],
            "height": boxes[frame, car, 3],
            "category": np.ones(len(frame), dtype=np.int16),
            "visibility": occlusion[car] * in_view[frame, car],
            "occlusion_visibility": occlusion[car],
            "in_view": in_view[frame, car],
        }
    )


def _dense_area_boxes(config, poses, lots) -> pd.DataFrame:
    records = []
    for region, (centre, direction, length, depth) in enumerate(lots, start=1):
        corners = _apply(poses[:, None], _rect(centre, direction, length, depth)[None])
        boxes, in_view = _image_boxes(corners, config.image_width, config.image_height)
        frames = np.flatnonzero((in_view > 0) & (boxes[:, 2] >= 4) & (boxes[:, 3] >= 4))
        records.append(_box_table(frames + 1, region, boxes[frames], "region"))
    return _sorted_boxes(records, "region")


def _add_decoys(rng, config: SceneConfig, texture, poses, roads) -> pd.DataFrame:
    """Paint vehicle-like marks at world places that stay in view for long; returns their boxes."""
    if config.decoys == 0:
        return _sorted_boxes([], "decoy")
    width, height = config.image_width, config.image_height
    candidates = 40 * config.decoys
    anchor_frames = rng.integers(0, config.frames, candidates)
    image_points = rng.uniform(
        [0.1 * width, 0.1 * height], [0.9 * width, 0.9 * height], (candidates, 2)
    )
    inverse = np.linalg.inv(_to3(poses))[:, :2, :]
    world = _apply(inverse[anchor_frames], image_points)
    projected = _apply(poses[:, None], world[None])  # (frames, candidates, 2)
    inside = (
        (projected[..., 0] > 20)
        & (projected[..., 0] < width - 20)
        & (projected[..., 1] > 20)
        & (projected[..., 1] < height - 20)
    )
    visible_frames = inside.sum(axis=0)
    chosen = np.argsort(-visible_frames, kind="stable")[: config.decoys]
    records = []
    for decoy, index in enumerate(chosen, start=1):
        direction = _unit(rng.uniform(0, np.pi))
        length, breadth = rng.uniform(15, 22), rng.uniform(7, 10)
        body = _rect(world[index], direction, length, breadth)
        colour = np.array((200, 200, 200)) if rng.random() < 0.5 else np.array((60, 60, 120))
        _draw_vehicle(
            texture,
            body,
            _rect(world[index] + direction * length * 0.2, direction, length * 0.18, breadth * 0.8),
            colour,
            np.array([1.0, 1.0]),
        )
        corners = _apply(poses[:, None], body[None])
        boxes, in_view = _image_boxes(corners, width, height)
        frames = np.flatnonzero(in_view > 0.5)
        records.append(_box_table(frames + 1, decoy, boxes[frames], "decoy"))
    return _sorted_boxes(records, "decoy")


def _box_table(frames: np.ndarray, number: int, boxes: np.ndarray, name: str) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "frame": frames.astype(np.int32),
            name: np.full(len(frames), number, dtype=np.int32),
            "left": boxes[:, 0],
            "top": boxes[:, 1],
            "width": boxes[:, 2],
            "height": boxes[:, 3],
        }
    )


def _sorted_boxes(parts: list[pd.DataFrame], name: str) -> pd.DataFrame:
    table = (
        pd.concat(parts, ignore_index=True)
        if parts
        else _box_table(np.zeros(0), 0, np.zeros((0, 4)), name)
    )
    return table.sort_values(["frame", name], kind="stable", ignore_index=True)


# --------------------------------------------------------------------------------------------
# rendering


def _draw_vehicle(image, body, windshield, colour, shadow_offset) -> None:
    _fill(image, body + shadow_offset, (35, 38, 40))
    _fill(image, body, colour)
    dark = np.asarray(colour, dtype=np.float64) * 0.35 + 10
    _fill(image, windshield, dark)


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
    rows = scene._draw.iloc[scene._draw_starts[frame - 1] : scene._draw_starts[frame]]
    if rows.empty:
        return image
    background = image.copy()
    values = rows[[f"{a}{i}" for i in range(4) for a in "xy"]].to_numpy().reshape(-1, 4, 2)
    bodies = _apply(pose[None, None], values)
    directions = rows[["dx", "dy"]].to_numpy()
    lengths = rows["length"].to_numpy()
    centres_world = values.mean(axis=1)
    fronts_world = _footprint_corners(
        centres_world + directions * (lengths * 0.22)[:, None],
        directions,
        lengths * 0.18,
        rows["width"].to_numpy() * 0.8,
    )
    fronts = _apply(pose[None, None], fronts_world)
    cargo = rows["category"].to_numpy() > 1
    backs_world = _footprint_corners(
        centres_world - directions * (lengths * 0.12)[:, None],
        directions,
        lengths * 0.6,
        rows["width"].to_numpy() * 0.85,
    )
    backs = _apply(pose[None, None], backs_world)
    shadow = pose[:, :2] @ np.array([1.5, 1.5])
    colours = rows[["b", "g", "r"]].to_numpy()
    for index in range(len(rows)):
        _draw_vehicle(image, bodies[index], fronts[index], colours[index], shadow)
        if cargo[index]:
            _fill(image, backs[index], np.minimum(colours[index] * 1.1 + 20, 255))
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
    for frame in range(1, scene.frames + 1):
        yield render_frame(scene, frame)


# --------------------------------------------------------------------------------------------
# detector simulation


@dataclass(frozen=True)
class DetectionConfig:
    """A simulated detector. Sizes are sqrt(width * height) of the box in pixels.

    Recall: a box is found with stationary probability
    ``recall_max * sigmoid((size - recall_size_mid) / recall_size_scale)
    * sigmoid((visibility - recall_visibility_mid) / recall_visibility_scale)``; misses come in
    bursts of mean length ``mean_miss_run`` (a per-track on/off Markov chain with that
    stationary probability). Raising ``recall_size_mid`` loses more small objects.

    Score: ``score_floor + (score_max - score_floor) * sigmoid((size - score_size_mid) /
    score_size_scale)``, times ``(1 - visibility_weight + visibility_weight * visibility)``, plus
    a per-track offset and per-frame noise. With the defaults a 12 px box scores about 0.25, a
    22 px box 0.5 and a 35 px box about 0.85, so small or occluded objects mostly fall below 0.5.
    """

    recall_max: float = 0.97
    recall_size_mid: float = 10.0
    recall_size_scale: float = 2.5
    recall_visibility_mid: float = 0.35
    recall_visibility_scale: float = 0.1
    mean_miss_run: float = 4.0
    score_floor: float = 0.12
    score_max: float = 0.95
    score_size_mid: float = 22.0
    score_size_scale: float = 6.0
    visibility_weight: float = 0.6
    score_track_sd: float = 0.08
    score_frame_sd: float = 0.06
    centre_noise: float = 0.04
    """Standard deviation of the box centre error, as a share of the box size."""
    size_noise: float = 0.06
    """Standard deviation of the log width/height error."""
    category_confusion: float = 0.05
    """Chance that a detection reports a wrong category."""
    false_positives_per_frame: float = 2.0
    """Mean number (Poisson) of random, one-frame false positives per frame."""
    false_positive_score: tuple[float, float] = (1.5, 6.0)
    """Beta(a, b) parameters of random false-positive scores (mean a / (a + b))."""
    false_sources: int = 4
    """Persistent false sources per sequence: world-fixed places that fire for a long time."""
    source_frames: tuple[int, int] = (100, 600)
    """Range of each false source's life in frames (shortened only by the sequence or the view)."""
    source_fire_rate: float = 0.8
    source_score: tuple[float, float] = (0.2, 0.7)
    """Range of each false source's mean score."""

    def __post_init__(self) -> None:
        require_fractions(self, (
            "recall_max",
            "recall_visibility_mid",
            "score_floor",
            "score_max",
            "visibility_weight",
            "category_confusion",
            "source_fire_rate",
        ))
        for name in ("recall_size_scale", "recall_visibility_scale", "score_size_scale"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in (
            "score_track_sd",
            "score_frame_sd",
            "centre_noise",
            "size_noise",
            "false_positives_per_frame",
        ):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)!r}")
        require(
            self.mean_miss_run >= 1.0,
            f"mean_miss_run must be >= 1 frame, got {self.mean_miss_run!r}",
        )
        require(self.score_floor <= self.score_max, "score_floor must not exceed score_max")
        require(min(self.false_positive_score) > 0, "false_positive_score parameters must be > 0")
        require(
            isinstance(self.false_sources, int) and self.false_sources >= 0,
            "false_sources must be an integer >= 0",
        )
        require(
            self.source_frames[0] >= 1 and self.source_frames[0] <= self.source_frames[1],
            f"source_frames must be (min, max) with 1 <= min <= max, got {self.source_frames!r}",
        )
        require(
            0.0 <= self.source_score[0] <= self.source_score[1] <= 1.0,
            f"source_score must be (min, max) within [0, 1], got {self.source_score!r}",
        )

    def replace(self, **changes) -> DetectionConfig:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return DetectionConfig(**values)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def _markov_on(
    frames: np.ndarray,
    tracks: np.ndarray,
    stationary: np.ndarray,
    mean_off: float,
    uniforms: np.ndarray,
) -> np.ndarray:
    """Bursty on/off states for rows sorted by (track, frame).

    Each track is a two-state Markov chain whose per-row stationary probability of being on is
    ``stationary``: P(off -> on) = 1 / mean_off, P(on -> off) = P(off -> on) * (1 - p) / p. A
    track's first row, and a row after a gap in its frames, start from the stationary draw.
    """
    on = np.zeros(len(frames), dtype=bool)
    if len(frames) == 0:
        return on
    p = np.clip(stationary, 1e-6, 1.0)
    wake = 1.0 / mean_off
    sleep = np.minimum(wake * (1 - p) / p, 1.0)
    restart = np.ones(len(frames), dtype=bool)
    restart[1:] = (tracks[1:] != tracks[:-1]) | (frames[1:] != frames[:-1] + 1)
    # Walk the rows by their step within the run, all runs at once.
    run_start = np.maximum.accumulate(np.where(restart, np.arange(len(frames)), 0))
    step = np.arange(len(frames)) - run_start
    order = np.argsort(step, kind="stable")
    boundaries = np.searchsorted(step[order], np.arange(step.max() + 2))
    first = order[boundaries[0] : boundaries[1]]
    on[first] = uniforms[first] < p[first]
    for k in range(1, step.max() + 1):
        rows = order[boundaries[k] : boundaries[k + 1]]
        previous = on[rows - 1]
        on[rows] = np.where(previous, uniforms[rows] >= sleep[rows], uniforms[rows] < wake)
    return on


def camera_motion_array(camera_motion, frames: int) -> np.ndarray:
    """Normalise a camera motion given as None (static), an (F, 2, 3) array, or a table with
    columns frame, a00, a01, a02, a10, a11, a12 into an array of shape (frames, 2, 3)."""
    out = np.tile(np.array([[1.0, 0, 0], [0, 1.0, 0]]), (frames, 1, 1))
    if camera_motion is None:
        return out
    if isinstance(camera_motion, pd.DataFrame):
        table = camera_motion
        values = (
            table[["a00", "a01", "a02", "a10", "a11", "a12"]]
            .to_numpy(dtype=np.float64)
            .reshape(-1, 2, 3)
        )
        index = table["frame"].to_numpy(dtype=np.int64) - 1
        ok = (index >= 0) & (index < frames)
        out[index[ok]] = values[ok]
        out[0] = np.array([[1.0, 0, 0], [0, 1.0, 0]])
        return out
    array = np.asarray(camera_motion, dtype=np.float64)
    if array.ndim != 3 or array.shape[1:] != (2, 3):
        raise ValueError(f"camera_motion must have shape (frames, 2, 3), got {array.shape}")
    count = min(len(array), frames)
    out[:count] = array[:count]
    return out


def scene_motion_from_tracks(truth: pd.DataFrame, frames: int | None = None) -> np.ndarray:
    """A translation-only camera motion (frames, 2, 3) estimated from boxes without images.

    For each frame k, the median displacement of the box centres of ids present in frames k-1
    and k. Vehicles' own motion biases it, but where traffic goes both ways or stands still the
    median follows the scene, which is enough to move world-fixed false sources plausibly.
    """
    frames = int(frames if frames is not None else (truth["frame"].max() if len(truth) else 1))
    motion = camera_motion_array(None, frames)
    if truth.empty:
        return motion
    table = pd.DataFrame(
        {
            "frame": truth["frame"].to_numpy(dtype=np.int64),
            "id": truth["id"].to_numpy(dtype=np.int64),
            "cx": truth["left"].to_numpy(dtype=np.float64)
            + truth["width"].to_numpy(dtype=np.float64) / 2,
            "cy": truth["top"].to_numpy(dtype=np.float64)
            + truth["height"].to_numpy(dtype=np.float64) / 2,
        }
    )
    previous = table.assign(frame=table["frame"] + 1)
    pairs = table.merge(previous, on=["frame", "id"], suffixes=("", "_prev"))
    pairs["dx"] = pairs["cx"] - pairs["cx_prev"]
    pairs["dy"] = pairs["cy"] - pairs["cy_prev"]
    median = pairs.groupby("frame")[["dx", "dy"]].median()
    index = median.index.to_numpy() - 1
    ok = (index >= 1) & (index < frames)
    motion[index[ok], 0, 2] = median["dx"].to_numpy()[ok]
    motion[index[ok], 1, 2] = median["dy"].to_numpy()[ok]
    return motion


def simulate_detections(
    truth: pd.DataFrame,
    config: DetectionConfig | None = None,
    seed: int = 0,
    image_size: tuple[int, int] = (1024, 540),
    camera_motion=None,
    *,
    frames: int | None = None,
    false_source_boxes: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """Simulated detector output for ``truth``.

    ``truth``: columns frame, id, left, top, width, height, category and optionally visibility
    (0..1, default 1). ``camera_motion``: see :func:`camera_motion_array`; it moves the
    persistent false sources with the scene (None keeps them static). ``frames``: the sequence
    length (default: the last truth frame). ``false_source_boxes`` (frame, decoy, left, top,
    width, height), when given, are the places the false sources sit at (e.g. decoys painted in
    rendered images) instead of places chosen here.

    Returns a table frame, left, top, width, height, score, category, source sorted by frame and
    descending score; ``source`` is the true id, -1 for a random false positive and -2, -3, ...
    for the persistent false sources (one value per source). Boxes are clipped to the image and
    rounded to 0.01 px, scores to 1e-4, as in the UAVDT detection files.
    """
    config = config or DetectionConfig()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDE7]))
    width, height = image_size
    frames = int(frames if frames is not None else (truth["frame"].max() if len(truth) else 1))
    parts = [
        _true_detections(truth, config, rng),
        _random_false_positives(truth, config, rng, image_size, frames),
    ]
    if false_source_boxes is not None:
        parts.append(_decoy_sources(false_source_boxes, config, rng))
    else:
        parts.append(_scene_sources(truth, config, rng, image_size, frames, camera_motion))
    table = (
        pd.concat([p for p in parts if len(p)], ignore_index=True)
        if any(len(p) for p in parts)
        else parts[0]
    )
    left = np.clip(table["left"].to_numpy(), 0, width - 1)
    top = np.clip(table["top"].to_numpy(), 0, height - 1)
    right = np.clip(table["left"].to_numpy() + table["width"].to_numpy(), left + 1, width)
    bottom = np.clip(table["top"].to_numpy() + table["height"].to_numpy(), top + 1, height)
    out = pd.DataFrame(
        {
            "frame": table["frame"].to_numpy(dtype=np.int32),
            "left": np.round(left, 2),
            "top": np.round(top, 2),
            "width": np.round(right - left, 2),
            "height": np.round(bottom - top, 2),
            "score": np.round(np.clip(table["score"].to_numpy(), 0.01, 0.99), 4),
            "category": table["category"].to_numpy(dtype=np.int16),
            "source": table["source"].to_numpy(dtype=np.int64),
        }
    )
    keep = (
        (out["frame"] >= 1) & (out["frame"] <= frames) & (out["width"] >= 1) & (out["height"] >= 1)
    )
    out = out[keep.to_numpy()]
    order = np.lexsort(
        (out["source"].to_numpy(), -out["score"].to_numpy(), out["frame"].to_numpy())
    )
    return out.iloc[order].reset_index(drop=True)


def _detection_frame(frame, left, top, width, height, score, category, source) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "frame": frame,
            "left": left,
            "top": top,
            "width": width,
            "height": height,
            "score": score,
            "category": category,
            "source": source,
        }
    )


def _true_detections(truth, config: DetectionConfig, rng) -> pd.DataFrame:
    table = truth.sort_values(["id", "frame"], kind="stable")
    count = len(table)
    uniforms = rng.random((count, 3))
    normals = rng.standard_normal((count, 5))
    if count == 0:
        return _detection_frame(*([np.zeros(0)] * 8))
    frames = table["frame"].to_numpy(dtype=np.int64)
    ids = table["id"].to_numpy(dtype=np.int64)
    box = table[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
    visibility = (
        table["visibility"].to_numpy(dtype=np.float64) if "visibility" in table else np.ones(count)
    )
    category = (
        table["category"].to_numpy(dtype=np.int64)
        if "category" in table
        else np.ones(count, dtype=np.int64)
    )
    size = np.sqrt(np.maximum(box[:, 2] * box[:, 3], 0.0))
    recall = (
        config.recall_max
        * _sigmoid((size - config.recall_size_mid) / config.recall_size_scale)
        * _sigmoid((visibility - config.recall_visibility_mid) / config.recall_visibility_scale)
    )
    on = _markov_on(frames, ids, recall, config.mean_miss_run, uniforms[:, 0])

    _, track_index = np.unique(ids, return_inverse=True)
    track_offset = rng.standard_normal(track_index.max() + 1)[track_index] * config.score_track_sd
    quality = config.score_floor + (config.score_max - config.score_floor) * _sigmoid(
        (size - config.score_size_mid) / config.score_size_scale
    )
    quality *= 1.0 - config.visibility_weight + config.visibility_weight * visibility
    score = quality + track_offset + normals[:, 0] * config.score_frame_sd

    centre = box[:, :2] + box[:, 2:] / 2 + normals[:, 1:3] * config.centre_noise * size[:, None]
    dims = box[:, 2:] * np.exp(normals[:, 3:5] * config.size_noise)
    confused = uniforms[:, 1] < config.category_confusion
    shifted = (category + (uniforms[:, 2] < 0.5)) % 3 + 1  # one of the two other categories
    category = np.where(confused & np.isin(category, CATEGORIES), shifted, category)
    return _centred_detections(frames, centre, dims, score, category, ids, on)


def _centred_detections(frame, centre, dims, score, category, source, keep) -> pd.DataFrame:
    """The detection table of the rows in ``keep``, from box centres and sizes."""
    left_top = centre - dims / 2
    return _detection_frame(frame[keep], left_top[keep, 0], left_top[keep, 1], dims[keep, 0],
                            dims[keep, 1], score[keep], category[keep], source[keep])


def _size_model(truth) -> tuple[float, float, float]:
    """Median log size, its spread and median log aspect of the truth boxes (car-like default)."""
    if len(truth) == 0:
        return math.log(20.0), 0.3, 0.0
    w = np.maximum(truth["width"].to_numpy(dtype=np.float64), 1.0)
    h = np.maximum(truth["height"].to_numpy(dtype=np.float64), 1.0)
    log_size = 0.5 * np.log(w * h)
    return (
        float(np.median(log_size)),
        float(max(np.std(log_size), 0.1)),
        float(np.median(np.log(w / h))),
    )


def _random_false_positives(
    truth, config: DetectionConfig, rng, image_size, frames: int
) -> pd.DataFrame:
    width, height = image_size
    counts = rng.poisson(config.false_positives_per_frame, frames)
    total = int(counts.sum())
    frame = np.repeat(np.arange(1, frames + 1), counts)
    log_size, spread, aspect = _size_model(truth)
    size = np.exp(log_size + spread * rng.standard_normal(total))
    ratio = np.exp(aspect + 0.3 * rng.standard_normal(total))
    w, h = size * np.sqrt(ratio), size / np.sqrt(ratio)
    left = rng.uniform(0, 1, total) * np.maximum(width - w, 1)
    top = rng.uniform(0, 1, total) * np.maximum(height - h, 1)
    score = rng.beta(*config.false_positive_score, total)
    category = rng.choice(CATEGORIES, total, p=[0.85, 0.1, 0.05])
    return _detection_frame(frame, left, top, w, h, score, category, np.full(total, -1))


def _fire_sources(frame, source, config: DetectionConfig, rng, base_boxes) -> pd.DataFrame:
    """Bursty firing with per-source scores for source rows sorted by (source, frame)."""
    count = len(frame)
    on = _markov_on(frame, source, np.full(count, config.source_fire_rate), 3.0, rng.random(count))
    sources, index = np.unique(source, return_inverse=True)
    mean_score = rng.uniform(*config.source_score, len(sources))[index]
    score = mean_score + 0.05 * rng.standard_normal(count)
    size = np.sqrt(np.maximum(base_boxes[:, 2] * base_boxes[:, 3], 1.0))
    jitter = rng.standard_normal((count, 4)) * np.array([0.02, 0.02, 0.03, 0.03])
    centre = base_boxes[:, :2] + base_boxes[:, 2:] / 2 + jitter[:, :2] * size[:, None]
    dims = base_boxes[:, 2:] * np.exp(jitter[:, 2:])
    category = np.ones(count, dtype=np.int64)
    return _centred_detections(frame, centre, dims, score, category, source, on)


def _lifetimes(
    run_start: np.ndarray, run_length: np.ndarray, config: DetectionConfig, rng
) -> tuple[np.ndarray, np.ndarray]:
    """A window of each source's in-view run: source_frames long, or the whole run if shorter."""
    low, high = config.source_frames
    duration = np.minimum(rng.integers(low, high + 1, len(run_length)), run_length)
    offset = (rng.random(len(run_length)) * (run_length - duration + 1)).astype(np.int64)
    return run_start + offset, duration


def _longest_runs(inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start index and length of the longest run of True in each column of (frames, N)."""
    frames, count = inside.shape
    padded = np.vstack([np.zeros((1, count), bool), inside, np.zeros((1, count), bool)]).astype(
        np.int8
    )
    change = np.diff(padded, axis=0)
    starts_out, lengths_out = np.zeros(count, dtype=np.int64), np.zeros(count, dtype=np.int64)
    for column in range(count):
        starts = np.flatnonzero(change[:, column] == 1)
        ends = np.flatnonzero(change[:, column] == -1)
        if len(starts):
            best = int(np.argmax(ends - starts))
            starts_out[column], lengths_out[column] = starts[best], ends[best] - starts[best]
    return starts_out, lengths_out


def _scene_sources(
    truth, config: DetectionConfig, rng, image_size, frames: int, camera_motion
) -> pd.DataFrame:
    if config.false_sources == 0:
        return _detection_frame(*([np.zeros(0)] * 8))
    width, height = image_size
    motion = cumulative_motion(camera_motion_array(camera_motion, frames))  # frame 1 -> frame k
    candidates = 30 * config.false_sources
    anchor = rng.integers(0, frames, candidates)
    points = rng.uniform(
        [0.05 * width, 0.05 * height], [0.95 * width, 0.95 * height], (candidates, 2)
    )
    to_first = np.linalg.inv(motion[anchor])[:, :2, :]
    first = _apply(to_first, points)
    tracks = _apply(motion[:, None, :2, :], first[None])  # (frames, candidates, 2)
    inside = (
        (tracks[..., 0] > 10)
        & (tracks[..., 0] < width - 10)
        & (tracks[..., 1] > 10)
        & (tracks[..., 1] < height - 10)
    )
    run_start, run_length = _longest_runs(inside)
    chosen = np.argsort(-run_length, kind="stable")[: config.false_sources]
    chosen = chosen[run_length[chosen] > 0]
    start, duration = _lifetimes(run_start[chosen], run_length[chosen], config, rng)
    log_size, spread, aspect = _size_model(truth)
    size = np.exp(log_size + 0.5 * spread * rng.standard_normal(len(chosen)))
    ratio = np.exp(aspect + 0.2 * rng.standard_normal(len(chosen)))
    scale = np.sqrt(np.abs(np.linalg.det(motion[:, :2, :2])))  # zoom relative to frame 1
    frame_parts, source_parts, box_parts = [], [], []
    for number, (index, begin, length) in enumerate(zip(chosen, start, duration, strict=True)):
        span = np.arange(begin, begin + length)
        centre = tracks[span, index]
        w = size[number] * np.sqrt(ratio[number]) * scale[span] / scale[anchor[index]]
        h = size[number] / np.sqrt(ratio[number]) * scale[span] / scale[anchor[index]]
        frame_parts.append(span + 1)
        source_parts.append(np.full(length, -2 - number))
        box_parts.append(np.stack([centre[:, 0] - w / 2, centre[:, 1] - h / 2, w, h], -1))
    if not frame_parts:
        return _detection_frame(*([np.zeros(0)] * 8))
    return _fire_sources(
        np.concatenate(frame_parts),
        np.concatenate(source_parts),
        config,
        rng,
        np.concatenate(box_parts),
    )


def _decoy_sources(boxes: pd.DataFrame, config: DetectionConfig, rng) -> pd.DataFrame:
    if config.false_sources == 0 or boxes.empty:
        return _detection_frame(*([np.zeros(0)] * 8))
    table = boxes.sort_values(["decoy", "frame"], kind="stable")
    frame_parts, source_parts, box_parts = [], [], []
    for number, (_, rows) in enumerate(table.groupby("decoy", sort=True)):
        if number >= config.false_sources:
            break
        frames = rows["frame"].to_numpy(dtype=np.int64)
        inside = np.zeros((frames.max() + 2, 1), dtype=bool)
        inside[frames, 0] = True
        run_start, run_length = _longest_runs(inside)
        start, duration = _lifetimes(run_start, run_length, config, rng)
        keep = (frames >= start[0]) & (frames < start[0] + duration[0])
        frame_parts.append(frames[keep])
        source_parts.append(np.full(int(keep.sum()), -2 - number))
        box_parts.append(rows[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)[keep])
    return _fire_sources(
        np.concatenate(frame_parts),
        np.concatenate(source_parts),
        config,
        rng,
        np.concatenate(box_parts),
    )
