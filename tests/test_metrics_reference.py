"""sftrack.metrics and sftrack.hota give py-motmetrics' and TrackEval's numbers exactly.

Hand-built sequences with known answers, hypothesis-generated sequences (small integer boxes, so
ties and competing matches are frequent) and real UAVDT GT against perturbed copies of itself.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sftrack.hota import combine_hota, hota_sequence
from sftrack.metrics import combine, evaluate, evaluate_sequence

if not hasattr(np, "asfarray"):  # py-motmetrics 1.4 still calls this NumPy 1 function.
    np.asfarray = lambda a, dtype=np.float64: np.asarray(a, dtype=dtype)

mm = pytest.importorskip("motmetrics")
trackeval = pytest.importorskip("trackeval")

# Our key -> py-motmetrics metric name.
MOTMETRICS_NAMES = {
    "mota": "mota", "motp": "motp", "idf1": "idf1", "idp": "idp", "idr": "idr",
    "id_switches": "num_switches", "fp": "num_false_positives", "fn": "num_misses",
    "mt": "mostly_tracked", "pt": "partially_tracked", "ml": "mostly_lost",
    "fragmentations": "num_fragmentations", "transfers": "num_transfer",
    "ascends": "num_ascend", "migrates": "num_migrate", "matches": "num_matches",
    "detections": "num_detections", "gt_boxes": "num_objects", "pred_boxes": "num_predictions",
    "gt_tracks": "num_unique_objects", "frames": "num_frames", "precision": "precision",
    "recall": "recall", "idtp": "idtp", "idfp": "idfp", "idfn": "idfn",
}
HOTA_FIELDS = ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "HOTA_TP",
               "HOTA_FN", "HOTA_FP")


def _mot_frame(rows: np.ndarray) -> pd.DataFrame:
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 6)
    table = pd.DataFrame({"FrameId": rows[:, 0].astype(int), "Id": rows[:, 1].astype(int),
                          "X": rows[:, 2], "Y": rows[:, 3], "Width": rows[:, 4],
                          "Height": rows[:, 5]})
    return table.set_index(["FrameId", "Id"])


def motmetrics_accumulator(gt: np.ndarray, pred: np.ndarray, iou_threshold: float = 0.5):
    with mm.lap.set_default_solver("scipy"):
        return mm.utils.compare_to_groundtruth(_mot_frame(gt), _mot_frame(pred), "iou",
                                               distth=1 - iou_threshold)


def motmetrics_summary(gt: np.ndarray, pred: np.ndarray, iou_threshold: float = 0.5) -> dict:
    accumulator = motmetrics_accumulator(gt, pred, iou_threshold)
    names = sorted(set(MOTMETRICS_NAMES.values()))
    values = mm.metrics.create().compute(accumulator, metrics=names, return_dataframe=False)
    return {ours: values[theirs] for ours, theirs in MOTMETRICS_NAMES.items()}


def trackeval_hota(gt: np.ndarray, pred: np.ndarray) -> dict:
    """TrackEval's HOTA.eval_sequence on the data dict its datasets build (same IoU function)."""
    from trackeval.datasets._base_dataset import _BaseDataset
    from trackeval.metrics import HOTA

    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 6)
    pred = np.asarray(pred, dtype=np.float64).reshape(-1, 6)
    _, gt_code = np.unique(gt[:, 1], return_inverse=True)
    _, pred_code = np.unique(pred[:, 1], return_inverse=True)
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": [],
            "num_gt_dets": len(gt), "num_tracker_dets": len(pred),
            "num_gt_ids": len(np.unique(gt[:, 1])), "num_tracker_ids": len(np.unique(pred[:, 1]))}
    for frame in np.union1d(gt[:, 0], pred[:, 0]):
        in_gt, in_pred = gt[:, 0] == frame, pred[:, 0] == frame
        data["gt_ids"].append(gt_code[in_gt])
        data["tracker_ids"].append(pred_code[in_pred])
        data["similarity_scores"].append(
            _BaseDataset._calculate_box_ious(gt[in_gt, 2:6], pred[in_pred, 2:6]))
    return HOTA().eval_sequence(data)


def assert_same_as_motmetrics(ours: dict, reference: dict) -> None:
    for key, expected in reference.items():
        got = ours[key]
        if isinstance(expected, float) and np.isnan(expected):
            assert np.isnan(got), key
        elif key == "motp":  # a sum of floats: summation order may differ in the last bit
            assert got == pytest.approx(float(expected), rel=1e-12, abs=1e-15), key
        else:
            assert got == expected, (key, got, expected)


