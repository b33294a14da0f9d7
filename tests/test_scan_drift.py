"""The drift rule: a GT stretch that slid off a confident proposal is flagged with the box that
puts it back (and not also as missing); constant annotation styles, interpolated proposals and
tracker swaps are not flagged. An accepted drift flag from a real scan restores the true box."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from scenes import track as straight_track

from uavdt_refine.rules import RulesConfig, find_discrepancies, find_missing, iou_matrix_pairs
from uavdt_refine.rules.drift import find_drift

BOX = ["left", "top", "width", "height"]


def track(ident: int, frames, left0: float, top0: float, vx: float = 2.0,
          vy: float = 0.5) -> pd.DataFrame:
    """A GT track moving diagonally (the drift scenes want motion on both axes)."""
    return straight_track(ident, frames, left0, top0, vx, vy)


def drifted(table: pd.DataFrame, first: int, last: int, peak: float = 1.5,
            angle: float = 0.0) -> pd.DataFrame:
    """The annotation sliding off its object over frames first..last and back (a sin^2 bump of
    ``peak`` box sizes), as the injector draws it."""
    out = table.copy()
    inside = out["frame"].between(first, last).to_numpy()
    t = (out["frame"].to_numpy() - first + 1) / (last - first + 2)
    bump = np.where(inside, np.sin(np.pi * t) ** 2, 0.0) * peak
    out["left"] += bump * np.cos(angle) * out["width"]
    out["top"] += bump * np.sin(angle) * out["height"]
    return out


def as_proposal(table: pd.DataFrame, track_id: int, detected=True, score: float = 0.7):
    """A proposal on ``table``'s boxes drawn the way a detector draws them: 2 px further left and
    3 px wider than the annotators, so a correct flag must undo that style."""
    out = table.rename(columns={"id": "track_id"}).copy()
    out["track_id"] = track_id
    out["left"] -= 2.0
    out["width"] += 3.0
    out["detected"] = detected
    out["score"] = np.where(out["detected"], score, 0.0)
    out["category"] = 1
    out["detection_index"] = -1
    return out.reset_index(drop=True)


def detections_of(proposals: pd.DataFrame) -> pd.DataFrame:
    seen = proposals[proposals["detected"]]
    return seen[["frame", *BOX, "score", "category"]].reset_index(drop=True)


@pytest.fixture
def scene():
    """Car 7 drifts in the annotation over frames 30-53; car 3 is annotated right throughout."""
    truth = track(7, range(1, 81), 100, 100)
    other = track(3, range(1, 81), 600, 300, vx=-1.0)
    gt = pd.concat([drifted(truth, 30, 53), other], ignore_index=True)
    proposals = pd.concat([as_proposal(truth, 1), as_proposal(other, 2)], ignore_index=True)
    return truth, gt, proposals


def wrong_frames(truth: pd.DataFrame, gt: pd.DataFrame) -> np.ndarray:
    annotated = gt.set_index(["frame", "id"]).loc[list(zip(truth["frame"], truth["id"],
                                                           strict=True)), BOX]
    iou = iou_matrix_pairs(truth[BOX].to_numpy(), annotated.to_numpy())
    return truth["frame"].to_numpy()[iou < 0.5]


def test_a_drifted_stretch_is_flagged_with_the_true_box_and_not_also_as_missing(scene):
    truth, gt, proposals = scene
    config = RulesConfig(min_missing_score=0.0)
    flags = find_discrepancies(gt, detections_of(proposals), proposals, config=config)
    drift = flags[flags["kind"] == "drift"]
    assert set(drift["gt_id"]) == {7} and set(drift["proposal_id"]) == {1}
    assert drift["group"].nunique() == 1
    # Every wrong box of the stretch is flagged, and nothing outside the stretch.
    assert set(wrong_frames(truth, gt)) <= set(drift["frame"])
    assert drift["frame"].between(30, 53).all()
    # The proposal's box moved by the annotation's style offset: the true box itself.
    expected = truth.set_index("frame").loc[drift["frame"], BOX].to_numpy()
    np.testing.assert_allclose(drift[BOX].to_numpy(), expected, atol=1e-6)
    assert drift["score"].between(0.5, 1.0).all()
    evidence = json.loads(drift["evidence"].iloc[0])
    assert {"iou_gt_proposal", "run_hit_rate", "offset_px", "run_length",
            "far_boxes"} <= set(evidence)
    assert evidence["anchored"] == "both" and evidence["run_hit_rate"] == 1.0
    # The uncovered proposal boxes are claimed by the drift flags, not flagged missing too...
    assert not flags["kind"].isin(["missing", "gap"]).any()
    # ... which they would be without the claim.
    alone = find_missing(gt.sort_values(["id", "frame"], ignore_index=True), proposals, None,
                         config, detections_of(proposals))
    assert len(alone) and alone["frame"].between(30, 53).all()


def test_drift_groups_are_numbered_after_the_other_kinds(scene):
    truth, gt, proposals = scene
    holed = track(5, range(1, 81), 300, 420)
    gt = pd.concat([gt, holed[~holed["frame"].between(40, 45)]], ignore_index=True)
    proposals = pd.concat([proposals, as_proposal(holed, 3)], ignore_index=True)
    flags = find_discrepancies(gt, detections_of(proposals), proposals,
                               config=RulesConfig(min_missing_score=0.0))
    gap, drift = flags[flags["kind"] == "gap"], flags[flags["kind"] == "drift"]
    assert len(gap) == 6 and len(drift)
    assert drift["group"].min() > gap["group"].max()


@pytest.mark.parametrize("style", ["shifted", "loose"])
def test_a_constant_offset_or_loose_annotation_is_not_drift(style):
    truth = track(7, range(1, 81), 100, 100)
    gt = truth.copy()
    if style == "shifted":  # half a box to the right, the whole track long
        gt["left"] += 0.5 * gt["width"]
    else:  # 6 px larger all round and 2 px down: IoU ~0.5-0.6 with the detector's boxes
        gt[BOX] += np.array([-6.0, -4.0, 12.0, 12.0])
    rng = np.random.default_rng(0)
    proposals = as_proposal(truth, 1)
    proposals[["left", "top"]] += rng.normal(0, 1.0, (len(proposals), 2))
    assert len(find_drift(gt, proposals)) == 0
    assert len(find_drift(gt, proposals, RulesConfig(drift_agree_iou=0.5))) == 0


def test_a_proposal_interpolated_across_the_stretch_is_not_enough(scene):
    truth, gt, proposals = scene
    filled = proposals.copy()
    inside = (filled["track_id"] == 1) & filled["frame"].between(28, 55)
    filled.loc[inside, "detected"] = False
    filled.loc[inside, "score"] = 0.0
    assert len(find_drift(gt, filled)) == 0
    # One detection in the stretch is still not enough (drift_min_far = 2)...
    filled.loc[inside & (filled["frame"] == 41), "detected"] = True
    assert len(find_drift(gt, filled)) == 0
    # ... a detector-backed proposal is.
    assert len(find_drift(gt, proposals)) > 0


def test_a_proposal_that_swaps_onto_another_annotated_car_is_not_drift():
    # GT 7 is right all along; the tracker's proposal for it jumps onto the annotated neighbour
    # 8 (running 30 px below) for frames 30-50 and comes back.
    car, neighbour = track(7, range(1, 81), 100, 100), track(8, range(1, 81), 100, 130)
    gt = pd.concat([car, neighbour], ignore_index=True)
    swapped = car.copy()
    during = swapped["frame"].between(30, 50).to_numpy()
    swapped.loc[during, BOX] = neighbour.loc[during, BOX].to_numpy()
    proposals = pd.concat([as_proposal(swapped, 1), as_proposal(neighbour, 2)],
                          ignore_index=True)
    assert len(find_drift(gt, proposals)) == 0


def test_a_proposal_that_grows_over_two_cars_is_not_drift():
    """GT 7 is right all along; over frames 30-50 its proposal follows a detection merging it
    with the car beside it (twice the width, twice the height): the proposed 'correction' would
    be four times the annotated box."""
    car = track(7, range(1, 81), 100, 100)
    merged = car.copy()
    during = merged["frame"].between(30, 50)
    merged.loc[during, "width"] *= 2
    merged.loc[during, "height"] *= 2
    # Allowed a fourfold area, the rule would take the merged box for the true one.
    assert len(find_drift(car, as_proposal(merged, 1), RulesConfig(drift_max_area_ratio=5.0)))
    assert len(find_drift(car, as_proposal(merged, 1))) == 0


def test_one_sided_stretches_need_a_long_agreement_on_their_side(scene):
    truth, gt, proposals = scene
    # The proposal ends in the middle of the drift: anchored before only.
    cut = proposals[(proposals["track_id"] != 1) | (proposals["frame"] <= 45)]
    flags = find_drift(gt, cut)
    assert set(flags["gt_id"]) == {7}
    assert {json.loads(e)["anchored"] for e in flags["evidence"]} == {"before"}
    short = gt[(gt["id"] != 7) | (gt["frame"] >= 28)]  # 4 agreeing boxes only
    assert len(find_drift(short, cut)) == 0


def test_a_one_sided_stretch_reaching_the_tracks_end_is_left_to_the_removal_rule(scene):
    # The GT track ends in the middle of its drift: its last boxes off the proposal are as much
    # an over-long end as a drift.
    truth, gt, proposals = scene
    ended = gt[(gt["id"] != 7) | (gt["frame"] <= 45)]
    assert len(find_drift(ended, proposals)) == 0
    started = gt[(gt["id"] != 7) | (gt["frame"] >= 38)]
    assert len(find_drift(started, proposals)) == 0


def test_appearance_is_evidence_only_for_drift_flags(scene):
    # With images, the drift box (the proposal's) looks like the track's object whether or not
    # the annotation drifted, so its similarity must not move the score (as it would with the
    # removal weight: on a flat frame the similarity is 1, far above the pivot).
    from uavdt_refine.rules import add_appearance_evidence

    truth, gt, proposals = scene
    flags = find_discrepancies(gt, detections_of(proposals), proposals)
    flat = np.full((540, 1024, 3), 120, dtype=np.uint8)
    judged = add_appearance_evidence(flags, gt, lambda frame: flat)
    drift = judged["kind"] == "drift"
    assert drift.any()
    np.testing.assert_allclose(judged.loc[drift, "score"], flags.loc[drift, "score"])
    assert all("appearance_similarity" in text for text in judged.loc[drift, "evidence"])


def test_no_agreement_or_no_boxes_gives_no_drift_rows(scene):
    from uavdt_refine.rules import FLAG_ROW_COLUMNS

    truth, gt, proposals = scene
    far_away = proposals.assign(left=proposals["left"] + 500.0)
    for flags in (find_drift(gt, far_away), find_drift(gt.iloc[:0], proposals),
                  find_drift(gt, proposals.iloc[:0])):
        assert len(flags) == 0 and tuple(flags.columns) == FLAG_ROW_COLUMNS


def test_bad_drift_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="drift_iou"):
        RulesConfig(drift_iou=1.5)
    with pytest.raises(ValueError, match="drift_min_far"):
        RulesConfig(drift_min_far=0)
    with pytest.raises(ValueError, match="drift_max_area_ratio"):
        RulesConfig(drift_max_area_ratio=0.5)
    with pytest.raises(ValueError, match="drift_min_runs"):
        RulesConfig(drift_min_runs=1)
    with pytest.raises(ValueError, match="drift_prior_continue"):
        RulesConfig(drift_prior_continue=1.5)


def test_accepting_drift_flags_of_a_real_scan_restores_the_true_boxes(tmp_path, fixture_gt_dir):
    from uavdt_refine.export import refine_sequence
    from uavdt_refine.flags import read_flags
    from uavdt_refine.formats import read_gt
    from uavdt_refine.scan import run_scan
    from uavdt_refine.synth import build_semireal, read_injected

    root = build_semireal(fixture_gt_dir, tmp_path / "semi", seed=1,
                          frame_counts={"M0208": 300})
    run_scan(root, tmp_path / "scan", use_images=False, jobs=1, progress=False, report=False)
    flags = read_flags(tmp_path / "scan" / "flags.parquet")
    drift = flags[flags["kind"] == "drift"]
    assert len(drift) >= 5 and (drift["score"] >= 0.5).all()
    # One short sequence holds too few runs off its proposals to learn from: the summary says
    # the prior mixture scored them, and why.
    model = json.loads((tmp_path / "scan" / "summary.json").read_text())["drift_model"]
    assert model["learnt"] is False and model["sequences"] == 1
    assert 0 < model["runs"] < RulesConfig().drift_min_runs
    assert "prior mixture" in model["reason"]
    decisions = pd.DataFrame([{"decision_id": n, "flag_id": int(f), "sequence": "M0208",
                               "action": "accept", "reviewer": "ann", "payload": {},
                               "decided_at": "2026-01-01T00:00:00+00:00"}
                              for n, f in enumerate(drift["flag_id"], start=1)])
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    published = read_gt(gt_dir / "M0208_gt.txt")
    result = refine_sequence("M0208", published, read_gt(gt_dir / "M0208_gt_whole.txt"), flags,
                             decisions)

    injected = read_injected(root / "truth" / "injected.csv")
    true = injected[injected["kind"] == "drift"].set_index(["frame", "id"])[BOX]
    keys = list(zip(drift["frame"], drift["gt_id"], strict=True))
    assert set(keys) <= set(true.index)
    before = published.set_index(["frame", "id"]).loc[keys, BOX].to_numpy()
    for table in (result.gt, result.whole):
        after = table.set_index(["frame", "id"]).loc[keys, BOX].to_numpy()
        np.testing.assert_allclose(after, drift[BOX].to_numpy())
        iou_after = iou_matrix_pairs(after, true.loc[keys].to_numpy())
        assert iou_after.min() >= 0.5 and iou_after.mean() >= 0.8
    assert iou_matrix_pairs(before, true.loc[keys].to_numpy()).mean() < 0.5
    # The rest of the GT is untouched.
    assert len(result.gt) == len(published)
