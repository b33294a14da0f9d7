"""What the image cues are worth, learnt from the sequence under review
(uavdt_refine.rules.image_cues), the references the cues compare with
(rules.appearance.clear_references) and the hidden-border logit learnt from the annotation
(rules.holes.hidden_border_logit)."""

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.rules import RulesConfig, add_appearance_evidence
from uavdt_refine.rules.appearance import clear_references
from uavdt_refine.rules.holes import hidden_border_logit
from uavdt_refine.rules.image_cues import (
    CUE_NAMES,
    cue_log_ratios,
    reference_pairs,
    sample_frames,
)


def boxes(ident: int, frames, left: float, top: float, width: float = 30.0,
          height: float = 20.0) -> pd.DataFrame:
    frames = list(frames)
    return pd.DataFrame({"frame": frames, "id": ident, "left": left, "top": top,
                         "width": width, "height": height})


def cue_samples(rng, count: int, centre: float) -> np.ndarray:
    return np.clip(rng.normal(centre, 0.08, size=(count, len(CUE_NAMES))), 0, 1)


def test_the_log_ratio_follows_the_samples_and_is_clipped_by_their_number():
    rng = np.random.default_rng(0)
    objects, ground = cue_samples(rng, 60, 0.8), cue_samples(rng, 40, 0.3)
    query = np.array([[1.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.55, 0.55, 0.55, 0.55]])
    ratio, report = cue_log_ratios(objects, ground, query, RulesConfig())
    bound = np.log1p(40)
    # Samples that never overlap support a ratio of about their number, and no more.
    assert ratio[0] == pytest.approx(bound) and ratio[1] == pytest.approx(-bound)
    assert -bound < ratio[2] < bound
    fit = report["fits"][0]
    assert fit["fitted"] and fit["object"] == 60 and fit["ground"] == 40
    assert fit["bound"] == pytest.approx(bound, abs=1e-3)
    # More samples support a larger ratio.
    many, _ = cue_log_ratios(cue_samples(rng, 400, 0.8), cue_samples(rng, 400, 0.3), query,
                             RulesConfig())
    assert many[0] > ratio[0] and many[1] < ratio[1]


def test_each_set_of_known_cues_gets_its_own_fit_and_no_cue_no_ratio():
    rng = np.random.default_rng(1)
    objects, ground = cue_samples(rng, 50, 0.7), cue_samples(rng, 50, 0.4)
    # Only the surroundings tell here: high on the ground, low on an object.
    objects[:, 3], ground[:, 3] = 0.3, 0.8
    objects[:, 3] += rng.normal(0, 0.05, 50)
    ground[:, 3] += rng.normal(0, 0.05, 50)
    query = np.array([[np.nan, np.nan, np.nan, 0.85], [np.nan, np.nan, np.nan, 0.25],
                      [np.nan] * 4, [0.7, 0.7, np.nan, np.nan]])
    ratio, report = cue_log_ratios(objects, ground, query, RulesConfig())
    assert ratio[0] < -1 and ratio[1] > 1 and ratio[2] == 0.0 and ratio[3] > 0
    assert sorted(tuple(f["cues"]) for f in report["fits"]) == [
        ("histogram", "scaled"), ("surroundings",)]


def test_too_few_samples_leave_the_cues_evidence_only():
    rng = np.random.default_rng(2)
    ratio, report = cue_log_ratios(cue_samples(rng, 50, 0.8), cue_samples(rng, 5, 0.3),
                                   np.array([[0.9, 0.9, 0.9, 0.9]]),
                                   RulesConfig(image_cue_min_samples=6))
    assert ratio.tolist() == [0.0] and report["fits"][0]["fitted"] is False


def test_the_samples_are_unflagged_supported_boxes_and_empty_ground_beside_them():
    gt = pd.concat([boxes(1, range(1, 101), 100, 100), boxes(2, range(1, 101), 400, 300),
                    boxes(3, range(1, 101), 130, 100)], ignore_index=True)
    # Track 2 is flagged in frames 1-50; the detector sees tracks 1 and 3 only.
    named = pd.MultiIndex.from_arrays([np.full(50, 2), np.arange(1, 51)])
    detections = gt[gt["id"] != 2].drop(columns="id")
    config = RulesConfig(image_cue_sample_frames=10)
    pairs = reference_pairs(gt, named, np.array([4, 4, 4]), config, detections)
    objects, ground = pairs[pairs["object"]], pairs[~pairs["object"]]
    assert len(objects) == 20 and len(np.unique(objects["frame"])) == 10
    assert set(objects["frame"]) == set(sample_frames(gt, 10))
    # Every reference is its own track's box 4 frames away, outside the flagged ones.
    assert (np.abs(objects["ref_frame"] - objects["frame"]) == 4).all()
    assert set(objects["left"]) <= {100.0, 130.0} and (objects["ref_left"] == objects["left"]).all()
    # Ground probes overlap no annotated box and no detection, and keep their box's reference.
    from uavdt_refine.rules.candidates import best_overlap, boxes_of

    for table in (gt, detections):
        overlap, _ = best_overlap(ground["frame"].to_numpy(), boxes_of(ground),
                                  table["frame"].to_numpy(), boxes_of(table))
        assert (overlap == 0).all()
    assert len(ground) > 0 and set(ground["ref_left"]) <= {100.0, 130.0}
    assert not (ground["left"].isin([100.0, 130.0]) & ground["top"].eq(100.0)).any()


