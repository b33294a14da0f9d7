"""The README's demo command runs the whole workflow and leaves every output where it says."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from uavdt_refine.cli import app


def test_demo_runs_synth_scan_report_export_and_diff(tmp_path):
    out = tmp_path / "demo"
    result = CliRunner().invoke(
        app, ["demo", str(out), "--sequences", "1", "--frames", "60", "--jobs", "1"]
    )
    assert result.exit_code == 0, result.output
    for path in (
        out / "dataset" / "UAV-benchmark-MOTD_v1.0" / "GT" / "S0101_gt.txt",
        out / "dataset" / "truth" / "injected.csv",
        out / "scan" / "flags.parquet",
        out / "scan" / "report.html",
        out / "review.db",
        out / "refined" / "GT" / "S0101_gt.txt",
        out / "refined" / "PROVENANCE.json",
        out / "refined" / "diff.md",
    ):
        assert path.is_file(), path
        assert str(path) in result.output or path.name in ("S0101_gt.txt", "diff.md")
    assert f"uavdt-refine review {out / 'dataset'}" in result.output
    diff = json.loads((out / "refined" / "diff.json").read_text())
    assert diff["boxes_added"] + diff["boxes_removed"] > 0


def test_demo_reduces_annotation_errors_against_the_truth(tmp_path):
    from uavdt_refine.demo import run_demo

    outputs = run_demo(tmp_path / "demo", sequences=1, frames=60, jobs=1, say=lambda _: None)
    # Added boxes sit where the tracker saw the object, so most are inexact (within IoU 0.7 of
    # the truth, not identical to it); what must shrink is the count of boxes missing, extra or
    # misplaced.
    before, after = outputs.errors_before, outputs.errors_after
    wrong = ("missing", "extra", "misplaced")
    assert sum(before[k] for k in wrong) > 0
    assert sum(after[k] for k in wrong) < sum(before[k] for k in wrong)
    assert after["inexact"] > before["inexact"] and 0.7 <= after["inexact_median_iou"] < 1


def test_demo_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    result = CliRunner().invoke(app, ["demo", str(tmp_path)])
    assert result.exit_code == 2
    assert "not empty" in result.output and "no earlier demo output" in result.output
    assert (tmp_path / "keep.txt").read_text() == "mine"


def test_demo_replaces_its_own_earlier_output(tmp_path):
    from uavdt_refine.demo import DEMO_MARKER

    out = tmp_path / "demo"
    arguments = ["demo", str(out), "--sequences", "1", "--frames", "10", "--jobs", "1"]
    first = CliRunner().invoke(app, arguments)
    assert first.exit_code == 0, first.output
    assert (out / DEMO_MARKER).is_file()
    (out / "scan" / "stale.txt").write_text("from the first run")
    second = CliRunner().invoke(app, arguments)
    assert second.exit_code == 0, second.output
    assert f"replacing the earlier demo output in {out}" in second.output
    assert not (out / "scan" / "stale.txt").exists()
    assert (out / "refined" / "GT" / "S0101_gt.txt").is_file()
