"""The ``excluded`` kind: whole-file boxes that SEQ_gt.txt leaves out although they are in view.

The finder on a hand-made whole/gt pair, the scan on a synthetic root with a whole track marked
out of view, the check command, and the counts of the real UAVDT GT.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.flags import FLAG_KINDS, normalise_flags, read_flags, write_flags
from uavdt_refine.formats import empty_detections, empty_gt, read_gt, write_gt
from uavdt_refine.rules import RulesConfig
from uavdt_refine.rules.excluded import excluded_counts, find_excluded, mid_rank
from uavdt_refine.scan import ScanConfig, run_scan

FRAMES = 20
WHOLE = ["frame", "id", "left", "top", "width", "height", "out_of_view", "occlusion", "category"]


def _track(ident: int, left: float, top: float, frames, level: int = 1, category: int = 1,
           size=(30.0, 20.0)) -> list[tuple]:
    return [(f, ident, left + f, top, *size, level, 1, category) for f in frames]


def _whole(rows: list[tuple]) -> pd.DataFrame:
    table = pd.DataFrame(rows, columns=WHOLE).sort_values(["id", "frame"], ignore_index=True)
    return table.astype({"frame": "int32", "id": "int32", "out_of_view": "int16",
                         "occlusion": "int16", "category": "int16"})


def _gt_of(whole: pd.DataFrame) -> pd.DataFrame:
    gt = whole[whole["out_of_view"] == 1].rename(
        columns={"out_of_view": "flag", "occlusion": "flag2", "category": "flag3"})
    gt = gt.assign(flag=1, flag2=1, flag3=-1)
    return gt.astype({"flag": "int16", "flag2": "int16", "flag3": "int16"}).reset_index(drop=True)


def _detections(whole: pd.DataFrame, hits: dict[int, tuple[int, float]]) -> pd.DataFrame:
    """Detections on track i's box in the first hits[i][0] frames, scoring hits[i][1]."""
    parts = []
    for ident, (count, score) in hits.items():
        rows = whole[(whole["id"] == ident)].sort_values("frame").head(count)
        parts.append(rows[["frame", "left", "top", "width", "height"]].assign(score=score))
    table = pd.concat(parts, ignore_index=True).sort_values("frame", kind="stable")
    return table.assign(category=1).reset_index(drop=True)


@pytest.fixture
def pair():
    """Four annotated tracks the detector sees in 20, 15, 10 and 5 of 20 frames (score 0.8),
    and whole-file tracks the evaluation file leaves out (level 2 or 3): 10 and 11 in view
    (seen in 20 and 12 frames), 12 at the left edge, 13 in an ignore region, 14 in view in two
    stretches, 15 a pixel from the edge (touching it), 16 two pixels from it (clear)."""
    frames = range(1, FRAMES + 1)
    rows = []
    for number, ident in enumerate((1, 2, 3, 4)):
        rows += _track(ident, 100.0, 40.0 + 60 * number, frames)
    rows += _track(10, 500.0, 40.0, frames, level=2, category=2, size=(60.0, 30.0))
    rows += _track(11, 500.0, 120.0, frames, level=3)
    rows += [(f, 12, 0.0, 200.0, 30.0, 20.0, 3, 1, 1) for f in frames]
    rows += _track(13, 500.0, 300.0, frames, level=2)
    rows += _track(14, 500.0, 400.0, [*range(1, 6), *range(8, 13)], level=2)
    rows += [(f, 15, 1.0, 460.0, 30.0, 20.0, 2, 1, 1) for f in frames]
    rows += [(f, 16, 990.0, 500.0, 32.0, 20.0, 2, 1, 1) for f in frames]  # right gap 2 px
    whole = _whole(rows)
    ignore = pd.DataFrame({"frame": np.arange(1, FRAMES + 1), "id": 1, "left": 480.0,
                           "top": 280.0, "width": 100.0, "height": 60.0})
    ignore = ignore.assign(flag=1, flag2=-1, flag3=-1).astype(
        {"frame": "int32", "id": "int32", "flag": "int16", "flag2": "int16", "flag3": "int16"})
    hits = {1: (20, 0.8), 2: (15, 0.8), 3: (10, 0.8), 4: (5, 0.8), 10: (20, 0.9), 11: (12, 0.5)}
    return _gt_of(whole), whole, ignore, _detections(whole, hits)


