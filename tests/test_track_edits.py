"""Track edits: interpolation, each edit applied by export (exact UAVDT rows), undo as one,
flags they decide, and the journal migration that brought them (schema 1 -> 2)."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.export import export_dataset, export_from_journal
from uavdt_refine.flags import normalise_flags, write_flags
from uavdt_refine.journal import SCHEMA_VERSION, Journal, JournalError
from uavdt_refine.track_edits import interpolate_keyframes

GT_SUBDIR = Path("UAV-benchmark-MOTD_v1.0/GT")
SEQ = "S0001"
# (frame, id, left, top, width, height): track 1 on frames 1-5, track 2 on 4-8 but not 6,
# track 3 on 1-3
TRACKS = ([(f, 1, 10 * f, 20, 30, 40) for f in range(1, 6)]
          + [(f, 2, 100 + 10 * (f - 4), 50, 20, 10) for f in (4, 5, 7, 8)]
          + [(f, 3, 300, 300, 10, 10) for f in range(1, 4)])


def whole_line(frame, track, left, top, width, height, category=1) -> str:
    return f"{frame},{track},{left:g},{top:g},{width:g},{height:g},1,1,{category}"


@pytest.fixture
def root(tmp_path) -> Path:
    """A train-like sequence: SEQ_gt.txt holds every whole-file box."""
    gt_dir = tmp_path / "root" / GT_SUBDIR
    gt_dir.mkdir(parents=True)
    rows = sorted(TRACKS, key=lambda r: (r[1], r[0]))
    (gt_dir / f"{SEQ}_gt_whole.txt").write_text("".join(whole_line(*r) + "\n" for r in rows))
    (gt_dir / f"{SEQ}_gt.txt").write_text(
        "".join(f"{r[0]},{r[1]},{r[2]},{r[3]},{r[4]},{r[5]},1,1,-1\n" for r in rows))
    (gt_dir / f"{SEQ}_gt_ignore.txt").write_text("")
    return tmp_path / "root"


@pytest.fixture
def flags() -> pd.DataFrame:
    """A missing stretch (frames 9-10, no GT id) that continues track 2, and a duplicate flag
    on track 3 whose twin is track 1."""
    rows = [{"flag_id": n, "sequence": SEQ, "frame": frame, "kind": "missing",
             "left": 100.0 + 10 * (frame - 4), "top": 50.0, "width": 20.0, "height": 10.0,
             "gt_id": -1, "proposal_id": 7, "group": 1, "score": 0.9, "category": 2,
             "evidence": "{}"} for n, frame in enumerate((9, 10))]
    rows.append({"flag_id": 2, "sequence": SEQ, "frame": 2, "kind": "duplicate", "left": 300.0,
                 "top": 300.0, "width": 10.0, "height": 10.0, "gt_id": 3, "proposal_id": -1,
                 "group": 2, "score": 0.8, "category": 1,
                 "evidence": json.dumps({"twin_id": 1})})
    return normalise_flags(pd.DataFrame(rows))


def decisions(*rows: tuple) -> pd.DataFrame:
    """(action, payload[, flag_id]) rows as effective decisions, in order."""
    return pd.DataFrame([{"decision_id": n, "flag_id": row[2] if len(row) > 2 else -1,
                          "sequence": SEQ, "action": row[0], "payload": row[1],
                          "reviewer": "ann", "decided_at": "2026-01-01T00:00:00+00:00"}
                         for n, row in enumerate(rows, start=1)])


def export(root: Path, out: Path, flags: pd.DataFrame, table: pd.DataFrame):
    result = export_dataset(root, out, flags, table)
    return result, (out / "GT" / f"{SEQ}_gt_whole.txt").read_text().splitlines()


def track_lines(lines: list[str], track: int) -> list[str]:
    return [line for line in lines if line.split(",")[1] == str(track)]


def test_interpolation_is_linear_in_each_coordinate_and_keeps_keyframes_exact():
    frames, boxes = interpolate_keyframes([
        {"frame": 2, "left": 0, "top": 0, "width": 10, "height": 10},
        {"frame": 6, "left": 40, "top": 20, "width": 30, "height": 10},
        {"frame": 9, "left": 41, "top": 21, "width": 31, "height": 11}])
    assert frames.tolist() == list(range(2, 10))
    assert boxes[2].tolist() == [20, 10, 20, 10]  # halfway between frames 2 and 6
    assert boxes[1].tolist() == [10, 5, 15, 10]
    assert boxes[5].tolist() == pytest.approx([40 + 1 / 3, 20 + 1 / 3, 30 + 1 / 3, 10 + 1 / 3],
                                              abs=0.006)
    assert np.allclose(np.round(boxes * 100), boxes * 100)  # rounded to 0.01 px
    assert boxes[-1].tolist() == [41, 21, 31, 11]
    single_frames, single = interpolate_keyframes(
        [{"frame": 4, "left": 1.25, "top": 2, "width": 3, "height": 4}])
    assert single_frames.tolist() == [4] and single.tolist() == [[1.25, 2, 3, 4]]


def test_keyframes_rewrite_the_span_and_fill_the_frames_without_a_box(root, flags, tmp_path):
    payload = {"id": 2, "keyframes": [
        {"frame": 4, "left": 100, "top": 50, "width": 20, "height": 10},
        {"frame": 8, "left": 148, "top": 58, "width": 24, "height": 10}]}
    result, lines = export(root, tmp_path / "out", flags, decisions(("keyframes", payload)))
    assert track_lines(lines, 2) == ["4,2,100,50,20,10,1,1,1", "5,2,112,52,21,10,1,1,1",
                                     "6,2,124,54,22,10,1,1,1", "7,2,136,56,23,10,1,1,1",
                                     "8,2,148,58,24,10,1,1,1"]
    gt = (tmp_path / "out" / "GT" / f"{SEQ}_gt.txt").read_text().splitlines()
    assert "6,2,124,54,22,10,1,1,-1" in gt  # the filled frame is in the evaluation file too
    assert track_lines(lines, 1) == [whole_line(*r) for r in TRACKS if r[1] == 1]
    edit = result.provenance["track_edits"]["edits"][0]
    # the frames it changed: frame 4's box already was the keyframe's
    assert (edit["first_frame"], edit["last_frame"]) == (5, 8)
    assert (edit["boxes_moved"], edit["boxes_added"]) == (3, 1)
    diff = json.loads((tmp_path / "out" / "diff.json").read_text())
    assert diff["boxes_added"] == 1 and diff["boxes_moved"] == 3
    assert diff["track_edits"] == {"keyframes": 1}


def test_merge_keeps_the_kept_ids_box_where_both_tracks_have_one(root, flags, tmp_path):
    _, lines = export(root, tmp_path / "out", flags,
                      decisions(("merge", {"id": 1, "other": 2})))
    assert track_lines(lines, 2) == []
    assert track_lines(lines, 1) == [
        *(whole_line(*r) for r in TRACKS if r[1] == 1),  # frames 4, 5: track 1's own boxes
        "7,1,130,50,20,10,1,1,1", "8,1,140,50,20,10,1,1,1"]


def test_split_gives_the_later_part_a_fresh_id_above_all_in_use(root, flags, tmp_path):
    result, lines = export(root, tmp_path / "out", flags,
                           decisions(("split", {"id": 1, "frame": 4}),
                                     ("add", {"frame": 1, "left": 1, "top": 1, "width": 5,
                                              "height": 5, "id": 7})))
    assert track_lines(lines, 1) == [whole_line(*r) for r in TRACKS if r[1] == 1 and r[0] < 4]
    assert track_lines(lines, 8) == ["4,8,40,20,30,40,1,1,1", "5,8,50,20,30,40,1,1,1"]
    assert result.provenance["track_edits"]["edits"][0]["new_id"] == 8


def test_reid_renames_a_whole_track_and_refuses_a_clash(root, flags, tmp_path):
    result, lines = export(root, tmp_path / "out", flags,
                           decisions(("reid", {"id": 3, "new_id": 9}),
                                     ("reid", {"id": 1, "new_id": 2})))
    assert track_lines(lines, 9) == ["1,9,300,300,10,10,1,1,1", "2,9,300,300,10,10,1,1,1",
                                     "3,9,300,300,10,10,1,1,1"]
    assert track_lines(lines, 3) == []
    skipped = result.refinements[SEQ].skipped
    assert [s["decision_id"] for s in skipped] == [2]
    assert "track 2 already has boxes on 2 frames of track 1 (first 4)" in skipped[0]["reason"]
    assert len(track_lines(lines, 1)) == 5  # the refused edit changed nothing


def test_delete_range_removes_only_that_tracks_frames(root, flags, tmp_path):
    _, lines = export(root, tmp_path / "out", flags,
                      decisions(("delete_range", {"id": 1, "first": 2, "last": 3})))
    assert [line.split(",")[0] for line in track_lines(lines, 1)] == ["1", "4", "5"]
    assert len(track_lines(lines, 3)) == 3


def test_extend_puts_a_missing_stretch_onto_an_id_or_a_fresh_track(root, flags, tmp_path):
    _, lines = export(root, tmp_path / "onto", flags,
                      decisions(("extend", {"id": 2, "flags": [0, 1]}, 0)))
    assert track_lines(lines, 2)[-2:] == ["9,2,150,50,20,10,1,1,2", "10,2,160,50,20,10,1,1,2"]
    # as a new track; a later decision on one of its flags takes that frame back
    _, lines = export(root, tmp_path / "new", flags,
                      decisions(("extend", {"flags": [0, 1]}, 0), ("reject", {}, 1)))
    assert track_lines(lines, 4) == ["9,4,150,50,20,10,1,1,2"]


def test_a_flag_decided_by_a_later_track_edit_is_not_applied_again(root, flags, tmp_path):
    result, lines = export(root, tmp_path / "out", flags,
                           decisions(("accept", {}, 2), ("merge", {"id": 1, "other": 3}, 2)))
    assert [entry["action"] for entry in result.refinements[SEQ].applied] == ["merge"]
    assert track_lines(lines, 3) == []
    assert [line.split(",")[0] for line in track_lines(lines, 1)] == ["1", "2", "3", "4", "5"]


def journal_for(root: Path, flags: pd.DataFrame, tmp_path: Path) -> tuple[Journal, Path]:
    flags_path, _ = write_flags(flags, tmp_path / "scan")
    return Journal.open_for(tmp_path / "review.db", flags_path=flags_path,
                            dataset_root=root), flags_path


def test_undo_of_a_track_edit_undoes_all_its_frames(root, flags, tmp_path):
    journal, _ = journal_for(root, flags, tmp_path)
    with journal:
        kept = journal.record("split", reviewer="ann", sequence=SEQ, payload={"id": 1, "frame": 3})
        merge = journal.record("merge", reviewer="ann", sequence=SEQ, flag_id=2,
                               payload={"id": 1, "other": 2})
        assert journal.flag_status() == {2: "merge"}
        journal.record("undo", reviewer="ann", sequence=SEQ, payload={"decision_id": merge})
        assert journal.flag_status() == {}
        assert journal.effective_decisions()["decision_id"].tolist() == [kept]
    export_from_journal(root, tmp_path / "review.db", tmp_path / "out")
    lines = (tmp_path / "out" / "GT" / f"{SEQ}_gt_whole.txt").read_text().splitlines()
    assert track_lines(lines, 2) == [whole_line(*r) for r in TRACKS if r[1] == 2]
    assert [line.split(",")[0] for line in track_lines(lines, 4)] == ["3", "4", "5"]
    provenance = json.loads((tmp_path / "out" / "PROVENANCE.json").read_text())
    assert provenance["track_edits"]["counts"] == {"split": 1}


def test_track_edits_decide_flags_and_later_flag_decisions_win(root, flags, tmp_path):
    journal, _ = journal_for(root, flags, tmp_path)
    with journal:
        extend = journal.record("extend", reviewer="ann", sequence=SEQ, flag_id=0,
                                payload={"id": 2, "flags": [1, 0]})
        assert journal.flag_status() == {0: "extend", 1: "extend"}
        reject = journal.record("reject", reviewer="bo", sequence=SEQ, flag_id=1)
        assert journal.flag_status() == {0: "extend", 1: "reject"}
        assert journal.effective_decisions()["decision_id"].tolist() == [extend, reject]
        payload = journal.history()["payload"].iloc[0]
        assert payload == {"id": 2, "flags": [0, 1]}
        for action, bad, message in (
                ("merge", {"id": 1, "other": 1}, "into itself"),
                ("keyframes", {"id": 1, "keyframes": []}, "non-empty list"),
                ("keyframes", {"id": 1, "keyframes": [
                    {"frame": 3, "left": 0, "top": 0, "width": 1, "height": 1},
                    {"frame": 3, "left": 0, "top": 0, "width": 1, "height": 1}]}, "increase"),
                ("split", {"id": 1}, "lacks frame"),
                ("delete_range", {"id": 1, "first": 5, "last": 4}, "before first"),
                ("reid", {"id": 1, "new_id": 0}, "new_id must be an integer >= 1")):
            with pytest.raises(JournalError, match=message):
                journal.record(action, reviewer="ann", sequence=SEQ, payload=bad)


# The schema-1 DDL exactly as uavdt-refine wrote it before track edits (journal.py, _SCHEMA).
SCHEMA_V1 = """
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
CREATE VIEW IF NOT EXISTS current_state AS
    SELECT decision_id, flag_id, sequence, action, payload, reviewer, decided_at
    FROM live_decisions l
    WHERE l.action IN ('add', 'delete', 'modify')
       OR l.decision_id = (SELECT max(o.decision_id) FROM live_decisions o
                           WHERE o.flag_id = l.flag_id
                             AND o.action IN ('accept', 'reject', 'edit'))
    ORDER BY decision_id;
