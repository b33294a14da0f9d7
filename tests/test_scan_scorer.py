"""The learnt stretch scorer (positive-unlabelled, cross-fitted), its fallback to the prior, and
that every candidate is scored and only the floors remove flags."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scenes import as_proposal, track
from test_scan_run import make_root

from uavdt_refine.flags import read_flags
from uavdt_refine.rules import STRETCH_FEATURES, RulesConfig, find_missing, missing_candidates
from uavdt_refine.rules.pu_scorer import (
    ElkanNotoClassifier,
    cross_fitted_probabilities,
    fold_of_groups,
)
from uavdt_refine.scan import run_scan


def annotated_like_table(seed: int = 0):
    """Labelled stretches (high hit rate, scores near 0.7) and unlabelled ones: half drawn
    like the labelled, half unlike them (never detected, scores near 0.2)."""
    rng = np.random.default_rng(seed)
    labelled = np.c_[rng.normal(0.85, 0.05, 200), rng.normal(0.7, 0.05, 200)]
    real = np.c_[rng.normal(0.85, 0.05, 40), rng.normal(0.7, 0.05, 40)]
    false = np.c_[rng.normal(0.1, 0.05, 40), rng.normal(0.2, 0.05, 40)]
    return labelled, np.vstack([real, false])


def test_the_pu_scorer_ranks_a_stretch_like_the_annotated_ones_above_one_unlike_them():
    labelled, unlabelled = annotated_like_table()
    probability, fit = cross_fitted_probabilities(
        labelled, unlabelled, np.arange(200), 1000 + np.arange(80), folds=5)
    assert fit.folds == 5 and len(fit.c) == 5
    assert probability[:40].min() > probability[40:].max()
    assert probability[:40].mean() > 0.6 and probability[40:].max() < 0.1
    model = ElkanNotoClassifier().fit(np.vstack([labelled, unlabelled]),
                                      np.r_[np.ones(200, bool), np.zeros(80, bool)])
    model.calibrate(labelled)
    like, unlike = model.predict_proba(np.array([[0.85, 0.7], [0.1, 0.2]]))
    assert 0 <= unlike < like <= 1


def test_a_stretch_is_never_scored_by_a_model_that_saw_it():
    # Cross-fitting: a copy of a stretch added to its own group lands in its fold, which the
    # models scoring that fold never see, so the stretch's score does not move; a model
    # fitted on everything would have seen the copy as one more unlabelled example.
    labelled, unlabelled = annotated_like_table(1)
    labelled_groups, unlabelled_groups = np.arange(200) // 4, 100 + np.arange(80) // 2
    before, _ = cross_fitted_probabilities(labelled, unlabelled, labelled_groups,
                                           unlabelled_groups)
    for index in (3, 50):
        doubled = np.vstack([unlabelled, unlabelled[index:index + 1].repeat(5, axis=0)])
        groups = np.r_[unlabelled_groups, np.repeat(unlabelled_groups[index], 5)]
        after, _ = cross_fitted_probabilities(labelled, doubled, labelled_groups, groups)
        assert after[index] == before[index]
        # The same copies do change the scores of stretches in other folds.
        folds = fold_of_groups(labelled_groups, groups, 5)[1]
        other = folds[:80] != folds[index]
        assert not np.array_equal(after[:80][other], before[other])


def test_folds_hold_unlabelled_examples_outside_each_fold_and_follow_the_groups():
    labelled_fold, unlabelled_fold, k = fold_of_groups(np.r_[1, 1, 2, 7], np.r_[7, 8, 8, 9], 5)
    assert k == 3  # three groups hold unlabelled examples
    assert labelled_fold[0] == labelled_fold[1] and unlabelled_fold[1] == unlabelled_fold[2]
    assert labelled_fold[3] == unlabelled_fold[0]
    assert set(unlabelled_fold) == {0, 1, 2}


def parked_scene(tracks: int):
    """``tracks`` annotated cars driving right, each its proposal; one unannotated car like
    them (a missing track) and eight short blips the tracker never saw detected."""
    gt = pd.concat([track(i, range(1, 81), 40 + 2.0 * i, 30 + 45 * i, vx=3.0)
                    for i in range(1, tracks + 1)], ignore_index=True)
    proposals = [as_proposal(gt[gt["id"] == i], i) for i in range(1, tracks + 1)]
    proposals.append(as_proposal(track(50, range(1, 81), 60, 500, vx=3.0), 50))
    for k in range(8):
        blip = as_proposal(track(51 + k, range(10 + 8 * k, 14 + 8 * k), 500 + 50 * k, 480), 51 + k)
        blip["detected"] = False
        blip["image_matched"] = False
        proposals.append(blip)
    props = pd.concat(proposals, ignore_index=True)
    props["image_matched"] = props["image_matched"].fillna(False).astype(bool)
    return gt, props


def test_a_short_unbacked_stretch_is_a_flag_with_a_low_score_when_the_floor_is_0():
    for tracks in (2, 10):  # the prior and the learnt scorer
        gt, props = parked_scene(tracks)
        flags, scorer = missing_candidates(gt, props, None, RulesConfig(min_missing_score=0.0))
        assert scorer["scorer"] == ("prior" if tracks == 2 else "fitted")
        score = flags.groupby("proposal_id")["score"].first()
        assert sorted(flags.loc[flags["proposal_id"] == 51, "frame"]) == [10, 11, 12, 13]
        assert score[51] < 0.1 < score[50]
        assert 51 not in set(find_missing(gt, props, None, RulesConfig())["proposal_id"])


def test_the_learnt_scorer_is_used_with_enough_annotated_tracks_and_the_prior_without():
    gt, props = parked_scene(10)
    _, fitted = missing_candidates(gt, props, None, RulesConfig(min_missing_score=0.0))
    assert fitted["scorer"] == "fitted" and fitted["gt_tracks"] == 10
    assert fitted["positive_stretches"] >= 8 and fitted["folds"] == 9
    _, asked = missing_candidates(gt, props, None, RulesConfig(scorer="prior"))
    assert asked["scorer"] == "prior" and "rules.scorer" in asked["reason"]
    _, few = missing_candidates(gt, props, None, RulesConfig(scorer_min_gt_tracks=11))
    assert few["scorer"] == "prior" and "GT tracks" in few["reason"]


def test_too_few_tracks_fall_back_to_the_prior_in_summary_json_and_on_stderr(tmp_path: Path,
                                                                              capsys):
    # Two annotated cars and a spurious track: too few to learn from.
    root = make_root(tmp_path, sequences=("S0001",))
    summary = run_scan(root, tmp_path / "out", progress=False, report=False)
    stats = summary["per_sequence"]["S0001"]
    assert stats["scorer"]["scorer"] == "prior" and stats["scorer"]["gt_tracks"] == 3
    assert "reason" in stats["scorer"] and summary["scorer"]["prior"] == ["S0001"]
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["scorer"] == summary[
        "scorer"]
    assert "S0001" in capsys.readouterr().err
    assert set(summary["floored"]) == {"boxes", "groups"}
    flags = read_flags(tmp_path / "out" / "flags.parquet")
    unfloored = run_scan(root, tmp_path / "all", progress=False, report=False,
                         config=_floors_at_zero())
    for kind, count in summary["counts"]["boxes"].items():
        assert count + summary["floored"]["boxes"][kind] == unfloored["counts"]["boxes"][kind]
        assert unfloored["floored"]["boxes"][kind] == 0
    assert len(flags) == sum(summary["counts"]["boxes"].values())


def _floors_at_zero():
    import dataclasses

    from uavdt_refine.scan import ScanConfig

    defaults = ScanConfig()
    return dataclasses.replace(defaults, rules=dataclasses.replace(
        defaults.rules, min_missing_score=0.0, min_removal_score=0.0, min_drift_score=0.0))


def make_busy_root(base: Path, sequences=("S0001", "S0002"), sparse=()) -> Path:
    """Twelve cars per sequence, detected with misses, a few false positives and two false
    sources that stay put; the published GT lacks two of the cars and has holes of three
    frames in six others: enough annotated tracks and candidates for the learnt scorer.
    In the ``sparse`` sequences the published GT holds two of the cars alone: too few
    annotated tracks to learn from."""
    from test_scan_run import _gt_table

    from uavdt_refine.formats import write_detections, write_gt

    root = base / "busy"
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    det_dir = root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_test"
    gt_dir.mkdir(parents=True)
    det_dir.mkdir(parents=True)
    rng = np.random.default_rng(5)
    for sequence in sequences:
        truth = [(f, i, 60.0 + 70 * (i % 6) + 1.5 * f, 40.0 + 200 * (i // 6) + 3 * (i % 3))
                 for i in range(12) for f in range(1, 81)]
        holed = (0, 1, 2, 3, 5, 6)
        published = [r for r in truth if r[1] not in (4, 9)
                     and not (r[1] in holed and r[0] % 20 in (5, 6, 7))]
        if sequence in sparse:
            published = [r for r in published if r[1] in (0, 1)]
        write_gt(_gt_table(published), gt_dir / f"{sequence}_gt.txt", "gt")
        write_gt(_gt_table([])[:0], gt_dir / f"{sequence}_gt_ignore.txt", "ignore")
        detections = pd.DataFrame(truth, columns=["frame", "id", "left", "top"])
        detections = detections[rng.uniform(size=len(detections)) > 0.15]
        false = pd.DataFrame({"frame": rng.integers(1, 81, 30), "id": -1,
                              "left": rng.uniform(0, 900, 30), "top": rng.uniform(440, 500, 30)})
        sources = pd.DataFrame([(f, -1, 300.0 + 300 * k, 480.0) for k in range(2)
                                for f in range(20 + 10 * k, 60 + 10 * k)],
                               columns=["frame", "id", "left", "top"])
        detections = pd.concat([detections, false, sources], ignore_index=True)
        detections["left"] += rng.normal(0, 0.5, len(detections))
        detections["width"], detections["height"] = 30.0, 20.0
        detections["score"] = rng.uniform(0.4, 0.9, len(detections)).round(3)
        detections["category"] = 1
        write_detections(detections.sort_values("frame", kind="stable"),
                         det_dir / f"{sequence}.txt")
    return root


def test_two_scans_give_identical_flags(tmp_path: Path):
    root = make_busy_root(tmp_path)
    first = run_scan(root, tmp_path / "a", progress=False, report=False, jobs=2)
    second = run_scan(root, tmp_path / "b", progress=False, report=False)
    assert first["scorer"]["pooled"] == ["S0001", "S0002"]
    pd.testing.assert_frame_equal(read_flags(tmp_path / "a" / "flags.parquet"),
                                  read_flags(tmp_path / "b" / "flags.parquet"))
    assert first["per_sequence"]["S0001"]["scorer"] == second["per_sequence"]["S0001"]["scorer"]
    missing = read_flags(tmp_path / "a" / "flags.parquet").query("kind == 'missing'")
    assert len(missing) > 0


def pooled_tables(sequences: int = 6, seed: int = 2):
    """Per sequence: labelled and unlabelled rows like :func:`annotated_like_table`'s."""
    tables = [annotated_like_table(seed + k) for k in range(sequences)]
    return [t[0] for t in tables], [t[1] for t in tables]


