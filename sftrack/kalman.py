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

from sftrack.compiled import kernel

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


def initiate(measurements: np.ndarray, config: KalmanConfig = KalmanConfig()
             ) -> tuple[np.ndarray, np.ndarray]:
    """Start tracks at (N, 4) xyah measurements with zero velocity and height-scaled uncertainty."""
    z = np.asarray(measurements, dtype=np.float64).reshape(-1, 4)
    return initiate_states(z, config.position_weight, config.velocity_weight)


@kernel
def initiate_states(z, wp, wv):
    """``initiate`` for kernels: xyah measurements and the two weights."""
    n = len(z)
    mean = np.zeros((n, STATE_SIZE))
    covariance = np.zeros((n, STATE_SIZE, STATE_SIZE))
    position, velocity = 2 * wp, 10 * wv
    for i in range(n):
        mean[i, :4] = z[i]
        h = z[i, 3]
        std = np.array([position * h, position * h, 1e-2, position * h,
                        velocity * h, velocity * h, 1e-5, velocity * h])
        for k in range(STATE_SIZE):
            covariance[i, k, k] = std[k] * std[k]
    return mean, covariance


def predict(mean: np.ndarray, covariance: np.ndarray, config: KalmanConfig = KalmanConfig(),
            freeze_height: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One constant-velocity step for every track, as new arrays (``predict_in_place``).

    ``freeze_height`` (bool, N): tracks whose height velocity is zeroed first (ByteTrack does this
    for lost tracks, so a box that was shrinking does not vanish while nobody sees it).
    """
    mean = np.array(mean, dtype=np.float64)
    covariance = np.array(covariance, dtype=np.float64)
    predict_in_place(mean, covariance, config, freeze_height)
    return mean, covariance


def predict_in_place(mean: np.ndarray, covariance: np.ndarray,
                     config: KalmanConfig = KalmanConfig(),
                     freeze_height: np.ndarray | None = None) -> None:
    """``predict``, writing the predicted states into ``mean`` and ``covariance``."""
    if freeze_height is None:
        freeze_height = np.zeros(len(mean), dtype=bool)
    _predict(mean, covariance, freeze_height, config.position_weight, config.velocity_weight)


@kernel
def _predict(mean, covariance, freeze_height, wp, wv):
    for i in range(len(mean)):
        if freeze_height[i]:
            mean[i, 7] = 0.0
        h = mean[i, 3]
        q_position, q_velocity = wp * h, wv * h
        q_position *= q_position
        q_velocity *= q_velocity
        for k in range(4):
            mean[i, k] += mean[i, k + 4]
        # F P F^T with F = [[I, I], [0, I]] is "add the velocity rows to the position rows, then
        # the velocity columns to the position columns", then the noise on the diagonal.
        p = covariance[i]
        for r in range(4):
            for c in range(STATE_SIZE):
                p[r, c] += p[r + 4, c]
        for r in range(STATE_SIZE):
            for c in range(4):
                p[r, c] += p[r, c + 4]
        p[0, 0] += q_position
        p[1, 1] += q_position
        p[2, 2] += 1e-4
        p[3, 3] += q_position
        p[4, 4] += q_velocity
        p[5, 5] += q_velocity
        p[6, 6] += 1e-10
        p[7, 7] += q_velocity


def update(mean: np.ndarray, covariance: np.ndarray, measurements: np.ndarray,
           config: KalmanConfig = KalmanConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Correct N predicted tracks with their N matched (N, 4) xyah measurements, as new arrays
    (``update_in_place``)."""
    mean = np.array(mean, dtype=np.float64)
    covariance = np.array(covariance, dtype=np.float64)
    update_in_place(mean, covariance, np.arange(len(mean)), measurements, config)
    return mean, covariance


def update_in_place(mean: np.ndarray, covariance: np.ndarray, rows: np.ndarray,
                    measurements: np.ndarray, config: KalmanConfig = KalmanConfig()) -> None:
    """Correct the tracks ``rows`` of ``mean`` and ``covariance``, in place, with their (len(rows),
    4) xyah measurements."""
    z = np.asarray(measurements, dtype=np.float64).reshape(-1, 4)
    wp = config.position_weight
    if not _coupled(covariance, rows):
        _update_pairs(mean, covariance, rows, z, wp)
        return
    mean_rows, covariance_rows = mean[rows], covariance[rows]
    h = mean_rows[:, 3]
    noise = np.empty((len(rows), 4))
    noise[:, 0] = noise[:, 1] = noise[:, 3] = (wp * h) ** 2
    noise[:, 2] = 1e-2
    innovation_cov = covariance_rows[:, :4, :4].copy()
    diagonal = np.arange(4)
    innovation_cov[:, diagonal, diagonal] += noise
    # K = P H^T S^-1; S is symmetric, so K^T = S^-1 (H P) and one batched solve gives the gain.
    cross = covariance_rows[:, :4, :]                                   # H P, shape (N, 4, 8)
    gain = np.linalg.solve(innovation_cov, cross).transpose(0, 2, 1)  # (N, 8, 4)
    innovation = z - mean_rows[:, :4]
    mean[rows] = mean_rows + np.einsum("nij,nj->ni", gain, innovation)
    covariance[rows] = covariance_rows - gain @ cross


@kernel
def _coupled(covariance, rows):
    """Whether any entry coupling different coordinates is non-zero in the ``rows``: all but
    (i, i), (i, i + 4), (i + 4, i) and (i + 4, i + 4). Zero unless a rotation mixed cx and cy."""
    for row in rows:
        p = covariance[row]
        for r in range(STATE_SIZE):
            for c in range(STATE_SIZE):
                if r % 4 != c % 4 and p[r, c] != 0.0:
                    return True
    return False


@kernel
def _update_pairs(mean, covariance, rows, z, wp):
    """``update_in_place`` when the four (position, velocity) pairs are independent (no rotation
    ever coupled them): S is diagonal, and the gain is a division per coordinate. The same
    arithmetic as the general path, whose products with the zero entries add nothing."""
    for n in range(len(rows)):
        i = rows[n]
        r = wp * mean[i, 3]
        r *= r
        p = covariance[i]
        for k in range(4):
            noise = 1e-2 if k == 2 else r
            position = p[k, k]
            shared = p[k, k + 4]
            lower = p[k + 4, k]         # equal to ``shared``, up to rounding
            velocity = p[k + 4, k + 4]
            # LAPACK (OpenBLAS here) multiplies by the pivot's reciprocal; so does this, which
            # keeps the two paths equal to the last bit.
            inverse = 1.0 / (position + noise)
            gain_position = position * inverse
            gain_velocity = shared * inverse
            innovation = z[n, k] - mean[i, k]
            mean[i, k] += gain_position * innovation
            mean[i, k + 4] += gain_velocity * innovation
            p[k, k] = position - gain_position * position
            p[k, k + 4] = shared - gain_position * shared
            p[k + 4, k] = lower - gain_velocity * position
            p[k + 4, k + 4] = velocity - gain_velocity * shared
