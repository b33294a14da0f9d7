"""tools/plain_flagger.py on a tiny hand-made root: a dropped track, a spurious one, an early
start."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scenes import track

from uavdt_refine.flags import FLAG_COLUMNS, read_flags
from uavdt_refine.formats import empty_gt, write_detections, write_gt
from uavdt_refine.layout import DETECTIONS_FOLDER, GT_FOLDER, MOTD_FOLDER

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import plain_flagger  # noqa: E402

FRAMES = 60


def gt_rows(table: pd.DataFrame) -> pd.DataFrame:
    return table.assign(flag=1, flag2=1, flag3=-1)


def whole_rows(table: pd.DataFrame) -> pd.DataFrame:
    return table.assign(out_of_view=1, occlusion=1, category=1)


def make_root(root: Path) -> dict[str, pd.DataFrame]:
    kept = track(1, range(1, FRAMES + 1), 100, 100, vx=2.0, w=40, h=24)
    dropped = track(2, range(1, FRAMES + 1), 700, 300, vx=-2.0, w=40, h=24)
    # The annotators start track 1 eight frames early, where nothing is yet: the detector
    # first sees the car at frame 9.
    early = track(1, range(1, 9), 60, 100, vx=2.0, w=40, h=24)
    kept = kept[kept["frame"] > 8]
    spurious = track(3, range(10, 40), 500, 60, vx=0.0, w=40, h=24)
    detected = pd.concat([kept, dropped], ignore_index=True)
    detections = pd.DataFrame({
        "frame": detected["frame"], "left": detected["left"] + 0.5, "top": detected["top"],
        "width": detected["width"], "height": detected["height"], "score": 0.9,
        "category": 1})
    published = pd.concat([early, kept, spurious], ignore_index=True)
    gt_dir = root / MOTD_FOLDER / GT_FOLDER
    write_gt(gt_rows(published), gt_dir / "S0101_gt.txt", "gt")
    write_gt(whole_rows(published), gt_dir / "S0101_gt_whole.txt", "whole")
    write_gt(empty_gt("ignore"), gt_dir / "S0101_gt_ignore.txt", "ignore")
    write_detections(detections.sort_values("frame", kind="stable"),
                     root / MOTD_FOLDER / DETECTIONS_FOLDER / "det_test" / "S0101.txt")
    return {"dropped": dropped, "spurious": spurious, "early": early}


def test_plain_flagger_finds_a_dropped_and_a_spurious_track(tmp_path):
    parts = make_root(tmp_path / "root")
    assert plain_flagger.main([str(tmp_path / "root"), "--out", str(tmp_path / "out")]) == 0
    flags = read_flags(tmp_path / "out" / "flags.parquet")
    assert tuple(flags.columns) == FLAG_COLUMNS
    assert (flags["score"] == 1.0).all()

    missing = flags[flags["kind"] == "missing"]
    # The dropped track, box for box once its track is confirmed, and nothing else.
    assert len(missing) >= FRAMES - 5
    assert missing["group"].nunique() == 1
    dropped = parts["dropped"].set_index("frame")
    near = np.abs(missing["left"].to_numpy() - 0.5
                  - dropped.loc[missing["frame"], "left"].to_numpy())
    assert near.max() < 1e-6

    spurious = flags[flags["kind"] == "spurious"]
    assert set(spurious["gt_id"]) == {3}
    assert sorted(spurious["frame"]) == sorted(parts["spurious"]["frame"])

    out_of_span = flags[flags["kind"] == "out_of_span"]
    assert set(out_of_span["gt_id"]) == {1}
    assert sorted(out_of_span["frame"]) == list(range(1, 9))
    # Groups are unique: one per run.
    assert flags.groupby("group")["kind"].nunique().max() == 1


def test_the_bench_scores_plain_flags_and_counts_skipped_tracks_as_additions(tmp_path):
    from scan_truth import evaluate

    from uavdt_refine.flags import write_flags
    from uavdt_refine.rules import RulesConfig
    from uavdt_refine.synth import build_semireal, read_injected

    fixture = Path(__file__).parent / "fixtures" / "M0208"
    root = build_semireal(fixture, tmp_path / "semi", seed=1, frame_counts={"M0208": 300},
                          family="skipped-parked")
    write_flags(plain_flagger.plain_flags(root), tmp_path / "out")
    figures = evaluate(root, tmp_path / "out", RulesConfig())
    injected = read_injected(root / "truth" / "injected.csv")
    excluded = int((injected["kind"] == "excluded_track").sum())
    assert excluded > 0
    assert "excluded_track" in figures["missing"]["recall_by_injected_kind"]
    # Every injected box the published gt file lacks is to be added back (those inside an
    # ignore region are counted apart).
    to_add = injected["kind"].isin(["missing_box", "missing_track", "gap", "excluded_track"])
    assert figures["missing"]["injected_boxes"] + figures["missing"]["ignore_region_boxes"] == \
        int(to_add.sum())
    # No drift flags: the curve of nothing is empty, not an error.
    assert figures["drift"]["flags"] == 0
