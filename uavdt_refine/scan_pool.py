"""The scan's worker processes: a pool of ``jobs`` spawned interpreters, each scanning one
sequence at a time (:func:`uavdt_refine.scan.scan_sequence`, unfinished: the parent pools the
scores) and reporting its progress on a queue handed to it as it starts."""

from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import multiprocessing.spawn
import queue
import threading
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from uavdt_refine.flags import empty_flags
from uavdt_refine.layout import DatasetRoot
from uavdt_refine.progress import ProgressBar
from uavdt_refine.proposals import empty_proposals
from uavdt_refine.scan import (
    ScanConfig,
    SequenceResult,
    _single_threaded_opencv,
    _worker,
    summary_inputs,
)

_pool_updates = None
"""In a pool worker: the queue its progress goes to (set by :func:`_start_pool_worker`)."""


def _start_pool_worker(updates, use_images: bool) -> None:
    """Pool initializer: the parent's progress queue (a pipe-backed queue handed over as the
    worker starts: no manager process to start first) and, with images, one OpenCV thread
    (one core per worker: OpenCV's own threads would only compete with the other workers)."""
    global _pool_updates
    _pool_updates = updates
    if use_images:
        _single_threaded_opencv()


def _pool_worker(root: str, sequence: str, detections_path: str, config: ScanConfig,
                 use_images: bool, defer_fit: bool) -> SequenceResult:
    """:func:`_worker` in a pool process, its progress going to the queue it started with."""
    return _worker(root, sequence, detections_path, config, use_images, _pool_updates, defer_fit)


def scan_in_pool(dataset: DatasetRoot, detections_dir: Path, selected: list[str],
                 order: list[str], config: ScanConfig, use_images: bool, jobs: int,
                 defer_fit: bool, bar: ProgressBar, results: dict[str, SequenceResult]
                 ) -> tuple[dict, threading.Thread]:
    """Scan the sequences ``order`` in ``jobs`` worker processes into ``results``; returns
    :func:`uavdt_refine.scan.summary_inputs` (worked out while the workers run, with the
    learnt scorer's imports) and the thread that shuts the pool down: the workers' processes
    end while the parent pools the scores and writes the outputs (join it before returning)."""
    context = multiprocessing.get_context("spawn")
    updates = context.Queue()
    pool = futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                       initializer=_start_pool_worker,
                                       initargs=(updates, use_images))
    try:
        pending = {pool.submit(_pool_worker, str(dataset.root), sequence,
                               str(detections_dir / f"{sequence}.txt"), config, use_images,
                               defer_fit): sequence for sequence in order}
        inputs = summary_inputs(dataset, detections_dir, selected, config)
        if config.rules.scorer == "pooled":
            import sklearn.linear_model  # noqa: F401 - for the pooled fit, while they run
        while pending:
            done, _ = futures.wait(pending, timeout=0.25, return_when=futures.FIRST_COMPLETED)
            _drain(updates, bar)
            for future in done:
                sequence = pending.pop(future)
                try:
                    results[sequence] = future.result()
                except Exception as error:  # noqa: BLE001 - a worker died
                    results[sequence] = SequenceResult(
                        sequence, empty_flags(), empty_proposals(), {},
                        f"worker failed: {type(error).__name__}: {error}"
                        + (_broken_pool_hint() if isinstance(error, BrokenProcessPool)
                           else ""))
                bar.finish_sequence(results[sequence])
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise

    def close() -> None:
        pool.shutdown(wait=True)
        updates.close()

    closing = threading.Thread(target=close, name="scan-pool-shutdown", daemon=True)
    closing.start()
    return inputs, closing


def _broken_pool_hint() -> str:
    """Why the workers may have died, where the calling script is the likely cause: spawned
    workers import the main script again, and one without a ``__main__`` guard starts the
    scan anew in each worker, which Python refuses (the worker dies as it starts)."""
    script = multiprocessing.spawn.get_preparation_data("scan").get("init_main_from_path")
    if script is None:
        return ""
    return (f" (the scan's workers are spawned and each imports {script} again: a script "
            "that scans with jobs > 1 must make the call under `if __name__ == "
            "\"__main__\":`, or scan with jobs=1)")


def _drain(updates, bar: ProgressBar) -> None:
    while True:
        try:
            sequence, done, total = updates.get_nowait()
        except queue.Empty:
            return
        bar.update(sequence, done, total)
