"""Re-ranking the review queue from the reviewers' decisions, in the background.

Every ``rerank_every`` decisions in the journal (any reviewer's), and when a tab asks for it
(the **Re-rank** button, key ``Q``), the :class:`Reranker` refits the scan's scorer with the
journal's decisions as labels (:func:`uavdt_refine.ranking.rank_flags`) on a worker thread and
records the ranking in the journal (:meth:`~uavdt_refine.journal.Journal.record_ranking`). It
runs one ranking at a time and coalesces requests: asking while one runs queues one more run,
from the journal as it is when that run starts, however many times it was asked.

The ranking in force is the journal's latest (:meth:`Reranker.refresh`, called by the app's
journal poller), so every app on the journal, this one included, takes a new ranking the same
way and two reviewers see the same order. A tab takes it without moving what is on screen
(:meth:`QueueOrder.continued`): the current flag and the rest of its group stay next, only
the queue after them is reordered.

The refit itself runs in a worker process by default (``in_process``): much of it is Python
(parsing the flags' evidence, the optimiser's loop) that holds the GIL, and on a thread it
slows every callback of the page while it runs; ``tools/bench_review_latency.py`` measures
the next-flag latency both ways. The process is started at the first ranking and keeps the
flags table, so each ranking sends it only the decisions and gets back the scores.
"""

from __future__ import annotations

import html
import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import pandas as pd

from uavdt_refine.batch import scan_flags
from uavdt_refine.journal import Journal, RankingRecord
from uavdt_refine.layout import DatasetRoot
from uavdt_refine.ranking import (
    FlagFeatures,
    RankConfig,
    flag_features,
    labels_from_decisions,
    rank_flags,
)
from uavdt_refine.review.state import QueueOrder, ReviewData


class RankingModel:
    """The flags to rank and their label-free features (:func:`flag_features`, computed at the
    first ranking and kept: only the labels change between rankings)."""

    def __init__(self, flags: pd.DataFrame, dataset: DatasetRoot | None = None):
        self.flags = flags
        self.dataset = dataset
        self._features: FlagFeatures | None = None

    def rank(self, decisions: pd.DataFrame,
             config: RankConfig | None = None) -> tuple[pd.Series, str, int]:
        """The scores (by flag id), the model version and the number of labels of a ranking
        from the journal's effective ``decisions`` (``config``: the model's settings)."""
        if self._features is None:
            self._features = flag_features(self.flags, self.dataset)
        labels = labels_from_decisions(self.flags, decisions)
        ranking = rank_flags(self.flags, labels, random_state=0, config=config,
                             features=self._features)
        return ranking.table.set_index("flag_id")["score"], ranking.version, len(labels)


def _measurable(dataset: DatasetRoot) -> DatasetRoot | None:
    """The dataset the ranking measures its features in: the review's, unless it holds
    several detection sets (the app does not say which one the flags came from)."""
    return dataset if len(dataset.detections_dirs) <= 1 else None


_worker_model: RankingModel | None = None  # the flags and their features, in the worker process
WORKER_NICENESS = 10
"""Added to the worker process's niceness: on a busy machine the page's server gets the CPU
first, and the ranking takes the time that is left."""


def _keep_flags(flags: pd.DataFrame, dataset: DatasetRoot | None) -> None:
    global _worker_model
    _worker_model = RankingModel(flags, dataset)
    os.nice(WORKER_NICENESS)


def _rank_in_worker(decisions: pd.DataFrame,
                    config: RankConfig | None) -> tuple[pd.Series, str, int]:
    return _worker_model.rank(decisions, config)


@dataclass(frozen=True)
class RankingInForce:
    """The order every tab's queue follows: the journal's latest ranking (``record``), or the
    scan's scores while there is none (``record`` None)."""

    record: RankingRecord | None
    order: QueueOrder

    def describe(self, now: float | None = None) -> str:
        """One line for the panel: which ranking, from how many decisions, how old."""
        if self.record is None:
            return "Queue order: the scan's scores (no re-ranking yet)"
        record = self.record
        ranked = datetime.fromisoformat(record.ranked_at)
        minutes = max(0.0, (now if now is not None else time.time()) - ranked.timestamp()) / 60
        # whole minutes, so the line changes (and is sent to the tabs) once a minute at most
        age = ("less than a minute" if minutes < 1 else f"{minutes:.0f} min" if minutes < 90
               else f"{minutes / 60:.0f} h")
        return (f"Queue order: ranking #{record.ranking_id}, model {record.version}, "
                f"{record.labels} decided flags up to decision #{record.decision_id}, by "
                f"{record.reviewer}, {age} ago")


