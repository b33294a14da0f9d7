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
    from bench_scan_quality import evaluate

    root = build_semireal(shared_gt_dir, tmp_path / "semi", ["M0101", "M1005"], seed=3)
    out = tmp_path / "out"
    summary = run_scan(root, out, use_images=False, jobs=1, progress=False, report=False)
    assert summary["failed"] == {}
    figures = evaluate(root, out, RulesConfig())
    # Well inside what the full benchmark measures on the train split (see .notes/scan.md).
    assert figures["missing"]["recall"] >= 0.9
    assert figures["missing"]["precision"] >= 0.85
    assert figures["removal"]["recall"] >= 0.7
    assert figures["removal"]["precision"] >= 0.8
