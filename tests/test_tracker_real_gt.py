"""The tracker on detections made from real UAVDT ground truth (no images: motion-only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sftrack.metrics import EvalConfig, evaluate_sequence
from sftrack.tracker import preset_config, track_detections
from uavdt_refine.formats import read_gt

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"
EVAL = EvalConfig(hota=False)


def _detections_from(whole: pd.DataFrame, score: float, drop_every: int = 0) -> pd.DataFrame:
    keep = np.ones(len(whole), dtype=bool)
    if drop_every:
        keep[::drop_every] = False          # scattered misses
    table = whole[keep]
    return pd.DataFrame({
        "frame": table["frame"].to_numpy(), "left": table["left"].to_numpy(),
        "top": table["top"].to_numpy(), "width": table["width"].to_numpy(),
        "height": table["height"].to_numpy(), "score": np.full(len(table), score),
        "category": table["category"].to_numpy(),
    })


def _evaluate(gt: pd.DataFrame, result: pd.DataFrame) -> dict:
    pred = result.rename(columns={"track_id": "id"})
    return evaluate_sequence(gt, pred[["frame", "id", "left", "top", "width", "height"]],
                             config=EVAL)


def test_confident_ground_truth_boxes_are_tracked_almost_perfectly():
    whole = read_gt(FIXTURE / "M0208_gt_whole.txt", "whole")
    result = track_detections(_detections_from(whole, 0.9, drop_every=7), preset_config("sftrack"))
    metrics = _evaluate(whole, result)
    assert metrics["idf1"] > 0.9 and metrics["mota"] > 0.8
    assert metrics["id_switches"] <= 2


def test_faint_ground_truth_boxes_need_low_detection_initiation():
    whole = read_gt(FIXTURE / "M0208_gt_whole.txt", "whole")
    detections = _detections_from(whole, 0.3)
    assert len(track_detections(detections, preset_config("bytetrack"))) == 0
    metrics = _evaluate(whole, track_detections(detections, preset_config("sftrack")))
    assert metrics["mota"] > 0.8 and metrics["idf1"] > 0.8


@pytest.mark.realdata
def test_real_sequences_from_the_shared_ground_truth(shared_gt_dir):
    for name in ("M0101", "M1101"):
        whole = read_gt(shared_gt_dir / f"{name}_gt_whole.txt", "whole")
        detections = _detections_from(whole, 0.35, drop_every=5)
        result = track_detections(detections, preset_config("sftrack"))
        metrics = _evaluate(whole, result)
        # A fifth of the boxes have no detection and are not reported (FN), which caps IDF1
        # near 0.89; what must hold is that the tracks survive those misses.
        assert metrics["idf1"] > 0.8 and metrics["mota"] > 0.75, (name, metrics)
        assert metrics["id_switches"] < 0.5 * metrics["gt_tracks"], (name, metrics)
        # Every output row that took a detection points at a real detection of that frame.
        taken = result[result["detection_index"] >= 0]
        rows = detections.iloc[taken["detection_index"].to_numpy()]
        assert (rows["frame"].to_numpy() == taken["frame"].to_numpy()).all()

