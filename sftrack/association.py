"""Assignment of tracks to detections from a cost matrix.

``assign`` solves the rectangular assignment problem over the pairs whose cost is at most
``max_cost``; pairs above it can never match. Most frames of sparse aerial traffic are
unambiguous (every candidate row and column has exactly one admissible partner), and those are
answered without the solver. The solver is scipy's ``linear_sum_assignment``, compiled here
(``linear_sum_assignment``) so that a frame's matching is one call: the same method and
tie-breaking, checked against scipy's in the tests.
"""

from __future__ import annotations

import numpy as np

from sftrack.compiled import kernel


def mask_indices(mask: np.ndarray) -> np.ndarray:
    """Positions of the True entries of a 1-D mask (``np.flatnonzero`` without its wrappers,
    which cost more than the work on a frame's few dozen boxes)."""
    return mask.nonzero()[0]


@kernel
def assign(cost, max_cost):
    """Minimum-cost matching of rows to columns among entries with ``cost <= max_cost``.

    Returns ``(rows, cols)``: matched row and column indices (int64, same length, by row).
    Among matchings it first maximises the number of admissible matches, then minimises their
    total cost.
    """
    # Plain loops throughout: numba compiles them far faster than numpy's array API.
    n, m = cost.shape
    admissible = cost <= max_cost
    row_degree = np.zeros(n, dtype=np.int64)
    col_degree = np.zeros(m, dtype=np.int64)
    partner = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        for j in range(m):
            if admissible[i, j]:
                row_degree[i] += 1
                col_degree[j] += 1
                if partner[i] < 0:
                    partner[i] = j
    rows = _positive(row_degree)
    forced = True
    for degree in row_degree:
        forced &= degree <= 1
    for degree in col_degree:
        forced &= degree <= 1
    if forced or len(rows) == 0:
        # Each candidate has exactly one admissible partner: the matching is forced.
        return rows, partner[rows]
    cols = _positive(col_degree)
    sub_cost = np.empty((len(rows), len(cols)))
    magnitudes = np.empty(len(rows) * len(cols))
    count = 0
    for a in range(len(rows)):
        for b in range(len(cols)):
            sub_cost[a, b] = cost[rows[a], cols[b]]
            if admissible[rows[a], cols[b]]:
                magnitudes[count] = abs(sub_cost[a, b])
                count += 1
    # Inadmissible pairs get a cost larger than any full admissible matching, so the solver
    # only uses them when it has to, and they are dropped afterwards.
    penalty = 1.0 + numpy_sum(magnitudes[:count])
    for a in range(len(rows)):
        for b in range(len(cols)):
            if not admissible[rows[a], cols[b]]:
                sub_cost[a, b] = penalty
    solved_rows, solved_cols = linear_sum_assignment(sub_cost)
    matched_rows = np.empty(len(solved_rows), dtype=np.int64)
    matched_cols = np.empty(len(solved_rows), dtype=np.int64)
    count = 0
    for k in range(len(solved_rows)):
        row, col = rows[solved_rows[k]], cols[solved_cols[k]]
        if admissible[row, col]:
            matched_rows[count], matched_cols[count] = row, col
            count += 1
    return matched_rows[:count], matched_cols[:count]


@kernel
def _positive(counts):
    """Positions of the positive entries."""
    out = np.empty(len(counts), dtype=np.int64)
    count = 0
    for i in range(len(counts)):
        if counts[i] > 0:
            out[count] = i
            count += 1
    return out[:count]


@kernel
def numpy_sum(values):
    """``values.sum()`` of a 1-D float64 array to the last bit: numpy's pairwise summation
    (blocks of 128 summed in 8 interleaved lanes)."""
    return 0.0 + _pairwise_sum(values)


@kernel
def _pairwise_sum(values):
    n = len(values)
    if n < 8:
        total = 0.0
        for value in values:
            total += value
        return total
    if n <= 128:
        lanes = values[:8].copy()
        i = 8
        while i < n - n % 8:
            for k in range(8):
                lanes[k] += values[i + k]
            i += 8
        total = ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3])) + (
            (lanes[4] + lanes[5]) + (lanes[6] + lanes[7]))
        for k in range(i, n):
            total += values[k]
        return total
    half = n // 2
    half -= half % 8
    return _pairwise_sum(values[:half]) + _pairwise_sum(values[half:])


