"""Appearance cues: per-crop features computed once, pairwise similarities by array operations.

Three cues, all over crops of a BGR uint8 image at tlwh boxes (clipped at the image border; a box
with no pixels inside the image gives an empty crop whose similarity to anything is 0):

- Colour histogram (SFTrack's second association): joint 8x8x8 bins over (B, G, R), levels 0-31,
  32-63, ...; similarity = 1 - Bhattacharyya distance exactly as OpenCV's
  ``compareHist(..., HISTCMP_BHATTACHARYYA)`` computes it. That distance is invariant to scaling
  either histogram, so the reference's L2 normalisation is not needed and is not done.
- Scaled-image similarity (SFTrack's second association): both crops resized to 64x64 with
  INTER_AREA; similarity = 1 - MSE / 255^2, with the difference taken in floating point (the
  reference subtracts uint8 arrays, which wraps modulo 256).
- An appearance embedding for the first association and for SFTrack's initiation from low
  detections, behind the ``Embedder`` interface. The default, ``ColourGradientEmbedder``, is a
  hand-crafted descriptor (coarse colour histogram + gradient-orientation histograms); it is not a
  Re-ID network and is not called one. ``OnnxEmbedder`` runs a user-supplied ONNX Re-ID model with
  onnxruntime (an optional dependency), so a real network can be plugged in without downloads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from sftrack.boxes import tlwh_to_xyxy
from sftrack.compiled import kernel


def crop_windows(boxes_tlwh: np.ndarray, image_shape: tuple[int, ...]) -> np.ndarray:
    """Integer pixel windows (x1, y1, x2, y2) of tlwh boxes clipped to the image, shape (N, 4).

    Edges are rounded to the nearest pixel boundary; a window with x2 <= x1 or y2 <= y1 is empty.
    """
    height, width = image_shape[:2]
    xyxy = np.rint(tlwh_to_xyxy(boxes_tlwh))
    # Called per frame for a few boxes: ufuncs in place, not np.clip (whose dispatch costs more
    # than the clipping).
    np.maximum(xyxy, 0, out=xyxy)
    np.minimum(xyxy, np.array([width, height, width, height], dtype=np.float64), out=xyxy)
    return xyxy.astype(np.int64)


def _crops(image: np.ndarray, windows: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    valid = (windows[:, 2] > windows[:, 0]) & (windows[:, 3] > windows[:, 1])
    crops = [image[y1:y2, x1:x2] for x1, y1, x2, y2 in windows.tolist()]
    return crops, valid


def colour_histograms(image: np.ndarray, boxes_tlwh: np.ndarray, bins: int = 8) -> np.ndarray:
    """Joint (B, G, R) histograms of the crops, shape (N, bins**3), as pixel counts.

    Bin index is ``(b // step) * bins**2 + (g // step) * bins + r // step`` with
    ``step = 256 // bins``,
    the layout of ``cv2.calcHist([crop], [0, 1, 2], None, [bins] * 3, [0, 256] * 3).ravel()``.
    One compiled pass over the crops' pixels (:func:`joint_histograms`): a frame's crops are
    a few dozen small windows, where array calls per crop cost more than the counting.
    """
    if 256 % bins:
        raise ValueError(f"histogram bins must divide 256, got {bins}")
    windows = crop_windows(boxes_tlwh, image.shape)
    if len(windows) == 0:
        return np.zeros((0, bins**3))
    return joint_histograms(image, windows, int(np.log2(256 // bins)), bins)


@kernel
def joint_histograms(image, windows, shift, bins):
    """:func:`colour_histograms` of the (x1, y1, x2, y2) pixel ``windows`` (inside the BGR
    ``image``; an empty window counts nothing), each level ``value >> shift``."""
    counts = np.zeros((len(windows), bins * bins * bins))
    for k in range(len(windows)):
        for y in range(windows[k, 1], windows[k, 3]):
            for x in range(windows[k, 0], windows[k, 2]):
                code = (((np.int64(image[y, x, 0]) >> shift) * bins
                         + (np.int64(image[y, x, 1]) >> shift)) * bins
                        + (np.int64(image[y, x, 2]) >> shift))
                counts[k, code] += 1.0
    return counts


def bhattacharyya_similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise 1 - Bhattacharyya distance of histogram rows (OpenCV's definition), shape (N, M).

    d = sqrt(1 - sum(sqrt(h1 * h2)) / sqrt(sum(h1) * sum(h2))); an all-zero histogram has
    distance 1 (similarity 0) to everything.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return _similarity(np.sqrt(a) @ np.sqrt(b).T,
                       np.sqrt(a.sum(axis=1)[:, None] * b.sum(axis=1)[None, :]))


def paired_bhattacharyya_similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`bhattacharyya_similarity` of row k of ``a`` with row k of ``b`` only, shape (N,)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return _similarity(np.sqrt(a * b).sum(axis=1), np.sqrt(a.sum(axis=1) * b.sum(axis=1)))


def _similarity(coefficient: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """1 - Bhattacharyya distance from the summed sqrt(h1 * h2) and sqrt(sum(h1) * sum(h2))."""
    with np.errstate(divide="ignore", invalid="ignore"):
        coefficient = np.where(mass > np.finfo(float).eps, coefficient / mass, 0.0)
    return 1.0 - np.sqrt(np.maximum(1.0 - coefficient, 0.0))


def scaled_images(image: np.ndarray, boxes_tlwh: np.ndarray, size: int = 64,
                  dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Crops resized to ``size`` x ``size`` (INTER_AREA), flattened: (N, size*size*C) ``dtype``
    (float64 for :func:`mse_similarity`'s matrix products; np.uint8 holds the same values in an
    eighth of the memory), and a validity mask (False for empty crops, whose rows are zero)."""
    windows = crop_windows(boxes_tlwh, image.shape)
    crops, valid = _crops(image, windows)
    channels = 1 if image.ndim == 2 else image.shape[2]
    out = np.zeros((len(windows), size * size * channels), dtype=dtype)
    for row, (crop, ok) in enumerate(zip(crops, valid, strict=True)):
        if ok:
            out[row] = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA).reshape(-1)
    return out, valid


