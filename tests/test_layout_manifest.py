"""Dataset roots are discovered in each accepted shape; the manifest catches altered copies."""

from __future__ import annotations

import shutil

import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.layout import DatasetError, check_sequence_name, open_dataset, validate_dataset
from uavdt_refine.manifest import load_manifest, verify_dataset


def make_root(tmp_path, fixture_gt_dir):
    gt = tmp_path / "UAV-benchmark-MOTD_v1.0" / "GT"
    shutil.copytree(fixture_gt_dir, gt)
    return tmp_path, gt


def test_full_layout_is_discovered(tmp_path, fixture_gt_dir):
    root, gt = make_root(tmp_path, fixture_gt_dir)
    (root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_frcnn").mkdir(parents=True)
    (root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_frcnn" / "M0208.txt").write_text("")
    (root / "UAV-benchmark-M" / "M0208").mkdir(parents=True)
    (root / "UAV-benchmark-M" / "M0208" / "img000001.jpg").write_bytes(b"")
    dataset = open_dataset(root)
    assert dataset.sequences == ("M0208",)
    assert dataset.gt_dir == gt.resolve()
    assert dataset.detections_dir() == (gt.parent / "RES_DET" / "det_frcnn").resolve()
    assert dataset.has_images("M0208") and dataset.unavailable_cues("M0208") == ()
    assert dataset.image_path("M0208", 7).name == "img000007.jpg"
    assert validate_dataset(dataset) == []


def test_gt_only_root_is_valid_and_says_what_is_unavailable(tmp_path, fixture_gt_dir):
    root, gt = make_root(tmp_path, fixture_gt_dir)
    for path in (root, gt):
        dataset = open_dataset(path)
        assert dataset.gt_dir == gt.resolve()
        assert dataset.images_dir is None
        assert any("camera motion" in cue for cue in dataset.unavailable_cues("M0208"))


def test_not_a_dataset_is_a_clear_error(tmp_path):
    with pytest.raises(DatasetError, match="no ground truth found"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetError, match="no such folder"):
        open_dataset(tmp_path / "absent")


@pytest.mark.parametrize("name", ["../etc", "M01/01", "", "a" * 80, "M0101;rm"])
def test_unsafe_sequence_names_are_refused(name):
    with pytest.raises(DatasetError):
        check_sequence_name(name)


def test_manifest_reports_missing_extra_and_altered_files(tmp_path, fixture_gt_dir):
    root, gt = make_root(tmp_path, fixture_gt_dir)
    manifest = load_manifest()
    manifest = {**manifest, "sequences": {"M0208": manifest["sequences"]["M0208"]}}
    assert verify_dataset(open_dataset(root), manifest).ok
    (gt / "M0208_gt_ignore.txt").unlink()
    (gt / "M9999_gt.txt").write_text("")
    with open(gt / "M0208_gt.txt", "a") as handle:
        handle.write("999,999,1,1,5,5,1,1,-1\n")
    report = verify_dataset(open_dataset(root), manifest)
    assert report.missing == [str(gt.resolve() / "M0208_gt_ignore.txt")]
    assert report.extra == [str(gt.resolve() / "M9999_gt.txt")]
    assert len(report.altered) == 1 and "boxes 784 -> 785, tracks 10 -> 11" in report.altered[0]


@pytest.mark.realdata
def test_manifest_verifies_the_shared_copy(shared_gt_dir):
    result = CliRunner().invoke(app, ["manifest", "verify", str(shared_gt_dir)])
    assert result.exit_code == 0, result.output
    assert "OK: 150 files match the manifest" in result.output


def test_manifest_holds_the_published_test_split_totals():
    manifest = load_manifest()
    test = [s for s in manifest["sequences"].values() if s["split"] == "test"]
    assert len(test) == 20 and len(manifest["sequences"]) == 50
    boxes = sum(f["boxes"] for s in test for n, f in s["files"].items() if n.endswith("_gt.txt"))
    tracks = sum(f["tracks"] for s in test for n, f in s["files"].items() if n.endswith("_gt.txt"))
    assert (boxes, tracks) == (340906, 1227)