@kernel
def linear_sum_assignment(cost):
    """``scipy.optimize.linear_sum_assignment(cost)`` for a finite float64 matrix, compiled:
    the same shortest-augmenting-path method (Crouse 2016, as scipy 1.17 implements it), with
    the same arithmetic and tie-breaking, so the same solution (the tests check it against the
    installed scipy). Unlike scipy's, it does not depend on which scipy is installed."""
    n, m = cost.shape
    if n == 0 or m == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    transpose = m < n
    work = np.empty((m, n) if transpose else (n, m))
    for i in range(n):
        for j in range(m):
            if transpose:
                work[j, i] = cost[i, j]
            else:
                work[i, j] = cost[i, j]
    if transpose:
        n, m = m, n
    u = np.zeros(n)
    v = np.zeros(m)
    shortest = np.empty(m)
    path = np.full(m, -1, dtype=np.int64)
    col4row = np.full(n, -1, dtype=np.int64)
    row4col = np.full(m, -1, dtype=np.int64)
    seen_rows = np.zeros(n, dtype=np.bool_)
    seen_cols = np.zeros(m, dtype=np.bool_)
    remaining = np.empty(m, dtype=np.int64)
    for current in range(n):
        # The shortest augmenting path from row ``current`` to a free column (the sink).
        # Columns are scanned from the last one, so a constant matrix gives the identity.
        for k in range(m):
            remaining[k] = m - k - 1
        left = m
        seen_rows[:] = False
        seen_cols[:] = False
        shortest[:] = np.inf
        low = 0.0
        i = current
        sink = -1
        while sink == -1:
            index = -1
            lowest = np.inf
            seen_rows[i] = True
            for k in range(left):
                j = remaining[k]
                reduced = low + work[i, j] - u[i] - v[j]
                if reduced < shortest[j]:
                    path[j] = i
                    shortest[j] = reduced
                # Among equally short paths prefer one ending at a free column.
                if shortest[j] < lowest or (shortest[j] == lowest and row4col[j] == -1):
                    lowest = shortest[j]
                    index = k
            low = lowest
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            seen_cols[j] = True
            left -= 1
            remaining[index] = remaining[left]
        # Update the dual variables, then augment along the path.
        u[current] += low
        for i in range(n):
            if seen_rows[i] and i != current:
                u[i] += low - shortest[col4row[i]]
        for j in range(m):
            if seen_cols[j]:
                v[j] -= low - shortest[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == current:
                break
    if transpose:
        # By original row: the inverse permutation of col4row (whose entries are distinct).
        solved_cols = np.full(m, -1, dtype=np.int64)
        for i in range(n):
            solved_cols[col4row[i]] = i
        solved_rows = _positive(solved_cols + 1)
        return solved_rows, solved_cols[solved_rows]
    return np.arange(n), col4row


@kernel
def iou_xyxy(a, b):
    """Pairwise IoU of (N, 4) and (M, 4) xyxy boxes, shape (N, M): the tracker's hot path.
    Degenerate boxes get IoU 0, as in ``sftrack.boxes.iou_matrix_xyxy``."""
    area_a, area_b = box_areas(a), box_areas(b)
    out = np.empty((len(a), len(b)))
    for i in range(len(a)):
        for j in range(len(b)):
            intersection = intersection_area(a, i, b, j)
            union = max(area_a[i] + area_b[j] - intersection, 1e-12)
            out[i, j] = intersection / union
    return out


@kernel
def intersection_area(a, i, b, j):
    """Area shared by xyxy boxes ``a[i]`` and ``b[j]``, in py-motmetrics' operation order."""
    width = max(min(a[i, 2], b[j, 2]) - max(a[i, 0], b[j, 0]), 0.0)
    height = max(min(a[i, 3], b[j, 3]) - max(a[i, 1], b[j, 1]), 0.0)
    return width * height


@kernel
def box_areas(xyxy):
    out = np.empty(len(xyxy))
    for i in range(len(xyxy)):
        out[i] = max(xyxy[i, 2] - xyxy[i, 0], 0.0) * max(xyxy[i, 3] - xyxy[i, 1], 0.0)
    return out


@kernel
def class_compatible(track_classes, detection_classes):
    """(N, M) True where a track may take a detection (``classes_compatible``)."""
    out = np.empty((len(track_classes), len(detection_classes)), dtype=np.bool_)
    for i in range(len(track_classes)):
        for j in range(len(detection_classes)):
            out[i, j] = classes_compatible(track_classes[i], detection_classes[j])
    return out


@kernel
def classes_compatible(track_class, detection_class):
    """Whether a track may take a detection: the same class, or either unknown (< 0)."""
    return track_class == detection_class or track_class < 0 or detection_class < 0
