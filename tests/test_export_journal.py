"""`uavdt-refine export` with a real review journal: decisions, auto-accept, batch mode."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.export import auto_accept, export_from_journal, read_journal_meta
from uavdt_refine.flags import normalise_flags, write_flags
from uavdt_refine.formats import read_gt
from uavdt_refine.journal import Journal


@pytest.fixture
def root(tmp_path, fixture_gt_dir) -> Path:
    root = tmp_path / "root"
    shutil.copytree(fixture_gt_dir, root / "UAV-benchmark-MOTD_v1.0" / "GT")
    return root


@pytest.fixture
def flags_path(tmp_path) -> Path:
    """Three missing-box flags of M0208 (scores 0.9, 0.6, 0.3), one group each."""
    rows = [{"flag_id": i, "sequence": "M0208", "frame": 2 + i, "kind": "missing",
             "left": 700.0 + 40 * i, "top": 20.0, "width": 30.0, "height": 15.0, "gt_id": -1,
             "proposal_id": i, "group": i, "score": score, "category": 1, "evidence": "{}"}
            for i, score in enumerate((0.9, 0.6, 0.3))]
    parquet, _ = write_flags(normalise_flags(pd.DataFrame(rows)), tmp_path / "scan")
    return parquet


def run(*args: str):
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result


def whole_rows(out: Path) -> int:
    return len(read_gt(out / "GT" / "M0208_gt_whole.txt"))


def test_reviewed_journal_is_exported_with_its_provenance(root, flags_path, tmp_path):
    journal_path = tmp_path / "review.db"
    with Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root) as journal:
        journal.record("accept", reviewer="ann", sequence="M0208", flag_id=0)
        journal.record("reject", reviewer="bob", sequence="M0208", flag_id=1)
        undone = journal.record("accept", reviewer="bob", sequence="M0208", flag_id=2)
        journal.record("undo", reviewer="bob", sequence="M0208", payload={"decision_id": undone})
        journal.record("note", reviewer="ann", sequence="M0208", payload={"text": "checked"})
    base = len(read_gt(root / "UAV-benchmark-MOTD_v1.0/GT/M0208_gt_whole.txt"))
    result = run("export", root, "--journal", journal_path, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "applied 1 decisions to 1 sequences" in result.output
    assert "total: refined 1 frames, +1 annotations, 784 -> 785 objects, +1 tracks" in result.output
    assert str(tmp_path / "out" / "PROVENANCE.json") in result.output
    assert whole_rows(tmp_path / "out") == base + 1
    provenance = json.loads((tmp_path / "out" / "PROVENANCE.json").read_text())
    assert provenance["reviewers"] == {"ann": 1}
    assert provenance["journal"]["decisions_recorded"] == 5
    assert len(provenance["journal"]["digest"]) == 64
    assert provenance["flags"]["path"] == str(flags_path.resolve())
    assert provenance["auto_accept"] is None
    assert read_journal_meta(journal_path)["flags_path"] == str(flags_path.resolve())


def test_auto_accept_journals_every_undecided_flag_at_or_above_the_score(root, flags_path,
                                                                         tmp_path):
    journal_path = tmp_path / "review.db"
    with Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root) as journal:
        journal.record("reject", reviewer="ann", sequence="M0208", flag_id=0)
    result = run("export", root, "--journal", journal_path, "--out", tmp_path / "out",
                 "--auto-accept", "0.6")
    assert result.exit_code == 0, result.output
    assert "auto-accepted 1 flags with score >= 0.6" in result.output
    with Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root) as journal:
        history = journal.history()
        assert journal.flag_status() == {0: "reject", 1: "accept"}
    auto = history[history["reviewer"] == "auto-accept"]
    assert list(auto["flag_id"]) == [1] and list(auto["action"]) == ["accept"]
    assert auto["payload"].iloc[0] == {"auto_accept_score": 0.6}
    provenance = json.loads((tmp_path / "out" / "PROVENANCE.json").read_text())
    assert provenance["auto_accept"]["decisions_recorded"] == 1
    assert provenance["reviewers"] == {"auto-accept": 1}
    # A second batch run accepts nothing new: every flag >= 0.6 has a decision.
    with Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root) as journal:
        assert auto_accept(journal, pd.read_parquet(flags_path), 0.6) == []


def test_batch_mode_creates_the_journal_from_flags(root, flags_path, tmp_path):
    journal_path = tmp_path / "batch.db"
    result = run("export", root, "--journal", journal_path, "--flags", flags_path,
                 "--out", tmp_path / "out", "--auto-accept", "0")
    assert result.exit_code == 0, result.output
    assert journal_path.is_file()
    assert whole_rows(tmp_path / "out") == 790 + 3


def test_missing_journal_without_flags_is_a_clear_error(root, tmp_path):
    result = run("export", root, "--journal", tmp_path / "none.db", "--out", tmp_path / "out")
    assert result.exit_code == 2
    assert "journal not found; give --flags" in result.output
    assert not (tmp_path / "out").exists()


def test_journal_for_other_flags_is_refused_and_nothing_is_recorded(root, flags_path, tmp_path):
    journal_path = tmp_path / "review.db"
    Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root).close()
    table = pd.read_parquet(flags_path)
    table.loc[0, "left"] += 3.0  # another box (other scores alone would be the same flags)
    write_flags(table, flags_path.parent)
    result = run("export", root, "--journal", journal_path, "--out", tmp_path / "out",
                 "--auto-accept", "0.1")
    assert result.exit_code == 2
    assert "the flags' ids or boxes differ" in result.output
    assert not (tmp_path / "out").exists()


def test_existing_out_dir_is_refused_before_auto_accept_records_anything(root, flags_path,
                                                                         tmp_path):
    journal_path = tmp_path / "review.db"
    (tmp_path / "out").mkdir()
    with pytest.raises(ValueError, match="already exists"):
        export_from_journal(root, journal_path, tmp_path / "out", flags_path=flags_path,
                            auto_accept_score=0.1)
    assert not journal_path.exists()


def test_changed_ground_truth_is_refused(root, flags_path, tmp_path):
    journal_path = tmp_path / "review.db"
    Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root).close()
    gt = root / "UAV-benchmark-MOTD_v1.0/GT/M0208_gt.txt"
    lines = gt.read_text().splitlines(keepends=True)
    gt.write_text("".join(lines[1:]))
    result = run("export", root, "--journal", journal_path, "--out", tmp_path / "out")
    assert result.exit_code == 2 and "ground-truth checksum differs" in result.output