def test_a_pooled_sequence_is_scored_by_models_that_never_saw_its_candidates():
    from uavdt_refine.rules.pu_scorer import pooled_probabilities

    positives, candidates = pooled_tables()
    weights = lambda blocks: [np.ones(len(b)) for b in blocks]  # noqa: E731
    before, fit = pooled_probabilities(positives, candidates, weights(positives),
                                       weights(candidates), folds=3)
    assert fit.folds == 3 and len(fit.fold) == 6 and sorted(set(fit.fold)) == [0, 1, 2]
    assert before[0][:40].min() > before[0][40:].max()
    for index in (0, 4):
        # More candidates in sequence ``index``, all like its false ones: its own scores do not
        # move (the models scoring it were fitted on other folds), the other folds' do.
        changed = list(candidates)
        changed[index] = np.vstack([candidates[index], candidates[index][40:].repeat(3, 0)])
        after, again = pooled_probabilities(positives, changed, weights(positives),
                                            weights(changed), folds=3)
        assert again.fold == fit.fold
        np.testing.assert_array_equal(after[index][:80], before[index])
        others = [k for k in range(6) if fit.fold[k] != fit.fold[index]]
        assert any(not np.array_equal(after[k], before[k]) for k in others)
    # Deterministic: the same rows give the same scores.
    repeat, _ = pooled_probabilities(positives, candidates, weights(positives),
                                     weights(candidates), folds=3)
    for first, second in zip(before, repeat, strict=True):
        np.testing.assert_array_equal(first, second)


