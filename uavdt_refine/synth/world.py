"""One simulated sequence: world, traffic, camera and per-frame truth (no pixels yet).

:func:`simulate_scene` builds one sequence: a textured ground plane (fields, roofs, roads with
lane markings, trees, bridges, parking lots; :mod:`~uavdt_refine.synth.ground` paints it),
vehicles (car, truck, bus) driving along the lanes, and a camera that pans, rotates, zooms and
jitters over it. It returns a :class:`Scene` holding the per-frame truth boxes in image
coordinates, with a visibility 0..1 per box (trees, bridges and other vehicles hide parts of a
vehicle), the dense areas (parking lots, where parked vehicles are not annotated), the decoys
(world-fixed vehicle-like marks a detector keeps firing on) and the true camera motion.
:func:`~uavdt_refine.synth.render.render_frame` draws its frames on demand.

Nothing here knows about the UAVDT files. Coordinates follow
:mod:`~uavdt_refine.synth.geometry`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sftrack.config import require, require_fractions
from uavdt_refine.synth.geometry import (
    BODY_COLOURS,
    CATEGORIES,
    FOOTPRINTS,
    apply_affine,
    camera_motion_from_poses,
    footprint_corners,
    image_boxes,
    to_3x3,
)
from uavdt_refine.synth.ground import (
    LANE_WIDTH,
    Road,
    add_decoys,
    add_occluders,
    add_parking_lots,
    dense_area_boxes,
    make_roads,
    paint_ground,
    park_vehicles,
)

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
        """The sequence length."""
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

    def drawn_vehicles(self, frame: int) -> pd.DataFrame:
        """The moving vehicles touching the image in ``frame`` (1-based), in drawing order:
        frame, vehicle (its index in the traffic), world footprint corners x0, y0 .. x3, y3,
        direction dx, dy, length, width, body colour b, g, r, category and truth id. What
        :func:`~uavdt_refine.synth.render.render_frame` draws."""
        return self._draw.iloc[self._draw_starts[frame - 1] : self._draw_starts[frame]]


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
    inverse = np.linalg.inv(to_3x3(poses))[:, :2, :]
    return apply_affine(inverse[:, None], corners[None])  # (frames, 4, 2)


# --------------------------------------------------------------------------------------------
# traffic


def _lane_distance(
    frames: np.ndarray, speed: float, wave: float, period: float, phase: float
) -> np.ndarray:
    """Distance driven by frame ``t`` when the lane's speed is speed * (1 + wave * sin(...))."""
    omega = 2 * np.pi / period
    return speed * (frames + wave / omega * (np.cos(phase) - np.cos(omega * frames + phase)))


def _simulate_traffic(
    rng, config: SceneConfig, roads: list[Road], poses: np.ndarray, reach: float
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
                offset = road.normal * side * (lane + 0.5) * LANE_WIDTH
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
                image = apply_affine(probes[:, None], samples[None])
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
        lengths = np.array([rng.uniform(*FOOTPRINTS[c][0]) for c in categories])
        widths = np.array([rng.uniform(*FOOTPRINTS[c][1]) for c in categories])
        minimum = np.maximum(lengths, np.roll(lengths, 1)) + 6.0
        gaps = minimum + rng.exponential(max(headway - minimum.mean(), 1.0), count)
        positions = start + np.cumsum(gaps)
        keep = positions < reach
        colours = BODY_COLOURS[rng.integers(0, len(BODY_COLOURS), count)] * rng.uniform(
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
# visibility


_SAMPLE_U = np.repeat(np.linspace(-0.4, 0.4, 5), 3)
_SAMPLE_V = np.tile(np.linspace(-0.33, 0.33, 3), 5)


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

    roads = make_roads(rng, centre, float(min(world_w, world_h)))
    texture = paint_ground(rng, world_size, roads)
    occluders = np.zeros(world_size, dtype=np.uint8)
    lots = add_parking_lots(rng, config, texture, roads, world_size)
    parked_world = park_vehicles(rng, texture, lots)
    add_occluders(rng, config, texture, occluders, roads, world_size, reach)

    vehicles, centres, directions = _simulate_traffic(rng, config, roads, poses, reach)
    truth, draw = _moving_truth(config, poses, vehicles, centres, directions, occluders)
    parked = _static_truth(config, poses, parked_world, occluders)
    dense = dense_area_boxes(config, poses, lots)
    decoys = add_decoys(rng, config, texture, poses, roads)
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
    image_centres = apply_affine(poses[None], centres)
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
    corners = footprint_corners(world_centres, dirs, lengths, widths)
    corners_image = apply_affine(poses[frame][:, None], corners)
    boxes, in_view = image_boxes(corners_image, width, height)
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
    corners = footprint_corners(centres, dirs, lengths, widths)
    corners_image = apply_affine(poses[:, None, None], corners[None])  # (frames, cars, 4, 2)
    boxes, in_view = image_boxes(corners_image, config.image_width, config.image_height)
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
