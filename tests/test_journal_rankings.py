"""The journal's rankings (schema 3, 4): recorded, read back, the latest wins, one ranking per
version in force, the older scores pruned, append-only otherwise, and the migration of a
schema-2 journal."""

from __future__ import annotations

import sqlite3

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.journal import RANKINGS_KEPT, SCHEMA_VERSION, Journal, JournalError

SEQ = "M0101"


def open_journal(tmp_path) -> Journal:
    dataset = tmp_path / "dataset"
    dataset.mkdir(exist_ok=True)
    return Journal.open(tmp_path / "review.db", flags_path=tmp_path / "flags.parquet",
                        flags_sha256="f" * 64, gt_sha256="g" * 64, dataset_root=dataset)


def scores(flag_ids, seed=0) -> pd.Series:
    rng = np.random.default_rng(seed)
    return pd.Series(rng.random(len(flag_ids)), index=np.asarray(flag_ids, dtype=np.int64))


def test_a_ranking_is_read_back_by_flag_id_with_who_when_and_from_what(tmp_path):
    ranked = scores([7, 3, 5, 100])
    with open_journal(tmp_path) as journal:
        assert journal.latest_ranking() is None and journal.latest_ranking_id() == 0
        last = journal.record("accept", reviewer="ana", sequence=SEQ, flag_id=3)
        ranking_id = journal.record_ranking(ranked, version="model-1-abc", decision_id=last,
                                            labels=1, reviewer="ana")
        record = journal.latest_ranking()
    assert ranking_id == record.ranking_id == 1
    assert (record.version, record.decision_id, record.labels, record.reviewer,
            record.flags) == ("model-1-abc", last, 1, "ana", 4)
    assert record.ranked_at.endswith("+00:00")
    back = record.by_flag([100, 5, 7, 3])
    assert back.index.tolist() == [3, 5, 7, 100]
    assert back.to_numpy() == pytest.approx(ranked.sort_index().to_numpy(), rel=1e-6)
    assert back.to_numpy().tolist() == ranked.sort_index().astype(np.float32).tolist()
    with pytest.raises(JournalError, match="scores 4 flags, the flags file has 3"):
        record.by_flag([3, 5, 7])


def test_the_latest_decision_wins_and_an_older_ranking_is_not_recorded_after_it(tmp_path):
    with open_journal(tmp_path) as journal:
        ids = [journal.record("reject", reviewer="ana", sequence=SEQ, flag_id=f)
               for f in range(4)]
        assert journal.record_ranking(scores(range(4), 1), version="v-late",
                                      decision_id=ids[3], labels=4, reviewer="bo") == 1
        # another app, slower, finishes a ranking of fewer decisions afterwards
        assert journal.record_ranking(scores(range(4), 2), version="v-early",
                                      decision_id=ids[1], labels=2, reviewer="ana") is None
        assert journal.record_ranking(scores(range(4), 1), version="v-late",
                                      decision_id=ids[3], labels=4, reviewer="ana") is None
        assert journal.latest_ranking().version == "v-late"
        more = journal.record("accept", reviewer="ana", sequence=SEQ, flag_id=5)
        assert journal.record_ranking(scores(range(4), 3), version="v-next", decision_id=more,
                                      labels=5, reviewer="ana") == 2
        listed = journal.rankings()
        assert listed["version"].tolist() == ["v-late", "v-next"]
        assert listed["reviewer"].tolist() == ["bo", "ana"]
        assert journal.latest_ranking().ranking_id == journal.latest_ranking_id() == 2


def test_bad_rankings_are_refused_and_nothing_is_written(tmp_path):
    with open_journal(tmp_path) as journal:
        for bad, message in ((pd.Series([0.5, np.nan], index=[1, 2]), "finite"),
                             (pd.Series([0.5, 0.4], index=[1, 1]), "distinct integer"),
                             (pd.Series([0.5], index=["a"]), "distinct integer")):
            with pytest.raises(JournalError, match=message):
                journal.record_ranking(bad, version="v", decision_id=0, labels=0,
                                       reviewer="ana")
        with pytest.raises(JournalError, match="version"):
            journal.record_ranking(scores([1]), version=" ", decision_id=0, labels=0,
                                   reviewer="ana")
        assert journal.rankings().empty


