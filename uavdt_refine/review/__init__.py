"""The browser review app (viser) over the crash-safe review journal.

* :mod:`~uavdt_refine.review.state`: the inputs (dataset, flags, proposals) and the review state
  mirrored from the journal;
* :mod:`~uavdt_refine.review.frames`: display JPEGs with an LRU cache and prefetch;
* :mod:`~uavdt_refine.review.overlay`: the SVG (browser) and raster (canvas) box overlays;
* :mod:`~uavdt_refine.review.flagview`: the flag view (magnified crop) and the filmstrip of
  the flag's stretch: crop geometry, frame choice, their HTML;
* :mod:`~uavdt_refine.review.app`: the viser server, one session per browser tab;
* :mod:`~uavdt_refine.review.panel`: the right panel's controls, callbacks and shortcuts;
* :mod:`~uavdt_refine.review.decisions`: a tab's decision commands (journal first);
* :mod:`~uavdt_refine.review.track_edit`: the Track edit section (keyframes, extend, merge,
  split, re-id, delete frames) and its draft;
* :mod:`~uavdt_refine.review.sample`: a small synthetic review sample for tests and demos.
"""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from uavdt_refine.review.app import ReviewConfig, ReviewServer

# The app's names are imported on first use: importing a submodule (the state, for
# 'uavdt-refine rank') does not load the viser server.
_LAZY = {"ReviewConfig": "app", "ReviewServer": "app", "print_start": "app",
         "serve_forever": "app", "FrameConfig": "frames", "FrameSource": "frames",
         "ReviewData": "state", "ReviewState": "state"}

__all__ = ["FrameConfig", "FrameSource", "ReviewConfig", "ReviewData", "ReviewServer",
           "ReviewState", "open_review", "print_start", "serve_forever"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"uavdt_refine.review.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def open_review(root: str | os.PathLike, flags_path: str | os.PathLike,
                journal_path: str | os.PathLike,
                config: ReviewConfig | None = None) -> ReviewServer:
    """Load the inputs, open (or create) the journal for them, and build a server (not started).

    The journal is refused if it lies inside the dataset or was made for other flags or GT.
    """
    from uavdt_refine.review.app import ReviewServer
    from uavdt_refine.review.state import ReviewData

    data = ReviewData.load(root, flags_path)
    return ReviewServer(data, data.open_journal(journal_path), config)
