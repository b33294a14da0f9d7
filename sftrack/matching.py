"""Same-frame box pairs and per-frame one-to-one matching, vectorised across frames.

Two tables of boxes (ground truth and results, two versions of an annotation, tracks and
detections) are compared frame by frame. Doing that with one Python loop per frame and a dense
IoU matrix per frame is slow; here every overlapping same-frame pair of the whole sequence is
generated at once by a frame-grouped cross join: both sides are sorted by (frame, x1), and since
two boxes overlap horizontally only if one starts inside the other, each box's partners form two
contiguous runs found by binary search, and a compiled kernel scores the runs' pairs (no
temporary array of candidates); only horizontally overlapping pairs are ever scored (about 3 per
real overlap on UAVDT).

Matching is the classic CLEAR-MOT assignment: among pairs whose IoU reaches the threshold, take
as many one-to-one matches as possible and, among those, the ones with the largest total IoU
(equivalently: the smallest total distance ``1 - IoU``), exactly as py-motmetrics' Hungarian step
does. The bipartite graph of admissible pairs falls apart into small connected components
(almost always one box facing one box); those trivial components are matched without any solver,
and the Hungarian algorithm (``scipy.optimize.linear_sum_assignment``) runs only on the few
components where boxes compete.

Boxes are ``tlwh`` = (left, top, width, height). The admissibility test is written as
``1 - IoU <= 1 - threshold`` (py-motmetrics' "distance <= max distance"), which agrees with
``IoU >= threshold`` except within one rounding unit of the threshold, so results agree with
py-motmetrics bit for bit.
"""

from __future__ import annotations

import numpy as np

from sftrack.association import box_areas, intersection_area
from sftrack.compiled import kernel


def frame_pair_ious(
    frames_a: np.ndarray,
    boxes_a: np.ndarray,
    frames_b: np.ndarray,
    boxes_b: np.ndarray,
    min_iou: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every same-frame pair of boxes with IoU > ``min_iou``.

    ``frames_a`` (N,) and ``boxes_a`` (N, 4) tlwh describe one set, ``frames_b`` (M,) and
    ``boxes_b`` (M, 4) the other; neither needs to be sorted. Returns ``(index_a, index_b, iou)``:
    row positions into the inputs and the pair's IoU, ordered by frame, then ``index_a``, then
    ``index_b``. Zero-area boxes overlap nothing. IoU is computed as in
    :func:`sftrack.boxes.iou_matrix` (and py-motmetrics): from (x1, y1, x2, y2) corners.
    """
    if not min_iou >= 0.0:
        raise ValueError(f"min_iou must be >= 0 (pairs are pruned by overlap), got {min_iou!r}")
    return _frame_pairs(frames_a, boxes_a, frames_b, boxes_b, False, min_iou)


def frame_pair_coverage(
    frames_a: np.ndarray,
    boxes_a: np.ndarray,
    frames_b: np.ndarray,
    regions_b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every same-frame pair where region ``b`` covers part of box ``a``.

    Returns ``(index_a, index_b, coverage)`` with coverage = area(a ∩ b) / area(a) > 0, ordered
    like :func:`frame_pair_ious`. Used for ignore regions ("is this box mostly inside one?").
    """
    return _frame_pairs(frames_a, boxes_a, frames_b, regions_b, True, 0.0)


def _frame_pairs(frames_a, boxes_a, frames_b, boxes_b, coverage, minimum):
    frames_a, xa = _frames_and_corners(frames_a, boxes_a, "a")
    frames_b, xb = _frames_and_corners(frames_b, boxes_b, "b")
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64))
    if len(frames_a) == 0 or len(frames_b) == 0:
        return empty

    # Two boxes of one frame overlap horizontally iff one starts inside the other: either
    # a.x1 <= b.x1 < a.x2, or b.x1 < a.x1 < b.x2. With both sides sorted by (frame, x1) each case
    # is one contiguous run per box, found by binary search on a single key
    # frame rank * span + x1 (span exceeds any x range, so frames never mix). The key's rounding
    # is covered by a margin far smaller than the gap between frames; the exact inequalities are
    # re-checked on the coordinates.
    rank_a, rank_b, frame_count = _frame_ranks(frames_a, frames_b)
    low = min(xa[:, 0].min(), xb[:, 0].min())
    high = max(xa[:, 2].max(), xb[:, 2].max())
    span = 2.0 * (high - low) + 16.0
    base_a = rank_a * span - low
    base_b = rank_b * span - low
    margin = 16 * np.finfo(np.float64).eps * (frame_count + 1) * span + 1e-12
    # Ties in the key need no particular order: the result is sorted at the end.
    order_a = np.argsort(base_a + xa[:, 0])
    order_b = np.argsort(base_b + xb[:, 0])
    # Work in sorted order (binary searches with sorted queries are cache friendly).
    a, b = xa[order_a], xb[order_b]
    base_a, base_b = base_a[order_a], base_b[order_b]
    start_a = base_a + a[:, 0]
    start_b = base_b + b[:, 0]

    # Case 1: b starts inside a (runs over sorted b, one per a); case 2: a starts strictly
    # inside b (runs over sorted a, one per b).
    first_1 = np.searchsorted(start_b, start_a - margin, side="left")
    last_1 = np.searchsorted(start_b, base_a + a[:, 2] + margin, side="left")
    first_2 = np.searchsorted(start_a, start_b - margin, side="left")
    last_2 = np.searchsorted(start_a, base_b + b[:, 2] + margin, side="left")
    sorted_a, sorted_b, value = _scored_runs(a, b, first_1, last_1, first_2, last_2, coverage,
                                             float(minimum))
    index_a = order_a[sorted_a]
    index_b = order_b[sorted_b]
    order = order_by(frames_a[index_a], index_a, index_b, unique=True)
    return index_a[order].astype(np.int64), index_b[order].astype(np.int64), value[order]


