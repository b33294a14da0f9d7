"""How fast the scan runs in detections-only mode, against a baseline measured in the same run.

    .venv/bin/python tools/bench_scan_speed.py [--quick] [--work DIR] [--jobs 2] [--images]
        [--memory]

Builds (once, under --work) a semi-real UAVDT-layout root from the real ground truth of all 50
sequences (``$UAVDT_SHARED_GT`` or /work/shared/data/uavdt/GT; simulated detections, no
images), then times ``uavdt-refine scan --no-images`` over it:

- baseline: the same scan with one worker (``--jobs 1``);
- measured: ``--jobs N`` (default 2), the target being all 50 sequences (40,735 frames) in
  <= 20 s on 2 cores.

Also prints where the time goes (loading, tracking, rules; summed over sequences) from the
summary. ``--quick`` uses 6 sequences (< 1 min once built).

``--memory`` also measures peak resident memory, each run in a fresh process: the largest
worker of the ``--jobs N`` scan of every sequence against the same scan of only the largest and
the smallest sequence (the bound "one sequence per worker" means the two are about equal), and
the parent process, which assembles every sequence's flags and proposals for the output files;
and, once ``--images`` has built the demo's dataset, the largest worker of the scan with images
keeping the default budget of decoded frames (``frame_cache_mb``) against keeping none.

``--images`` also times the scan with images (all cues: appearance, camera motion) on the demo's
synthetic dataset (2 sequences x 150 frames, built once under --work), against the same scan
with ``--no-images``, with images but without following proposals by template matching
(``image_extension_frames=0``), and with images but no decoded frames kept between the scan's
passes (``frame_cache_mb=0``: a sequence far longer than the budget) in the same run. The
baseline for the target "with images, close to the tracker's own frame rate per core" is the
scan's tracker alone on the same frames, with the same settings, reading the images as the scan
does; the scans run with one worker in this process, so that neither side pays a fresh process's
imports, and both are timed in process CPU time (robust when other jobs share the machine).
"""

from __future__ import annotations

import os

# One BLAS thread: OpenBLAS's idle threads spin and inflate the CPU time that the images figures
# divide by (the 50-sequence --jobs 2 wall time measured the same either way).
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from uavdt_refine.scan import ScanConfig, run_scan  # noqa: E402
from uavdt_refine.synth import build_semireal, semireal_selection  # noqa: E402

DEFAULT_GT = "/work/shared/data/uavdt/GT"
REPEATS = 3


def timed_scan(root: Path, out: Path, jobs: int, images: bool = False,
               config: ScanConfig | None = None) -> tuple[float, dict]:
    started = time.perf_counter()
    summary = run_scan(root, out, use_images=images, jobs=jobs, config=config or ScanConfig(),
                       progress=False)
    return time.perf_counter() - started, summary


def cpu_seconds() -> tuple[float, float]:
    """CPU time of this process and of its finished worker processes: the work done, which the
    host's load changes far less than the wall time."""
    import resource

    return tuple(usage.ru_utime + usage.ru_stime for usage in (
        resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)))


def images_figures(work: Path) -> None:
    """The demo's dataset with and without images (see the module docstring)."""
    from uavdt_refine.synth import synthesize_dataset

    root = work / "synthetic_demo"
    if not root.exists():
        print(f"building {root}", file=sys.stderr)
        synthesize_dataset(root, sequences=2, frames=150, seed=0)
    default = ScanConfig()
    no_extension = dataclasses.replace(default, proposals=dataclasses.replace(
        default.proposals, image_extension_frames=0))
    import cv2

    cv2.setNumThreads(1)  # per core, as in the scan's workers
    no_cache = dataclasses.replace(default, frame_cache_mb=0.0)
    variants = (("no_images", "no images", False, default),
                ("no_extension", "images, no extension", True, no_extension),
                ("no_frame_cache", "images, no frames kept", True, no_cache),
                ("images", "with images", True, default))
    # The host's load swings single runs by 20% and more: every figure is the least CPU time of
    # REPEATS runs, interleaved so that a slow spell does not fall on one side only.
    tracker_seconds, cpu, frames = float("inf"), {}, 0
    for _ in range(REPEATS):
        seconds, frames = tracker_alone(root, default)
        tracker_seconds = min(tracker_seconds, seconds)
        for name, _label, images, config in variants:
            started = time.process_time()
            _, summary = timed_scan(root, work / f"out_demo_{name}", 1, images, config)
            spent = time.process_time() - started
            if spent < cpu.get(name, (float("inf"),))[0]:
                cpu[name] = (spent, summary)
    print(f"synthetic 2 x 150, the tracker alone (baseline; same frames and settings, JPEG "
          f"decoding included): {frames / tracker_seconds:,.0f} frames/s per core "
          f"(least CPU time of {REPEATS} runs, as below)")
    for name, label, _images, _config in variants:
        spent, summary = cpu[name]
        stages = stage_totals(summary)
        decoded = sum(s.get("frames_decoded", 0) for s in summary["per_sequence"].values())
        print(f"synthetic 2 x 150, {label:22s} --jobs 1: {frames / spent:,.0f} frames/s per core "
              f"({tracker_seconds / spent:.2f}x the tracker's; {spent:.1f} s CPU; per-sequence "
              f"sums: load {stages['load']:.1f} s, track {stages['track']:.1f} s, "
              f"rules {stages['rules']:.1f} s; {decoded} JPEG decodes)")