def test_a_sequence_outside_the_pool_is_scored_by_the_mean_of_the_fold_models():
    from uavdt_refine.rules.pu_scorer import pooled_probabilities, unseen_probabilities

    positives, candidates = pooled_tables(7)
    weights = lambda blocks: [np.ones(len(b)) for b in blocks]  # noqa: E731
    _, fit = pooled_probabilities(positives[:6], candidates[:6], weights(positives[:6]),
                                  weights(candidates[:6]), folds=3)
    assert len(fit.models) == fit.folds == 3
    # The seventh sequence joined no fit: each fold model is out-of-sample for it.
    outside = unseen_probabilities(fit.models, candidates[6])
    np.testing.assert_allclose(outside, np.mean(
        [model.predict_proba(candidates[6]) for model in fit.models], axis=0))
    assert outside[:40].min() > outside[40:].max() and (0 <= outside).all() and (
        outside <= 1).all()
    with pytest.raises(ValueError, match="fold models"):
        unseen_probabilities((), candidates[6])


def test_a_pool_of_two_sequences_is_cross_fitted_by_proposal_track():
    from uavdt_refine.rules.pu_scorer import pooled_probabilities

    positives, candidates = pooled_tables(sequences=2)
    weights = lambda blocks: [np.ones(len(b)) for b in blocks]  # noqa: E731
    # Rows in groups of 8 per "proposal track".
    groups = lambda blocks: [np.arange(len(b)) // 8 for b in blocks]  # noqa: E731
    before, fit = pooled_probabilities(positives, candidates, weights(positives),
                                       weights(candidates), 4, 1.0, 0, groups(positives),
                                       groups(candidates))
    assert fit.by == "proposal track" and fit.folds == 4 and fit.fold == (-1, -1)
    assert before[0][:40].min() > before[0][40:].max()
    # More candidates on track 6 of sequence 0 (rows 48-55), like its false ones: that track's
    # scores do not move (no model scoring it saw it), some other track's do.
    changed = list(candidates)
    extra = candidates[0][48:56]
    changed[0] = np.vstack([candidates[0], extra, extra])
    changed_groups = groups(candidates)
    changed_groups[0] = np.r_[changed_groups[0], np.full(16, 6)]
    after, _ = pooled_probabilities(positives, changed, weights(positives), weights(changed), 4,
                                    1.0, 0, groups(positives), changed_groups)
    np.testing.assert_array_equal(after[0][48:56], before[0][48:56])
    assert not np.array_equal(after[1], before[1])


def test_two_sequences_pool_by_track_and_one_keeps_its_own_fit_in_summary_json(tmp_path: Path):
    root = make_busy_root(tmp_path)
    summary = run_scan(root, tmp_path / "out", progress=False, report=False)
    assert summary["scorer"]["pooled"] == ["S0001", "S0002"] and summary["scorer"]["fitted"] == []
    pool = summary["scorer"]["pooled_fit"]["without_images"]
    assert pool["pooled"] and pool["cross_fitted_by"] == "proposal track"
    stats = summary["per_sequence"]["S0001"]["scorer"]
    assert stats["cross_fitted_by"] == "proposal track" and len(stats["c"]) == pool["folds"]
    flags = read_flags(tmp_path / "out" / "flags.parquet")
    missing = flags[flags["kind"].isin(["missing", "gap"])]
    assert len(missing) and missing["evidence"].str.contains('"scorer":"pooled"').all()
    alone = run_scan(root, tmp_path / "alone", sequences=["S0001"], progress=False,
                     report=False)
    assert alone["scorer"]["fitted"] == ["S0001"] and alone["scorer"]["pooled"] == []


def test_a_pooled_scan_is_cross_fitted_by_sequence_and_the_same_with_two_workers(
        tmp_path: Path):
    import dataclasses

    from uavdt_refine.scan import ScanConfig

    sequences = ("S0001", "S0002", "S0003", "S0004")
    root = make_busy_root(tmp_path, sequences)
    config = ScanConfig()
    config = dataclasses.replace(config, rules=dataclasses.replace(
        config.rules, scorer_pooled_folds=2))
    first = run_scan(root, tmp_path / "a", progress=False, report=False, jobs=2, config=config)
    second = run_scan(root, tmp_path / "b", progress=False, report=False, config=config)
    pool = first["scorer"]["pooled_fit"]["without_images"]
    assert first["scorer"]["pooled"] == list(sequences)
    assert pool["pooled"] and pool["folds"] == 2 and pool["sequences_per_fold"] == [2, 2]
    assert pool["cross_fitted_by"] == "sequence"
    stats = first["per_sequence"]["S0001"]["scorer"]
    assert stats["scorer"] == "pooled" and stats["folds"] == 2
    flags = read_flags(tmp_path / "a" / "flags.parquet")
    pd.testing.assert_frame_equal(flags, read_flags(tmp_path / "b" / "flags.parquet"))
    assert all(first["per_sequence"][s]["scorer"] == second["per_sequence"][s]["scorer"]
               for s in sequences)
    missing = flags[flags["kind"].isin(["missing", "gap"])]
    assert len(missing) and missing["evidence"].str.contains('"scorer":"pooled"').all()
    for kind, count in first["counts"]["boxes"].items():
        assert count == sum(s["flags"][kind] for s in first["per_sequence"].values())
    # Per sequence, the scan's floors count what they removed from the pooled scores.
    unfloored = run_scan(root, tmp_path / "all", progress=False, report=False,
                         config=dataclasses.replace(_floors_at_zero(), rules=dataclasses.replace(
                             _floors_at_zero().rules, scorer_pooled_folds=2)))
    for kind, count in first["counts"]["boxes"].items():
        assert count + first["floored"]["boxes"][kind] == unfloored["counts"]["boxes"][kind]


def test_a_second_box_inside_an_annotated_vehicle_is_marked_so_and_the_positives_are_not():
    # A proposal on the front half of annotated car 1 (IoU 0.5 x 1 / 1 = 0.5 of its area,
    # under cover_iou with a box of a quarter the area): inside_annotated 1. The positives
    # are the annotated cars' own proposals: their own GT box does not count.
    gt, props = parked_scene(10)
    car = gt[gt["id"] == 1].copy()
    car["width"] = car["width"] / 2
    car["height"] = car["height"] / 2
    second = as_proposal(car.assign(id=60), 60)
    props = pd.concat([props, second], ignore_index=True)
    pool: list = []
    flags, scorer = missing_candidates(gt, props, None, RulesConfig(min_missing_score=0.0),
                                       pool=pool)
    assert scorer["scorer"] == "fitted" and 60 in set(flags["proposal_id"])
    rows = pool[0]
    inside = STRETCH_FEATURES.index("inside_annotated")
    relative = STRETCH_FEATURES.index("relative_size")
    groups = rows.candidate_group
    assert rows.candidate[groups == 60, inside].min() == 1.0
    assert rows.candidate[groups == 50, inside].max() == 0.0
    assert rows.positive[:, inside].max() == 0.0
    # Half as wide and high as the annotated cars of its category: log(1/2) relative size.
    np.testing.assert_allclose(rows.candidate[groups == 60, relative], np.log(0.5), atol=0.05)
    np.testing.assert_allclose(rows.candidate[groups == 50, relative], 0.0, atol=0.05)


def test_the_positives_carry_their_annotated_objects_ends_and_lengths_cap_at_the_runs():
    gt, props = parked_scene(10)
    pool: list = []
    missing_candidates(gt, props, None, RulesConfig(min_missing_score=0.0), pool=pool)
    rows = pool[0]
    ends = STRETCH_FEATURES.index("ends_in_view")
    length = STRETCH_FEATURES.index("log_length")
    # Every annotated car runs the whole sequence: no positive has an end in mid-view.
    assert rows.positive[:, ends].max() == 0.0
    # The linked runs are 80 boxes long: no stretch reads longer.
    assert rows.candidate[:, length].max() <= np.log10(80) + 1e-9
    assert rows.positive[:, length].max() <= np.log10(80) + 1e-9


def test_a_worker_that_leaves_its_fit_to_the_parent_ends_with_the_same_flags(tmp_path: Path):
    import dataclasses

    from uavdt_refine.layout import open_dataset
    from uavdt_refine.scan import ScanConfig, resolve_detections, scan_sequence
    from uavdt_refine.scan_scoring import pooled_scores

    root = make_busy_root(tmp_path)
    dataset = open_dataset(root)
    config = ScanConfig()
    config = dataclasses.replace(config, rules=dataclasses.replace(config.rules,
                                                                   scorer="fitted"))
    detections = resolve_detections(dataset, None) / "S0001.txt"
    own = scan_sequence(dataset, "S0001", detections, config, use_images=False)
    deferred = scan_sequence(dataset, "S0001", detections, config, use_images=False,
                             finish=False, defer_fit=True)
    assert deferred.stats["scorer"]["deferred"] is True
    pooled_scores([deferred], config)
    pd.testing.assert_frame_equal(deferred.flags, own.flags)
    assert deferred.stats["scorer"] == own.stats["scorer"]


def test_a_sequence_too_sparse_to_learn_from_is_scored_by_the_model_of_the_others(
        tmp_path: Path, capsys):
    # S0003 publishes two cars of twelve: too few annotated tracks for a fit of its own. In a
    # dataset with sequences that can learn, the models fitted on them score its stretches
    # (none saw them); alone, the prior model does.
    root = make_busy_root(tmp_path, ("S0001", "S0002", "S0003"), sparse=("S0003",))
    summary = run_scan(root, tmp_path / "out", progress=False, report=False,
                       config=_floors_at_zero())
    sparse = summary["per_sequence"]["S0003"]["scorer"]
    assert sparse["scorer"] == "pooled" and sparse["gt_tracks"] == 2
    assert "GT tracks" in sparse["outside_pool"] and sparse["learnt_on_sequences"] == 2
    assert summary["scorer"]["outside_pool"] == ["S0003"] and summary["scorer"]["prior"] == []
    assert summary["scorer"]["pooled_fit"]["without_images"]["outside_pool"] == ["S0003"]
    assert summary["scorer"]["pooled_fit"]["without_images"]["sequences"] == 2
    assert "S0003 (2 GT tracks" in capsys.readouterr().err
    flags = read_flags(tmp_path / "out" / "flags.parquet")
    own = flags[(flags["sequence"] == "S0003") & flags["kind"].isin(["missing", "gap"])]
    assert len(own) and own["evidence"].str.contains('"scorer":"pooled"').all()
    # What the others learnt tells its two false sources (the rows along y = 480) from its
    # unannotated cars, which the prior model scores alike.
    source = own["top"].to_numpy() > 400
    assert source.any() and own["score"][source].max() < own["score"][~source].quantile(0.1)
    # The pooled sequences' missing and gap flags are those of a scan without S0003: it
    # joins no fit of theirs (the removal and drift models learn from every sequence).
    others = run_scan(root, tmp_path / "others", sequences=["S0001", "S0002"], progress=False,
                      report=False, config=_floors_at_zero())
    assert others["scorer"]["outside_pool"] == []
    alike = read_flags(tmp_path / "others" / "flags.parquet")
    pd.testing.assert_frame_equal(
        flags[(flags["sequence"] != "S0003") & flags["kind"].isin(["missing", "gap"])
              ].reset_index(drop=True),
        alike[alike["kind"].isin(["missing", "gap"])].reset_index(drop=True))
    # With one sequence that can learn (its own fit), that fit's fold models score it.
    pair = run_scan(root, tmp_path / "pair", sequences=["S0001", "S0003"], progress=False,
                    report=False)
    assert pair["scorer"]["fitted"] == ["S0001"] and pair["scorer"]["outside_pool"] == ["S0003"]
    assert pair["per_sequence"]["S0003"]["scorer"]["learnt_on_sequences"] == 1
    # Alone, nothing in the dataset can learn: the prior model scores it.
    alone = run_scan(root, tmp_path / "alone", sequences=["S0003"], progress=False,
                     report=False)
    assert alone["scorer"]["prior"] == ["S0003"] and alone["scorer"]["outside_pool"] == []
    assert "GT tracks" in alone["per_sequence"]["S0003"]["scorer"]["reason"]


def test_a_sequence_with_too_few_tracks_hands_over_its_stretches_for_the_others_model():
    # Two annotated cars, or none at all: no fit of its own, but its candidate stretches (and
    # what positives it has, which join no pool) for a model learnt on other sequences.
    for tracks in (2, 0):
        gt, props = parked_scene(max(tracks, 1))
        gt = gt if tracks else gt.iloc[:0]
        pool: list = []
        rows, scorer = missing_candidates(gt, props, None, RulesConfig(min_missing_score=0.0),
                                          pool=pool)
        assert scorer["scorer"] == "prior" and "GT tracks" in scorer["reason"]
        stretches = pool[0]
        assert not stretches.poolable and len(stretches.row_run) == len(rows)
        assert stretches.candidate.shape == (scorer["candidate_stretches"], len(STRETCH_FEATURES))
        assert len(stretches.positive) == scorer["positive_stretches"]
    _, fitted = missing_candidates(*parked_scene(10), None, RulesConfig(), pool=(pool := []))
    assert fitted["scorer"] == "fitted" and pool[0].poolable
