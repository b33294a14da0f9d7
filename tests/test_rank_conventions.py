"""``rank`` takes the detections' score scale and box conventions from the scan's summary.json
beside the flags where it is the scan of the same files, and learns them otherwise: the same
ranked bytes either way; a summary of other files, or of the conventions not learnt, is not
used (a line on stderr says why)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.box_convention import BoxConvention
from uavdt_refine.cli import app
from uavdt_refine.flags import read_flags
from uavdt_refine.formats import read_detections, write_detections
from uavdt_refine.journal import Journal
from uavdt_refine.layout import open_dataset
from uavdt_refine.rank_features import MeasuredFeatures, image_features
from uavdt_refine.review.sample import write_review_sample
from uavdt_refine.scan import run_scan
from uavdt_refine.score_convention import ScoreScale, learn_conventions, scan_conventions
from uavdt_refine.synth import build_semireal

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"
LEARNT_ANEW = "score scale and box conventions learnt anew"


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    """A low-scores set of two sequences whose detector also boxes 25 % wider and taller
    (both conventions learnt and applied), scanned without frames; a journal of a few
    decided groups of its most common kind. (root, scan folder, journal)."""
    base = tmp_path_factory.mktemp("conventions")
    root = build_semireal(FIXTURE, base / "semi", seed=1, frame_counts={"M0208": 300},
                          family="low-scores")
    dataset = open_dataset(root)
    folder = dataset.detections_dir()
    found = read_detections(folder / "M0208.txt")
    write_detections(found.assign(left=found["left"] - found["width"] * 0.125,
                                  top=found["top"] - found["height"] * 0.125,
                                  width=found["width"] * 1.25, height=found["height"] * 1.25),
                     folder / "M0208.txt")
    for kind in ("gt", "whole"):
        shutil.copy(dataset.gt_path("M0208", kind), dataset.gt_path("M0209", kind))
    shutil.copy(folder / "M0208.txt", folder / "M0209.txt")
    out = base / "scan"
    summary = run_scan(root, out, use_images=False, jobs=1, progress=False, report=False)
    assert summary["score_scale"]["applied"] and summary["box_convention"]["mapped"] == [
        "M0208", "M0209"]
    flags = read_flags(out / "flags.parquet")
    common = flags["kind"].value_counts().index[0]
    journal_path = base / "review.db"
    with Journal.open_for(journal_path, flags_path=out / "flags.parquet",
                          dataset_root=root) as journal:
        for number, group in enumerate(flags.loc[flags["kind"] == common, "group"].unique()[:24]):
            rows = flags[flags["group"] == group]
            journal.record_many([{"action": "accept" if number % 3 else "reject",
                                  "sequence": str(row.sequence), "flag_id": int(row.flag_id)}
                                 for row in rows.itertuples()], reviewer="ana")
    return root, out, journal_path


def rank(root: Path, flags_dir: Path, journal: Path, out: Path, jobs: int = 2):
    result = CliRunner().invoke(app, [str(a) for a in [
        "rank", root, "--flags", flags_dir / "flags.parquet", "--journal", journal,
        "--out", out, "--jobs", jobs]])
    assert result.exit_code == 0, result.output
    return result.output


def flags_copy(scan: Path, folder: Path, summary: dict | None) -> Path:
    """The scan's flags in ``folder``, with ``summary`` as its summary.json (None: none)."""
    folder.mkdir()
    shutil.copy(scan / "flags.parquet", folder / "flags.parquet")
    if summary is not None:
        (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_the_scans_conventions_are_those_rank_would_learn(scanned):
    root, out, _ = scanned
    dataset = open_dataset(root)
    folder = dataset.detections_dir()
    read, why = scan_conventions(out / "summary.json", dataset, folder)
    learnt = learn_conventions(dataset, folder, dataset.sequences)
    assert why == "" and read.score_scale.applied
    assert (read.score_scale.factor, read.score_scale.power) == (
        learnt.score_scale.factor, learnt.score_scale.power)
    assert sorted(read.boxes) == sorted(learnt.boxes) == ["M0208", "M0209"]
    for name, convention in learnt.boxes.items():
        assert convention.applied and read.boxes[name].applied
        found = read_detections(folder / f"{name}.txt")
        pd.testing.assert_frame_equal(read.boxes[name].mapped(found), convention.mapped(found))


def features(root: Path, flags_dir: Path, jobs: int = 2) -> np.ndarray:
    """The flags' dataset features as rank measures them with ``flags_dir``'s summary.json."""
    flags = read_flags(flags_dir / "flags.parquet")
    with MeasuredFeatures.start(root, flags, jobs=jobs,
                                scan_summary=flags_dir / "summary.json") as measuring:
        return measuring.result()


@pytest.mark.parametrize("jobs", [1, 2])
def test_rank_gives_the_same_bytes_with_the_scans_summary_and_without(scanned, tmp_path,
                                                                       jobs):
    root, out, journal = scanned
    said = rank(root, out, journal, tmp_path / "with.parquet", jobs)
    assert LEARNT_ANEW not in said
    without = flags_copy(out, tmp_path / "alone", None)
    said = rank(root, without, journal, tmp_path / "without.parquet", jobs)
    assert f"{LEARNT_ANEW}: no summary.json beside the flags" in said
    assert (tmp_path / "with.parquet").read_bytes() == (tmp_path / "without.parquet").read_bytes()
    assert np.array_equal(features(root, out, jobs), features(root, without, jobs),
                          equal_nan=True)


def tampered(summary: dict) -> dict:
    """The summary with its learnt maps changed (the score scale's factor doubled, every box
    convention's sizes halved): measured with it, the features differ."""
    changed = json.loads(json.dumps(summary))
    changed["score_scale"]["exact"][0] *= 2
    for stats in changed["per_sequence"].values():
        for row in stats["box_convention"]["exact"]:
            row[4:] = [value - np.log(2) for value in row[4:]]
    return changed


def test_a_summary_of_other_files_or_of_conventions_not_learnt_is_not_used(scanned, tmp_path):
    root, out, journal = scanned
    summary = json.loads((out / "summary.json").read_text())
    reference = features(root, out)
    # Control: a summary of these files whose maps were changed is used, and the features
    # differ; so the refusals below are seen in them.
    used = flags_copy(out, tmp_path / "used", tampered(summary))
    assert not np.array_equal(features(root, used), reference, equal_nan=True)
    other_gt = tampered(summary)
    other_gt["inputs"]["gt_sha256"] = "0" * 64
    other_detections = tampered(summary)
    other_detections["inputs"]["detections_sha256"] = "0" * 64
    not_learnt = tampered(summary)
    not_learnt["settings"]["scan"]["learn_score_scale"] = False
    for name, changed, why in (
            ("gt", other_gt, "the scan of other ground truth or detections"),
            ("detections", other_detections, "the scan of other ground truth or detections"),
            ("not_learnt", not_learnt, "did not learn the score scale"),
            ("broken", {**tampered(summary), "score_scale": {"applied": True}},
             "does not hold the learnt conventions")):
        folder = flags_copy(out, tmp_path / name, changed)
        assert np.array_equal(features(root, folder), reference, equal_nan=True), name
        said = rank(root, folder, journal, tmp_path / f"{name}.parquet")
        assert LEARNT_ANEW in said and why in said, name


def test_box_conventions_learnt_against_the_whole_file_are_learnt_anew(scanned, tmp_path):
    """A scan of ``gt_kind = whole`` learnt its box conventions against the whole file: rank,
    which measures against SEQ_gt.txt, learns its own (the summary's score scale is kept)."""
    root, out, journal = scanned
    summary = tampered(json.loads((out / "summary.json").read_text()))
    summary["score_scale"] = json.loads((out / "summary.json").read_text())["score_scale"]
    summary["gt_kind"] = "whole"
    dataset = open_dataset(root)
    folder = flags_copy(out, tmp_path / "whole", summary)
    read, _ = scan_conventions(folder / "summary.json", dataset, dataset.detections_dir())
    assert read.boxes == {} and read.score_scale.applied
    assert np.array_equal(features(root, folder), features(root, out), equal_nan=True)


def test_a_convention_read_back_from_its_summary_summarises_and_maps_as_learnt(scanned):
    root, _, _ = scanned
    dataset = open_dataset(root)
    folder = dataset.detections_dir()
    learnt = learn_conventions(dataset, folder, ["M0208"])
    convention = learnt.boxes["M0208"]
    back = BoxConvention.from_summary(json.loads(json.dumps(convention.summary())))
    assert back.summary() == convention.summary()
    scale = ScoreScale.from_summary(json.loads(json.dumps(learnt.score_scale.summary())))
    assert scale.summary() == learnt.score_scale.summary()
    scores = read_detections(folder / "M0208.txt")["score"].to_numpy()
    assert np.array_equal(scale.mapped(scores), learnt.score_scale.mapped(scores))
    with pytest.raises(ValueError, match="exact"):
        BoxConvention.from_summary({**convention.summary(), "exact": []})


def test_rank_with_images_takes_the_same_conventions_for_the_image_cues(tmp_path):
    """The review sample with frames and a detector boxing 25 % wide and scoring low, scanned:
    the image cues measured with the summary's conventions are those measured with learnt
    ones, and ``rank --images`` gives the same bytes with the summary and without."""
    made = write_review_sample(tmp_path / "frames", frames=60, images=True, proposals=False)
    folder = made.root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_test"
    folder.mkdir(parents=True)
    rng = np.random.default_rng(3)
    for sequence, part in made.truth.groupby("sequence"):
        write_detections(part.assign(left=part["left"] - part["width"] * 0.125,
                                     width=part["width"] * 1.25,
                                     score=np.round(rng.uniform(0.1, 0.3, len(part)), 4),
                                     category=1), folder / f"{sequence}.txt")
    out = tmp_path / "scan"
    run_scan(made.root, out, use_images=False, progress=False, report=False)
    dataset = open_dataset(made.root)
    read, why = scan_conventions(out / "summary.json", dataset, folder)
    assert why == "" and read.score_scale.applied
    assert all(read.boxes[name].applied for name in ("M0101", "M0102"))
    flags = read_flags(out / "flags.parquet")
    np.testing.assert_array_equal(image_features(dataset, flags, conventions=read),
                                  image_features(dataset, flags))
    journal = tmp_path / "review.db"
    with Journal.open_for(journal, flags_path=out / "flags.parquet",
                          dataset_root=made.root) as opened:
        opened.record_many([{"action": "accept" if row.kind != "spurious" else "reject",
                             "sequence": str(row.sequence), "flag_id": int(row.flag_id)}
                            for row in flags.head(40).itertuples()], reviewer="ana")
    without = flags_copy(out, tmp_path / "alone", None)
    outputs = []
    for flags_dir in (out, without):
        outputs.append(tmp_path / f"{flags_dir.name}.parquet")
        result = CliRunner().invoke(app, [str(a) for a in [
            "rank", made.root, "--flags", flags_dir / "flags.parquet", "--journal", journal,
            "--out", outputs[-1], "--images"]])
        assert result.exit_code == 0, result.output
        assert (LEARNT_ANEW in result.output) == (flags_dir == without)
    assert outputs[0].read_bytes() == outputs[1].read_bytes()
