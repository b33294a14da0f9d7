"""Ablation table of the tracker's switch rows: MOTA / IDF1 / ID switches.

Two test beds:

* **synthetic** - rendered UAV sequences (``uavdt_refine.synth``; fast camera motion, tiny
  objects), tracked with images, several seeds;
* **semi-real** - the real UAVDT ground truth as truth, detections simulated from it (size-
  dependent, bursty recall and scores; no images, so the tracker runs motion-only). The 30 train
  sequences are reported separately from the 20 test sequences; ``--tune`` picks the
  motion-only settings on train only and reports test with the chosen values.

Usage::

    .venv/bin/python tools/bench_tracker_ablation.py --quick
    .venv/bin/python tools/bench_tracker_ablation.py --seeds 4 --frames 300 --tune

The real GT comes from --gt-dir or $UAVDT_SHARED_GT (semi-real rows are skipped without it).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sftrack.metrics import EvalConfig, combine, evaluate_sequence  # noqa: E402
from sftrack.tracker import PRESETS, config_with_overrides, preset_config, track_detections  # noqa: E402
from uavdt_refine.synth import (  # noqa: E402
    SceneConfig,
    render_frame,
    scene_motion_from_tracks,
    simulate_detections,
    simulate_scene,
)

TEST_SEQUENCES = ("M0203 M0205 M0208 M0209 M0403 M0601 M0602 M0606 M0701 M0801 M0802 M1001 "
                  "M1004 M1007 M1009 M1101 M1301 M1302 M1303 M1401").split()
EVAL = EvalConfig(hota=False)


def _score(parts: list[dict]) -> dict:
    total = combine(parts)
    return {"MOTA": 100 * total["mota"], "IDF1": 100 * total["idf1"], "IDs": total["id_switches"],
            "FP": total["fp"], "FN": total["fn"]}


def _pred(result: pd.DataFrame) -> pd.DataFrame:
    columns = ["frame", "id", "left", "top", "width", "height"]
    return result.rename(columns={"track_id": "id"})[columns]


# ----------------------------------------------------------------- synthetic


def synthetic_sequences(seeds: int, frames: int):
    for seed in range(seeds):
        scene = simulate_scene(SceneConfig(frames=frames, fast=True), seed=100 + seed)
        truth = scene.annotated()
        detector_truth = pd.concat([scene.truth, scene.parked], ignore_index=True)
        detections = simulate_detections(detector_truth, None, 100 + seed, (1024, 540),
                                         scene.camera_motion, frames=frames,
                                         false_source_boxes=scene.decoys)
        images = [render_frame(scene, f) for f in range(1, frames + 1)]
        ignore = scene.dense_areas.rename(columns={"region": "id"})
        yield f"synthetic-{seed}", truth, detections, ignore, images


def synthetic_configs() -> dict[str, object]:
    """The preset rows, plus SFTrack with this project's rotation-aware "similarity" camera-motion
    compensation (not a paper row: the synthetic camera turns much more than UAVDT's)."""
    configs = {preset: preset_config(preset) for preset in PRESETS}
    configs["sftrack, similarity MC"] = preset_config("sftrack").replace(camera_motion="similarity")
    return configs


def run_synthetic(seeds: int, frames: int) -> dict[str, dict]:
    configs = synthetic_configs()
    parts: dict[str, list[dict]] = {label: [] for label in configs}
    for name, truth, detections, ignore, images in synthetic_sequences(seeds, frames):
        print(f"  {name}: {len(truth)} truth boxes, {len(detections)} detections "
              f"({(detections['score'] > 0.5).mean():.0%} above 0.5)", flush=True)
        for label, config in configs.items():
            result = track_detections(detections, config,
                                      images=lambda f, images=images: images[f - 1],
                                      last_frame=frames)
            parts[label].append(evaluate_sequence(truth, _pred(result), ignore, config=EVAL))
    return {label: _score(p) for label, p in parts.items()}


# ----------------------------------------------------------------- semi-real


def semireal_sequences(gt_dir: Path, names: list[str], seed: int = 0,
                       max_frames: int | None = None):
    from uavdt_refine.formats import read_gt
    from uavdt_refine.synth import detector_truth_from_whole

    for name in names:
        whole = read_gt(gt_dir / f"{name}_gt_whole.txt", "whole")
        gt = read_gt(gt_dir / f"{name}_gt.txt", "gt")
        ignore_path = gt_dir / f"{name}_gt_ignore.txt"
        ignore = read_gt(ignore_path, "ignore") if ignore_path.stat().st_size else None
        if max_frames:
            whole = whole[whole["frame"] <= max_frames]
            gt = gt[gt["frame"] <= max_frames]
            ignore = ignore[ignore["frame"] <= max_frames] if ignore is not None else None
        frames = int(whole["frame"].max())
        motion = scene_motion_from_tracks(whole, frames)
        entropy = [seed, zlib.crc32(name.encode())]
        sequence_seed = int(np.random.SeedSequence(entropy).generate_state(1)[0])
        detections = simulate_detections(detector_truth_from_whole(whole), None, sequence_seed,
                                         (1024, 540), motion, frames=frames)
        yield name, gt, detections, ignore


def run_semireal(data: list[tuple], configs: dict[str, object]) -> dict[str, dict]:
    scores = {}
    for label, config in configs.items():
        parts = []
        for _, gt, detections, ignore in data:
            result = track_detections(detections, config)
            parts.append(evaluate_sequence(gt, _pred(result), ignore, config=EVAL))
        scores[label] = _score(parts)
    return scores


TUNING_GRID = {
    "high_threshold": ("0.4", "0.5", "0.6"),
    "motion_only_init_frames": ("2", "3", "5"),
}


def tune_on_train(train: list[tuple]) -> dict[str, str]:
    """Coordinate search over ``TUNING_GRID`` for the sftrack preset, on train data only."""
    chosen: dict[str, str] = {}
    for key, values in TUNING_GRID.items():
        best, best_value = -np.inf, values[0]
        for value in values:
            config = config_with_overrides(preset_config("sftrack"), {**chosen, key: value})
            score = run_semireal(train, {"x": config})["x"]
            objective = score["MOTA"] + score["IDF1"]
            print(f"    tune {key}={value}: MOTA {score['MOTA']:.1f} IDF1 {score['IDF1']:.1f}",
                  flush=True)
            if objective > best:
                best, best_value = objective, value
        chosen[key] = best_value
    return chosen


def _print_table(title: str, scores: dict[str, dict]) -> None:
    print(f"\n{title}")
    print(f"| {'row':<22} | MOTA | IDF1 |   IDs |      FP |      FN |")
    print(f"|{'-' * 24}|-----:|-----:|------:|--------:|--------:|")
    for label, s in scores.items():
        print(f"| {label:<22} | {s['MOTA']:4.1f} | {s['IDF1']:4.1f} | {s['IDs']:5d} | "
              f"{s['FP']:7d} | {s['FN']:7d} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 short synthetic seeds and 3+3 "
                        "semi-real sequences (about a minute)")
    parser.add_argument("--seeds", type=int, default=4, help="synthetic sequences")
    parser.add_argument("--frames", type=int, default=300, help="frames per synthetic sequence")
    parser.add_argument("--gt-dir", type=Path, default=os.environ.get("UAVDT_SHARED_GT"),
                        help="real UAVDT GT folder (default $UAVDT_SHARED_GT)")
    parser.add_argument("--tune", action="store_true",
                        help="tune the motion-only settings on the train split first")
    parser.add_argument("--no-synthetic", action="store_true")
    parser.add_argument("--no-semireal", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.frames = 2, 100

    if not args.no_synthetic:
        started = time.perf_counter()
        print(f"synthetic: {args.seeds} fast-camera sequences x {args.frames} frames, with images",
              flush=True)
        _print_table("synthetic (with images)", run_synthetic(args.seeds, args.frames))
        print(f"({time.perf_counter() - started:.0f} s)")

    if not args.no_semireal:
        if not args.gt_dir:
            print("\nsemi-real: skipped (no --gt-dir and UAVDT_SHARED_GT unset)")
            return
        gt_dir = Path(args.gt_dir)
        names = sorted(p.name[:5] for p in gt_dir.glob("M*_gt_whole.txt"))
        train = [n for n in names if n not in TEST_SEQUENCES]
        test = [n for n in names if n in TEST_SEQUENCES]
        max_frames = None
        if args.quick:
            # Whole sequences: low-detection initiation pays off over a sequence's length, while
            # the simulator's persistent false sources live 100-600 frames, so clips mislead.
            train, test = train[:3], test[:3]
        started = time.perf_counter()
        train_data = list(semireal_sequences(gt_dir, train, max_frames=max_frames))
        test_data = list(semireal_sequences(gt_dir, test, max_frames=max_frames))
        configs = {preset: preset_config(preset) for preset in PRESETS}
        if args.tune:
            chosen = tune_on_train(train_data)
            label = "sftrack (tuned: " + ", ".join(f"{k}={v}" for k, v in chosen.items()) + ")"
            configs[label] = config_with_overrides(preset_config("sftrack"), chosen)
        print(f"semi-real: {len(train)} train + {len(test)} test sequences, motion-only "
              "(no images: rows without low-detection initiation coincide)", flush=True)
        _print_table(f"semi-real train ({len(train)} sequences)", run_semireal(train_data, configs))
        _print_table(f"semi-real test ({len(test)} sequences; not tuned on)",
                     run_semireal(test_data, configs))
        print(f"({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
