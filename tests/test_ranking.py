"""Re-ranking the queue from decisions: labels from the journal, the refitted scores."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.flags import FLAG_COLUMNS, FLAG_DTYPES, normalise_flags
from uavdt_refine.journal import Journal
from uavdt_refine.ranking import (
    MIRRORED_TEST_GROUPS,
    REFIT_WEIGHTS,
    RankConfig,
    _HeldOut,
    _refit_weight,
    labels_from_decisions,
    rank_flags,
)


def stretch_flags(groups: list[dict], frames: int = 8) -> pd.DataFrame:
    """A flags table: one stretch of ``frames`` flags per entry (sequence, kind, x, y, score,
    evidence), moving right by 2 px a frame."""
    rows = []
    for group, spec in enumerate(groups, start=1):
        for step in range(frames):
            rows.append({"sequence": spec.get("sequence", "M0101"),
                         "frame": spec.get("first", 1) + step, "kind": spec["kind"],
                         "left": spec["x"] + 2.0 * step, "top": spec["y"], "width": 20.0,
                         "height": 12.0, "gt_id": -1 if spec["kind"] == "missing" else group,
                         "proposal_id": group, "group": group, "score": spec["score"],
                         "category": 1, "evidence": json.dumps(spec.get("evidence", {}))})
    return normalise_flags(pd.DataFrame(rows))


def group_ids(flags: pd.DataFrame, group: int) -> list[int]:
    return flags.loc[flags["group"] == group, "flag_id"].tolist()


def labels_for(flags: pd.DataFrame, decided: dict[int, bool]) -> pd.Series:
    """Every flag of each decided group gets its group's label."""
    ids, values = [], []
    for group, real in decided.items():
        ids += group_ids(flags, group)
        values += [real] * len(group_ids(flags, group))
    order = np.argsort(ids)
    return pd.Series(np.asarray(values)[order], index=pd.Index(np.asarray(ids)[order],
                     dtype="int64"), dtype=bool)


def mixed_scene() -> pd.DataFrame:
    """Missing stretches: a false source that keeps coming back at one place (x 100, y 100,
    low detection scores), real objects elsewhere, all scored alike by the scan; and spurious
    stretches nobody decides."""
    rng = np.random.default_rng(3)
    groups = []
    for index in range(40):
        false = index % 2 == 0
        groups.append({"kind": "missing", "first": 1 + 20 * index,
                       "x": 100.0 if false else float(rng.uniform(300, 900)),
                       "y": 100.0 if false else float(rng.uniform(200, 500)),
                       "score": float(np.round(rng.uniform(0.6, 0.7), 4)),
                       "evidence": {"detection_score": float(np.round(
                           rng.uniform(0.2, 0.4) if false else rng.uniform(0.3, 0.5), 4)),
                           "track_length": int(rng.integers(8, 300))}})
    for index in range(6):
        groups.append({"kind": "spurious", "x": 50.0 * index, "y": 300.0,
                       "score": 0.5 + 0.05 * index, "evidence": {"support_fraction": 0.1}})
    return stretch_flags(groups)


def test_no_labels_keep_the_scans_scores_and_add_prior_score_last():
    flags = mixed_scene()
    ranking = rank_flags(flags, pd.Series([], dtype=bool, index=pd.Index([], dtype="int64")))
    table = ranking.table
    assert list(table.columns) == [*FLAG_COLUMNS, "prior_score"]
    assert {name: str(table[name].dtype) for name in FLAG_COLUMNS} == FLAG_DTYPES
    assert table["prior_score"].dtype == np.float64
    assert table["flag_id"].tolist() == flags["flag_id"].tolist()
    np.testing.assert_array_equal(table["score"], flags["score"])
    np.testing.assert_array_equal(table["prior_score"], flags["score"])
    assert ranking.summary["labels"] == {}
    assert ranking.summary["top"]["new_in_top"] == 0


