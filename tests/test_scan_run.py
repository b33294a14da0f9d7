"""The scan end to end on a small hand-built dataset: outputs, failures, parallelism, CLI."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.flags import read_flags
from uavdt_refine.formats import write_detections, write_gt
from uavdt_refine.proposals import ProposalConfig
from uavdt_refine.scan import ScanConfig, load_config, run_scan

FRAMES = 60


def _gt_table(rows: list[tuple[int, int, float, float]]) -> pd.DataFrame:
    table = pd.DataFrame(rows, columns=["frame", "id", "left", "top"])
    table["width"], table["height"] = 30.0, 20.0
    table["flag"], table["flag2"], table["flag3"] = 1, 1, -1
    return table.sort_values(["id", "frame"], ignore_index=True)


def make_root(base: Path, sequences=("S0001", "S0002"), images: bool = False,
              pan: int = 0) -> Path:
    """Three objects per sequence, all detected; the published GT lacks object 3 (a missing
    track) and holds a track nothing supports (id 9, spurious). ``pan``: with images, the
    camera pans right by that many pixels a frame (the ground moves left; the cars are drawn
    where the boxes are)."""
    root = base / "root"
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    det_dir = root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_test"
    gt_dir.mkdir(parents=True)
    det_dir.mkdir(parents=True)
    rng = np.random.default_rng(1)
    for number, sequence in enumerate(sequences):
        truth = [(f, i, 100.0 + 150 * i + (1.5 + number) * f, 80.0 + 100 * i)
                 for i in (1, 2, 3) for f in range(1, FRAMES + 1)]
        published = [r for r in truth if r[1] != 3]
        published += [(f, 9, 700.0, 450.0) for f in range(10, 50)]
        write_gt(_gt_table(published), gt_dir / f"{sequence}_gt.txt", "gt")
        write_gt(_gt_table([])[:0], gt_dir / f"{sequence}_gt_ignore.txt", "ignore")
        detections = pd.DataFrame(truth, columns=["frame", "id", "left", "top"])
        detections["left"] += rng.normal(0, 0.5, len(detections))
        detections["width"], detections["height"] = 30.0, 20.0
        detections["score"] = rng.uniform(0.6, 0.9, len(detections)).round(3)
        detections["category"] = 1
        write_detections(detections.sort_values("frame", kind="stable"),
                         det_dir / f"{sequence}.txt")
        if images:
            import cv2

            folder = root / "UAV-benchmark-M" / sequence
            folder.mkdir(parents=True)
            # A textured, still ground: the scan measures the camera's motion from the frames
            # (on a flat background only the cars, all moving alike, would give it corners).
            width = 1024 + pan * FRAMES
            ground = cv2.resize(rng.uniform(40, 140, (54, width // 10, 3)).astype(np.float32),
                                (width, 540), interpolation=cv2.INTER_CUBIC).astype(np.uint8)
            for frame in range(1, FRAMES + 1):
                image = ground[:, pan * (frame - 1):pan * (frame - 1) + 1024].copy()
                for _, ident, left, top in [r for r in truth if r[0] == frame]:
                    cv2.rectangle(image, (int(left), int(top)), (int(left) + 30, int(top) + 20),
                                  (40 * ident, 200, 255 - 40 * ident), -1)
                cv2.imwrite(str(folder / f"img{frame:06d}.jpg"), image)
    return root


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return make_root(tmp_path)


def test_scan_writes_every_output_and_finds_the_missing_and_spurious_tracks(root, tmp_path):
    out = tmp_path / "out"
    summary = run_scan(root, out, progress=False)
    flags = read_flags(out / "flags.parquet")
    assert flags.equals(read_flags(out / "flags.csv"))
    for sequence in ("S0001", "S0002"):
        rows = flags[flags["sequence"] == sequence]
        missing = rows[rows["kind"] == "missing"]
        # object 3 lives at top 380 for all 60 frames
        assert (missing["top"].between(370, 390)).sum() >= 55
        spurious = rows[rows["kind"] == "spurious"]
        assert set(spurious["gt_id"]) == {9} and len(spurious) == 40
    assert flags["group"].is_unique is False
    assert not flags.groupby("group")["sequence"].nunique().gt(1).any()
    assert list(flags["flag_id"]) == list(range(len(flags)))
    assert summary["counts"]["boxes"]["missing"] == int((flags["kind"] == "missing").sum())
    assert summary["failed"] == {}
    assert summary["inputs"]["gt_sha256"] and summary["version"]
    assert json.loads((out / "summary.json").read_text()) == summary
    proposals = pd.read_parquet(out / "proposals.parquet")
    assert {"sequence", "frame", "track_id", "left", "top", "width", "height", "score",
            "category"} <= set(proposals.columns)
    assert set(proposals["sequence"]) == {"S0001", "S0002"}
    report = (out / "report.html").read_text()
    assert "<svg" in report and "S0002" in report
    assert not re.search(r"(src|href)=[\"']https?:", report)


def test_a_failing_sequence_is_reported_and_the_others_are_still_written(root, tmp_path):
    bad = root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_test" / "S0002.txt"
    lines = bad.read_text().splitlines()
    lines[4] = "5,-1,10,oops,3,3,0.5,1,-1"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["scan", str(root), "--out", str(out), "--quiet"])
    assert result.exit_code == 1
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["failed"]) == ["S0002"]
    assert "S0002.txt:5" in summary["failed"]["S0002"] and "oops" in summary["failed"]["S0002"]
    flags = read_flags(out / "flags.parquet")
    assert set(flags["sequence"]) == {"S0001"}
    assert "S0002" in (out / "report.html").read_text()


def test_parallel_scan_gives_the_same_flags_as_a_serial_one(root, tmp_path):
    run_scan(root, tmp_path / "serial", progress=False, report=False)
    run_scan(root, tmp_path / "parallel", jobs=2, progress=False, report=False)
    serial = read_flags(tmp_path / "serial" / "flags.parquet")
    parallel = read_flags(tmp_path / "parallel" / "flags.parquet")
    pd.testing.assert_frame_equal(serial, parallel)


def test_sequence_selection_and_gt_whole_option(root, tmp_path):
    gt_dir = root / "UAV-benchmark-MOTD_v1.0" / "GT"
    whole = pd.read_csv(gt_dir / "S0001_gt.txt", header=None)
    whole[8] = 1
    whole.to_csv(gt_dir / "S0001_gt_whole.txt", header=False, index=False)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["scan", str(root), "--out", str(out), "--quiet",
                                      "--sequences", "S0001", "--gt", "whole"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sequences"] == ["S0001"] and summary["gt_kind"] == "whole"
    assert set(read_flags(out / "flags.parquet")["category"]) >= {1}


def test_cli_reports_bad_input_in_one_line_with_exit_code_two(root, tmp_path):
    runner = CliRunner()
    result = runner.invoke(app, ["scan", str(root), "--out", str(tmp_path / "o"),
                                 "--sequences", "NOPE"])
    assert result.exit_code == 2 and "NOPE" in result.output
    config = tmp_path / "bad.toml"
    config.write_text("[rules]\ncover_iou = 3\n")
    result = runner.invoke(app, ["scan", str(root), "--out", str(tmp_path / "o"),
                                 "--config", str(config)])
    assert result.exit_code == 2 and "cover_iou" in result.output


def test_config_file_sections_override_defaults(tmp_path):
    path = tmp_path / "scan.toml"
    path.write_text('[proposals]\nmin_detections = 7\n[proposals.tracker_overrides]\n'
                    'high_threshold = 0.6\n[rules]\nmin_missing_score = 0.2\n'
                    '[scan]\ngt_kind = "whole"\n')
    config = load_config(path)
    assert config.proposals.min_detections == 7
    overrides = dict(config.proposals.tracker_overrides)
    assert overrides["high_threshold"] == 0.6
    assert overrides["first_match_max_cost"] == dict(ProposalConfig.tracker_overrides)[
        "first_match_max_cost"]
    assert config.rules.min_missing_score == 0.2 and config.gt_kind == "whole"
    assert ScanConfig.from_dict(config.as_dict()) == config


@pytest.mark.parametrize("value", [-1.0, "big"])
def test_a_bad_frame_budget_is_refused_by_name(value):
    with pytest.raises(ValueError, match="frame_cache_mb"):
        ScanConfig(frame_cache_mb=value)


def test_report_has_thumbnails_when_frames_exist(tmp_path):
    root = make_root(tmp_path, sequences=("S0001",), images=True)
    out = tmp_path / "out"
    summary = run_scan(root, out, progress=False)
    assert summary["per_sequence"]["S0001"]["images_used"] is True
    report = (out / "report.html").read_text()
    assert report.count("data:image/jpeg;base64,") >= 2


@pytest.mark.parametrize("compensation", ["similarity", "none"])
def test_the_scene_motion_is_measured_once_per_frame(tmp_path, monkeypatch, compensation):
    """The rules' scene motion comes from the tracker's own camera-motion estimates; a tracker
    configured without compensation measures none, and then the scan measures it instead."""
    import uavdt_refine.proposals as proposals
    from sftrack.camera_motion import CameraMotionEstimator

    root = make_root(tmp_path, sequences=("S0001",), images=True, pan=2)
    measured, scenes = [0], []
    estimate = CameraMotionEstimator.update
    monkeypatch.setattr(CameraMotionEstimator, "update",
                        lambda self, frame: measured.__setitem__(0, measured[0] + 1)
                        or estimate(self, frame))
    from_matrices = proposals.scene_motion_from_matrices
    monkeypatch.setattr(proposals, "scene_motion_from_matrices",
                        lambda matrices: scenes.append(matrices.copy()) or from_matrices(matrices))
    default = ScanConfig().proposals
    overrides = {**dict(default.tracker_overrides), "camera_motion": compensation}
    config = ScanConfig(proposals=dataclasses.replace(
        default, tracker_overrides=tuple(sorted(overrides.items()))))
    run_scan(root, tmp_path / "out", config=config, progress=False, report=False)
    assert measured[0] == FRAMES
    (matrices,) = scenes
    # Frame k's entry maps frame k-1 onto frame k: the ground moved 2 px left.
    assert np.allclose(matrices[2:FRAMES + 1, :, :2], np.eye(2), atol=0.01)
    assert np.allclose(matrices[2:FRAMES + 1, 0, 2], -2.0, atol=0.2)
    assert np.allclose(matrices[2:FRAMES + 1, 1, 2], 0.0, atol=0.2)


def test_scans_with_and_without_images_apply_their_own_score_floors(tmp_path):
    """Object 3 is a missing track: a floor of 1 hides it only in the mode it is set for."""
    root = make_root(tmp_path, sequences=("S0001",), images=True)
    defaults = ScanConfig()
    missing = {}
    for images in (True, False):
        for setting in (None, "min_missing_score_images", "min_missing_score"):
            rules = defaults.rules if setting is None else dataclasses.replace(
                defaults.rules, **{setting: 1.0})
            out = tmp_path / f"out_{images}_{setting}"
            run_scan(root, out, use_images=images, progress=False, report=False,
                     config=dataclasses.replace(defaults, rules=rules))
            flags = read_flags(out / "flags.parquet")
            missing[images, setting] = int((flags["kind"] == "missing").sum())
    assert missing[True, None] > 0 and missing[False, None] > 0
    assert missing[True, "min_missing_score_images"] == 0 == missing[False, "min_missing_score"]
    assert missing[True, "min_missing_score"] == missing[True, None]
    assert missing[False, "min_missing_score_images"] == missing[False, None]


def test_with_frames_linked_flags_carry_appearance_evidence(tmp_path):
    root = make_root(tmp_path, sequences=("S0001",), images=True)
    gt_file = root / "UAV-benchmark-MOTD_v1.0" / "GT" / "S0001_gt.txt"
    lines = gt_file.read_text().splitlines()
    # Punch a hole into GT track 1 (frames 20-24): a gap the tracker bridges.
    kept = [line for line in lines if not (line.split(",")[1] == "1"
                                            and 20 <= int(line.split(",")[0]) <= 24)]
    gt_file.write_text("\n".join(kept) + "\n")
    out = tmp_path / "out"
    run_scan(root, out, progress=False)
    flags = read_flags(out / "flags.parquet")
    gap = flags[flags["kind"] == "gap"]
    assert list(gap["frame"]) == [20, 21, 22, 23, 24]
    similarity = [json.loads(e)["appearance_similarity"] for e in gap["evidence"]]
    # The bridged boxes show the same painted car as the rest of its track.
    assert min(similarity) > 0.8


def test_with_frames_an_over_long_track_on_background_scores_higher(tmp_path):
    root = make_root(tmp_path, sequences=("S0001",), images=True)
    gt_file = root / "UAV-benchmark-MOTD_v1.0" / "GT" / "S0001_gt.txt"
    # The last 8 boxes of track 2 sit on empty ground (where no car is painted or detected).
    rows = [line.split(",") for line in gt_file.read_text().splitlines()]
    for row in rows:
        if row[1] == "2" and int(row[0]) > FRAMES - 8:
            row[3] = "480"
            row[2] = "700"
    gt_file.write_text("\n".join(",".join(row) for row in rows) + "\n")
    scores = {}
    defaults = ScanConfig()
    config = dataclasses.replace(defaults, rules=dataclasses.replace(
        defaults.rules, min_removal_score=0.0, min_removal_score_images=0.0))
    for images in (True, False):
        out = tmp_path / f"out_{images}"
        run_scan(root, out, use_images=images, progress=False, report=False, config=config)
        flags = read_flags(out / "flags.parquet")
        end = flags[(flags["kind"] == "out_of_span") & (flags["gt_id"] == 2)]
        assert list(end["frame"]) == list(range(FRAMES - 7, FRAMES + 1))
        scores[images] = end["score"].to_numpy()
        if images:
            similarity = json.loads(end["evidence"].iloc[0])["appearance_similarity"]
            assert similarity < 0.5
    assert (scores[True] > scores[False]).all()


def test_each_frame_is_decoded_once_and_the_budget_does_not_change_the_flags(tmp_path):
    """With images the tracker, the proposal followers and the appearance cues read the same
    frames in colour, the hole followers in grey: kept decoded, each is read from disk once in
    colour and at most once in grey; a budget too small to keep them makes the scan decode
    again, with the same result. Every flag's evidence is strict JSON (no NaN)."""
    root = make_root(tmp_path, sequences=("S0001",), images=True)
    gt_file = root / "UAV-benchmark-MOTD_v1.0" / "GT" / "S0001_gt.txt"
    # A hole in GT track 1 (frames 20-24) and its last 10 boxes gone: a gap and a missing end
    # for the later passes to look at.
    gt_file.write_text("".join(
        line + "\n" for line in gt_file.read_text().splitlines()
        if not (line.split(",")[1] == "1" and (20 <= int(line.split(",")[0]) <= 24
                                               or int(line.split(",")[0]) > FRAMES - 10))))
    outputs = {}
    for budget in (1024.0, 0.0):
        out = tmp_path / f"out_{budget}"
        summary = run_scan(root, out, config=ScanConfig(frame_cache_mb=budget), progress=False,
                           report=False)
        stats = summary["per_sequence"]["S0001"]
        outputs[budget] = (read_flags(out / "flags.parquet"),
                           pd.read_parquet(out / "proposals.parquet"), stats)
    kept, none = outputs[1024.0][2], outputs[0.0][2]
    # Every frame once in colour (the tracker's), a few again in grey; the rest are kept.
    assert FRAMES <= kept["frames_decoded"] < kept["frame_reads"] - 5
    assert none["frames_decoded"] == none["frame_reads"] == kept["frame_reads"]
    pd.testing.assert_frame_equal(outputs[1024.0][0], outputs[0.0][0])
    pd.testing.assert_frame_equal(outputs[1024.0][1], outputs[0.0][1])

    def no_constants(name: str):
        raise AssertionError(f"evidence holds {name}")

    flags = outputs[1024.0][0]
    assert {"gap", "missing"} <= set(flags["kind"])
    for text in flags["evidence"]:
        assert isinstance(json.loads(text, parse_constant=no_constants), dict)


