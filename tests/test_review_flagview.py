"""The flag view's crop geometry and the filmstrip's choice of frames (pure functions)."""

from __future__ import annotations

import numpy as np
import pytest

from uavdt_refine.review.flagview import (
    CropRegion,
    ViewConfig,
    filmstrip_frames,
    fit_crop,
    zoom_step,
)

IMAGE = (1024, 540)


def test_the_crop_is_centred_on_the_box_with_three_boxes_of_context():
    region = fit_crop((500, 200, 60, 30), IMAGE, aspect=4 / 3, context=3.0, min_crop=64)
    # the width limits: 3 x 60 = 180 wide, so 135 high at 4:3
    assert (region.width, region.height) == (180, 135)
    assert region.left + region.width / 2 == pytest.approx(530, abs=1)
    assert region.top + region.height / 2 == pytest.approx(215, abs=1)
    tall = fit_crop((500, 200, 20, 60), IMAGE, aspect=4 / 3, context=3.0, min_crop=64)
    assert (tall.width, tall.height) == (240, 180)  # the height limits: 3 x 60


def test_a_small_box_gets_the_minimum_crop_so_it_is_magnified_not_filling_the_view():
    region = fit_crop((300, 300, 10, 10), IMAGE, aspect=4 / 3, context=3.0, min_crop=64)
    assert (region.width, region.height) == (85, 64)
    # shown 420 px wide, the 10 px box is ~49 px on screen
    assert 420 / region.width * 10 == pytest.approx(49, abs=1)


def test_at_the_image_edge_the_crop_moves_inside_and_keeps_its_size():
    top_edge = fit_crop((400, 0, 23, 11), IMAGE, min_crop=64)  # the demo's first flag
    assert top_edge.top == 0 and (top_edge.width, top_edge.height) == (85, 64)
    assert top_edge.left <= 400 and top_edge.left + top_edge.width >= 423
    corner = fit_crop((1014, 530, 10, 10), IMAGE, min_crop=64)
    assert (corner.left + corner.width, corner.top + corner.height) == IMAGE
    assert (corner.width, corner.height) == (85, 64)
    left = fit_crop((-5, 100, 20, 20), IMAGE, min_crop=64)
    assert left.left == 0


def test_a_crop_larger_than_the_image_shrinks_to_it_keeping_the_aspect():
    region = fit_crop((0, 0, 1000, 500), IMAGE, aspect=4 / 3, context=3.0)
    assert region.height == 540 and region.width == 720
    assert region.top == 0 and 0 <= region.left <= 1024 - 720
    whole = fit_crop((0, 0, 1024, 540), IMAGE, aspect=2.0, zoom=0.5)
    assert whole.width <= 1024 and whole.height <= 540


def test_zoom_divides_the_fitted_crop_and_never_goes_below_a_few_pixels():
    fitted = fit_crop((500, 200, 60, 30), IMAGE)
    double = fit_crop((500, 200, 60, 30), IMAGE, zoom=2.0)
    assert (double.width, double.height) == (90, 68)
    assert abs((double.left + 45) - (fitted.left + 90)) <= 1  # same centre
    tiny = fit_crop((500, 200, 2, 2), IMAGE, min_crop=8, zoom=4.0)
    assert tiny.height >= 8


def test_zoom_steps_stay_on_the_slider_grid_and_in_range():
    assert zoom_step(1.0, +1) == 1.5 and zoom_step(1.0, -1) == 0.75
    assert zoom_step(4.0, +1) == 4.0 and zoom_step(0.5, -1) == 0.5
    levels = [1.0]
    for _ in range(10):
        levels.append(zoom_step(levels[-1], +1))
    assert levels[-1] == 4.0 and all(b > a for a, b in zip(levels, levels[1:4], strict=False))


def test_the_filmstrip_spreads_twelve_frames_evenly_with_first_and_last():
    frames = list(range(100, 400))
    chosen = filmstrip_frames(frames, 12)
    assert len(chosen) == 12 and chosen[0] == 100 and chosen[-1] == 399
    gaps = np.diff(chosen)
    assert gaps.max() - gaps.min() <= 1  # evenly spread
    assert chosen == sorted(set(chosen))


def test_a_short_stretch_shows_every_frame_and_a_stretch_with_holes_its_own_frames():
    assert filmstrip_frames([7, 5, 6, 5], 12) == [5, 6, 7]
    assert filmstrip_frames(range(1, 13), 12) == list(range(1, 13))
    holes = [1, 2, 3, 50, 51, 52, 53, 90, 91, 92, 93, 94, 200]
    chosen = filmstrip_frames(holes, 12)
    assert len(chosen) == 12 and set(chosen) <= set(holes)
    assert chosen[0] == 1 and chosen[-1] == 200
    assert filmstrip_frames([], 12) == []


def test_region_overlap_and_config_validation():
    region = CropRegion(10, 10, 20, 20)
    assert region.overlaps(25, 25, 10, 10) and not region.overlaps(30, 10, 5, 5)
    assert ViewConfig().crop_size == (420, 315)
    with pytest.raises(ValueError, match="context"):
        ViewConfig(context=0.5)
    with pytest.raises(ValueError, match="filmstrip"):
        ViewConfig(filmstrip=1)


def test_frame_source_crops_a_region_at_the_size_asked_and_caches_it(tmp_path):
    import base64

    import cv2

    from uavdt_refine.layout import open_dataset
    from uavdt_refine.review.frames import FrameConfig, FrameSource
    from uavdt_refine.review.sample import frame_code_colour, write_review_sample

    sample = write_review_sample(tmp_path / "s", sequences=("M0101",), frames=12)
    source = FrameSource(open_dataset(sample.root), FrameConfig(cache_frames=8))
    try:
        crop = source.get("M0101", 3, (0, 0, 12, 9), (120, 90))
        assert (crop.width, crop.height, crop.view_box) == (120, 90, (0, 0, 12, 9))
        assert source.cached("M0101", 3, (0, 0, 12, 9), (120, 90))
        assert not source.cached("M0101", 3)  # the whole frame is another request
        # the crop is the frame-code patch magnified 10x
        assert np.abs(crop.rgb()[45, 60].astype(int) - frame_code_colour(3)).max() < 24
        clipped = source.get("M0101", 3, (1000, 500, 60, 60))
        assert clipped.view_box == (1000, 500, 24, 40)
        whole = source.get("M0101", 3, (0, 0, 1024, 540))
        assert (whole.width, whole.height) == (1024, 540)
        payload = base64.b64decode(crop.data_uri.split(",", 1)[1])
        encoded = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
        assert encoded.shape == (90, 120, 3)
        with pytest.raises(ValueError, match="region"):
            source.get("M0101", 3, None, (100, 100))
    finally:
        source.close()
