"""The tracker on hand-built scenes whose right answer is known."""

from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest

from sftrack.tracker import (
    PRESETS,
    RESULT_COLUMNS,
    SFTrack,
    TrackerConfig,
    config_with_overrides,
    preset_config,
    track_detections,
)


def _object(frames, start, velocity, size=(30, 20), score=0.9, category=1, skip=()):
    rows = []
    for f in frames:
        if f in skip:
            continue
        x = start[0] + velocity[0] * (f - frames[0])
        y = start[1] + velocity[1] * (f - frames[0])
        rows.append((f, x, y, size[0], size[1], score, category))
    return rows


def _table(*objects):
    rows = [row for rows in objects for row in rows]
    columns = ["frame", "left", "top", "width", "height", "score", "category"]
    return pd.DataFrame(rows, columns=columns)


def _ids_by_truth(result, detections, truth_of_row):
    """For each true object, the set of track ids that took its detections."""
    matched = result[result["detection_index"] >= 0]
    truth = truth_of_row[matched["detection_index"].to_numpy()]
    return {t: set(matched["track_id"].to_numpy()[truth == t].tolist()) for t in np.unique(truth)}


def test_result_columns_and_detection_index_point_at_input_rows():
    frames = range(1, 21)
    detections = _table(_object(frames, (100, 100), (2, 0)), _object(frames, (400, 300), (0, -1)))
    detections = detections.sample(frac=1.0, random_state=0).reset_index(drop=True)  # any order
    result = track_detections(detections, preset_config("bytetrack"))
    assert tuple(result.columns) == RESULT_COLUMNS
    assert result["track_id"].nunique() == 2
    taken = result[result["detection_index"] >= 0]
    source = detections.iloc[taken["detection_index"].to_numpy()]
    assert (source["frame"].to_numpy() == taken["frame"].to_numpy()).all()
    np.testing.assert_allclose(source["left"].to_numpy(), taken["left"].to_numpy(), atol=1.0)


@pytest.mark.parametrize("preset", PRESETS)
def test_crossing_objects_keep_their_identities(preset):
    frames = range(1, 61)
    a = _object(frames, (100, 200), (8, 0.5))
    b = _object(frames, (572, 214), (-8, 0.0))
    detections = _table(a, b)
    truth = np.array([0] * len(a) + [1] * len(b))
    result = track_detections(detections, preset_config(preset))
    ids = _ids_by_truth(result, detections, truth)
    assert len(ids[0]) == 1 and len(ids[1]) == 1 and ids[0] != ids[1]


def test_classes_are_associated_separately():
    frames = range(1, 41)
    car = _object(frames, (100, 200), (6, 0), category=1)
    bus = _object(frames, (340, 200), (-6, 0), category=3)
    detections = _table(car, bus)
    truth = np.array([0] * len(car) + [1] * len(bus))
    result = track_detections(detections, preset_config("bytetrack"))
    ids = _ids_by_truth(result, detections, truth)
    assert len(ids[0]) == 1 and len(ids[1]) == 1 and ids[0] != ids[1]
    assert set(result.loc[result["track_id"] == next(iter(ids[1])), "category"]) == {3}


def test_low_confidence_only_object_is_tracked_by_sftrack_not_bytetrack():
    frames = range(1, 51)
    confident = _object(frames, (100, 100), (3, 1), score=0.9)
    faint = _object(frames, (500, 300), (-2, 1), size=(16, 10), score=0.3)
    detections = _table(confident, faint)
    faint_rows = np.arange(len(confident), len(detections))
    expectations = (("bytetrack", 0), ("uav-mc-lowinit", len(faint)), ("sftrack", len(faint)))
    for preset, expected in expectations:
        result = track_detections(detections, preset_config(preset))
        taken = np.isin(result["detection_index"], faint_rows).sum()
        assert taken == expected, preset
        assert result["track_id"].nunique() == 1 + (expected > 0)


def test_motion_only_initiation_needs_persistence():
    config = preset_config("sftrack")
    frames = range(1, 31)
    blips = [(f, 50.0 + 31 * f, 400.0, 12, 8, 0.3, 1) for f in frames]        # never in one place
    short = _object(range(5, 7), (600, 100), (1, 0), score=0.3)               # two frames only
    chain = _object(range(10, 13), (800, 200), (1, 0), score=0.3)             # three frames
    detections = _table(blips, short, chain)
    result = track_detections(detections, config)
    assert result["track_id"].nunique() == 1
    assert sorted(result["frame"].tolist()) == [10, 11, 12]   # reported from its first frame
    online = track_detections(detections, config, report_from_first_frame=False)
    assert online["frame"].tolist() == [12]
    longer = config_with_overrides(config, {"motion_only_init_frames": "4"})
    assert len(track_detections(detections, longer)) == 0


