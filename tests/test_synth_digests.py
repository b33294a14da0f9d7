"""The generators give the same bytes as when these digests were recorded.

Digests of what the synthetic world, the detector simulator, the dataset writer and the
semi-real builder produce for a few small inputs, recorded from the code before it moved
(``sftrack/synthetic.py`` + ``uavdt_refine/synth.py`` became the ``uavdt_refine.synth``
package). A move or a refactor must leave every one of them unchanged; a change of behaviour
is a new recording, made on purpose.

Two things are normalised before hashing, because they name where the code or the input
lives rather than what was generated: the truth README's "rendered by MODULE" and the folder
a semi-real set was built from.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

FIXTURE = Path(__file__).parent / "fixtures" / "M0208"

DATASET = {
    0: "ff1cf4d46b40b8916380be3db3055734985691b2142afb734365b6e810e5ffe0",
    1: "abeaef5590cb0bfa216c485dd4c6492046571aaaccab6cea8b8100604de67b97",
}
SCENES = {
    (False, 3): "bbb76acfc2613aec3632c21cb8461ca7225bc37dd7318e53335df0d0f64308d6",
    (False, 7): "df743e1b598141e4403e169f0463864cabc218d76cad279915c65c64d04c8761",
    (True, 5): "cc229f5ddba1abbc108c3f07958d9621fee37dac4390541dc6ff6d034e7ebf38",
}
SEMIREAL = "3a7a1b8eabdf5e9fc74f6a015d1762c5f870107ff1c9cfbd69f18132c8ec2eaf"


def _normalised(path: Path, source: Path | None) -> bytes:
    data = path.read_bytes()
    if path.name == "README.txt":
        data = re.sub(rb"rendered by [\w.]+", b"rendered by <module>", data)
        if source is not None:
            data = data.replace(str(source).encode(), b"<source>")
    return data


def tree_digest(root: Path, source: Path | None = None) -> str:
    """sha256 over every file under ``root``: relative path and bytes, in sorted path order."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        data = _normalised(path, source)
        digest.update(len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


def _table_bytes(table: pd.DataFrame) -> bytes:
    dtypes = ",".join(f"{name}:{dtype}" for name, dtype in table.dtypes.items())
    return dtypes.encode() + b"\n" + table.to_csv(index=False, lineterminator="\n").encode()


def scene_digest(fast: bool, seed: int) -> str:
    """Truth tables, camera motion, a few rendered frames and simulated detections of a scene."""
    from uavdt_refine.synth import (
        DetectionConfig,
        SceneConfig,
        render_frame,
        simulate_detections,
        simulate_scene,
    )

    config = SceneConfig(frames=30, image_width=640, image_height=360, fast=fast)
    scene = simulate_scene(config, seed)
    digest = hashlib.sha256()
    for table in (scene.truth, scene.parked, scene.dense_areas, scene.decoys, scene.annotated()):
        digest.update(_table_bytes(table))
    digest.update(np.ascontiguousarray(scene.camera_motion).tobytes())
    digest.update(np.ascontiguousarray(scene.texture).tobytes())
    digest.update(repr(scene.zoom).encode())
    for frame in (1, 15, 30):
        digest.update(np.ascontiguousarray(render_frame(scene, frame)).tobytes())
    size = (config.image_width, config.image_height)
    truth = pd.concat([scene.truth, scene.parked], ignore_index=True)
    for detections in (
        simulate_detections(truth, None, seed, size, scene.camera_motion, frames=config.frames,
                            false_source_boxes=scene.decoys),
        simulate_detections(scene.truth, None, seed + 1, size, scene.camera_motion,
                            frames=config.frames),
        simulate_detections(scene.truth, DetectionConfig().replace(false_sources=2,
                            recall_size_mid=14.0), seed, size, None, frames=config.frames),
    ):
        digest.update(_table_bytes(detections))
    return digest.hexdigest()


@pytest.mark.parametrize("seed", sorted(DATASET))
def test_synthesize_dataset_writes_the_recorded_bytes(tmp_path, seed):
    from uavdt_refine.synth import synthesize_dataset

    root = synthesize_dataset(tmp_path / "out", sequences=2, frames=40, seed=seed, workers=1)
    assert tree_digest(root) == DATASET[seed]


@pytest.mark.parametrize(("fast", "seed"), sorted(SCENES))
def test_scene_render_and_detections_give_the_recorded_bytes(fast, seed):
    assert scene_digest(fast, seed) == SCENES[(fast, seed)]


def test_build_semireal_writes_the_recorded_bytes(tmp_path):
    from uavdt_refine.synth import build_semireal

    root = build_semireal(FIXTURE, tmp_path / "semi", seed=1, frame_counts={"M0208": 300})
    assert tree_digest(root, FIXTURE.resolve()) == SEMIREAL
