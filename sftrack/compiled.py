"""The decorator for the compiled kernels (numba) of the tracker and of the box pairing.

A frame of aerial traffic holds a few dozen boxes, so in the tracker numpy's cost per call, not
the arithmetic, was the bill: about 400 array calls a frame. A kernel does one step's work in a
single call, in plain loops. ``sftrack.matching`` scores its candidate box pairs the same way,
without expanding them into temporary arrays.

Kernels use only IEEE operations, in the order of the numpy expressions they stand for, and no
``fastmath``, so they give the same bits (the tests check that against those expressions).
Compiled code is cached beside the source (``cache=True``): the first run of a fresh checkout
compiles once, later processes load it in a fraction of a second.
"""

from __future__ import annotations

import numba

#: ``@kernel`` compiles a function in nopython mode, cached, releasing the GIL.
kernel = numba.njit(cache=True, nogil=True)


def warm_up() -> None:
    """Compile every kernel, or load it from the cache: a short synthetic sequence tracked
    without and with images, and a lone box (a one-row track table is a contiguous column, a
    type of its own to numba); the sequence's boxes paired by frame. ``make install`` runs this,
    so the first scan after installing does not wait for the compiler (about half a minute)."""
    import pandas as pd

    from sftrack.matching import frame_pair_coverage, frame_pair_ious
    from sftrack.synthetic import SceneConfig, render_frame, simulate_detections, simulate_scene
    from sftrack.tracker import preset_config, track_detections

    scene = simulate_scene(SceneConfig(frames=12, fast=True), seed=0)
    detections = simulate_detections(scene.truth, seed=0, frames=12)
    lone = pd.DataFrame({"frame": [1, 2, 3], "left": 10.0, "top": 10.0, "width": 20.0,
                         "height": 10.0, "score": 0.9, "category": 1})
    for images in (None, lambda frame: render_frame(scene, frame)):
        for table in (detections, lone):
            track_detections(table, preset_config("sftrack"), images=images)
    frames, boxes = detections["frame"].to_numpy(), detections[["left", "top", "width", "height"]]
    for pairs in (frame_pair_ious, frame_pair_coverage):
        pairs(frames, boxes.to_numpy(), frames, boxes.to_numpy())


if __name__ == "__main__":
    warm_up()
