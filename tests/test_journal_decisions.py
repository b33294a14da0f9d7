"""The review journal: append-only decisions, the effective state, checksums, crash safety."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from uavdt_refine.journal import (
    SCHEMA_VERSION,
    Journal,
    JournalError,
    JournalMismatchError,
    flags_file_identity,
)


def open_journal(tmp_path: Path, name: str = "review.db", *, flags_sha: str = "f" * 64,
                 gt_sha: str = "g" * 64) -> Journal:
    dataset = tmp_path / "dataset"
    dataset.mkdir(exist_ok=True)
    return Journal.open(tmp_path / name, flags_path=tmp_path / "flags.parquet",
                        flags_sha256=flags_sha, gt_sha256=gt_sha, dataset_root=dataset)


def test_decisions_persist_across_reopen_with_reviewer_and_time(tmp_path):
    with open_journal(tmp_path) as journal:
        first = journal.record("accept", reviewer="ana", sequence="M0101", flag_id=3)
        second = journal.record("reject", reviewer="bo", sequence="M0101", flag_id=4)
    assert second > first
    with open_journal(tmp_path) as journal:
        history = journal.history()
        assert list(history["decision_id"]) == [first, second]
        assert list(history["reviewer"]) == ["ana", "bo"]
        assert history["decided_at"].str.endswith("+00:00").all()
        assert journal.flag_status() == {3: "accept", 4: "reject"}
        assert journal.latest_decision_id() == second
        meta = journal.meta()
        assert meta["flags_sha256"] == "f" * 64 and meta["gt_sha256"] == "g" * 64
        assert meta["schema"] == SCHEMA_VERSION and meta["created_at"]


def test_wal_mode_and_full_synchronous(tmp_path):
    open_journal(tmp_path).close()
    connection = sqlite3.connect(tmp_path / "review.db")
    assert connection.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    connection.close()
    with open_journal(tmp_path) as journal:
        # synchronous is per connection: check the journal's own one (2 = FULL).
        assert journal._connection.execute("PRAGMA synchronous").fetchone()[0] == 2


def test_other_flags_or_other_ground_truth_is_refused_naming_the_checksum(tmp_path):
    open_journal(tmp_path).close()
    with pytest.raises(JournalMismatchError, match="flags checksum differs"):
        open_journal(tmp_path, flags_sha="0" * 64)
    with pytest.raises(JournalMismatchError, match="ground-truth checksum differs"):
        open_journal(tmp_path, gt_sha="0" * 64)


def test_journal_inside_the_dataset_is_refused(tmp_path):
    dataset = tmp_path / "dataset"
    (dataset / "GT").mkdir(parents=True)
    with pytest.raises(JournalError, match="must not be inside the source dataset"):
        Journal.open(dataset / "GT" / "review.db", flags_path=tmp_path / "f.parquet",
                     flags_sha256="f", gt_sha256="g", dataset_root=dataset)
    assert not (dataset / "GT" / "review.db").exists()


def test_a_file_that_is_not_a_journal_is_refused(tmp_path):
    (tmp_path / "notes.db").write_text("hello, not sqlite\n")
    with pytest.raises(JournalError, match="not a review journal"):
        open_journal(tmp_path, "notes.db")
    other = sqlite3.connect(tmp_path / "other.db")
    other.execute("CREATE TABLE t (x)")
    other.commit()
    other.close()
    with pytest.raises(JournalError, match="not a review journal"):
        open_journal(tmp_path, "other.db")


def test_decisions_table_is_append_only(tmp_path):
    with open_journal(tmp_path) as journal:
        journal.record("accept", reviewer="ana", sequence="M0101", flag_id=1)
    connection = sqlite3.connect(tmp_path / "review.db")
    with pytest.raises(sqlite3.DatabaseError, match="append-only"):
        connection.execute("UPDATE decisions SET action = 'reject'")
    with pytest.raises(sqlite3.DatabaseError, match="append-only"):
        connection.execute("DELETE FROM decisions")
    connection.close()


def test_latest_decision_per_flag_wins_and_undo_restores_the_previous_one(tmp_path):
    with open_journal(tmp_path) as journal:
        accept = journal.record("accept", reviewer="ana", sequence="M0101", flag_id=7)
        reject = journal.record("reject", reviewer="bo", sequence="M0101", flag_id=7)
        assert journal.flag_status() == {7: "reject"}
        journal.record("undo", reviewer="bo", sequence="M0101", payload={"decision_id": reject})
        assert journal.flag_status() == {7: "accept"}
        effective = journal.effective_decisions()
        assert list(effective["decision_id"]) == [accept]
        history = journal.history(flag_id=7)
        # the undo row takes the flag of the decision it cancels, so a flag's history is whole
        assert list(history["action"]) == ["accept", "reject", "undo"]
        assert list(history["undone"]) == [False, True, False]
        journal.record("undo", reviewer="ana", sequence="M0101", payload={"decision_id": accept})
        assert journal.flag_status() == {}


def test_effective_decisions_keep_gt_edits_in_order_and_drop_notes(tmp_path):
    with open_journal(tmp_path) as journal:
        add = journal.record("add", reviewer="ana", sequence="M0101",
                             payload={"frame": 5, "left": 1, "top": 2, "width": 3, "height": 4})
        journal.record("note", reviewer="ana", sequence="M0101", payload={"text": "blurry"})
        delete = journal.record("delete", reviewer="ana", sequence="M0102", flag_id=2,
                                payload={"frame": 9, "id": 12})
        edit = journal.record("edit", reviewer="ana", sequence="M0101", flag_id=1,
                              payload={"left": 10.5, "top": 20, "width": 30, "height": 40, "id": 3})
        modify = journal.record("modify", reviewer="ana", sequence="M0101",
                                payload={"frame": 5, "id": 2, "new_id": 8})
        undone = journal.record("add", reviewer="ana", sequence="M0101",
                                payload={"frame": 6, "left": 1, "top": 2, "width": 3, "height": 4})
        journal.record("undo", reviewer="ana", sequence="M0101", payload={"decision_id": undone})
        effective = journal.effective_decisions()
    assert list(effective["decision_id"]) == [add, delete, edit, modify]
    assert list(effective["flag_id"]) == [-1, 2, 1, -1]
    assert list(effective["action"]) == ["add", "delete", "edit", "modify"]
    assert effective.loc[2, "payload"] == {"left": 10.5, "top": 20.0, "width": 30.0,
                                           "height": 40.0, "id": 3}
    assert list(effective.columns) == ["decision_id", "flag_id", "sequence", "action", "payload",
                                       "reviewer", "decided_at"]


@pytest.mark.parametrize(("action", "flag_id", "payload", "message"), [
    ("approve", 1, None, "unknown action"),
    ("accept", None, None, "needs a flag_id"),
    ("edit", 1, {"left": 1, "top": 2, "width": 3}, "lacks height"),
    ("edit", 1, {"left": 1, "top": 2, "width": 0, "height": 4}, "width must be > 0"),
    ("edit", 1, {"left": float("nan"), "top": 2, "width": 3, "height": 4}, "finite number"),
    ("add", None, {"frame": 0, "left": 1, "top": 2, "width": 3, "height": 4}, "frame must be"),
    ("add", None, {"frame": 1, "left": 1, "top": 2, "width": 3, "height": 4, "colour": 1},
     "unknown payload keys colour"),
    ("delete", None, {"frame": 1, "id": 1.5}, "id must be an integer"),
    ("modify", None, {"frame": 1, "id": 2}, "at least one of"),
    ("note", None, {"text": "  "}, "non-empty"),
    ("undo", None, {"decision_id": 99}, "no decision 99"),
])
def test_invalid_decisions_are_refused_and_nothing_is_written(tmp_path, action, flag_id, payload,
                                                              message):
    with open_journal(tmp_path) as journal:
        with pytest.raises(JournalError, match=message):
            journal.record(action, reviewer="ana", sequence="M0101", flag_id=flag_id,
                           payload=payload)
        assert journal.latest_decision_id() == 0


def test_sequence_names_and_reviewers_are_validated(tmp_path):
    with open_journal(tmp_path) as journal:
        with pytest.raises(JournalError, match="not a valid sequence name"):
            journal.record("accept", reviewer="ana", sequence="../etc", flag_id=1)
        with pytest.raises(JournalError, match="reviewer"):
            journal.record("accept", reviewer=" ", sequence="M0101", flag_id=1)


def test_record_many_is_all_or_nothing(tmp_path):
    with open_journal(tmp_path) as journal:
        first = journal.record("accept", reviewer="ana", sequence="M0101", flag_id=1)
        with pytest.raises(JournalError, match="no decision 1000"):
            journal.record_many([
                {"action": "accept", "sequence": "M0101", "flag_id": 2},
                {"action": "undo", "sequence": "M0101", "payload": {"decision_id": 1000}},
            ], reviewer="ana")
        assert journal.latest_decision_id() == first
        ids = journal.record_many([{"action": "accept", "sequence": "M0101", "flag_id": f}
                                   for f in (2, 3, 4)], reviewer="ana")
        assert ids == [first + 1, first + 2, first + 3]
        assert journal.flag_status() == {1: "accept", 2: "accept", 3: "accept", 4: "accept"}


def test_undo_of_an_undo_and_across_sequences_is_refused(tmp_path):
    with open_journal(tmp_path) as journal:
        accept = journal.record("accept", reviewer="ana", sequence="M0101", flag_id=1)
        undo = journal.record("undo", reviewer="ana", sequence="M0101",
                              payload={"decision_id": accept})
        with pytest.raises(JournalError, match="itself an undo"):
            journal.record("undo", reviewer="ana", sequence="M0101", payload={"decision_id": undo})
        with pytest.raises(JournalError, match="is for sequence M0101"):
            journal.record("undo", reviewer="ana", sequence="M0102",
                           payload={"decision_id": accept})


WRITER = textwrap.dedent("""
    import os, signal, sys
    from uavdt_refine.journal import Journal
    path, dataset, reviewer, count, kill = sys.argv[1:6]
    journal = Journal.open(path, flags_path=path + ".flags", flags_sha256="f", gt_sha256="g",
                           dataset_root=dataset)
    for flag in range(int(count)):
        decision = journal.record("accept", reviewer=reviewer, sequence="M0101", flag_id=flag)
        print(decision, flush=True)
    if kill == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