def test_rankings_are_append_only_but_for_emptying_scores(tmp_path):
    with open_journal(tmp_path) as journal:
        journal.record_ranking(scores([1, 2]), version="v", decision_id=0, labels=0,
                               reviewer="ana")
    connection = sqlite3.connect(tmp_path / "review.db")
    for statement in ("UPDATE rankings SET version = 'x'", "DELETE FROM rankings",
                      "UPDATE rankings SET scores = X'00000000'",
                      "UPDATE rankings SET scores = X'', reviewer = 'bo'"):
        with pytest.raises(sqlite3.DatabaseError, match="append-only"):
            connection.execute(statement)
    connection.execute("UPDATE rankings SET scores = X''")
    assert connection.execute("SELECT version, reviewer, length(scores) FROM rankings"
                              ).fetchall() == [("v", "ana", 0)]
    connection.close()


def test_a_ranking_of_the_version_in_force_is_not_recorded_twice(tmp_path):
    """Two apps ranking the same labels (a note between them moved the latest decision on)."""
    with open_journal(tmp_path) as journal:
        first = journal.record("reject", reviewer="ana", sequence=SEQ, flag_id=1)
        assert journal.record_ranking(scores([1, 2]), version="v-1", decision_id=first,
                                      labels=1, reviewer="ana") == 1
        note = journal.record("note", reviewer="bo", sequence=SEQ, payload={"text": "x"})
        assert journal.record_ranking(scores([1, 2]), version="v-1", decision_id=note,
                                      labels=1, reviewer="bo") is None
        later = journal.record("accept", reviewer="bo", sequence=SEQ, flag_id=2)
        assert journal.record_ranking(scores([1, 2], 1), version="v-2", decision_id=later,
                                      labels=2, reviewer="bo") == 2
        assert journal.rankings()["version"].tolist() == ["v-1", "v-2"]


def test_only_the_latest_rankings_of_each_reviewer_keep_their_scores(tmp_path):
    with open_journal(tmp_path) as journal:
        reviewers = ["ana"] * (RANKINGS_KEPT + 3) + ["bo", "bo"] + ["ana"]
        for number, reviewer in enumerate(reviewers):
            last = journal.record("reject", reviewer=reviewer, sequence=SEQ, flag_id=number)
            journal.record_ranking(scores(range(4), number), version=f"v-{number}",
                                   decision_id=last, labels=number + 1, reviewer=reviewer)
        listed = journal.rankings()
        in_force = journal.latest_ranking()
    assert len(listed) == len(reviewers)  # every ranking stays listed: who, when, which model
    kept = listed[listed["scores_kept"]]
    ana = [i + 1 for i, name in enumerate(reviewers) if name == "ana"]
    assert kept["ranking_id"].tolist() == sorted(ana[-RANKINGS_KEPT:] + [RANKINGS_KEPT + 4,
                                                                         RANKINGS_KEPT + 5])
    assert in_force.ranking_id == len(reviewers) and in_force.version == f"v-{len(reviewers) - 1}"
    np.testing.assert_array_equal(in_force.scores, scores(range(4), len(reviewers) - 1)
                                  .to_numpy().astype(np.float32))


def test_label_decisions_count_flag_decisions_and_undos_not_notes_or_box_edits(tmp_path):
    with open_journal(tmp_path) as journal:
        first = journal.record("accept", reviewer="ana", sequence=SEQ, flag_id=1)
        journal.record("note", reviewer="ana", sequence=SEQ, payload={"text": "dust"})
        journal.record("add", reviewer="ana", sequence=SEQ,
                       payload={"frame": 1, "left": 1, "top": 1, "width": 2, "height": 2})
        journal.record("reject", reviewer="ana", sequence=SEQ, flag_id=2)
        journal.record("undo", reviewer="ana", sequence=SEQ, payload={"decision_id": first})
        journal.record("merge", reviewer="ana", sequence=SEQ, payload={"id": 1, "other": 2})
        assert journal.label_decisions_since(0) == 4
        assert journal.label_decisions_since(first) == 3
        latest, effective = journal.labels_snapshot()
        assert latest == journal.latest_decision_id() == 6
        assert effective.equals(journal.effective_decisions())


