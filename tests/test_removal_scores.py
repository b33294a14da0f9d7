"""Removal scores from the detector's miss runs on the annotated objects of the dataset under
review: the complete miss runs inside GT tracks, their survival by the tracks' miss persistence,
and what a real end's unsupported run is worth against it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scenes import track

from uavdt_refine.rules import RulesConfig, find_removals
from uavdt_refine.rules.features import interior_miss_runs, miss_statistics
from uavdt_refine.rules.removals import (
    _persistence_without_run,
    learn_removal_priors,
    miss_run_survival,
)
from uavdt_refine.rules.scoring import MissRunSurvival


def test_interior_miss_runs_are_the_runs_with_a_detection_on_both_sides():
    gt = pd.concat([track(1, range(1, 13), 0, 0), track(2, range(1, 7), 0, 50)],
                   ignore_index=True)
    # Track 1: miss, hit, 2 misses, hit, hit, 3 misses, hit, 2 misses (the ends are censored).
    one = [0, 1, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0]
    # Track 2: hit, 1 miss, hit, then misses up to its end.
    two = [1, 0, 1, 0, 0, 0]
    length, first = interior_miss_runs(gt, np.array(one + two, dtype=bool))
    np.testing.assert_array_equal(length, [2, 3, 1])
    np.testing.assert_array_equal(first, [2, 6, 13])
    nothing = interior_miss_runs(gt.iloc[:0], np.zeros(0, dtype=bool))
    assert len(nothing[0]) == len(nothing[1]) == 0


def _survival(run_lengths: np.ndarray, persistence: np.ndarray) -> MissRunSurvival:
    return MissRunSurvival.fit(run_lengths, persistence, RulesConfig())


def _log_survival(model: MissRunSurvival, k: int, persistence: float) -> float:
    steps = np.arange(2, k + 1)
    return float(model.log_continue(steps, np.full(len(steps), persistence)).sum())


def test_the_survival_of_miss_runs_is_learnt_by_track_with_a_heavy_tail():
    rng = np.random.default_rng(0)
    # Tracks that lose their object briefly (persistence 0.2): short geometric runs (mean
    # 1.25); tracks that lose it long (0.9): long runs (mean 10).
    short = rng.geometric(0.8, 2000)
    long = rng.geometric(0.1, 400)
    model = _survival(np.r_[short, long], np.r_[np.full(2000, 0.2), np.full(400, 0.9)])
    assert model.runs == 2400
    brief, lasting = np.exp(_log_survival(model, 10, 0.2)), np.exp(_log_survival(model, 10, 0.9))
    assert brief < 0.01
    assert lasting == pytest.approx(0.9 ** 9, rel=0.35)
    # Pooled together, one persistence (the two-state chain's) would give every run the
    # pooled mean's geometric tail; the learnt survival keeps the long runs' tail.
    lengths = np.r_[short, long]
    persistence = 1.0 - len(lengths) / lengths.sum()
    assert lasting > 5 * persistence ** 9
    # Past the longest run seen, runs go on at the tail's rate: never certain to end.
    far = _log_survival(model, int(lengths.max()) + 50, 0.9)
    assert np.isfinite(far)
    assert far < _log_survival(model, int(lengths.max()), 0.9)


def test_without_runs_the_survival_is_the_prior_chain():
    config = RulesConfig()
    model = MissRunSurvival.fit(np.zeros(0, dtype=np.int64), np.zeros(0), config)
    continuation = np.exp(model.log_continue(np.array([2, 5, 100]), np.full(3, 0.5)))
    np.testing.assert_allclose(continuation, config.prior_miss_persistence, rtol=1e-3)
    assert model.summary()["runs"] == 0


def test_few_runs_are_not_split_into_strata():
    rng = np.random.default_rng(1)
    # The same two kinds of track as above, a few dozen runs of each: too few to learn each
    # kind's tail apart, so one survival for all (the pooled runs'), where many runs split.
    few = MissRunSurvival.fit(np.r_[rng.geometric(0.8, 40), rng.geometric(0.1, 40)],
                              np.r_[np.full(40, 0.2), np.full(40, 0.9)], RulesConfig())
    assert len(few.edges) == 0 and few.log_continuation.shape[0] == 1
    runs = MissRunSurvival.RUNS_PER_STRATUM * 2
    two = MissRunSurvival.fit(rng.geometric(0.5, runs), rng.uniform(0.1, 0.9, runs),
                              RulesConfig())
    assert len(two.edges) == 1
    many = MissRunSurvival.fit(rng.geometric(0.5, 4000), rng.uniform(0.1, 0.9, 4000),
                               RulesConfig())
    assert len(many.edges) == MissRunSurvival.STRATA - 1


def _sequence(interior_gap: int, seed: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Ten vehicles in lanes of their own over 100 frames, each missed ``interior_gap``
    frames running twice in the middle of its track (and a few single misses); the first
    track's last 12 boxes are missed too (a real object whose detections stopped early)."""
    rng = np.random.default_rng(seed)
    gt, detections = [], []
    for ident in range(10):
        boxes = track(ident, range(1, 101), 100, 40 + 40 * ident)
        seen = rng.random(len(boxes)) < 0.95
        for start in (20, 55):
            seen[start:start + interior_gap] = False
        seen[:2] = True
        if ident == 0:
            seen[88:] = False
        else:
            seen[-2:] = True
        gt.append(boxes)
        detections.append(boxes[seen].drop(columns="id").assign(score=0.7, category=1))
    return pd.concat(gt, ignore_index=True), pd.concat(detections, ignore_index=True)