def assert_same_as_trackeval(ours: dict, reference: dict) -> None:
    for field in HOTA_FIELDS:
        np.testing.assert_allclose(ours[field], reference[field], rtol=1e-10, atol=1e-12,
                                   err_msg=field)


def box(frame, track, left, top, width=10.0, height=10.0):
    return [frame, track, left, top, width, height]


# --- hand-built cases with known answers -----------------------------------------------------


def test_perfect_tracking_scores_one():
    gt = np.array([box(f, i, 20 * i, f) for f in range(1, 6) for i in (1, 2)], dtype=float)
    result = evaluate_sequence(gt, gt)
    assert result["mota"] == 1.0 and result["idf1"] == 1.0 and result["hota"] == pytest.approx(1)
    assert result["id_switches"] == result["fp"] == result["fn"] == result["fragmentations"] == 0
    assert result["mt"] == 2 and result["ml"] == 0 and result["motp"] == 0.0


def test_id_switch_counted_once_when_prediction_ids_exchange():
    # Two objects far apart; from frame 3 the tracker swaps their ids.
    gt = np.array([box(f, i, 100 * i, 0) for f in range(1, 6) for i in (1, 2)], dtype=float)
    pred = gt.copy()
    late = pred[:, 0] >= 3
    pred[late, 1] = 3 - pred[late, 1]
    result = evaluate_sequence(gt, pred)
    assert result["id_switches"] == 2  # each GT changes predicted id once
    assert result["fp"] == result["fn"] == 0
    assert result["mota"] == pytest.approx(1 - 2 / 10)
    assert result["idtp"] == 6  # the better half of each GT track keeps its id (3 frames)
    assert_same_as_motmetrics(result, motmetrics_summary(gt, pred))


def test_fragmentation_is_a_run_of_misses_inside_a_track():
    gt = np.array([box(f, 1, 0, 0) for f in range(1, 9)], dtype=float)
    # Tracked in 1-2, missed 3-4, tracked 5, missed 6, tracked 7, missed 8 (after the last match:
    # not a fragmentation).
    pred = gt[np.isin(gt[:, 0], [1, 2, 5, 7])]
    result = evaluate_sequence(gt, pred)
    assert result["fragmentations"] == 2
    assert result["fn"] == 4 and result["id_switches"] == 0
    assert result["mt"] == 0 and result["pt"] == 1
    assert_same_as_motmetrics(result, motmetrics_summary(gt, pred))


def test_continuing_match_is_kept_over_a_better_new_one():
    # GT 1 is matched to prediction 7 in frame 1; in frame 2 prediction 8 fits better, but 7 is
    # still admissible, so CLEAR MOT keeps 7 (no switch) and 8 is a false positive.
    gt = np.array([box(1, 1, 0, 0), box(2, 1, 0, 0)], dtype=float)
    pred = np.array([box(1, 7, 0, 0), box(2, 7, 2, 0), box(2, 8, 0, 0)], dtype=float)
    result = evaluate_sequence(gt, pred)
    assert result["id_switches"] == 0 and result["fp"] == 1
    assert result["motp"] == pytest.approx((0 + (1 - 80 / 120)) / 2)
    assert_same_as_motmetrics(result, motmetrics_summary(gt, pred))


def test_false_positive_inside_an_ignore_region_is_not_counted():
    gt = np.array([box(1, 1, 0, 0), box(2, 1, 0, 0)], dtype=float)
    pred = np.array([
        box(1, 1, 0, 0), box(2, 1, 0, 0),
        box(1, 5, 300, 300),          # wholly inside the region: dropped
        box(2, 6, 395, 300),          # half inside: dropped (coverage 0.5 >= 0.5)
        box(2, 7, 396, 300),          # 40% inside: stays a false positive
    ], dtype=float)
    regions = np.array([[1, 1, 290, 290, 110, 50], [2, 1, 290, 290, 110, 50]], dtype=float)
    result = evaluate_sequence(gt, pred, regions)
    assert result["ignored_predictions"] == 2
    assert result["fp"] == 1 and result["fn"] == 0
    kept = pred[[0, 1, 4]]
    assert_same_as_motmetrics(result, motmetrics_summary(gt, kept))


def test_matched_prediction_inside_an_ignore_region_stays_a_true_positive():
    gt = np.array([box(1, 1, 300, 300)], dtype=float)
    pred = np.array([box(1, 4, 301, 300)], dtype=float)
    regions = np.array([[1, 1, 250, 250, 200, 200]], dtype=float)
    result = evaluate_sequence(gt, pred, regions)
    assert result["ignored_predictions"] == 0 and result["detections"] == 1 and result["fp"] == 0


