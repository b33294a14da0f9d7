"""Review app internals without a browser: queue, state from the journal, frames, overlay, CLI."""

from __future__ import annotations

import time

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from sftrack.io import InputError
from uavdt_refine.cli import app
from uavdt_refine.flags import write_flags
from uavdt_refine.journal import Journal
from uavdt_refine.layout import open_dataset
from uavdt_refine.review import ReviewConfig, open_review
from uavdt_refine.review.frames import FrameConfig, FrameSource
from uavdt_refine.review.overlay import OverlayBox, draw_boxes, overlay_html
from uavdt_refine.review.sample import frame_code_colour, write_review_sample
from uavdt_refine.review.state import ReviewData, ReviewState, next_position


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    return write_review_sample(tmp_path_factory.mktemp("state") / "sample", frames=14)


def journal_for(sample, path):
    return Journal.open_for(path, flags_path=sample.flags_path, dataset_root=sample.root)


def test_queue_is_sorted_by_score_and_filters_combine(sample, tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    scores = data.flags["score"].to_numpy()
    assert (np.diff(scores) <= 0).all()
    with journal_for(sample, tmp_path / "j.db") as journal:
        state = ReviewState(data, journal)
        first, second = (int(i) for i in data.flag_ids[:2])
        journal.record("accept", reviewer="ana", sequence=str(data.flag(0)["sequence"]),
                       flag_id=first)
        journal.record("reject", reviewer="ana", sequence=str(data.flag(1)["sequence"]),
                       flag_id=second)
        news = state.refresh()
        assert list(news["action"]) == ["accept", "reject"]
        assert len(state.refresh()) == 0  # nothing new: one cheap query
        assert state.status_of(0) == "accept" and state.status_of(1) == "reject"
        undecided = state.queue_mask(status="undecided")
        assert not undecided[:2].any() and undecided[2:].all()
        assert next_position(undecided, None, +1) == 2
        assert next_position(state.queue_mask(status="decided"), 0, +1) == 1
        assert next_position(state.queue_mask(status="decided"), 1, +1) is None
        gaps = state.queue_mask(kind="gap", sequence="M0102")
        assert set(data.flags.loc[gaps, "kind"]) == {"gap"}
        assert set(data.flags.loc[gaps, "sequence"]) == {"M0102"}
        counts = state.counts()
        assert (counts.reviewed, counts.total) == (2, len(data))
        assert counts.per_sequence["total"].sum() == len(data)
        assert counts.per_sequence["reviewed"].sum() == 2


def test_gt_edits_from_the_journal_are_found_by_frame(sample, tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    with journal_for(sample, tmp_path / "j.db") as journal:
        state = ReviewState(data, journal)
        journal.record("delete", reviewer="ana", sequence="M0101", payload={"frame": 3, "id": 1})
        undone = journal.record("add", reviewer="ana", sequence="M0101",
                                payload={"frame": 3, "left": 1, "top": 1, "width": 5,
                                         "height": 5})
        journal.record("undo", reviewer="ana", sequence="M0101",
                       payload={"decision_id": undone})
        state.refresh()
        assert [e["action"] for e in state.gt_edits_at("M0101", 3)] == ["delete"]
        assert state.gt_edits_at("M0101", 4) == []


def test_flags_for_a_sequence_without_ground_truth_are_refused(sample, tmp_path):
    flags = pd.read_parquet(sample.flags_path)
    flags.loc[0, "sequence"] = "M9999"
    path, _ = write_flags(flags, tmp_path / "scan")
    with pytest.raises(InputError, match="M9999"):
        ReviewData.load(sample.root, path)


def test_frame_cache_is_bounded_and_prefetch_fills_it(sample):
    source = FrameSource(open_dataset(sample.root), FrameConfig(cache_frames=4))
    try:
        for frame in range(1, 11):
            source.get("M0101", frame)
        assert len(source) == 4
        assert not source.cached("M0101", 1) and source.cached("M0101", 10)
        source.prefetch([("M0102", 2), ("M0102", 3)])
        for _ in range(200):
            if source.cached("M0102", 2) and source.cached("M0102", 3):
                break
            time.sleep(0.02)
        assert source.cached("M0102", 2) and source.cached("M0102", 3)
        hits = source.hits
        frame = source.get("M0102", 3)
        assert source.hits == hits + 1
        assert (frame.width, frame.height, frame.kind) == (512, 270, "image")  # the default
        pixel = frame.rgb()[4, 4].astype(int)
        assert np.abs(pixel - frame_code_colour(3)).max() < 20
    finally:
        source.close()


def test_frames_are_downscaled_and_blank_without_images(tmp_path):
    with_images = write_review_sample(tmp_path / "a", sequences=("M0101",), frames=12)
    source = FrameSource(open_dataset(with_images.root), FrameConfig(display_width=512))
    frame = source.get("M0101", 2)
    assert (frame.width, frame.height) == (512, 270)
    assert (frame.source_width, frame.source_height) == (1024, 540)
    missing = source.get("M0101", 99)
    assert missing.kind == "missing" and missing.width == 512
    source.close()
    no_images = write_review_sample(tmp_path / "b", sequences=("M0101",), frames=12,
                                    images=False)
    blank = FrameSource(open_dataset(no_images.root)).get("M0101", 5)
    assert blank.kind == "blank" and (blank.width, blank.height) == (512, 270)
    assert (blank.source_width, blank.source_height) == (1024, 540)


def test_overlay_escapes_labels_and_marks_the_current_flag(sample):
    frame = FrameSource(open_dataset(sample.root), FrameConfig(display_width=1024)).get(
        "M0101", 1)
    boxes = [OverlayBox(10, 20, 30, 40, "current", "flag 3 <b>", flag_id=3),
             OverlayBox(50, 60, 10, 10, "gt", "7")]
    text = overlay_html(frame, boxes, caption="M0101 & more")
    assert 'data-role="current" data-flag="3"' in text
    assert "<b>" not in text and "&lt;b&gt;" in text and "M0101 &amp; more" in text
    assert 'viewBox="0 0 1024 540"' in text and 'data-frame="1"' in text
    burned = draw_boxes(frame.rgb(), boxes, 1024, 540)
    assert burned.shape == (540, 1024, 3)
    assert (burned != frame.rgb()).any()
    assert tuple(burned[20, 25]) != tuple(frame.rgb()[20, 25])  # on the top edge of the box


def test_config_refuses_a_remote_host_unless_asked():
    with pytest.raises(ValueError, match="allow-remote"):
        ReviewConfig(host="0.0.0.0")
    assert ReviewConfig(host="0.0.0.0", allow_remote=True).host == "0.0.0.0"
    with pytest.raises(ValueError, match="display_width"):
        FrameConfig(display_width=10)


def test_a_restarted_server_resumes_the_state_of_the_journal(sample, tmp_path):
    journal_path = tmp_path / "review.db"
    first = open_review(sample.root, sample.flags_path, journal_path, ReviewConfig(port=0))
    flag_id = int(first.data.flag_ids[0])
    first.journal.record("accept", reviewer="ana", sequence=str(first.data.flag(0)["sequence"]),
                         flag_id=flag_id)
    first.journal.close()
    second = open_review(sample.root, sample.flags_path, journal_path, ReviewConfig(port=0))
    assert second.state.status_of(0) == "accept"
    assert second.state.counts().reviewed == 1
    second.journal.close()


def test_cli_refuses_a_journal_inside_the_dataset_and_a_remote_host(sample):
    runner = CliRunner()
    inside = runner.invoke(app, ["review", str(sample.root), "--flags", str(sample.flags_path),
                                 "--journal", str(sample.root / "review.db")])
    assert inside.exit_code == 2
    assert "must not be inside the source dataset" in inside.output
    assert not (sample.root / "review.db").exists()
    remote = runner.invoke(app, ["review", str(sample.root), "--flags", str(sample.flags_path),
                                 "--journal", str(sample.root.parent / "r.db"), "--host",
                                 "0.0.0.0"])
    assert remote.exit_code == 2 and "--allow-remote" in remote.output
