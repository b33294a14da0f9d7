"""The tracker's track table (``TrackTable``: one row per track, columns in a few 2-D stores) and
the compiled kernels that read and write it each frame: births, the match bookkeeping, the life
cycle, duplicate removal and the frame's report (see ``sftrack.tracker`` for the order)."""

from __future__ import annotations

import numpy as np

from sftrack import kalman
from sftrack.association import iou_xyxy
from sftrack.boxes import state_boxes, tlwh_corners
from sftrack.compiled import kernel


class _Column:
    """A named column (or block of columns) of one of ``TrackTable``'s 2-D stores, as a view."""

    def __init__(self, store: str, index: int | slice):
        self.store = store
        self.index = index

    def __get__(self, obj: TrackTable, objtype: type | None = None) -> np.ndarray:
        return getattr(obj, self.store)[:, self.index]

    def __set__(self, obj: TrackTable, value: np.ndarray) -> None:
        getattr(obj, self.store)[:, self.index] = value


# Column positions in ``TrackTable``'s stores, named once for its columns and for the kernels.
LAST_BOX, SCORE = 8, 12                                             # floats (0-7: the mean)
KEY, PUBLIC_ID, CATEGORY, START, END, HITS, REQUIRED = range(7)     # ints
TRACKED, ACTIVATED, HAS_EMBEDDING = range(3)                        # flags


class TrackTable:
    """Struct-of-arrays track table: row i of every array describes one track.

    Columns of the same dtype share one 2-D store, so dropping and appending tracks costs a few
    array copies per frame however many fields there are.
    """

    mean = _Column("floats", slice(0, 8))          # Kalman state (cx, cy, a, h, velocities)
    last_box = _Column("floats", slice(8, 12))     # tlwh after the last match
    score = _Column("floats", SCORE)               # score of the last matched detection
    key = _Column("ints", KEY)                     # internal, unique, never reused
    public_id = _Column("ints", PUBLIC_ID)         # reported id; -1 until confirmed
    category = _Column("ints", CATEGORY)
    start = _Column("ints", START)                 # frame of birth
    end = _Column("ints", END)                     # frame of the last match
    hits = _Column("ints", HITS)                   # matched frames while unconfirmed
    required = _Column("ints", REQUIRED)           # hits needed to confirm
    tracked = _Column("flags", TRACKED)            # False: lost
    activated = _Column("flags", ACTIVATED)        # False: unconfirmed
    has_embedding = _Column("flags", HAS_EMBEDDING)
    STORES = ("floats", "ints", "flags", "covariance", "embedding")

    def __init__(self, rows: int = 0, embedding_dim: int = 0):
        self.floats = np.zeros((rows, SCORE + 1))
        self.ints = np.zeros((rows, REQUIRED + 1), dtype=np.int64)
        self.flags = np.zeros((rows, HAS_EMBEDDING + 1), dtype=bool)
        self.covariance = np.zeros((rows, 8, 8))
        self.embedding = np.zeros((rows, embedding_dim))

    @classmethod
    def of_stores(cls, floats: np.ndarray, ints: np.ndarray, flags: np.ndarray,
                  covariance: np.ndarray, embedding: np.ndarray) -> TrackTable:
        """A table holding these stores (as they are, not copied)."""
        table = cls.__new__(cls)
        table.floats, table.ints, table.flags = floats, ints, flags
        table.covariance, table.embedding = covariance, embedding
        return table

    def __len__(self) -> int:
        return len(self.floats)

    def rebuild(self, keep: np.ndarray | None, new: TrackTable | None) -> None:
        """Drop rows where ``keep`` is False (None: keep all) and append the rows of ``new``."""
        if new is not None and new.embedding.shape[1] != self.embedding.shape[1]:
            # Tracks born without images have no embedding: widen to the new dimension.
            width = max(new.embedding.shape[1], self.embedding.shape[1])
            self.embedding = _widen(self.embedding, width)
            new.embedding = _widen(new.embedding, width)
        # Row positions, taken store by store: a boolean mask over a 2-D or 3-D store costs
        # several times a take of the same rows (the tracker rebuilds most frames).
        rows = None if keep is None else np.flatnonzero(keep)
        for name in self.STORES:
            current = getattr(self, name)
            kept = current if rows is None else current.take(rows, axis=0)
            setattr(self, name, kept if new is None else np.concatenate([kept, getattr(new, name)]))


def _widen(features: np.ndarray, width: int) -> np.ndarray:
    if features.shape[1] == width:
        return features
    if features.shape[1] == 0:
        return np.zeros((len(features), width))
    raise ValueError(f"embedding dimension changed from {features.shape[1]} to {width}")


@kernel
def birth_candidates(high, low, det_free, scores, boxes, floats, matched_rows,
                     new_track_threshold, low_confidence_init, low_init_max_iou):
    """The free high detections that score enough to start a track, and (with low-detection
    initiation) the free low ones not on top of a track matched this frame or being born now:
    such a detection is a duplicate detection of that object, not a new one."""
    born_high = np.empty(len(high), dtype=np.int64)
    high_count = 0
    for detection in high:
        if det_free[detection] and scores[detection] >= new_track_threshold:
            born_high[high_count] = detection
            high_count += 1
    born_high = born_high[:high_count]
    candidates = np.empty(len(low), dtype=np.int64)
    if not low_confidence_init:
        return born_high, candidates[:0]
    occupied = np.empty((len(matched_rows) + high_count, 4))
    for k in range(len(matched_rows)):
        occupied[k] = floats[matched_rows[k], LAST_BOX:LAST_BOX + 4]
    for k in range(high_count):
        occupied[len(matched_rows) + k] = boxes[born_high[k]]
    free = low[det_free[low]]
    overlap = _iou_tlwh(boxes[free], occupied)
    count = 0
    for k in range(len(free)):
        most = 0.0
        for value in overlap[k]:
            most = max(most, value)
        if len(occupied) == 0 or most <= low_init_max_iou:
            candidates[count] = free[k]
            count += 1
    return born_high, candidates[:count]