def tracker_alone(root: Path, config: ScanConfig) -> tuple[float, int]:
    """CPU seconds (summed over the sequences) and frames for the scan's tracker, with its settings,
    on every frame of every sequence of ``root``, reading the images as the scan does."""
    from sftrack.tracker import track_detections
    from uavdt_refine.formats import read_detections
    from uavdt_refine.layout import open_dataset
    from uavdt_refine.proposals import tracker_config
    from uavdt_refine.scan import _read_frame, resolve_detections

    dataset = open_dataset(root)
    folder = resolve_detections(dataset, None)
    seconds, frames = 0.0, 0
    for sequence in dataset.sequences:
        detections = read_detections(folder / f"{sequence}.txt")
        count = dataset.image_frame_count(sequence)

        started = time.process_time()
        track_detections(detections, tracker_config(config.proposals),
                         images=lambda frame, sequence=sequence: _read_frame(dataset, sequence,
                                                                            frame),
                         last_frame=count)
        seconds += time.process_time() - started
        frames += count
    return seconds, frames


_PEAK_MEMORY_SCRIPT = """
import json, resource, sys
from uavdt_refine.scan import ScanConfig, run_scan

def status(field):  # kB; VmHWM starts afresh at exec, unlike ru_maxrss
    with open("/proc/self/status") as lines:
        return next(int(line.split()[1]) for line in lines if line.startswith(field))

root, out, jobs, budget = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
sequences = sys.argv[5:]
config = ScanConfig() if budget == "none" else ScanConfig(frame_cache_mb=float(budget))
at_spawn = status("VmRSS:")
run_scan(root, out, sequences=sequences or None, use_images=budget != "none", jobs=jobs,
         config=config, progress=False)
print(json.dumps({"self": status("VmHWM:"), "at_spawn": at_spawn,
                  "children": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


def peak_memory(root: Path, out: Path, jobs: int, sequences: list[str],
                frame_budget: float | None = None) -> dict[str, float]:
    """Peak resident memory (MB) of a scan run in a fresh process: 'self' (the process running
    run_scan) and 'children' (the largest of its worker processes). Without images, unless
    ``frame_budget`` (MB) is given: then with images, keeping that many MB of decoded frames.

    Linux keeps a process's ru_maxrss across exec, so a worker's figure is at least what its
    parent held when it started it ('at_spawn'; the process running run_scan is measured by
    its own VmHWM, which exec resets, as this bench process holds far more)."""
    budget = "none" if frame_budget is None else str(frame_budget)
    result = subprocess.run([sys.executable, "-c", _PEAK_MEMORY_SCRIPT, str(root), str(out),
                             str(jobs), budget, *sequences], check=True, capture_output=True,
                            text=True)
    peaks = {name: kilobytes / 1024
             for name, kilobytes in json.loads(result.stdout.strip().splitlines()[-1]).items()}
    if peaks["children"] <= 1.05 * peaks["at_spawn"]:
        print(f"note: the worker figure ({peaks['children']:.0f} MB) may be the parent's "
              f"{peaks['at_spawn']:.0f} MB at spawn, not the worker's own peak", file=sys.stderr)
    return peaks


def memory_figures(root: Path, work: Path, jobs: int, names: list[str],
                   frame_counts: dict[str, int]) -> None:
    """Peak memory of the workers over all sequences against the largest and the smallest
    sequence alone (one each per worker)."""
    by_length = sorted(names, key=lambda name: frame_counts.get(name, 0))
    pair = [by_length[-1], by_length[0]]
    alone = peak_memory(root, work / "out_memory_pair", jobs, pair)
    every = peak_memory(root, work / "out_memory_all", jobs, [])
    print(f"peak memory of the largest of {jobs} workers: {alone['children']:.0f} MB scanning "
          f"only the largest and the smallest sequence ({' and '.join(pair)}; baseline), "
          f"{every['children']:.0f} MB scanning all {len(names)} "
          f"({every['children'] / alone['children']:.2f}x)")
    print(f"peak memory of the parent process, which assembles the outputs: "
          f"{alone['self']:.0f} MB for the two sequences, {every['self']:.0f} MB for all "
          f"{len(names)}")
    demo = work / "synthetic_demo"
    if demo.exists():  # built by --images
        default = ScanConfig().frame_cache_mb
        kept = peak_memory(demo, work / "out_memory_images", jobs, [], default)
        none = peak_memory(demo, work / "out_memory_images", jobs, [], 0.0)
        print(f"peak memory of the largest of {jobs} workers scanning the demo with images: "
              f"{kept['children']:.0f} MB keeping up to {default:.0f} MB of decoded frames, "
              f"{none['children']:.0f} MB keeping none")


def stage_totals(summary: dict) -> dict[str, float]:
    totals = {"load": 0.0, "track": 0.0, "rules": 0.0}
    for stats in summary["per_sequence"].values():
        for stage in totals:
            totals[stage] += stats["seconds"][stage]
    return totals


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="6 sequences instead of all 50")
    parser.add_argument("--work", type=Path, default=Path("artifacts/bench_scan_speed"),
                        help="folder for the dataset and the scan outputs (reused)")
    parser.add_argument("--gt", type=Path,
                        default=Path(os.environ.get("UAVDT_SHARED_GT", DEFAULT_GT)),
                        help="real UAVDT GT folder")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes for the measured run")
    parser.add_argument("--skip-baseline", action="store_true", help="only the measured run")
    parser.add_argument("--images", action="store_true",
                        help="also time the scan with images on the demo's synthetic dataset")
    parser.add_argument("--memory", action="store_true",
                        help="also measure peak memory (workers, one sequence, parent)")
    args = parser.parse_args(argv)

    names, frame_counts = semireal_selection(args.gt, "all")
    if args.quick:
        names = names[::9][:6]
    root = args.work / ("semireal_quick" if args.quick else "semireal_all")
    if not root.exists():
        print(f"building {root} ({len(names)} sequences)", file=sys.stderr)
        build_semireal(args.gt, root, names, seed=0, frame_counts=frame_counts)
    frames = sum(frame_counts.get(name, 0) for name in names)

    runs = []
    if not args.skip_baseline:
        runs.append(("baseline --jobs 1", 1))
    runs.append((f"measured --jobs {args.jobs}", args.jobs))
    results = {}
    for label, jobs in runs:
        parent, workers = cpu_seconds()
        seconds, summary = timed_scan(root, args.work / f"out_jobs{jobs}", jobs)
        parent, workers = (now - before for now, before in zip(cpu_seconds(), (parent, workers),
                                                                strict=True))
        results[label] = seconds
        stages = stage_totals(summary)
        failed = len(summary["failed"])
        print(f"{label:22s} {len(names)} sequences, {frames} frames: {seconds:6.1f} s "
              f"({frames / seconds:,.0f} frames/s); per-sequence sums: "
              f"load {stages['load']:.1f} s, "
              f"track {stages['track']:.1f} s, rules {stages['rules']:.1f} s; "
              f"CPU {parent + workers:.1f} s (this process {parent:.1f} s, workers "
              f"{workers:.1f} s)"
              + (f"; {failed} FAILED" if failed else ""))
    if len(results) == 2:
        baseline, measured = results.values()
        print(f"speed-up over the one-worker baseline: {baseline / measured:.2f}x")
    if not args.quick:
        measured = list(results.values())[-1]
        verdict = "meets" if measured <= 20.0 else "misses"
        print(f"target: all 50 sequences <= 20 s with --jobs 2: {verdict} ({measured:.1f} s)")
    if args.memory:
        memory_figures(root, args.work, args.jobs, names, frame_counts)
    if args.images:
        images_figures(args.work)
    return 0


if __name__ == "__main__":
    sys.exit(main())