def test_finder_flags_in_view_left_out_boxes_per_stretch(pair):
    gt, whole, ignore, detections = pair
    rows = find_excluded(gt, whole, detections, ignore)
    assert set(rows["kind"]) == {"excluded"}
    # In view only: not 12 (at the edge), 13 (ignore region), 15 (within a pixel of the edge).
    assert sorted(rows["gt_id"].unique()) == [10, 11, 14, 16]
    # One group per stretch of consecutive frames of one whole-file id.
    stretches = rows.groupby("group").agg(id=("gt_id", "first"), first=("frame", "min"),
                                          last=("frame", "max"), boxes=("frame", "size"))
    assert stretches.values.tolist() == [[10, 1, 20, 20], [11, 1, 20, 20], [14, 1, 5, 5],
                                         [14, 8, 12, 5], [16, 1, 20, 20]]
    # The boxes are the whole file's, the category its own.
    whole_boxes = whole.set_index(["frame", "id"])[["left", "top", "width", "height"]]
    flagged = rows.set_index(["frame", "gt_id"])[["left", "top", "width", "height"]]
    assert np.array_equal(flagged.to_numpy(), whole_boxes.loc[flagged.index].to_numpy())
    assert set(rows.loc[rows["gt_id"] == 10, "category"]) == {2}
    # A group shares one score; scores rise with the detector's support.
    per_group = rows.groupby("group")["score"].agg(["min", "max"])
    assert (per_group["min"] == per_group["max"]).all()
    score = rows.groupby("gt_id")["score"].max()
    assert score[10] > score[11] > score[14]
    # Track 10 is seen better than every annotated track (evidence 0.8, 0.6, 0.4, 0.2), 11
    # (12 of 20 frames at 0.5: 0.3) than one of them; the undetected ones rank below all four.
    assert score[10] == 1.0 and score[11] == 0.25 and score[14] == 0.0
    evidence = json.loads(rows.loc[rows["gt_id"] == 11, "evidence"].iloc[0])
    assert evidence["out_of_view"] == 3 and evidence["occlusion"] == 1
    assert evidence["category"] == 1 and evidence["stretch_length"] == 20
    assert evidence["support_share"] == pytest.approx(0.6)
    assert evidence["mean_detection_score"] == pytest.approx(0.5)
    assert evidence["border_distance"] == pytest.approx(120.0)
    assert evidence["annotated_stretches"] == 4
    assert json.loads(rows.loc[rows["gt_id"] == 16, "evidence"].iloc[0])["border_distance"] == 2


def test_score_is_the_mid_rank_among_the_annotated_tracks(pair):
    gt, whole, ignore, detections = pair
    # The annotated tracks' evidence: 0.8 x (1, 0.75, 0.5, 0.25). A stretch seen in 10 of 20
    # frames at 0.8 ties with track 3: above one, tied with one -> 1.5 / 4.
    hits = detections[~((detections["top"] == 40.0) & (detections["width"] == 60.0))]
    extra = whole[whole["id"] == 10].head(10)[["frame", "left", "top", "width", "height"]]
    detections = pd.concat([hits, extra.assign(score=0.8, category=1)], ignore_index=True)
    rows = find_excluded(gt, whole, detections.sort_values("frame", kind="stable"), ignore)
    assert rows.loc[rows["gt_id"] == 10, "score"].iloc[0] == pytest.approx(1.5 / 4)
    assert mid_rank(np.array([0.0, 0.5, 1.0]), np.array([0.5, 0.5])).tolist() == [0.0, 0.5, 1.0]
    # Without annotated tracks the score is the evidence itself.
    alone = find_excluded(gt.iloc[:0], whole, detections, ignore)
    assert alone.loc[alone["gt_id"] == 10, "score"].iloc[0] == pytest.approx(0.4)


def test_counts_and_the_margin_and_ignore_settings(pair):
    gt, whole, ignore, _ = pair
    counts = excluded_counts(gt, whole, ignore)
    assert counts == {"in_view": 20 + 20 + 10 + 20, "at_border": 40, "in_ignore": 20,
                      "total": 130}
    # Half a pixel: the box a pixel from the edge (15) counts as clear of it.
    loose = RulesConfig(border_margin=0.5)
    assert excluded_counts(gt, whole, ignore, loose) == {
        "in_view": 90, "at_border": 20, "in_ignore": 20, "total": 130}
    # Without ignore regions, 13 is in view too; without a whole file nothing is left out.
    assert len(find_excluded(gt, whole, empty_detections(), None)) == 90
    assert len(find_excluded(gt, whole.iloc[:0], empty_detections())) == 0


