"""Re-ranking in the review app, in a real headless Chromium: a ranking after N decisions that
reorders only the queue after the flag on screen, the Re-rank button and key, two apps on one
journal, and a killed app.

The expected orders are computed here from the scores the journal holds, with pandas, not with
the app's own ordering code.
"""

from __future__ import annotations

import os
import signal

import pandas as pd
import pytest
import test_review_browser as browser_tests
from test_review_browser import (
    TIMEOUT_MS,
    click_and_wait_saved,
    free_port,
    open_app,
    review_server,
    start_subprocess_server,
    wait_for_flag,
)

from uavdt_refine.journal import Journal
from uavdt_refine.ranking import RankConfig
from uavdt_refine.review.state import ReviewData

pytestmark = pytest.mark.browser
browser, page, sample = browser_tests.browser, browser_tests.page, browser_tests.sample  # fixtures
CURRENT = '.review-frame rect[data-role="current"]'
RANKING_MS = 120_000  # the first ranking starts the worker process (imports), on a busy machine


def current_flag(page) -> int:
    return int(page.locator(CURRENT).get_attribute("data-flag"))


def step_and_collect(page, steps: int) -> list[int]:
    """Press Next ``steps`` times; the flags shown after each step."""
    shown = []
    for _ in range(steps):
        before = current_flag(page)
        page.get_by_role("button", name="Next", exact=True).click()
        page.wait_for_function(
            "([selector, before]) => { const r = document.querySelector(selector);"
            " return r && Number(r.dataset.flag) !== before; }", arg=[CURRENT, before])
        shown.append(current_flag(page))
    return shown


def ranked_undecided(data: ReviewData, journal: Journal) -> list[int]:
    """The undecided flag ids in the order of the journal's latest ranking."""
    record = journal.latest_ranking()
    scores = pd.Series(record.scores.astype(float),
                       index=sorted(data.flags["flag_id"].astype(int)))
    decided = set(journal.flag_status())
    table = data.flags[~data.flags["flag_id"].isin(decided)].assign(
        new_score=lambda t: scores.reindex(t["flag_id"]).to_numpy())
    table = table.sort_values(["new_score", "sequence", "frame", "flag_id"],
                              ascending=[False, True, True, True], kind="stable")
    return table["flag_id"].astype(int).tolist()


def rest_of_group(data: ReviewData, flag_id: int, decided: set[int]) -> list[int]:
    """The undecided flags of a flag's group that come after it in the scan's order."""
    position = data.position(flag_id)
    later = data.flags.iloc[position + 1:]
    later = later[(later["group"] == data.flag(position)["group"]) &
                  ~later["flag_id"].isin(decided)]
    return later["flag_id"].astype(int).tolist()


def reject_in_order(page, count: int) -> None:
    saved = 0
    for _ in range(count):
        saved = click_and_wait_saved(page, "Reject", saved)[-1]


