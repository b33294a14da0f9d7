"""Export of ``excluded`` flags on the real M0208: the whole-file box enters SEQ_gt.txt under its
id in the gt row format, and only its out-of-view level changes in SEQ_gt_whole.txt."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.export import export_dataset, refine_sequence
from uavdt_refine.flags import normalise_flags, write_flags
from uavdt_refine.formats import empty_detections, read_gt
from uavdt_refine.journal import Journal
from uavdt_refine.rules.excluded import find_excluded

GT_SUBDIR = Path("UAV-benchmark-MOTD_v1.0/GT")
# The six M0208 boxes SEQ_gt.txt leaves out (out-of-view level 3), all in view: track 5 in
# frames 173-175 and track 8 in frames 42-44.
LEFT_OUT = {(173, 5), (174, 5), (175, 5), (42, 8), (43, 8), (44, 8)}


@pytest.fixture
def root(tmp_path, fixture_gt_dir) -> Path:
    root = tmp_path / "root"
    shutil.copytree(fixture_gt_dir, root / GT_SUBDIR)
    return root


@pytest.fixture
def flags(root) -> pd.DataFrame:
    gt_dir = root / GT_SUBDIR
    rows = find_excluded(read_gt(gt_dir / "M0208_gt.txt"), read_gt(gt_dir / "M0208_gt_whole.txt"),
                         empty_detections(), read_gt(gt_dir / "M0208_gt_ignore.txt"))
    # Scores by hand (there are no detections here): track 5 high, track 8 low.
    rows = rows.assign(sequence="M0208", score=rows["gt_id"].map({5: 0.9, 8: 0.2}))
    return normalise_flags(rows)


def lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_the_fixture_holds_the_left_out_boxes(flags):
    assert set(zip(flags["frame"], flags["gt_id"], strict=True)) == LEFT_OUT
    assert flags["group"].nunique() == 2


def check_export(root: Path, out: Path, accepted: set[tuple[int, int]]) -> None:
    source, refined = root / GT_SUBDIR, out / "GT"
    old_gt, new_gt = lines(source / "M0208_gt.txt"), lines(refined / "M0208_gt.txt")
    old_whole = lines(source / "M0208_gt_whole.txt")
    new_whole = lines(refined / "M0208_gt_whole.txt")
    # gt.txt gains exactly the accepted boxes, as whole-file rows in the gt format.
    expected = {",".join(line.split(",")[:6] + ["1", "1", "-1"]) for line in old_whole
                if tuple(int(v) for v in line.split(",")[:2]) in accepted}
    assert len(expected) == len(accepted)
    assert set(new_gt) - set(old_gt) == expected and not set(old_gt) - set(new_gt)
    assert len(new_gt) == len(old_gt) + len(accepted)
    assert sorted(new_gt, key=lambda t: (int(t.split(",")[1]), int(t.split(",")[0]))) == new_gt
    # The whole file: the same lines, only column 7 of the accepted rows changed (to 1).
    assert len(new_whole) == len(old_whole)
    changed = [(old, new) for old, new in zip(old_whole, new_whole, strict=True) if old != new]
    assert len(changed) == len(accepted)
    for old, new in changed:
        before, after = old.split(","), new.split(",")
        assert tuple(int(v) for v in before[:2]) in accepted
        assert before[:6] == after[:6] and before[7:] == after[7:]
        assert before[6] in ("2", "3") and after[6] == "1"
    # The other files are copied byte for byte.
    assert (source / "M0208_gt_ignore.txt").read_bytes() == \
        (refined / "M0208_gt_ignore.txt").read_bytes()
    diff = json.loads((out / "diff.json").read_text())
    assert diff["boxes_added"] == len(accepted) and diff["boxes_removed"] == 0
    assert diff["boxes_moved"] == 0


def test_accepting_excluded_flags_adds_the_boxes_to_gt_and_marks_them_in_view(root, flags,
                                                                              tmp_path):
    decisions = pd.DataFrame([{"decision_id": n, "flag_id": int(f), "action": "accept",
                               "sequence": "M0208", "reviewer": "ann", "payload": {},
                               "decided_at": "2026-01-01T00:00:00+00:00"}
                              for n, f in enumerate(flags["flag_id"], start=1)])
    result = export_dataset(root, tmp_path / "out", flags, decisions)
    check_export(root, tmp_path / "out", LEFT_OUT)
    provenance = json.loads((tmp_path / "out" / "PROVENANCE.json").read_text())
    assert provenance["sequences"]["M0208"]["applied"]["counts"] == {"accept excluded": 6}
    assert provenance["decisions_applied"] == 6 and provenance["decisions_skipped"] == 0
    assert "+6" in (tmp_path / "out" / "diff.md").read_text()
    assert result.refinements["M0208"].relation == "in_view"


def test_auto_accept_by_score_through_the_cli(root, flags, tmp_path):
    flags_path, _ = write_flags(flags, tmp_path / "scan")
    result = CliRunner().invoke(app, ["export", str(root), "--journal", str(tmp_path / "r.db"),
                                      "--flags", str(flags_path), "--out", str(tmp_path / "out"),
                                      "--auto-accept", "0.5"])
    assert result.exit_code == 0, result.output
    check_export(root, tmp_path / "out", {key for key in LEFT_OUT if key[1] == 5})
    with Journal.open_for(tmp_path / "r.db", flags_path=flags_path, dataset_root=root) as journal:
        assert len(journal.flag_status()) == 3


def test_edited_and_conflicting_excluded_flags(root, flags):
    gt_dir = root / GT_SUBDIR
    gt, whole = read_gt(gt_dir / "M0208_gt.txt"), read_gt(gt_dir / "M0208_gt_whole.txt")
    first = flags[flags["gt_id"] == 5].iloc[0]
    decisions = pd.DataFrame([
        {"decision_id": 1, "flag_id": int(first["flag_id"]), "action": "edit",
         "payload": {"left": 530.0, "top": 270.0, "width": 16.0, "height": 19.0}},
        # The same box again: it is in the evaluation file already, so skipped with the reason.
        {"decision_id": 2, "flag_id": int(first["flag_id"]), "action": "accept", "payload": {}},
    ]).assign(sequence="M0208", reviewer="ann", decided_at="2026-01-01T00:00:00+00:00")
    refined = refine_sequence("M0208", gt, whole, flags, decisions)
    assert len(refined.applied) == 1 and len(refined.skipped) == 1
    assert "already in the evaluation file" in refined.skipped[0]["reason"]
    key = (refined.gt["frame"] == first["frame"]) & (refined.gt["id"] == 5)
    assert refined.gt.loc[key, ["left", "top", "width", "height"]].values.tolist() == [
        [530.0, 270.0, 16.0, 19.0]]
    in_whole = refined.whole[(refined.whole["frame"] == first["frame"])
                             & (refined.whole["id"] == 5)]
    assert in_whole[["left", "out_of_view", "occlusion", "category"]].values.tolist() == [
        [530.0, 1, 1, 1]]