def test_kept_frames_stay_within_the_budget_and_cannot_be_changed(tmp_path):
    import cv2

    from uavdt_refine.layout import open_dataset
    from uavdt_refine.scan import SequenceFrames

    root = make_root(tmp_path, sequences=("S0001",), images=True)
    dataset = open_dataset(root)
    size = cv2.imread(str(dataset.image_path("S0001", 1))).nbytes
    frames = SequenceFrames(dataset, "S0001", budget_mb=2.5 * size / 2**20)
    first = frames.read(1)
    with pytest.raises(ValueError, match="read-only"):
        first[0, 0] = 0
    frames.read(2)
    assert frames.read(1) is first and frames.decodes == 2
    frames.read(3)  # over the budget: frame 2, the least recently used, goes
    assert frames.decodes == 3
    frames.read(1)
    assert frames.decodes == 3
    frames.read(2)
    assert frames.decodes == 4
    grey = frames.read_grey(2)  # a third of a colour frame: still within the budget
    assert np.array_equal(grey, cv2.imread(str(dataset.image_path("S0001", 2)),
                                           cv2.IMREAD_GRAYSCALE))
    assert frames.decodes == 5 and frames.read(1) is first and frames.read(2) is not None
    assert frames.decodes == 5
    assert frames.read(FRAMES + 5) is None and frames.read_grey(FRAMES + 5) is None


def test_detections_are_named_with_or_without_the_det_prefix(root):
    from uavdt_refine.layout import open_dataset
    from uavdt_refine.scan import resolve_detections

    dataset = open_dataset(root)
    (name, folder), = dataset.detections_dirs.items()
    assert resolve_detections(dataset, name) == folder
    assert resolve_detections(dataset, f"det_{name}") == folder
    with pytest.raises(ValueError, match=f"det_{name}"):
        resolve_detections(dataset, "det_OTHER")