def test_after_n_decisions_a_ranking_reorders_only_the_queue_after_the_flag(page, sample,
                                                                           tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    with review_server(sample, tmp_path / "review.db", rerank_every=3,
                       rank=RankConfig(min_groups=1)) as server:
        open_app(page, server.url)
        wait_for_flag(page, data, 0)
        page.get_by_text("Queue order: the scan's scores").wait_for()
        reject_in_order(page, 3)
        wait_for_flag(page, data, 3)  # advanced to the next flag of the scan's order
        page.get_by_text("Queue order: ranking #1").wait_for(timeout=RANKING_MS)
        wait_for_flag(page, data, 3)  # the ranking did not move the flag on screen
        rankings = server.journal.rankings()
        assert rankings[["ranking_id", "decision_id", "labels", "reviewer"]].values.tolist() \
            == [[1, 3, 3, "ana"]]
        assert rankings.iloc[0]["version"] in page.inner_text("body")

        shown_id = int(data.flag_ids[3])
        decided = set(server.journal.flag_status())
        group = rest_of_group(data, shown_id, decided)
        expected = group + [f for f in ranked_undecided(data, server.journal)
                            if f not in group and f != shown_id]
        scan_order = [int(f) for p, f in enumerate(data.flag_ids)
                      if p > 3 and int(f) not in decided]
        steps = len(group) + 6
        assert expected[:steps] != scan_order[:steps]  # the ranking changed the order
        assert step_and_collect(page, steps) == expected[:steps]


def test_the_rerank_button_and_the_q_key_each_record_a_ranking(page, sample, tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    with review_server(sample, tmp_path / "review.db", rerank_every=0) as server:
        open_app(page, server.url)
        wait_for_flag(page, data, 0)
        reject_in_order(page, 1)
        page.mouse.click(5, 990)  # focus the page, not an input
        page.keyboard.press("q")
        page.get_by_text("Queue order: ranking #1").wait_for(timeout=RANKING_MS)
        click_and_wait_saved(page, "Reject", 1)
        page.get_by_role("button", name="Re-rank", exact=True).click()
        page.get_by_text("Queue order: ranking #2").wait_for(timeout=RANKING_MS)
        page.mouse.click(5, 990)
        page.keyboard.press("q")  # nothing new to learn from: no third ranking
        page.get_by_text("ranking #2 is up to date").wait_for(timeout=RANKING_MS)
        rankings = server.journal.rankings()
    assert rankings[["decision_id", "labels"]].values.tolist() == [[1, 1], [2, 2]]


def test_a_second_app_on_the_same_journal_shows_the_same_order(browser, sample, tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    journal = tmp_path / "shared.db"
    context = browser.new_context(viewport={"width": 1700, "height": 1000})
    try:
        with review_server(sample, journal, reviewer="ana", rerank_every=3) as one, \
                review_server(sample, journal, reviewer="bo", rerank_every=0) as two:
            page_a = context.new_page()
            page_a.set_default_timeout(TIMEOUT_MS)
            open_app(page_a, one.url)
            wait_for_flag(page_a, data, 0)
            reject_in_order(page_a, 3)
            page_a.get_by_text("Queue order: ranking #1").wait_for(timeout=RANKING_MS)
            # bo's server took the ranking from the journal; a tab opened now follows it
            page_b = context.new_page()
            page_b.set_default_timeout(TIMEOUT_MS)
            open_app(page_b, two.url)
            page_b.get_by_text("Queue order: ranking #1").wait_for(timeout=RANKING_MS)
            assert "by ana" in page_b.inner_text("body")
            expected = ranked_undecided(data, one.journal)
            first_b = current_flag(page_b)
            shown_b = [first_b] + step_and_collect(page_b, 7)
            assert shown_b == expected[:8]
            # ana's tab, past its group, goes on in the same order
            shown_a = current_flag(page_a)
            group = [shown_a] + rest_of_group(data, shown_a, set(one.journal.flag_status()))
            shown = step_and_collect(page_a, len(group) - 1 + 5)[len(group) - 1:]
            assert shown == [f for f in expected if f not in group][:5]
    finally:
        context.close()


def test_a_killed_app_loses_no_decision_and_its_ranking_is_back_after_a_restart(page, sample,
                                                                                tmp_path):
    journal, port = tmp_path / "review.db", free_port()
    process, url = start_subprocess_server(sample, journal, port, "--rerank-every", "2")
    shown: list[int] = []
    try:
        open_app(page, url)
        page.wait_for_selector(CURRENT)
        for button in ("Reject", "Accept"):
            shown += click_and_wait_saved(page, button, max(shown, default=0))
        page.get_by_text("Queue order: ranking #1").wait_for(timeout=RANKING_MS)
        for button in ("Reject", "Accept group", "Reject"):
            shown += click_and_wait_saved(page, button, max(shown))
        page.mouse.click(5, 990)
        page.keyboard.press("q")  # a ranking asked for, maybe running, when the app dies
        os.kill(process.pid, signal.SIGKILL)
        assert process.wait(10) == -signal.SIGKILL

        with Journal.open_for(journal, flags_path=sample.flags_path,
                              dataset_root=sample.root) as j:
            assert set(shown) <= set(j.history()["decision_id"])
            latest = j.latest_ranking()
            assert latest is not None and latest.flags == len(
                ReviewData.load(sample.root, sample.flags_path))
        process, url = start_subprocess_server(sample, journal, port, "--rerank-every", "2")
        page.get_by_text("Nothing saved in this tab yet.").wait_for(timeout=30_000)
        page.get_by_text(f"Queue order: ranking #{latest.ranking_id}").wait_for()
    finally:
        process.kill()
        process.wait(10)


def test_the_ranked_flags_open_in_the_app_with_the_journal_of_the_scans_flags(page, sample,
                                                                               tmp_path):
    """`rank`'s output reviewed with the journal its decisions are in: the queue in the ranked
    order, the decisions made there land in that journal (read back with the scan's flags),
    and the app ranks the scan's flags (the version `rank` gives them)."""
    from dataclasses import replace

    from test_batch_cli import decide_some

    from uavdt_refine.batch import rank_from_journal

    journal_path = decide_some(sample, tmp_path)
    ranked_path = tmp_path / "ranked" / "RANKED.parquet"
    rank_from_journal(sample.root, sample.flags_path, journal_path, ranked_path)
    ranked = ReviewData.load(sample.root, ranked_path)
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        decided = set(journal.flag_status())
    first = next(p for p, f in enumerate(ranked.flag_ids) if int(f) not in decided)
    with review_server(replace(sample, flags_path=ranked_path), journal_path,
                       rerank_every=0) as server:
        open_app(page, server.url)
        wait_for_flag(page, ranked, first)
        shown = int(ranked.flag_ids[first])
        reject_in_order(page, 2)
        page.get_by_role("button", name="Re-rank", exact=True).click()
        page.get_by_text("Queue order: ranking #1").wait_for(timeout=RANKING_MS)
        version = server.journal.latest_ranking().version
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        status = journal.flag_status()
    assert status[shown] == "reject" and len(status) == len(decided) + 2
    again = rank_from_journal(sample.root, sample.flags_path, journal_path,
                              tmp_path / "again.parquet")
    assert again.version == version
