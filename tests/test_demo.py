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
    # Added boxes sit where the tracker saw the object, so some are "misplaced" (IoU >= 0.5 but
    # not identical to the truth); what must shrink is the count of boxes missing or extra.
    before = outputs.errors_before["missing"] + outputs.errors_before["extra"]
    after = outputs.errors_after["missing"] + outputs.errors_after["extra"]
    assert before > 0
    assert after < before


def test_demo_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    result = CliRunner().invoke(app, ["demo", str(tmp_path)])
    assert result.exit_code == 2
    assert "not empty" in result.output
    assert (tmp_path / "keep.txt").read_text() == "mine"