# The schema-2 DDL exactly as uavdt-refine wrote it before rankings (journal.py, _SCHEMA).
SCHEMA_V2 = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS decisions (
    decision_id INTEGER PRIMARY KEY AUTOINCREMENT,
    flag_id     INTEGER,
    sequence    TEXT NOT NULL,
    action      TEXT NOT NULL,
    payload     TEXT NOT NULL,
    reviewer    TEXT NOT NULL,
    decided_at  TEXT NOT NULL,
    undoes      INTEGER REFERENCES decisions(decision_id)
);
CREATE INDEX IF NOT EXISTS decisions_flag ON decisions(flag_id);
CREATE INDEX IF NOT EXISTS decisions_undoes ON decisions(undoes);
CREATE TRIGGER IF NOT EXISTS decisions_no_update BEFORE UPDATE ON decisions
BEGIN SELECT RAISE(ABORT, 'the journal is append-only'); END;
CREATE TRIGGER IF NOT EXISTS decisions_no_delete BEFORE DELETE ON decisions
BEGIN SELECT RAISE(ABORT, 'the journal is append-only'); END;
CREATE VIEW IF NOT EXISTS live_decisions AS
    SELECT d.* FROM decisions d
    WHERE d.action NOT IN ('undo', 'note')
      AND NOT EXISTS (SELECT 1 FROM decisions u WHERE u.undoes = d.decision_id);
CREATE VIEW IF NOT EXISTS flag_claims AS
    SELECT l.flag_id AS claimed, l.decision_id FROM live_decisions l
    WHERE l.flag_id IS NOT NULL AND l.action NOT IN ('add', 'delete', 'modify')
    UNION ALL
    SELECT CAST(j.value AS INTEGER), l.decision_id
    FROM live_decisions l, json_each(l.payload, '$.flags') j
    WHERE l.action NOT IN ('accept', 'reject', 'edit', 'add', 'delete', 'modify');
CREATE VIEW IF NOT EXISTS current_state AS
    SELECT decision_id, flag_id, sequence, action, payload, reviewer, decided_at
    FROM live_decisions l
    WHERE l.action NOT IN ('accept', 'reject', 'edit')
       OR l.decision_id = (SELECT max(c.decision_id) FROM flag_claims c
                           WHERE c.claimed = l.flag_id)
    ORDER BY decision_id;
"""


def test_a_schema_2_journal_is_migrated_to_the_current_schema_and_reads_the_same(tmp_path):
    dataset = tmp_path / "dataset"
    dataset.mkdir()
    path = tmp_path / "review.db"
    connection = sqlite3.connect(path, isolation_level=None)
    connection.execute("PRAGMA journal_mode = WAL")
    connection.executescript(SCHEMA_V2)
    meta = {"schema": "2", "flags_path": str(tmp_path / "flags.parquet"),
            "flags_sha256": "f" * 64, "gt_sha256": "g" * 64, "dataset_root": str(dataset),
            "created_at": "2026-01-01T00:00:00+00:00"}
    connection.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
    for flag_id, action, payload, undoes in ((1, "accept", "{}", None),
                                             (2, "reject", "{}", None),
                                             (1, "undo", '{"decision_id": 1}', 1),
                                             (None, "merge", '{"id": 1, "other": 2}', None)):
        connection.execute(
            "INSERT INTO decisions (flag_id, sequence, action, payload, reviewer, decided_at, "
            "undoes) VALUES (?, ?, ?, ?, 'ann', '2026-01-01T00:00:00+00:00', ?)",
            (flag_id, SEQ, action, payload, undoes))
    before = connection.execute("SELECT * FROM current_state").fetchall()
    rows_before = connection.execute("SELECT * FROM decisions").fetchall()
    connection.close()

    with open_journal(tmp_path) as journal:
        assert journal.meta()["schema"] == SCHEMA_VERSION == 4
        assert journal.effective_decisions()["decision_id"].tolist() == [r[0] for r in before]
        assert journal.flag_status() == {2: "reject"}
        assert journal.latest_ranking() is None
        assert journal.record_ranking(scores([1, 2]), version="v", decision_id=4, labels=1,
                                      reviewer="ann") == 1
    connection = sqlite3.connect(path)
    assert connection.execute("SELECT * FROM decisions").fetchall() == rows_before
    assert connection.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone() == ("4",)
    connection.close()
    with open_journal(tmp_path) as journal:  # reopening a migrated journal changes nothing
        assert journal.latest_ranking().version == "v"