@kernel
def born_tracks(boxes, scores, classes, born, high_count, required_low, activated, frame,
                next_key, next_public, position_weight, velocity_weight):
    """The stores (floats, ints, flags, covariance) of tracks born from detections ``born``: the
    first ``high_count`` high ones (2 hits to confirm; the first ``activated`` of them
    confirmed at once), then low ones (``required_low`` hits)."""
    n = len(born)
    mean, covariance = kalman.initiate_states(measurements(boxes[born]), position_weight,
                                              velocity_weight)
    floats = np.zeros((n, SCORE + 1))
    ints = np.zeros((n, REQUIRED + 1), dtype=np.int64)
    flags = np.zeros((n, HAS_EMBEDDING + 1), dtype=np.bool_)
    for k in range(n):
        detection = born[k]
        floats[k, :8] = mean[k]
        floats[k, LAST_BOX:LAST_BOX + 4] = boxes[detection]
        floats[k, SCORE] = scores[detection]
        ints[k, KEY] = next_key + k
        ints[k, PUBLIC_ID] = next_public + k if k < activated else -1
        ints[k, CATEGORY] = classes[detection]
        ints[k, START] = frame
        ints[k, END] = frame
        ints[k, HITS] = 1
        ints[k, REQUIRED] = 2 if k < high_count else required_low[k - high_count]
        flags[k, TRACKED] = True
        flags[k, ACTIVATED] = k < activated
    return floats, ints, flags, covariance


@kernel
def frame_report(floats, ints, flags, detection_index):
    """``FrameTracks`` fields of the confirmed tracked tracks, by public id, and of the
    unconfirmed ones that took a detection this frame, by key."""
    boxes = state_boxes(floats)
    reported = flags[:, TRACKED] & flags[:, ACTIVATED]
    tentative = flags[:, TRACKED] & ~flags[:, ACTIVATED] & (detection_index >= 0)
    return ((ints[reported, PUBLIC_ID], boxes[reported], floats[reported, SCORE],
             ints[reported, CATEGORY], detection_index[reported]),
            (ints[tentative, KEY], boxes[tentative], floats[tentative, SCORE],
             ints[tentative, CATEGORY], detection_index[tentative]))


@kernel
def record_matches(floats, ints, flags, rows, dets, scores, frame):
    """Note the matches (track ``rows[k]`` took detection ``dets[k]``) after the Kalman update:
    score, frame and box of the last match, hits; the rows this match confirms, in order."""
    boxes = state_boxes(floats[rows])
    confirmed = np.empty(len(rows), dtype=np.int64)
    count = 0
    for k in range(len(rows)):
        row = rows[k]
        floats[row, SCORE] = scores[dets[k]]
        ints[row, END] = frame
        floats[row, LAST_BOX:LAST_BOX + 4] = boxes[k]
        if not flags[row, ACTIVATED]:
            ints[row, HITS] += 1
            if ints[row, HITS] >= ints[row, REQUIRED]:
                confirmed[count] = row
                count += 1
        flags[row, TRACKED] = True
    return confirmed[:count]


@kernel
def life_cycle(ints, flags, unmatched, frame, max_time_lost):
    """Unmatched confirmed tracks become lost (in place); the rows to keep: not unmatched
    unconfirmed ones, nor those lost longer than ``max_time_lost``."""
    keep = np.empty(len(ints), dtype=np.bool_)
    for row in range(len(ints)):
        if unmatched[row] and flags[row, ACTIVATED]:
            flags[row, TRACKED] = False
        keep[row] = not (unmatched[row] and not flags[row, ACTIVATED]) and (
            flags[row, TRACKED] or frame - ints[row, END] <= max_time_lost)
    return keep


@kernel
def measurements(tlwh):
    """tlwh -> (cx, cy, a, h) like ``sftrack.boxes.tlwh_to_xyah``, without its error-state
    bookkeeping (called several times per frame); zero-height boxes get aspect 0."""
    out = tlwh.copy()
    for i in range(len(tlwh)):
        out[i, 0] += tlwh[i, 2] / 2
        out[i, 1] += tlwh[i, 3] / 2
        out[i, 2] = tlwh[i, 2] / tlwh[i, 3] if tlwh[i, 3] > 0 else tlwh[i, 2] / np.inf
    return out


@kernel
def state_corners(mean):
    """The xyxy boxes of Kalman states: ``tlwh_to_xyxy(xyah_to_tlwh(mean[:, :4]))``."""
    return tlwh_corners(state_boxes(mean))


@kernel
def _iou_tlwh(a, b):
    return iou_xyxy(tlwh_corners(a), tlwh_corners(b))


@kernel
def duplicates(mean, alive, tracked, start, end, duplicate_iou):
    """Rows to drop: of a tracked/lost pair of ``alive`` tracks overlapping > duplicate_iou,
    the younger one."""
    drop = np.zeros(len(mean), dtype=np.bool_)
    current = np.flatnonzero(alive & tracked)
    lost = np.flatnonzero(alive & ~tracked)
    if len(current) == 0 or len(lost) == 0:
        return drop
    corners = state_corners(mean)
    overlap = iou_xyxy(corners[current], corners[lost])
    for p in range(len(current)):
        for q in range(len(lost)):
            if overlap[p, q] > duplicate_iou:
                if end[current[p]] - start[current[p]] > end[lost[q]] - start[lost[q]]:
                    drop[lost[q]] = True
                else:
                    drop[current[p]] = True
    return drop