def mse_similarity(a: np.ndarray, a_valid: np.ndarray, b: np.ndarray, b_valid: np.ndarray
                   ) -> np.ndarray:
    """Pairwise 1 - MSE / 255^2 of flattened scaled images, shape (N, M); 0 where a crop is empty.

    Uses |x - y|^2 = |x|^2 + |y|^2 - 2 x.y so the whole matrix is one matrix product.
    """
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    squared = (a * a).sum(axis=1)[:, None] + (b * b).sum(axis=1)[None, :] - 2.0 * (a @ b.T)
    mse = np.clip(squared, 0.0, None) / a.shape[1]
    similarity = 1.0 - mse / 255.0**2
    return np.where(a_valid[:, None] & b_valid[None, :], similarity, 0.0)


def grey_levels(image: np.ndarray) -> np.ndarray:
    """A BGR image in grey levels (``cv2.COLOR_BGR2GRAY``, pixel by pixel: a window's values are
    those of the whole frame's conversion); a grey image as it is."""
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image


def grey_template(image: np.ndarray, box_tlwh: np.ndarray, min_side: int = 3,
                  min_contrast: float = 2.0) -> np.ndarray | None:
    """The grey patch under one box (rounded to pixels) to search for elsewhere, or None if the
    box is smaller than ``min_side`` px, not wholly inside the image, or flat (grey-level
    standard deviation below ``min_contrast``: a flat patch matches anywhere). A BGR frame is
    converted to grey levels (``cv2.COLOR_BGR2GRAY``) under the box only."""
    left, top = int(round(box_tlwh[0])), int(round(box_tlwh[1]))
    width, height = int(round(box_tlwh[2])), int(round(box_tlwh[3]))
    if (width < min_side or height < min_side or left < 0 or top < 0
            or left + width > image.shape[1] or top + height > image.shape[0]):
        return None
    patch = image[top:top + height, left:left + width]
    patch = grey_levels(patch)
    return patch.copy() if float(patch.std()) >= min_contrast else None


def best_template_match(image: np.ndarray, template: np.ndarray, centre: tuple[float, float],
                        radius: float) -> tuple[float, float, float] | None:
    """Best normalised cross-correlation (``cv2.TM_CCOEFF_NORMED``) of ``template`` placed with
    its centre within ``radius`` px of ``centre`` (x, y) in ``image``: (score, x, y) of the
    best placement's centre, or None where the window left inside the image is too small. A BGR
    ``image`` is converted to grey levels (``cv2.COLOR_BGR2GRAY``) inside that window only
    (pixel by pixel, so to the values of the whole frame's conversion)."""
    height, width = template.shape
    x0 = max(int(np.floor(centre[0] - width / 2 - radius)), 0)
    y0 = max(int(np.floor(centre[1] - height / 2 - radius)), 0)
    x1 = min(int(np.ceil(centre[0] + width / 2 + radius)), image.shape[1])
    y1 = min(int(np.ceil(centre[1] + height / 2 + radius)), image.shape[0])
    if x1 - x0 < width or y1 - y0 < height:
        return None
    response = cv2.matchTemplate(grey_levels(image[y0:y1, x0:x1]), template,
                                 cv2.TM_CCOEFF_NORMED)
    _, best, _, (dx, dy) = cv2.minMaxLoc(response)
    return float(best), x0 + dx + width / 2, y0 + dy + height / 2


