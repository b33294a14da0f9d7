"""The detectors' box convention learnt against the annotation (uavdt_refine.box_convention):
a known offset and scale recovered from simulated detections, identity on unbiased ones, and
the scan mapping the detections of a loose-boxes set into the annotation's convention."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.box_convention import align_detections, learn_box_convention
from uavdt_refine.scan import ScanConfig, run_scan
from uavdt_refine.synth import DetectionConfig, build_semireal, simulate_detections

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"


def grid_truth(frames: int = 120, seed: int = 4) -> pd.DataFrame:
    """Objects on a grid (no two overlap), sizes 9-50 px, mostly cars, some trucks and buses,
    drifting slowly: a truth table the detector simulator draws detections from."""
    rng = np.random.default_rng(seed)
    rows, columns = 6, 14
    count = rows * columns
    size = rng.uniform(9.0, 50.0, count)
    aspect = rng.uniform(0.6, 1.6, count)
    category = rng.choice([1, 2, 3], count, p=[0.6, 0.25, 0.15])
    cx = 40.0 + 70.0 * (np.arange(count) % columns)
    cy = 40.0 + 80.0 * (np.arange(count) // columns)
    tables = []
    for frame in range(1, frames + 1):
        width, height = size * np.sqrt(aspect), size / np.sqrt(aspect)
        x, y = cx + 0.05 * frame, cy + 0.03 * frame
        tables.append(pd.DataFrame({
            "frame": frame, "id": np.arange(1, count + 1), "left": x - width / 2,
            "top": y - height / 2, "width": width, "height": height, "category": category}))
    return pd.concat(tables, ignore_index=True)


def detect(truth: pd.DataFrame, **convention) -> pd.DataFrame:
    config = DetectionConfig(false_positives_per_frame=0.5, false_sources=1, **convention)
    return simulate_detections(truth, config, seed=7, image_size=(1024, 540))


def ious_with_truth(detections: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Each true detection's IoU with the box it was drawn from, with that box's size and
    category."""
    paired = detections[detections["source"] > 0].merge(
        truth, left_on=["frame", "source"], right_on=["frame", "id"], suffixes=("", "_t"))
    left = np.maximum(paired["left"], paired["left_t"])
    top = np.maximum(paired["top"], paired["top_t"])
    right = np.minimum(paired["left"] + paired["width"], paired["left_t"] + paired["width_t"])
    bottom = np.minimum(paired["top"] + paired["height"], paired["top_t"] + paired["height_t"])
    inter = np.clip(right - left, 0, None) * np.clip(bottom - top, 0, None)
    union = paired["width"] * paired["height"] + paired["width_t"] * paired["height_t"] - inter
    return pd.DataFrame({"iou": inter / union, "category": paired["category_t"],
                         "size": np.sqrt(paired["width_t"] * paired["height_t"])})


def test_a_known_scale_and_offset_is_recovered_and_undone():
    truth = grid_truth()
    detections = detect(truth, box_scale=(1.2, 1.15), box_shift=(0.0, 0.08))
    convention = learn_box_convention(truth, detections)
    assert convention.applied
    pooled = convention.strata[convention.strata["category"] == -1]
    assert np.allclose(np.exp(pooled["log_w"]), 1.2, atol=0.02)
    assert np.allclose(np.exp(pooled["log_h"]), 1.15, atol=0.02)
    assert np.allclose(pooled["dy"], 0.08, atol=0.01)
    assert np.allclose(pooled["dx"], 0.0, atol=0.01)
    mapped, summary = align_detections(detections, truth, learn=True)
    assert summary["applied"] and summary["strata"][0]["scale"][0] == pytest.approx(1.2, abs=0.02)
    before = ious_with_truth(detections, truth)["iou"].median()
    after = ious_with_truth(mapped, truth)["iou"].median()
    unbiased = ious_with_truth(detect(truth), truth)["iou"].median()  # the jitter alone
    assert before < 0.75 and after > unbiased - 0.01
    # Scores, frames and categories stay as read; only the boxes move.
    assert mapped[["frame", "score", "category", "source"]].equals(
        detections[["frame", "score", "category", "source"]])


