"""The semi-real families (uavdt_refine.synth.families): deterministic, and each doing what it
stands for. The default family's bytes are pinned by test_synth_digests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_synth_digests import SEMIREAL, tree_digest

from uavdt_refine.formats import IMAGE_HEIGHT, IMAGE_WIDTH, read_gt
from uavdt_refine.layout import GT_FOLDER, MOTD_FOLDER
from uavdt_refine.synth import (
    EXCLUDED_KINDS,
    FAMILIES,
    build_semireal,
    detector_truth_from_whole,
    read_camera_motion,
    read_injected,
    scene_motion_from_tracks,
    scene_similarity_from_tracks,
    simulate_detections,
)
from uavdt_refine.synth.geometry import apply_affine, cumulative_motion

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"


def build(out: Path, family: str, seed: int = 1) -> Path:
    return build_semireal(FIXTURE, out, seed=seed, frame_counts={"M0208": 300}, family=family)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_each_family_builds_the_same_bytes_for_a_seed(tmp_path, family):
    first = tree_digest(build(tmp_path / "a", family), FIXTURE.resolve())
    again = tree_digest(build(tmp_path / "b", family), FIXTURE.resolve())
    assert first == again
    if family == "default":
        assert first == SEMIREAL
    else:
        assert first != SEMIREAL
        assert tree_digest(build(tmp_path / "c", family, seed=2), FIXTURE.resolve()) != first


def test_skipped_parked_moves_still_tracks_to_the_whole_file_only(tmp_path):
    root = build(tmp_path / "semi", "skipped-parked")
    injected = read_injected(root / "truth" / "injected.csv")
    excluded = injected[injected["kind"].isin(EXCLUDED_KINDS)]
    assert set(excluded["kind"]) == {"excluded_track"} and len(excluded)
    ids = set(excluded["id"])
    # No other injected error touches those tracks but short runs of missing boxes.
    others = injected[~injected["kind"].isin(EXCLUDED_KINDS)]
    assert set(others.loc[others["id"].isin(ids), "kind"]) <= {"missing_box"}
    published = root / MOTD_FOLDER / GT_FOLDER
    gt, whole = read_gt(published / "M0208_gt.txt", "gt"), read_gt(
        published / "M0208_gt_whole.txt", "whole")
    truth_gt = read_gt(root / "truth" / "GT" / "M0208_gt.txt", "gt")
    assert not gt["id"].isin(ids).any()
    kept = whole[whole["id"].isin(ids)]
    assert len(kept) >= len(excluded)
    assert set(kept["out_of_view"]) <= {2, 3}
    # The truth's gt file holds the excluded boxes (and the missing ones of those tracks),
    # exactly as injected.csv records them.
    key = ["frame", "id", "left", "top", "width", "height"]
    truth_rows = truth_gt[truth_gt["id"].isin(ids)][key].reset_index(drop=True)
    recorded = injected[injected["id"].isin(ids)][key]
    assert truth_rows.astype(float).equals(
        recorded.sort_values(["id", "frame"]).reset_index(drop=True).astype(float))
    # Inside the image, and standing still.
    inner = ((excluded["left"] > 10) & (excluded["top"] > 10)
             & (excluded["left"] + excluded["width"] < IMAGE_WIDTH - 10)
             & (excluded["top"] + excluded["height"] < IMAGE_HEIGHT - 10))
    assert inner.mean() >= 0.9
    # Every other box of the published gt file is the default family's.
    default = build(tmp_path / "default", "default")
    default_gt = read_gt(default / MOTD_FOLDER / GT_FOLDER / "M0208_gt.txt", "gt")
    assert default_gt[~default_gt["id"].isin(ids)].reset_index(drop=True).equals(gt)


def _fixture_truth() -> pd.DataFrame:
    return detector_truth_from_whole(read_gt(FIXTURE / "M0208_gt_whole.txt", "whole"))


def test_fixed_sources_stay_put_in_the_world_under_camera_motion():
    frames = 300
    step = np.array([1.5, -0.4])  # px/frame: the scene pans left-up... then the sources follow
    motion = np.tile(np.array([[1.0, 0, 0], [0, 1.0, 0]]), (frames, 1, 1))
    motion[1:, :, 2] = step
    config = FAMILIES["fixed-sources"].detection
    detections = simulate_detections(_fixture_truth(), config, 4, (IMAGE_WIDTH, IMAGE_HEIGHT),
                                     motion, frames=frames)
    sources = detections[detections["source"] <= -2]
    assert sources["source"].nunique() >= 20
    shift = np.cumsum(motion[:, :, 2], axis=0)  # frame 1 -> frame k
    for _, rows in sources.groupby("source"):
        frame = rows["frame"].to_numpy()
        centre = rows[["left", "top"]].to_numpy() + rows[["width", "height"]].to_numpy() / 2
        world = centre - shift[frame - 1]
        size = np.sqrt((rows["width"] * rows["height"]).median())
        assert np.abs(world - np.median(world, axis=0)).max() < 0.15 * size + 1
        # It moves in the image, and starts and stops away from the image edge.
        assert np.ptp(centre[:, 0]) > 0.5 * np.ptp(frame)
        for end in (centre[0], centre[-1]):
            assert 30 < end[0] < IMAGE_WIDTH - 30 and 30 < end[1] < IMAGE_HEIGHT - 30
    lives = sources.groupby("source")["frame"].agg(["min", "max"])
    assert (lives["min"] > 1).all() and (lives["max"] < frames).all()
    # Scores regardless of size: the small sources score as high as the large ones.
    size = np.sqrt(sources["width"] * sources["height"])
    assert sources.loc[size < size.median(), "score"].max() > 0.8


def test_tiny_noisy_doubles_big_vehicles_only():
    truth = _fixture_truth()
    bus = truth["id"].value_counts().index[0]
    truth.loc[truth["id"] == bus, "category"] = 3
    config = FAMILIES["tiny-noisy"].detection
    detections = simulate_detections(truth, config, 7, (IMAGE_WIDTH, IMAGE_HEIGHT), frames=300)
    per_frame = detections[detections["source"] >= 0].groupby(["source", "frame"]).size()
    doubled = per_frame[per_frame > 1]
    assert set(doubled.index.get_level_values("source")) == {bus}
    bus_frames = per_frame.loc[bus]
    assert 0.1 < (bus_frames > 1).mean() < 0.6
    # The second box is the same object: it overlaps the first, but is not the same box.
    rows = detections[detections["source"] == bus].set_index("frame")
    frame = doubled.loc[bus].index[0]
    a, b = rows.loc[frame, ["left", "top", "width", "height"]].to_numpy()[:2]
    assert not np.allclose(a, b)
    assert max(a[0], b[0]) < min(a[0] + a[2], b[0] + b[2])
    # Tiny objects are found less often than by the default detector.
    default = simulate_detections(truth, None, 7, (IMAGE_WIDTH, IMAGE_HEIGHT), frames=300)
    tiny = truth[np.sqrt(truth["width"] * truth["height"]) < 14]
    if len(tiny):
        found = pd.MultiIndex.from_frame(tiny[["frame", "id"]])

        def recall(table: pd.DataFrame) -> float:
            keys = pd.MultiIndex.from_arrays([table["frame"], table["source"]])
            return found.isin(keys).mean()

        assert recall(detections) < recall(default)


def test_synth_cli_takes_a_family(tmp_path):
    from typer.testing import CliRunner

    from uavdt_refine.cli import app

    result = CliRunner().invoke(app, ["synth", str(tmp_path / "out"), "--from-gt", str(FIXTURE),
                                      "--family", "skipped-parked", "--seed", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    injected = read_injected(tmp_path / "out" / "truth" / "injected.csv")
    assert "excluded_track" in set(injected["kind"])
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "bad"), "--from-gt", str(FIXTURE),
                                      "--family", "nope", "--quiet"])
    assert result.exit_code == 2


def _still_scene(frames: int = 200) -> tuple[pd.DataFrame, np.ndarray]:
    """A truth of parked cars under a camera that turns and zooms (0.15 deg and 0.1% a frame,
    plus a pan), two cars driving across, and the camera motion it was made with."""
    rng = np.random.default_rng(3)
    turn, zoom = np.radians(0.15), 1.001
    step = np.array([[zoom * np.cos(turn), -zoom * np.sin(turn), 1.2],
                     [zoom * np.sin(turn), zoom * np.cos(turn), -0.5]])
    motion = np.tile(step, (frames, 1, 1))
    motion[0] = [[1.0, 0, 0], [0, 1.0, 0]]
    chained = cumulative_motion(motion)
    points = rng.uniform([250, 150], [750, 400], (12, 2))
    rows = []
    for k in range(frames):
        placed = apply_affine(chained[k][:2], points)
        size = 24 * np.sqrt(abs(np.linalg.det(chained[k][:2, :2])))
        drivers = np.array([[300 + 3 * k, 200.0], [700 - 3 * k, 350.0]])
        for ident, (x, y) in enumerate(np.vstack([placed, drivers])):
            rows.append((k + 1, ident + 1, round(x - size / 2), round(y - size / 2),
                         round(size), round(size), 1))
    truth = pd.DataFrame(rows, columns=["frame", "id", "left", "top", "width", "height",
                                        "category"])
    return truth, motion


def test_full_scene_motion_follows_the_ground_where_translation_does_not():
    truth, motion = _still_scene()
    frames = len(motion)
    true_chain = cumulative_motion(motion)
    fitted = cumulative_motion(scene_similarity_from_tracks(truth, frames))
    shifted = cumulative_motion(scene_motion_from_tracks(truth, frames))
    angle = np.degrees(np.arctan2(fitted[:, 1, 0], fitted[:, 0, 0]))
    true_angle = np.degrees(np.arctan2(true_chain[:, 1, 0], true_chain[:, 0, 0]))
    assert abs(angle[-1] - true_angle[-1]) < 0.1 * abs(true_angle[-1])
    # A point of the ground seen in frame 1 lands where the ground went, in the last frame.
    ground = np.array([500.0, 270.0])
    truth_end = apply_affine(true_chain[-1][:2], ground)
    assert np.hypot(*(apply_affine(fitted[-1][:2], ground) - truth_end)) < 5.0
    assert np.hypot(*(apply_affine(shifted[-1][:2], ground) - truth_end)) > 20.0


def test_fixed_sources_move_with_the_full_scene_motion(tmp_path):
    root = build(tmp_path / "semi", "fixed-sources")
    assert "zoom, rotation, shift" in (root / "truth" / "README.txt").read_text()
    written = read_camera_motion(root / "truth" / "camera_motion.csv", "M0208")
    whole = read_gt(FIXTURE / "M0208_gt_whole.txt", "whole")
    assert np.allclose(written, scene_similarity_from_tracks(whole, 300), atol=1e-9)
    default = read_camera_motion(build(tmp_path / "default", "default") / "truth"
                                 / "camera_motion.csv", "M0208")
    assert np.allclose(default, scene_motion_from_tracks(whole, 300))


def _small_box_confidence(detections: pd.DataFrame, truth: pd.DataFrame) -> float:
    """Share of the truth boxes under 16 px with a detection of theirs scoring >= 0.5."""
    small = truth[np.sqrt(truth["width"] * truth["height"]) < 16]
    confident = detections[(detections["source"] >= 0) & (detections["score"] >= 0.5)]
    keys = pd.MultiIndex.from_arrays([confident["frame"], confident["source"]])
    return float(pd.MultiIndex.from_frame(small[["frame", "id"]]).isin(keys).mean())


def test_confident_small_is_confident_on_small_objects():
    truth = _fixture_truth()
    # The fixture's boxes, halved: a scene of small objects like much of UAVDT's.
    for column in ("left", "top", "width", "height"):
        truth[column] = truth[column] / 2
    assert (np.sqrt(truth["width"] * truth["height"]) < 16).mean() > 0.3
    size = (IMAGE_WIDTH, IMAGE_HEIGHT)
    confident = simulate_detections(truth, FAMILIES["confident-small"].detection, 5, size,
                                    frames=300)
    default = simulate_detections(truth, None, 5, size, frames=300)
    assert _small_box_confidence(confident, truth) > 0.6
    assert _small_box_confidence(confident, truth) > 3 * _small_box_confidence(default, truth)
    # Few persistent false sources; now and then a duplicate box of a car.
    assert detections_sources(confident) <= 2 < detections_sources(default) + 1
    per_frame = confident[confident["source"] >= 0].groupby(["source", "frame"]).size()
    assert 0.005 < (per_frame > 1).mean() < 0.1


def detections_sources(detections: pd.DataFrame) -> int:
    return int(detections.loc[detections["source"] <= -2, "source"].nunique())


FAMILY_DIGESTS = {
    "confident-small": "84c51e085779626f9a2221e1dee6c747e2c459c2922aa1e4074431700e0116f1",
    "fixed-sources": "86818d99dbeecd1119e639c64f7cb045f07ecedb7c96765db823e5e72bbce788",
    "loose-boxes": "ae2ea5643195c08f17466e5a597078532dd9b0fc91935a6751d3359b3d1744eb",
    "skipped-parked": "1ed54cd05486772a85b52f838d35b787a1cccf0a662baf6058cbf5a6eda3ece5",
    "tiny-noisy": "9c58fe269d3bfae6803e786eb489e98e2dd154276e368a9501275c267869e11c",
}
"""The other families' sets of the fixture (seed 1), recorded before the detector's box
convention settings came (loose-boxes': before its score scale setting; the blur episodes
came later still; all are off by default; default's digest is SEMIREAL)."""


@pytest.mark.parametrize("family", sorted(FAMILY_DIGESTS))
def test_families_without_a_box_convention_score_scale_or_blur_keep_their_bytes(tmp_path, family):
    assert tree_digest(build(tmp_path / "a", family), FIXTURE.resolve()) == FAMILY_DIGESTS[family]


def test_loose_boxes_draw_every_box_in_another_convention():
    truth = _fixture_truth()
    config = FAMILIES["loose-boxes"].detection
    loose = simulate_detections(truth, config, 7, (IMAGE_WIDTH, IMAGE_HEIGHT), frames=300)
    default = simulate_detections(truth, None, 7, (IMAGE_WIDTH, IMAGE_HEIGHT), frames=300)
    # The same draws: the same boxes found, the same scores, only the boxes' convention differs.
    assert len(loose) == len(default)
    assert np.array_equal(np.sort(loose["score"]), np.sort(default["score"]))
    true = loose[loose["source"] > 0].merge(truth, left_on=["frame", "source"],
                                            right_on=["frame", "id"], suffixes=("", "_t"))
    inside = (true["left"] > 1) & (true["top"] > 1) & (
        true["left"] + true["width"] < IMAGE_WIDTH - 1) & (
        true["top"] + true["height"] < IMAGE_HEIGHT - 1)
    true = true[inside]
    ratio = true["width"] / true["width_t"]
    assert np.median(ratio) > 1.12 and np.median(true["height"] / true["height_t"]) > 1.08
    lower = ((true["top"] + true["height"] / 2) - (true["top_t"] + true["height_t"] / 2)
             ) / true["height_t"]
    assert np.median(lower) == pytest.approx(0.08, abs=0.02)
    small = np.sqrt(true["width_t"] * true["height_t"]) < np.median(
        np.sqrt(true["width_t"] * true["height_t"]))
    assert np.median(ratio[small]) > np.median(ratio[~small])  # the padding
    # False detections are drawn in the same convention.
    false_loose = loose[loose["source"] < 0]
    false_default = default[default["source"] < 0]
    assert np.median(false_loose["width"]) > 1.1 * np.median(false_default["width"])


def test_low_scores_squash_every_score_and_keep_the_ranking():
    truth = _fixture_truth()
    config = FAMILIES["low-scores"].detection
    low = simulate_detections(truth, config, 7, (IMAGE_WIDTH, IMAGE_HEIGHT), frames=300)
    default = simulate_detections(truth, None, 7, (IMAGE_WIDTH, IMAGE_HEIGHT), frames=300)
    # The same draws: the same boxes, each score squashed as 0.4 * s ** 2.
    key = ["frame", "source", "left", "top", "width", "height"]
    paired = default.merge(low, on=key, suffixes=("", "_low"))
    assert len(paired) == len(default) == len(low)
    expected = np.maximum(0.4 * paired["score"] ** 2, 1e-4)
    assert np.abs(paired["score_low"] - expected).max() <= 1e-4
    assert (paired["score_low"] <= paired["score"]).all()
    # The ranking is kept (ties only where four decimals cannot tell the scores apart).
    order = np.lexsort((paired["score_low"].to_numpy(), paired["score"].to_numpy()))
    assert (np.diff(paired["score_low"].to_numpy()[order]) >= 0).all()
    # Most true detections now fall below the tracker's high threshold, false ones too.
    assert (low.loc[low["source"] > 0, "score"] < 0.25).mean() > 0.8
    assert (default.loc[default["source"] > 0, "score"] < 0.25).mean() < 0.5
    assert low.loc[low["source"] < 0, "score"].max() < 0.4


def test_camera_blur_cuts_whole_frames_where_the_camera_moves_fast():
    truth = _fixture_truth()
    frames = 300
    # The camera stands still for 150 frames, then pans 9 px a frame while turning.
    motion = np.tile(np.array([[1.0, 0, 0], [0, 1.0, 0]]), (frames, 1, 1))
    turn = np.radians(0.2)
    motion[150:] = [[np.cos(turn), -np.sin(turn), 9.0], [np.sin(turn), np.cos(turn), 0.0]]
    size = (IMAGE_WIDTH, IMAGE_HEIGHT)
    config = FAMILIES["camera-blur"].detection
    blurred = simulate_detections(truth, config, 7, size, motion, frames=frames)
    default = simulate_detections(truth, None, 7, size, motion, frames=frames)
    key = ["frame", "source"]
    found = default[default["source"] > 0].merge(
        blurred[blurred["source"] > 0], on=key, how="left", suffixes=("", "_blur"),
        indicator=True)
    kept = found["_merge"] == "both"
    changed = ~kept | ~np.isclose(found["width"], found["width_blur"]) | ~np.isclose(
        found["score"], found["score_blur"])
    cut = np.unique(found.loc[changed, "frame"])
    hit = found[found["frame"].isin(cut)]
    # Whole frames lose most of their detections together, mostly while the camera moves,
    # and every box that survives there scores lower: the frame blurs, not a track.
    assert len(cut) >= 15 and (cut > 150).mean() > 0.8
    assert kept[hit.index].mean() < 0.5
    assert (hit.loc[kept[hit.index], "score_blur"] < hit.loc[kept[hit.index], "score"]).all()
    assert 0.02 < len(cut) / frames < 0.5
    # The small objects are lost most, and the survivors are the smear's: wider along the
    # pan (9 px a frame), not taller.
    size = np.sqrt(hit["width"] * hit["height"])
    small = size < np.median(size)
    assert kept[hit.index][small].mean() < kept[hit.index][~small].mean()
    survivors = hit[kept[hit.index] & (hit["frame"] > 150)]
    assert len(survivors)
    assert np.median(survivors["width_blur"] - survivors["width"]) > 6
    assert np.median(np.abs(survivors["height_blur"] - survivors["height"])) < 3
    # The random false positives are no things in the scene: the blur leaves them be.
    columns = ["frame", "left", "top", "width", "height", "score"]
    assert blurred.loc[blurred["source"] == -1, columns].reset_index(drop=True).equals(
        default.loc[default["source"] == -1, columns].reset_index(drop=True))


@pytest.mark.parametrize("setting", [{"blur_episode_rate": (0.0, 1.5)},
                                     {"blur_frames": (0.5, 10.0)}, {"blur_keep": 1.2},
                                     {"blur_speed_scale": 0.0}, {"blur_streak": -1.0}])
def test_blur_settings_out_of_range_are_refused(setting):
    from uavdt_refine.synth import DetectionConfig

    with pytest.raises(ValueError, match=next(iter(setting))):
        DetectionConfig(**setting)
