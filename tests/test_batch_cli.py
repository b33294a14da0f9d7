"""`uavdt-refine journal import` and `uavdt-refine rank` on a real sample dataset and journal."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.flags import FLAG_COLUMNS, FLAG_DTYPES, read_flags, write_flags
from uavdt_refine.journal import Journal
from uavdt_refine.review.sample import write_review_sample


@pytest.fixture
def sample(tmp_path):
    return write_review_sample(tmp_path / "sample", frames=24, images=False, proposals=False)


def run(*args: object):
    return CliRunner().invoke(app, [str(a) for a in args])


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def import_args(sample, journal: Path, decisions: Path) -> list:
    return ["journal", "import", sample.root, "--flags", sample.flags_path, "--journal", journal,
            "--decisions", decisions]


def rank_args(sample, journal: Path, out: Path) -> list:
    return ["rank", sample.root, "--flags", sample.flags_path, "--journal", journal, "--out", out]


def test_import_creates_the_journal_as_the_app_binds_it_and_records_every_row(sample, tmp_path):
    flags = read_flags(sample.flags_path)
    first, second, third = (int(i) for i in flags["flag_id"].iloc[[0, 5, 30]])
    decisions = write_csv(tmp_path / "decisions.csv",
                          f"flag_id,action,reviewer,note\n{first},accept,ana,\n"
                          f"{second},reject,bo,a parked car\n{third},accept,ana,\n")
    journal_path = tmp_path / "review.db"
    result = run(*import_args(sample, journal_path, decisions))
    assert result.exit_code == 0, result.output
    assert "recorded 3 decisions and 1 notes in a new journal" in result.output
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        history = journal.history()
        assert journal.flag_status() == {first: "accept", second: "reject", third: "accept"}
    assert history["action"].tolist() == ["accept", "reject", "note", "accept"]
    assert history["reviewer"].tolist() == ["ana", "bo", "bo", "ana"]
    assert history.loc[2, "payload"] == {"text": "a parked car"}
    # a second import adds to it; the latest decision of a flag wins
    again = write_csv(tmp_path / "again.csv", f"flag_id,action,reviewer\n{first},reject,cy\n")
    assert run(*import_args(sample, journal_path, again)).exit_code == 0
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        assert journal.flag_status()[first] == "reject"


@pytest.mark.parametrize(("text", "message"), [
    ("flag_id,action,reviewer\n0,accept,ana\n999,accept,ana\n",
     r"decisions.csv:3: no flag with this flag_id in the flags file \(999\)"),
    ("flag_id,action,reviewer\n0,accept,ana\n1,maybe,ana\n",
     r"decisions.csv:3: unknown action; expected one of accept, reject \('maybe'\)"),
    ("flag_id,action,reviewer\nseven,accept,ana\n",
     r"decisions.csv:2: flag_id must be an integer \('seven'\)"),
    ("flag_id,action\n0,accept\n", r"decisions.csv:1: the header lacks the column\(s\) reviewer"),
    ("flag_id,action,reviewer,colour\n0,accept,ana,red\n",
     r"decisions.csv:1: unknown or repeated column\(s\) colour"),
    ("flag_id,action,reviewer\n0,accept,ana,extra\n",
     r"decisions.csv:2: 4 fields, the header has 3"),
    ('flag_id,action,reviewer\n0,accept,"ana\n', r"decisions.csv:\d: malformed CSV"),
    ("flag_id,action,reviewer\n0,accept,\n", r"decisions.csv:2: reviewer must be a name"),
    ("flag_id,action,reviewer\n0,accept,ana\n0,reject,ana\n",
     r"decisions.csv:3: flag 0 is decided twice in this file \(line 2 too\)"),
    ("", r"decisions.csv: empty file"),
])
def test_bad_decisions_are_refused_naming_line_and_value_and_nothing_is_written(
        sample, tmp_path, text, message):
    decisions = write_csv(tmp_path / "decisions.csv", text)
    journal_path = tmp_path / "review.db"
    result = run(*import_args(sample, journal_path, decisions))
    assert result.exit_code == 2
    assert re.search(message, result.output), result.output
    assert not journal_path.exists()


def test_a_journal_of_other_flags_or_another_gt_is_refused_and_left_as_it_was(sample, tmp_path):
    journal_path = tmp_path / "review.db"
    good = write_csv(tmp_path / "good.csv", "flag_id,action,reviewer\n0,accept,ana\n")
    assert run(*import_args(sample, journal_path, good)).exit_code == 0
    other_flags = read_flags(sample.flags_path)
    other_flags.loc[0, "top"] += 2.0  # another box: other flags (other scores would not be)
    other_path, _ = write_flags(other_flags, tmp_path / "other-scan")
    result = run("journal", "import", sample.root, "--flags", other_path, "--journal",
                 journal_path, "--decisions", good)
    assert result.exit_code == 2 and "made for other flags" in result.output
    other_root = tmp_path / "other-root"
    shutil.copytree(sample.root, other_root)
    gt_file = next((other_root / "UAV-benchmark-MOTD_v1.0" / "GT").glob("*_gt.txt"))
    gt_file.write_text(gt_file.read_text() + "\n")  # another checksum
    result = run("journal", "import", other_root, "--flags", sample.flags_path, "--journal",
                 journal_path, "--decisions", good)
    assert result.exit_code == 2 and "made for another dataset" in result.output
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        assert len(journal.history()) == 1


def test_rank_writes_the_flags_schema_with_prior_score_and_the_same_bytes_twice(sample, tmp_path):
    flags = read_flags(sample.flags_path)
    by_group = flags.groupby("group")["flag_id"].apply(list)
    rows = [f"{flag_id},{'reject' if group % 4 == 0 else 'accept'},ana"
            for group, ids in by_group.items() if group <= 6 for flag_id in ids]
    decisions = write_csv(tmp_path / "decisions.csv",
                          "flag_id,action,reviewer\n" + "\n".join(rows) + "\n")
    journal_path = tmp_path / "review.db"
    assert run(*import_args(sample, journal_path, decisions)).exit_code == 0
    first, second = tmp_path / "out" / "ranked.parquet", tmp_path / "again.parquet"
    result = run(*rank_args(sample, journal_path, first))
    assert result.exit_code == 0, result.output
    assert "model ridge-logit-offset-" in result.output
    assert "labels used: " in result.output and "top " in result.output
    assert run(*rank_args(sample, journal_path, second)).exit_code == 0
    assert first.read_bytes() == second.read_bytes()
    ranked = pd.read_parquet(first)
    assert list(ranked.columns) == [*FLAG_COLUMNS, "prior_score"]
    assert {name: str(ranked[name].dtype) for name in FLAG_COLUMNS if name != "sequence"} == {
        name: dtype for name, dtype in FLAG_DTYPES.items() if name != "sequence"}
    assert sorted(ranked["flag_id"]) == sorted(flags["flag_id"])
    assert (np.diff(ranked["score"].to_numpy()) <= 0).all()  # in the new queue order
    prior = flags.set_index("flag_id")["score"]
    np.testing.assert_array_equal(ranked["prior_score"], prior.loc[ranked["flag_id"]])
    decided = ranked["flag_id"].isin([int(row.split(",")[0]) for row in rows])
    np.testing.assert_array_equal(ranked.loc[decided, "score"],
                                  ranked.loc[decided, "prior_score"])
    assert not list(tmp_path.glob("out/.ranked.parquet.*"))


def test_rank_refuses_a_missing_journal_and_writing_over_the_flags(sample, tmp_path):
    result = run(*rank_args(sample, tmp_path / "none.db", tmp_path / "ranked.parquet"))
    assert result.exit_code == 2 and "journal not found" in result.output
    good = write_csv(tmp_path / "good.csv", "flag_id,action,reviewer\n0,accept,ana\n")
    assert run(*import_args(sample, tmp_path / "review.db", good)).exit_code == 0
    result = run(*rank_args(sample, tmp_path / "review.db", sample.flags_path))
    assert result.exit_code == 2 and "must not overwrite the flags file" in result.output
    result = run(*rank_args(sample, tmp_path / "review.db", sample.root / "ranked.parquet"))
    assert result.exit_code == 2 and "outside the source dataset" in result.output


def test_min_groups_decides_when_a_kind_moves(sample, tmp_path):
    """With one decided group, the default (5) keeps the scan's scores; --min-groups 1 moves
    the undecided flags of its kind. The option's default is the model's."""
    from uavdt_refine.ranking import RankConfig

    flags = read_flags(sample.flags_path)
    kind = flags["kind"].iloc[0]
    groups = flags.loc[flags["kind"] == kind, "group"].unique()[:1]
    rows = [f"{flag_id},reject,ana"
            for flag_id in flags.loc[flags["group"] == groups[0], "flag_id"]]
    decisions = write_csv(tmp_path / "decisions.csv",
                          "flag_id,action,reviewer\n" + "\n".join(rows) + "\n")
    journal_path = tmp_path / "review.db"
    assert run(*import_args(sample, journal_path, decisions)).exit_code == 0
    kept, moved = tmp_path / "kept.parquet", tmp_path / "moved.parquet"
    result = run(*rank_args(sample, journal_path, kept))
    assert result.exit_code == 0
    assert f"fewer than {RankConfig().min_groups} decided" in result.output
    result = run(*rank_args(sample, journal_path, moved), "--min-groups", 1)
    assert result.exit_code == 0 and "fewer than 1 decided" in result.output
    kept, moved = pd.read_parquet(kept), pd.read_parquet(moved)
    np.testing.assert_array_equal(kept["score"], kept["prior_score"])
    undecided = (moved["kind"] == kind) & ~moved["group"].isin(groups)
    assert (moved.loc[undecided, "score"] != moved.loc[undecided, "prior_score"]).any()
    assert "--min-groups" in run("rank", "--help").output


def decide_some(sample, tmp_path) -> Path:
    """A journal with decisions on the first groups (every fourth rejected), by import."""
    flags = read_flags(sample.flags_path)
    rows = [f"{flag_id},{'reject' if group % 4 == 0 else 'accept'},ana"
            for group, ids in flags.groupby("group")["flag_id"].apply(list).items()
            if group <= 6 for flag_id in ids]
    decisions = write_csv(tmp_path / "decisions.csv",
                          "flag_id,action,reviewer\n" + "\n".join(rows) + "\n")
    journal_path = tmp_path / "review.db"
    assert run(*import_args(sample, journal_path, decisions)).exit_code == 0
    return journal_path


def test_a_ranked_copy_opens_the_journal_of_its_flags_and_ranks_as_they_do(sample, tmp_path):
    journal_path = decide_some(sample, tmp_path)
    ranked_path = tmp_path / "ranked.parquet"
    assert run(*rank_args(sample, journal_path, ranked_path)).exit_code == 0
    assert ranked_path.read_bytes() != sample.flags_path.read_bytes()
    with Journal.open_for(journal_path, flags_path=ranked_path,
                          dataset_root=sample.root) as journal:
        status = journal.flag_status()
        assert journal.meta()["flags_path"] == str(sample.flags_path.resolve())
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        assert journal.flag_status() == status and status
    # ranking the ranked copy is ranking the scan's flags: the same bytes
    again = tmp_path / "again.parquet"
    result = run("rank", sample.root, "--flags", ranked_path, "--journal", journal_path,
                 "--out", again)
    assert result.exit_code == 0, result.output
    assert again.read_bytes() == ranked_path.read_bytes()
    # flags naming another box are other flags, whatever their file
    moved = pd.read_parquet(ranked_path)
    moved.loc[3, "left"] += 1.0
    moved_path = tmp_path / "moved.parquet"
    moved.to_parquet(moved_path, index=False)
    result = run("rank", sample.root, "--flags", moved_path, "--journal", journal_path,
                 "--out", tmp_path / "moved_ranked.parquet")
    assert result.exit_code == 2 and "the flags' ids or boxes differ" in result.output
    assert not (tmp_path / "moved_ranked.parquet").exists()


def as_schema_3(journal_path: Path) -> None:
    """Turn a journal into one as schema 3 wrote it: no flags identity, the old trigger."""
    import sqlite3

    connection = sqlite3.connect(journal_path, isolation_level=None)
    connection.execute("DELETE FROM meta WHERE key = 'flags_identity'")
    connection.execute("UPDATE meta SET value = '3' WHERE key = 'schema'")
    connection.execute("DROP TRIGGER rankings_only_pruned")
    connection.execute("CREATE TRIGGER rankings_no_update BEFORE UPDATE ON rankings "
                       "BEGIN SELECT RAISE(ABORT, 'the journal is append-only'); END")
    connection.close()


def test_a_schema_3_journal_opens_with_a_ranked_copy_while_its_flags_are_in_place(sample,
                                                                                 tmp_path):
    journal_path = decide_some(sample, tmp_path)
    ranked_path = tmp_path / "ranked.parquet"
    assert run(*rank_args(sample, journal_path, ranked_path)).exit_code == 0
    old = tmp_path / "old.db"
    shutil.copy(journal_path, old)
    as_schema_3(old)
    moved_away = tmp_path / "moved_away.db"
    shutil.copy(old, moved_away)
    with Journal.open_for(old, flags_path=ranked_path, dataset_root=sample.root) as journal:
        meta, status = journal.meta(), journal.flag_status()
        assert journal.record_ranking(pd.Series(0.5, index=sorted(read_flags(
            ranked_path)["flag_id"])), version="v", decision_id=journal.latest_decision_id(),
            labels=len(status), reviewer="ana") == 1
    assert meta["schema"] == 4 and len(meta["flags_identity"]) == 64 and status
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        assert journal.meta()["flags_identity"] == meta["flags_identity"]
    # the journal's own flags file gone: its identity cannot be known, the copy is refused
    shutil.move(sample.flags_path, tmp_path / "elsewhere.parquet")
    try:
        with pytest.raises(Exception, match="flags checksum differs"):
            Journal.open_for(moved_away, flags_path=ranked_path, dataset_root=sample.root)
    finally:
        shutil.move(tmp_path / "elsewhere.parquet", sample.flags_path)