def test_low_detections_reattach_lost_tracks_without_images():
    frames = range(1, 61)
    rows = _object(frames, (100, 100), (2, 0))
    # The object fades to low scores for a while (frames 21-40) and comes back.
    rows = [(f, x, y, w, h, 0.3 if 21 <= f <= 40 else s, c) for f, x, y, w, h, s, c in rows]
    detections = _table(rows)
    result = track_detections(detections, preset_config("sftrack"))
    assert result["track_id"].nunique() == 1 and len(result) == 60
    plain = track_detections(detections, preset_config("bytetrack"))
    # ByteTrack keeps it too: it was being tracked when it faded.
    assert plain["track_id"].nunique() == 1


@pytest.mark.parametrize("gap, same_id", [(25, True), (30, True), (31, False)])
def test_lost_track_buffer(gap, same_id):
    frames = range(1, 41 + gap + 20)
    missing = set(range(41, 41 + gap))
    detections = _table(_object(frames, (100, 100), (1.5, 0.5), skip=missing))
    result = track_detections(detections, preset_config("bytetrack"))
    assert set(range(41, 41 + gap)).isdisjoint(result["frame"])
    assert (result["track_id"].nunique() == 1) == same_id


def test_buffer_scales_with_frame_rate():
    frames = range(1, 140)
    missing = set(range(41, 41 + 45))
    detections = _table(_object(frames, (100, 100), (0.5, 0.5), skip=missing))
    assert track_detections(detections, preset_config("bytetrack"))["track_id"].nunique() == 2
    slow = track_detections(detections, preset_config("bytetrack"), frame_rate=60)
    assert slow["track_id"].nunique() == 1


def test_one_frame_false_positives_do_not_become_tracks():
    rng = np.random.default_rng(3)
    rows = [(f, *rng.uniform(0, 900, 2), 20, 15, rng.uniform(0.2, 0.99), 1) for f in range(1, 80)]
    result = track_detections(_table(rows), preset_config("sftrack"))
    # ByteTrack's rule confirms what the very first frame shows; nothing after that.
    assert set(result["frame"]) <= {1} and len(result) <= 1


def test_online_update_reports_confirmed_tracks_only():
    tracker = SFTrack(preset_config("bytetrack"))
    box = np.array([[100.0, 100, 30, 20]])
    first = tracker.update(box, np.array([0.9]), np.array([1]))
    assert first.track_id.tolist() == [1]            # frame 1: confirmed at once (ByteTrack)
    tracker.update(box + 2, np.array([0.9]), np.array([1]))
    newcomer = np.vstack([box + 4, [[500.0, 300, 30, 20]]])
    third = tracker.update(newcomer, np.array([0.9, 0.9]), np.array([1, 1]))
    assert third.track_id.tolist() == [1]            # the newcomer waits one frame
    fourth = tracker.update(newcomer + 2, np.array([0.9, 0.9]), np.array([1, 1]))
    assert sorted(fourth.track_id.tolist()) == [1, 2]
    assert sorted(fourth.detection_index.tolist()) == [0, 1]


def test_empty_input_and_empty_frames():
    empty = _table()
    assert len(track_detections(empty, preset_config("sftrack"))) == 0
    detections = _table(_object(range(1, 11), (10, 10), (1, 1)),
                        _object(range(20, 31), (10, 10), (1, 1)))
    result = track_detections(detections, preset_config("bytetrack"))
    assert set(result["frame"]) == set(range(1, 11)) | set(range(20, 31))


def test_config_validation_names_the_setting():
    with pytest.raises(ValueError, match="high_threshold"):
        TrackerConfig(high_threshold=0.05)
    with pytest.raises(ValueError, match="camera_motion"):
        TrackerConfig(camera_motion="full")
    with pytest.raises(ValueError, match="unknown tracker preset"):
        preset_config("deepsort")
    with pytest.raises(ValueError, match="cannot read"):
        config_with_overrides(TrackerConfig(), {"track_buffer": "long"})
    nested = config_with_overrides(TrackerConfig(),
                                   {"camera.downscale": "2", "class_aware": "false"})
    assert nested.camera.downscale == 2.0 and nested.class_aware is False


def test_presets_switch_exactly_the_ablation_rows():
    rows = [preset_config(name) for name in PRESETS]
    assert [r.appearance_in_first_association for r in rows] == [False] + [True] * 5
    assert [r.camera_motion for r in rows] == ["none", "none", "affine", "uav", "uav", "uav"]
    assert [r.low_confidence_init for r in rows] == [False] * 4 + [True] * 2
    assert [r.traditional_second_association for r in rows] == [False] * 5 + [True]
    assert preset_config() == rows[-1]


# ----------------------------------------------------------------- with images


