"""The detectors' score scale learnt against the tracker's (uavdt_refine.score_convention):
identity on a detector of the reference scale, a lower scale lifted with the ranking kept,
learnt over a dataset's sequences, and the scan and rank mapping a low-scores set's scores
(summary, stderr line, the setting off)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_box_convention import detect, grid_truth, scans_learning_and_not

from uavdt_refine.layout import open_dataset
from uavdt_refine.rank_features import DATASET_FEATURES, dataset_features
from uavdt_refine.scan import ScanConfig, run_scan
from uavdt_refine.score_convention import (
    OFF,
    REFERENCE_SCORES,
    SCALE_TOP,
    SCORE_LEVELS,
    conform_detections,
    dataset_score_scale,
    learn_score_scale,
)
from uavdt_refine.synth import build_semireal

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"


def squashed(detections: pd.DataFrame, squash) -> pd.DataFrame:
    """The detections with every score passed through ``squash`` (four decimals, as in the
    detection files)."""
    return detections.assign(score=np.round(np.maximum(squash(detections["score"]), 1e-4), 4))


def true_scores(detections: pd.DataFrame) -> np.ndarray:
    return detections.loc[detections["source"] > 0, "score"].to_numpy()


def test_a_detector_of_the_reference_scale_keeps_its_scores():
    truth = grid_truth()
    detections = detect(truth)
    scale = learn_score_scale([(truth, detections)])
    assert not scale.applied and scale.quantiles[2] >= SCALE_TOP
    assert scale.pairs > 1000 and "reach" in scale.reason
    conformed, learnt = conform_detections(detections, truth, score_scale=scale)
    assert conformed is detections and not learnt["score_scale"]["applied"]
    assert set(learnt) == {"box_convention", "score_scale"}
    # A scale that differs but keeps its median and top is left too: the map only lifts.
    steeper = squashed(detections, lambda s: s ** 1.3)
    assert not learn_score_scale([(truth, steeper)]).applied


@pytest.mark.parametrize("squash", [lambda s: 0.2 * s, lambda s: 0.45 * s ** 0.8,
                                    lambda s: 0.5 * s ** 1.6])
def test_a_lower_scale_is_lifted_with_the_ranking_kept(squash):
    truth = grid_truth()
    detections = detect(truth)
    low = squashed(detections, squash)
    conformed, learnt = conform_detections(low, truth,
                                           score_scale=learn_score_scale([(truth, low)]))
    summary = learnt["score_scale"]
    assert summary["applied"] and 0 < summary["power"] <= 1 and summary["factor"] > 1
    lifted = conformed["score"].to_numpy()
    assert (lifted >= low["score"].to_numpy()).all() and lifted.max() <= 0.99
    # Monotone: a detection scoring higher than another before the map does not score lower.
    order = np.lexsort((lifted, low["score"].to_numpy()))
    assert (np.diff(lifted[order]) >= 0).all()
    # The annotated objects' detections back on the reference scale: the quantiles read
    # land on the reference scores, and most start tracks again as they did before the squash.
    observed = np.quantile(true_scores(conformed), (SCORE_LEVELS[0], SCORE_LEVELS[2]))
    assert observed == pytest.approx(REFERENCE_SCORES, abs=0.12)
    assert (true_scores(conformed) > 0.3).mean() > 0.8 * (true_scores(detections) > 0.3).mean()
    assert np.quantile(true_scores(low), SCORE_LEVELS[2]) < SCALE_TOP


def test_too_few_pairs_or_the_setting_off_leave_the_scores(tmp_path):
    truth = grid_truth(frames=1)
    low = squashed(detect(truth), lambda s: 0.1 * s)
    scale = learn_score_scale([(truth, low)])
    assert not scale.applied and "under" in scale.reason
    assert conform_detections(low, truth, score_scale=scale)[0] is low
    dataset = open_dataset(build_semireal(FIXTURE, tmp_path / "semi", seed=1,
                                          frame_counts={"M0208": 300}, family="low-scores"))
    assert dataset_score_scale(dataset, dataset.detections_dir(), learn=False) is OFF
    conformed, learnt = conform_detections(low, truth, score_scale=OFF)
    assert conformed is low and learnt["score_scale"]["reason"] == (
        "off (learn_score_scale = false)")
    assert ScanConfig.from_dict({"scan": {"learn_score_scale": False}}).learn_score_scale is False


def test_the_scale_is_learnt_over_the_readable_sequences_of_the_dataset(tmp_path):
    root = build_semireal(FIXTURE, tmp_path / "semi", seed=1, frame_counts={"M0208": 300},
                          family="low-scores")
    dataset = open_dataset(root)
    folder = dataset.detections_dir()
    alone = dataset_score_scale(dataset, folder)
    assert alone.applied and alone.sequences == 1
    # A second sequence (the same files under another name) and a third whose detections do
    # not read: learnt over the two that read, the same scale from twice the pairs.
    for name in ("M0209", "M0210"):
        for kind in ("gt", "whole"):
            shutil.copy(dataset.gt_path("M0208", kind), dataset.gt_path(name, kind))
        shutil.copy(folder / "M0208.txt", folder / f"{name}.txt")
    (folder / "M0210.txt").write_text("1,-1,not a number\n")
    learnt = dataset_score_scale(open_dataset(root), folder)
    assert learnt.sequences == 2 and learnt.pairs == 2 * alone.pairs
    assert learnt.quantiles == pytest.approx(alone.quantiles, rel=0.01)
    assert learnt.factor == pytest.approx(alone.factor, rel=0.01)


def test_the_scan_lifts_a_low_scores_detector_onto_the_reference_scale(tmp_path, capsys):
    summaries, proposals = scans_learning_and_not(tmp_path, "low-scores", "learn_score_scale")
    err = capsys.readouterr().err
    assert err.count("lower scale than the tracker's thresholds") == 1
    mapped = summaries[True]["score_scale"]
    assert mapped["mapped"] == ["M0208"] and mapped["quantiles"]["0.95"] < SCALE_TOP
    assert mapped["applied"] and mapped["sequences"] == 1 and mapped["power"] <= 1
    assert summaries[True]["per_sequence"]["M0208"]["score_scale"]["applied"]
    assert summaries[False]["score_scale"]["mapped"] == []
    assert summaries[True]["settings"]["scan"]["learn_score_scale"] is True
    # Lifted, the detections start and keep more tracks, on the scale the tracker assumes.
    detected = {learn: table[table["detected"]] for learn, table in proposals.items()}
    assert len(detected[True]) > len(detected[False])
    assert detected[True]["score"].median() > 2 * detected[False]["score"].median()


def test_rank_reads_the_detections_on_the_scale_the_scan_does(tmp_path):
    root = build_semireal(FIXTURE, tmp_path / "semi", seed=1, frame_counts={"M0208": 300},
                          family="low-scores")
    out = tmp_path / "scan"
    run_scan(root, out, use_images=False, progress=False, report=False)
    flags = pd.read_parquet(out / "flags.parquet")
    features = pd.DataFrame(dataset_features(root, flags), columns=list(DATASET_FEATURES))
    supported = features["detection_hit"] > 0
    # The supporting detection's score as rank reads it is the lifted one (the file's is under
    # 0.4 everywhere: 0.4 * s ** 2).
    assert supported.any() and features.loc[supported, "detection_score"].max() > 0.5