def test_rejecting_a_false_source_pushes_its_look_alikes_down_and_leaves_other_kinds():
    flags = mixed_scene()
    # The reviewer rejected ten returns of the false source and accepted ten real objects.
    decided = {group: group % 2 == 0 for group in range(1, 21)}
    ranking = rank_flags(flags, labels_for(flags, decided))
    table = ranking.table.set_index("flag_id")
    per_group = table.groupby("group")[["score", "prior_score"]].mean()
    undecided = per_group.loc[21:40]
    false_source = undecided.index % 2 == 1
    assert (undecided.loc[false_source, "score"].max()
            < undecided.loc[~false_source, "score"].min())
    # the scan had them mixed
    assert (undecided.loc[false_source, "prior_score"].max()
            > undecided.loc[~false_source, "prior_score"].min())
    spurious = table["kind"] == "spurious"
    np.testing.assert_array_equal(table.loc[spurious, "score"], table.loc[spurious,
                                                                          "prior_score"])
    decided_ids = labels_for(flags, decided).index
    np.testing.assert_array_equal(table.loc[decided_ids, "score"],
                                  table.loc[decided_ids, "prior_score"])
    assert ranking.summary["labels"] == {"missing": {"real": 80, "not_real": 80}}
    assert ranking.summary["undecided"] == len(flags) - 160


def test_the_same_inputs_give_an_identical_ranking_and_other_labels_another_version():
    flags = mixed_scene()
    labels = labels_for(flags, {1: False, 2: True, 3: False})
    first, second = rank_flags(flags, labels), rank_flags(flags.copy(), labels.copy())
    pd.testing.assert_frame_equal(first.table, second.table, check_exact=True)
    assert first.version == second.version and first.summary == second.summary
    other = rank_flags(flags, labels_for(flags, {1: False, 2: True, 3: True}))
    assert other.version != first.version
    assert rank_flags(flags, labels, config=RankConfig(ridge=5.0)).version != first.version


def test_few_labels_move_the_order_less_than_many():
    flags = mixed_scene()
    few = rank_flags(flags, labels_for(flags, {1: False, 2: True})).table
    many = rank_flags(flags, labels_for(flags, {g: g % 2 == 0 for g in range(1, 21)})).table
    later = flags["group"] > 20
    change = {name: np.abs(np.log(t["score"] / t["prior_score"]))[later].mean()
              for name, t in (("few", few), ("many", many))}
    assert change["few"] < change["many"]


def test_rank_config_refuses_bad_values():
    with pytest.raises(ValueError, match="ridge"):
        RankConfig(ridge=0)
    with pytest.raises(ValueError, match="newton_steps"):
        RankConfig(newton_steps=0)
    with pytest.raises(ValueError, match="min_groups"):
        RankConfig(min_groups=0)


# --- labels from the journal -------------------------------------------------------------------


def open_journal(tmp_path) -> Journal:
    dataset = tmp_path / "dataset"
    dataset.mkdir(exist_ok=True)
    return Journal.open(tmp_path / "review.db", flags_path=tmp_path / "flags.parquet",
                        flags_sha256="f" * 64, gt_sha256="g" * 64, dataset_root=dataset)


def test_labels_follow_accepts_rejects_edits_groups_undo_and_the_latest_decision(tmp_path):
    flags = stretch_flags([{"kind": "missing", "x": 10.0, "y": 10.0, "score": 0.7},
                           {"kind": "spurious", "x": 300.0, "y": 10.0, "score": 0.6},
                           {"kind": "missing", "x": 600.0, "y": 10.0, "score": 0.5}], frames=4)
    first, second, third = (group_ids(flags, g) for g in (1, 2, 3))
    with open_journal(tmp_path) as journal:
        journal.record_many([{"action": "accept", "sequence": "M0101", "flag_id": f}
                             for f in first], reviewer="ana")  # a group accept
        journal.record("reject", reviewer="ana", sequence="M0101", flag_id=second[0])
        journal.record("accept", reviewer="bo", sequence="M0101", flag_id=second[0])  # latest
        journal.record("reject", reviewer="ana", sequence="M0101", flag_id=second[1])
        journal.record("edit", reviewer="ana", sequence="M0101", flag_id=third[0],
                       payload={"left": 1.0, "top": 2.0, "width": 10.0, "height": 8.0})
        undone = journal.record("reject", reviewer="ana", sequence="M0101", flag_id=third[1])
        journal.record("undo", reviewer="ana", sequence="M0101",
                       payload={"decision_id": undone})
        journal.record("extend", reviewer="ana", sequence="M0101", flag_id=third[2],
                       payload={"flags": [third[2], third[3]]})
        journal.record("add", reviewer="ana", sequence="M0101",
                       payload={"frame": 1, "left": 1.0, "top": 1.0, "width": 5.0,
                                "height": 5.0})
        labels = labels_from_decisions(flags, journal.effective_decisions())
    expected = {**dict.fromkeys(first, True), second[0]: True, second[1]: False,
                third[0]: True, third[2]: True, third[3]: True}
    assert labels.dtype == bool and labels.index.dtype == np.int64
    assert labels.to_dict() == dict(sorted(expected.items()))
    assert third[1] not in labels.index and second[2] not in labels.index


