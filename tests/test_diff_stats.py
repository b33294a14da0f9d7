"""Diff statistics: boxes matched per frame by IoU (never by id), counted exactly."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.diff import (
    STATISTICS,
    DatasetDiff,
    diff_gt_dirs,
    diff_tables,
    format_diff_markdown,
    format_diff_text,
)
from uavdt_refine.formats import read_gt, sort_gt, write_gt

TEST_SEQUENCES = ("M0203 M0205 M0208 M0209 M0403 M0601 M0602 M0606 M0701 M0801 M0802 M1001 "
                  "M1004 M1007 M1009 M1101 M1301 M1302 M1303 M1401").split()


def gt_table(rows: list[tuple]) -> pd.DataFrame:
    """A 'gt' table from (frame, id, left, top, width, height) tuples."""
    values = np.array(rows, dtype=np.float64).reshape(-1, 6)
    return pd.DataFrame({
        "frame": values[:, 0].astype(np.int32), "id": values[:, 1].astype(np.int32),
        "left": values[:, 2], "top": values[:, 3], "width": values[:, 4], "height": values[:, 5],
        "flag": np.ones(len(values), np.int16), "flag2": np.ones(len(values), np.int16),
        "flag3": -np.ones(len(values), np.int16),
    })


BASE = [(1, 1, 10, 10, 20, 20), (1, 2, 100, 100, 20, 20), (2, 1, 12, 10, 20, 20),
        (2, 2, 100, 102, 20, 20), (3, 1, 14, 10, 20, 20)]


def test_identical_tables_give_all_zero_changes():
    result = diff_tables(gt_table(BASE), gt_table(BASE), "S")
    assert (result.boxes_added, result.boxes_removed, result.boxes_moved,
            result.frames_touched) == (0, 0, 0, 0)
    assert (result.boxes_before, result.boxes_after) == (5, 5)
    assert (result.tracks_before, result.tracks_after) == (2, 2)
    assert not result.changed


def test_renumbered_ids_are_not_changes():
    renumbered = [(f, {1: 7, 2: 3}[i], *box) for f, i, *box in BASE]
    result = diff_tables(gt_table(BASE), gt_table(renumbered))
    assert (result.boxes_added, result.boxes_removed, result.boxes_moved) == (0, 0, 0)
    assert result.frames_touched == 0


def test_added_removed_and_moved_boxes_are_counted_and_frames_touched():
    refined = list(BASE)
    refined.remove((2, 2, 100, 102, 20, 20))                 # removed in frame 2
    refined[0] = (1, 1, 11, 10, 20, 20)                      # moved in frame 1 (IoU 0.9)
    refined.append((5, 9, 300, 300, 10, 10))                 # added in frame 5 (new track)
    refined.append((3, 2, 100, 104, 20, 20))                 # added in frame 3 (same track)
    result = diff_tables(gt_table(BASE), gt_table(refined))
    assert result.boxes_removed == 1
    assert result.boxes_moved == 1
    assert result.boxes_added == 2
    assert result.frames_touched == 4                        # frames 1, 2, 3, 5
    assert (result.tracks_before, result.tracks_after) == (2, 3)


def test_a_box_moved_beyond_the_iou_threshold_within_its_track_is_moved():
    refined = list(BASE)
    refined[0] = (1, 1, 25, 10, 20, 20)                      # IoU 5/35 with the original
    result = diff_tables(gt_table(BASE), gt_table(refined))
    assert (result.boxes_added, result.boxes_removed, result.boxes_moved) == (0, 0, 1)
    assert result.frames_touched == 1


def test_far_moves_pair_through_renumbered_track_correspondence_only():
    # Track 1 is renumbered 7 and its frame-1 box moved far; track 2's frame-1 box is replaced
    # by a far box of a brand-new track 9: that one stays removed + added.
    refined = [(f, {1: 7, 2: 3}[i], *box) for f, i, *box in BASE]
    refined[0] = (1, 7, 25, 10, 20, 20)
    refined[1] = (1, 9, 200, 200, 20, 20)
    result = diff_tables(gt_table(BASE), gt_table(refined))
    assert (result.boxes_added, result.boxes_removed, result.boxes_moved) == (1, 1, 1)


def test_a_far_box_of_a_track_with_no_matched_box_is_removed_and_added():
    original = [(1, 1, 10, 10, 20, 20)]
    refined = [(1, 1, 25, 10, 20, 20)]
    result = diff_tables(gt_table(original), gt_table(refined))
    assert (result.boxes_added, result.boxes_removed, result.boxes_moved) == (1, 1, 0)
    loose = diff_tables(gt_table(original), gt_table(refined), iou_threshold=0.1)
    assert (loose.boxes_added, loose.boxes_removed, loose.boxes_moved) == (0, 0, 1)


def test_identical_duplicate_and_zero_area_boxes_pair_once_each():
    original = [(1, 1, 5, 5, 0, 0), (1, 2, 50, 50, 10, 10), (1, 3, 50, 50, 10, 10)]
    refined = [(1, 4, 5, 5, 0, 0), (1, 5, 50, 50, 10, 10)]
    result = diff_tables(gt_table(original), gt_table(refined))
    assert (result.boxes_added, result.boxes_removed, result.boxes_moved) == (0, 1, 0)


def test_empty_tables():
    empty = gt_table([])
    assert diff_tables(empty, empty).statistics() == dict.fromkeys(STATISTICS, 0)
    grown = diff_tables(empty, gt_table(BASE))
    assert (grown.boxes_added, grown.tracks_after, grown.frames_touched) == (5, 2, 3)


def write_dir(folder: Path, tables: dict[str, pd.DataFrame]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, table in tables.items():
        write_gt(table, folder / f"{name}_gt.txt")
    return folder


def test_json_has_exactly_the_documented_keys_and_totals(tmp_path):
    moved = list(BASE)
    moved[1] = (1, 2, 101, 100, 20, 20)
    original = write_dir(tmp_path / "a", {"S1": gt_table(BASE), "S2": gt_table(BASE)})
    refined = write_dir(tmp_path / "b", {"S1": gt_table(BASE), "S2": gt_table(moved)})
    result = diff_gt_dirs(original, refined)
    data = json.loads(result.to_json())
    assert set(data) == {*STATISTICS, "sequences_changed", "per_sequence"}
    assert set(data["per_sequence"]) == {"S1", "S2"}
    assert set(data["per_sequence"]["S2"]) == set(STATISTICS)
    assert data["boxes_moved"] == 1 and data["boxes_before"] == 10
    assert data["tracks_before"] == 4            # ids counted per sequence, then summed
    assert data["sequences_changed"] == ["S2"]
    assert DatasetDiff.from_dict(data).to_dict() == data


def test_human_output_uses_the_refinement_summary_style(tmp_path):
    grown = [*BASE, (4, 3, 200, 200, 10, 10), (5, 3, 201, 200, 10, 10)]
    original = write_dir(tmp_path / "a", {"S1": gt_table(BASE)})
    refined = write_dir(tmp_path / "b", {"S1": gt_table(grown)})
    text = format_diff_text(diff_gt_dirs(original, refined))
    assert "total: refined 2 frames, +2 annotations, 5 -> 7 objects, +1 tracks" in text
    assert "SEQ_gt.txt" in text and "1 changed" in text
    markdown = format_diff_markdown(diff_gt_dirs(original, refined))
    assert "| S1 | 5 | 7 | 2 | 0 | 0 | 2 | 3 | 2 |" in markdown


def test_a_sequence_on_one_side_only_counts_as_added(tmp_path):
    original = write_dir(tmp_path / "a", {"S1": gt_table(BASE)})
    refined = write_dir(tmp_path / "b", {"S1": gt_table(BASE), "S2": gt_table(BASE[:2])})
    result = diff_gt_dirs(original, refined).to_dict()
    assert result["per_sequence"]["S2"]["boxes_added"] == 2
    assert result["sequences_changed"] == ["S2"]


def test_whole_kind_compares_the_whole_files(tmp_path, fixture_gt_dir):
    copy = tmp_path / "GT"
    shutil.copytree(fixture_gt_dir, copy)
    whole = read_gt(copy / "M0208_gt_whole.txt")
    write_gt(whole.iloc[1:], copy / "M0208_gt_whole.txt")
    assert diff_gt_dirs(fixture_gt_dir, copy, kind="gt").total().boxes_removed == 0
    assert diff_gt_dirs(fixture_gt_dir, copy, kind="whole").total().boxes_removed == 1
    with pytest.raises(ValueError, match="compares"):
        diff_gt_dirs(fixture_gt_dir, copy, kind="ignore")


def test_cli_diff_prints_text_and_json(tmp_path, fixture_gt_dir):
    copy = tmp_path / "GT"
    shutil.copytree(fixture_gt_dir, copy)
    runner = CliRunner()
    text = runner.invoke(app, ["diff", str(fixture_gt_dir), str(copy)])
    assert text.exit_code == 0, text.output
    assert "total: refined 0 frames, +0 annotations, 784 -> 784 objects, +0 tracks" in text.output
    as_json = runner.invoke(app, ["diff", str(fixture_gt_dir), str(copy), "--json"])
    assert as_json.exit_code == 0
    assert json.loads(as_json.output)["boxes_before"] == 784
    missing = runner.invoke(app, ["diff", str(fixture_gt_dir), str(tmp_path / "nowhere")])
    assert missing.exit_code == 2 and "no such folder" in missing.output


# --- real data: the 20 test sequences with known edits -------------------------------------


def _with_known_edits(source: Path, target: Path, rng: np.random.Generator) -> dict:
    """Copy the 20 test sequences' SEQ_gt.txt files and edit five of them; return the expected
    totals of the changes."""
    target.mkdir()
    for name in TEST_SEQUENCES:
        shutil.copyfile(source / f"{name}_gt.txt", target / f"{name}_gt.txt")

    def load(name: str) -> pd.DataFrame:
        return read_gt(target / f"{name}_gt.txt")

    touched: dict[str, set[int]] = {}
    # M0601: 25 boxes appended to an existing track after its last frame (no new track).
    table = load("M0601")
    track = table[table["id"] == table["id"].iloc[0]]
    last = track.iloc[-1]
    frames = np.arange(last["frame"] + 1, last["frame"] + 26)
    extra = pd.DataFrame({**{c: np.repeat(last[c], 25) for c in table.columns}, "frame": frames})
    write_gt(sort_gt(pd.concat([table, extra.astype(table.dtypes)], ignore_index=True)),
             target / "M0601_gt.txt")
    touched["M0601"] = set(frames.tolist())
    # M0701: 30 boxes removed.
    table = load("M0701")
    drop = rng.choice(len(table), 30, replace=False)
    touched["M0701"] = set(table["frame"].iloc[drop].tolist())
    write_gt(table.drop(table.index[drop]), target / "M0701_gt.txt")
    # M0802: 20 boxes (one per frame, at least 10 px wide) moved 2 px right.
    table = load("M0802")
    wide = table[table["width"] >= 10].drop_duplicates("frame")
    moved = wide.sample(20, random_state=1).index
    table.loc[moved, "left"] += 2
    touched["M0802"] = set(table.loc[moved, "frame"].tolist())
    write_gt(table, target / "M0802_gt.txt")
    # M1007: every id renumbered (no box change).
    table = load("M1007")
    ids = np.unique(table["id"])
    mapping = dict(zip(ids, rng.permutation(ids) + 1000, strict=True))
    table["id"] = table["id"].map(mapping).astype(np.int32)
    write_gt(sort_gt(table), target / "M1007_gt.txt")
    # M1303: one new track of 40 boxes.
    table = load("M1303")
    new = pd.DataFrame({"frame": np.arange(1, 41), "id": int(table["id"].max()) + 1,
                        "left": 3.0 + np.arange(40), "top": 3.0, "width": 7.0, "height": 5.0,
                        "flag": 1, "flag2": 1, "flag3": -1}).astype(table.dtypes)
    write_gt(sort_gt(pd.concat([table, new], ignore_index=True)), target / "M1303_gt.txt")
    touched["M1303"] = set(range(1, 41))
    return {
        "boxes_added": 25 + 40, "boxes_removed": 30, "boxes_moved": 20, "tracks_difference": 1,
        "frames_touched": sum(len(frames) for frames in touched.values()),
        "sequences_changed": sorted(touched),
        "per_sequence_frames": {name: len(frames) for name, frames in touched.items()},
    }


@pytest.mark.realdata
def test_real_test_sequences_with_known_edits_give_exactly_those_edits(shared_gt_dir, tmp_path):
    original = tmp_path / "original"
    original.mkdir()
    for name in TEST_SEQUENCES:
        shutil.copyfile(shared_gt_dir / f"{name}_gt.txt", original / f"{name}_gt.txt")
    expected = _with_known_edits(shared_gt_dir, tmp_path / "refined", np.random.default_rng(7))
    itself = diff_gt_dirs(original, original).total()
    assert itself.boxes_before == 340_906
    assert (itself.boxes_added, itself.boxes_removed, itself.boxes_moved,
            itself.frames_touched) == (0, 0, 0, 0)

    result = diff_gt_dirs(original, tmp_path / "refined")
    total = result.total()
    assert total.boxes_before == 340_906
    assert total.boxes_added == expected["boxes_added"]
    assert total.boxes_removed == expected["boxes_removed"]
    assert total.boxes_moved == expected["boxes_moved"]
    assert total.boxes_after == 340_906 + 65 - 30
    assert total.tracks_after - total.tracks_before == expected["tracks_difference"]
    assert total.frames_touched == expected["frames_touched"]
    assert result.sequences_changed == expected["sequences_changed"]
    per = {item.sequence: item for item in result.per_sequence}
    for name, frames in expected["per_sequence_frames"].items():
        assert per[name].frames_touched == frames
    assert (per["M0601"].boxes_added, per["M0701"].boxes_removed, per["M0802"].boxes_moved,
            per["M1303"].boxes_added) == (25, 30, 20, 40)
    assert per["M1007"].statistics()["boxes_moved"] == 0 and not per["M1007"].changed


def test_exact_pairing_is_one_to_one_and_maximal_on_random_duplicates():
    from collections import Counter

    from uavdt_refine.diff import _exact_pairs

    rng = np.random.default_rng(3)
    for _ in range(20):
        a = rng.integers(0, 3, size=(40, 5)).astype(np.float64)
        b = rng.integers(0, 3, size=(30, 5)).astype(np.float64)
        index_a, index_b = _exact_pairs(a[:, 0], a[:, 1:], b[:, 0], b[:, 1:])
        assert len(set(index_a)) == len(index_a) and len(set(index_b)) == len(index_b)
        assert (a[index_a] == b[index_b]).all()
        count_a, count_b = Counter(map(tuple, a)), Counter(map(tuple, b))
        assert len(index_a) == sum(min(n, count_b[key]) for key, n in count_a.items())
