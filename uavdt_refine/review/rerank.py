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

The worker is a thread: the refit is NumPy / scikit-learn work that leaves the GIL to the
server's callbacks most of the time (``tools/bench_review_latency.py`` measures the next-flag
latency with a ranking running).
"""

from __future__ import annotations

import html
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from uavdt_refine.journal import Journal, RankingRecord
from uavdt_refine.review.state import QueueOrder, ReviewData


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
        seconds = max(0.0, (now if now is not None else time.time()) - ranked.timestamp())
        age = (f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.0f} min" if
               seconds < 5400 else f"{seconds / 3600:.0f} h")
        return (f"Queue order: ranking #{record.ranking_id}, model {record.version}, "
                f"{record.labels} decided flags up to decision #{record.decision_id}, by "
                f"{record.reviewer}, {age} ago")


class Reranker:
    """The background re-ranking of one review server (see the module docstring).

    ``every``: re-rank once this many label decisions (accept, reject, edit, track edits,
    undo) are in the journal after those the ranking in force learnt from; 0: only on demand.
    ``on_ranked`` is called (on the worker thread) after a ranking was recorded."""

    def __init__(self, data: ReviewData, journal: Journal, *, reviewer: str, every: int,
                 on_ranked: Callable[[], None]):
        if every < 0:
            raise ValueError(f"rerank_every must be >= 0 (0: never), got {every}")
        self.data = data
        self.journal = journal
        self.reviewer = reviewer
        self.every = every
        self.on_ranked = on_ranked
        self.in_force = RankingInForce(None, QueueOrder.scan(data))
        self._seen_ranking = 0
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
        self._thread.join(timeout=30)

    @property
    def busy(self) -> bool:
        """A ranking is running or asked for."""
        return self._busy or self._wanted.is_set()

    def request(self) -> None:
        """Ask for a ranking; one runs after the current one at most (requests coalesce)."""
        self._wanted.set()

    def request_if_due(self) -> None:
        """Ask for a ranking when ``every`` label decisions arrived since the ranking in
        force (or since the start of the review)."""
        if self.every == 0 or self.busy:
            return
        record = self.in_force.record
        if self.journal.label_decisions_since(0 if record is None else record.decision_id) \
                >= self.every:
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
        from uavdt_refine.ranking import labels_from_decisions, rank_flags

        latest, decisions = self.journal.labels_snapshot()
        record = self.in_force.record
        if latest == 0:
            return "nothing to learn from yet: no decisions"
        if record is not None and record.decision_id >= latest:
            return f"ranking #{record.ranking_id} is up to date"
        labels = labels_from_decisions(self.data.flags, decisions)
        ranking = rank_flags(self.data.flags, labels, random_state=0)
        scores = ranking.table.set_index("flag_id")["score"]
        ranking_id = self.journal.record_ranking(scores, version=ranking.version,
                                                 decision_id=latest, labels=len(labels),
                                                 reviewer=self.reviewer)
        self.refresh()
        if ranking_id is None:
            return "another app recorded this ranking first"
        return f"ranked the queue (#{ranking_id}) from {len(labels)} decided flags"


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
