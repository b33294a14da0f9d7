"""The flag rows every rule returns: ``FLAG_ROW_COLUMNS`` (the flags table of
:mod:`uavdt_refine.flags` without ``flag_id`` and ``sequence``), with an ``evidence`` JSON object
per row holding the numbers behind its score.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

FLAG_ROW_COLUMNS = (
    "frame", "kind", "left", "top", "width", "height", "gt_id", "proposal_id", "group", "score",
    "category", "evidence",
)


def evidence_strings(columns: dict[str, np.ndarray]) -> list[str]:
    """One compact JSON object per row from equal-length columns (floats to 4 decimals)."""
    table = pd.DataFrame({name: np.asarray(values) for name, values in columns.items()})
    if len(table) == 0:
        return []
    text = table.to_json(orient="records", lines=True, double_precision=4)
    return text.rstrip("\n").split("\n")


def empty_rows() -> pd.DataFrame:
    """An empty table of flag rows (``FLAG_ROW_COLUMNS``, each column of its dtype)."""
    return pd.DataFrame({
        "frame": np.zeros(0, np.int64), "kind": pd.Series([], dtype="string"),
        **{c: np.zeros(0) for c in ("left", "top", "width", "height")},
        "gt_id": np.zeros(0, np.int64), "proposal_id": np.zeros(0, np.int64),
        "group": np.zeros(0, np.int64), "score": np.zeros(0),
        "category": np.zeros(0, np.int64), "evidence": pd.Series([], dtype="string"),
    })
