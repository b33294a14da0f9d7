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

import os

from uavdt_refine.review.app import ReviewConfig, ReviewServer, print_start, serve_forever
from uavdt_refine.review.frames import FrameConfig, FrameSource
from uavdt_refine.review.state import ReviewData, ReviewState

__all__ = ["FrameConfig", "FrameSource", "ReviewConfig", "ReviewData", "ReviewServer",
           "ReviewState", "open_review", "print_start", "serve_forever"]


def open_review(root: str | os.PathLike, flags_path: str | os.PathLike,
                journal_path: str | os.PathLike,
                config: ReviewConfig | None = None) -> ReviewServer:
    """Load the inputs, open (or create) the journal for them, and build a server (not started).

    The journal is refused if it lies inside the dataset or was made for other flags or GT.
    """
    data = ReviewData.load(root, flags_path)
    return ReviewServer(data, data.open_journal(journal_path), config)