def test_references_are_the_tracks_clear_boxes():
    gt = pd.concat([boxes(1, range(1, 11), 100, 100), boxes(2, range(1, 6), 300, 100)],
                   ignore_index=True)
    attributes = gt.assign(occlusion=np.where(gt["frame"] >= 8, 2, 1), out_of_view=1)
    chosen = clear_references(gt, attributes)
    # Track 1 keeps its clear boxes (1-7); track 2, with none clear in 1-5... is clear too.
    assert chosen[chosen["id"] == 1]["frame"].tolist() == list(range(1, 8))
    assert chosen[chosen["id"] == 2]["frame"].tolist() == list(range(1, 6))
    hidden = gt.assign(occlusion=np.where(gt["id"] == 2, 2, 1), out_of_view=1)
    # A track with no clear box keeps all of its boxes.
    assert clear_references(gt, hidden)[lambda t: t["id"] == 2]["frame"].tolist() == [1, 2, 3,
                                                                                   4, 5]
    assert clear_references(gt, None) is gt


def test_the_hidden_border_logit_is_the_clear_hole_rate_over_the_rate_beside_occlusion():
    # Ten tracks of 40 frames; the annotators hid the object behind an occluder in five of
    # them (a hole right after a box marked largely occluded) and forgot one box in one clear
    # stretch.
    tracks = []
    for ident in range(10):
        frames = [f for f in range(1, 41) if not (ident < 5 and 20 <= f <= 24)
                  and not (ident == 9 and f == 30)]
        tracks.append(boxes(ident, frames, 100 + 50 * ident, 100))
    gt = pd.concat(tracks, ignore_index=True)
    occluded = (gt["id"] < 5) & (gt["frame"] == 19)
    attributes = gt.assign(occlusion=np.where(occluded, 2, 1), out_of_view=1)
    logit = hidden_border_logit(gt, attributes)
    steps = len(gt) - 10
    beside, holes_beside = 10, 5       # the steps into and out of each occluded box
    clear, holes_clear = steps - beside, 1
    expected = np.log(((holes_clear + 0.5) / (clear + 1)) / ((holes_beside + 0.5) / (beside + 1)))
    assert logit == pytest.approx(expected) and logit < -3
    assert hidden_border_logit(gt, None) == 0.0
    assert hidden_border_logit(gt, attributes.assign(occlusion=1)) == 0.0
    # No steps, no evidence.
    assert hidden_border_logit(gt.iloc[:0], attributes) == 0.0


def _ground_with_cars(cars: dict[int, list[tuple[int, int]]]):
    rng = np.random.default_rng(3)
    ground = rng.integers(90, 140, size=(540, 1024, 3), dtype=np.uint8)

    def image_of(frame: int) -> np.ndarray:
        image = ground.copy()
        for left, top in cars.get(frame, []):
            image[top:top + 20, left:left + 30] = (30, 40, 200)
            image[top + 5:top + 9, left + 4:left + 26] = (220, 220, 220)
        return image

    return image_of


def test_a_removal_box_is_judged_by_what_the_sequence_teaches_and_the_model_is_reported():
    # Three still cars, 30 frames each; track 1's last 10 boxes go on after its car left.
    gt = pd.concat([boxes(1, range(1, 41), 100, 100), boxes(2, range(1, 31), 400, 200),
                    boxes(3, range(1, 31), 700, 300)], ignore_index=True)
    image_of = _ground_with_cars({f: [(100, 100), (400, 200), (700, 300)] if f <= 30 else []
                                  for f in range(1, 41)})
    flags = pd.DataFrame([{"frame": f, "left": 100.0, "top": 100.0, "width": 30.0,
                           "height": 20.0, "gt_id": 1, "proposal_id": -1, "category": 1,
                           "group": 0, "kind": "out_of_span", "score": 0.5, "evidence": "{}"}
                          for f in range(26, 41)])
    shifts: dict = {}
    judged = add_appearance_evidence(flags, gt, image_of, RulesConfig(), shifts=shifts)
    on_car = judged["frame"].to_numpy() <= 30
    assert (judged["score"][on_car] < 0.5).all() and (judged["score"][~on_car] > 0.5).all()
    assert shifts["image_cues"]["object_samples"] > 0
    assert any(fit["fitted"] for fit in shifts["image_cues"]["fits"])
    assert judged["evidence"].str.contains('"image_log_ratio":').all()
