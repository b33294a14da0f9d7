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
import numpy as np

#: ``@kernel`` compiles a function in nopython mode, cached, releasing the GIL.
kernel = numba.njit(cache=True, nogil=True)

# The warm-up sequence: (first frame, last frame, left, top, vx, vy, width, height, score,
# category) per object, moving in a straight line. Between them they take every step of the
# tracker: tracks born and confirmed, low-score boxes for the second association, a track that
# pauses (lost, then found again), one that ends, one born late, two that cross, and one-frame
# boxes that match nothing.
_WARM_UP_FRAMES = 12
_WARM_UP_OBJECTS = (
    (1, 12, 20.0, 30.0, 4.0, 1.0, 30.0, 16.0, 0.9, 1),
    (1, 12, 200.0, 40.0, -3.0, 2.0, 24.0, 14.0, 0.8, 1),
    (1, 12, 120.0, 150.0, 2.0, -1.0, 40.0, 22.0, 0.35, 2),
    (1, 5, 60.0, 180.0, 1.0, 0.0, 18.0, 10.0, 0.7, 1),
    (8, 12, 60.0, 186.0, 1.0, 0.0, 18.0, 10.0, 0.7, 1),
    (1, 7, 250.0, 120.0, -2.0, -2.0, 34.0, 18.0, 0.75, 3),
    (5, 12, 10.0, 110.0, 5.0, 0.0, 20.0, 12.0, 0.85, 1),
    (3, 3, 150.0, 60.0, 0.0, 0.0, 16.0, 16.0, 0.65, 1),
    (9, 9, 280.0, 200.0, 0.0, 0.0, 12.0, 8.0, 0.2, 2),
)
_WARM_UP_SIZE = (240, 320)  # image height, width
_WARM_UP_PAN = 2  # the scene moves this many pixels left per frame


def warm_up_sequence():
    """A short made-up sequence for :func:`warm_up`: ``(detections, images)``.

    ``detections`` (frame, left, top, width, height, score, category) holds the objects of
    ``_WARM_UP_OBJECTS``, moving in straight lines over 12 frames; ``images(frame)`` is a BGR
    uint8 frame: a seeded blocky noise texture shifted with the scene, the objects painted on
    it as flat boxes. Deterministic."""
    import pandas as pd

    rows = []
    for first, last, left, top, vx, vy, width, height, score, category in _WARM_UP_OBJECTS:
        for frame in range(first, last + 1):
            step = frame - first
            rows.append((frame, left + vx * step, top + vy * step, width, height, score,
                         category))
    detections = pd.DataFrame(rows, columns=["frame", "left", "top", "width", "height", "score",
                                             "category"])
    height, width = _WARM_UP_SIZE
    rng = np.random.default_rng(0)
    cells = rng.integers(0, 256, (height // 4, (width + _WARM_UP_PAN * _WARM_UP_FRAMES) // 4 + 1,
                                  3), dtype=np.uint8)
    texture = np.repeat(np.repeat(cells, 4, axis=0), 4, axis=1)

    def images(frame: int) -> np.ndarray:
        shift = _WARM_UP_PAN * frame
        image = np.ascontiguousarray(texture[:, shift:shift + width])
        for box in detections[detections["frame"] == frame].itertuples():
            x, y = int(box.left), int(box.top)
            image[max(y, 0):y + int(box.height), max(x, 0):x + int(box.width)] = (
                40 * box.category, 220, 255 - 60 * box.category)
        return image

    return detections, images


def warm_up() -> None:
    """Compile every kernel, or load it from the cache: a short made-up sequence
    (:func:`warm_up_sequence`) tracked without and with images, and a lone box (a one-row track
    table is a contiguous column, a type of its own to numba); the sequence's boxes paired by
    frame; colour histograms of a read-only frame (the scan keeps its decoded frames so).
    ``make install`` runs this, so the first scan after installing does not wait for the
    compiler (about half a minute)."""
    import pandas as pd

    from sftrack.appearance import colour_histograms
    from sftrack.matching import frame_pair_coverage, frame_pair_ious
    from sftrack.tracker import preset_config, track_detections

    detections, frame_images = warm_up_sequence()
    lone = pd.DataFrame({"frame": [1, 2, 3], "left": 10.0, "top": 10.0, "width": 20.0,
                         "height": 10.0, "score": 0.9, "category": 1})
    for images in (None, frame_images):
        for table in (detections, lone):
            track_detections(table, preset_config("sftrack"), images=images)
    frames, boxes = detections["frame"].to_numpy(), detections[["left", "top", "width", "height"]]
    for pairs in (frame_pair_ious, frame_pair_coverage):
        pairs(frames, boxes.to_numpy(), frames, boxes.to_numpy())
    kept = frame_images(1)
    kept.flags.writeable = False
    colour_histograms(kept, boxes.to_numpy())


if __name__ == "__main__":
    warm_up()
