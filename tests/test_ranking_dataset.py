"""The re-ranker's own features, measured in the dataset, and how it learns from few groups."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.flags import normalise_flags, read_flags
from uavdt_refine.formats import InputError, write_detections
from uavdt_refine.journal import Journal, JournalMismatchError
from uavdt_refine.rank_features import (
    DATASET_FEATURES,
    IMAGE_FEATURES,
    STRETCH_CUE_FEATURES,
    TRACK_CUE_FEATURES,
    MeasuredFeatures,
    PairedFrameMotion,
    dataset_features,
    image_features,
)
from uavdt_refine.ranking import (
    MODEL_NAME,
    MODEL_REVISION,
    UNIT_FLAGS,
    flag_features,
    rank_flags,
)
from uavdt_refine.review.sample import write_review_sample
from uavdt_refine.rules.features import group_medians, visibility_class

DETECTION_SCORE = 0.8


@pytest.fixture
def sample(tmp_path):
    """The review sample with detections on every visible vehicle (track 6, which nobody
    annotated, included; track 5, the annotation with no vehicle, not)."""
    made = write_review_sample(tmp_path / "sample", frames=24, images=False, proposals=False)
    folder = made.root / "UAV-benchmark-MOTD_v1.0" / "RES_DET" / "det_test"
    folder.mkdir(parents=True)
    for sequence, part in made.truth.groupby("sequence"):
        write_detections(part.assign(score=DETECTION_SCORE, category=1), folder / f"{sequence}.txt")
    return made


def column(features: np.ndarray, name: str) -> np.ndarray:
    return features[:, DATASET_FEATURES.index(name)]


def test_detection_support_is_measured_where_the_flags_lie(sample):
    flags = read_flags(sample.flags_path)
    features = dataset_features(sample.root, flags)
    assert features.shape == (len(flags), len(DATASET_FEATURES))
    kind = flags["kind"].astype(str).to_numpy()
    hit, score = column(features, "detection_hit"), column(features, "detection_score")
    # the unannotated vehicle is detected all along; the annotation with no vehicle never is
    assert (hit[kind == "missing"] == 1).all()
    np.testing.assert_allclose(score[kind == "missing"], DETECTION_SCORE)
    assert (hit[kind == "spurious"] == 0).all() and (score[kind == "spurious"] == 0).all()
    # the vehicle of the out-of-span stretch has left: its GT goes on undetected
    assert (hit[kind == "out_of_span"] == 0).all()
    # the stretch's own length, the same for every flag of a group
    length = pd.Series(column(features, "log_length")).groupby(flags["group"].to_numpy())
    assert (length.nunique() == 1).all()
    np.testing.assert_allclose(length.first().to_numpy(),
                               np.log10(flags.groupby("group").size().to_numpy()))
    # the same inputs, the same features; any row order
    shuffled = flags.sample(frac=1.0, random_state=1)
    again = dataset_features(sample.root, shuffled)
    np.testing.assert_array_equal(again, features[shuffled.index.to_numpy()])


def test_a_root_without_detections_leaves_the_detector_features_out(sample, tmp_path):
    flags = read_flags(sample.flags_path)
    gt_only = tmp_path / "alone" / "GT"  # a GT folder with no detections beside it
    shutil.copytree(sample.root / "UAV-benchmark-MOTD_v1.0" / "GT", gt_only)
    features = dataset_features(gt_only, flags)
    for name in ("detection_hit", "detection_score", "stray_support_rate", "mean_score",
                 "max_detection_score"):
        assert np.isnan(column(features, name)).all(), name
    # what the GT alone says is still measured
    assert np.isfinite(column(features, "other_gt_iou")).all()
    assert np.isfinite(column(features, "static_fraction")).all()
    # and the ranking runs on it
    assert len(flag_features(flags, gt_only).flags) == len(flags)


def test_rank_measures_in_the_root_and_refuses_unknown_detections(sample, tmp_path):
    flags = read_flags(sample.flags_path)
    journal_path = tmp_path / "review.db"
    with Journal.open_for(journal_path, flags_path=sample.flags_path,
                          dataset_root=sample.root) as journal:
        for group in flags["group"].unique()[:4]:
            real = flags.loc[flags["group"] == group, "kind"].iloc[0] != "spurious"
            journal.record_many([{"action": "accept" if real else "reject",
                                  "sequence": str(row.sequence), "flag_id": int(row.flag_id)}
                                 for row in flags[flags["group"] == group].itertuples()],
                                reviewer="ana")
    base = ["rank", sample.root, "--flags", sample.flags_path, "--journal", journal_path]
    outs = [tmp_path / "one.parquet", tmp_path / "two.parquet"]
    for out in outs:
        result = CliRunner().invoke(app, [str(a) for a in [*base, "--out", out]])
        assert result.exit_code == 0, result.output
        assert f"model {MODEL_NAME}-{MODEL_REVISION}-" in result.output
    assert outs[0].read_bytes() == outs[1].read_bytes()
    result = CliRunner().invoke(app, [str(a) for a in [*base, "--out", tmp_path / "x.parquet",
                                                       "--detections", "nothing"]])
    assert result.exit_code == 2
    assert "det_test" in result.output and not (tmp_path / "x.parquet").exists()


def long_groups(frames: int = 4 * UNIT_FLAGS, count: int = 6) -> pd.DataFrame:
    """Missing stretches of ``frames`` flags each, scored 0.50 or 0.51 by turns (a tool that
    ranks them, if weakly: so the refit is checked); the evidence ``strength`` is high in the
    first half of every stretch, low after."""
    rows = []
    for group in range(1, count + 1):
        for step in range(frames):
            rows.append({"sequence": "M0101", "frame": 1 + step + 200 * group, "kind": "missing",
                         "left": 50.0 * group + step, "top": 100.0, "width": 20.0,
                         "height": 12.0, "gt_id": -1, "proposal_id": group, "group": group,
                         "score": 0.5 + 0.01 * (group % 2), "category": 1,
                         "evidence": json.dumps(
                             {"strength": 0.9 if step < frames // 2 else 0.1})})
    return normalise_flags(pd.DataFrame(rows))


def test_long_groups_are_learnt_from_in_units_and_checked_on_few_groups():
    """Six decided stretches, each real in its first half only: too few groups for folds, so
    the refit is checked by leaving the pairs of groups out, and it moves the undecided
    stretches' strong halves above their weak ones; two decided stretches are too few groups
    to carry it (each real and false once)."""
    flags = long_groups(count=10)

    def labels_of_first(groups: int) -> pd.Series:
        decided = flags[flags["group"] <= groups]
        return pd.Series((decided["frame"] - 200 * decided["group"] <= 2 * UNIT_FLAGS)
                         .to_numpy(), index=pd.Index(decided["flag_id"].to_numpy(),
                                                     dtype="int64"))

    labels = labels_of_first(6)
    ranking = rank_flags(flags, labels)
    check = ranking.summary["families"]["adding"]
    assert check["groups"] == 6 and check["units"] == 24
    assert check["refit"] and check["refit_auc"] > check["scan_auc"]
    table = ranking.table[ranking.table["group"] > 6]
    strong = json_values(table, "strength") > 0.5
    assert table.loc[strong, "score"].min() > table.loc[~strong, "score"].max()
    assert rank_flags(flags, labels).table.equals(ranking.table)
    few = rank_flags(flags, labels_of_first(2))
    assert not few.summary["families"]["adding"]["refit"]
    np.testing.assert_array_equal(few.table["score"], few.table["prior_score"])


def json_values(table: pd.DataFrame, key: str) -> np.ndarray:
    return np.array([json.loads(text)[key] for text in table["evidence"]])


def test_workers_measure_the_same_features_and_carry_a_bad_file_back(sample, tmp_path):
    flags = read_flags(sample.flags_path)
    alone = dataset_features(sample.root, flags)
    assert alone.tobytes() == dataset_features(sample.root, flags, jobs=2).tobytes()
    # a malformed GT file read in a worker is the same error, naming its file and line
    broken = tmp_path / "broken"
    shutil.copytree(sample.root, broken)
    gt_path = broken / "UAV-benchmark-MOTD_v1.0" / "GT" / "M0102_gt.txt"
    lines = gt_path.read_text().splitlines()
    gt_path.write_text("\n".join([*lines[:2], "1,2,x,4,5,6,1,-1,-1", *lines[3:]]) + "\n")
    for jobs in (1, 2):
        with pytest.raises(InputError) as error:
            dataset_features(broken, flags, jobs=jobs)
        assert error.value.path == str(gt_path) and error.value.line == 3
        assert "not a number" in str(error.value) and "'x'" in str(error.value)
    with pytest.raises(ValueError, match="jobs"):
        dataset_features(sample.root, flags, jobs=0)


def test_features_measured_in_the_background_are_those_measured_at_once(sample):
    flags = read_flags(sample.flags_path)
    at_once = flag_features(flags, sample.root)
    for jobs in (1, 2):
        with MeasuredFeatures.start(sample.root, flags, jobs=jobs) as measuring:
            background = flag_features(flags, measuring=measuring)
        assert background.digest == at_once.digest
        for name, groups in at_once.families.items():
            assert background.families[name].dense.tobytes() == groups.dense.tobytes()
    # leaving the block before the result stops the workers; a new measurement still runs
    with pytest.raises(KeyError), MeasuredFeatures.start(sample.root, flags, jobs=2):
        raise KeyError("the caller failed meanwhile")
    assert dataset_features(sample.root, flags, jobs=2).tobytes() == dataset_features(
        sample.root, flags).tobytes()


def test_a_journal_bound_with_the_flags_read_once_is_bound_to_the_file(sample, tmp_path):
    flags = read_flags(sample.flags_path)
    path = tmp_path / "review.db"
    shuffled = flags.sample(frac=1.0, random_state=3)  # the app holds them in queue order
    with Journal.open_for(path, flags_path=sample.flags_path, dataset_root=sample.root,
                          flags=shuffled):
        pass
    with Journal.open_for(path, flags_path=sample.flags_path, dataset_root=sample.root):
        pass  # the file's own identity: the same
    moved = flags.assign(left=flags["left"] + (flags["flag_id"] == flags["flag_id"].min()))
    with pytest.raises(JournalMismatchError):
        Journal.open_for(path, flags_path=sample.flags_path, dataset_root=sample.root,
                         flags=moved)


def test_group_medians_are_pandas_groupby_medians():
    generator = np.random.default_rng(7)
    for _ in range(200):
        count = int(generator.integers(1, 12))
        size = int(generator.integers(0, 60))
        group = generator.integers(0, count, size)
        values = np.round(generator.normal(size=size) * 10.0 ** generator.uniform(-3, 3), 3)
        values[generator.random(size) < 0.2] = np.nan
        expected = pd.Series(values, dtype=np.float64).groupby(group).median().reindex(
            range(count)).to_numpy()
        np.testing.assert_array_equal(group_medians(group, values, count), expected)


def test_visibility_class_reads_the_first_attribute_row_of_each_box():
    attributes = pd.DataFrame({"frame": [1, 1, 2, 2, 3], "id": [4, 5, 4, 4, -1],
                               "occlusion": [2, 1, 3, 4, 2], "out_of_view": [1, 1, 2, 1, 2]})
    boxes = pd.DataFrame({"frame": [2, 1, 1, 3, 9, 3], "id": [4, 5, 4, -1, 4, 4]})
    # (2, 4) twice: the first row counts; (1, 5) is in view, not occluded; (9, 4), (3, 4) none
    np.testing.assert_array_equal(visibility_class(boxes, attributes), [32, 0, 21, 22, 0, 0])
    assert (visibility_class(boxes, None) == 0).all()


def test_image_cues_are_measured_in_the_frames_for_flags_tied_to_a_gt_track(tmp_path):
    """The sample with frames: the hole of track 2 shows its vehicle (the cues learnt from the
    sequence's own annotated boxes say object), the boxes of track 3 after its vehicle left
    show the ground; a missing stretch has no track to compare with (NaN), and a root without
    frames gives NaN everywhere."""
    made = write_review_sample(tmp_path / "frames", frames=24, images=True, proposals=False)
    flags = read_flags(made.flags_path)
    cues = image_features(made.root, flags)
    assert cues.shape == (len(flags), len(IMAGE_FEATURES))
    kind = flags["kind"].astype(str).to_numpy()
    ratio = cues[:, IMAGE_FEATURES.index("image_log_ratio")]
    around = cues[:, IMAGE_FEATURES.index("surroundings_similarity")]
    track_cues = [IMAGE_FEATURES.index(name) for name in TRACK_CUE_FEATURES]
    stretch = [IMAGE_FEATURES.index(name) for name in STRETCH_CUE_FEATURES]
    assert np.isnan(cues[kind == "missing"][:, track_cues]).all()
    assert np.isnan(cues[kind != "missing"][:, stretch]).all()
    assert np.isfinite(ratio[kind != "missing"]).all()
    assert (ratio[kind == "gap"] > 0).all() and (ratio[kind == "out_of_span"] < 0).all()
    assert around[kind == "out_of_span"].min() > around[kind == "gap"].max()
    # the same values in any row order
    shuffled = flags.sample(frac=1.0, random_state=2)
    np.testing.assert_array_equal(image_features(made.root, shuffled),
                                  cues[shuffled.index.to_numpy()])
    # the ranking's features carry them as columns of their own
    with_images = flag_features(flags, made.root, images=True)
    without = flag_features(flags, made.root)
    assert with_images.digest != without.digest
    ranked = rank_flags(flags, pd.Series(dtype=bool, index=pd.Index([], dtype="int64")),
                        features=with_images)
    np.testing.assert_array_equal(ranked.table["score"], ranked.table["prior_score"])

    blind = write_review_sample(tmp_path / "blind", frames=24, images=False, proposals=False)
    assert np.isnan(image_features(blind.root, read_flags(blind.flags_path))).all()


def test_stretches_without_a_gt_track_are_judged_by_how_they_stand_out_and_move(tmp_path):
    """The sample's unannotated vehicle (a missing stretch) against a stretch of flags on
    empty road that keeps still (a false source fixed in the world): the vehicle stands out
    from the ground and moves against it, and the cues learnt from the sequence's annotated
    boxes say object for it, ground for the road."""
    made = write_review_sample(tmp_path / "frames", frames=24, images=True, proposals=False)
    flags = read_flags(made.flags_path)
    vehicle = flags[(flags["kind"] == "missing") & (flags["sequence"] == "M0101")]
    truth = made.truth[made.truth["sequence"] == "M0101"]
    # the first place on a grid that no vehicle ever comes near
    width, height = vehicle["width"].median(), vehicle["height"].median()
    road = next((left, top) for top in range(20, 500, 40) for left in range(20, 960, 40)
                if not ((truth["left"] < left + 2 * width) & (truth["left"] + truth["width"]
                        > left - width) & (truth["top"] < top + 2 * height)
                        & (truth["top"] + truth["height"] > top - height)).any())
    still = vehicle.assign(left=float(road[0]), top=float(road[1]), width=width,
                           height=height, group=int(flags["group"].max()) + 1,
                           flag_id=vehicle["flag_id"].to_numpy() + int(flags["flag_id"].max()) + 1)
    both = pd.concat([flags, still], ignore_index=True)
    cues = image_features(made.root, both)
    on_vehicle = both["flag_id"].isin(vehicle["flag_id"]).to_numpy()
    on_road = both["flag_id"].isin(still["flag_id"]).to_numpy()

    def value(name: str, rows: np.ndarray) -> float:
        values = cues[rows, IMAGE_FEATURES.index(name)]
        assert np.isfinite(values).all()
        return float(np.median(values))

    assert value("stretch_image_log_ratio", on_vehicle) > 0 > value("stretch_image_log_ratio",
                                                                    on_road)
    assert value("ground_contrast", on_vehicle) > value("ground_contrast", on_road)
    assert value("log_world_fixed_mse", on_vehicle) > value("log_world_fixed_mse", on_road)
    assert value("log_scene_travel", on_vehicle) > -1 > value("log_scene_travel", on_road)
    # the vehicle's own values do not depend on the other flags
    alone = image_features(made.root, flags)
    np.testing.assert_array_equal(alone[(flags["kind"] == "missing").to_numpy()
                                        & (flags["sequence"] == "M0101").to_numpy()],
                                  cues[on_vehicle])


def test_paired_frame_motion_follows_a_shifted_picture():
    generator = np.random.default_rng(3)
    texture = generator.integers(0, 255, (60, 100, 3)).astype(np.uint8)
    first = cv2.resize(texture, (800, 480), interpolation=cv2.INTER_CUBIC)
    moved = np.roll(first, (7, -12), axis=(0, 1))  # 12 px left, 7 px down
    frames = {1: first, 11: moved}
    motion = PairedFrameMotion(frames.get)
    carried = motion.carry(np.array([400 + 240j, 300 + 200j]), np.array([1, 1]),
                           np.array([11, 11]))
    np.testing.assert_allclose(carried, [388 + 247j, 288 + 207j], atol=0.5)
    # a frame that cannot be read: the identity
    assert motion.carry(np.array([5 + 5j]), np.array([1]), np.array([30]))[0] == 5 + 5j
