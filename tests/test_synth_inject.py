"""Error injection on real UAVDT ground truth (the M0208 fixture, and all 50 sequences when the
shared copy is available), and the semi-real builder."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uavdt_refine.formats import empty_gt, format_gt, read_detections, read_gt, sort_gt
from uavdt_refine.layout import open_dataset
from uavdt_refine.synth import (
    ADDED_KINDS,
    INJECTED_COLUMNS,
    INJECTED_KINDS,
    MOVED_KINDS,
    REMOVED_KINDS,
    InjectionConfig,
    apply_injection,
    build_semireal,
    detections_of,
    inject_errors,
    one_box_per_object,
    read_injected,
)


def keys(table):
    return set(zip(table["frame"].astype(int), table["id"].astype(int), strict=True))


def boxes(table):
    return set(
        map(tuple, table[["frame", "id", "left", "top", "width", "height"]].to_numpy().tolist())
    )


def check_consistent(clean_whole, clean_gt, published_whole, published_gt, injected):
    """published = clean - (removed + drift) + (added + drifted), box for box, in both files."""
    true, shown = (injected[injected["kind"] == kind] for kind in MOVED_KINDS)
    removed = pd.concat([injected[injected["kind"].isin(REMOVED_KINDS)], true])
    added = pd.concat([injected[injected["kind"].isin(ADDED_KINDS)], shown])
    assert boxes(true) <= boxes(clean_gt) and keys(true) == keys(shown)
    assert boxes(removed) <= boxes(clean_whole)
    assert not (keys(added) & keys(clean_whole) - keys(shown))
    assert boxes(published_whole) == (boxes(clean_whole) - boxes(removed)) | boxes(added)
    assert boxes(published_gt) == (boxes(clean_gt) - boxes(removed)) | boxes(added)
    assert boxes(published_gt) <= boxes(published_whole)
    assert not published_whole.duplicated(["frame", "id"]).any()
    assert published_whole.equals(sort_gt(published_whole))


@pytest.fixture
def m0208(fixture_gt_dir):
    return (
        read_gt(fixture_gt_dir / "M0208_gt_whole.txt"),
        read_gt(fixture_gt_dir / "M0208_gt.txt"),
        read_gt(fixture_gt_dir / "M0208_gt_ignore.txt"),
    )


def test_every_error_kind_is_injected_into_real_gt_consistently(m0208):
    whole, gt, ignore = m0208
    published, injected = inject_errors(whole, seed=1, sequence="M0208", ignore=ignore)
    assert list(injected.columns) == list(INJECTED_COLUMNS)
    assert set(injected["kind"]) == set(INJECTED_KINDS)
    assert (injected["sequence"] == "M0208").all()
    check_consistent(whole, gt, published, apply_injection(gt, injected, "gt"), injected)
    # Same dtypes, and the published table writes back in the original integer style.
    assert published.dtypes.equals(whole.dtypes)
    assert ".0," not in format_gt(published, "whole")


def test_extensions_continue_the_track_just_before_its_start_or_after_its_end(m0208):
    whole, _, _ = m0208
    _, injected = inject_errors(whole, seed=2, sequence="M0208")
    first, last = whole.groupby("id")["frame"].min(), whole.groupby("id")["frame"].max()
    for kind, rows in injected[injected["kind"].isin(["early_start", "late_end"])].groupby(
        ["kind", "id"]
    ):
        frames = np.sort(rows["frame"].to_numpy())
        assert 5 <= len(frames) <= 40 and (np.diff(frames) == 1).all()
        if kind[0] == "early_start":
            assert frames[-1] == first[kind[1]] - 1 and frames[0] >= 1
        else:
            assert frames[0] == last[kind[1]] + 1 and frames[-1] <= whole["frame"].max()
        assert (rows["left"] >= 0).all() and (rows["left"] + rows["width"] <= 1024).all()
        assert (rows["top"] >= 0).all() and (rows["top"] + rows["height"] <= 540).all()


def test_spurious_tracks_sit_where_there_is_nothing_and_have_fresh_ids(m0208):
    whole, _, ignore = m0208
    _, injected = inject_errors(
        whole,
        seed=3,
        sequence="M0208",
        ignore=ignore,
        config=InjectionConfig(spurious_track_rate=0.3),
    )
    spurious = injected[injected["kind"] == "spurious_track"]
    assert spurious["id"].nunique() >= 2
    assert not set(spurious["id"]) & set(whole["id"])
    from sftrack.boxes import intersection_over_area, iou_matrix

    for frame, rows in spurious.groupby("frame"):
        box = rows[["left", "top", "width", "height"]].to_numpy()
        others = whole[whole["frame"] == frame][["left", "top", "width", "height"]].to_numpy()
        regions = ignore[ignore["frame"] == frame][["left", "top", "width", "height"]].to_numpy()
        assert iou_matrix(box, others).max(initial=0) == 0
        assert intersection_over_area(box, regions).max(initial=0) == 0


def test_gaps_are_holes_inside_tracks_and_missing_tracks_are_whole_tracks(m0208):
    whole, _, _ = m0208
    _, injected = inject_errors(whole, seed=4, sequence="M0208")
    for track, rows in injected[injected["kind"] == "gap"].groupby("id"):
        frames = whole[whole["id"] == track]["frame"]
        assert frames.min() < rows["frame"].min() and rows["frame"].max() < frames.max()
        assert 5 <= len(rows) <= 20
    for track, rows in injected[injected["kind"] == "missing_track"].groupby("id"):
        assert keys(rows) == keys(whole[whole["id"] == track])
    missing = injected[injected["kind"] == "missing_box"]
    assert missing.groupby("id").size().max() <= 3 * len(missing)
    track_level = injected[~injected["kind"].isin(["missing_box", "drifted"])]
    assert (track_level.groupby("id")["kind"].nunique() == 1).all()


def test_injection_is_deterministic_and_depends_on_seed_and_sequence(m0208):
    whole, _, _ = m0208
    first = inject_errors(whole, seed=5, sequence="M0208")[1]
    assert first.equals(inject_errors(whole, seed=5, sequence="M0208")[1])
    assert not first.equals(inject_errors(whole, seed=6, sequence="M0208")[1])


def test_an_empty_table_gets_no_errors():
    published, injected = inject_errors(empty_gt("whole"), seed=0, sequence="X")
    assert published.empty and injected.empty
    assert list(injected.columns) == list(INJECTED_COLUMNS)


def test_bad_injection_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="gap_length"):
        InjectionConfig(gap_length=(10, 2))
    with pytest.raises(ValueError, match="missing_box_rate"):
        InjectionConfig(missing_box_rate=2.0)
    with pytest.raises(ValueError, match="drift_rate"):
        InjectionConfig(drift_rate=-0.1)
    with pytest.raises(ValueError, match="drift_length"):
        InjectionConfig(drift_length=(40, 8))
    with pytest.raises(ValueError, match="drift_peak"):
        InjectionConfig(drift_peak=(0.0, 1.0))


def iou_rows(a: pd.DataFrame, b: pd.DataFrame) -> np.ndarray:
    from uavdt_refine.rules import iou_matrix_pairs

    columns = ["left", "top", "width", "height"]
    return iou_matrix_pairs(a[columns].to_numpy(float), b[columns].to_numpy(float))


def test_drift_slides_a_stretch_of_a_clean_track_away_and_back(m0208):
    whole, gt, ignore = m0208
    config = InjectionConfig(drift_rate=0.3)
    published, injected = inject_errors(whole, seed=2, sequence="M0208", ignore=ignore,
                                        config=config)
    check_consistent(whole, gt, published, apply_injection(gt, injected, "gt"), injected)
    true = injected[injected["kind"] == "drift"].reset_index(drop=True)
    shown = injected[injected["kind"] == "drifted"].reset_index(drop=True)
    assert true["id"].nunique() >= 2
    # The true boxes are the clean ones; the drifted ones are what the published GT shows.
    assert boxes(true) <= boxes(whole) and boxes(shown) <= boxes(published)
    assert keys(true) == keys(shown) and not (boxes(true) & boxes(shown))
    track_level = injected[injected["kind"].isin(["missing_track", "early_start", "late_end",
                                                  "gap"])]
    missing = injected[injected["kind"] == "missing_box"]
    for track, rows in true.groupby("id"):
        # No other error on a drifted track, but for missing boxes clear of the stretch.
        assert track not in set(track_level["id"])
        lost = missing[missing["id"] == track]["frame"].to_numpy()
        assert not ((lost >= rows["frame"].min() - 3) & (lost <= rows["frame"].max() + 3)).any()
        frames = whole[whole["id"] == track]["frame"].sort_values().to_numpy()
        stretch = np.sort(rows["frame"].to_numpy())
        assert stretch[0] > frames[2] and stretch[-1] < frames[-3]
        assert stretch[-1] - stretch[0] + 1 <= 40 and (np.diff(stretch) >= 1).all()
        iou = iou_rows(rows.sort_values("frame"), shown[shown["id"] == track].sort_values("frame"))
        assert iou.min() < 0.3  # the worst box has left the object
        assert iou[0] > 0.6 and iou[-1] > 0.6  # the ends are nearly right
        # Every box of a drifted track is in the evaluation file, so it can be scored.
        assert keys(rows) <= keys(gt)


def test_drift_leaves_the_other_injected_errors_as_they_were(m0208):
    whole, _, ignore = m0208
    _, fewer = inject_errors(whole, seed=4, sequence="M0208", ignore=ignore)
    _, more = inject_errors(whole, seed=4, sequence="M0208", ignore=ignore,
                            config=InjectionConfig(drift_rate=0.4, drift_length=(8, 12)))
    assert (more["kind"] == "drift").sum() > (fewer["kind"] == "drift").sum()
    others = [t[~t["kind"].isin(MOVED_KINDS)].reset_index(drop=True) for t in (fewer, more)]
    assert others[0].equals(others[1])
    again = inject_errors(whole, seed=4, sequence="M0208", ignore=ignore)[1]
    assert again.equals(fewer)


def tree_digest(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()


def test_semireal_root_from_the_real_fixture(tmp_path, fixture_gt_dir):
    before = tree_digest(fixture_gt_dir)
    out = build_semireal(fixture_gt_dir, tmp_path / "semi", seed=1, frame_counts={"M0208": 300})
    assert tree_digest(fixture_gt_dir) == before
    root = open_dataset(out)
    assert (
        root.sequences == ("M0208",)
        and not root.has_images("M0208")
        and root.unavailable_cues("M0208")
    )
    for kind in ("gt", "whole", "ignore"):
        name = f"M0208_gt{'' if kind == 'gt' else '_' + kind}.txt"
        assert (out / "truth" / "GT" / name).read_bytes() == (fixture_gt_dir / name).read_bytes()
    assert (root.gt_path("M0208", "ignore")).read_bytes() == (
        fixture_gt_dir / "M0208_gt_ignore.txt"
    ).read_bytes()
    injected = read_injected(out / "truth" / "injected.csv")
    assert (injected["kind"] == "drift").any()
    check_consistent(
        read_gt(fixture_gt_dir / "M0208_gt_whole.txt"),
        read_gt(fixture_gt_dir / "M0208_gt.txt"),
        read_gt(root.gt_path("M0208", "whole")),
        read_gt(root.gt_path("M0208", "gt")),
        injected,
    )
    detections = read_detections(root.detections_dir("synth") / "M0208.txt")
    sources = pd.read_csv(out / "truth" / "detection_sources.csv")
    assert len(sources) == len(detections) and detections["frame"].max() <= 300
    assert set(sources["source"]) & set(read_gt(fixture_gt_dir / "M0208_gt_whole.txt")["id"])
    assert (sources["source"] <= -2).any()
    motion = pd.read_csv(out / "truth" / "camera_motion.csv")
    assert len(motion) == 300
    second = build_semireal(fixture_gt_dir, tmp_path / "again", seed=1, frame_counts={"M0208": 300})
    assert tree_digest(second) == tree_digest(out)


def test_the_simulated_detector_sees_an_object_annotated_twice_once():
    def box(frame, ident, left):
        return {"frame": frame, "id": ident, "left": left, "top": 50.0, "width": 30.0,
                "height": 20.0}

    # Frame 1: tracks 1 (3 boxes long) and 2 (2 boxes) on one car (IoU 0.88), track 3 on that
    # car too but nearer 2 than 1, and track 4 alone. Frame 2: 1 and 2 apart; frame 3: 1 alone.
    truth = pd.DataFrame([box(1, 2, 101.0), box(1, 1, 100.0), box(1, 3, 103.0),
                          box(1, 4, 400.0), box(2, 1, 100.0), box(2, 2, 200.0),
                          box(3, 1, 100.0)])
    kept = one_box_per_object(truth)
    # The longest track keeps its box; 2 and 3 overlap it by >= 0.5 and yield, in row order.
    assert list(zip(kept["frame"], kept["id"], strict=True)) == [(1, 1), (1, 4), (2, 1), (2, 2),
                                                                 (3, 1)]
    assert one_box_per_object(truth.iloc[4:]).equals(truth.iloc[4:])
    detections = pd.DataFrame({"frame": [1, 1, 1, 1, 2], "source": [1, 2, -1, -3, 2],
                               "score": [0.9, 0.8, 0.3, 0.2, 0.7]})
    assert detections_of(detections, kept)["source"].tolist() == [1, -1, -3, 2]


@pytest.mark.realdata
def test_injection_is_consistent_on_all_real_sequences(shared_gt_dir):
    sequences = sorted(p.name[: -len("_gt.txt")] for p in shared_gt_dir.glob("*_gt.txt"))
    assert len(sequences) == 50
    kinds = set()
    for sequence in sequences:
        whole = read_gt(shared_gt_dir / f"{sequence}_gt_whole.txt")
        gt = read_gt(shared_gt_dir / f"{sequence}_gt.txt")
        ignore = read_gt(shared_gt_dir / f"{sequence}_gt_ignore.txt")
        published, injected = inject_errors(whole, seed=0, sequence=sequence, ignore=ignore)
        if whole.groupby("id").size().ge(20).sum() >= 8:
            # Some kinds can be impossible (e.g. no late end when every track leaves the view fast).
            assert len(set(injected["kind"])) >= 5, sequence
        kinds |= set(injected["kind"])
        check_consistent(whole, gt, published, apply_injection(gt, injected, "gt"), injected)
    assert kinds == set(INJECTED_KINDS)


@pytest.mark.realdata
def test_semireal_cli_on_two_real_sequences(tmp_path, shared_gt_dir):
    from typer.testing import CliRunner

    from uavdt_refine.cli import app

    gt = tmp_path / "GT"
    gt.mkdir()
    for sequence in ("M0203", "M0101"):
        for suffix in ("_gt.txt", "_gt_whole.txt", "_gt_ignore.txt"):
            (gt / f"{sequence}{suffix}").write_bytes(
                (shared_gt_dir / f"{sequence}{suffix}").read_bytes()
            )
    result = CliRunner().invoke(
        app, ["synth", str(tmp_path / "out"), "--from-gt", str(gt), "--split", "test", "-q"]
    )
    assert result.exit_code == 0, result.output
    root = open_dataset(tmp_path / "out")
    assert root.sequences == ("M0203",)
    motion = pd.read_csv(tmp_path / "out" / "truth" / "camera_motion.csv")
    assert len(motion) == 1007  # the manifest's frame count, not the last annotated frame