def keep_top_k(similarity: np.ndarray, k: int, worst: float = 0.0) -> np.ndarray:
    """Keep each row's ``k`` largest entries; set the rest to ``worst`` (the reference's rule)."""
    if similarity.shape[1] <= k:
        return similarity
    threshold = -np.partition(-similarity, k - 1, axis=1)[:, k - 1 : k]
    # Ties at the k-th value are kept: the reference sorts, and which tie wins is arbitrary there.
    return np.where(similarity >= threshold, similarity, worst)


def cosine_similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise cosine similarity of L2-normalised rows (zero rows give 0), shape (N, M)."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return np.clip(a @ b.T, -1.0, 1.0)


def normalise_rows(features: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(features, axis=1, keepdims=True)
    return np.divide(features, norm, out=np.zeros_like(features), where=norm > 0)


@runtime_checkable
class Embedder(Protocol):
    """Appearance embedding: L2-normalised vectors whose dot product says "same object".

    ``embed(image, boxes_tlwh)`` returns (N, dim) float rows, all-zero for empty crops.
    """

    name: str

    def embed(self, image: np.ndarray, boxes_tlwh: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class ColourGradientEmbedder:
    """Hand-crafted appearance descriptor (the default; not a learned Re-ID model).

    Each crop is resized to ``size`` x ``size`` (INTER_AREA); the descriptor concatenates
    a square-rooted joint colour histogram with ``colour_bins``**3 bins (so the dot product of two
    colour parts is their Bhattacharyya coefficient) and, per cell of a ``cells`` x ``cells``
    grid, a magnitude-weighted histogram of unsigned gradient orientations with
    ``orientation_bins`` bins (shape and layout, HOG-like). The two halves are normalised
    separately and weighted equally. Everything is computed for all crops of a frame at once.
    """

    size: int = 16
    colour_bins: int = 4
    orientation_bins: int = 8
    cells: int = 2
    name: str = "colour-gradient-histogram"

    def __post_init__(self) -> None:
        if self.size < 4 or self.size % self.cells:
            raise ValueError(f"ColourGradientEmbedder.size must be >= 4 and a multiple of cells, "
                             f"got {self.size}")
        if 256 % self.colour_bins:
            raise ValueError(f"ColourGradientEmbedder.colour_bins must divide 256, "
                             f"got {self.colour_bins}")
        if self.orientation_bins < 2:
            raise ValueError(f"ColourGradientEmbedder.orientation_bins must be >= 2, "
                             f"got {self.orientation_bins}")

    @property
    def dim(self) -> int:
        return self.colour_bins**3 + self.cells**2 * self.orientation_bins

    def embed(self, image: np.ndarray, boxes_tlwh: np.ndarray) -> np.ndarray:
        windows = crop_windows(boxes_tlwh, image.shape)
        n = len(windows)
        if n == 0:
            return np.zeros((0, self.dim))
        crops, valid = _crops(image, windows)
        s = self.size
        patches = np.zeros((n, s, s, 3), dtype=np.uint8)
        for row, (crop, ok) in enumerate(zip(crops, valid, strict=True)):
            if ok:
                patch = cv2.resize(crop, (s, s), interpolation=cv2.INTER_AREA)
                patches[row] = patch if patch.ndim == 3 else patch[..., None]
        colour = self._colour(patches)
        shape = self._gradients(patches)
        # Equal weight to both halves; a flat crop (no gradients) is described by colour alone.
        features = normalise_rows(np.concatenate([normalise_rows(colour), normalise_rows(shape)],
                                                 axis=1))
        features[~valid] = 0.0
        return features

    def _colour(self, patches: np.ndarray) -> np.ndarray:
        n = len(patches)
        bins = self.colour_bins
        levels = (patches >> int(np.log2(256 // bins))).astype(np.int64).reshape(n, -1, 3)
        codes = (levels[..., 0] * bins + levels[..., 1]) * bins + levels[..., 2]
        codes += (np.arange(n) * bins**3)[:, None]
        counts = np.bincount(codes.ravel(), minlength=n * bins**3).reshape(n, bins**3)
        return np.sqrt(counts.astype(np.float64))

    def _gradients(self, patches: np.ndarray) -> np.ndarray:
        n = len(patches)
        grey = patches.astype(np.float32).mean(axis=3)
        gx = np.zeros_like(grey)
        gy = np.zeros_like(grey)
        gx[:, :, 1:-1] = grey[:, :, 2:] - grey[:, :, :-2]
        gy[:, 1:-1, :] = grey[:, 2:, :] - grey[:, :-2, :]
        magnitude = np.hypot(gx, gy)
        orientation = np.mod(np.arctan2(gy, gx), np.pi)
        bins = self.orientation_bins
        index = np.minimum((orientation / np.pi * bins).astype(np.int64), bins - 1)
        cell = self.size // self.cells
        rows = np.arange(self.size) // cell
        cell_index = rows[:, None] * self.cells + rows[None, :]           # (size, size)
        owner = (np.arange(n) * self.cells**2 * bins)[:, None, None]
        codes = cell_index[None] * bins + index + owner
        length = n * self.cells**2 * bins
        histogram = np.bincount(codes.ravel(), weights=magnitude.ravel(), minlength=length)
        return histogram.reshape(n, -1).astype(np.float64)


class OnnxEmbedder:
    """A user-supplied ONNX Re-ID model (onnxruntime, CPU), e.g. an exported FastReID network.

    Crops are resized to the model's input size (``input_size`` = (width, height) overrides a
    dynamic one), optionally converted to RGB, scaled to [0, 1], normalised with ``mean`` / ``std``
    and fed as an NCHW float32 batch; the output rows are L2-normalised. ``threads`` bounds the
    intra-op thread count so tracking stays on the cores it was given.
    """

    def __init__(self, model_path: str | os.PathLike, *, input_size: tuple[int, int] | None = None,
                 rgb: bool = True, mean: tuple[float, float, float] = (0.485, 0.456, 0.406),
                 std: tuple[float, float, float] = (0.229, 0.224, 0.225), threads: int = 1):
        try:
            import onnxruntime
        except ImportError as error:  # pragma: no cover - depends on the environment
            raise ImportError("OnnxEmbedder needs onnxruntime: "
                              "pip install 'uavdt-refine[onnx]'") from error
        if not os.path.exists(model_path):
            raise FileNotFoundError(f"ONNX model not found: {model_path}")
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        self._session = onnxruntime.InferenceSession(
            str(model_path), sess_options=options, providers=["CPUExecutionProvider"],
        )
        model_input = self._session.get_inputs()[0]
        self._input_name = model_input.name
        shape = model_input.shape
        if input_size is None:
            if not (isinstance(shape[2], int) and isinstance(shape[3], int)):
                raise ValueError("the ONNX model has a dynamic input size; "
                                 "pass input_size=(width, height)")
            input_size = (shape[3], shape[2])
        self.input_size = input_size
        self._fixed_batch = shape[0] if isinstance(shape[0], int) else None
        self.rgb = rgb
        self._mean = np.asarray(mean, dtype=np.float32).reshape(1, 3, 1, 1)
        self._std = np.asarray(std, dtype=np.float32).reshape(1, 3, 1, 1)
        self.name = f"onnx:{os.path.basename(str(model_path))}"

    def embed(self, image: np.ndarray, boxes_tlwh: np.ndarray) -> np.ndarray:
        windows = crop_windows(boxes_tlwh, image.shape)
        crops, valid = _crops(image, windows)
        width, height = self.input_size
        batch = np.zeros((len(windows), height, width, 3), dtype=np.uint8)
        for row, (crop, ok) in enumerate(zip(crops, valid, strict=True)):
            if ok:
                batch[row] = cv2.resize(crop, (width, height), interpolation=cv2.INTER_LINEAR)
        if self.rgb:
            batch = batch[..., ::-1]
        tensor = (batch.transpose(0, 3, 1, 2).astype(np.float32) / 255.0 - self._mean) / self._std
        if len(tensor) == 0:
            output_shape = self._session.get_outputs()[0].shape
            return np.zeros((0, int(np.prod([d for d in output_shape[1:] if isinstance(d, int)]))))
        step = self._fixed_batch or len(tensor)
        outputs = []
        for start in range(0, len(tensor), step):
            chunk = tensor[start : start + step]
            if len(chunk) < step:  # a model with a fixed batch size: pad the last chunk
                chunk = np.concatenate([chunk, np.zeros((step - len(chunk), *chunk.shape[1:]),
                                                        dtype=np.float32)])
            output = self._session.run(None, {self._input_name: np.ascontiguousarray(chunk)})[0]
            outputs.append(output.reshape(len(chunk), -1)[: len(tensor) - start])
        features = np.concatenate(outputs).astype(np.float64)
        features = normalise_rows(features)
        features[~valid] = 0.0
        return features
