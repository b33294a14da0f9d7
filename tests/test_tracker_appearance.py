"""Appearance cues against direct OpenCV calls, crops at borders, and the ONNX embedding path."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sftrack.appearance import (
    ColourGradientEmbedder,
    Embedder,
    OnnxEmbedder,
    best_template_match,
    bhattacharyya_similarity,
    colour_histograms,
    cosine_similarity,
    crop_windows,
    grey_template,
    keep_top_k,
    mse_similarity,
    scaled_images,
)


@pytest.fixture
def image():
    rng = np.random.default_rng(0)
    picture = rng.integers(0, 256, (120, 200, 3), dtype=np.uint8)
    picture[10:40, 20:60] = (200, 30, 30)       # a blue-ish block (BGR)
    picture[70:100, 120:170] = (30, 30, 200)    # a red block
    return picture


BOXES = np.array([
    [20, 10, 40, 30],      # the blue block
    [120, 70, 50, 30],     # the red block
    [5.4, 50.6, 17.2, 9.9],  # fractional edges
    [180, 100, 50, 50],    # runs off the bottom-right corner
    [-30, -20, 45, 35],    # runs off the top-left corner
])


def _direct_crop(image, box):
    x1, y1, x2, y2 = np.rint([box[0], box[1], box[0] + box[2], box[1] + box[3]]).astype(int)
    h, w = image.shape[:2]
    return image[max(y1, 0):min(y2, h), max(x1, 0):min(x2, w)]


def test_histograms_equal_cv2_calchist(image):
    ours = colour_histograms(image, BOXES)
    for row, box in enumerate(BOXES):
        crop = np.ascontiguousarray(_direct_crop(image, box))
        direct = cv2.calcHist([crop], [0, 1, 2], None, [8, 8, 8], [0, 256, 0, 256, 0, 256])
        np.testing.assert_array_equal(ours[row], direct.ravel())


def test_histogram_similarity_equals_one_minus_cv2_bhattacharyya(image):
    hist = colour_histograms(image, BOXES)
    similarity = bhattacharyya_similarity(hist, hist[::-1])
    for i in range(len(BOXES)):
        for j in range(len(BOXES)):
            a = hist[i].astype(np.float32).reshape(8, 8, 8)
            b = hist[::-1][j].astype(np.float32).reshape(8, 8, 8)
            # OpenCV normalises nothing for this metric either: it divides by the masses.
            for scaled in (1.0, 1 / max(np.linalg.norm(a), 1e-12)):
                direct = cv2.compareHist(a * scaled, b, cv2.HISTCMP_BHATTACHARYYA)
                assert similarity[i, j] == pytest.approx(1 - direct, abs=1e-5)


def test_scaled_image_similarity_equals_direct_float_mse(image):
    scaled, valid = scaled_images(image, BOXES, 64)
    assert valid.all()
    similarity = mse_similarity(scaled, valid, scaled[::-1], valid[::-1])
    for i, box_a in enumerate(BOXES):
        a = cv2.resize(_direct_crop(image, box_a), (64, 64), interpolation=cv2.INTER_AREA)
        for j, box_b in enumerate(BOXES[::-1]):
            b = cv2.resize(_direct_crop(image, box_b), (64, 64), interpolation=cv2.INTER_AREA)
            mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
            assert similarity[i, j] == pytest.approx(1 - mse / 255**2, abs=1e-9)


def _bincount_histograms(image, boxes, bins):
    """The per-crop array code the compiled histogram pass replaced (the oracle)."""
    windows = crop_windows(boxes, image.shape)
    pixels = [image[y1:y2, x1:x2].reshape(-1, 3) if x2 > x1 and y2 > y1 else np.zeros((0, 3),
              np.uint8) for x1, y1, x2, y2 in windows]
    levels = (np.concatenate(pixels) >> int(np.log2(256 // bins))).astype(np.int64)
    codes = (levels[:, 0] * bins + levels[:, 1]) * bins + levels[:, 2]
    codes += np.repeat(np.arange(len(windows)) * bins**3, [len(p) for p in pixels])
    return np.bincount(codes, minlength=len(windows) * bins**3).reshape(
        len(windows), -1).astype(np.float64)


def test_histograms_are_the_per_crop_bincount_on_any_frame_layout():
    rng = np.random.default_rng(5)
    frame = rng.integers(0, 256, (90, 160, 3), dtype=np.uint8)
    boxes = np.column_stack([rng.uniform(-40, 170, (60, 2)), rng.uniform(-3, 50, (60, 2))])
    read_only = frame.copy()
    read_only.flags.writeable = False
    for image in (frame, read_only, frame[5:80, 7:150]):
        for bins in (2, 4, 8, 16):
            np.testing.assert_array_equal(colour_histograms(image, boxes, bins),
                                          _bincount_histograms(image, boxes, bins))


def test_scaled_images_as_uint8_hold_the_float_values(image):
    as_float, valid = scaled_images(image, BOXES, 16)
    as_bytes, same_valid = scaled_images(image, BOXES, 16, np.uint8)
    assert as_bytes.dtype == np.uint8
    np.testing.assert_array_equal(as_bytes.astype(np.float64), as_float)
    np.testing.assert_array_equal(same_valid, valid)


def test_template_cues_on_a_colour_frame_equal_those_on_its_grey_conversion(image):
    # Only the window searched (and the patch cut) is converted to grey: the values are the
    # whole frame's conversion's.
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    for box in ([20, 10, 40, 30], [120.4, 70.6, 50, 30], [150, 90, 50, 30]):
        patch = grey_template(image, np.array(box, dtype=float))
        expected = grey_template(grey, np.array(box, dtype=float))
        if expected is None:
            assert patch is None
            continue
        np.testing.assert_array_equal(patch, expected)
        for centre, radius in (((45.0, 30.0), 6.0), ((190.0, 110.0), 12.0), ((100.0, 60.0), 3)):
            assert best_template_match(image, patch, centre, radius) == best_template_match(
                grey, expected, centre, radius)


def test_difference_is_not_wrapped_modulo_256():
    dark = np.zeros((10, 10, 3), dtype=np.uint8)
    bright = np.full((10, 10, 3), 255, dtype=np.uint8)
    picture = np.concatenate([dark, bright], axis=1)
    boxes = np.array([[0, 0, 10, 10], [10, 0, 10, 10]])
    scaled, valid = scaled_images(picture, boxes, 8)
    # uint8 subtraction would give 0 - 255 = 1 (mod 256) and a near-perfect similarity.
    assert mse_similarity(scaled[:1], valid[:1], scaled[1:], valid[1:])[0, 0] == pytest.approx(0.0)


def test_empty_and_degenerate_crops_have_zero_similarity(image):
    boxes = np.array([[20, 10, 40, 30], [500, 500, 10, 10], [30, 30, 0, 12], [-50, 5, 20, 20]])
    windows = crop_windows(boxes, image.shape)
    assert windows[1].tolist() == [200, 120, 200, 120]
    hist = colour_histograms(image, boxes)
    assert hist[0].sum() == 40 * 30 and (hist[1:] == 0).all()
    similarity = bhattacharyya_similarity(hist, hist)
    assert similarity[0, 0] == pytest.approx(1.0)
    assert (similarity[1:, :] == 0).all() and (similarity[:, 1:] == 0).all()
    scaled, valid = scaled_images(image, boxes)
    assert valid.tolist() == [True, False, False, False]
    assert (mse_similarity(scaled, valid, scaled, valid)[1:] == 0).all()
    embedding = ColourGradientEmbedder().embed(image, boxes)
    assert (embedding[1:] == 0).all()
    assert np.linalg.norm(embedding[0]) == pytest.approx(1.0)


def test_keep_top_k_keeps_each_rows_best_entries():
    similarity = np.array([[0.9, 0.1, 0.5, 0.7, 0.2], [0.3, 0.3, 0.8, 0.1, 0.95]])
    kept = keep_top_k(similarity, 3)
    assert kept.tolist() == [[0.9, 0.0, 0.5, 0.7, 0.0], [0.3, 0.3, 0.8, 0.0, 0.95]]
    assert keep_top_k(similarity[:, :2], 3) is not None


def test_default_embedding_is_honest_and_discriminates_colour(image):
    embedder = ColourGradientEmbedder()
    assert isinstance(embedder, Embedder)
    assert "reid" not in embedder.name.lower().replace("-", "")
    features = embedder.embed(image, BOXES[:2])
    again = embedder.embed(image, BOXES[:2] + [0.2, 0.2, 0, 0])
    assert features.shape == (2, embedder.dim)
    similarity = cosine_similarity(features, again)
    assert similarity[0, 0] > 0.99 and similarity[1, 1] > 0.99
    assert similarity[0, 1] < 0.8       # blue block vs red block


def _tiny_onnx_model(path, size=8, batch=None):
    onnx = pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper

    graph = helper.make_graph(
        [helper.make_node("GlobalAveragePool", ["input"], ["pooled"]),
         helper.make_node("Flatten", ["pooled"], ["embedding"], axis=1)],
        "mean-colour",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT,
                                       [batch or "batch", 3, size, size])],
        [helper.make_tensor_value_info("embedding", TensorProto.FLOAT, [batch or "batch", 3])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


@pytest.mark.parametrize("batch", [None, 1, 4])
def test_onnx_embedder_runs_a_model_end_to_end(tmp_path, image, batch):
    model = _tiny_onnx_model(tmp_path / "mean_colour.onnx", batch=batch)
    mean, std = (0.5, 0.4, 0.3), (0.2, 0.25, 0.3)
    embedder = OnnxEmbedder(model, mean=mean, std=std)
    assert embedder.input_size == (8, 8)
    boxes = np.vstack([BOXES, [[500, 500, 5, 5]]])
    features = embedder.embed(image, boxes)
    assert features.shape == (len(boxes), 3)
    for row, box in enumerate(BOXES):
        crop = cv2.resize(_direct_crop(image, box), (8, 8), interpolation=cv2.INTER_LINEAR)
        rgb = crop[..., ::-1].astype(np.float32) / 255.0
        expected = ((rgb - mean) / std).reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(features[row], expected / np.linalg.norm(expected), atol=1e-5)
    assert (features[-1] == 0).all()    # the crop outside the image


def test_onnx_embedder_plugs_into_the_tracker(tmp_path, image):
    from sftrack.tracker import SFTrack, preset_config

    embedder = OnnxEmbedder(_tiny_onnx_model(tmp_path / "m.onnx"))
    tracker = SFTrack(preset_config("sftrack"), embedder=embedder)
    boxes = BOXES[:2].astype(float)
    for step in range(4):
        result = tracker.update(boxes + [step, 0, 0, 0], np.array([0.9, 0.9]), np.array([1, 1]),
                                image=np.roll(image, step, axis=1))
    assert sorted(result.track_id.tolist()) == [1, 2]


def test_onnx_embedder_reports_a_missing_model(tmp_path):
    pytest.importorskip("onnxruntime")
    with pytest.raises(FileNotFoundError, match="ONNX model not found"):
        OnnxEmbedder(tmp_path / "none.onnx")
