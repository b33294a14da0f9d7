"""Constant-velocity Kalman filter on (cx, cy, aspect, h), batched over all tracks.

This is the ByteTrack / BoT-SORT filter: the state is (cx, cy, a, h, vcx, vcy, va, vh), the
measurement is the box (cx, cy, a, h), and the process and measurement noise scale with the box
height, so a 20-pixel car and a 200-pixel bus are equally "surprised" by a one-height jump.
Every function takes and returns stacked arrays, ``mean`` of shape (N, 8) and ``covariance`` of
shape (N, 8, 8), so one call moves every track at once.

Because F, H, Q and R never mix coordinates, the four (position, velocity) pairs stay
independent until camera-motion compensation couples cx and cy (a shear, or rounding under a
rotation); the code keeps full 8x8 covariances so that coupling is represented exactly, and
``update`` takes a per-coordinate shortcut while there is none (always, without images).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATE_SIZE = 8
MEASUREMENT_SIZE = 4


@dataclass(frozen=True)
class KalmanConfig:
    """Noise model of the filter, as fractions of the box height.

    ``position_weight`` (ByteTrack: 1/20): standard deviation of the position noise per frame;
    raising it lets tracks follow erratic motion but makes them easier to steal.
    ``velocity_weight`` (ByteTrack: 1/160): standard deviation of the velocity noise per frame;
    raising it lets velocity estimates change faster (fast, jerky camera motion) at the cost of
    noisier predictions through missed frames.
    """

    position_weight: float = 1.0 / 20.0
    velocity_weight: float = 1.0 / 160.0

    def __post_init__(self) -> None:
        for name in ("position_weight", "velocity_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"KalmanConfig.{name} must be a positive number, got {value!r}")


def _flat(covariance: np.ndarray) -> np.ndarray:
    """An (N, 8, 8) C-contiguous stack as a writable (N, 64) view: strided slices of it pick
    entries of every matrix at once, cheaper than fancy indexing for a frame's few dozen tracks."""
    return covariance.reshape(len(covariance), STATE_SIZE * STATE_SIZE)


def initiate(measurements: np.ndarray, config: KalmanConfig = KalmanConfig()
             ) -> tuple[np.ndarray, np.ndarray]:
    """Start tracks at (N, 4) xyah measurements with zero velocity and height-scaled uncertainty."""
    z = np.asarray(measurements, dtype=np.float64).reshape(-1, 4)
    n = len(z)
    mean = np.zeros((n, STATE_SIZE))
    mean[:, :4] = z
    h = z[:, 3]
    wp, wv = config.position_weight, config.velocity_weight
    std = np.empty((n, STATE_SIZE))
    std[:, 0] = std[:, 1] = std[:, 3] = 2 * wp * h
    std[:, 2] = 1e-2
    std[:, 4] = std[:, 5] = std[:, 7] = 10 * wv * h
    std[:, 6] = 1e-5
    covariance = np.zeros((n, STATE_SIZE, STATE_SIZE))
    _flat(covariance)[:, ::STATE_SIZE + 1] = std**2
    return mean, covariance


