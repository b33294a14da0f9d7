"""Camera motion between consecutive frames, and its compensation in the Kalman states.

Estimation (BoT-SORT's sparse-flow global motion compensation): Shi-Tomasi corners of the
previous frame (``goodFeaturesToTrack``) on a downscaled grey image are followed into the
current frame with pyramidal Lucas-Kanade flow (``calcOpticalFlowPyrLK``), and a RANSAC
similarity transform (``estimateAffinePartial2D``: rotation, uniform scale, translation) is fitted
to the moved points. The result is a 2x3 affine ``M`` in full-resolution pixels mapping a point of
frame k-1 to frame k: ``p_k = M[:, :2] @ p_{k-1} + M[:, 2]``.

When there is nothing trustworthy to fit (a black or flat frame, too few corners, a scene cut
where most points fail to follow, an absurd scale jump) the estimate falls back to the identity
and says why in a debug log line: no compensation is better than a wrong one.

Compensation of the tracks, two modes:

- ``"affine"`` (BoT-SORT): the full 2x2 linear part moves centres and velocities and reshapes the
  box (w, h) as BoT-SORT does on its (cx, cy, w, h) state; the aspect ratio may change.
- ``"uav"`` (SFTrack): the linear part is replaced by ``s * I`` with ``s = max(M00, M11)``, so
  boxes zoom with the camera but keep their aspect ratio exactly; translation is applied as is.
  This drops the camera's rotation from the motion of box centres too, which costs accuracy when
  the camera turns (a point 500 px from the image origin moves 5 px per 0.01 rad).
- ``"similarity"`` (this project's variant, in no preset): centres and their velocities move with
  the full 2x2 part (rotation and zoom), box sizes scale by the zoom ``sqrt(|det M|)``: aspect
  ratios are kept exactly as in "uav", and rotation is not lost.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np

from sftrack.config import require_field

LOG = logging.getLogger(__name__)

IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
COMPENSATION_MODES = ("none", "affine", "uav", "similarity")


@dataclass(frozen=True)
class CameraMotionConfig:
    """How camera motion is measured.

    Defaults were chosen by measuring against the true motion of fast-camera synthetic sequences
    (tools/bench_tracker_speed.py): downscale 4, 500 corners, an 11-pixel flow window and a
    0.5-pixel RANSAC threshold give about 0.08 px mean error in ~2.5 ms a frame, where BoT-SORT's
    settings (downscale 2, 1000 corners, 21-pixel window, threshold 3) take ~10 ms for ~0.4 px.

    ``downscale``: the grey frame is shrunk by this factor before corner detection and flow
    (BoT-SORT: 2). Larger is much faster; beyond about 4 small cars start to dominate the
    texture and accuracy drops.
    ``max_corners`` (BoT-SORT: 1000): corners followed per frame; fewer is faster, more is more
    robust when much of the image moves on its own (traffic).
    ``quality_level``, ``min_distance``, ``block_size``: Shi-Tomasi corner parameters (BoT-SORT:
    0.01, 1, 3).
    ``flow_window``, ``flow_levels``: Lucas-Kanade window (pixels of the small image) and pyramid
    levels; the largest followable motion is about ``flow_window / 2 * 2**flow_levels`` small
    pixels per frame.
    ``ransac_threshold``: inlier distance in small-image pixels (BoT-SORT: OpenCV's default 3);
    a tight threshold keeps points on moving vehicles out of the fit.
    ``min_points``: below this many followed corners the estimate is the identity.
    ``min_inlier_ratio``: below this share of RANSAC inliers among the followed corners the frame
    is treated as a scene cut (identity).
    ``max_scale_change``: a fitted zoom beyond this factor per frame (or its inverse) is rejected.
    """

    downscale: float = 4.0
    max_corners: int = 500
    quality_level: float = 0.01
    min_distance: float = 1.0
    block_size: int = 3
    flow_window: int = 11
    flow_levels: int = 3
    ransac_threshold: float = 0.5
    min_points: int = 10
    min_inlier_ratio: float = 0.3
    max_scale_change: float = 1.5

    def __post_init__(self) -> None:
        need = partial(require_field, self)
        need(self.downscale >= 1, "downscale", ">= 1")
        need(self.max_corners >= 3, "max_corners", ">= 3")
        need(0 < self.quality_level < 1, "quality_level", "between 0 and 1")
        need(self.min_distance >= 0, "min_distance", ">= 0")
        need(self.block_size >= 1, "block_size", ">= 1")
        need(self.flow_window >= 3, "flow_window", ">= 3")
        need(self.flow_levels >= 0, "flow_levels", ">= 0")
        need(self.ransac_threshold > 0, "ransac_threshold", "> 0")
        need(self.min_points >= 3, "min_points", ">= 3")
        need(0 <= self.min_inlier_ratio <= 1, "min_inlier_ratio", "between 0 and 1")
        need(self.max_scale_change > 1, "max_scale_change", "> 1")


@dataclass(frozen=True)
class MotionEstimate:
    """One frame's camera motion: the 2x3 matrix, whether it was measured, and the evidence."""

    matrix: np.ndarray
    measured: bool
    reason: str
    points: int = 0
    inliers: int = 0


class CameraMotionEstimator:
    """Frame-to-frame camera motion for a stream, detecting each frame's corners only once.

    ``update(frame)`` returns the motion from the previous frame given to ``update`` to this one
    (identity for the first frame). ``reset()`` forgets the previous frame (use it when a frame
    is missing).
    """

    def __init__(self, config: CameraMotionConfig = CameraMotionConfig()):
        self.config = config
        self._previous: np.ndarray | None = None
        self._previous_corners: np.ndarray | None = None
        self._scale: tuple[float, float] = (1.0, 1.0)
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)

    def reset(self) -> None:
        self._previous = None
        self._previous_corners = None

    def _prepare(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.ndim == 3:
            code = cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            grey = cv2.cvtColor(frame, code)
        elif frame.ndim == 2:
            grey = frame
        else:
            raise ValueError(f"camera motion needs a grey or BGR image, got shape {frame.shape}")
        if grey.dtype != np.uint8:
            grey = np.clip(grey, 0, 255).astype(np.uint8)
        height, width = grey.shape
        d = self.config.downscale
        small_size = (max(int(round(width / d)), 8), max(int(round(height / d)), 8))
        self._scale = (width / small_size[0], height / small_size[1])
        if small_size == (width, height):
            return np.ascontiguousarray(grey)
        return cv2.resize(grey, small_size, interpolation=cv2.INTER_AREA)

    def _corners(self, small: np.ndarray) -> np.ndarray | None:
        c = self.config
        return cv2.goodFeaturesToTrack(
            small, maxCorners=c.max_corners, qualityLevel=c.quality_level,
            minDistance=c.min_distance, blockSize=c.block_size, useHarrisDetector=False, k=0.04,
        )

    def update(self, frame: np.ndarray) -> MotionEstimate:
        small = self._prepare(frame)
        previous, previous_corners = self._previous, self._previous_corners
        self._previous = small
        self._previous_corners = self._corners(small)
        if previous is None:
            return self._identity("first frame", 0)
        if previous.shape != small.shape:
            return self._identity("frame size changed (scene cut)", 0)
        if previous_corners is None or len(previous_corners) < self.config.min_points:
            found = 0 if previous_corners is None else len(previous_corners)
            return self._identity(f"too few corners ({found})", found)
        window = (self.config.flow_window, self.config.flow_window)
        moved, status, _ = cv2.calcOpticalFlowPyrLK(
            previous, small, previous_corners, None, winSize=window,
            maxLevel=self.config.flow_levels, criteria=self._criteria,
        )
        followed = status.reshape(-1).astype(bool)
        count = int(followed.sum())
        if count < self.config.min_points:
            return self._identity(f"too few corners followed ({count})", count)
        source = previous_corners.reshape(-1, 2)[followed]
        target = moved.reshape(-1, 2)[followed]
        matrix, inlier_mask = cv2.estimateAffinePartial2D(
            source, target, method=cv2.RANSAC, ransacReprojThreshold=self.config.ransac_threshold,
        )
        if matrix is None:
            return self._identity("no affine fit", count)
        inliers = int(inlier_mask.sum())
        if inliers < max(self.config.min_points, self.config.min_inlier_ratio * count):
            return self._identity(f"only {inliers} of {count} points agree (scene cut?)",
                                  count, inliers)
        scale = float(np.sqrt(abs(np.linalg.det(matrix[:, :2]))))
        limit = self.config.max_scale_change
        if not (1 / limit <= scale <= limit):
            return self._identity(f"implausible zoom {scale:.3f}", count, inliers)
        return MotionEstimate(self._to_full_resolution(matrix), True, "ok", count, inliers)

    def _to_full_resolution(self, matrix: np.ndarray) -> np.ndarray:
        # Small pixel centres sit at p_full = f * p_small + (f - 1) / 2 (cv2.resize's convention),
        # so conjugate the small-image transform by that affine map instead of just scaling t.
        fx, fy = self._scale
        scale = np.array([fx, fy])
        offset = (scale - 1) / 2
        linear = matrix[:, :2] * scale[:, None] / scale[None, :]
        translation = scale * matrix[:, 2] + offset - linear @ offset
        return np.column_stack([linear, translation])

    def _identity(self, reason: str, points: int, inliers: int = 0) -> MotionEstimate:
        LOG.debug("camera motion: identity (%s)", reason)
        return MotionEstimate(IDENTITY.copy(), False, reason, points, inliers)


def estimate_camera_motion(previous: np.ndarray, current: np.ndarray,
                           config: CameraMotionConfig = CameraMotionConfig()) -> np.ndarray:
    """The 2x3 affine camera motion from ``previous`` to ``current`` (BGR or grey images).

    Identity when the motion cannot be measured (the reason goes to the debug log). For a stream,
    ``CameraMotionEstimator`` does the same work with half the corner detections.
    """
    estimator = CameraMotionEstimator(config)
    estimator.update(previous)
    return estimator.update(current).matrix


def uav_linear_scale(matrix: np.ndarray) -> float:
    """SFTrack's uniform zoom factor: s = max(M00, M11)."""
    return float(max(matrix[0, 0], matrix[1, 1]))


def compensate(mean: np.ndarray, covariance: np.ndarray, matrix: np.ndarray, mode: str
               ) -> tuple[np.ndarray, np.ndarray]:
    """Move predicted (N, 8) xyah Kalman states and (N, 8, 8) covariances by the camera motion.

    ``mode`` is "uav" (uniform scale, aspect kept), "affine" (BoT-SORT's full 2x2),
    "similarity" (full 2x2 for centres, uniform zoom for sizes) or "none".
    """
    if mode not in COMPENSATION_MODES:
        raise ValueError(f"camera motion mode must be one of {', '.join(COMPENSATION_MODES)}, "
                         f"got {mode!r}")
    matrix = np.asarray(matrix, dtype=np.float64)
    if mode == "none" or len(mean) == 0:
        return mean, covariance
    translation = matrix[:, 2]
    if mode == "uav":
        s = uav_linear_scale(matrix)
        factors = np.array([s, s, 1.0, s, s, s, 1.0, s])
        mean = mean * factors
        mean[:, :2] += translation
        return mean, covariance * np.outer(factors, factors)
    if mode == "similarity":
        linear = matrix[:, :2]
        zoom = float(np.sqrt(abs(np.linalg.det(linear))))
        transform = np.eye(8)
        transform[:2, :2] = linear          # centre
        transform[4:6, 4:6] = linear        # centre velocity
        transform[3, 3] = transform[7, 7] = zoom   # height and its velocity; aspect untouched
        mean = mean @ transform.T
        mean[:, :2] += translation
        return mean, transform @ covariance @ transform.T
    return _compensate_affine(mean, covariance, matrix[:, :2], translation)


def _compensate_affine(mean: np.ndarray, covariance: np.ndarray, linear: np.ndarray,
                       translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # BoT-SORT applies kron(I4, R) to (cx, cy, w, h, vcx, vcy, vw, vh). Our state holds (a, h)
    # instead of (w, h), so map to the w-form, transform there, and map back; covariances follow
    # the same path through the Jacobians of the two (mildly non-linear) changes of variables.
    n = len(mean)
    x, y, a, h, vx, vy, va, vh = mean.T
    w = a * h
    vw = a * vh + h * va
    r = linear
    new_x = r[0, 0] * x + r[0, 1] * y + translation[0]
    new_y = r[1, 0] * x + r[1, 1] * y + translation[1]
    new_w = r[0, 0] * w + r[0, 1] * h
    new_h = r[1, 0] * w + r[1, 1] * h
    new_vx = r[0, 0] * vx + r[0, 1] * vy
    new_vy = r[1, 0] * vx + r[1, 1] * vy
    new_vw = r[0, 0] * vw + r[0, 1] * vh
    new_vh = r[1, 0] * vw + r[1, 1] * vh
    safe_h = np.where(np.abs(new_h) > 1e-9, new_h, 1e-9)
    new_a = new_w / safe_h
    new_va = (new_vw - new_a * new_vh) / safe_h
    new_mean = np.column_stack([new_x, new_y, new_a, new_h, new_vx, new_vy, new_va, new_vh])

    forward = np.tile(np.eye(8), (n, 1, 1))           # d(x, y, w, h, vx, vy, vw, vh) / d(state)
    forward[:, 2, 2], forward[:, 2, 3] = h, a
    forward[:, 6, 2], forward[:, 6, 3], forward[:, 6, 6], forward[:, 6, 7] = vh, va, h, a
    backward = np.tile(np.eye(8), (n, 1, 1))          # d(state) / d(x, y, w, h, vx, vy, vw, vh)
    h2 = safe_h**2
    backward[:, 2, 2], backward[:, 2, 3] = 1 / safe_h, -new_w / h2
    backward[:, 6, 2] = -new_vh / h2
    backward[:, 6, 3] = -new_vw / h2 + 2 * new_w * new_vh / (h2 * safe_h)
    backward[:, 6, 6], backward[:, 6, 7] = 1 / safe_h, -new_w / h2
    jacobian = backward @ np.kron(np.eye(4), r) @ forward
    return new_mean, jacobian @ covariance @ jacobian.transpose(0, 2, 1)