def test_a_decision_on_a_flag_the_table_lacks_is_refused(tmp_path):
    flags = stretch_flags([{"kind": "missing", "x": 10.0, "y": 10.0, "score": 0.7}], frames=2)
    with open_journal(tmp_path) as journal:
        decision = journal.record("accept", reviewer="ana", sequence="M0101", flag_id=99)
        with pytest.raises(ValueError, match=f"decision {decision} .*flag 99"):
            labels_from_decisions(flags, journal.effective_decisions())


def test_a_kind_with_fewer_decided_groups_than_min_groups_keeps_the_scans_scores():
    flags = mixed_scene()
    labels = labels_for(flags, {1: False, 3: False, 5: False})  # rejects: the refit is used
    kept = rank_flags(flags, labels, config=RankConfig(min_groups=4)).table
    np.testing.assert_array_equal(kept["score"], kept["prior_score"])
    moved = rank_flags(flags, labels, config=RankConfig(min_groups=3)).table
    undecided = ~moved["flag_id"].isin(labels.index) & (moved["kind"] == "missing")
    assert (moved.loc[undecided, "score"] != moved.loc[undecided, "prior_score"]).any()


def test_a_family_whose_refit_orders_held_out_decisions_worse_keeps_the_scans_scores():
    """The scan's score separates real from false (a real error scores above 0.6, a false
    flag below 0.4) and the features are noise: no refit orders the held-out decisions better,
    so the undecided flags keep the scan's scores; where the scan ranks nothing (mixed_scene),
    the refit wins on held-out decisions and moves them."""
    rng = np.random.default_rng(5)
    groups = [{"kind": "spurious", "first": 1 + 10 * index, "x": float(rng.uniform(0, 900)),
               "y": float(rng.uniform(0, 500)),
               "score": float(np.round(rng.uniform(0.6, 0.9) if index % 3 else
                                       rng.uniform(0.1, 0.4), 4)),
               "evidence": {"support_fraction": float(np.round(rng.uniform(0, 1), 3))}}
              for index in range(60)]
    flags = stretch_flags(groups)
    decided = {g: (g - 1) % 3 != 0 for g in range(1, 31)}
    ranking = rank_flags(flags, labels_for(flags, decided))
    check = ranking.summary["families"]["removing"]
    assert check["groups"] == 30 and check["scan_auc"] == 1.0
    assert not check["refit"] and check["refit_auc"] <= check["scan_auc"]
    np.testing.assert_array_equal(ranking.table["score"], ranking.table["prior_score"])

    scene = mixed_scene()
    labels = labels_for(scene, {g: g % 2 == 0 for g in range(1, 21)})
    helped = rank_flags(scene, labels)
    check = helped.summary["families"]["adding"]
    assert check["refit"] and check["refit_auc"] > check["scan_auc"]
    undecided = ~helped.table["flag_id"].isin(labels.index) & (helped.table["kind"] == "missing")
    assert (helped.table.loc[undecided, "score"] != helped.table.loc[undecided,
                                                                     "prior_score"]).all()


def test_accepts_alone_keep_the_scans_scores_and_rejects_alone_move_them():
    flags = mixed_scene()
    accepted = rank_flags(flags, labels_for(flags, {g: True for g in range(2, 22, 2)}))
    np.testing.assert_array_equal(accepted.table["score"], accepted.table["prior_score"])
    assert accepted.summary["families"]["adding"] == {"groups": 10, "units": 10, "refit": False,
                                                      "weight": 0.0}
    rejected = rank_flags(flags, labels_for(flags, {g: False for g in range(1, 21, 2)})).table
    undecided = (rejected["group"] > 21) & (rejected["kind"] == "missing")
    assert (rejected.loc[undecided, "score"] != rejected.loc[undecided, "prior_score"]).any()


