"""The table export refines: one row per (frame, id) of a sequence's two GT files, and the
overlay of the rows decisions touched.

``SEQ_gt.txt`` and ``SEQ_gt_whole.txt`` are merged into one table (:func:`unify`) holding the box,
the whole file's attributes, the gt file's flag columns and membership of each file, so a
decision changes both files at once. :class:`SequenceState` keeps that table in NumPy arrays and
the touched rows in a dict, so applying k decisions costs O(k) Python work and one vectorised
rebuild at the end.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from sftrack.io import InputError
from uavdt_refine.formats import BOX_COLUMNS, gt_file_name

ATTRIBUTES = ("out_of_view", "occlusion", "category")
GT_FLAG_COLUMNS = ("flag", "flag2", "flag3")
GT_FLAG_DEFAULTS = (1, 1, -1)


def unify(gt: pd.DataFrame, whole: pd.DataFrame, sequence: str) -> pd.DataFrame:
    """One row per (frame, id) with the box, the whole attributes, the gt flag columns and
    membership of each file. Identical coordinates in both files are required."""
    for table, kind in ((gt, "gt"), (whole, "whole")):
        duplicated = table.duplicated(["frame", "id"]).to_numpy()
        if duplicated.any():
            row = int(np.argmax(duplicated))
            raise InputError(gt_file_name(sequence, kind), row + 1,
                             "duplicate (frame, id); cannot apply decisions to it",
                             f"frame {table['frame'].iat[row]}, id {table['id'].iat[row]}")
    fast = unify_nested(gt, whole)
    if fast is not None:
        return fast
    merged = whole.assign(in_whole=True).merge(
        gt.assign(in_gt=True), on=["frame", "id"], how="outer", suffixes=("", "_gt"), sort=False)
    both = merged["in_whole"].eq(True).to_numpy() & merged["in_gt"].eq(True).to_numpy()
    gt_only = merged["in_whole"].isna().to_numpy()
    for name in BOX_COLUMNS:
        differs = both & (merged[name].to_numpy() != merged[f"{name}_gt"].to_numpy())
        if differs.any():
            row = int(np.argmax(differs))
            raise InputError(gt_file_name(sequence, "gt"), None,
                             f"box differs from {gt_file_name(sequence, 'whole')} at the same "
                             "(frame, id); cannot keep the two files consistent",
                             f"frame {merged['frame'].iat[row]}, id {merged['id'].iat[row]}")
        merged.loc[gt_only, name] = merged.loc[gt_only, f"{name}_gt"]
    return pd.DataFrame({
        "frame": merged["frame"].to_numpy(np.int64),
        "id": merged["id"].to_numpy(np.int64),
        **{name: merged[name].to_numpy(np.float64) for name in BOX_COLUMNS},
        **{name: merged[name].fillna(-1).to_numpy(np.int64) for name in ATTRIBUTES},
        **{name: merged[name].fillna(default).to_numpy(np.int64)
           for name, default in zip(GT_FLAG_COLUMNS, GT_FLAG_DEFAULTS, strict=True)},
        "in_whole": merged["in_whole"].eq(True).to_numpy(),
        "in_gt": merged["in_gt"].eq(True).to_numpy(),
    })


def row_keys(table: pd.DataFrame) -> np.ndarray:
    """(frame, id) packed into one int64 per row, for fast membership tests."""
    return (table["frame"].to_numpy(np.int64) << 32) | (table["id"].to_numpy(np.int64) & 0xFFFFFFFF)


def unify_nested(gt: pd.DataFrame, whole: pd.DataFrame) -> pd.DataFrame | None:
    """The unified table without a join, when ``gt`` is an in-order subset of ``whole`` with
    identical boxes (true of every real UAVDT sequence); None otherwise."""
    in_gt = np.isin(row_keys(whole), row_keys(gt))
    if int(in_gt.sum()) != len(gt):
        return None
    inside = whole.loc[in_gt]
    for name in ("frame", "id", *BOX_COLUMNS):
        if not np.array_equal(inside[name].to_numpy(), gt[name].to_numpy()):
            return None
    unified = {"frame": whole["frame"].to_numpy(np.int64), "id": whole["id"].to_numpy(np.int64),
               **{name: whole[name].to_numpy(np.float64) for name in BOX_COLUMNS},
               **{name: whole[name].to_numpy(np.int64) for name in ATTRIBUTES}}
    for name, default in zip(GT_FLAG_COLUMNS, GT_FLAG_DEFAULTS, strict=True):
        column = np.full(len(whole), default, dtype=np.int64)
        column[in_gt] = gt[name].to_numpy(np.int64)
        unified[name] = column
    unified["in_whole"] = np.ones(len(whole), dtype=bool)
    unified["in_gt"] = in_gt
    return pd.DataFrame(unified)


class SequenceState:
    """The unified table plus an overlay of the rows decisions touched.

    The base table stays in NumPy arrays; only touched keys live in a dict, so applying k
    decisions in order costs O(k) Python work and one vectorised rebuild at the end.
    """

    def __init__(self, unified: pd.DataFrame):
        self.base = unified
        self.columns = list(unified.columns)
        self.arrays = {name: unified[name].to_numpy() for name in self.columns}
        self.frames = self.arrays["frame"]
        packed = row_keys(unified)
        self._order = np.argsort(packed, kind="stable")
        self._sorted_keys = packed[self._order]
        self._positions: dict[tuple[int, int], int | None] = {}
        self.overlay: dict[tuple[int, int], dict[str, Any] | None] = {}
        self._frame_rows: dict[int, np.ndarray] | None = None
        self._track_rows: dict[int, np.ndarray] | None = None

    def position(self, key: tuple[int, int]) -> int | None:
        """Row of ``key`` in the base table (None if absent), looked up once and cached."""
        if key not in self._positions:
            packed = (key[0] << 32) | (key[1] & 0xFFFFFFFF)
            slot = int(np.searchsorted(self._sorted_keys, packed))
            found = slot < len(self._sorted_keys) and self._sorted_keys[slot] == packed
            self._positions[key] = int(self._order[slot]) if found else None
        return self._positions[key]

    def get(self, key: tuple[int, int]) -> dict[str, Any] | None:
        if key in self.overlay:
            row = self.overlay[key]
            return None if row is None else dict(row)
        position = self.position(key)
        if position is None:
            return None
        return {name: values[position].item() for name, values in self.arrays.items()}

    def set(self, key: tuple[int, int], row: dict[str, Any] | None) -> None:
        self.overlay[key] = row

    def keys_in_frame(self, frame: int) -> list[tuple[int, int]]:
        if self._frame_rows is None:
            order = np.argsort(self.frames, kind="stable")
            split = np.flatnonzero(np.diff(self.frames[order])) + 1
            self._frame_rows = {int(self.frames[chunk[0]]): chunk
                                for chunk in np.split(order, split) if len(chunk)}
        ids = self.arrays["id"]
        keys = [(frame, int(ids[i])) for i in self._frame_rows.get(frame, ())]
        keys += [key for key in self.overlay if key[0] == frame and self.position(key) is None]
        return [key for key in keys if self.get(key) is not None]

    def keys_of_track(self, track: int) -> list[tuple[int, int]]:
        """The (frame, id) keys of one track as the decisions so far left it, by frame."""
        if self._track_rows is None:
            ids = self.arrays["id"]
            order = np.argsort(ids, kind="stable")
            split = np.flatnonzero(np.diff(ids[order])) + 1
            self._track_rows = {int(ids[chunk[0]]): chunk
                                for chunk in np.split(order, split) if len(chunk)}
        keys = [(int(self.frames[i]), track) for i in self._track_rows.get(track, ())]
        keys += [key for key in self.overlay if key[1] == track and self.position(key) is None]
        return sorted(key for key in keys if self.get(key) is not None)

    def table(self) -> pd.DataFrame:
        touched = np.zeros(len(self.base), dtype=bool)
        for key in self.overlay:
            position = self.position(key)
            if position is not None:
                touched[position] = True
        rows = [row for row in self.overlay.values() if row is not None]
        kept = self.base.loc[~touched]
        if not rows:
            return kept.reset_index(drop=True)
        added = pd.DataFrame(rows, columns=self.columns).astype(self.base.dtypes.to_dict())
        return pd.concat([kept, added], ignore_index=True)