def test_old_flags_files_without_the_kind_still_load(tmp_path):
    assert "excluded" in FLAG_KINDS
    old = pd.DataFrame([{"sequence": "S0001", "frame": 1, "kind": "missing", "left": 1.0,
                         "top": 2.0, "width": 3.0, "height": 4.0, "gt_id": -1,
                         "proposal_id": -1, "group": 0, "score": 0.5}])
    old.to_csv(tmp_path / "flags.csv", index=False)
    assert list(read_flags(tmp_path / "flags.csv")["kind"]) == ["missing"]


def test_review_draws_and_describes_the_kind():
    from uavdt_refine.review.app import describe_flag
    from uavdt_refine.review.overlay import STYLES, legend_html

    flag = pd.Series({"flag_id": 7, "kind": "excluded", "score": 0.75, "group": 3, "gt_id": 42,
                      "evidence": json.dumps({"out_of_view": 2, "border_distance": 118.0,
                                              "support_share": 0.9, "stretch_length": 30})})
    text = describe_flag(flag, "undecided")
    assert "flag 7: excluded" in text and "GT id 42" in text
    assert "marked out of view (medium)" in text and "118 px inside the image" in text
    assert "90% of its 30 frames" in text
    colours = {name: style.colour for name, style in STYLES.items()}
    assert colours["excluded"] not in {colours[k] for k in ("flag", "current", "gt", "proposal")}
    assert "excluded box" in legend_html()


# --- the scan on a synthetic root ---------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory) -> tuple[Path, int, pd.DataFrame]:
    """A synthetic root (no images) where one whole track, in view all along, is marked out of
    view (level 2) in SEQ_gt_whole.txt and left out of SEQ_gt.txt."""
    from uavdt_refine.synth import synthesize_dataset

    root = synthesize_dataset(tmp_path_factory.mktemp("excluded") / "root", sequences=1,
                              frames=100, seed=5, images=False)
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    sequence = sorted(p.name[:-7] for p in gt_dir.glob("*_gt.txt"))[0]
    whole = read_gt(gt_dir / f"{sequence}_gt_whole.txt")
    gt = read_gt(gt_dir / f"{sequence}_gt.txt")
    margin = np.minimum.reduce([whole["left"], whole["top"],
                                1024 - whole["left"] - whole["width"],
                                540 - whole["top"] - whole["height"]])
    clear = pd.DataFrame({"id": whole["id"], "clear": (margin > 5) & (whole["out_of_view"] == 1),
                          "in_gt": pd.MultiIndex.from_arrays([whole["frame"], whole["id"]]).isin(
                              pd.MultiIndex.from_arrays([gt["frame"], gt["id"]]))})
    per_track = clear.groupby("id").agg(clear=("clear", "all"), in_gt=("in_gt", "all"),
                                        boxes=("clear", "size"))
    chosen = int(per_track[per_track["clear"] & per_track["in_gt"]]["boxes"].idxmax())
    marked = whole["id"] == chosen
    whole.loc[marked, "out_of_view"] = 2
    write_gt(whole, gt_dir / f"{sequence}_gt_whole.txt", "whole")
    write_gt(gt[gt["id"] != chosen], gt_dir / f"{sequence}_gt.txt", "gt")
    return root, chosen, whole[marked].reset_index(drop=True)


@pytest.mark.parametrize("cover_with_whole", [True, False])
def test_scan_flags_a_whole_track_marked_out_of_view_as_excluded(synthetic_root, tmp_path,
                                                                 cover_with_whole):
    root, chosen, boxes = synthetic_root
    summary = run_scan(root, tmp_path / "scan", use_images=False, progress=False,
                       config=ScanConfig(cover_with_whole=cover_with_whole))
    flags = read_flags(tmp_path / "scan" / "flags.parquet")
    excluded = flags[flags["kind"] == "excluded"]
    assert set(excluded["gt_id"]) == {chosen}
    assert sorted(excluded["frame"]) == sorted(boxes["frame"])
    assert excluded["group"].nunique() == 1
    assert 0.5 < excluded["score"].iloc[0] <= 1.0  # the detector sees it like annotated cars
    assert summary["counts"]["boxes"]["excluded"] == len(boxes)
    assert summary["counts"]["groups"]["excluded"] == 1
    sequence = excluded["sequence"].iloc[0]
    assert summary["per_sequence"][sequence]["flags"]["excluded"] == len(boxes)
    assert summary["per_sequence"][sequence]["seconds"]["excluded"] >= 0
    # Never missing as well: no missing / gap box on the excluded ones.
    from uavdt_refine.rules import best_overlap

    adding = flags[flags["kind"].isin(["missing", "gap"])]
    overlap, _ = best_overlap(adding["frame"].to_numpy(),
                              adding[["left", "top", "width", "height"]].to_numpy(),
                              boxes["frame"].to_numpy(),
                              boxes[["left", "top", "width", "height"]].to_numpy())
    assert not (overlap >= 0.3).any()
    report = (tmp_path / "scan" / "report.html").read_text()
    assert "<th>excluded</th>" in report
    assert f"{len(boxes)} boxes in 1 stretches of 1 whole-file tracks" in report


