"""The ground the camera films: one texture in world pixels, painted once per scene.

Fields (a blocky patchwork with noise: many straight edges and corners for optical flow),
roofs, roads with lane markings, parking lots with parked cars (part of the ground: static in
the world), trees and bridges (painted, and marked in an occluder mask: they hide the traffic
passing under them) and decoys (world-fixed vehicle-like marks a detector keeps firing on).
:func:`~uavdt_refine.synth.world.simulate_scene` calls these in turn with one random
generator, so the order of the calls is part of what a seed means.

Polygons are drawn with OpenCV at sub-pixel precision (fixed point with 4 fractional bits,
anti-aliased). :func:`draw_vehicle` is also the brush :mod:`~uavdt_refine.synth.render` paints
the moving vehicles with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pandas as pd

from uavdt_refine.synth.geometry import (
    BODY_COLOURS,
    FOOTPRINTS,
    apply_affine,
    image_boxes,
    rectangle,
    to_3x3,
    unit_vector,
)

if TYPE_CHECKING:
    from uavdt_refine.synth.world import SceneConfig

LANE_WIDTH = 11.0
"""Width of one lane in world pixels (about 2.75 m)."""


# --------------------------------------------------------------------------------------------
# roads


@dataclass(frozen=True)
class Road:
    """A straight road through the world: a point on its centre line, its unit direction and
    its lanes per direction (traffic keeps right of the centre line, facing ``direction``)."""

    point: np.ndarray
    direction: np.ndarray
    lanes: int  # per direction

    @property
    def normal(self) -> np.ndarray:  # right-hand side when facing ``direction`` (y down)
        return np.array([-self.direction[1], self.direction[0]])

    @property
    def half_width(self) -> float:
        """Centre line to road edge, shoulder included."""
        return self.lanes * LANE_WIDTH + 3.0


def make_roads(rng: np.random.Generator, centre: np.ndarray, extent: float) -> list[Road]:
    """A grid of roads around ``centre``: two or three parallel ones, one or two across them,
    and half the time a diagonal one within ``extent`` / 5 of the centre."""
    base = rng.uniform(0, np.pi)
    roads = []
    for angle, count in (
        (base, int(rng.integers(2, 4))),
        (base + np.pi / 2, int(rng.integers(1, 3))),
    ):
        direction = unit_vector(angle)
        normal = np.array([-direction[1], direction[0]])
        offsets = np.cumsum(rng.uniform(280, 650, count))
        offsets -= offsets.mean() + rng.uniform(-120, 120)
        for offset in offsets:
            roads.append(Road(centre + normal * offset, direction, int(rng.integers(1, 3))))
    if rng.random() < 0.5:
        direction = unit_vector(base + rng.uniform(0.5, 1.0) * rng.choice([-1, 1]))
        roads.append(Road(centre + rng.uniform(-0.2, 0.2, 2) * extent, direction, 1))
    return roads


def _distance_to_roads(points: np.ndarray, roads: list[Road]) -> np.ndarray:
    """(N, roads) distance of each point to each road's centre line."""
    if not roads:
        return np.full((len(points), 0), np.inf)
    normals = np.stack([road.normal for road in roads])
    anchors = np.stack([road.point for road in roads])
    return np.abs(np.einsum("nrk,rk->nr", points[:, None, :] - anchors[None], normals))


# --------------------------------------------------------------------------------------------
# painting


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


def fill_polygon(image: np.ndarray, polygon: np.ndarray, colour) -> None:
    """Fill a convex polygon of float corners into ``image``, anti-aliased, at sub-pixel
    precision."""
    cv2.fillConvexPoly(image, _poly(polygon), tuple(float(c) for c in colour), cv2.LINE_AA, 4)


def draw_vehicle(image, body, windshield, colour, shadow_offset) -> None:
    """Paint a vehicle seen from above: its shadow (the ``body`` polygon moved by
    ``shadow_offset``), the body in ``colour`` and a darker windscreen polygon."""
    fill_polygon(image, body + shadow_offset, (35, 38, 40))
    fill_polygon(image, body, colour)
    dark = np.asarray(colour, dtype=np.float64) * 0.35 + 10
    fill_polygon(image, windshield, dark)