def test_empty_inputs_follow_motmetrics():
    gt = np.array([box(1, 1, 0, 0), box(2, 1, 0, 0)], dtype=float)
    none = np.zeros((0, 6))
    assert_same_as_motmetrics(evaluate_sequence(gt, none), motmetrics_summary(gt, none))
    assert_same_as_motmetrics(evaluate_sequence(none, gt), motmetrics_summary(none, gt))


def test_hota_of_hand_built_case_matches_trackeval():
    gt = np.array([box(f, i, 30 * i, 0) for f in range(1, 7) for i in (1, 2, 3)], dtype=float)
    pred = gt.copy()
    pred[:, 2] += np.tile([0.0, 2.0, 5.0], 6)  # three localisation qualities
    pred[pred[:, 0] >= 4, 1] += 10  # every track changes id halfway
    ours = hota_sequence(gt[:, 0], gt[:, 1], gt[:, 2:6], pred[:, 0], pred[:, 1], pred[:, 2:6])
    assert_same_as_trackeval(ours, trackeval_hota(gt, pred))
    assert np.all(ours["AssA"][ours["HOTA_TP"] > 0] == pytest.approx(0.5))


# --- randomised cases -------------------------------------------------------------------------


@st.composite
def sequences(draw):
    """GT and prediction tables on a small canvas: integer boxes (exact ties), few ids."""
    frames = draw(st.integers(1, 6))
    ids = draw(st.integers(1, 5))

    def table():
        keys = draw(st.lists(st.tuples(st.integers(1, frames), st.integers(1, ids)),
                             max_size=25, unique=True))
        rows = [[f, i, draw(st.integers(0, 24)), draw(st.integers(0, 24)),
                 draw(st.integers(1, 12)), draw(st.integers(1, 12))] for f, i in keys]
        return np.array(rows, dtype=float).reshape(-1, 6)

    gt, pred = table(), table()
    if draw(st.booleans()):
        pred[:, 2:] += draw(st.floats(0.0, 0.9))
    return gt, pred


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences(), st.sampled_from([0.5, 0.3, 0.7]))
def test_random_sequences_match_motmetrics(data, iou_threshold):
    gt, pred = data
    ours = evaluate_sequence(gt, pred, iou_threshold=iou_threshold)
    assert_same_as_motmetrics(ours, motmetrics_summary(gt, pred, iou_threshold))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(sequences())
def test_random_sequences_match_trackeval_hota(data):
    gt, pred = data
    ours = hota_sequence(gt[:, 0], gt[:, 1], gt[:, 2:6], pred[:, 0], pred[:, 1], pred[:, 2:6])
    assert_same_as_trackeval(ours, trackeval_hota(gt, pred))


def _moving_tracks(rng: np.random.Generator, frames: int, tracks: int):
    """GT tracks drifting on a canvas and a noisy tracker output with id changes and misses."""
    gt_rows, pred_rows = [], []
    for track in range(1, tracks + 1):
        start = int(rng.integers(1, frames))
        stop = int(rng.integers(start, frames + 1))
        span = np.arange(start, stop + 1)
        xy = rng.uniform(0, 60, 2) + np.cumsum(rng.normal(0, 2, (len(span), 2)), axis=0)
        gt = np.column_stack([span, np.full(len(span), track), xy, np.full(len(span), 12.0),
                              np.full(len(span), 9.0)])
        pred = gt.copy()
        pred[:, 2:4] += rng.normal(0, 1.5, (len(span), 2))
        pred[:, 1] = np.where(rng.random(len(span)) < 0.15, track + 100, track)
        gt_rows.append(gt)
        pred_rows.append(pred[rng.random(len(span)) > 0.1])
    gt, pred = np.concatenate(gt_rows), np.concatenate(pred_rows)
    rng.shuffle(gt)
    rng.shuffle(pred)
    return gt, pred


def test_longer_random_sequences_with_history_match_both_references():
    rng = np.random.default_rng(7)
    ours_all, hota_ours, hota_reference, accumulators = [], [], [], []
    for _ in range(12):
        gt, pred = _moving_tracks(rng, frames=40, tracks=8)
        ours = evaluate_sequence(gt, pred)
        assert_same_as_motmetrics(ours, motmetrics_summary(gt, pred))
        assert_same_as_trackeval(ours["hota_alpha"], trackeval_hota(gt, pred))
        ours_all.append(ours)
        accumulators.append(motmetrics_accumulator(gt, pred))
        hota_ours.append(ours["hota_alpha"])
        hota_reference.append(trackeval_hota(gt, pred))
    # Combining sequences: py-motmetrics' OVERALL row and TrackEval's combine_sequences.
    overall = mm.metrics.create().compute_many(
        accumulators, metrics=sorted(set(MOTMETRICS_NAMES.values())), generate_overall=True)
    combined = combine(ours_all)
    assert_same_as_motmetrics(combined, {k: overall.loc["OVERALL", v]
                                         for k, v in MOTMETRICS_NAMES.items()})
    from trackeval.metrics import HOTA

    reference = HOTA().combine_sequences(dict(enumerate(hota_reference)))
    assert_same_as_trackeval(combine_hota(hota_ours), reference)