"""


def test_a_schema_1_journal_is_migrated_and_reads_the_same(root, flags, tmp_path):
    from uavdt_refine.checksums import file_sha256, gt_digest

    flags_path, _ = write_flags(flags, tmp_path / "scan")
    path = tmp_path / "old.db"
    connection = sqlite3.connect(path, isolation_level=None)
    connection.execute("PRAGMA journal_mode = WAL")
    connection.executescript(SCHEMA_V1)
    meta = {"schema": "1", "flags_path": str(flags_path), "flags_sha256": file_sha256(flags_path),
            "gt_sha256": gt_digest(root / GT_SUBDIR), "dataset_root": str(root),
            "created_at": "2026-01-01T00:00:00+00:00"}
    connection.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
    rows = [(0, "accept", "{}", None), (0, "reject", "{}", None), (2, "accept", "{}", None),
            (None, "add", json.dumps({"frame": 2, "height": 4, "left": 1, "top": 2,
                                      "width": 3}, sort_keys=True), None),
            (None, "note", json.dumps({"text": "blurry"}), None), (2, "undo",
                                                                   json.dumps({"decision_id": 3}),
                                                                   3)]
    for flag_id, action, payload, undoes in rows:
        connection.execute(
            "INSERT INTO decisions (flag_id, sequence, action, payload, reviewer, decided_at, "
            "undoes) VALUES (?, ?, ?, ?, 'ann', '2026-01-01T00:00:00+00:00', ?)",
            (flag_id, SEQ, action, payload, undoes))
    before = connection.execute("SELECT * FROM current_state").fetchall()
    history_before = connection.execute("SELECT * FROM decisions").fetchall()
    connection.close()
    assert [row[0] for row in before] == [2, 4]

    with Journal.open_for(path, flags_path=flags_path, dataset_root=root) as journal:
        assert journal.meta()["schema"] == SCHEMA_VERSION
        effective = journal.effective_decisions()
        assert effective["decision_id"].tolist() == [row[0] for row in before]
        assert effective["action"].tolist() == [row[3] for row in before]
        assert journal.flag_status() == {0: "reject"}
        assert len(journal.history()) == len(history_before)
        journal.record("merge", reviewer="ann", sequence=SEQ, payload={"id": 1, "other": 2})
    connection = sqlite3.connect(path)
    assert connection.execute("SELECT * FROM decisions").fetchall()[:6] == history_before
    connection.close()
    with Journal.open_for(path, flags_path=flags_path, dataset_root=root) as journal:
        assert journal.effective_decisions()["action"].tolist() == ["reject", "add", "merge"]


def test_a_journal_from_a_newer_version_is_refused(root, flags, tmp_path):
    journal, flags_path = journal_for(root, flags, tmp_path)
    journal.close()
    connection = sqlite3.connect(tmp_path / "review.db", isolation_level=None)
    newer = SCHEMA_VERSION + 1
    connection.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (str(newer),))
    connection.close()
    with pytest.raises(JournalError, match=f"journal schema {newer}, this version reads schema "
                                           f"{SCHEMA_VERSION}"):
        Journal.open_for(tmp_path / "review.db", flags_path=flags_path, dataset_root=root)


def test_a_track_edit_decides_the_flags_it_names(root, flags, tmp_path):
    journal, _ = journal_for(root, flags, tmp_path)
    with journal:
        journal.record("delete_range", reviewer="ann", sequence=SEQ, flag_id=2,
                       payload={"id": 3, "first": 1, "last": 3, "flags": [2, 1]})
        assert journal.flag_status() == {1: "delete_range", 2: "delete_range"}
        with pytest.raises(JournalError, match="flags must be a non-empty list"):
            journal.record("merge", reviewer="ann", sequence=SEQ,
                           payload={"id": 1, "other": 2, "flags": []})