class Reranker:
    """The background re-ranking of one review server (see the module docstring).

    ``every``: re-rank once this many label decisions (accept, reject, edit, track edits,
    undo) are in the journal after those the ranking in force learnt from, if this app's tabs
    made one of them (:meth:`decided_here`: so that of several apps on one journal, the one
    whose reviewer is at work ranks, and an app nobody uses does not); 0: only on demand.
    ``on_ranked`` is called (on the worker thread) after a ranking was recorded.
    ``rank_config``: the model's settings (:class:`~uavdt_refine.ranking.RankConfig`).
    ``in_process``: refit in a worker process (else on the worker thread)."""

    def __init__(self, data: ReviewData, journal: Journal, *, reviewer: str, every: int,
                 on_ranked: Callable[[], None], in_process: bool = True,
                 rank_config: RankConfig | None = None):
        if every < 0:
            raise ValueError(f"rerank_every must be >= 0 (0: never), got {every}")
        self.data = data
        self.journal = journal
        self.reviewer = reviewer
        self.every = every
        self.on_ranked = on_ranked
        self.in_process = in_process
        self.rank_config = rank_config
        self._pool: ProcessPoolExecutor | None = None
        # by flag id with the scan's scores (a ranked copy's prior_score), so the version is
        # the one `rank` gives the scan's flags
        self._model = RankingModel(scan_flags(data.flags, data.flags_path),
                                   _measurable(data.dataset))
        self.in_force = RankingInForce(None, QueueOrder.scan(data))
        self._seen_ranking = 0
        self._own_latest = 0  # the latest decision made in this app's tabs
        self._wanted = threading.Event()
        self._stop = threading.Event()
        self._busy = False
        self._refresh_lock = threading.Lock()
        self.last_outcome = ""
        self.runs = 0  # rankings attempted by the worker (requests coalesce into fewer runs)
        self._thread = threading.Thread(target=self._work, name="reranker", daemon=True)
        self.refresh()

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wanted.set()
        if self._pool is not None:  # a ranking running there is dropped, not recorded
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._thread.join(timeout=30)

    @property
    def busy(self) -> bool:
        """A ranking is running or asked for."""
        return self._busy or self._wanted.is_set()

    def request(self) -> None:
        """Ask for a ranking; one runs after the current one at most (requests coalesce)."""
        self._wanted.set()

    def decided_here(self, decision_ids: list[int]) -> None:
        """Note decisions made in this app's tabs."""
        self._own_latest = max([self._own_latest, *decision_ids])

    def request_if_due(self) -> None:
        """Ask for a ranking when ``every`` label decisions arrived since the ranking in
        force (or since the start of the review), one of them from this app."""
        if self.every == 0 or self.busy:
            return
        since = 0 if self.in_force.record is None else self.in_force.record.decision_id
        if self._own_latest > since and self.journal.label_decisions_since(since) >= self.every:
            self.request()

    def refresh(self) -> bool:
        """Take the journal's latest ranking if it is new; True if the ranking in force
        changed."""
        with self._refresh_lock:
            latest = self.journal.latest_ranking_id()
            if latest == self._seen_ranking:
                return False
            self._seen_ranking = latest
            record = self.journal.latest_ranking()
            current = self.in_force.record
            if record is None or (current is not None and
                                  record.ranking_id == current.ranking_id):
                return False
            order = QueueOrder.ranked(self.data, record.by_flag(self.data.flag_ids))
            self.in_force = RankingInForce(record, order)
            return True

    def _work(self) -> None:
        while True:
            self._wanted.wait()
            if self._stop.is_set():
                return
            self._busy = True
            self._wanted.clear()
            self.runs += 1
            try:
                self.last_outcome = self.rank_once()
            except Exception as error:  # noqa: BLE001 - keep the worker; show what went wrong
                self.last_outcome = f"re-ranking failed: {error}"
                print(f"review: {self.last_outcome}", flush=True)
            finally:
                self._busy = False
            self.on_ranked()

    def rank_once(self) -> str:
        """Rank the queue from the journal's decisions now and record the ranking; returns
        what happened, for the panel."""
        latest, decisions = self.journal.labels_snapshot()
        record = self.in_force.record
        if latest == 0:
            return "nothing to learn from yet: no decisions"
        if record is not None and record.decision_id >= latest:
            return f"ranking #{record.ranking_id} is up to date"
        if not self.in_process:
            scores, version, labels = self._model.rank(decisions, self.rank_config)
        else:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    1, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_keep_flags, initargs=(self._model.flags,
                                                        self._model.dataset))
            try:
                scores, version, labels = self._pool.submit(_rank_in_worker, decisions,
                                                            self.rank_config).result()
            except BrokenProcessPool:
                self._pool = None  # the worker died: the next ranking starts another
                raise
        if self._stop.is_set():
            return "stopped"
        ranking_id = self.journal.record_ranking(scores, version=version, decision_id=latest,
                                                 labels=labels, reviewer=self.reviewer)
        self.refresh()
        if ranking_id is None:
            return "the ranking in force already learnt from these decisions"
        return f"ranked the queue (#{ranking_id}) from {labels} decided flags"


class RankingCommands:
    """The ranking part of a review tab (mixed into its Session): the re-rank command and
    taking a new ranking without moving the flag on screen."""

    def rerank_now(self: Any) -> None:
        """The Re-rank button and key: ask for a ranking from the journal as it is."""
        reranker = self.app.reranker
        self._say_live("Re-ranking queued behind the running one." if reranker.busy
                       else "Re-ranking the queue in the background...")
        reranker.request()

    def take_ranking(self: Any) -> None:
        """Follow the ranking in force if this tab does not yet: same flag on screen, the rest
        of its group next, then the new order."""
        with self.lock:
            in_force = self.app.reranker.in_force
            if in_force.record is not None and self.ranking_seen != in_force.record.ranking_id:
                group = (self.data.group_positions(int(self.data.groups[self.position]))
                         if self.position is not None else self.data.group_positions(-1))
                self.queue = self.queue.continued(in_force.order, self.position, group)
                self.ranking_seen = in_force.record.ranking_id
                self._render_position()
                self._prefetch()
                self._preload_filmstrip()
            self.render_ranking()

    def render_ranking(self: Any) -> None:
        """The panel's ranking line: the ranking in force, and what the re-ranker is doing."""
        reranker = self.app.reranker
        text = html.escape(reranker.in_force.describe())
        if reranker.busy:
            text += " - *re-ranking...*"
        elif reranker.last_outcome:
            text += f" - last: {html.escape(reranker.last_outcome)}"
        if self.ranking_text.content != text:
            self.ranking_text.content = text
