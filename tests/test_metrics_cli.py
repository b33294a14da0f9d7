"""`sftrack eval`: file pairing, ignore regions, category filter, output formats, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from sftrack.cli import app
from sftrack.eval_files import pair_sequences, read_ground_truth, read_sequence
from sftrack.io import InputError, format_rows, read_numeric_rows
from sftrack.metrics import evaluate_sequence

runner = CliRunner()


def _results_from(gt_path, path, *, shift=0.0, drop_every=0, classes=None, extra=()):
    """Write a MOTChallenge result file derived from a GT file (boxes shifted, some dropped)."""
    gt = read_numeric_rows(gt_path, 6)
    rows = gt[:, :6].copy()
    rows[:, 2] += shift
    if drop_every:
        rows = rows[np.arange(len(rows)) % drop_every != 0]
    if extra:
        rows = np.vstack([rows, np.array(extra, dtype=float)])
    n = len(rows)
    category = np.ones(n) if classes is None else classes(rows)
    columns = [rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4], rows[:, 5],
               np.full(n, 0.9), category, np.full(n, -1.0), np.full(n, -1.0)]
    path.write_text(format_rows(columns))
    return path


@pytest.fixture
def gt_dir(tmp_path, fixture_gt_dir):
    folder = tmp_path / "gt"
    shutil.copytree(fixture_gt_dir, folder)
    return folder


def _ignored_box(gt_dir):
    """A prediction (frame, id, box) wholly inside an ignore region of M0208, far from any GT."""
    region = read_numeric_rows(gt_dir / "M0208_gt_ignore.txt", 6)[0]
    frame, left, top = region[0], region[2], region[3]
    return [frame, 9999, left + 2, top + 2, 10, 10]


def test_table_lists_the_paper_columns_per_sequence_and_combined(gt_dir, tmp_path):
    results = tmp_path / "res"
    results.mkdir()
    _results_from(gt_dir / "M0208_gt.txt", results / "M0208.txt", drop_every=10)
    result = runner.invoke(app, ["eval", "--gt", str(gt_dir), "--results", str(results)])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["Sequence", "MOTA", "IDF1", "IDs", "FP", "FN", "MT", "ML", "HOTA"]
    assert lines[1].split()[0] == "M0208" and lines[-1].split()[0] == "COMBINED"
    gt_boxes = len(read_numeric_rows(gt_dir / "M0208_gt.txt", 6))
    fn = int(lines[1].split()[5])
    assert fn == (gt_boxes + 9) // 10  # every 10th box dropped, nothing else wrong
    assert float(lines[1].split()[1]) == pytest.approx(100 * (1 - fn / gt_boxes), abs=0.05)


def test_json_equals_the_library_and_ignore_regions_apply_automatically(gt_dir, tmp_path):
    extra = [_ignored_box(gt_dir)]
    results = _results_from(gt_dir / "M0208_gt.txt", tmp_path / "M0208.txt", shift=1.0,
                            extra=extra)
    gt_file = gt_dir / "M0208_gt.txt"
    result = runner.invoke(app, ["eval", "--gt", str(gt_file), "--results", str(results),
                                 "--format", "json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.output)
    (sequence,) = document["sequences"]
    assert sequence["sequence"] == "M0208" and sequence["ignored_predictions"] == 1
    assert sequence["fp"] == 0
    gt, pred, ignore = read_sequence(pair_sequences(gt_file, results)[0])
    expected = evaluate_sequence(gt, pred, ignore)
    for key in ("mota", "idf1", "hota", "fp", "fn", "id_switches", "mt", "ml"):
        assert sequence[key] == pytest.approx(expected[key], rel=1e-12)
    assert document["combined"]["mota"] == pytest.approx(sequence["mota"])

    without = runner.invoke(app, ["eval", "--gt", str(gt_file), "--results", str(results),
                                  "--format", "json", "--ignore", "none"])
    assert json.loads(without.output)["combined"]["fp"] == 1


def test_category_filter_uses_the_whole_file_classes(gt_dir, tmp_path):
    whole = read_numeric_rows(gt_dir / "M0208_gt_whole.txt", 9)
    # M0208 is all cars; relabel one track as a truck in GT (whole file) and results alike.
    truck_id = whole[0, 1]
    whole[whole[:, 1] == truck_id, 8] = 2
    (gt_dir / "M0208_gt_whole.txt").write_text(format_rows(list(whole.T)))
    results = _results_from(gt_dir / "M0208_gt.txt", tmp_path / "M0208.txt",
                            classes=lambda rows: np.where(rows[:, 1] == truck_id, 2, 1))
    gt_table = read_ground_truth(gt_dir / "M0208_gt.txt", need_category=True)
    truck_boxes = int((gt_table["category"] == 2).sum())

    def combined(category):
        output = runner.invoke(app, ["eval", "--gt", str(gt_dir / "M0208_gt.txt"), "--results",
                                     str(results), "--format", "json", "--category", category])
        assert output.exit_code == 0, output.output
        return json.loads(output.output)["combined"]

    assert combined("truck")["gt_boxes"] == truck_boxes and combined("truck")["gt_tracks"] == 1
    assert combined("car")["gt_boxes"] == len(gt_table) - truck_boxes
    assert combined("all")["gt_boxes"] == len(gt_table)
    assert combined("bus")["gt_boxes"] == 0


def test_csv_has_every_metric_and_output_file_is_written(gt_dir, tmp_path):
    results = _results_from(gt_dir / "M0208_gt.txt", tmp_path / "M0208.txt")
    out = tmp_path / "report" / "metrics.csv"
    result = runner.invoke(app, ["eval", "--gt", str(gt_dir / "M0208_gt.txt"), "--results",
                                 str(results), "--format", "csv", "--output", str(out),
                                 "--no-hota"])
    assert result.exit_code == 0 and result.output == ""
    table = pd.read_csv(out)
    assert list(table["sequence"]) == ["M0208", "COMBINED"]
    assert {"mota", "idf1", "motp", "fragmentations", "hota"} <= set(table.columns)
    assert table["mota"].iloc[0] == 1.0 and table["hota"].isna().all()


def _error(args):
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    return result.output


def test_bad_result_line_is_reported_with_file_and_line(gt_dir, tmp_path):
    results = _results_from(gt_dir / "M0208_gt.txt", tmp_path / "M0208.txt")
    lines = results.read_text().splitlines()
    lines[4] = lines[4].replace(",", ",x", 1)
    results.write_text("\n".join(lines) + "\n")
    message = _error(["eval", "--gt", str(gt_dir / "M0208_gt.txt"), "--results", str(results)])
    assert f"{results}:5: not a number" in message


def test_duplicate_id_in_a_frame_is_reported_with_its_line(gt_dir, tmp_path):
    results = _results_from(gt_dir / "M0208_gt.txt", tmp_path / "M0208.txt")
    lines = results.read_text().splitlines()
    results.write_text("\n".join([*lines, lines[0]]) + "\n")
    message = _error(["eval", "--gt", str(gt_dir / "M0208_gt.txt"), "--results", str(results)])
    assert f"{results}:{len(lines) + 1}: id appears twice in one frame" in message


def test_missing_results_and_unknown_classes_are_errors(gt_dir, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no results" in _error(["eval", "--gt", str(gt_dir), "--results", str(empty)])
    results = _results_from(gt_dir / "M0208_gt.txt", tmp_path / "M0208.txt",
                            classes=lambda rows: np.full(len(rows), -1.0))
    message = _error(["eval", "--gt", str(gt_dir / "M0208_gt.txt"), "--results", str(results),
                      "--category", "car"])
    assert "unknown category" in message
    assert "--format" in _error(["eval", "--gt", str(gt_dir), "--results", str(results),
                                 "--format", "xml"])


def test_pairing_accepts_seq_and_seq_gt_names(gt_dir, tmp_path):
    results = tmp_path / "res"
    results.mkdir()
    _results_from(gt_dir / "M0208_gt.txt", results / "M0208_gt.txt")
    (pair,) = pair_sequences(gt_dir, results)
    assert pair.name == "M0208" and pair.results.name == "M0208_gt.txt"
    assert pair.ignore == gt_dir / "M0208_gt_ignore.txt"
    with pytest.raises(InputError, match="no ignore file for sequence M0208"):
        pair_sequences(gt_dir, results, ignore=results)
    assert pair_sequences(gt_dir, results, ignore="none")[0].ignore is None
