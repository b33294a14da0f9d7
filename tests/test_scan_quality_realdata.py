"""The scan on semi-real data: real UAVDT GT as the truth, injected errors, simulated
detections (persistent false sources included), no images. Needs $UAVDT_SHARED_GT."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from uavdt_refine.rules import RulesConfig
from uavdt_refine.scan import run_scan
from uavdt_refine.synth import build_semireal

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))


@pytest.mark.realdata
def test_scan_finds_injected_errors_in_real_ground_truth(shared_gt_dir, tmp_path):
    from scan_truth import evaluate

    root = build_semireal(shared_gt_dir, tmp_path / "semi", ["M0101", "M1005"], seed=3)
    out = tmp_path / "out"
    summary = run_scan(root, out, use_images=False, jobs=1, progress=False, report=False)
    assert summary["failed"] == {}
    figures = evaluate(root, out, RulesConfig())
    # Well inside what the full benchmark measures on the train split (see .notes/scan.md).
    # Missing precision: these two sequences hold long persistent false sources, one or two
    # each, which a model learnt from two sequences has few likes of to learn from
    # (docs/scan.md, Scores). Pooled by proposal track the two give 0.53 here (each by its own
    # fit 0.71), while on the families' two-sequence draws pooling raised it (docs/benchmarks.md,
    # Small datasets).
    assert figures["missing"]["recall"] >= 0.9
    assert figures["missing"]["precision"] >= 0.5
    assert figures["removal"]["recall"] >= 0.7
    assert figures["removal"]["precision"] >= 0.8
    # The study of the missed over-long ends counts what the benchmark counts, and splits it
    # into bands that add up.
    from study_removal_misses import study

    missed = study(root, out, RulesConfig())
    removal = figures["removal"]
    for kind, row in missed["over_long"].items():
        assert row["boxes"] > 0
        assert row["found"] == pytest.approx(
            removal["recall_by_injected_kind"][kind] * row["boxes"], abs=1e-6)
        for split in ("by_length", "by_place", "by_miss"):
            assert sum(found for found, _ in row[split].values()) == row["found"]
            assert sum(boxes for _, boxes in row[split].values()) == row["boxes"]
    for side in ("start", "end"):
        assert 0 <= missed["real_runs"][side]["flagged"] <= missed["real_runs"][side]["boxes"]
    # The missed removal boxes split into under the floor and no candidate row, the latter by
    # what bounds them, in splits that add up; the support variants count boxes that exist.
    from study_removal_misses import REMOVAL_KINDS, VARIANTS, candidate_misses, variant_figures

    split = candidate_misses(root, out, RulesConfig())
    for kind in REMOVAL_KINDS:
        row = split[kind]
        if row["boxes"]:
            assert row["missed"] == pytest.approx(
                (1.0 - removal["recall_by_injected_kind"][kind]) * row["boxes"], abs=1e-6)
        assert row["below_floor"] + row["no_candidate"] == row["missed"]
        for name in ("by_source", "by_iou", "by_gap", "by_size"):
            assert sum(row.get(name, {}).values()) == (row["no_candidate"] if name in row else 0)
    variants = variant_figures(root, out, RulesConfig())
    assert variants["injected_boxes"] == sum(split[kind]["boxes"] for kind in REMOVAL_KINDS)
    for name in VARIANTS:
        assert 0 <= variants["variants"][name]["real"] <= variants["real_boxes"]
        assert 0 <= variants["variants"][name]["injected"] <= variants["injected_boxes"]


def test_an_injected_error_is_a_run_of_consecutive_boxes_of_one_kind_on_one_track():
    import pandas as pd
    from scan_truth import error_runs

    truth = pd.DataFrame({
        "sequence": ["M0101"] * 6 + ["M0202"],
        "id": [1, 1, 1, 1, 2, 1, 1],
        "kind": ["gap", "gap", "gap", "gap", "missing_box", "late_end", "gap"],
        "frame": [6, 5, 8, 9, 1, 20, 5]})
    runs = error_runs(truth)
    # Two holes of track 1 (frames 5-6 and 8-9), its over-long end, track 2's box, and the
    # same track id in another sequence: five errors.
    assert len(set(runs)) == 5
    assert runs[0] == runs[1] != runs[2] == runs[3]
    assert len({runs[0], runs[2], runs[4], runs[5], runs[6]}) == 5


def test_average_precision_does_not_depend_on_the_order_of_flags_sharing_a_score():
    import numpy as np
    from scan_truth import curve

    # One group of four flags (one score), two of them right, finding two of four injected
    # boxes; then a lower-scored right flag finding a third.
    scores = np.array([0.9, 0.9, 0.9, 0.9, 0.5])
    found_at = np.array([0.9, 0.9, 0.5, -1.0])
    wrong_first = curve(scores, np.array([False, False, True, True, True]), found_at)["ap"]
    right_first = curve(scores, np.array([True, True, False, False, True]), found_at)["ap"]
    # The group is one step at precision 2/4, then 3/5: 0.5 * 0.5 + 0.25 * 0.6.
    assert wrong_first == pytest.approx(0.4)
    assert right_first == pytest.approx(0.4)


def test_each_missed_box_is_put_down_to_one_cause():
    import numpy as np
    import pandas as pd
    from scan_truth import MISSED_CAUSES, missed_by_cause

    def table(rows):
        return pd.DataFrame(rows, columns=["sequence", "frame", "left", "top", "width", "height"])

    # Five missed boxes of one sequence, frames 1-5, each 10 x 10 at (100, 100).
    missed = table([("S1", frame, 100, 100, 10, 10) for frame in range(1, 6)])
    found_at = np.array([0.1, -1, -1, -1, -1])  # frame 1: a flag under the floor
    flags = table([("S1", 1, 100, 100, 10, 10),  # the under-floor flag itself
                   ("S1", 2, 106, 100, 10, 10),  # frame 2: a flag, 6 px off (IoU 0.25)
                   ("S1", 3, 300, 300, 10, 10)])  # elsewhere: no overlap
    detections = table([("S1", 2, 100, 100, 10, 10), ("S1", 3, 101, 100, 10, 10),
                        ("S1", 4, 101, 101, 10, 10),
                        ("S1", 5, 106, 100, 10, 10)])  # frame 5: too far off to count
    counts = missed_by_cause(missed, flags, found_at, detections, {"S1": 0})
    assert list(counts) == list(MISSED_CAUSES)
    assert counts == {"under_floor": 1, "box_off": 1, "detected_no_flag": 2,
                      "undetected_no_flag": 1}


def test_a_box_is_inside_the_ignore_regions_by_the_share_of_its_area_in_one_of_its_frame():
    import pandas as pd
    from scan_truth import inside_ignore_regions

    columns = ["sequence", "frame", "left", "top", "width", "height"]
    boxes = pd.DataFrame([("S1", 1, 100, 100, 10, 10), ("S1", 2, 100, 100, 10, 10),
                          ("S1", 3, 100, 100, 10, 10), ("S2", 1, 100, 100, 10, 10)],
                         columns=columns)
    ignore = pd.DataFrame([("S1", 1, 95, 95, 20, 20),  # wholly inside
                           ("S1", 2, 104, 100, 50, 50),  # 60% inside
                           ("S1", 3, 106, 100, 50, 50)],  # 40% inside; S2 has no region
                          columns=columns)
    codes = {"S1": 0, "S2": 1}
    assert inside_ignore_regions(boxes, ignore, codes, 0.5).tolist() == [True, True, False,
                                                                         False]
    assert inside_ignore_regions(boxes, ignore, codes, 0.7).tolist() == [True, False, False,
                                                                         False]


def test_removal_recall_is_split_by_the_length_of_each_over_long_end():
    import numpy as np
    from scan_truth import recall_by_run_length

    # Runs 0 (5 boxes, 1 found), 1 (8 boxes, 8 found), 2 (25 boxes, 20 found) of over-long
    # ends, and run 3, a 10-box spurious track that does not count.
    runs = np.repeat([0, 1, 2, 3], [5, 8, 25, 10])
    found = np.concatenate([[True] + [False] * 4, [True] * 8, [True] * 20 + [False] * 5,
                            [True] * 10])
    counted = runs != 3
    assert recall_by_run_length(found, runs, counted) == {
        "1-5": [1, 5], "6-10": [8, 8], "11-20": [0, 0], "21+": [20, 25]}


def test_removal_precision_by_score_band_closes_the_last_band():
    import numpy as np
    from scan_truth import precision_by_score

    scores = np.array([0.2, 0.5, 0.54, 0.55, 0.97, 1.0])
    correct = np.array([True, False, True, True, True, False])
    bands = precision_by_score(scores, correct)
    assert bands["0.50-0.55"] == [1, 2]  # 0.5 and 0.54; 0.2 is below every band
    assert bands["0.55-0.60"] == [1, 1]
    assert bands["0.95-1.00"] == [1, 2]  # 0.97 and 1.0
    assert sum(total for _, total in bands.values()) == 5
