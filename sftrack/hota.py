"""HOTA (Higher Order Tracking Accuracy), DetA and AssA exactly as TrackEval computes them.

Luiten et al., "HOTA: A Higher Order Metric for Evaluating Multi-Object Tracking", IJCV 2021, as
implemented by ``trackeval.metrics.HOTA``. For each localisation threshold alpha in
0.05, 0.10, ..., 0.95:

* every same-frame (gt, prediction) pair has similarity S = IoU;
* a global alignment score between each gt id and predicted id,
  ``A(g, h) = P(g, h) / (n_g + n_h - P(g, h))`` with ``P`` the sum over frames of
  ``S / (row sum + column sum - S)`` (a soft count of how often the two ids coincide), steers the
  per-frame matching: the Hungarian assignment maximises the sum of ``A * S``;
* matched pairs with ``S >= alpha`` are true positives (TP); the rest are FN / FP;
* ``DetA = TP / (TP + FN + FP)``; ``AssA`` = mean over TPs of the Jaccard index of their id pair's
  matches (``TPA / (TPA + FNA + FPA)``); ``HOTA = sqrt(DetA * AssA)``; LocA = mean S over TPs.

Reported scalars are means over the 19 alphas, like TrackEval's summaries. Combining sequences sums
TP/FN/FP per alpha and weights AssA/AssRe/AssPr/LocA by TP, as ``HOTA.combine_sequences`` does.

Speed comes from never building a dense per-frame matrix: all overlapping pairs come from one
vectorised cross join (:mod:`sftrack.matching`), the soft counts from ``bincount``, and the
per-frame assignment from a vectorised dominance rule plus a tiny Hungarian problem for the few
connected groups of boxes the rule cannot settle (see :func:`max_weight_matching`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from sftrack.matching import contested_components, frame_pair_ious, order_by

#: TrackEval's alpha grid, built the same way so the floats are identical.
ALPHAS = np.arange(0.05, 0.99, 0.05)
_EPS = np.finfo("float").eps

#: Per-alpha arrays kept in results so sequences can be combined exactly.
ALPHA_FIELDS = ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA", "OWTA",
                "HOTA_TP", "HOTA_FN", "HOTA_FP")


def hota_sequence(
    gt_frames: np.ndarray,
    gt_ids: np.ndarray,
    gt_boxes: np.ndarray,
    pred_frames: np.ndarray,
    pred_ids: np.ndarray,
    pred_boxes: np.ndarray,
    pairs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """HOTA family for one sequence: a dict of per-alpha arrays (keys :data:`ALPHA_FIELDS`).

    Boxes are tlwh; ids may be any integers (one box per id per frame). ``pairs`` may pass
    precomputed ``frame_pair_ious(gt, pred, min_iou=0)`` output (every overlapping pair) to
    avoid recomputing it.
    Use :func:`hota_summary` for the scalar means.
    """
    gt_frames = np.asarray(gt_frames).reshape(-1)
    pred_frames = np.asarray(pred_frames).reshape(-1)
    n_gt, n_pred = len(gt_frames), len(pred_frames)
    res = {field: np.zeros(len(ALPHAS)) for field in ALPHA_FIELDS}
    if n_pred == 0 or n_gt == 0:
        # TrackEval's early exit: only the error counts (and LocA = 1) are filled in.
        res["HOTA_FN"] = np.full(len(ALPHAS), float(n_gt))
        res["HOTA_FP"] = np.full(len(ALPHAS), float(n_pred))
        res["LocA"] = np.ones(len(ALPHAS))
        return res

    if pairs is None:
        pairs = frame_pair_ious(gt_frames, gt_boxes, pred_frames, pred_boxes, min_iou=0.0)
    gt_row, pred_row, similarity = pairs
    _, gt_code = np.unique(np.asarray(gt_ids), return_inverse=True)
    _, pred_code = np.unique(np.asarray(pred_ids), return_inverse=True)
    gt_id_count = np.bincount(gt_code).astype(np.float64)
    pred_id_count = np.bincount(pred_code).astype(np.float64)
    n_pred_ids = len(pred_id_count)

    # Soft co-occurrence of id pairs: each pair's IoU normalised by the competing overlaps.
    row_sum = np.bincount(gt_row, weights=similarity, minlength=n_gt)
    col_sum = np.bincount(pred_row, weights=similarity, minlength=n_pred)
    denominator = row_sum[gt_row] + col_sum[pred_row] - similarity
    with np.errstate(divide="ignore", invalid="ignore"):  # denominator >= IoU > 0 in practice
        soft = np.where(denominator > 0 + _EPS, similarity / denominator, 0.0)
    id_pair = gt_code[gt_row].astype(np.int64) * n_pred_ids + pred_code[pred_row]
    unique_pairs, pair_of = np.unique(id_pair, return_inverse=True)
    potential = np.bincount(pair_of, weights=soft, minlength=len(unique_pairs))
    pair_gt = unique_pairs // n_pred_ids
    pair_pred = unique_pairs % n_pred_ids
    alignment = potential / (gt_id_count[pair_gt] + pred_id_count[pair_pred] - potential)

    chosen = max_weight_matching(gt_row, pred_row, alignment[pair_of] * similarity)
    matched_sim = similarity[chosen]
    matched_pair = pair_of[chosen]
    id_gt_count = gt_id_count[pair_gt]
    id_pred_count = pred_id_count[pair_pred]
    for a, alpha in enumerate(ALPHAS):
        counted = matched_sim >= alpha - _EPS
        tp = float(counted.sum())
        res["HOTA_TP"][a] = tp
        res["HOTA_FN"][a] = n_gt - tp
        res["HOTA_FP"][a] = n_pred - tp
        res["LocA"][a] = matched_sim[counted].sum()
        matches = np.bincount(matched_pair[counted], minlength=len(unique_pairs)).astype(float)
        used = matches > 0
        m = matches[used]
        res["AssA"][a] = np.sum(m * (m / np.maximum(1, id_gt_count[used] + id_pred_count[used] - m))
                                ) / max(1.0, tp)
        res["AssRe"][a] = np.sum(m * (m / np.maximum(1, id_gt_count[used]))) / max(1.0, tp)
        res["AssPr"][a] = np.sum(m * (m / np.maximum(1, id_pred_count[used]))) / max(1.0, tp)
    res["LocA"] = np.maximum(1e-10, res["LocA"]) / np.maximum(1e-10, res["HOTA_TP"])
    return _final_fields(res)


def combine_hota(results: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Combine per-sequence :func:`hota_sequence` results the way TrackEval combines sequences."""
    res = {field: np.zeros(len(ALPHAS)) for field in ALPHA_FIELDS}
    for field in ("HOTA_TP", "HOTA_FN", "HOTA_FP"):
        res[field] = sum((r[field] for r in results), np.zeros(len(ALPHAS)))
    for field in ("AssRe", "AssPr", "AssA"):
        weighted = sum((r[field] * r["HOTA_TP"] for r in results), np.zeros(len(ALPHAS)))
        res[field] = weighted / np.maximum(1.0, res["HOTA_TP"])
    located = sum((r["LocA"] * r["HOTA_TP"] for r in results), np.zeros(len(ALPHAS)))
    res["LocA"] = np.maximum(1e-10, located) / np.maximum(1e-10, res["HOTA_TP"])
    return _final_fields(res)


