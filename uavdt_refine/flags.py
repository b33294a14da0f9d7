"""The discrepancy flags table: the contract between scan, review and export.

One row per (frame, box) that the scan thinks is wrong. Columns and dtypes are fixed
(``FLAG_DTYPES``); scripts depend on them, so add columns only at the end.

==============  ==========  ================================================================
column          dtype       meaning
==============  ==========  ================================================================
flag_id         int64       unique within the file; the journal refers to flags by it
sequence        string      e.g. ``M0101``
frame           int64       1-based frame
kind            string      ``missing`` | ``out_of_span`` | ``spurious`` | ``duplicate`` |
                            ``gap`` | ``drift`` | ``excluded``
left .. height  float64     missing/gap: the box to add; out_of_span/spurious/duplicate: the
                            GT box to remove; drift: the proposed corrected box; excluded: the
                            ``SEQ_gt_whole.txt`` box that ``SEQ_gt.txt`` leaves out (to add)
gt_id           int64       the GT track concerned (-1 if none, e.g. a whole missing track);
                            excluded: the box's track id in ``SEQ_gt_whole.txt``
proposal_id     int64       the tracker proposal supporting the flag (-1 if none)
group           int64       rows that belong together (one missing stretch, one track end);
                            unique within the file, so ``group`` alone identifies a group
score           float64     0..1, how sure the scan is that this is a real error
category        int64       UAVDT category of the box (1 car, 2 truck, 3 bus; -1 unknown)
evidence        string      JSON object: detection score, IoU to nearest GT, track length, ...
==============  ==========  ================================================================

The kinds that add a box (``ADDING_KINDS``): ``missing``, ``gap`` and ``excluded`` (a box of the
whole file, out of view by its level 2 or 3, that lies in the image and outside the ignore
regions: accepting it puts it into ``SEQ_gt.txt`` under its whole-file id and sets its
out-of-view level to 1; see :mod:`uavdt_refine.rules.excluded`). Flags files written before a kind
existed hold no rows of it and load unchanged.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.io import InputError, atomic_write_text

FLAG_KINDS = ("missing", "out_of_span", "spurious", "duplicate", "gap", "drift", "excluded")
ADDING_KINDS = ("missing", "gap", "excluded")
REMOVING_KINDS = ("out_of_span", "spurious", "duplicate")
FLAG_DTYPES = {
    "flag_id": "int64",
    "sequence": "string",
    "frame": "int64",
    "kind": "string",
    "left": "float64",
    "top": "float64",
    "width": "float64",
    "height": "float64",
    "gt_id": "int64",
    "proposal_id": "int64",
    "group": "int64",
    "score": "float64",
    "category": "int64",
    "evidence": "string",
}
FLAG_COLUMNS = tuple(FLAG_DTYPES)


def empty_flags() -> pd.DataFrame:
    return pd.DataFrame({name: pd.Series([], dtype=dtype) for name, dtype in FLAG_DTYPES.items()})


def normalise_flags(table: pd.DataFrame) -> pd.DataFrame:
    """Return ``table`` with exactly the flag columns, in order, with the fixed dtypes.

    A missing ``flag_id`` is filled with the row number; a missing ``evidence`` with ``{}``,
    a missing ``category`` with -1. Raises ValueError naming the problem otherwise.
    """
    table = table.copy()
    if "flag_id" not in table:
        table["flag_id"] = np.arange(len(table), dtype=np.int64)
    if "evidence" not in table:
        table["evidence"] = "{}"
    if "category" not in table:
        table["category"] = -1
    missing = [name for name in FLAG_COLUMNS if name not in table]
    if missing:
        raise ValueError(f"flags table lacks columns: {', '.join(missing)}")
    table = table[list(FLAG_COLUMNS)].astype(FLAG_DTYPES)
    unknown = sorted(set(table["kind"].unique()) - set(FLAG_KINDS))
    if unknown:
        raise ValueError(f"unknown flag kinds: {', '.join(map(str, unknown))}")
    if table["flag_id"].duplicated().any():
        duplicate = int(table.loc[table["flag_id"].duplicated(), "flag_id"].iloc[0])
        raise ValueError(f"duplicate flag_id {duplicate}")
    scores = table["score"].to_numpy()
    if len(scores) and (np.isnan(scores).any() or scores.min() < 0 or scores.max() > 1):
        raise ValueError("flag scores must lie in [0, 1]")
    return table.reset_index(drop=True)


def write_flags(table: pd.DataFrame, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``flags.parquet`` and ``flags.csv`` into ``out_dir`` (atomically, each).

    Both through Arrow: its CSV writer is some 15x faster than pandas' on the evidence strings
    (standard CSV, every string quoted; pandas and the csv module read it back unchanged)."""
    import io

    import pyarrow as pa
    import pyarrow.csv
    import pyarrow.parquet

    arrow = pa.Table.from_pandas(normalise_flags(table), preserve_index=False)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    parquet_path = out_dir / "flags.parquet"
    temporary = out_dir / ".flags.parquet.tmp"
    pyarrow.parquet.write_table(arrow, temporary)
    os.replace(temporary, parquet_path)
    csv_path = out_dir / "flags.csv"
    buffer = io.BytesIO()
    pyarrow.csv.write_csv(arrow, buffer)
    atomic_write_text(csv_path, buffer.getvalue().decode("utf-8"))
    return parquet_path, csv_path


def read_flags(path: str | os.PathLike) -> pd.DataFrame:
    """Read a flags table (``.parquet`` or ``.csv``), checking its columns and values."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "flags file not found")
    try:
        table = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except Exception as error:  # noqa: BLE001 - any reader failure is a bad input file
        raise InputError(path, None, f"cannot read flags table: {error}") from None
    try:
        return normalise_flags(table)
    except ValueError as error:
        raise InputError(path, None, str(error)) from None


def evidence_of(row: pd.Series) -> dict:
    """The evidence of one flag row as a dict."""
    return json.loads(row["evidence"] or "{}")


def evidence_numbers(evidence: pd.Series) -> dict[str, np.ndarray]:
    """Every numeric (and boolean) key of a column of evidence texts, as float64 per row (NaN
    where a row lacks the key or holds no number there)."""
    import pyarrow as pa
    import pyarrow.json

    texts = [text or "{}" for text in evidence.tolist()]
    data = "\n".join(texts).encode()
    try:
        # Arrow's JSON reader is some 10x faster than json.loads per row; one block, so that
        # every key is typed from all rows.
        table = pyarrow.json.read_json(
            pa.BufferReader(data), read_options=pyarrow.json.ReadOptions(
                block_size=len(data) + 1),
            parse_options=pyarrow.json.ParseOptions(unexpected_field_behavior="infer"))
        return {name: column.cast(pa.float64()).to_numpy(zero_copy_only=False)
                for name, column in zip(table.column_names, table.columns, strict=True)
                if pa.types.is_integer(column.type) or pa.types.is_floating(column.type)
                or pa.types.is_boolean(column.type)}
    except pa.ArrowInvalid:  # a key with values of mixed types: read row by row
        parsed = [json.loads(text) for text in texts]
        names = {key for item in parsed for key, value in item.items()
                 if isinstance(value, (bool, int, float))}
        return {name: np.array([float(item[name]) if isinstance(item.get(name), (bool, int,
                float)) else np.nan for item in parsed]) for name in names}
