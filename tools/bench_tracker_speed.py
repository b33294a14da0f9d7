"""Tracker speed on 1024x540 synthetic sequences, one core, and camera-motion accuracy.

Two loads, like UAVDT M1101 (~16 detections a frame) and M0701 (~35, dense). For each:

* association only (no images, motion-only): ``bytetrack`` preset (the baseline) and ``sftrack``;
* full pipeline on decoded frames (camera motion + appearance embedding + histogram and
  scaled-image cues): ``sftrack`` with images, and the ``bytetrack`` preset on the same frames;
* full pipeline including JPEG decoding (cv2.imread of every frame).

Then the camera-motion step alone for several (downscale, corners) settings, with its error
against the synthetic true camera motion (mean displacement of a grid of image points), which is
how the default (``CameraMotionConfig``) was chosen. Reference figures for the public SFTrack
implementation on this kind of machine (one core, Re-ID not counted): 56-70 FPS (M1101-like),
30-48 FPS (M0701-like); its camera-motion step ~10-11 ms; its ByteTrack ~1,600 / ~600 FPS.

Timing uses process CPU time (robust when other jobs share the machine) and also prints wall
time. ``--quick`` runs short sequences (under a minute).
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sftrack.camera_motion import CameraMotionConfig, CameraMotionEstimator  # noqa: E402
from sftrack.tracker import preset_config, track_detections  # noqa: E402
from uavdt_refine.synth import (  # noqa: E402
    SceneConfig,
    render_frame,
    simulate_detections,
    simulate_scene,
)

LOADS = {"M1101-like": 16.0, "M0701-like": 35.0}
REFERENCE = {"M1101-like": (56, 70, 1600), "M0701-like": (30, 48, 600)}


def make_load(target: float, frames: int, seed: int = 7):
    """A fast-camera scene whose simulated detector gives about ``target`` detections a frame."""
    best = None
    for vehicles in range(10, 80, 6):
        scene = simulate_scene(SceneConfig(frames=frames, fast=True,
                                           vehicles_in_view=(vehicles, vehicles)), seed=seed)
        detections = simulate_detections(scene.truth, None, seed, (1024, 540), scene.camera_motion,
                                         frames=frames)
        density = len(detections) / frames
        if best is None or abs(density - target) < abs(best[2] - target):
            best = (scene, detections, density)
    return best


def timed(function, repeats: int = 1):
    best_cpu, best_wall, result = np.inf, np.inf, None
    for _ in range(repeats):
        cpu, wall = time.process_time(), time.perf_counter()
        result = function()
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best_wall = min(best_wall, time.perf_counter() - wall)
    return best_cpu, best_wall, result


def bench_load(name: str, target: float, frames: int, repeats: int) -> None:
    scene, detections, density = make_load(target, frames)
    print(f"\n{name}: {frames} frames, {density:.1f} detections/frame "
          f"({(detections['score'] > 0.5).mean():.0%} above 0.5), 1024x540", flush=True)
    images = [render_frame(scene, f) for f in range(1, frames + 1)]
    rows = []

    def run(preset: str, source=None):
        return lambda: track_detections(detections, preset_config(preset), images=source,
                                        last_frame=frames)

    decoded = lambda f: images[f - 1]  # noqa: E731
    with tempfile.TemporaryDirectory() as folder:
        paths = []
        for f, image in enumerate(images, start=1):
            path = Path(folder) / f"img{f:06d}.jpg"
            cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
            paths.append(str(path))
        jpeg = lambda f: cv2.imread(paths[f - 1], cv2.IMREAD_COLOR)  # noqa: E731
        decode_cpu, _, _ = timed(lambda: [jpeg(f) for f in range(1, frames + 1)])
        cases = [
            ("bytetrack, association only", run("bytetrack")),
            ("sftrack, association only (motion-only)", run("sftrack")),
            ("bytetrack, decoded frames", run("bytetrack", decoded)),
            ("sftrack, full pipeline, decoded frames", run("sftrack", decoded)),
            ("sftrack, full pipeline incl. JPEG decode", run("sftrack", jpeg)),
        ]
        for label, function in cases:
            cpu, wall, _ = timed(function, repeats)
            rows.append((label, frames / cpu, frames / wall))
    baseline = rows[0][1]
    print(f"  JPEG decode alone: {1000 * decode_cpu / frames:.2f} ms/frame")
    print(f"  {'case':<44} {'FPS (CPU)':>10} {'FPS (wall)':>11} {'vs bytetrack':>13}")
    for label, fps_cpu, fps_wall in rows:
        print(f"  {label:<44} {fps_cpu:10.0f} {fps_wall:11.0f} {fps_cpu / baseline:12.2f}x")
    low, high, bytetrack = REFERENCE[name]
    full = rows[3][1]
    print(f"  reference SFTrack {low}-{high} FPS -> full pipeline is {full / high:.1f}-"
          f"{full / low:.1f}x; reference ByteTrack ~{bytetrack} FPS -> association only is "
          f"{rows[1][1] / bytetrack:.1f}x (sftrack) / {rows[0][1] / bytetrack:.1f}x (bytetrack)")


def bench_camera_motion(frames: int) -> None:
    scenes = [simulate_scene(SceneConfig(frames=frames, fast=True), seed=seed)
              for seed in (101, 102)]
    images = [render_frame(s, f) for s in scenes for f in range(1, frames + 1)]
    truth = np.concatenate([s.camera_motion for s in scenes])
    grid = np.array([[x, y] for x in np.linspace(50, 974, 8) for y in np.linspace(50, 490, 5)])
    default = CameraMotionConfig()
    print(f"\ncamera motion alone: two fast-camera sequences of {frames} frames back to back (the "
          "join is a scene cut: 1 identity fallback expected); error = mean displacement of a "
          "40-point grid against the true motion")
    print(f"  {'downscale':>9} {'corners':>8} {'ms/frame':>9} {'mean px':>8} {'p95 px':>7} "
          f"{'identity':>8}  (window / RANSAC threshold: 11 / 0.5 unless noted)")
    botsort = {"flow_window": 21, "ransac_threshold": 3.0}
    settings = [(2.0, 1000, botsort, "BoT-SORT / reference settings"),
                (2.0, 1000, {}, ""), (4.0, 1000, {}, ""), (4.0, 500, {}, ""),
                (4.0, 300, {}, ""), (4.0, 150, {}, ""), (8.0, 300, {}, "")]
    for downscale, corners, extra, note in settings:
        config = CameraMotionConfig(downscale=downscale, max_corners=corners, **extra)
        estimator = CameraMotionEstimator(config)
        errors, fallbacks = [], 0
        cpu = time.process_time()
        estimates = [estimator.update(image) for image in images]
        elapsed = time.process_time() - cpu
        for k, estimate in enumerate(estimates[1:], start=1):
            fallbacks += not estimate.measured
            m, t = estimate.matrix, truth[k]
            moved = grid @ m[:, :2].T + m[:, 2]
            true = grid @ t[:, :2].T + t[:, 2]
            errors.append(np.linalg.norm(moved - true, axis=1).mean())
        chosen = " <- default" if config == default else ""
        print(f"  {downscale:9.0f} {corners:8d} {1000 * elapsed / len(images):9.2f} "
              f"{np.mean(errors):8.3f} "
              f"{np.percentile(errors, 95):7.3f} {fallbacks:8d}  {note}{chosen}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short sequences, one repeat")
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=2, help="best of N runs per case")
    args = parser.parse_args()
    if args.quick:
        args.frames, args.repeats = 100, 1
    cv2.setNumThreads(1)
    print("one core (cv2.setNumThreads(1), BLAS threads 1); CPU-time FPS is the figure to quote "
          "while the machine is shared")
    for name, target in LOADS.items():
        bench_load(name, target, args.frames, args.repeats)
    bench_camera_motion(min(args.frames, 120))


if __name__ == "__main__":
    main()