def test_a_family_the_queue_ranks_nothing_moves_on_a_false_group_but_not_on_a_few_false_flags():
    """Every flag scored 1 (a flagger that ranks nothing): no order to keep. With two groups
    of each label the refit is used when it orders held-out pairs no worse than ties; with
    one false group among accepted ones (nothing to check on) when that group is at least a
    unit's worth, not when the false flags are a few inside an accepted stretch. Where the
    scan's score orders the flags, two false groups among nineteen real ones do not carry the
    refit however well it orders them (each is half the evidence)."""
    tied = mixed_scene().assign(score=1.0)
    labels = labels_for(tied, {1: False, 3: False, 2: True, 4: True, 6: True})
    ranking = rank_flags(tied, labels)
    check = ranking.summary["families"]["adding"]
    assert check["refit"] and check["scan_auc"] == 0.5 and check["refit_auc"] >= 0.5
    assert check["rarer_label_groups"] == 2
    table = ranking.table
    undecided = ~table["flag_id"].isin(labels.index) & (table["kind"] == "missing")
    # the false source's look-alikes (even groups are real, odd ones at x 100 false) sink
    false_source = undecided & (table["group"] % 2 == 1)
    assert table.loc[false_source, "score"].max() < table.loc[undecided & ~false_source,
                                                              "score"].min()
    one_false = rank_flags(tied, labels_for(tied, {1: False, 2: True, 4: True, 6: True}))
    assert one_false.summary["families"]["adding"]["refit"]
    # the last two flags of an accepted stretch rejected: a quarter of a unit
    few_false = labels_for(tied, {2: True, 4: True, 6: True})
    few_false[group_ids(tied, 2)[-2:]] = False
    kept = rank_flags(tied, few_false)
    assert not kept.summary["families"]["adding"]["refit"]
    np.testing.assert_array_equal(kept.table["score"], kept.table["prior_score"])
    # accepts alone still say nothing about what a false flag looks like
    accepted = rank_flags(tied, labels_for(tied, {2: True, 4: True, 6: True}))
    np.testing.assert_array_equal(accepted.table["score"], accepted.table["prior_score"])

    scene = mixed_scene()
    two_false = labels_for(scene, {1: False, 3: False, **{g: True for g in range(2, 40, 2)}})
    kept = rank_flags(scene, two_false)
    check = kept.summary["families"]["adding"]
    assert not check["refit"] and check["refit_auc"] - check["scan_auc"] <= check["needed_gain"]
    np.testing.assert_array_equal(kept.table["score"], kept.table["prior_score"])


def test_a_moved_kind_keeps_the_scans_order_against_a_kind_too_few_decisions_move():
    """Rejected returns of a false source (spurious, at x 100) sink their undecided
    look-alikes, but not past the out_of_span flags nobody decided (too few decisions to move
    that kind, so no held-out pair checked the refit against it): each look-alike stays
    between the out_of_span scores next to its own, except past those of its own score (the
    scan ordered those by nothing)."""
    rng = np.random.default_rng(11)
    groups = [{"kind": "spurious", "first": 1 + 10 * index, "x": 100.0, "y": 100.0,
               "score": 0.9, "evidence": {"support_fraction": 0.1}} for index in range(30)]
    groups += [{"kind": "out_of_span", "first": 1 + 10 * index,
                "x": float(rng.uniform(300, 900)), "y": float(rng.uniform(200, 500)),
                "score": score, "evidence": {"support_fraction": 0.5}}
               for index, score in enumerate((0.5, 0.6, 0.7, 0.8, 0.85, 0.95, 0.97))]
    flags = stretch_flags(groups)
    labels = labels_for(flags, {group: False for group in range(1, 21)})
    table = rank_flags(flags, labels).table
    undecided = ~table["flag_id"].isin(labels.index)
    moved = undecided & (table["kind"] == "spurious")
    fixed = undecided & (table["kind"] == "out_of_span")
    np.testing.assert_array_equal(table.loc[fixed, "score"], table.loc[fixed, "prior_score"])
    assert (table.loc[moved, "score"] < table.loc[moved, "prior_score"]).all()
    assert (table.loc[moved, "score"] > 0.85).all()
    # the same scene with out_of_span flags at the look-alikes' own score: they may pass those
    tied = stretch_flags([*groups, *({**spec, "score": 0.9, "first": 500 + 10 * index}
                                     for index, spec in enumerate(groups[30:33]))])
    table = rank_flags(tied, labels_for(tied, {group: False for group in range(1, 21)})).table
    moved = ~table["flag_id"].isin(labels.index) & (table["kind"] == "spurious")
    assert (table.loc[moved, "score"] < 0.9).all() and (table.loc[moved, "score"] > 0.85).all()