def test_evaluate_table_has_sequences_and_combined_row():
    rng = np.random.default_rng(3)
    data = {f"S{k}": (*_moving_tracks(rng, 20, 4), None) for k in range(3)}
    table = evaluate(data)
    assert list(table.index) == ["S0", "S1", "S2", "COMBINED"]
    assert table.loc["COMBINED", "fp"] == table.loc[["S0", "S1", "S2"], "fp"].sum()
    assert table["id_switches"].dtype == np.int64


def _brute_force_kept(gt, pred, regions, iou_threshold=0.5, coverage=0.5):
    """The documented ignore rule, frame by frame with dense matrices."""
    from sftrack.boxes import intersection_over_area, iou_matrix
    from sftrack.matching import solve_assignment

    keep = np.ones(len(pred), dtype=bool)
    for frame in np.unique(pred[:, 0]):
        rows = np.flatnonzero(pred[:, 0] == frame)
        in_regions = regions[regions[:, 0] == frame, 2:6]
        if len(in_regions) == 0:
            continue
        gt_boxes = gt[gt[:, 0] == frame, 2:6]
        distance = 1 - iou_matrix(gt_boxes, pred[rows, 2:6])
        distance[distance > 1 - iou_threshold] = np.nan
        matched = np.zeros(len(rows), dtype=bool)
        matched[solve_assignment(distance)[1]] = True
        covered = intersection_over_area(pred[rows, 2:6], in_regions).max(axis=1) >= coverage
        keep[rows[~matched & covered]] = False
    return keep


def test_ignore_rule_equals_a_brute_force_implementation(fixture_gt_dir):
    from sftrack.io import read_numeric_rows

    gt = read_numeric_rows(fixture_gt_dir / "M0208_gt.txt", 6)[:, :6]
    regions = read_numeric_rows(fixture_gt_dir / "M0208_gt_ignore.txt", 6)
    pred = _perturb()(gt, seed=5)[:, :6]
    # False positives in and around the ignore regions: some wholly inside, some straddling.
    rng = np.random.default_rng(5)
    chosen = regions[rng.choice(len(regions), 80, replace=False)]
    size = rng.uniform(8, 30, (80, 2))
    offset = rng.uniform(-0.8, 1.0, (80, 2)) * chosen[:, 4:6]
    extra = np.column_stack([chosen[:, 0], 5000 + np.arange(80), chosen[:, 2:4] + offset, size])
    pred = np.vstack([pred, extra])
    keep = _brute_force_kept(gt, pred, regions)
    ours = evaluate_sequence(gt, pred, regions)
    assert 10 < ours["ignored_predictions"] == (~keep).sum() < 80
    assert_same_as_motmetrics(ours, motmetrics_summary(gt, pred[keep]))
    assert_same_as_trackeval(ours["hota_alpha"], trackeval_hota(gt, pred[keep]))


# --- real UAVDT ground truth -------------------------------------------------------------------


def _perturb():
    path = Path(__file__).resolve().parents[1] / "tools" / "bench_metrics.py"
    spec = importlib.util.spec_from_file_location("bench_metrics", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.perturb_tracks


@pytest.mark.realdata
@pytest.mark.parametrize("sequence", ["M0208", "M1007", "M0801"])
def test_real_uavdt_gt_against_perturbed_copy(shared_gt_dir, sequence):
    from sftrack.io import read_numeric_rows

    gt = read_numeric_rows(shared_gt_dir / f"{sequence}_gt.txt", 6)[:, :6]
    pred = _perturb()(gt, seed=11, swap_fraction=0.3)[:, :6]
    ours = evaluate_sequence(gt, pred)
    assert ours["id_switches"] > 0 and ours["fp"] > 0 and ours["fn"] > 0
    assert_same_as_motmetrics(ours, motmetrics_summary(gt, pred))
    assert_same_as_trackeval(ours["hota_alpha"], trackeval_hota(gt, pred))