def _end_score(interior_gap: int) -> tuple[float, dict]:
    config = RulesConfig(min_removal_score=0.0)
    pool: list = []
    for seed in range(3):
        gt, detections = _sequence(interior_gap, seed)
        flags = find_removals(gt, detections, detections.iloc[:0], config, evidence_pool=pool)
    model = miss_run_survival(pool, config)
    strays = [e.stray.rates(config.stray_support_prior, config.prior_weight,
                            config.prior_weight)[0] for e in pool]
    priors = learn_removal_priors(pool, strays, config, model)
    end = flags[(flags["gt_id"] == 0) & (flags["frame"] > 88)]
    assert len(end) == 12
    return float(end["score"].max()), {"survival": model.summary(), "end": priors.end_error}


def test_a_real_end_missed_as_long_as_the_dataset_misses_its_objects_reads_real():
    # The same 12-box end run: where the detector misses real objects 12-15 frames running
    # inside their tracks, it is likely real; where its interior misses are single frames,
    # not. Learnt from each sequence's own tracks, no setting changed.
    long_gaps, long_report = _end_score(interior_gap=14)
    short_gaps, short_report = _end_score(interior_gap=1)
    assert long_gaps < 0.5 < short_gaps
    assert long_report["survival"]["survival_5"][0] > short_report["survival"]["survival_5"][0]
    # Over the dataset too: the long-missing detector's share of over-long ends is learnt
    # lower (one real end of twenty per sequence looks over-long to the other).
    assert long_report["end"] < short_report["end"]


def _ends_dataset(lost_ends: int, miss_rate: float) -> tuple[list, list, RulesConfig]:
    """Four sequences of ten vehicles over 80 frames, detected at ``1 - miss_rate`` (single
    misses) but always in their first and last five frames, except that the first
    ``lost_ends`` of them lose their last 3 detections (real objects, no over-long end)."""
    config = RulesConfig(min_removal_score=0.0)
    pool: list = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        gt, detections = [], []
        for ident in range(10):
            boxes = track(ident, range(1, 81), 100, 40 + 40 * ident)
            seen = rng.random(len(boxes)) >= miss_rate
            seen[:5] = seen[-5:] = True
            if ident < lost_ends:
                seen[-3:] = False
            gt.append(boxes)
            detections.append(boxes[seen].drop(columns="id").assign(score=0.7, category=1))
        gt, detections = pd.concat(gt, ignore_index=True), pd.concat(detections,
                                                                       ignore_index=True)
        find_removals(gt, detections, detections.iloc[:0], config, evidence_pool=pool)
    strays = [e.stray.rates(config.stray_support_prior, config.prior_weight,
                            config.prior_weight)[0] for e in pool]
    return pool, strays, config