def test_scan_can_leave_the_kind_out(synthetic_root, tmp_path):
    root, _, _ = synthetic_root
    summary = run_scan(root, tmp_path / "scan", use_images=False, progress=False, report=False,
                       config=ScanConfig(excluded=False))
    assert summary["counts"]["boxes"]["excluded"] == 0
    assert summary["settings"]["scan"]["excluded"] is False


def test_check_counts_the_left_out_boxes_per_sequence(synthetic_root):
    root, _, boxes = synthetic_root
    result = CliRunner().invoke(app, ["check", str(root)])
    assert result.exit_code == 0, result.output
    found = re.search(r"excluded from (\w+)_gt\.txt: (\d+) in view, (\d+) out of view at the "
                      r"border, (\d+) in ignore regions, (\d+) in all", result.output)
    assert found, result.output
    in_view, at_border, in_ignore, total = map(int, found.groups()[1:])
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    sequence = found.group(1)
    whole = read_gt(gt_dir / f"{sequence}_gt_whole.txt")
    gt = read_gt(gt_dir / f"{sequence}_gt.txt")
    assert total == len(whole) - len(gt)
    assert in_view == len(boxes) and in_view + at_border + in_ignore == total
    assert f"{total} whole-file boxes left out of SEQ_gt.txt, {in_view} of them in view" in \
        result.output


def test_scan_without_whole_files_has_no_excluded_flags(tmp_path):
    from tests.test_scan_run import make_root

    root = make_root(tmp_path)
    summary = run_scan(root, tmp_path / "scan", use_images=False, progress=False, report=False)
    assert summary["counts"]["boxes"]["excluded"] == 0


def test_flags_of_the_kind_round_trip(tmp_path, pair):
    gt, whole, ignore, detections = pair
    rows = find_excluded(gt, whole, detections, ignore).assign(sequence="S0001")
    parquet, csv = write_flags(normalise_flags(rows), tmp_path)
    assert read_flags(parquet).equals(read_flags(csv))
    assert set(read_flags(csv)["kind"]) == {"excluded"}


# --- the real UAVDT GT --------------------------------------------------------------------


@pytest.mark.realdata
def test_check_counts_match_the_real_data(shared_gt_dir, tmp_path):
    """M0701: 18,631 whole-file boxes left out of the evaluation file, 17,849 more than a pixel
    from every edge (none in an ignore region); over the 50 sequences 34,978 and 31,429 (150
    of them in ignore regions)."""
    gt_dir = tmp_path / "GT"
    gt_dir.mkdir()
    for kind in ("gt", "gt_whole", "gt_ignore"):
        shutil.copyfile(shared_gt_dir / f"M0701_{kind}.txt", gt_dir / f"M0701_{kind}.txt")
    result = CliRunner().invoke(app, ["check", str(gt_dir)])
    assert result.exit_code == 0, result.output
    assert ("excluded from M0701_gt.txt: 17849 in view, 782 out of view at the border, "
            "0 in ignore regions, 18631 in all") in result.output
    totals = dict.fromkeys(("in_view", "at_border", "in_ignore", "total"), 0)
    for path in sorted(shared_gt_dir.glob("*_gt.txt")):
        sequence = path.name[:-len("_gt.txt")]
        ignore = shared_gt_dir / f"{sequence}_gt_ignore.txt"
        counts = excluded_counts(read_gt(path), read_gt(shared_gt_dir / f"{sequence}_gt_whole.txt"),
                                 read_gt(ignore) if ignore.is_file() else empty_gt("ignore"))
        for name, value in counts.items():
            totals[name] += value
    assert totals == {"in_view": 31279, "at_border": 3549, "in_ignore": 150, "total": 34978}
