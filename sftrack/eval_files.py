"""Find, pair and read the files ``sftrack eval`` scores: MOTChallenge-style numeric text files.

Ground truth: ``frame, id, left, top, width, height[, consider, ...]`` per line (UAVDT's
``SEQ_gt.txt`` and ``SEQ_gt_whole.txt`` have this shape). Rows whose 7th column is 0 are the
MOTChallenge "do not consider" boxes and are skipped. The category comes from the 9th column when
it holds positive values (UAVDT ``_gt_whole.txt``); for a UAVDT ``SEQ_gt.txt`` (9th column -1) it
is looked up by (frame, id) in ``SEQ_gt_whole.txt`` beside it, when present.

Results: ``frame, id, left, top, width, height[, score, class, ...]``; class < 1 means unknown.

Ignore regions: ``frame, region id, left, top, width, height, ...`` (UAVDT ``SEQ_gt_ignore.txt``).

Pairing by sequence name: ``SEQ_gt.txt`` and ``SEQ.txt`` both name sequence ``SEQ``. A GT folder
holds ``*_gt.txt`` files (or, if it has none, ``*.txt`` files, one per sequence); a results folder
holds ``SEQ.txt`` or ``SEQ_gt.txt`` for each of them. Files are read lazily, one sequence at a
time; every problem is an InputError naming the file, line and value.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.io import InputError, check_integral, check_non_negative, read_numeric_rows

_GT_SUFFIX = "_gt"
_SIDE_FILES = ("_gt_ignore", "_gt_whole")


@dataclass(frozen=True)
class SequenceFiles:
    """The files of one sequence to evaluate (``ignore`` None: no ignore regions)."""

    name: str
    gt: Path
    results: Path
    ignore: Path | None


def sequence_name(path: str | os.PathLike) -> str:
    """``M0203_gt.txt`` and ``M0203.txt`` -> ``M0203``."""
    stem = Path(path).stem
    return stem[: -len(_GT_SUFFIX)] if stem.endswith(_GT_SUFFIX) else stem


def pair_sequences(gt: str | os.PathLike, results: str | os.PathLike,
                   ignore: str | os.PathLike | None = "auto") -> list[SequenceFiles]:
    """Pair GT files with result files (and ignore files) by sequence name.

    ``gt`` and ``results`` are each a file or a folder. ``ignore``: ``"auto"`` uses
    ``SEQ_gt_ignore.txt`` beside each GT file when it exists; ``None`` or ``"none"`` uses none; a
    folder is searched for ``SEQ_gt_ignore.txt`` (then ``SEQ.txt``); a file applies to a single
    sequence. Raises InputError for a missing file or a GT sequence without results.
    """
    gt_files = _gt_files(Path(gt))
    results = Path(results)
    if not results.exists():
        raise InputError(results, None, "results path not found")
    if results.is_dir():
        result_files = {}
        for name, _ in gt_files:
            for candidate in (results / f"{name}.txt", results / f"{name}{_GT_SUFFIX}.txt"):
                if candidate.is_file():
                    result_files[name] = candidate
                    break
        missing = [name for name, _ in gt_files if name not in result_files]
        if missing:
            shown = ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
            raise InputError(results, None,
                             f"no results (SEQ.txt or SEQ_gt.txt) for {len(missing)} GT "
                             f"sequence(s)", shown)
    else:
        if len(gt_files) != 1:
            raise InputError(results, None,
                             f"a single results file needs a single GT sequence, the GT holds "
                             f"{len(gt_files)}")
        result_files = {gt_files[0][0]: results}

    pairs = []
    for name, gt_path in gt_files:
        pairs.append(SequenceFiles(name, gt_path, result_files[name],
                                   _ignore_file(name, gt_path, ignore, len(gt_files))))
    return pairs


def read_sequence(files: SequenceFiles, need_category: bool = False
                  ) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame | None]:
    """(gt, results, ignore regions) tables of one sequence, ready for ``evaluate_sequence``."""
    gt = read_ground_truth(files.gt, need_category=need_category)
    results = read_tracking_results(files.results)
    ignore = read_ignore_regions(files.ignore) if files.ignore is not None else None
    return gt, results, ignore


def read_ground_truth(path: str | os.PathLike, need_category: bool = False) -> pd.DataFrame:
    """GT table: frame, id, left, top, width, height, category (-1 if unknown)."""
    path = Path(path)
    values = read_numeric_rows(path, 6, None)
    table, lines = _boxes_table(path, values)
    keep = values[:, 6] != 0 if values.shape[1] > 6 else np.ones(len(values), dtype=bool)
    category = np.full(len(values), -1, dtype=np.int64)
    if values.shape[1] > 8 and (values[:, 8] > 0).any():
        category = check_integral(path, values, 8, "category")
    elif need_category:
        category = _category_from_whole(path, table)
    table["category"] = category
    table = table[keep].reset_index(drop=True)
    _check_unique(path, table, lines[keep])
    return table


def read_tracking_results(path: str | os.PathLike) -> pd.DataFrame:
    """Results table: frame, id, left, top, width, height, score (nan if absent), category."""
    path = Path(path)
    values = read_numeric_rows(path, 6, None)
    table, lines = _boxes_table(path, values)
    table["score"] = values[:, 6] if values.shape[1] > 6 else np.nan
    if values.shape[1] > 7:
        raw = values[:, 7]
        table["category"] = np.where(raw == np.round(raw), raw, -1).astype(np.int64)
    else:
        table["category"] = -1
    _check_unique(path, table, lines)
    return table


def read_ignore_regions(path: str | os.PathLike) -> pd.DataFrame:
    """Ignore regions table: frame, left, top, width, height."""
    path = Path(path)
    values = read_numeric_rows(path, 6, None)
    frames = check_integral(path, values, 0, "frame")
    check_non_negative(path, values, 4, "width")
    check_non_negative(path, values, 5, "height")
    return pd.DataFrame({"frame": frames, "left": values[:, 2], "top": values[:, 3],
                         "width": values[:, 4], "height": values[:, 5]})


def iter_sequences(pairs: list[SequenceFiles], need_category: bool = False
                   ) -> Iterator[tuple[str, pd.DataFrame, pd.DataFrame, pd.DataFrame | None]]:
    """Yield ``(name, gt, results, ignore)`` one sequence at a time (for ``metrics.evaluate``)."""
    for files in pairs:
        yield (files.name, *read_sequence(files, need_category=need_category))


def _gt_files(gt: Path) -> list[tuple[str, Path]]:
    if not gt.exists():
        raise InputError(gt, None, "ground-truth path not found")
    if gt.is_file():
        return [(sequence_name(gt), gt)]
    files = sorted(p for p in gt.glob(f"*{_GT_SUFFIX}.txt") if p.is_file())
    if not files:
        files = sorted(p for p in gt.glob("*.txt")
                       if p.is_file() and not p.stem.endswith(_SIDE_FILES))
    if not files:
        raise InputError(gt, None, "no ground-truth files (*_gt.txt or *.txt) in folder")
    return [(sequence_name(p), p) for p in files]


def _ignore_file(name: str, gt_path: Path, ignore, sequences: int) -> Path | None:
    if ignore is None or str(ignore).lower() == "none":
        return None
    if str(ignore).lower() == "auto":
        beside = gt_path.with_name(f"{name}_gt_ignore.txt")
        return beside if beside.is_file() else None
    ignore = Path(ignore)
    if ignore.is_dir():
        for candidate in (ignore / f"{name}_gt_ignore.txt", ignore / f"{name}.txt"):
            if candidate.is_file():
                return candidate
        raise InputError(ignore, None, f"no ignore file for sequence {name}",
                         f"{name}_gt_ignore.txt")
    if not ignore.is_file():
        raise InputError(ignore, None, "ignore path not found")
    if sequences != 1:
        raise InputError(ignore, None, "a single ignore file needs a single GT sequence")
    return ignore


def _boxes_table(path: Path, values: np.ndarray) -> tuple[pd.DataFrame, np.ndarray]:
    frames = check_integral(path, values, 0, "frame")
    ids = check_integral(path, values, 1, "id")
    check_non_negative(path, values, 4, "width")
    check_non_negative(path, values, 5, "height")
    table = pd.DataFrame({"frame": frames, "id": ids, "left": values[:, 2], "top": values[:, 3],
                          "width": values[:, 4], "height": values[:, 5]})
    return table, np.arange(1, len(values) + 1)


def _check_unique(path: Path, table: pd.DataFrame, lines: np.ndarray) -> None:
    repeated = table.duplicated(["frame", "id"]).to_numpy()
    if repeated.any():
        row = int(np.argmax(repeated))
        raise InputError(path, int(lines[row]), "id appears twice in one frame",
                         f"frame {int(table['frame'].iat[row])}, id {int(table['id'].iat[row])}")


def _category_from_whole(path: Path, table: pd.DataFrame) -> np.ndarray:
    whole_path = path.with_name(f"{sequence_name(path)}_gt_whole.txt")
    if not whole_path.is_file():
        raise InputError(path, None, "a category filter needs categories: this file has none "
                         "and there is no _gt_whole.txt beside it", whole_path.name)
    values = read_numeric_rows(whole_path, 9, None)
    whole = pd.DataFrame({"frame": check_integral(whole_path, values, 0, "frame"),
                          "id": check_integral(whole_path, values, 1, "id"),
                          "category": check_integral(whole_path, values, 8, "category")})
    whole = whole.drop_duplicates(["frame", "id"])
    joined = table[["frame", "id"]].merge(whole, on=["frame", "id"], how="left")
    if joined["category"].isna().any():
        row = int(np.argmax(joined["category"].isna().to_numpy()))
        raise InputError(path, row + 1, f"box has no counterpart in {whole_path.name}",
                         f"frame {int(table['frame'].iat[row])}, id {int(table['id'].iat[row])}")
    return joined["category"].to_numpy(dtype=np.int64)


#: The paper's table columns (then HOTA), with their headers; rates are shown in percent.
PAPER_COLUMNS = (("mota", "MOTA"), ("idf1", "IDF1"), ("id_switches", "IDs"), ("fp", "FP"),
                 ("fn", "FN"), ("mt", "MT"), ("ml", "ML"), ("hota", "HOTA"))
_PERCENT = {"mota", "idf1", "hota"}
FORMATS = ("table", "json", "csv")


def render_results(table: pd.DataFrame, fmt: str, settings: dict | None = None) -> str:
    """Render a ``metrics.evaluate`` table as text.

    ``table``: the paper's columns (MOTA, IDF1, IDs, FP, FN, MT, ML, then HOTA), rates in percent
    with one decimal, one line per sequence and a final ``COMBINED`` line. ``csv``: every metric
    column at full precision. ``json``: ``{"settings", "sequences": [...], "combined": {...}}``
    with every metric (NaN as null).
    """
    if fmt == "table":
        shown = [(key, head) for key, head in PAPER_COLUMNS
                 if not (key == "hota" and table[key].isna().all())]
        names = [str(n) for n in table.index]
        width = max([len("Sequence"), *(len(n) for n in names)])
        lines = ["  ".join([f"{'Sequence':<{width}}", *(f"{head:>8}" for _, head in shown)])]
        for name, (_, row) in zip(names, table.iterrows(), strict=True):
            cells = []
            for key, _ in shown:
                value = row[key]
                if key in _PERCENT:
                    cells.append(f"{100 * value:8.1f}" if np.isfinite(value) else f"{'-':>8}")
                else:
                    cells.append(f"{int(value):8d}")
            if name == "COMBINED":
                lines.append("-" * len(lines[0]))
            lines.append("  ".join([f"{name:<{width}}", *cells]))
        return "\n".join(lines) + "\n"
    if fmt == "csv":
        return table.reset_index().to_csv(index=False, lineterminator="\n")
    if fmt == "json":
        import json

        def clean(record: dict) -> dict:
            return {key: (None if isinstance(value, float) and not np.isfinite(value) else
                          value.item() if isinstance(value, np.generic) else value)
                    for key, value in record.items()}

        records = [clean(r) for r in table.reset_index().to_dict("records")]
        document = {"settings": settings or {},
                    "sequences": [r for r in records if r["sequence"] != "COMBINED"],
                    "combined": next(r for r in records if r["sequence"] == "COMBINED")}
        return json.dumps(document, indent=2) + "\n"
    raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