def _frame_ranks(frames_a: np.ndarray, frames_b: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    """Each frame's rank among the distinct frames of both sides (as ``np.searchsorted`` into
    their ``np.unique``), and how many there are. Integer frames of a compact range (a
    sequence's) are ranked through a table over the range, without sorting."""
    if frames_a.dtype.kind in "iu" and frames_b.dtype.kind in "iu":
        first = min(int(frames_a.min()), int(frames_b.min()))
        extent = max(int(frames_a.max()), int(frames_b.max())) - first + 1
        if extent <= 4 * (len(frames_a) + len(frames_b)) + 1024:
            present = np.zeros(extent, dtype=bool)
            present[frames_a - first] = True
            present[frames_b - first] = True
            rank = np.cumsum(present, dtype=np.int64) - 1
            return rank[frames_a - first], rank[frames_b - first], int(rank[-1]) + 1
    all_frames = np.unique(np.concatenate([frames_a, frames_b]))
    return (np.searchsorted(all_frames, frames_a), np.searchsorted(all_frames, frames_b),
            len(all_frames))


def order_by(*keys: np.ndarray, unique: bool = False) -> np.ndarray:
    """Indices that sort rows by integer ``keys[0]``, then ``keys[1]``, ...; ties keep input order.

    Same result as ``np.lexsort(keys[::-1])``, but when the key ranges allow, the keys (and the
    row position, unless the caller promises the key tuples are ``unique``) are packed into one
    int64 and sorted once, which is several times faster than a multi-key stable sort.
    """
    keys = [np.asarray(k, dtype=np.int64) for k in keys]
    n = len(keys[0])
    if n < 2:
        return np.arange(n)
    if not unique:
        keys.append(np.arange(n, dtype=np.int64))
    lows = [int(k.min()) for k in keys]
    spans = [int(k.max()) - low + 1 for k, low in zip(keys, lows, strict=True)]
    if np.prod([float(x) for x in spans]) >= 2.0**62:
        return np.lexsort(keys[::-1])
    packed = np.zeros(n, dtype=np.int64)
    for key, low, span in zip(keys, lows, spans, strict=True):
        packed *= span
        packed += key - low
    return np.argsort(packed)


@kernel
def _scored_runs(a, b, first_1, last_1, first_2, last_2, coverage, minimum):
    """The pairs of the candidate runs (sorted xyxy boxes ``a`` and ``b``) that really overlap
    horizontally, scored: IoU with the operation order of py-motmetrics (bit-identical values),
    or with ``coverage`` the fraction of ``a`` that ``b`` covers; those above ``minimum``.
    Returns (rows of a, rows of b, value)."""
    area_a, area_b = box_areas(a), box_areas(b)
    capacity = 16 + len(a) + len(b)
    found_a = np.empty(capacity, dtype=np.int64)
    found_b = np.empty(capacity, dtype=np.int64)
    found = np.empty(capacity)
    count = 0
    for case in range(2):
        owners = len(a) if case == 0 else len(b)
        for owner in range(owners):
            begin = first_1[owner] if case == 0 else first_2[owner]
            end = last_1[owner] if case == 0 else last_2[owner]
            for other in range(begin, end):
                i, j = (owner, other) if case == 0 else (other, owner)
                # Case 1: a.x1 <= b.x1 < a.x2. Case 2: b.x1 < a.x1 < b.x2.
                if case == 0 and not (a[i, 0] <= b[j, 0] < a[i, 2]):
                    continue
                if case == 1 and not (b[j, 0] < a[i, 0] < b[j, 2]):
                    continue
                intersection = intersection_area(a, i, b, j)
                value = 0.0
                if intersection > 0:
                    value = intersection / (area_a[i] if coverage else
                                            area_a[i] + area_b[j] - intersection)
                if value > minimum:
                    if count == capacity:
                        capacity *= 2
                        found_a, found_b, found = (_grown(found_a, capacity),
                                                   _grown(found_b, capacity),
                                                   _grown(found, capacity))
                    found_a[count], found_b[count], found[count] = i, j, value
                    count += 1
    return found_a[:count], found_b[:count], found[:count]


@kernel
def _grown(array, capacity):
    out = np.empty(capacity, dtype=array.dtype)
    out[:len(array)] = array
    return out


def match_boxes_per_frame(
    frames_a: np.ndarray,
    boxes_a: np.ndarray,
    frames_b: np.ndarray,
    boxes_b: np.ndarray,
    iou_threshold: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One-to-one matching of ``a`` to ``b`` within each frame, keeping pairs with IoU >= threshold.

    Per frame: the largest number of matches, and among those the largest total IoU (the
    Hungarian assignment of py-motmetrics and of the MOTChallenge devkit). Returns
    ``(index_a, index_b, iou)`` of the matched pairs, ordered by frame then ``index_a``.
    Unmatched boxes of either side are simply absent from the result.
    """
    check_iou_threshold(iou_threshold)
    index_a, index_b, iou = frame_pair_ious(
        frames_a, boxes_a, frames_b, boxes_b, min_iou=_prefilter(iou_threshold)
    )
    admissible = admissible_pairs(iou, iou_threshold)
    index_a, index_b, iou = index_a[admissible], index_b[admissible], iou[admissible]
    chosen = assign_pairs(index_a, index_b, 1.0 - iou)
    return index_a[chosen], index_b[chosen], iou[chosen]


def check_iou_threshold(iou_threshold: float) -> None:
    """Raise ValueError unless 0 < ``iou_threshold`` <= 1."""
    if not (0.0 < float(iou_threshold) <= 1.0):
        raise ValueError(f"iou_threshold must be in (0, 1], got {iou_threshold!r}")


def admissible_pairs(iou: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Mask of pairs that may be matched: ``1 - IoU <= 1 - threshold`` (py-motmetrics' rule)."""
    return (1.0 - iou) <= (1.0 - float(iou_threshold))


def assign_pairs(index_a: np.ndarray, index_b: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Choose a maximum-cardinality, then minimum-cost, one-to-one subset of candidate pairs.

    ``index_a``/``index_b`` name the two endpoints of each candidate pair (node ids; pairs of
    different frames must use different node ids, as row positions do). Returns a boolean mask
    over the pairs. Connected components with one pair are taken directly; the others are
    solved with the Hungarian algorithm, each as a small dense problem.
    """
    index_a = np.asarray(index_a, dtype=np.int64)
    index_b = np.asarray(index_b, dtype=np.int64)
    cost = np.asarray(cost, dtype=np.float64)
    chosen = np.zeros(len(index_a), dtype=bool)
    if len(index_a) == 0:
        return chosen
    _, local_a, degree_a = np.unique(index_a, return_inverse=True, return_counts=True)
    _, local_b, degree_b = np.unique(index_b, return_inverse=True, return_counts=True)
    alone = (degree_a[local_a] == 1) & (degree_b[local_b] == 1)
    chosen[alone] = True
    contested = np.flatnonzero(~alone)
    if len(contested) == 0:
        return chosen
    for pairs in contested_components(local_a[contested], local_b[contested]):
        pairs = contested[pairs]
        rows, row_of = np.unique(local_a[pairs], return_inverse=True)
        cols, col_of = np.unique(local_b[pairs], return_inverse=True)
        dense = np.full((len(rows), len(cols)), np.nan)
        dense[row_of, col_of] = cost[pairs]
        picked_rows, picked_cols = solve_assignment(dense)
        lookup = np.full((len(rows), len(cols)), -1, dtype=np.int64)
        lookup[row_of, col_of] = pairs
        chosen[lookup[picked_rows, picked_cols]] = True
    return chosen


def contested_components(nodes_a: np.ndarray, nodes_b: np.ndarray) -> list[np.ndarray]:
    """Group pairs into the connected components of their bipartite graph.

    Returns one array of pair positions per component, components ordered by their smallest
    pair position and positions ascending within each.
    """
    from scipy.sparse import coo_matrix  # scipy only where boxes compete (import is slow)
    from scipy.sparse.csgraph import connected_components

    _, a = np.unique(nodes_a, return_inverse=True)
    _, b = np.unique(nodes_b, return_inverse=True)
    count_a = int(a.max()) + 1
    count = count_a + int(b.max()) + 1
    graph = coo_matrix((np.ones(len(a)), (a, b + count_a)), shape=(count, count))
    _, label = connected_components(graph, directed=False)
    pair_label = label[a]
    order = order_by(pair_label)
    sorted_labels = pair_label[order]
    bounds = np.flatnonzero(np.diff(sorted_labels)) + 1
    groups = np.split(order, bounds)
    groups.sort(key=lambda group: int(group[0]))
    return groups


def solve_assignment(costs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hungarian assignment on a dense cost matrix where NaN/inf marks forbidden pairs.

    Maximises the number of assigned pairs first, then minimises their total cost: forbidden
    entries get a constant so large that using one is always worse (py-motmetrics' trick, kept
    identical so that ties resolve the same way). Returns (rows, cols) of allowed pairs only.
    """
    from scipy.optimize import linear_sum_assignment  # scipy only when needed (slow import)

    costs = np.asarray(costs, dtype=np.float64)
    if costs.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    valid = np.isfinite(costs)
    if not valid.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if valid.all():
        finite = costs
    else:
        largest = np.abs(costs[valid]).max() + 1
        finite = np.where(valid, costs, 2 * min(costs.shape) * largest + 1)
    rows, cols = linear_sum_assignment(finite)
    keep = valid[rows, cols]
    return rows[keep].astype(np.int64), cols[keep].astype(np.int64)


def _prefilter(iou_threshold: float) -> float:
    # Strictly below the threshold by more than any rounding difference between the two forms
    # of the admissibility test; admissible_pairs() then applies the exact rule.
    return max(float(iou_threshold) - 1e-9, 0.0)


def _frames_and_corners(frames: np.ndarray, boxes: np.ndarray, name: str):
    frames = np.asarray(frames).reshape(-1)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if len(frames) != len(boxes):
        raise ValueError(
            f"frames_{name} has {len(frames)} entries but boxes_{name} has {len(boxes)} rows"
        )
    if frames.dtype.kind not in "iuf":
        raise ValueError(f"frames_{name} must be numeric, got dtype {frames.dtype}")
    corners = boxes.copy()
    corners[:, 2:] += boxes[:, :2]
    return frames, corners