def test_the_refit_weight_is_a_share_of_the_refit_chosen_on_held_out_groups():
    """Where the scan's order is mostly right, the held-out groups pick how far the refit may
    move it (a share of its change in logit, one of REFIT_WEIGHTS), or keep it (weight 0)."""
    flags = mixed_scene()
    for decided in ({group: group % 2 == 0 for group in range(1, 21)},
                    {group: group % 2 == 0 for group in range(1, 9)}):
        check = rank_flags(flags, labels_for(flags, decided)).summary["families"]["adding"]
        assert check["weight"] in (0.0, *REFIT_WEIGHTS)
        assert check["refit"] == (check["weight"] > 0)


def inverted_pairs(groups: int, wrong_real_units: int) -> tuple[_HeldOut, np.ndarray,
                                                                np.ndarray, np.ndarray]:
    """Held-out pairs of ``groups`` real and as many false units (a group each), all tied by
    the queue's score; the refit orders every pair of the first ``wrong_real_units`` real
    units wrong and the other pairs right."""
    positive = np.r_[np.ones(groups), np.zeros(groups)]
    negative = 1 - positive
    pairs = np.full(2 * groups, float(groups))
    right = np.r_[np.where(np.arange(groups) < wrong_real_units, 0.0, groups),
                  np.full(groups, float(groups - wrong_real_units))]
    rows = 1 + len(REFIT_WEIGHTS)
    wins = np.vstack([pairs / 2, *[right] * (rows - 1)])
    held = _HeldOut(wins_real=wins * positive, wins_false=wins * negative,
                    pairs_real=pairs * positive, pairs_false=pairs * negative)
    return held, positive, negative, np.arange(2 * groups)


def test_where_the_queue_ranks_nothing_a_refit_worse_than_ties_goes_only_beyond_chance():
    config = RankConfig()
    few = MIRRORED_TEST_GROUPS
    # a few groups of each label, every held-out pair inverted: within chance, kept
    check = _refit_weight(*inverted_pairs(few, few), unordered=True, config=config)
    assert check["refit"] and check["refit_auc"] == 0.0 and check["needed_gain"] < -0.5
    # many groups, every pair inverted: beyond chance, dropped; one group in three: kept
    assert not _refit_weight(*inverted_pairs(8, 8), unordered=True, config=config)["refit"]
    assert _refit_weight(*inverted_pairs(9, 3), unordered=True, config=config)["refit"]
    # two groups of each label: no worse than ties, as before the mirrored test
    assert not _refit_weight(*inverted_pairs(2, 2), unordered=True, config=config)["refit"]
    assert _refit_weight(*inverted_pairs(2, 0), unordered=True, config=config)["refit"]
    # where the queue has an order to keep, the same losses never move it
    assert not _refit_weight(*inverted_pairs(few, 1), unordered=False, config=config)["refit"]


def test_the_t_quantile_matches_the_printed_tables():
    from uavdt_refine.ranking import _t_quantile

    # Student's t, one-sided: (level, degrees of freedom, value from the standard tables)
    for level, freedom, value in ((0.9, 1, 3.078), (0.95, 1, 6.314), (0.9, 2, 1.886),
                                  (0.95, 2, 2.920), (0.9, 3, 1.638), (0.95, 3, 2.353),
                                  (0.9, 5, 1.476), (0.95, 10, 1.812), (0.9, 30, 1.310),
                                  (0.95, 120, 1.658)):
        assert abs(_t_quantile(level, freedom) - value) < 2e-3 * value