def hota_summary(res: dict[str, np.ndarray]) -> dict[str, float]:
    """Scalars from per-alpha arrays: means over alphas (``hota``, ``deta``, ``assa``, ...),
    plus ``hota0``/``loca0`` at alpha = 0.05, as TrackEval reports them."""
    out = {name.lower(): float(np.mean(res[name]))
           for name in ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA")}
    out["hota0"] = float(res["HOTA"][0])
    out["loca0"] = float(res["LocA"][0])
    return out


def max_weight_matching(rows: np.ndarray, cols: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Maximum-weight one-to-one subset of candidate pairs (boolean mask over the pairs).

    ``rows``/``cols`` are node ids of the two sides (distinct across frames); weights <= 0 are
    never chosen. Equivalent to a Hungarian assignment on each frame's dense matrix, but:

    1. a pair whose weight beats the best competing pair of its row plus the best competing pair
       of its column is in every optimal matching (swapping it in can only gain), so all such
       pairs are fixed at once, their rows and columns removed, and the rule repeated;
    2. only the connected groups left after that go to ``linear_sum_assignment``.
    """
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    weight = np.asarray(weight, dtype=np.float64)
    chosen = np.zeros(len(rows), dtype=bool)
    active = weight > 0
    if not active.any():
        return chosen
    # Pair positions grouped by row and by column, sorted once; each round filters them.
    by_row = order_by(rows)
    by_col = order_by(cols)
    row_taken = np.zeros(int(rows.max()) + 1, dtype=bool)
    col_taken = np.zeros(int(cols.max()) + 1, dtype=bool)
    while True:
        by_row = by_row[active[by_row]]
        by_col = by_col[active[by_col]]
        if len(by_row) == 0:
            break
        competitor = _best_competitor(rows, weight, by_row) + _best_competitor(cols, weight, by_col)
        dominant = active & (weight > competitor)
        if not dominant.any():
            break
        chosen |= dominant
        row_taken[rows[dominant]] = True
        col_taken[cols[dominant]] = True
        active &= ~(row_taken[rows] | col_taken[cols])
    remaining = np.flatnonzero(active)
    if len(remaining):
        for group in contested_components(rows[remaining], cols[remaining]):
            pairs = remaining[group]
            row_nodes, r = np.unique(rows[pairs], return_inverse=True)
            col_nodes, c = np.unique(cols[pairs], return_inverse=True)
            dense = np.zeros((len(row_nodes), len(col_nodes)))
            dense[r, c] = weight[pairs]
            lookup = np.full(dense.shape, -1, dtype=np.int64)
            lookup[r, c] = pairs
            picked_r, picked_c = linear_sum_assignment(dense, maximize=True)
            picked = lookup[picked_r, picked_c]
            chosen[picked[picked >= 0]] = True
    return chosen


def _best_competitor(node: np.ndarray, weight: np.ndarray, grouped: np.ndarray) -> np.ndarray:
    """For each pair in ``grouped`` (pair positions, grouped by node), the largest weight among
    the other pairs of its node (0 if none), scattered into a full-length array."""
    node_sorted = node[grouped]
    w = weight[grouped]
    starts = np.flatnonzero(np.r_[True, node_sorted[1:] != node_sorted[:-1]])
    group = np.cumsum(np.r_[True, node_sorted[1:] != node_sorted[:-1]]) - 1
    best = np.maximum.reduceat(w, starts)
    # The first pair holding its group's best stands aside; the best of the rest is the runner-up.
    at_best = np.flatnonzero(w == best[group])
    leader = at_best[np.r_[True, group[at_best][1:] != group[at_best][:-1]]]
    rest = w.copy()
    rest[leader] = 0.0
    runner_up = np.maximum.reduceat(rest, starts)
    competitor_sorted = best[group]
    competitor_sorted[leader] = runner_up[group[leader]]
    competitor = np.zeros(len(weight))
    competitor[grouped] = competitor_sorted
    return competitor


def _final_fields(res: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    tp, fn, fp = res["HOTA_TP"], res["HOTA_FN"], res["HOTA_FP"]
    res["DetRe"] = tp / np.maximum(1, tp + fn)
    res["DetPr"] = tp / np.maximum(1, tp + fp)
    res["DetA"] = tp / np.maximum(1, tp + fn + fp)
    res["HOTA"] = np.sqrt(res["DetA"] * res["AssA"])
    res["OWTA"] = np.sqrt(res["DetRe"] * res["AssA"])
    return res