""")


def run_writer(tmp_path: Path, reviewer: str, count: int, kill: bool) -> subprocess.Popen:
    (tmp_path / "dataset").mkdir(exist_ok=True)
    # The writer's errors go to a file beside the journal, for the assertion that it exited.
    with (tmp_path / f"{reviewer}.stderr").open("w") as errors:
        return subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path / "review.db"), str(tmp_path / "dataset"),
             reviewer, str(count), "kill" if kill else "exit"],
            stdout=subprocess.PIPE, stderr=errors, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_every_committed_decision_survives_sigkill(tmp_path):
    writer = run_writer(tmp_path, "ana", 40, kill=True)
    printed = [int(line) for line in writer.stdout]
    assert writer.wait() == -9
    with Journal.open(tmp_path / "review.db", flags_path=tmp_path / "review.db.flags",
                      flags_sha256="f", gt_sha256="g", dataset_root=tmp_path / "dataset") as j:
        assert list(j.history()["decision_id"]) == printed
        assert len(printed) == 40


def test_two_processes_writing_at_once_lose_nothing(tmp_path):
    writers = [run_writer(tmp_path, name, 60, kill=False) for name in ("ana", "bo")]
    printed = {name: [int(line) for line in w.stdout] for name, w in zip(("ana", "bo"), writers,
                                                                         strict=True)}
    assert [w.wait() for w in writers] == [0, 0], "".join(
        (tmp_path / f"{name}.stderr").read_text() for name in ("ana", "bo"))
    with Journal.open(tmp_path / "review.db", flags_path=tmp_path / "review.db.flags",
                      flags_sha256="f", gt_sha256="g", dataset_root=tmp_path / "dataset") as j:
        history = j.history()
    assert len(history) == 120
    for name, ids in printed.items():
        assert list(history.loc[history["reviewer"] == name, "decision_id"]) == ids
    # both reviewers decided every flag: both kept, the later decision is the effective one
    assert (history.groupby("flag_id").size() == 2).all()


def test_open_for_computes_the_checksums_of_real_files(tmp_path):
    root = tmp_path / "root"
    gt = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    gt.mkdir(parents=True)
    (gt / "M0101_gt.txt").write_text("1,1,10,10,5,5,1,1,-1\n")
    flags = tmp_path / "flags.csv"
    flags.write_text("flag_id,sequence,frame,kind,left,top,width,height,gt_id,proposal_id,"
                     "group,score\n0,M0101,1,missing,10,10,5,5,-1,3,0,0.9\n")
    Journal.open_for(tmp_path / "j.db", flags_path=flags, dataset_root=root).close()
    with Journal.open_for(tmp_path / "j.db", flags_path=flags, dataset_root=root) as journal:
        assert journal.meta()["flags_identity"] == flags_file_identity(flags)
    flags.write_text(flags.read_text().replace(",10,10,5,5,", ",10,11,5,5,"))
    with pytest.raises(JournalMismatchError, match="the flags' ids or boxes differ"):
        Journal.open_for(tmp_path / "j.db", flags_path=flags, dataset_root=root)
    flags.write_text(flags.read_text().replace(",10,11,5,5,", ",10,10,5,5,"))
    (gt / "M0101_gt.txt").write_text("1,1,10,10,5,6,1,1,-1\n")
    with pytest.raises(JournalMismatchError, match="ground-truth checksum differs"):
        Journal.open_for(tmp_path / "j.db", flags_path=flags, dataset_root=root)