def predict(mean: np.ndarray, covariance: np.ndarray, config: KalmanConfig = KalmanConfig(),
            freeze_height: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One constant-velocity step for every track.

    ``freeze_height`` (bool, N): tracks whose height velocity is zeroed first (ByteTrack does this
    for lost tracks, so a box that was shrinking does not vanish while nobody sees it).
    """
    mean = mean.copy()
    if freeze_height is not None and freeze_height.any():
        mean[freeze_height, 7] = 0.0
    h = mean[:, 3]
    wp, wv = config.position_weight, config.velocity_weight
    variance = np.empty_like(mean)
    variance[:, 0] = variance[:, 1] = variance[:, 3] = (wp * h) ** 2
    variance[:, 2] = 1e-4
    variance[:, 4] = variance[:, 5] = variance[:, 7] = (wv * h) ** 2
    variance[:, 6] = 1e-10
    mean[:, :4] += mean[:, 4:]
    # F P F^T with F = [[I, I], [0, I]] is "add the velocity rows to the position rows, then the
    # velocity columns to the position columns": two in-place block additions, no matrix product.
    covariance = covariance.copy()
    covariance[:, :4, :] += covariance[:, 4:, :]
    covariance[:, :, :4] += covariance[:, :, 4:]
    _flat(covariance)[:, ::STATE_SIZE + 1] += variance  # the diagonals
    return mean, covariance


def update(mean: np.ndarray, covariance: np.ndarray, measurements: np.ndarray,
           config: KalmanConfig = KalmanConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Correct N predicted tracks with their N matched (N, 4) xyah measurements."""
    z = np.asarray(measurements, dtype=np.float64).reshape(-1, 4)
    h = mean[:, 3]
    wp = config.position_weight
    noise = np.empty((len(mean), 4))
    noise[:, 0] = noise[:, 1] = noise[:, 3] = (wp * h) ** 2
    noise[:, 2] = 1e-2
    if not _flat(covariance)[:, _COUPLING].any():
        return _update_pairs(mean, covariance, z, noise)
    innovation_cov = covariance[:, :4, :4].copy()
    diagonal = np.arange(4)
    innovation_cov[:, diagonal, diagonal] += noise
    # K = P H^T S^-1; S is symmetric, so K^T = S^-1 (H P) and one batched solve gives the gain.
    cross = covariance[:, :4, :]                                   # H P, shape (N, 4, 8)
    gain = np.linalg.solve(innovation_cov, cross).transpose(0, 2, 1)  # (N, 8, 4)
    innovation = z - mean[:, :4]
    new_mean = mean + np.einsum("nij,nj->ni", gain, innovation)
    new_covariance = covariance - gain @ cross
    return new_mean, new_covariance


# Flat positions (in an 8x8 matrix) of the entries that couple different coordinates: all but
# (i, i), (i, i + 4), (i + 4, i) and (i + 4, i + 4). Zero unless a rotation mixed cx and cy.
_PAIRED = {(i + d, i + e) for i in range(4) for d in (0, 4) for e in (0, 4)}
_COUPLING = np.array([r * STATE_SIZE + c for r in range(STATE_SIZE) for c in range(STATE_SIZE)
                      if (r, c) not in _PAIRED])


def _update_pairs(mean: np.ndarray, covariance: np.ndarray, z: np.ndarray,
                  noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``update`` when the four (position, velocity) pairs are independent (no rotation ever
    coupled them): S is diagonal, and the gain is a division per coordinate. The same
    arithmetic as the general path, whose products with the zero entries add nothing."""
    flat = _flat(covariance)
    position = flat[:, 0:32:9]     # P[i, i]
    shared = flat[:, 4:32:9]       # P[i, i + 4]
    lower = flat[:, 32:64:9]       # P[i + 4, i]: equal to it, up to rounding
    velocity = flat[:, 36:64:9]    # P[i + 4, i + 4]
    # LAPACK (OpenBLAS here) multiplies by the pivot's reciprocal; so does this, which keeps the
    # two paths equal to the last bit.
    inverse = 1.0 / (position + noise)
    gain_position = position * inverse
    gain_velocity = shared * inverse
    innovation = z - mean[:, :4]
    new_mean = mean.copy()
    new_mean[:, :4] += gain_position * innovation
    new_mean[:, 4:] += gain_velocity * innovation
    new_covariance = covariance.copy()
    out = _flat(new_covariance)
    out[:, 0:32:9] = position - gain_position * position
    out[:, 4:32:9] = shared - gain_position * shared
    out[:, 32:64:9] = lower - gain_velocity * position
    out[:, 36:64:9] = velocity - gain_velocity * shared
    return new_mean, new_covariance
