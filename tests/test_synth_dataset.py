"""The synthetic UAVDT-layout dataset: layout, determinism, consistent truth, true camera motion."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from uavdt_refine.cli import app
from uavdt_refine.formats import read_attributes, read_detections, read_gt
from uavdt_refine.layout import open_dataset, validate_dataset
from uavdt_refine.synth import (
    ADDED_KINDS,
    MOVED_KINDS,
    REMOVED_KINDS,
    SceneConfig,
    read_camera_motion,
    read_injected,
    render_frame,
    simulate_scene,
    synthesize_dataset,
)

FRAMES = 40


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "root"
    synthesize_dataset(out, sequences=2, frames=FRAMES, seed=3)
    return out


def digest_tree(root):
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def box_set(table):
    return set(
        map(tuple, table[["frame", "id", "left", "top", "width", "height"]].to_numpy().tolist())
    )


def test_root_opens_in_the_uavdt_layout_and_every_file_reads_back(dataset):
    root = open_dataset(dataset)
    assert root.sequences == ("S0101", "S0102")
    assert validate_dataset(root) == []
    assert set(root.detections_dirs) == {"synth"}
    for sequence in root.sequences:
        assert root.has_images(sequence)
        assert root.image_frame_count(sequence) == FRAMES
        image = cv2.imread(str(root.image_path(sequence, FRAMES)))
        assert image.shape == (540, 1024, 3)
        for kind in ("gt", "whole", "ignore"):
            read_gt(root.gt_path(sequence, kind), kind)
        detections = read_detections(root.detections_dir() / f"{sequence}.txt")
        assert detections["frame"].between(1, FRAMES).all()
        assert set(detections["category"].unique()) <= {1, 2, 3}
        assert read_attributes(root.attributes_path(sequence)).as_dict()["bird_view"]


def test_same_seed_gives_the_same_bytes_and_another_seed_does_not(tmp_path):
    first, second, other = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    synthesize_dataset(first, sequences=1, frames=12, seed=5)
    synthesize_dataset(second, sequences=1, frames=12, seed=5)
    synthesize_dataset(other, sequences=1, frames=12, seed=6)
    assert digest_tree(first) == digest_tree(second)
    assert digest_tree(first) != digest_tree(other)


def test_published_gt_is_clean_minus_removed_plus_added_box_for_box(dataset):
    root = open_dataset(dataset)
    injected = read_injected(dataset / "truth" / "injected.csv")
    assert set(injected["kind"]) == set(REMOVED_KINDS + ADDED_KINDS + MOVED_KINDS)
    for sequence in root.sequences:
        rows = injected[injected["sequence"] == sequence]
        # A drifted box: its true box ("drift") is replaced by the published one ("drifted").
        removed = box_set(rows[rows["kind"].isin(REMOVED_KINDS + ("drift",))])
        added = box_set(rows[rows["kind"].isin(ADDED_KINDS + ("drifted",))])
        for kind in ("whole", "gt"):
            clean = box_set(
                read_gt(
                    dataset
                    / "truth"
                    / "GT"
                    / f"{sequence}_gt{'_whole' if kind == 'whole' else ''}.txt"
                )
            )
            published = box_set(read_gt(root.gt_path(sequence, kind)))
            if kind == "whole":
                assert removed <= clean and not (added & clean)
                assert published == (clean - removed) | added
            else:
                assert published == (clean - removed) | (added - clean)
        whole = read_gt(root.gt_path(sequence, "whole"))
        gt = read_gt(root.gt_path(sequence, "gt"))
        assert box_set(gt) <= box_set(whole)
        # Rows keep the original files' order: by id, then frame.
        assert whole[["id", "frame"]].apply(tuple, axis=1).is_monotonic_increasing


def test_typical_density_sizes_and_categories(dataset):
    root = open_dataset(dataset)
    counts, sides = [], []
    for sequence in root.sequences:
        whole = read_gt(dataset / "truth" / "GT" / f"{sequence}_gt_whole.txt")
        counts.append(whole.groupby("frame").size().mean())
        sides.append(np.minimum(whole["width"], whole["height"]).to_numpy())
        assert whole["frame"].nunique() == FRAMES
    assert 8 <= min(counts) and max(counts) <= 50
    sides = np.concatenate(sides)
    assert sides.min() >= 4 and np.median(sides) <= 45


def warp_error(previous, current, affine):
    """Mean absolute difference between ``current`` and ``previous`` warped by ``affine``, away
    from the borders (where the warp has no source pixels)."""
    warped = cv2.warpAffine(previous, affine, (1024, 540), flags=cv2.INTER_LINEAR)
    return np.mean(np.abs(warped - current)[60:480, 60:964])


def test_camera_motion_csv_matches_the_rendered_frames(dataset):
    root = open_dataset(dataset)
    for sequence in root.sequences:
        motion = read_camera_motion(dataset / "truth" / "camera_motion.csv", sequence, FRAMES)
        assert np.allclose(motion[0], [[1, 0, 0], [0, 1, 0]])
        frame = FRAMES // 2
        previous = cv2.imread(
            str(root.image_path(sequence, frame - 1)), cv2.IMREAD_GRAYSCALE
        ).astype(np.float32)
        current = cv2.imread(str(root.image_path(sequence, frame)), cv2.IMREAD_GRAYSCALE).astype(
            np.float32
        )
        true = motion[frame - 1]
        off_by_one_pixel = true + np.array([[0, 0, 1.0], [0, 0, 0.0]])
        assert warp_error(previous, current, true) < 0.8 * warp_error(
            previous, current, off_by_one_pixel
        )
        assert warp_error(previous, current, true) < 0.5 * warp_error(
            previous, current, np.eye(2, 3)
        )


def test_render_draws_vehicles_where_the_truth_says():
    scene = simulate_scene(SceneConfig(frames=5), seed=11)
    image = render_frame(scene, 3).astype(np.float32)
    empty = cv2.warpAffine(scene.texture, scene.world_to_image[2], (1024, 540)).astype(np.float32)
    truth = scene.truth[(scene.truth["frame"] == 3) & (scene.truth["occlusion_visibility"] > 0.9)]
    assert len(truth) > 5
    changed = np.abs(image - empty).max(axis=2) > 20
    inside = [
        changed[
            int(r.top) : int(r.top + r.height) + 1, int(r.left) : int(r.left + r.width) + 1
        ].mean()
        for r in truth.itertuples()
    ]
    assert np.median(inside) > 0.2
    mask = np.zeros(changed.shape, bool)
    for r in truth.itertuples():
        mask[
            max(int(r.top) - 3, 0) : int(r.top + r.height) + 4,
            max(int(r.left) - 3, 0) : int(r.left + r.width) + 4,
        ] = True
    hidden = scene.truth[scene.truth["frame"] == 3]
    for r in hidden.itertuples():
        mask[
            max(int(r.top) - 3, 0) : int(r.top + r.height) + 4,
            max(int(r.left) - 3, 0) : int(r.left + r.width) + 4,
        ] = True
    assert changed[~mask].mean() < 0.01


def test_an_existing_non_empty_folder_is_refused_and_left_alone(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an empty folder"):
        synthesize_dataset(out, sequences=1, frames=5)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_a_failed_build_leaves_nothing_behind(tmp_path):
    with pytest.raises(ValueError):
        synthesize_dataset(tmp_path / "out", sequences=1, frames=5, scene_config="not a config")
    assert list(tmp_path.iterdir()) == []


def test_cli_synth_without_images(tmp_path):
    out = tmp_path / "cli"
    result = CliRunner().invoke(
        app,
        [
            "synth",
            str(out),
            "--sequences",
            "1",
            "--frames",
            "20",
            "--no-images",
            "--seed",
            "2",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    root = open_dataset(out)
    assert root.sequences == ("S0101",) and not root.has_images("S0101")
    assert (out / "truth" / "README.txt").read_text().startswith("Truth for the dataset")
    table = pd.read_csv(out / "truth" / "camera_motion.csv")
    assert list(table.columns) == ["sequence", "frame", "a00", "a01", "a02", "a10", "a11", "a12"]
    assert len(table) == 20


def test_cli_synth_rejects_bad_input_with_exit_code_2(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "f").write_text("")
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "x"), "--frames", "5"])
    assert result.exit_code == 2
