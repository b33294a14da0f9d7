"""Benchmark sftrack.metrics against py-motmetrics on real UAVDT ground truth.

Loads the 20 UAVDT test sequences' ``_gt.txt`` (340,906 boxes), makes a perturbed result set from
each (boxes jittered, 10% dropped, ids swapped between tracks, 5% false positives in short
tracks; see :func:`perturb_tracks`), then times, in the same run and on the same in-memory data:

* py-motmetrics 1.4: ``compare_to_groundtruth`` + ``compute_many`` (MOTChallenge metrics,
  overall row), the baseline;
* ``sftrack.metrics.evaluate`` with HOTA off (the same metrics), with HOTA on, and with HOTA and
  the UAVDT ignore regions (the ``sftrack eval`` default work);

and checks that the shared numbers agree. Sequences are evaluated one at a time (a generator),
so memory stays at one sequence's working set.

    .venv/bin/python tools/bench_metrics.py --gt /work/shared/data/uavdt/GT          # full
    .venv/bin/python tools/bench_metrics.py --gt /work/shared/data/uavdt/GT --quick  # 4 seqs

``--gt`` defaults to $UAVDT_SHARED_GT.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

TEST_SEQUENCES = (
    "M0203 M0205 M0208 M0209 M0403 M0601 M0602 M0606 M0701 M0801 M0802 M1001 M1004 M1007 M1009 "
    "M1101 M1301 M1302 M1303 M1401"
).split()
QUICK_SEQUENCES = ("M0208", "M0801", "M1004", "M1007")


def perturb_tracks(
    gt: np.ndarray,
    seed: int,
    *,
    jitter: float = 0.04,
    drop: float = 0.10,
    swap_fraction: float = 0.10,
    false_positive: float = 0.05,
    false_track_length: int = 20,
    image_size: tuple[float, float] = (1024.0, 540.0),
) -> np.ndarray:
    """A degraded copy of a ground-truth table, as a tracker's MOTChallenge result.

    ``gt``: (N, >= 6) array (frame, id, left, top, width, height, ...). Returns an (M, 10) array
    (frame, id, left, top, width, height, score, class, -1, -1) sorted by frame, with: each box's
    position and size jittered by ``jitter`` of its size (Gaussian), a ``drop`` fraction of boxes
    removed, ``swap_fraction`` x (number of ids) id exchanges between two random tracks from a
    random frame on, and ``false_positive`` x N extra boxes in short static tracks of
    ``false_track_length`` frames with fresh ids. Deterministic for a given seed.
    """
    rng = np.random.default_rng(seed)
    gt = np.asarray(gt, dtype=np.float64)
    frames = gt[:, 0].copy()
    ids = gt[:, 1].copy()
    boxes = gt[:, 2:6].copy()
    n = len(gt)
    size = boxes[:, 2:].copy()
    boxes[:, :2] += rng.normal(0.0, jitter, (n, 2)) * size
    boxes[:, 2:] *= np.exp(rng.normal(0.0, jitter, (n, 2)))

    unique_ids = np.unique(ids)
    for first, second in rng.choice(unique_ids, (int(len(unique_ids) * swap_fraction), 2)):
        if first == second:
            continue
        start = rng.choice(frames[ids == first])
        take_first = (ids == first) & (frames >= start)
        take_second = (ids == second) & (frames >= start)
        ids[take_first] = second
        ids[take_second] = first

    keep = rng.random(n) >= drop
    frames, ids, boxes = frames[keep], ids[keep], boxes[keep]

    tracks = int(round(false_positive * n / false_track_length))
    if tracks and n:
        first_frame, last_frame = gt[:, 0].min(), gt[:, 0].max()
        start = rng.integers(first_frame, max(last_frame - false_track_length + 2, first_frame + 1),
                             tracks)
        offsets = np.arange(false_track_length)
        fp_frames = (start[:, None] + offsets[None, :]).ravel().astype(np.float64)
        fp_ids = np.repeat(unique_ids.max() + 1 + np.arange(tracks), false_track_length)
        wh = rng.uniform(15.0, 60.0, (tracks, 2))
        xy = rng.uniform(0.0, 1.0, (tracks, 2)) * (np.array(image_size) - wh)
        fp_boxes = np.repeat(np.hstack([xy, wh]), false_track_length, axis=0)
        inside = fp_frames <= last_frame
        frames = np.concatenate([frames, fp_frames[inside]])
        ids = np.concatenate([ids, fp_ids[inside].astype(np.float64)])
        boxes = np.concatenate([boxes, fp_boxes[inside]])

    order = np.argsort(frames, kind="stable")
    out = np.full((len(order), 10), -1.0)
    out[:, 0] = frames[order]
    out[:, 1] = ids[order]
    out[:, 2:6] = boxes[order]
    out[:, 6] = 1.0
    out[:, 7] = 1.0
    return out


def _load(gt_dir: Path, sequences) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    from sftrack.io import read_numeric_rows

    data = []
    for index, name in enumerate(sequences):
        gt = read_numeric_rows(gt_dir / f"{name}_gt.txt", 6)
        ignore = read_numeric_rows(gt_dir / f"{name}_gt_ignore.txt", 6)
        data.append((name, gt, perturb_tracks(gt, seed=index), ignore))
    return data


def _motmetrics(data) -> pd.DataFrame:
    if not hasattr(np, "asfarray"):  # py-motmetrics 1.4 calls the removed NumPy 1 function.
        np.asfarray = lambda a, dtype=np.float64: np.asarray(a, dtype=dtype)
    import motmetrics as mm

    def frame(values):
        table = pd.DataFrame({
            "FrameId": values[:, 0].astype(int), "Id": values[:, 1].astype(int),
            "X": values[:, 2], "Y": values[:, 3], "Width": values[:, 4], "Height": values[:, 5],
        })
        return table.set_index(["FrameId", "Id"])

    accumulators = [mm.utils.compare_to_groundtruth(frame(gt), frame(pred), "iou", distth=0.5)
                    for _, gt, pred, _ in data]
    host = mm.metrics.create()
    return host.compute_many(accumulators, metrics=mm.metrics.motchallenge_metrics,
                             names=[name for name, *_ in data], generate_overall=True)


def _ours(data, *, hota: bool, ignore: bool) -> pd.DataFrame:
    from sftrack.metrics import EvalConfig, evaluate

    config = EvalConfig(hota=hota)
    return evaluate(((name, gt, pred, regions if ignore else None)
                     for name, gt, pred, regions in data), config=config)


def _timed(function, *args, repeat: int = 1, **kwargs):
    """Best wall-clock and CPU (process) seconds over ``repeat`` runs, and the last result.

    CPU time is the steadier figure on a shared machine: other processes inflate wall time.
    """
    best_wall, best_cpu, result = float("inf"), float("inf"), None
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        result = function(*args, **kwargs)
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return best_wall, best_cpu, result


def _from_files(data, folder: Path) -> tuple[float, float, int, int]:
    """Write the result files, then evaluate them as ``sftrack eval`` does (lazily, one sequence
    at a time). Returns wall and CPU seconds, and traced peak memory (bytes) for the whole set
    and for its largest sequence alone."""
    import tracemalloc

    from sftrack.eval_files import iter_sequences, pair_sequences
    from sftrack.io import atomic_write_text, format_rows
    from sftrack.metrics import evaluate

    gt_dir, result_dir = folder / "gt", folder / "results"
    gt_dir.mkdir()
    result_dir.mkdir()
    for name, gt, pred, ignore in data:
        atomic_write_text(gt_dir / f"{name}_gt.txt", format_rows(list(gt.T)))
        atomic_write_text(gt_dir / f"{name}_gt_ignore.txt", format_rows(list(ignore.T)))
        atomic_write_text(result_dir / f"{name}.txt", format_rows(list(np.round(pred, 2).T)))
    pairs = pair_sequences(gt_dir, result_dir)
    wall, cpu, _ = _timed(lambda: evaluate(iter_sequences(pairs)), repeat=2)

    def traced_peak(selected) -> int:
        tracemalloc.start()
        evaluate(iter_sequences(selected))
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return peak

    largest = max(pairs, key=lambda p: p.gt.stat().st_size)
    return wall, cpu, traced_peak(pairs), traced_peak([largest])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gt", type=Path, default=os.environ.get("UAVDT_SHARED_GT"),
                        help="folder with UAVDT SEQ_gt.txt / SEQ_gt_ignore.txt files")
    parser.add_argument("--quick", action="store_true", help="4 small sequences only")
    parser.add_argument("--skip-baseline", action="store_true", help="do not run py-motmetrics")
    args = parser.parse_args(argv)
    if args.gt is None:
        parser.error("--gt not given and UAVDT_SHARED_GT not set")
    sequences = QUICK_SEQUENCES if args.quick else TEST_SEQUENCES
    data = _load(args.gt, sequences)
    boxes = sum(len(gt) for _, gt, _, _ in data)
    predictions = sum(len(pred) for _, _, pred, _ in data)
    print(f"{len(data)} sequences, {boxes:,} GT boxes, {predictions:,} predicted boxes")
    print("times: best of 3, wall-clock / CPU seconds (CPU is steadier on a busy machine)")

    repeat = 3
    w_clear, c_clear, ours = _timed(_ours, data, hota=False, ignore=False, repeat=repeat)
    w_hota, c_hota, ours_hota = _timed(_ours, data, hota=True, ignore=False, repeat=repeat)
    w_full, c_full, ours_full = _timed(_ours, data, hota=True, ignore=True, repeat=repeat)
    print(f"sftrack.metrics, CLEAR+ID+MT/ML      : {w_clear:7.3f} / {c_clear:7.3f}")
    print(f"sftrack.metrics, + HOTA              : {w_hota:7.3f} / {c_hota:7.3f}")
    print(f"sftrack.metrics, + HOTA + ignore     : {w_full:7.3f} / {c_full:7.3f} "
          f"({int(ours_full.loc['COMBINED', 'ignored_predictions']):,} predictions ignored)")
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        w_files, c_files, peak_all, peak_one = _from_files(data, Path(folder))
    print(f"from files (read + all of the above) : {w_files:7.3f} / {c_files:7.3f}")
    print(f"traced peak memory, all sequences    : {peak_all / 2**20:7.1f} MB "
          f"(largest sequence alone: {peak_one / 2**20:.1f} MB)")
    if not args.skip_baseline:
        w_ref, c_ref, reference = _timed(_motmetrics, data)
        print(f"py-motmetrics 1.4 (baseline)         : {w_ref:7.3f} / {c_ref:7.3f}")
        print(f"speed-up, same metrics               : {w_ref / w_clear:7.1f} x wall, "
              f"{c_ref / c_clear:.1f} x CPU")
        print(f"speed-up, with HOTA added            : {w_ref / w_hota:7.1f} x wall, "
              f"{c_ref / c_hota:.1f} x CPU")
        reference = reference.rename(index={"OVERALL": "COMBINED"})
        pairs = {"mota": "mota", "idf1": "idf1", "id_switches": "num_switches",
                 "fp": "num_false_positives", "fn": "num_misses", "mt": "mostly_tracked",
                 "ml": "mostly_lost", "motp": "motp", "fragmentations": "num_fragmentations",
                 "idp": "idp", "idr": "idr", "pt": "partially_tracked"}
        worst = 0.0
        for ours_key, ref_key in pairs.items():
            a = ours[ours_key].to_numpy(dtype=float)
            b = reference.loc[ours.index, ref_key].to_numpy(dtype=float)
            worst = max(worst, float(np.max(np.abs(a - b))))
        print(f"largest difference to py-motmetrics  : {worst:.3g} (all rows, "
              f"{len(pairs)} metrics)")
    row = ours_hota.loc["COMBINED"]
    print(f"COMBINED: MOTA {row['mota']:.4f} IDF1 {row['idf1']:.4f} "
          f"IDs {int(row['id_switches'])} FP {int(row['fp'])} FN {int(row['fn'])} "
          f"MT {int(row['mt'])} ML {int(row['ml'])} HOTA {row['hota']:.4f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process : {peak:.0f} MB (includes py-motmetrics)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
