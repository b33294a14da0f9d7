"""Malformed files fail with file:line: what (value); data problems are reported, not raised."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from sftrack.io import InputError
from uavdt_refine.cli import app
from uavdt_refine.formats import (
    Attributes,
    find_data_problems,
    format_attributes,
    read_attributes,
    read_detections,
    read_gt,
)

GOOD = "1,1,10,20,30,40,1,1,-1\n"


@pytest.mark.parametrize(
    ("second_line", "message", "value"),
    [
        ("2,1,10,20,30,40,1,1\n", "expected 9 columns", "2,1,10,20,30,40,1,1"),
        ("2,1,10,20,30,40,1,1,-1,7\n", "expected 9 columns", "2,1,10,20,30,40,1,1,-1,7"),
        ("2,1,ten,20,30,40,1,1,-1\n", "not a number", "ten"),
        ("2,1,10,20,-30,40,1,1,-1\n", "negative width", -30),
        ("2,1,10,20,30,-4.5,1,1,-1\n", "negative height", -4.5),
        ("0,1,10,20,30,40,1,1,-1\n", "frame must be an integer >= 1", 0),
        ("2.5,1,10,20,30,40,1,1,-1\n", "frame must be an integer", 2.5),
        ("\n", "empty line", ""),
        ("2,1,nan,20,30,40,1,1,-1\n", "not a finite number", "nan"),
    ],
)
def test_malformed_gt_line_names_file_line_and_value(tmp_path, second_line, message, value):
    path = tmp_path / "M0101_gt.txt"
    path.write_text(GOOD + second_line + GOOD)
    with pytest.raises(InputError) as caught:
        read_gt(path)
    error = caught.value
    assert error.line == 2
    assert message in error.message
    assert error.value == value
    assert str(error).startswith(f"{path}:2: ")


def test_malformed_detection_line(tmp_path):
    path = tmp_path / "M0101.txt"
    path.write_text("1,-1,1,2,3,4,0.9\n2,-1,1,2,3,4\n")
    with pytest.raises(InputError, match=r"M0101.txt:2: expected 7 columns like line 1, found 6"):
        read_detections(path)


def test_check_command_exits_2_with_the_location(tmp_path):
    gt = tmp_path / "GT"
    gt.mkdir()
    (gt / "M0101_gt.txt").write_text(GOOD + "2,1,10,20,30,40,1,x,-1\n")
    result = CliRunner().invoke(app, ["check", str(tmp_path)])
    assert result.exit_code == 2
    assert f"{gt / 'M0101_gt.txt'}:2: not a number ('x')" in result.output


def test_duplicates_and_far_outside_boxes_are_data_problems(tmp_path):
    (tmp_path / "GT").mkdir()
    (tmp_path / "GT" / "M0101_gt.txt").write_text(GOOD)
    path = tmp_path / "GT" / "M0101_gt_whole.txt"
    path.write_text(
        "1,1,10,20,30,40,1,1,1\n"
        "1,1,12,20,30,40,1,1,1\n"  # duplicate (frame, id)
        "2,1,1010,500,100,100,1,1,1\n"  # mostly outside 1024x540
        "3,1,10,20,0,40,1,1,1\n"  # zero width
    )
    problems = find_data_problems(read_gt(path), path)
    assert problems["line"].tolist() == [2, 3, 4]
    assert problems["problem"].tolist() == [
        "duplicate (frame, id)",
        "box mostly outside the image",
        "zero-size box",
    ]
    result = CliRunner().invoke(app, ["check", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "3 data problems" in result.output


def test_attributes_round_trip_and_wrong_shapes_are_rejected(tmp_path):
    good = tmp_path / "M0101_attr.txt"
    good.write_text("1,0,0,0,1,0,0,0,1,0\n")
    attributes = read_attributes(good)
    assert attributes.as_dict()["daylight"] and attributes.as_dict()["bird_view"]
    assert format_attributes(attributes) == good.read_text()
    tabbed = tmp_path / "tab_attr.txt"
    tabbed.write_text("1\t0\t0\t0\t1\t0\t0\t0\t1\t0\n")
    assert format_attributes(read_attributes(tabbed)) == tabbed.read_text()
    for text, message in [
        ("1,0,0,0,1,0,0,0,1\n", "expected 10 flags"),
        ("1,0,0,0,1,0,0,0,1,2\n", "must be 0 or 1"),
        ("1,0,0,0,1,0,0,0,1,0\n0,0,0,0,0,0,0,0,0,0\n", "expected one line"),
        ("", "expected one line"),
    ]:
        bad = tmp_path / "bad_attr.txt"
        bad.write_text(text)
        with pytest.raises(InputError, match=message):
            read_attributes(bad)
    with pytest.raises(ValueError):
        Attributes((1, 0))
