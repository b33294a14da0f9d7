"""The removal rule's priors and stray support rates, learnt over the dataset under review:
the share of over-long GT track ends (and of spurious tracks) by expectation-maximisation
over every end of every sequence, and each sequence's stray support rate shrunk towards the
dataset's as far as the sequences agree."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scenes import track

from uavdt_refine.rules import RulesConfig, find_removals
from uavdt_refine.rules.removals import (
    learn_removal_priors,
    pooled_removal_scores,
    with_removal_scores,
)
from uavdt_refine.rules.support import StrayProbes, pooled_stray_centre


def _sequence(over_long: int, seed: int, tracks: int = 10) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``tracks`` vehicles in lanes of their own, detected in 85% of their 80 frames; the first
    ``over_long`` of them annotated 15 frames past their object (no detection there)."""
    rng = np.random.default_rng(seed)
    gt, detections = [], []
    for ident in range(tracks):
        real = track(ident, range(1, 81), 100, 40 + 40 * ident)
        end = track(ident, range(81, 96), 180, 40 + 40 * ident)
        gt.append(real)
        if ident < over_long:
            gt.append(end)
        seen = real[rng.random(len(real)) < 0.85].drop(columns="id")
        detections.append(seen.assign(score=0.7, category=1))
    return pd.concat(gt, ignore_index=True), pd.concat(detections, ignore_index=True)


def _evidence(over_long: int, sequences: int = 4):
    config = RulesConfig(min_removal_score=0.0)
    pool: list = []
    for seed in range(sequences):
        gt, detections = _sequence(over_long, seed)
        find_removals(gt, detections, detections.iloc[:0], config, evidence_pool=pool)
    strays = [e.stray.rates(config.stray_support_prior, config.prior_weight,
                            config.prior_weight)[0] for e in pool]
    return pool, strays, config


def test_the_share_of_over_long_ends_is_learnt_from_the_dataset():
    clean, clean_strays, _ = _evidence(over_long=0)
    faulty, faulty_strays, _ = _evidence(over_long=3)
    # The shares alone first (wrong parts equally likely to begin anywhere in their run, a
    # real end's misses beginning at the tracks' onset rate).
    config = RulesConfig(min_removal_score=0.0, removal_learn_lengths=False,
                         removal_learn_end_onset=False)
    learnt_clean = learn_removal_priors(clean, clean_strays, config)
    learnt_faulty = learn_removal_priors(faulty, faulty_strays, config)
    assert learnt_clean.ends == learnt_faulty.ends == 4 * 10 * 2
    assert learnt_clean.tracks == 40
    # 12 of 80 ends over-long (0.15); none in the clean set. The settings' prior (0.05) is
    # worth 20 ends against them.
    expected = (12 + config.prior_weight * config.prior_end_error) / (80 + config.prior_weight)
    # A real end that lost its last detection or two reads partly as over-long.
    assert expected < learnt_faulty.end_error < expected + 0.08
    assert learnt_clean.end_error < learnt_faulty.end_error - 0.08
    assert learnt_faulty.iterations < 300
    scores, report = pooled_removal_scores(faulty, config)
    # (Its stray rates lean on the dataset's, not on stray_support_prior: a little apart.)
    assert report["prior_end_error"] == pytest.approx(learnt_faulty.end_error, abs=0.01)
    assert "wrong_part_boxes" not in report
    # Learning the lengths too (all wrong parts here run 15 boxes), as a scan does: the real
    # boxes missed just before an over-long end's wrong part fall and its wrong boxes rise.
    config = RulesConfig(min_removal_score=0.0)
    with_lengths = learn_removal_priors(faulty, faulty_strays, config)
    assert with_lengths.end_error == pytest.approx(expected, abs=0.02)
    scores, report = pooled_removal_scores(faulty, config)
    assert report["wrong_part_boxes"]["median"] == 15
    gt, detections = _sequence(3, 0)
    alone = find_removals(gt, detections, detections.iloc[:0], config)
    np.testing.assert_array_equal(alone["frame"].to_numpy(), scores[0].frame)
    wrong = alone["frame"].to_numpy() > 80
    pooled, own = scores[0].score, alone["score"].to_numpy()
    assert wrong.sum() == 3 * 15
    assert (pooled[wrong] >= 0.5).all() and (pooled[~wrong] >= 0.5).sum() <= 2
    assert pooled[wrong].mean() > own[wrong].mean()
    assert pooled[~wrong].mean() < own[~wrong].mean()


def test_stray_rates_lean_on_the_dataset_as_far_as_the_sequences_agree():
    def probes(hits: list[float]) -> list[StrayProbes]:
        return [StrayProbes(np.zeros(3, dtype=np.int64), np.array([h]), np.array([1000.0]))
                for h in hits]

    alike = probes([10, 12, 9, 11, 10])
    centre, worth = pooled_stray_centre(alike)
    assert centre == pytest.approx(52 / 5000)
    assert worth == 5000  # the shares differ no more than their probe counts explain
    unlike = probes([1, 5, 40, 90, 2])
    centre, worth = pooled_stray_centre(unlike)
    assert worth < 200
    # A sequence's own share counts for more where the sequences disagree.
    rate_alike = alike[0].rates(*pooled_stray_centre(alike), 20.0)[1]
    rate_unlike = unlike[0].rates(*pooled_stray_centre(unlike), 20.0)[1]
    assert abs(rate_alike - 52 / 5000) < abs(rate_unlike - centre)
    with pytest.raises(ValueError, match="fewer than two"):
        pooled_stray_centre(alike[:1])