def paint_ground(
    rng: np.random.Generator, size: tuple[int, int], roads: list[Road]
) -> np.ndarray:
    """The ground texture (height, width, 3) uint8 of ``size``: fields, roofs away from the
    roads, then the roads with their edge, lane and centre lines."""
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
        direction = unit_vector(angle)
        fill_polygon(ground, rectangle(centre, direction, length + 4, breadth + 4), (40, 40, 45))
        fill_polygon(ground, rectangle(centre, direction, length, breadth), colour)
        fill_polygon(
            ground,
            rectangle(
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
        fill_polygon(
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
                offset = n * side * LANE_WIDTH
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
# parking lots


def add_parking_lots(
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
            corners = rectangle(lot_centre, road.direction, length, depth)
            others = [r for r in roads if r is not road]
            if not (0 < lot_centre[0] < width and 0 < lot_centre[1] < height):
                continue
            if others:
                distance = _distance_to_roads(np.vstack([corners, lot_centre]), others)
                if (distance < np.array([r.half_width for r in others])[None] + 6).any():
                    continue
            fill_polygon(texture, corners, (80, 82, 84))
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


def park_vehicles(rng, texture, lots) -> pd.DataFrame:
    """Paint parked cars into the lots (they are part of the ground: static in the world)."""
    records = []
    for centre, direction, length, depth in lots:
        normal = np.array([-direction[1], direction[0]])
        for s in np.arange(-length / 2 + 12, length / 2 - 6, 12.0):
            for row in (-1, 1):
                if rng.random() > 0.85:
                    continue
                car_length, car_width = (
                    rng.uniform(*FOOTPRINTS[1][0]),
                    rng.uniform(*FOOTPRINTS[1][1]),
                )
                car_centre = (
                    centre + direction * s + normal * row * depth / 4 + rng.normal(0, 0.8, 2)
                )
                heading = normal if rng.random() < 0.5 else -normal
                colour = BODY_COLOURS[rng.integers(0, len(BODY_COLOURS))]
                draw_vehicle(
                    texture,
                    rectangle(car_centre, heading, car_length, car_width),
                    rectangle(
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


# --------------------------------------------------------------------------------------------
# trees and bridges


def add_occluders(rng, config: SceneConfig, texture, occluders, roads, world_size, reach) -> None:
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
        corners = rectangle(bridge_centre, road.normal, span, breadth)
        fill_polygon(
            texture,
            rectangle(bridge_centre + np.array([3, 3]), road.normal, span, breadth),
            (40, 40, 45),
        )
        fill_polygon(texture, corners, (165, 170, 172))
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


def dense_area_boxes(config, poses, lots) -> pd.DataFrame:
    """Per-frame image boxes (frame, region, left, top, width, height) of the parking lots of
    :func:`add_parking_lots` seen by the camera ``poses``, at least 4 px each way."""
    records = []
    for region, (centre, direction, length, depth) in enumerate(lots, start=1):
        corners = apply_affine(poses[:, None], rectangle(centre, direction, length, depth)[None])
        boxes, in_view = image_boxes(corners, config.image_width, config.image_height)
        frames = np.flatnonzero((in_view > 0) & (boxes[:, 2] >= 4) & (boxes[:, 3] >= 4))
        records.append(_box_table(frames + 1, region, boxes[frames], "region"))
    return _sorted_boxes(records, "region")


# --------------------------------------------------------------------------------------------
# decoys


def add_decoys(rng, config: SceneConfig, texture, poses, roads) -> pd.DataFrame:
    """Paint vehicle-like marks at world places that stay in view for long; returns their boxes."""
    if config.decoys == 0:
        return _sorted_boxes([], "decoy")
    width, height = config.image_width, config.image_height
    candidates = 40 * config.decoys
    anchor_frames = rng.integers(0, config.frames, candidates)
    image_points = rng.uniform(
        [0.1 * width, 0.1 * height], [0.9 * width, 0.9 * height], (candidates, 2)
    )
    inverse = np.linalg.inv(to_3x3(poses))[:, :2, :]
    world = apply_affine(inverse[anchor_frames], image_points)
    projected = apply_affine(poses[:, None], world[None])  # (frames, candidates, 2)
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
        direction = unit_vector(rng.uniform(0, np.pi))
        length, breadth = rng.uniform(15, 22), rng.uniform(7, 10)
        body = rectangle(world[index], direction, length, breadth)
        colour = np.array((200, 200, 200)) if rng.random() < 0.5 else np.array((60, 60, 120))
        draw_vehicle(
            texture,
            body,
            rectangle(
                world[index] + direction * length * 0.2, direction, length * 0.18, breadth * 0.8
            ),
            colour,
            np.array([1.0, 1.0]),
        )
        corners = apply_affine(poses[:, None], body[None])
        boxes, in_view = image_boxes(corners, width, height)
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
