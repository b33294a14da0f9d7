"""Detection input and MOTChallenge result output for the tracker, as plain tables.

Detections (MOTChallenge ``det.txt``, UAVDT ``RES_DET``): ``frame, id(-1), left, top, width,
height, score[, class, ...]``. A class column holding a non-negative integer is kept as the
category; anything else there (MOTChallenge writes -1 or world coordinates) means unknown (-1).

Results: ``frame, id, left, top, width, height, score, class, -1, -1`` per line, sorted by frame
then id, written atomically.
"""

from __future__ import annotations

import os

import numpy as np
import pandas as pd

from sftrack.io import (
    atomic_write_text,
    check_integral,
    check_non_negative,
    format_rows,
    read_numeric_rows,
)


def read_detection_file(path: str | os.PathLike) -> pd.DataFrame:
    """Columns frame, left, top, width, height, score, category; InputError on a bad line."""
    values = read_numeric_rows(path, 7, None)
    frames = check_integral(path, values, 0, "frame", minimum=1)
    check_non_negative(path, values, 4, "width")
    check_non_negative(path, values, 5, "height")
    if values.shape[1] > 7:
        raw = values[:, 7]
        category = np.where((raw >= 0) & (raw == np.round(raw)), raw, -1).astype(np.int16)
    else:
        category = np.full(len(values), -1, dtype=np.int16)
    return pd.DataFrame({
        "frame": frames.astype(np.int32),
        "left": values[:, 2], "top": values[:, 3], "width": values[:, 4], "height": values[:, 5],
        "score": values[:, 6], "category": category,
    })


def format_results(tracks: pd.DataFrame, decimals: int | None = 2) -> str:
    """MOTChallenge result lines from a ``track_detections`` table (sorted by frame, id).

    ``decimals`` rounds box coordinates and scores (None: full precision).
    """
    table = tracks.sort_values(["frame", "track_id"], kind="stable")
    n = len(table)

    def column(name: str) -> np.ndarray:
        values = table[name].to_numpy(dtype=np.float64)
        return values if decimals is None else np.round(values, decimals)

    category = table["category"].to_numpy(dtype=np.int64) if "category" in table else np.full(n, -1)
    return format_rows([
        table["frame"].to_numpy(dtype=np.int64), table["track_id"].to_numpy(dtype=np.int64),
        column("left"), column("top"), column("width"), column("height"), column("score"),
        category, np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64),
    ])


def write_results(tracks: pd.DataFrame, path: str | os.PathLike, decimals: int | None = 2) -> None:
    atomic_write_text(path, format_results(tracks, decimals))


def read_results(path: str | os.PathLike) -> pd.DataFrame:
    """Read MOTChallenge results: frame, track_id, left, top, width, height, score, category."""
    values = read_numeric_rows(path, 7, None)
    frames = check_integral(path, values, 0, "frame", minimum=1)
    ids = check_integral(path, values, 1, "id")
    category = (values[:, 7].astype(np.int16) if values.shape[1] > 7
                else np.full(len(values), -1, dtype=np.int16))
    return pd.DataFrame({
        "frame": frames.astype(np.int32), "track_id": ids.astype(np.int32),
        "left": values[:, 2], "top": values[:, 3], "width": values[:, 4], "height": values[:, 5],
        "score": values[:, 6], "category": category,
    })
