"""sftrack.metrics inputs: tables or arrays, category filter, validation with clear messages."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from sftrack.metrics import METRIC_COLUMNS, EvalConfig, evaluate_sequence


def _table(rows, id_column="id"):
    return pd.DataFrame(rows, columns=["frame", id_column, "left", "top", "width", "height",
                                       "category"])


GT = _table([[1, 1, 0, 0, 10, 10, 1], [1, 2, 50, 0, 10, 10, 2], [2, 1, 1, 0, 10, 10, 1],
             [2, 2, 51, 0, 10, 10, 2]])


def test_dataframes_arrays_and_track_id_columns_give_the_same_result():
    pred = GT.rename(columns={"id": "track_id"})
    from_tables = evaluate_sequence(GT, pred)
    from_arrays = evaluate_sequence(GT.to_numpy()[:, :6], pred.to_numpy()[:, :6])
    for key in METRIC_COLUMNS:
        assert from_tables[key] == pytest.approx(from_arrays[key], nan_ok=True), key
    assert from_tables["mota"] == 1.0


def test_category_filter_scores_one_class_as_if_alone():
    pred = GT.copy()
    pred.loc[pred["category"] == 2, "left"] += 30  # every truck prediction is wrong
    truck = evaluate_sequence(GT, pred, category=2)
    car = evaluate_sequence(GT, pred, category=1)
    assert (truck["gt_boxes"], truck["fp"], truck["fn"]) == (2, 2, 2)
    assert (car["gt_boxes"], car["fp"], car["fn"], car["mota"]) == (2, 0, 0, 1.0)


def test_category_filter_needs_known_classes():
    pred = GT.assign(category=-1)
    with pytest.raises(ValueError, match="unknown category"):
        evaluate_sequence(GT, pred, category=1)
    with pytest.raises(ValueError, match="needs a category column"):
        evaluate_sequence(GT, pred.drop(columns="category").to_numpy(), category=1)


@pytest.mark.parametrize(("change", "message"), [
    (lambda t: pd.concat([t, t.iloc[[0]]]), "id 1 twice in frame 1"),
    (lambda t: t.assign(width=-1.0), "negative width or height"),
    (lambda t: t.assign(frame=1.5), "frame must be an integer"),
    (lambda t: t.assign(left=np.nan), "not finite"),
    (lambda t: t.drop(columns="top"), "lacks column"),
])
def test_bad_tables_are_rejected_with_a_reason(change, message):
    with pytest.raises(ValueError, match=message):
        evaluate_sequence(GT, change(GT))


def test_configuration_is_validated():
    with pytest.raises(ValueError, match="ignore_coverage"):
        EvalConfig(ignore_coverage=0.0)
    with pytest.raises(ValueError, match="mostly_lost"):
        EvalConfig(mostly_tracked=0.1, mostly_lost=0.5)
    with pytest.raises(ValueError, match="iou_threshold"):
        evaluate_sequence(GT, GT, iou_threshold=1.5)


def test_mostly_tracked_thresholds_are_configurable():
    pred = GT[GT["frame"] == 1]  # every track matched in half of its boxes
    default = evaluate_sequence(GT, pred)
    assert (default["mt"], default["pt"], default["ml"]) == (0, 2, 0)
    lenient = evaluate_sequence(GT, pred, config=EvalConfig(mostly_tracked=0.5))
    assert lenient["mt"] == 2
