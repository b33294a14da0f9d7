"""Speed of the synthetic dataset builder.

    .venv/bin/python tools/bench_synth.py [--quick]

Prints the wall time of ``synthesize_dataset`` (the issue's target: a 2-sequence, 150-frame
dataset with images in a few seconds), its parts (scene simulation, rendering, detections), and
as the baseline measured in the same run the floor any builder pays: JPEG-encoding and writing
the same number of 1024x540 frames. ``--quick`` runs only the 2 x 150 case (well under a minute).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uavdt_refine.synth import (  # noqa: E402
    SceneConfig,
    render_frame,
    simulate_detections,
    simulate_scene,
    synthesize_dataset,
)


def timed(function, *args, **kwargs):
    started = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - started


def jpeg_floor(frames: int, folder: Path) -> float:
    """Seconds to encode and write ``frames`` textured 1024x540 JPEGs (the I/O baseline)."""
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.integers(0, 255, (540, 1024, 3), dtype=np.uint8), (5, 5), 0)
    started = time.perf_counter()
    for frame in range(frames):
        cv2.imwrite(str(folder / f"{frame:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the 2 x 150 frame case")
    args = parser.parse_args()
    cases = [(2, 150)] if args.quick else [(2, 150), (4, 600)]
    work = Path(tempfile.mkdtemp(prefix="bench_synth."))
    try:
        scene, seconds = timed(simulate_scene, SceneConfig(frames=150, fast=True), 1)
        print(
            f"scene simulation, 150 frames (fast camera): {seconds:.2f} s, "
            f"{len(scene.truth)} truth boxes, world {scene.texture.shape[1]}x"
            f"{scene.texture.shape[0]} px"
        )
        _, seconds = timed(lambda: [render_frame(scene, f) for f in range(1, 151)])
        print(f"rendering: {1000 * seconds / 150:.1f} ms per frame (single thread)")
        _, seconds = timed(
            simulate_detections,
            scene.truth,
            None,
            1,
            (1024, 540),
            scene.camera_motion,
            frames=150,
            false_source_boxes=scene.decoys,
        )
        print(f"detection simulation: {1000 * seconds:.0f} ms for 150 frames")
        for sequences, frames in cases:
            floor_dir = work / f"floor_{sequences}_{frames}"
            floor_dir.mkdir()
            floor = jpeg_floor(sequences * frames, floor_dir)
            _, with_images = timed(
                synthesize_dataset,
                work / f"img_{sequences}_{frames}",
                sequences=sequences,
                frames=frames,
                seed=0,
            )
            _, without = timed(
                synthesize_dataset,
                work / f"noimg_{sequences}_{frames}",
                sequences=sequences,
                frames=frames,
                seed=0,
                images=False,
            )
            print(
                f"synthesize_dataset {sequences} x {frames}: {with_images:.2f} s with images "
                f"({1000 * with_images / (sequences * frames):.1f} ms/frame), "
                f"{without:.2f} s without; "
                f"baseline JPEG encode+write of {sequences * frames} frames: {floor:.2f} s"
            )
            shutil.rmtree(work / f"img_{sequences}_{frames}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
