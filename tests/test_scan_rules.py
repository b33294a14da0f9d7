"""The discrepancy rules on hand-built tables: box pairing, group numbering across kinds, the
rules settings. Each rule's own tests are in test_scan_missing_rules.py, test_scan_removal_rules.py
and test_scan_appearance_rules.py."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scenes import as_detections, as_proposal, track

from sftrack.boxes import intersection_over_area, iou_matrix
from uavdt_refine.rules import (
    BoxPairs,
    RulesConfig,
    best_overlap,
    find_discrepancies,
    owned_overlap,
)


@pytest.mark.parametrize("measure", ["iou", "ioa"])
def test_best_overlap_equals_brute_force_per_frame(measure):
    # Boxes spread over several grid cells (and off the image), some of them large.
    rng = np.random.default_rng(3)
    frames_a = rng.integers(1, 6, 300)
    frames_b = rng.integers(1, 7, 200)
    boxes_a = np.c_[rng.uniform(-50, 600, (300, 2)), rng.uniform(5, 60, (300, 2))]
    boxes_b = np.c_[rng.uniform(-50, 600, (200, 2)), rng.uniform(5, 300, (200, 2))]
    value, index = best_overlap(frames_a, boxes_a, frames_b, boxes_b, measure)
    for i in range(300):
        same = np.flatnonzero(frames_b == frames_a[i])
        overlaps = (iou_matrix(boxes_a[i:i + 1], boxes_b[same])[0] if measure == "iou"
                    else intersection_over_area(boxes_a[i:i + 1], boxes_b[same])[0])
        if len(same) == 0 or overlaps.max() == 0:
            assert value[i] == 0 and index[i] == -1
            continue
        assert value[i] == pytest.approx(overlaps.max())
        assert frames_b[index[i]] == frames_a[i]
        assert overlaps[same.tolist().index(index[i])] == pytest.approx(overlaps.max())


def test_shared_box_pairs_give_the_best_overlap_both_ways_and_the_owned_overlap():
    """The rules comparing GT and proposals share one set of pairs: its best box per row of
    either side is :func:`best_overlap` of that side, ties included (boxes on a grid, so that
    equal IoUs occur), and ownership from it is the same as from fresh pairs."""
    rng = np.random.default_rng(5)

    def table(count: int, frames: int) -> pd.DataFrame:
        return pd.DataFrame({"frame": rng.integers(1, frames, count),
                             "left": rng.integers(0, 40, count) * 5.0,
                             "top": rng.integers(0, 8, count) * 5.0,
                             "width": rng.choice([10.0, 20.0], count),
                             "height": rng.choice([10.0, 20.0], count)})

    a, b = table(400, 5), table(300, 6)
    pairs = BoxPairs.of(a, b)
    boxes_a, boxes_b = a[["left", "top", "width", "height"]], b[["left", "top", "width", "height"]]
    for got, want in ((pairs.best_of_a, best_overlap(a["frame"], boxes_a, b["frame"], boxes_b)),
                      (pairs.best_of_b, best_overlap(b["frame"], boxes_b, a["frame"], boxes_a))):
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    assert (pairs.best_of_a[1] >= 0).sum() > 100  # the boxes do overlap
    # Ownership, brute force: b belongs to the a box it overlaps most (the first of equals) and
    # to any a box that overlaps that one by 0.5 or more.
    value, row = owned_overlap(a, b, pairs=pairs)
    ious = iou_matrix(boxes_a.to_numpy(), boxes_b.to_numpy())
    ious[a["frame"].to_numpy()[:, None] != b["frame"].to_numpy()[None, :]] = 0.0
    owner = np.where(ious.max(axis=0) > 0, ious.argmax(axis=0), -1)
    twins = iou_matrix(boxes_a.to_numpy(), boxes_a.to_numpy()) >= 0.5
    owns = (ious > 0) & (owner >= 0) & twins[:, np.maximum(owner, 0)]
    want = np.where(owns, ious, 0.0).max(axis=1)
    np.testing.assert_allclose(value, want)
    assert ((row >= 0) == (want > 0)).all() and (0 < want).sum() > 100
    np.testing.assert_allclose(ious[np.flatnonzero(row >= 0), row[row >= 0]], want[want > 0])


def test_find_discrepancies_numbers_groups_uniquely_across_kinds():
    full = track(7, range(1, 41), 100, 100)
    gt = pd.concat([full[(full["frame"] < 15) | (full["frame"] > 19)],
                    track(8, range(1, 30), 600, 300)], ignore_index=True)
    flags = find_discrepancies(gt, as_detections(full), as_proposal(full, 1))
    assert set(flags["kind"]) == {"gap", "spurious"}
    gap_groups = set(flags.loc[flags["kind"] == "gap", "group"])
    spurious_groups = set(flags.loc[flags["kind"] == "spurious", "group"])
    assert not gap_groups & spurious_groups


@pytest.mark.parametrize("changes, name", [
    ({"cover_iou": 1.5}, "cover_iou"),
    ({"prior_real_share": 0.0}, "prior_real_share"),
    ({"prior_real_share": 1.0}, "prior_real_share"),
    ({"prior_miss_persistence": 1.0}, "prior_miss_persistence"),
    ({"stray_support_prior": 0.0}, "stray_support_prior"),
    ({"stray_sample_step": 0}, "stray_sample_step"),
    ({"stray_displacement": 0.5}, "stray_displacement"),
    ({"hidden_miss_probability": 1.5}, "hidden_miss_probability"),
    ({"scorer_min_sequence_folds": -1}, "scorer_min_sequence_folds"),
    ({"clipped_extent_ratio": -0.1}, "clipped_extent_ratio"),
    ({"image_cue_sample_frames": 0}, "image_cue_sample_frames"),
    ({"image_cue_min_samples": 2.5}, "image_cue_min_samples"),
    ({"keep_out_of_view_removals": 1}, "keep_out_of_view_removals"),
])
def test_bad_rules_settings_fail_with_their_name(changes, name):
    with pytest.raises(ValueError, match=name):
        RulesConfig(**changes)


def test_unknown_rules_setting_is_rejected():
    with pytest.raises(ValueError, match="cover_iuo"):
        RulesConfig.from_dict({"cover_iuo": 0.3})
