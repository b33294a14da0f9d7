"""Re-ranking the review queue (no browser): the queue order a tab follows, the background
re-ranker's coalescing and its determinism."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.journal import Journal
from uavdt_refine.ranking import RankConfig
from uavdt_refine.review.rerank import Reranker
from uavdt_refine.review.sample import write_review_sample
from uavdt_refine.review.state import QueueOrder, ReviewData, next_position

FEW_GROUPS = RankConfig(min_groups=1)  # the sample has two groups a kind


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return write_review_sample(tmp_path_factory.mktemp("rerank") / "sample", frames=20,
                               images=False, proposals=False)


def open_data_and_journal(sample, path) -> tuple[ReviewData, Journal]:
    data = ReviewData.load(sample.root, sample.flags_path)
    return data, Journal.open_for(path, flags_path=data.flags_path, dataset_root=sample.root)


def reject_first(data: ReviewData, journal: Journal, count: int) -> None:
    for position in range(count):
        flag = data.flag(position)
        journal.record("reject", reviewer="ana", sequence=str(flag["sequence"]),
                       flag_id=int(flag["flag_id"]))


def test_next_position_follows_the_order_and_skips_what_the_mask_hides():
    order = QueueOrder.of([3, 0, 4, 1, 2])
    mask = np.array([True, False, True, True, True])
    assert next_position(mask, None, +1, order) == 3
    assert next_position(mask, 3, +1, order) == 0
    assert next_position(mask, 0, +1, order) == 4
    assert next_position(mask, 4, +1, order) == 2  # 1 is masked
    assert next_position(mask, 2, +1, order) is None
    assert next_position(mask, 2, -1, order) == 4
    assert next_position(mask, 1, -1, order) == 4  # from a masked-out current flag
    assert next_position(mask, None, -1, order) == 2
    assert order.count_up_to(mask, 4) == 3
    assert next_position(mask, 2, +1) == 3  # without an order: the rows' own order


def test_a_new_order_keeps_the_queue_up_to_the_flag_and_its_group_next():
    old = QueueOrder.of(np.arange(8))
    ranked = QueueOrder.of([7, 6, 5, 4, 3, 2, 1, 0])
    # on row 2, whose group is rows 1, 2 and 5: rows 0-2 stay, 5 follows, then 7, 6, 4, 3
    taken = old.continued(ranked, 2, np.array([5, 1, 2]))
    assert taken.order.tolist() == [0, 1, 2, 5, 7, 6, 4, 3]
    assert sorted(taken.order.tolist()) == list(range(8))
    assert old.continued(ranked, None, np.array([], dtype=int)) is ranked


def test_the_ranked_order_sorts_by_the_new_score_with_the_scans_ties(sample):
    data = ReviewData.load(sample.root, sample.flags_path)
    flat = pd.Series(0.5, index=data.flag_ids)
    assert QueueOrder.ranked(data, flat).order.tolist() == sorted(
        range(len(data)), key=lambda p: (str(data.flag(p)["sequence"]),
                                         int(data.flag(p)["frame"]), int(data.flag_ids[p])))
    reversed_scores = pd.Series(np.arange(len(data), dtype=float), index=data.flag_ids)
    assert QueueOrder.ranked(data, reversed_scores).order.tolist() == list(
        range(len(data)))[::-1]
    with pytest.raises(ValueError, match="no score"):
        QueueOrder.ranked(data, flat.iloc[1:])


def test_requests_coalesce_into_one_more_run_and_the_ranking_is_recorded(sample, tmp_path):
    data, journal = open_data_and_journal(sample, tmp_path / "review.db")
    reject_first(data, journal, 4)
    reranker = Reranker(data, journal, reviewer="ana", every=0, on_ranked=lambda: None)
    reranker.start()
    try:
        for _ in range(20):
            reranker.request()
        deadline = time.monotonic() + 60
        while reranker.busy and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not reranker.busy
        assert 1 <= reranker.runs <= 2
        rankings = journal.rankings()
        assert len(rankings) == 1
        assert rankings.iloc[0][["decision_id", "labels", "reviewer"]].tolist() == [4, 4, "ana"]
        assert reranker.in_force.record.ranking_id == int(rankings.iloc[0]["ranking_id"])
        assert reranker.rank_once() == "ranking #1 is up to date"
    finally:
        reranker.stop()
        journal.close()


def test_a_ranking_is_due_after_every_n_label_decisions(sample, tmp_path):
    data, journal = open_data_and_journal(sample, tmp_path / "review.db")
    with journal:
        reranker = Reranker(data, journal, reviewer="ana", every=3, on_ranked=lambda: None)
        reject_first(data, journal, 2)
        journal.record("note", reviewer="ana", sequence=data.sequences[0],
                       payload={"text": "not a label"})
        reranker.decided_here([1, 2, 3])
        reranker.request_if_due()
        assert not reranker.busy
        reject_first(data, journal, 3)  # the third label decision, made in another app
        reranker.request_if_due()
        assert reranker.busy
        idle = Reranker(data, journal, reviewer="bo", every=3, on_ranked=lambda: None)
        idle.request_if_due()  # its tabs decided nothing: another app ranks
        assert not idle.busy
        never = Reranker(data, journal, reviewer="ana", every=0, on_ranked=lambda: None)
        never.request_if_due()
        assert not never.busy


def test_the_same_journal_gives_the_same_ranking_and_order(sample, tmp_path):
    data, journal = open_data_and_journal(sample, tmp_path / "one.db")
    with journal:
        reject_first(data, journal, 5)
        first = Reranker(data, journal, reviewer="ana", every=0, on_ranked=lambda: None,
                         rank_config=FEW_GROUPS)
        assert first.rank_once().startswith("ranked the queue (#1)")
        recorded = journal.latest_ranking()
    # the same decisions in another journal, ranked by another app
    data_two, other_journal = open_data_and_journal(sample, tmp_path / "two.db")
    with other_journal:
        reject_first(data_two, other_journal, 5)
        again = Reranker(data_two, other_journal, reviewer="bo", every=0,
                         on_ranked=lambda: None, rank_config=FEW_GROUPS)
        again.rank_once()
        other = other_journal.latest_ranking()
    assert other.version == recorded.version
    assert other.scores.tobytes() == recorded.scores.tobytes()
    assert again.in_force.order.order.tolist() == first.in_force.order.order.tolist()
    assert again.in_force.order.order.tolist() != list(range(len(data)))
