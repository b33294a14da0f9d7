"""The `sftrack track` command: results file, images folder, bad input."""

from __future__ import annotations

import cv2
import numpy as np
from typer.testing import CliRunner

from sftrack.cli import app
from sftrack.results import read_results

runner = CliRunner()


def _write_detections(path, frames=30):
    lines = []
    for f in range(1, frames + 1):
        lines.append(f"{f},-1,{100 + 2 * f},{80 + f},30,20,0.9,1")
        lines.append(f"{f},-1,{400 - f},{200},24,16,0.3,2")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_track_writes_motchallenge_results(tmp_path):
    detections = _write_detections(tmp_path / "det.txt")
    out = tmp_path / "res" / "result.txt"
    result = runner.invoke(app, ["track", "--detections", str(detections), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "frames/s" in result.output and "motion-only" in result.output
    lines = out.read_text().splitlines()
    assert lines[0].split(",")[-2:] == ["-1", "-1"] and len(lines[0].split(",")) == 10
    tracks = read_results(out)
    assert tracks["track_id"].nunique() == 2 and len(tracks) == 60
    assert set(tracks["category"]) == {1, 2}

    plain = tmp_path / "plain.txt"
    result = runner.invoke(app, ["track", "-d", str(detections), "-o", str(plain),
                                 "--preset", "bytetrack", "--quiet"])
    assert result.exit_code == 0 and result.output == ""
    assert read_results(plain)["track_id"].nunique() == 1   # the faint object is missed


def test_track_with_images_and_config_overrides(tmp_path):
    detections = _write_detections(tmp_path / "det.txt", frames=8)
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for f in range(1, 9):
        noise = rng.integers(0, 255, (300, 500, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"img{f:06d}.jpg"), noise)
    overrides = tmp_path / "settings.json"
    overrides.write_text('{"high_threshold": 0.6, "camera": {"downscale": 2}}')
    out = tmp_path / "result.txt"
    result = runner.invoke(app, ["track", "-d", str(detections), "-o", str(out), "--images",
                                 str(folder), "--config", str(overrides),
                                 "--config", "track_buffer=10"])
    assert result.exit_code == 0, result.output
    assert "with images" in result.output
    assert len(read_results(out)) > 0


def test_track_reports_bad_input_on_one_line(tmp_path):
    bad = tmp_path / "det.txt"
    bad.write_text("1,-1,10,10,5,5,0.9\n2,-1,10,x,5,5,0.9\n")
    result = runner.invoke(app, ["track", "-d", str(bad), "-o", str(tmp_path / "r.txt")])
    assert result.exit_code == 2
    assert f"{bad}:2: not a number ('x')" in result.output
    assert not (tmp_path / "r.txt").exists()

    good = _write_detections(tmp_path / "good.txt", frames=3)
    for args in (["--preset", "sort"], ["--config", "high_threshold=2"], ["--config", "nope=1"]):
        result = runner.invoke(app, ["track", "-d", str(good), "-o", str(tmp_path / "r.txt"),
                                     *args])
        assert result.exit_code == 2 and result.output.startswith("error: "), args
