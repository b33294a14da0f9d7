"""The UAVDT formats read and write back byte for byte."""

from __future__ import annotations

import pandas as pd
import pytest

from uavdt_refine.formats import (
    format_gt,
    gt_kind_of,
    read_detections,
    read_gt,
    sort_gt,
    write_gt,
)


def test_fixture_files_round_trip_exactly(fixture_gt_dir):
    for path in sorted(fixture_gt_dir.glob("*.txt")):
        table = read_gt(path)
        assert format_gt(table, gt_kind_of(path)) == path.read_text()


@pytest.mark.realdata
def test_all_150_real_files_round_trip_exactly(shared_gt_dir):
    paths = sorted(shared_gt_dir.glob("*.txt"))
    assert len(paths) == 150
    for path in paths:
        assert format_gt(read_gt(path), gt_kind_of(path)) == path.read_text(), path.name


def test_tables_have_fixed_dtypes(fixture_gt_dir):
    whole = read_gt(fixture_gt_dir / "M0208_gt_whole.txt")
    assert list(whole.columns) == [
        "frame",
        "id",
        "left",
        "top",
        "width",
        "height",
        "out_of_view",
        "occlusion",
        "category",
    ]
    assert str(whole["frame"].dtype) == "int32" and str(whole["left"].dtype) == "float64"
    assert str(whole["category"].dtype) == "int16"


def test_float_values_read_and_integral_ones_write_in_integer_style(tmp_path):
    path = tmp_path / "X_gt.txt"
    path.write_text("1,3,760.0,20.5,10.0,12,1,1,-1\n2,3,761.0,21.0,10.0,12.0,1,1,-1\n")
    table = read_gt(path)
    assert table["left"].tolist() == [760.0, 761.0]
    assert format_gt(table, "gt") == "1,3,760,20.5,10,12,1,1,-1\n2,3,761,21,10,12,1,1,-1\n"


def test_write_is_atomic_and_sorted_order_matches_originals(tmp_path, fixture_gt_dir):
    table = read_gt(fixture_gt_dir / "M0208_gt.txt")
    shuffled = table.sample(frac=1.0, random_state=0)
    out = tmp_path / "M0208_gt.txt"
    write_gt(sort_gt(shuffled), out)
    assert out.read_text() == (fixture_gt_dir / "M0208_gt.txt").read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["M0208_gt.txt"]


def test_empty_ignore_file_round_trips(tmp_path):
    path = tmp_path / "X_gt_ignore.txt"
    path.write_text("")
    table = read_gt(path)
    assert len(table) == 0 and format_gt(table, "ignore") == ""


def test_detections_in_uavdt_and_motchallenge_forms(tmp_path):
    uavdt = tmp_path / "M0101.txt"
    uavdt.write_text("1,-1,10.5,20,30,40,0.91,2,-1\n2,-1,11,21,30,40,0.3,1,-1\n")
    mot = tmp_path / "det.txt"
    mot.write_text("1,-1,10.5,20,30,40,0.91,-1,-1,-1\n")
    short = tmp_path / "short.txt"
    short.write_text("3,-1,1,2,3,4,0.5\n")
    table = read_detections(uavdt)
    assert table["category"].tolist() == [2, 1]
    assert table["score"].tolist() == [0.91, 0.3]
    assert read_detections(mot)["category"].tolist() == [-1]
    assert read_detections(short)["frame"].tolist() == [3]


def test_scan_and_tracker_read_detections_alike(tmp_path):
    """``uavdt-refine scan`` and ``sftrack track`` parse a file the same way; the scan only reads
    a class that is not a UAVDT category (here COCO-style 0 and 7) as unknown."""
    from sftrack.results import read_detection_file

    path = tmp_path / "mixed.txt"
    path.write_text("1,-1,10,20,30,40,0.9,3,-1\n1,-1,50,20,30,40,0.8,7,-1\n"
                    "2,-1,10,21,30,40,0.7,0,-1\n2,-1,50,21,30,40,0.6,-1,-1\n")
    scan, tracker = read_detections(path), read_detection_file(path)
    pd.testing.assert_frame_equal(scan.drop(columns="category"),
                                  tracker.drop(columns="category"))
    assert tracker["category"].tolist() == [3, 7, 0, -1]
    assert scan["category"].tolist() == [3, -1, -1, -1]
    assert scan["category"].dtype == tracker["category"].dtype
