"""The re-ranking bench's targets: the remainder APs compared as the same figure, not its
last bits."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

from bench_active_review import remainder_ap, targets  # noqa: E402


def run_with(missing: float, removal: float, ceiling: float = 1.0) -> dict:
    return {"ap": {"missing": missing, "removal": removal, "missing ceiling": ceiling}}


def test_an_ap_summed_in_another_tie_order_is_kept_and_a_lower_one_is_not():
    scores = np.array([0.9, 0.9, 0.9, 0.5, 0.5, 0.2])
    real = np.array([True, False, True, True, False, True])
    chosen = np.ones(len(real), dtype=bool)
    ap = remainder_ap(scores, real, chosen)
    # the same flags and scores, listed in another order: the same AP in other last bits
    order = np.array([5, 3, 1, 0, 4, 2])
    again = remainder_ap(scores[order], real[order], chosen)
    assert abs(again - ap) < 1e-12
    assert targets(run_with(0.5, ap), run_with(0.56, again)) == "met / kept"
    assert targets(run_with(0.5, ap), run_with(0.5, ap - 1e-12)) == "missed / kept"
    assert targets(run_with(0.5, ap), run_with(0.5, ap - 1e-4)) == "missed / LOWER"
    assert targets(run_with(0.97, ap), run_with(0.97, ap, ceiling=0.99)) == "impossible / kept"
