"""End to end on a synthetic dataset: flags for exactly the injected errors, accepted in a review
journal, exported; the diff of the export against the synthetic truth is empty."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.diff import diff_gt_dirs
from uavdt_refine.flags import normalise_flags, write_flags
from uavdt_refine.formats import read_gt
from uavdt_refine.journal import Journal
from uavdt_refine.synth import read_injected, synthesize_dataset

FLAG_KIND = {"missing_box": "missing", "missing_track": "missing", "gap": "gap",
             "early_start": "out_of_span", "late_end": "out_of_span",
             "spurious_track": "spurious", "drift": "drift"}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    return synthesize_dataset(tmp_path_factory.mktemp("synth") / "root", sequences=2, frames=120,
                              seed=3, images=False)


def flags_for_injected(root: Path) -> pd.DataFrame:
    """One flag per injected box, as a perfect scan would raise them: removed truth boxes become
    missing / gap flags (a whole missing track has no GT id: one group for the track), added
    boxes become out_of_span / spurious flags on their GT track, drifted boxes drift flags with
    the true box."""
    injected = read_injected(root / "truth" / "injected.csv")
    injected = injected[injected["kind"] != "drifted"]
    truth_whole = {}
    for sequence in injected["sequence"].unique():
        truth_whole[sequence] = read_gt(root / "truth" / "GT" / f"{sequence}_gt_whole.txt")
    rows = []
    groups: dict[tuple, int] = {}
    for number, item in enumerate(injected.itertuples(index=False)):
        whole = truth_whole[item.sequence]
        match = whole[(whole["frame"] == item.frame) & (whole["id"] == item.id)]
        whole_track = item.kind == "missing_track"
        group_key = (item.sequence, item.id, item.kind) if item.kind != "missing_box" \
            else (item.sequence, item.id, item.kind, item.frame)
        groups.setdefault(group_key, len(groups))
        rows.append({
            "flag_id": number, "sequence": item.sequence, "frame": item.frame,
            "kind": FLAG_KIND[item.kind], "left": item.left, "top": item.top,
            "width": item.width, "height": item.height,
            "gt_id": -1 if whole_track else item.id, "proposal_id": -1,
            "group": groups[group_key], "score": 0.9,
            "category": int(match["category"].iloc[0]) if len(match) else -1,
            "evidence": "{}",
        })
    return normalise_flags(pd.DataFrame(rows))


def test_accepting_exactly_the_injected_errors_restores_the_truth(synthetic, tmp_path):
    root = synthetic
    published_vs_truth = diff_gt_dirs(root, root / "truth" / "GT").total()
    assert published_vs_truth.boxes_added and published_vs_truth.boxes_removed
    flags = flags_for_injected(root)
    flags_path, _ = write_flags(flags, tmp_path / "scan")
    journal_path = tmp_path / "review.db"

    # The reviewer accepts every flag; where a restored box was partly out of view or occluded
    # in the truth, they edit its attributes (export's defaults are "in view, not occluded").
    truth = {s: read_gt(root / "truth" / "GT" / f"{s}_gt_whole.txt")
             for s in flags["sequence"].unique()}
    decisions = []
    for flag in flags.itertuples(index=False):
        whole = truth[flag.sequence]
        match = whole[(whole["frame"] == flag.frame) & (whole["id"] == (
            flag.gt_id if flag.gt_id >= 0 else -10))]
        if flag.kind in ("missing", "gap"):
            source = whole[(whole["frame"] == flag.frame) & (whole["left"] == flag.left)
                           & (whole["top"] == flag.top)]
            attributes = source.iloc[0][["out_of_view", "occlusion", "category"]].astype(int)
            if tuple(attributes) != (1, 1, int(attributes["category"])) or match.empty:
                decisions.append({"action": "edit", "sequence": flag.sequence,
                                  "flag_id": int(flag.flag_id),
                                  "payload": {"left": flag.left, "top": flag.top,
                                              "width": flag.width, "height": flag.height,
                                              **{k: int(v) for k, v in attributes.items()}}})
                continue
        decisions.append({"action": "accept", "sequence": flag.sequence,
                          "flag_id": int(flag.flag_id)})
    with Journal.open_for(journal_path, flags_path=flags_path, dataset_root=root) as journal:
        journal.record_many(decisions, reviewer="tester")

    out = tmp_path / "refined"
    result = CliRunner().invoke(app, ["export", str(root), "--journal", str(journal_path),
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "skipped" not in result.output
    for kind in ("gt", "whole"):
        total = diff_gt_dirs(out, root / "truth" / "GT", kind=kind).total()
        assert (total.boxes_added, total.boxes_removed, total.boxes_moved,
                total.frames_touched) == (0, 0, 0, 0), kind
        assert total.tracks_before == total.tracks_after, kind
    # The published-vs-export diff is the injected errors, box for box; a drifted box counts as
    # moved even where it overlaps its true box by IoU < 0.5, since it stays in its track.
    injected = read_injected(root / "truth" / "injected.csv")
    assert (drift_overlap(injected) < 0.5).any()
    restored = diff_gt_dirs(root, out, kind="whole").total()
    assert restored.boxes_added == int(injected["kind"].isin(
        ["missing_box", "missing_track", "gap"]).sum())
    assert restored.boxes_removed == int(injected["kind"].isin(
        ["early_start", "late_end", "spurious_track"]).sum())
    assert restored.boxes_moved == int((injected["kind"] == "drift").sum())
    # Whole attributes are restored too, not just the boxes.
    for sequence, whole in truth.items():
        exported = read_gt(out / "GT" / f"{sequence}_gt_whole.txt")
        key = ["frame", "left", "top", "width", "height"]
        merged = exported.merge(whole, on=key, suffixes=("", "_truth"))
        assert len(merged) == len(whole)
        for name in ("out_of_view", "occlusion", "category"):
            assert np.array_equal(merged[name], merged[f"{name}_truth"]), (sequence, name)


def drift_overlap(injected: pd.DataFrame) -> np.ndarray:
    """IoU of each injected drift box (true) with its published (drifted) box."""
    from uavdt_refine.rules import iou_matrix_pairs

    boxes = ["left", "top", "width", "height"]
    true = injected[injected["kind"] == "drift"]
    shown = injected[injected["kind"] == "drifted"].set_index(["sequence", "frame", "id"])
    shown = shown.loc[list(zip(true["sequence"], true["frame"], true["id"], strict=True)), boxes]
    return iou_matrix_pairs(true[boxes].to_numpy(float), shown.to_numpy(float))


def test_auto_accept_batch_export_from_scan_free_flags(synthetic, tmp_path):
    """Batch mode: no journal yet, --flags creates it, --auto-accept takes every flag."""
    flags_path, _ = write_flags(flags_for_injected(synthetic), tmp_path / "scan")
    out = tmp_path / "refined"
    result = CliRunner().invoke(app, ["export", str(synthetic), "--journal",
                                      str(tmp_path / "batch.db"), "--flags", str(flags_path),
                                      "--auto-accept", "0.5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    total = diff_gt_dirs(out, synthetic / "truth" / "GT", kind="whole").total()
    assert (total.boxes_added, total.boxes_removed, total.boxes_moved) == (0, 0, 0)


def test_scan_then_accept_the_flags_that_match_injected_errors(synthetic, tmp_path):
    """The real workflow: scan, accept (correcting the box, as a reviewer would) exactly the flags
    that match an injected error, reject the rest, export. The export then differs from the truth
    by exactly the injected boxes the scan did not flag."""
    from sftrack.matching import match_boxes_per_frame
    from uavdt_refine.flags import read_flags
    from uavdt_refine.scan import run_scan

    run_scan(synthetic, tmp_path / "scan", progress=False, report=False)
    flags_path = tmp_path / "scan" / "flags.parquet"
    flags = read_flags(flags_path)
    injected = read_injected(synthetic / "truth" / "injected.csv")
    sequences = sorted(injected["sequence"].unique())
    offset = {name: index * 1_000_000 for index, name in enumerate(sequences)}
    truth = {s: read_gt(synthetic / "truth" / "GT" / f"{s}_gt_whole.txt") for s in sequences}
    boxes = ["left", "top", "width", "height"]

    # Removals: the flag names the GT box (frame, gt_id) that an injected addition put there.
    removals = flags[flags["kind"].isin(["out_of_span", "spurious"])]
    added_kinds = injected[injected["kind"].isin(["early_start", "late_end", "spurious_track"])]
    hits = removals.merge(added_kinds, left_on=["sequence", "frame", "gt_id"],
                          right_on=["sequence", "frame", "id"], suffixes=("", "_injected"))
    decisions = [{"action": "accept", "sequence": row.sequence, "flag_id": int(row.flag_id)}
                 for row in hits.itertuples()]
    # Additions: a flag matches a removed truth box of its frame by IoU (one to one).
    adds = flags[flags["kind"].isin(["missing", "gap"])].reset_index(drop=True)
    removed_kinds = injected[injected["kind"].isin(["missing_box", "missing_track", "gap"])]
    removed_kinds = removed_kinds.reset_index(drop=True)
    index_a, index_b, _ = match_boxes_per_frame(
        adds["frame"].to_numpy() + adds["sequence"].map(offset).to_numpy(),
        adds[boxes].to_numpy(),
        removed_kinds["frame"].to_numpy() + removed_kinds["sequence"].map(offset).to_numpy(),
        removed_kinds[boxes].to_numpy())
    same_sequence = adds["sequence"].to_numpy()[index_a] == removed_kinds["sequence"].to_numpy()[
        index_b]
    assert same_sequence.all()
    for a, b in zip(index_a, index_b, strict=True):
        flag, error = adds.iloc[a], removed_kinds.iloc[b]
        whole = truth[error["sequence"]]
        source = whole[(whole["frame"] == error["frame"]) & (whole["id"] == error["id"])].iloc[0]
        decisions.append({"action": "edit", "sequence": flag["sequence"],
                          "flag_id": int(flag["flag_id"]),
                          "payload": {**{k: float(error[k]) for k in boxes},
                                      "id": int(error["id"]),
                                      **{k: int(source[k])
                                         for k in ("out_of_view", "occlusion", "category")}}})
    # Drift: a flag on a drifted (frame, id) is corrected to the true box.
    moved = injected[injected["kind"] == "drift"]
    drift_hits = flags[flags["kind"] == "drift"].merge(
        moved, left_on=["sequence", "frame", "gt_id"], right_on=["sequence", "frame", "id"],
        suffixes=("", "_true"))
    decisions += [{"action": "edit", "sequence": row.sequence, "flag_id": int(row.flag_id),
                   "payload": {k: float(getattr(row, f"{k}_true")) for k in boxes}}
                  for row in drift_hits.itertuples()]
    decided = {d["flag_id"] for d in decisions}
    decisions += [{"action": "reject", "sequence": row.sequence, "flag_id": int(row.flag_id)}
                  for row in flags.itertuples() if int(row.flag_id) not in decided]
    assert len(hits) and len(index_a), "the scan should find some of the injected errors"
    assert len(drift_hits), "the scan should find some of the drifted boxes"
    journal_path = tmp_path / "review.db"
    with Journal.open_for(journal_path, flags_path=flags_path, dataset_root=synthetic) as journal:
        journal.record_many(decisions, reviewer="tester")

    out = tmp_path / "refined"
    result = CliRunner().invoke(app, ["export", str(synthetic), "--journal", str(journal_path),
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "skipped" not in result.output
    remaining = diff_gt_dirs(out, synthetic / "truth" / "GT", kind="whole").total()
    # What is left is exactly the errors not corrected: the unflagged additions and removals,
    # and the drifted boxes without a drift flag (moved, however far, since they stay in their
    # tracks).
    fixed = pd.MultiIndex.from_frame(drift_hits[["sequence", "frame", "gt_id"]])
    left = ~pd.MultiIndex.from_frame(moved[["sequence", "frame", "id"]]).isin(fixed)
    assert remaining.boxes_moved == int(left.sum())
    assert remaining.boxes_added == len(removed_kinds) - len(index_a)
    assert remaining.boxes_removed == len(added_kinds) - len(hits)