def test_how_often_real_ends_lose_their_last_detections_is_learnt_from_the_ends():
    # Ends whose detections go on to the last box, though the tracks miss one box in three
    # inside: a real end's miss run is much rarer than the tracks' onset rate says.
    tidy, tidy_strays, config = _ends_dataset(lost_ends=0, miss_rate=0.3)
    learnt_tidy = learn_removal_priors(tidy, tidy_strays, config)
    assert learnt_tidy.end_onset_scale < 0.5
    assert learnt_tidy.end_error < 0.03
    # Ends that lose their last 3 detections: the rate rises with them. (From support alone,
    # 3 boxes lost at the end of many tracks also read as over-long ends of 3 boxes: the
    # share rises too.)
    lossy, lossy_strays, _ = _ends_dataset(lost_ends=6, miss_rate=0.3)
    learnt_lossy = learn_removal_priors(lossy, lossy_strays, config)
    assert learnt_lossy.end_onset_scale > learnt_tidy.end_onset_scale + 0.05
    fixed = RulesConfig(min_removal_score=0.0, removal_learn_end_onset=False)
    assert learn_removal_priors(tidy, tidy_strays, fixed).end_onset_scale == 1.0
    # The tracks' onset rate as it is reads the tidy set's ends as likelier over-long.
    assert learn_removal_priors(tidy, tidy_strays, fixed).end_error >= learnt_tidy.end_error


def test_a_miss_run_teaches_the_stratum_its_track_has_without_it():
    # 300 tracks of one detector (a two-state chain: every miss run lasts 1 / 0.3 frames on
    # average, P(run >= 5) = 0.7^4 = 0.24 on every track). Stratified by the tracks' miss
    # persistence measured with the run itself, long runs would pick the persistent strata
    # and teach them long tails; measured without it, every stratum learns the same tail.
    rng = np.random.default_rng(0)
    tracks, seen = [], []
    for ident in range(300):
        on, states = True, []
        for _ in range(150):
            on = (rng.random() >= 0.08) if on else (rng.random() < 0.3)
            states.append(on)
        states[0] = states[-1] = True
        tracks.append(pd.DataFrame({"id": ident, "frame": np.arange(1, 151)}))
        seen.append(np.array(states))
    gt, detected = pd.concat(tracks, ignore_index=True), np.concatenate(seen)
    config = RulesConfig()
    length, first = interior_miss_runs(gt, detected)
    _, persistence, _, sequence_persistence = miss_statistics(gt, detected, config)
    ident = gt["id"].to_numpy()
    without = _persistence_without_run(ident[first], length, sequence_persistence, config)
    own = MissRunSurvival.fit(length, persistence[first], config).summary()["survival_5"]
    fair = MissRunSurvival.fit(length, without, config).summary()["survival_5"]
    assert len(fair) == MissRunSurvival.STRATA
    assert max(own) > 2.5 * min(own)
    assert max(fair) < 1.4 * min(fair)
    assert all(abs(value - 0.7 ** 4) < 0.05 for value in fair)


def test_a_runs_own_track_persistence_leaves_the_run_out():
    # Without the prior blend, a run's persistence is what miss_statistics measures on its
    # track with the run's boxes detected.
    config = RulesConfig(prior_weight=0.0)
    seen = np.ones(60, dtype=bool)
    seen[[5, 6, 20, 30, 31, 32, 33]] = False
    gt = pd.DataFrame({"id": 0, "frame": np.arange(1, 61)})
    length, first = interior_miss_runs(gt, seen)
    assert length.tolist() == [2, 1, 4]
    _, _, _, sequence_persistence = miss_statistics(gt, seen, config)
    without = _persistence_without_run(np.zeros(3, dtype=np.int64), length,
                                       sequence_persistence, config)
    for run in range(3):
        filled = seen.copy()
        filled[first[run]:first[run] + length[run]] = True
        _, persistence, _, _ = miss_statistics(gt, filled, config)
        assert without[run] == pytest.approx(persistence[0])
