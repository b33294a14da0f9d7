"""The scan's faster paths give what the plain ones give: frame ranks through a table, the
report's per-sequence rows by position, progress from pool workers without a manager process."""

from __future__ import annotations

import threading

import numpy as np
import pandas as pd
import pytest
from test_scan_run import make_root

from sftrack.matching import _frame_ranks, frame_pair_coverage, frame_pair_ious
from uavdt_refine import scan
from uavdt_refine.flags import read_flags
from uavdt_refine.report import render_report, timeline_svg
from uavdt_refine.scan import run_scan


@pytest.mark.parametrize("offset, step", [(1, 1), (500, 1), (0, 7), (1, 100_000), (-40, 3)])
def test_frame_ranks_are_the_ranks_among_the_distinct_frames(offset, step):
    rng = np.random.default_rng(step)
    frames_a = offset + step * rng.integers(0, 300, 400)
    frames_b = offset + step * rng.integers(100, 500, 250)
    rank_a, rank_b, count = _frame_ranks(frames_a, frames_b)
    distinct = np.unique(np.concatenate([frames_a, frames_b]))
    assert count == len(distinct)
    np.testing.assert_array_equal(rank_a, np.searchsorted(distinct, frames_a))
    np.testing.assert_array_equal(rank_b, np.searchsorted(distinct, frames_b))


def _boxes(rng, count):
    return np.column_stack([rng.uniform(0, 200, count), rng.uniform(0, 200, count),
                            rng.uniform(5, 60, count), rng.uniform(5, 60, count)])


@pytest.mark.parametrize("pairs", [frame_pair_ious, frame_pair_coverage])
def test_pairs_are_the_same_for_compact_and_sparse_frame_numbers(pairs):
    """Frame numbers spread far apart are ranked by sorting, a sequence's by a table: the pairs
    (positions, values, order) must not depend on which."""
    rng = np.random.default_rng(3)
    frames_a, frames_b = rng.integers(1, 40, 600), rng.integers(1, 40, 500)
    boxes_a, boxes_b = _boxes(rng, 600), _boxes(rng, 500)
    compact = pairs(frames_a, boxes_a, frames_b, boxes_b)
    sparse = pairs(frames_a * 10**9, boxes_a, frames_b * 10**9, boxes_b)
    assert len(compact[0]) > 100
    for got, expected in zip(compact, sparse, strict=True):
        np.testing.assert_array_equal(got, expected)


def test_the_report_draws_each_sequence_from_its_own_rows(tmp_path):
    root = make_root(tmp_path, sequences=("S0001", "S0002", "S0003"))
    summary = run_scan(root, tmp_path / "out", progress=False, report=False)
    flags = read_flags(tmp_path / "out" / "flags.parquet")
    # Interleave the sequences' rows: the report must not rely on the scan's row order.
    shuffled = flags.sample(frac=1.0, random_state=0)
    report = render_report(shuffled, summary)
    for sequence, stats in summary["per_sequence"].items():
        rows = shuffled[shuffled["sequence"] == sequence]
        assert len(rows)
        assert timeline_svg(rows, stats["frames"]) in report
    no_flags = render_report(flags.iloc[:0], summary)
    assert no_flags.count("<p>No flags.</p>") == len(summary["per_sequence"])


def test_pool_workers_report_progress_and_the_pool_is_shut_down(tmp_path, monkeypatch):
    updates: list[tuple[str, int, int]] = []

    class RecordingBar(scan.ProgressBar):
        def update(self, sequence: str, done: int, total: int) -> None:
            updates.append((sequence, done, total))
            super().update(sequence, done, total)

    monkeypatch.setattr(scan, "ProgressBar", RecordingBar)
    root = make_root(tmp_path)
    summary = run_scan(root, tmp_path / "out", jobs=2, progress=False, report=False)
    assert summary["failed"] == {}
    assert {sequence for sequence, _, _ in updates} == {"S0001", "S0002"}
    assert all(0 <= done <= total for _, done, total in updates)
    assert not any(thread.name == "scan-pool-shutdown" for thread in threading.enumerate())
    serial = run_scan(root, tmp_path / "serial", progress=False, report=False)
    pd.testing.assert_frame_equal(read_flags(tmp_path / "out" / "flags.parquet"),
                                  read_flags(tmp_path / "serial" / "flags.parquet"))
    assert serial["counts"] == summary["counts"]


def test_the_timeline_draws_one_bar_per_busy_frame_bin():
    flags = pd.DataFrame({"kind": ["missing", "missing", "missing", "missing", "spurious"],
                          "frame": [1, 1, 2, 10, 5]})
    svg = timeline_svg(flags, 10)
    # 10 frames in 10 bins of (760 - 90) / 10 = 67 px; bars scaled to the busiest bin (18 px).
    assert ('<rect x="90.0" y="2.0" width="67.0" height="18.0" fill="#d62728">'
            '<title>missing: 2 boxes near frame 1</title></rect>') in svg
    assert '<rect x="157.0" y="11.0" width="67.0" height="9.0"' in svg
    assert '<rect x="693.0" y="11.0" width="67.0" height="9.0"' in svg
    assert "missing: 1 boxes near frame 10</title>" in svg
    # The second lane (spurious) starts 22 px lower; its one bar is the busiest of its lane.
    assert ('<rect x="358.0" y="24.0" width="67.0" height="18.0"' in svg
            and "spurious: 1 boxes near frame 5</title>" in svg)
    assert svg.count("<rect") == 2 + 3 + 1  # two lane backgrounds, three bars and one