def test_new_scores_go_to_the_removal_rows_they_were_made_for():
    pool, _, config = _evidence(over_long=2, sequences=2)
    gt, detections = _sequence(2, 0)
    flags = find_removals(gt, detections, detections.iloc[:0], config)
    scores, _ = pooled_removal_scores(pool, config)
    rescored = with_removal_scores(flags, scores[0])
    np.testing.assert_allclose(rescored["score"].to_numpy(), scores[0].score)
    assert rescored["evidence"].str.contains('"chance_if_real"').all()
    with pytest.raises(ValueError, match="removal rows"):
        with_removal_scores(flags.iloc[1:], scores[0])


def test_a_scan_says_what_it_learnt_for_the_removals_in_summary_json(tmp_path: Path):
    from test_scan_scorer import make_busy_root

    from uavdt_refine.scan import run_scan

    root = make_busy_root(tmp_path)
    summary = run_scan(root, tmp_path / "out", progress=False, report=False)
    model = summary["removal_model"]
    assert model["sequences"] == 2
    assert 0.0 < model["prior_end_error"] < 0.5 and 0.0 < model["prior_spurious"] < 0.5
    assert model["tracks"] == sum(s["gt_tracks"] for s in summary["per_sequence"].values())
    assert model["stray_support"]["dataset_rate"] is not None


_NARROW = 400  # image width of the placed sequences
SEQUENCES = 5


def _placed_sequence(seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Twelve vehicles in lanes of their own over frames 5-84, detected in 90% of their boxes,
    missed twice 12 frames running inside, and always detected in their first and last three
    boxes: the first three annotated 15 frames past their object, the box dragged on to the
    image's right edge (no detection there); the next three ending at that edge themselves;
    the seventh losing its last 12 detections inside the image (a real object); and a parked
    vehicle, always detected, from the sequence's first frame to its last (120)."""
    rng = np.random.default_rng(seed)
    gt, detections = [], []
    for ident in range(12):
        start = _NARROW - 30 - 79 if 3 <= ident < 6 else 100
        real = track(ident, range(5, 85), start, 40 + 30 * ident)
        seen = rng.random(len(real)) < 0.9
        seen[20:32] = seen[50:62] = False
        seen[:3] = seen[-3:] = True
        if ident == 6:
            seen[-12:] = False
        gt.append(real)
        if ident < 3:
            gt.append(track(ident, range(85, 100), _NARROW - 30, 40 + 30 * ident, vx=0.0))
        detections.append(real[seen].drop(columns="id").assign(score=0.7, category=1))
    parked = track(12, range(1, 121), 200, 420, vx=0.0)
    gt.append(parked)
    detections.append(parked.drop(columns="id").assign(score=0.7, category=1))
    return pd.concat(gt, ignore_index=True), pd.concat(detections, ignore_index=True)


def _placed_scores(learn_place: bool) -> tuple[np.ndarray, np.ndarray, dict]:
    """The highest score of the real end's burst and the lowest of a dragged end's boxes in
    each of the placed sequences, scored over them together; what was learnt."""
    config = RulesConfig(min_removal_score=0.0, image_width=_NARROW,
                         removal_learn_end_place=learn_place)
    pool: list = []
    flags = []
    for seed in range(SEQUENCES):
        gt, detections = _placed_sequence(seed)
        flags.append(find_removals(gt, detections, detections.iloc[:0], config,
                                   evidence_pool=pool))
    scores, report = pooled_removal_scores(pool, config)
    burst = np.array([s.score[f["gt_id"].to_numpy() == 6].max()
                      for f, s in zip(flags, scores, strict=True)])
    dragged = np.array([s.score[f["gt_id"].to_numpy() == 0].min()
                        for f, s in zip(flags, scores, strict=True)])
    return burst, dragged, report


def test_where_the_ends_lie_is_learnt_and_weighs_the_end_runs():
    # Over-long ends dragged to the image edge, real ones mostly inside: the dataset says
    # so, and a real end that lost its last 12 detections inside the image (as long as the
    # detector misses its objects inside their tracks) falls below the removal floor.
    burst, dragged, report = _placed_scores(learn_place=True)
    over_long, real = report["end_places"]["over_long"], report["end_places"]["real"]
    assert sum(over_long.values()) == pytest.approx(1.0, abs=1e-3) == sum(real.values())
    assert over_long["image_edge"] > 2 * real["image_edge"]
    assert real["inside"] > 1.5 * over_long["inside"]
    blind_burst, blind_dragged, blind_report = _placed_scores(learn_place=False)
    assert "end_places" not in blind_report
    floor = RulesConfig().min_removal_score
    assert (blind_burst > floor).all() and (burst < floor).all()
    assert (dragged >= blind_dragged).all() and (dragged > 0.95).all()