def test_a_gap_by_size_and_category_is_undone_in_each_stratum():
    truth = grid_truth()
    detections = detect(truth, box_scale=(1.1, 1.1), box_padding=2.0,
                        box_category_scale=((3, 0.7, 0.7),))
    mapped, summary = align_detections(detections, truth, learn=True)
    assert summary["applied"]
    buses = [row for row in summary["strata"] if row["category"] == 3]
    cars = [row for row in summary["strata"] if row["category"] == 1]
    # Buses boxed 0.7 as large as cars are, relative to their size.
    assert len(buses) == len(cars) == 3
    assert buses[-1]["scale"][0] < 0.8 * cars[-1]["scale"][0]
    assert min(row["scale"][0] for row in cars) > 1.1
    # Padding: the smaller the cars, the larger their boxes' relative gap.
    assert cars[0]["scale"][0] > cars[-1]["scale"][0] + 0.05
    before, after = ious_with_truth(detections, truth), ious_with_truth(mapped, truth)
    unbiased = ious_with_truth(detect(truth), truth)  # the jitter alone
    small = before["size"] < 20
    for rows in (small, ~small, before["category"] == 3, before["category"] == 1):
        assert after["iou"][rows].median() > unbiased["iou"][rows].median() - 0.02
        assert after["iou"][rows].median() > before["iou"][rows].median() + 0.05


def test_unbiased_detections_are_left_as_they_are():
    truth = grid_truth()
    detections = detect(truth)
    convention = learn_box_convention(truth, detections)
    assert not convention.applied and "within" in convention.reason
    pooled = convention.strata[convention.strata["category"] == -1]
    assert np.abs(pooled[["dx", "dy", "log_w", "log_h"]].to_numpy()).max() < 0.015
    mapped, summary = align_detections(detections, truth, learn=True)
    assert mapped is detections and not summary["applied"]


def test_too_few_pairs_or_the_setting_off_leave_the_detections():
    truth = grid_truth(frames=1)
    detections = detect(truth, box_scale=(1.3, 1.3))
    mapped, summary = align_detections(detections, truth, learn=True)
    assert mapped is detections and "under" in summary["reason"]
    truth = grid_truth()
    detections = detect(truth, box_scale=(1.3, 1.3))
    mapped, summary = align_detections(detections, truth, learn=False)
    assert mapped is detections and summary == {
        "applied": False, "reason": "off (learn_box_convention = false)"}
    assert ScanConfig.from_dict({"scan": {"learn_box_convention": False}}).learn_box_convention \
        is False


def scans_learning_and_not(tmp_path: Path, family: str, setting: str
                           ) -> tuple[dict[bool, dict], dict[bool, pd.DataFrame]]:
    """The fixture's set of ``family`` scanned without frames with the scan setting
    ``setting`` true and false: the summaries and the proposals, by the setting's value
    (``summary.json`` checked to hold the summary's ``box_convention`` and ``score_scale``)."""
    root = build_semireal(FIXTURE, tmp_path / "semi", seed=1, frame_counts={"M0208": 300},
                          family=family)
    summaries, proposals = {}, {}
    for learn in (True, False):
        out = tmp_path / f"scan_{learn}"
        summaries[learn] = run_scan(root, out, use_images=False, progress=False, report=False,
                                    config=ScanConfig(**{setting: learn}))
        proposals[learn] = pd.read_parquet(out / "proposals.parquet")
        stored = json.loads((out / "summary.json").read_text())
        for part in ("box_convention", "score_scale"):
            assert stored[part] == summaries[learn][part]
    return summaries, proposals


def test_the_scan_maps_a_loose_detector_into_the_annotation_convention(tmp_path, capsys):
    summaries, proposals = scans_learning_and_not(tmp_path, "loose-boxes",
                                                  "learn_box_convention")
    root = tmp_path / "semi"
    err = capsys.readouterr().err
    assert err.count("box convention differs") == 1
    mapped = summaries[True]["box_convention"]
    assert mapped["mapped"] == ["M0208"] and mapped["scale"][0] > 1.1
    assert mapped["centre_offset"][1] == pytest.approx(0.08, abs=0.02)
    assert summaries[False]["box_convention"]["mapped"] == []
    assert summaries[True]["settings"]["scan"]["learn_box_convention"] is True
    # The proposals (which added boxes are taken from) sit in the annotation's convention.
    from uavdt_refine.formats import read_gt

    truth = read_gt(root / "truth" / "GT" / "M0208_gt.txt", "gt")
    widths = {}
    for learn, table in proposals.items():
        detected = table[table["detected"]].merge(truth, on="frame", suffixes=("", "_t"))
        near = ((detected["left"] + detected["width"] / 2
                 - detected["left_t"] - detected["width_t"] / 2).abs() < 4) & (
            (detected["top"] + detected["height"] / 2
             - detected["top_t"] - detected["height_t"] / 2).abs() < 8)
        widths[learn] = float(np.median(detected["width"][near] / detected["width_t"][near]))
    assert widths[False] > 1.12 and abs(widths[True] - 1.0) < 0.05