def _render(frame_count, objects, shift=(0.0, 0.0), seed=0):
    """Frames of a textured ground panning by ``shift`` per frame, with coloured cars on it.

    ``objects``: (start_xy, velocity_xy, size_wh, bgr) in ground coordinates. Returns the images
    and the per-frame image boxes of every object.
    """
    rng = np.random.default_rng(seed)
    ground = cv2.resize(rng.uniform(60, 200, (80, 160, 3)).astype(np.float32), (1600, 800),
                        interpolation=cv2.INTER_CUBIC).astype(np.uint8)
    images, boxes = [], []
    for f in range(frame_count):
        offset = np.array(shift) * f
        matrix = np.array([[1.0, 0, -offset[0]], [0, 1.0, -offset[1]]])
        image = cv2.warpAffine(ground, matrix, (640, 360), flags=cv2.INTER_LINEAR)
        frame_boxes = []
        for start, velocity, size, colour in objects:
            x = start[0] + velocity[0] * f - offset[0]
            y = start[1] + velocity[1] * f - offset[1]
            x1, y1 = int(round(x)), int(round(y))
            cv2.rectangle(image, (x1, y1), (x1 + size[0] - 1, y1 + size[1] - 1), colour, -1)
            cv2.rectangle(image, (x1 + 3, y1 + 3), (x1 + size[0] - 4, y1 + 6), (20, 20, 20), -1)
            frame_boxes.append((x1, y1, size[0], size[1]))
        images.append(image)
        boxes.append(frame_boxes)
    return images, boxes


def test_with_images_sftrack_tracks_a_faint_car_through_camera_pan():
    objects = [((100, 100), (2, 0), (30, 18), (40, 40, 220)),
               ((300, 200), (0, 1), (30, 18), (40, 40, 220)),
               ((450, 120), (-1, 1), (28, 17), (40, 40, 220))]
    images, boxes = _render(40, objects, shift=(6.0, 2.0))
    rows = []
    for f, frame_boxes in enumerate(boxes, start=1):
        for index, box in enumerate(frame_boxes):
            rows.append((f, *box, 0.3 if index == 2 else 0.9, 1))
    detections = _table(rows)
    faint_rows = np.flatnonzero(detections["score"].to_numpy() < 0.5)

    def images_of(frame):
        return images[frame - 1]

    for preset, tracked in (("bytetrack", False), ("sftrack", True)):
        result = track_detections(detections, preset_config(preset), images=images_of)
        taken = np.isin(result["detection_index"], faint_rows).sum()
        assert (taken >= 35) == tracked, (preset, taken)
    result = track_detections(detections, preset_config("sftrack"), images=images_of)
    assert result["track_id"].nunique() == 3


def test_camera_motion_compensation_keeps_tracks_through_a_fast_pan():
    # 14 px/frame pan with small 14x10 cars: without compensation the predicted boxes miss.
    objects = [((200 + 60 * i, 150 + 25 * i), (0.0, 0.0), (14, 10), (40, 200, 40))
               for i in range(4)]
    images, boxes = _render(30, objects, shift=(14.0, 3.0), seed=4)
    rows = [(f, *box, 0.9, 1) for f, frame_boxes in enumerate(boxes, start=1) for box in frame_boxes
            if box[0] > 0 and box[0] + box[2] < 640]
    detections = _table(rows)
    # Every other frame is missed, so the filter must coast through a 28-pixel jump.
    detections = detections[detections["frame"] % 2 == 1].reset_index(drop=True)

    def images_of(frame):
        return images[frame - 1]

    without = track_detections(detections, preset_config("bytetrack-appearance"), images=images_of)
    with_mc = track_detections(detections, preset_config("uav-mc"), images=images_of)
    assert with_mc["track_id"].nunique() == 4
    assert (with_mc["detection_index"] >= 0).sum() == len(detections)
    assert (without["detection_index"] >= 0).sum() < 0.8 * len(detections)


def test_persistence_option_starts_low_tracks_with_images_when_appearance_cannot_vouch():
    # One faint car and nothing confident to compare it with: the paper's appearance test
    # admits nothing; the scan's option lets persistence start the track, and a blip that never
    # stays in one place still starts nothing.
    images, boxes = _render(30, [((200, 150), (2, 1), (20, 12), (40, 40, 220))], shift=(3.0, 1.0))
    rows = [(f, *frame_boxes[0], 0.3, 1) for f, frame_boxes in enumerate(boxes, start=1)]
    rows += [(f, 20.0 + 19 * f, 300.0, 12, 8, 0.3, 1) for f in range(1, 31)]
    detections = _table(rows)
    car_rows = np.arange(30)

    def images_of(frame):
        return images[frame - 1]

    paper = preset_config("sftrack")
    assert not paper.low_init_persistence_with_images
    assert len(track_detections(detections, paper, images=images_of)) == 0
    option = paper.replace(low_init_persistence_with_images=True)
    result = track_detections(detections, option, images=images_of)
    assert result["track_id"].nunique() == 1
    assert np.isin(result["detection_index"], car_rows).sum() >= 28
    assert not np.isin(result["detection_index"], np.arange(30, 60)).any()
    with pytest.raises(ValueError, match="low_init_persistence_with_images"):
        TrackerConfig(low_init_persistence_with_images="yes")
