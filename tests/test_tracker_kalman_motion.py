"""Kalman filter and camera-motion compensation against hand-computed cases."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sftrack import kalman
from sftrack.camera_motion import (
    CameraMotionConfig,
    CameraMotionEstimator,
    compensate,
    estimate_camera_motion,
)
from sftrack.kalman import KalmanConfig

WP, WV = 1 / 20, 1 / 160


def test_initiate_has_zero_velocity_and_height_scaled_uncertainty():
    mean, cov = kalman.initiate(np.array([[100.0, 50.0, 0.5, 40.0]]))
    assert mean.tolist() == [[100.0, 50.0, 0.5, 40.0, 0, 0, 0, 0]]
    expected = np.array([2 * WP * 40, 2 * WP * 40, 1e-2, 2 * WP * 40,
                         10 * WV * 40, 10 * WV * 40, 1e-5, 10 * WV * 40]) ** 2
    np.testing.assert_allclose(np.diag(cov[0]), expected)
    assert np.count_nonzero(cov[0] - np.diag(np.diag(cov[0]))) == 0


def test_predict_moves_by_velocity_and_grows_covariance_by_hand():
    mean = np.array([[10.0, 20.0, 0.5, 30.0, 1.0, -2.0, 0.0, 0.5]])
    _, cov = kalman.initiate(mean[:, :4])
    new_mean, new_cov = kalman.predict(mean, cov)
    np.testing.assert_allclose(new_mean, [[11.0, 18.0, 0.5, 30.5, 1.0, -2.0, 0.0, 0.5]])
    p = cov[0]
    # cx: P' = P_xx + 2 P_xv + P_vv + Q_x  with P_xv = 0 at initiation; Q uses the height before
    # the step (30).
    assert new_cov[0, 0, 0] == pytest.approx(p[0, 0] + p[4, 4] + (WP * 30) ** 2)
    assert new_cov[0, 0, 4] == pytest.approx(p[4, 4])
    assert new_cov[0, 4, 4] == pytest.approx(p[4, 4] + (WV * 30) ** 2)
    assert new_cov[0, 2, 2] == pytest.approx(p[2, 2] + p[6, 6] + 1e-4)


def test_predict_freezes_height_velocity_of_lost_tracks():
    mean = np.array([[0.0, 0, 1, 30, 0, 0, 0, 2.0]] * 2)
    _, cov = kalman.initiate(mean[:, :4])
    new_mean, _ = kalman.predict(mean, cov, freeze_height=np.array([True, False]))
    assert new_mean[0, 3] == 30 and new_mean[0, 7] == 0
    assert new_mean[1, 3] == 32 and new_mean[1, 7] == 2


def _textbook_update(mean, cov, z):
    h = np.hstack([np.eye(4), np.zeros((4, 4))])
    r = np.diag([(WP * mean[3]) ** 2, (WP * mean[3]) ** 2, 1e-2, (WP * mean[3]) ** 2])
    s = h @ cov @ h.T + r
    k = cov @ h.T @ np.linalg.inv(s)
    return mean + k @ (z - h @ mean), (np.eye(8) - k @ h) @ cov


@pytest.mark.parametrize("coupled", [False, True])
def test_batched_update_matches_the_textbook_formula_track_by_track(coupled):
    """Both paths of ``update``: independent coordinates (a division per coordinate), and
    coordinates coupled by the camera's motion (the general batched solve)."""
    rng = np.random.default_rng(1)
    mean, cov = kalman.initiate(np.column_stack([rng.uniform(0, 500, (5, 2)),
                                                 rng.uniform(0.3, 3, 5),
                                                 rng.uniform(10, 80, 5)]))
    mean[:, 4:] = rng.normal(0, 2, (5, 4))
    for _ in range(3):
        mean, cov = kalman.predict(mean, cov)
    if coupled:
        # A sheared camera step (BoT-SORT's full affine) mixes cx and cy.
        mean, cov = compensate(mean, cov, np.array([[1.05, 0.1, 4.0], [0.02, 0.97, -2.0]]),
                               "affine")
    assert (np.abs(cov[:, 0, 1]) > 1e-3).all() == coupled
    z = mean[:, :4] + rng.normal(0, 3, (5, 4))
    new_mean, new_cov = kalman.update(mean, cov, z)
    for i in range(5):
        m, c = _textbook_update(mean[i], cov[i], z[i])
        np.testing.assert_allclose(new_mean[i], m, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(new_cov[i], c, rtol=1e-7, atol=1e-9)


def test_filter_learns_a_constant_velocity():
    truth = np.array([100.0, 200.0, 1.5, 40.0])
    velocity = np.array([3.0, -1.0, 0.0, 0.0])
    mean, cov = kalman.initiate(truth[None])
    for step in range(1, 40):
        mean, cov = kalman.predict(mean, cov)
        mean, cov = kalman.update(mean, cov, (truth + step * velocity)[None])
    np.testing.assert_allclose(mean[0, 4:], velocity, atol=1e-2)


def test_kalman_config_rejects_bad_weights():
    with pytest.raises(ValueError, match="position_weight"):
        KalmanConfig(position_weight=0)


# ----------------------------------------------------------------- compensation


def _states(boxes_xyah, velocity=(0.0, 0.0, 0.0, 0.0)):
    mean, cov = kalman.initiate(np.asarray(boxes_xyah, dtype=float))
    mean[:, 4:] = velocity
    return mean, cov


@pytest.mark.parametrize("mode", ["uav", "affine", "similarity"])
def test_pure_translation_moves_centres_only(mode):
    mean, cov = _states([[100, 50, 0.5, 20], [300, 200, 2.0, 10]], velocity=(1, 2, 0, 0))
    matrix = np.array([[1.0, 0, 7.5], [0, 1.0, -3.0]])
    new_mean, new_cov = compensate(mean, cov, matrix, mode)
    expected = mean.copy()
    expected[:, 0] += 7.5
    expected[:, 1] -= 3.0
    np.testing.assert_allclose(new_mean, expected, atol=1e-12)
    np.testing.assert_allclose(new_cov, cov, atol=1e-12)


@pytest.mark.parametrize("mode", ["uav", "affine", "similarity"])
def test_pure_zoom_scales_positions_sizes_and_velocities(mode):
    mean, cov = _states([[100, 50, 0.5, 20]], velocity=(2, 1, 0, 0.5))
    s = 1.1
    matrix = np.array([[s, 0, 4.0], [0, s, 6.0]])
    new_mean, new_cov = compensate(mean, cov, matrix, mode)
    np.testing.assert_allclose(new_mean[0], [s * 100 + 4, s * 50 + 6, 0.5, s * 20,
                                             s * 2, s * 1, 0, s * 0.5])
    d = np.array([s, s, 1, s, s, s, 1, s])
    np.testing.assert_allclose(new_cov[0], cov[0] * np.outer(d, d), rtol=1e-9, atol=1e-12)


def test_uav_mode_keeps_aspect_exactly_under_rotation_and_zoom():
    angle, zoom = np.deg2rad(10), 1.05
    linear = zoom * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    matrix = np.column_stack([linear, [5.0, -2.0]])
    mean, cov = _states([[100, 50, 0.5, 20], [40, 60, 3.0, 12]])
    new_mean, _ = compensate(mean, cov, matrix, "uav")
    s = max(linear[0, 0], linear[1, 1])
    assert np.array_equal(new_mean[:, 2], mean[:, 2])
    np.testing.assert_allclose(new_mean[:, 3], s * mean[:, 3])
    np.testing.assert_allclose(new_mean[:, :2], s * mean[:, :2] + [5.0, -2.0])


def test_similarity_mode_rotates_centres_and_keeps_aspect():
    angle, zoom = np.deg2rad(10), 1.05
    linear = zoom * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    matrix = np.column_stack([linear, [5.0, -2.0]])
    mean, cov = _states([[100, 50, 0.5, 20]], velocity=(2, 1, 0, 0.5))
    new_mean, new_cov = compensate(mean, cov, matrix, "similarity")
    np.testing.assert_allclose(new_mean[0, :2], linear @ [100, 50] + [5.0, -2.0])
    np.testing.assert_allclose(new_mean[0, 4:6], linear @ [2, 1])
    assert new_mean[0, 2] == 0.5
    np.testing.assert_allclose(new_mean[0, [3, 7]], [zoom * 20, zoom * 0.5])
    assert np.allclose(new_cov, new_cov.transpose(0, 2, 1))


def test_affine_mode_reshapes_boxes_like_botsort():
    angle = np.deg2rad(10)
    linear = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    matrix = np.column_stack([linear, [0.0, 0.0]])
    mean, cov = _states([[100, 50, 0.5, 20]])
    new_mean, new_cov = compensate(mean, cov, matrix, "affine")
    w, h = 0.5 * 20, 20.0
    new_w, new_h = linear @ [w, h]
    np.testing.assert_allclose(new_mean[0, :4], [*(linear @ [100, 50]), new_w / new_h, new_h])
    assert new_mean[0, 2] != pytest.approx(0.5)   # the aspect ratio changes: what UAV MC avoids
    assert np.allclose(new_cov, new_cov.transpose(0, 2, 1))
    assert (np.linalg.eigvalsh(new_cov[0]) > 0).all()


def test_affine_covariance_follows_the_jacobian_of_the_state_map():
    linear = np.array([[1.02, -0.05], [0.04, 0.99]])
    matrix = np.column_stack([linear, [3.0, 1.0]])
    mean, cov = _states([[100, 50, 0.7, 25]], velocity=(1, -1, 0.01, 0.3))

    def state_map(state):
        return compensate(state[None], cov, matrix, "affine")[0][0]

    jacobian = np.empty((8, 8))
    for j in range(8):
        step = np.zeros(8)
        step[j] = 1e-6
        jacobian[:, j] = (state_map(mean[0] + step) - state_map(mean[0] - step)) / 2e-6
    _, new_cov = compensate(mean, cov, matrix, "affine")
    np.testing.assert_allclose(new_cov[0], jacobian @ cov[0] @ jacobian.T, rtol=1e-5, atol=1e-9)


def test_unknown_compensation_mode_is_rejected():
    mean, cov = _states([[1, 1, 1, 1]])
    with pytest.raises(ValueError, match="camera motion mode"):
        compensate(mean, cov, np.eye(2, 3), "full")


# ----------------------------------------------------------------- estimation


def _texture(seed=0, size=(540, 1024)):
    rng = np.random.default_rng(seed)
    small = rng.uniform(0, 255, (size[0] // 8, size[1] // 8, 3)).astype(np.float32)
    image = cv2.resize(small, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    image += rng.normal(0, 6, image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def _warp(image, matrix):
    height, width = image.shape[:2]
    return cv2.warpAffine(image, matrix, (width, height), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def _similarity(angle_deg, zoom, tx, ty, centre=(512, 270)):
    matrix = cv2.getRotationMatrix2D(centre, angle_deg, zoom)
    matrix[:, 2] += (tx, ty)
    return matrix


@pytest.mark.parametrize("truth", [
    _similarity(0, 1.0, 12.0, -7.0),           # pure translation
    _similarity(0, 1.03, 0.0, 0.0),            # pure zoom about the centre
    _similarity(2.0, 1.0, 0.0, 0.0),           # pure rotation
    _similarity(-1.5, 0.98, -20.0, 9.0),       # everything at once
])
@pytest.mark.parametrize("downscale", [1.0, 2.0, 4.0])
def test_estimated_motion_matches_a_known_warp(truth, downscale):
    previous = _texture()
    current = _warp(previous, truth)
    estimate = estimate_camera_motion(previous, current, CameraMotionConfig(downscale=downscale))
    # Compare where the transforms send points spread over the image interior.
    points = np.array([[100, 100], [900, 100], [512, 270], [100, 440], [900, 440]], dtype=float)
    expected = points @ truth[:, :2].T + truth[:, 2]
    got = points @ estimate[:, :2].T + estimate[:, 2]
    assert np.abs(got - expected).max() < 0.25 * downscale


def test_black_frames_and_scene_cuts_fall_back_to_identity():
    estimator = CameraMotionEstimator()
    black = np.zeros((540, 1024, 3), dtype=np.uint8)
    assert estimator.update(black).reason == "first frame"
    result = estimator.update(black)
    assert not result.measured and "corners" in result.reason
    np.testing.assert_array_equal(result.matrix, np.eye(2, 3))

    estimator = CameraMotionEstimator()
    estimator.update(_texture(seed=1))
    cut = estimator.update(_texture(seed=2))
    assert not cut.measured
    np.testing.assert_array_equal(cut.matrix, np.eye(2, 3))


def test_stream_estimator_agrees_with_the_pairwise_function():
    frames = [_texture(seed=3)]
    for step in range(3):
        frames.append(_warp(frames[-1], _similarity(0.5, 1.01, 4.0 + step, -2.0)))
    estimator = CameraMotionEstimator()
    estimator.update(frames[0])
    for previous, current in zip(frames, frames[1:], strict=False):
        streamed = estimator.update(current)
        assert streamed.measured
        np.testing.assert_allclose(streamed.matrix, estimate_camera_motion(previous, current))


def test_camera_motion_config_names_a_bad_value():
    with pytest.raises(ValueError, match="downscale"):
        CameraMotionConfig(downscale=0.5)
