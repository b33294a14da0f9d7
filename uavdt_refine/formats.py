"""The UAVDT file formats, read and written byte for byte.

Ground truth (``UAV-benchmark-MOTD_v1.0/GT/``), one file of each kind per sequence ``SEQ``:

=================  =========================================================================
kind               columns
=================  =========================================================================
``whole``          frame, id, left, top, width, height, out_of_view, occlusion, category
``gt``             frame, id, left, top, width, height, 1, 1, -1  (the evaluation boxes)
``ignore``         frame, region id, left, top, width, height, 1, -1, -1  (ignore regions)
=================  =========================================================================

out_of_view: 1 no-out, 2 medium-out, 3 small-out. occlusion: 1 no, 2 large, 3 medium, 4 small.
category: 1 car, 2 truck, 3 bus. The original files are sorted by (id, frame); rows keep the
order they were read in, so writing an unchanged table reproduces the file exactly.

Detections (``RES_DET/det_NAME/SEQ.txt`` or MOTChallenge ``det.txt``):
frame, -1, left, top, width, height, score[, class, ...]. A class column holding 1, 2 or 3 is
taken as the UAVDT category; anything else there (MOTChallenge writes -1) means "unknown" (-1).

Attributes (``M_attr/{train,test}/SEQ_attr.txt``): one line of ten 0/1 flags, see
``ATTRIBUTE_NAMES``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.io import (
    InputError,
    atomic_write_text,
    check_integral,
    check_non_negative,
    format_rows,
    read_numeric_rows,
)
from sftrack.results import read_detection_file

IMAGE_WIDTH = 1024
IMAGE_HEIGHT = 540
CATEGORY_NAMES = {1: "car", 2: "truck", 3: "bus"}

BOX_COLUMNS = ("left", "top", "width", "height")
GT_ATTRIBUTE_COLUMNS = {
    "whole": ("out_of_view", "occlusion", "category"),
    "gt": ("flag", "flag2", "flag3"),
    "ignore": ("flag", "flag2", "flag3"),
}
GT_KINDS = tuple(GT_ATTRIBUTE_COLUMNS)
GT_FILE_SUFFIX = {"gt": "_gt.txt", "whole": "_gt_whole.txt", "ignore": "_gt_ignore.txt"}
DETECTION_COLUMNS = ("frame", "left", "top", "width", "height", "score", "category")

ATTRIBUTE_NAMES = (
    "daylight",
    "night",
    "fog",
    "low_alt",
    "medium_alt",
    "high_alt",
    "front_view",
    "side_view",
    "bird_view",
    "long_term",
)


def gt_columns(kind: str) -> tuple[str, ...]:
    """Column names of a ground-truth table of ``kind`` ('gt', 'whole' or 'ignore')."""
    if kind not in GT_ATTRIBUTE_COLUMNS:
        raise ValueError(
            f"unknown ground-truth kind {kind!r}; expected one of {', '.join(GT_KINDS)}"
        )
    return ("frame", "id", *BOX_COLUMNS, *GT_ATTRIBUTE_COLUMNS[kind])


def gt_kind_of(path: str | os.PathLike) -> str:
    """The ground-truth kind a file name stands for (``M0101_gt_whole.txt`` -> 'whole')."""
    name = Path(path).name
    for kind in ("whole", "ignore", "gt"):
        if name.endswith(GT_FILE_SUFFIX[kind]):
            return kind
    raise InputError(
        path,
        None,
        "not a UAVDT ground-truth file name (SEQ_gt.txt, SEQ_gt_whole.txt or SEQ_gt_ignore.txt)",
        name,
    )


def gt_file_name(sequence: str, kind: str) -> str:
    gt_columns(kind)
    return f"{sequence}{GT_FILE_SUFFIX[kind]}"


def empty_gt(kind: str) -> pd.DataFrame:
    """An empty ground-truth table with the fixed dtypes."""
    return gt_table_from_values(np.zeros((0, 9)), kind)


def gt_table_from_values(values: np.ndarray, kind: str) -> pd.DataFrame:
    """A ground-truth table of ``kind`` from an (N, 9) array in file column order."""
    values = np.asarray(values, dtype=np.float64).reshape(-1, 9)
    names = gt_columns(kind)
    data = {
        "frame": values[:, 0].astype(np.int32),
        "id": values[:, 1].astype(np.int32),
    }
    for offset, name in enumerate(BOX_COLUMNS, start=2):
        data[name] = values[:, offset].astype(np.float64)
    for offset, name in enumerate(names[6:], start=6):
        data[name] = values[:, offset].astype(np.int16)
    return pd.DataFrame(data)


def read_gt(path: str | os.PathLike, kind: str | None = None) -> pd.DataFrame:
    """Read a UAVDT ground-truth file into a table (columns: ``gt_columns(kind)``).

    Raises InputError (``file:line: what (value)``) on a wrong column count, a non-number, a
    frame below 1, a non-integral id or attribute, or a negative width or height.
    """
    kind = kind or gt_kind_of(path)
    gt_columns(kind)
    values = read_numeric_rows(path, 9, 9)
    check_integral(path, values, 0, "frame", minimum=1)
    check_integral(path, values, 1, "id")
    check_non_negative(path, values, 4, "width")
    check_non_negative(path, values, 5, "height")
    for column, name in zip(range(6, 9), GT_ATTRIBUTE_COLUMNS[kind], strict=True):
        check_integral(path, values, column, name)
    return gt_table_from_values(values, kind)


def format_gt(table: pd.DataFrame, kind: str) -> str:
    """The exact text of a ground-truth file holding ``table`` (rows in table order)."""
    return format_rows([table[name].to_numpy() for name in gt_columns(kind)])


def write_gt(table: pd.DataFrame, path: str | os.PathLike, kind: str | None = None) -> None:
    """Write a ground-truth table atomically (temporary file, then rename)."""
    atomic_write_text(path, format_gt(table, kind or gt_kind_of(path)))


def sort_gt(table: pd.DataFrame) -> pd.DataFrame:
    """Rows in the original files' order: by id, then frame."""
    return table.sort_values(["id", "frame"], kind="stable", ignore_index=True)


def read_detections(path: str | os.PathLike) -> pd.DataFrame:
    """Read UAVDT RES_DET or MOTChallenge detections (columns: ``DETECTION_COLUMNS``): the
    tracker's reader (:func:`sftrack.results.read_detection_file`, the same parsing and
    errors), with a class other than a UAVDT category read as unknown (-1)."""
    table = read_detection_file(path)
    known = np.isin(table["category"].to_numpy(), list(CATEGORY_NAMES))
    table["category"] = np.where(known, table["category"], -1).astype(np.int16)
    return table


def empty_detections() -> pd.DataFrame:
    return pd.DataFrame(
        {
            name: np.zeros(
                0,
                dtype=np.int32
                if name == "frame"
                else np.int16
                if name == "category"
                else np.float64,
            )
            for name in DETECTION_COLUMNS
        }
    )


def format_detections(table: pd.DataFrame) -> str:
    """UAVDT RES_DET text: frame, -1, left, top, width, height, score, category, -1."""
    count = len(table)
    minus_one = np.full(count, -1, dtype=np.int64)
    scores = np.round(table["score"].to_numpy(dtype=np.float64), 4)
    return format_rows(
        [
            table["frame"].to_numpy(),
            minus_one,
            *(np.round(table[name].to_numpy(dtype=np.float64), 2) for name in BOX_COLUMNS),
            scores,
            table["category"].to_numpy(),
            minus_one,
        ]
    )


def write_detections(table: pd.DataFrame, path: str | os.PathLike) -> None:
    atomic_write_text(path, format_detections(table))


@dataclass(frozen=True)
class Attributes:
    """The ten 0/1 sequence attributes of ``SEQ_attr.txt``, and the separator they were written
    with (so that writing back reproduces the file)."""

    flags: tuple[int, ...]
    separator: str = ","
    trailing_newline: bool = True

    def __post_init__(self) -> None:
        if len(self.flags) != len(ATTRIBUTE_NAMES) or any(f not in (0, 1) for f in self.flags):
            raise ValueError(
                f"attributes need {len(ATTRIBUTE_NAMES)} flags of 0 or 1, got {self.flags}"
            )

    def as_dict(self) -> dict[str, bool]:
        return {name: bool(flag) for name, flag in zip(ATTRIBUTE_NAMES, self.flags, strict=True)}


_ATTRIBUTE_SEPARATOR = re.compile(r"\s*,\s*|\s+")


def read_attributes(path: str | os.PathLike) -> Attributes:
    """Read ``SEQ_attr.txt``: exactly one line of ten 0/1 flags (comma or white-space separated)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    lines = text.splitlines()
    content = [number for number, line in enumerate(lines, start=1) if line.strip()]
    if len(content) != 1:
        raise InputError(
            path,
            content[1] if len(content) > 1 else None,
            f"expected one line of {len(ATTRIBUTE_NAMES)} flags, found {len(content)} lines",
        )
    number = content[0]
    line = lines[number - 1]
    fields = _ATTRIBUTE_SEPARATOR.split(line.strip())
    if len(fields) != len(ATTRIBUTE_NAMES):
        raise InputError(
            path,
            number,
            f"expected {len(ATTRIBUTE_NAMES)} flags "
            f"({', '.join(ATTRIBUTE_NAMES)}), found {len(fields)}",
            line,
        )
    for field in fields:
        if field not in ("0", "1"):
            raise InputError(path, number, "attribute flag must be 0 or 1", field)
    separator = "," if "," in line else ("\t" if "\t" in line else " ")
    attributes = Attributes(tuple(int(f) for f in fields), separator, text.endswith("\n"))
    if format_attributes(attributes) != text:
        # Keep unusual spacing out of the model, but say so rather than silently normalising.
        raise InputError(
            path,
            number,
            "unusual spacing in attribute line; expected flags joined by one separator",
            line,
        )
    return attributes


def format_attributes(attributes: Attributes) -> str:
    text = attributes.separator.join(str(f) for f in attributes.flags)
    return text + ("\n" if attributes.trailing_newline else "")


def write_attributes(attributes: Attributes, path: str | os.PathLike) -> None:
    atomic_write_text(path, format_attributes(attributes))


def find_data_problems(
    table: pd.DataFrame,
    path: str | os.PathLike = "",
    image_size: tuple[int, int] = (IMAGE_WIDTH, IMAGE_HEIGHT),
    far_outside: float = 0.5,
) -> pd.DataFrame:
    """Problems in a well-formed ground-truth table that are data issues, not format errors.

    Returns a table (file, line, frame, id, problem, value): duplicate (frame, id) pairs, zero-size
    boxes, and boxes of which more than ``far_outside`` of the area lies outside the image.
    """
    frame_numbers = table["frame"].to_numpy()
    ids = table["id"].to_numpy()
    left, top = table["left"].to_numpy(), table["top"].to_numpy()
    width, height = table["width"].to_numpy(), table["height"].to_numpy()
    problems = []

    duplicated = (
        pd.DataFrame({"frame": frame_numbers, "id": ids}).duplicated(keep="first").to_numpy()
    )
    for row in np.flatnonzero(duplicated):
        problems.append(
            (row, "duplicate (frame, id)", f"frame {frame_numbers[row]}, id {ids[row]}")
        )

    for row in np.flatnonzero((width == 0) | (height == 0)):
        problems.append((row, "zero-size box", f"{width[row]:g}x{height[row]:g}"))

    image_width, image_height = image_size
    inside_w = np.clip(left + width, 0, image_width) - np.clip(left, 0, image_width)
    inside_h = np.clip(top + height, 0, image_height) - np.clip(top, 0, image_height)
    area = width * height
    with np.errstate(divide="ignore", invalid="ignore"):
        outside = 1.0 - np.where(area > 0, inside_w * inside_h / area, 1.0)
    for row in np.flatnonzero(outside > far_outside):
        problems.append(
            (
                row,
                "box mostly outside the image",
                f"{left[row]:g},{top[row]:g},{width[row]:g},{height[row]:g}",
            )
        )

    problems.sort()
    return pd.DataFrame(
        {
            "file": [str(path)] * len(problems),
            "line": np.array([p[0] + 1 for p in problems], dtype=np.int64),
            "frame": np.array([frame_numbers[p[0]] for p in problems], dtype=np.int64),
            "id": np.array([ids[p[0]] for p in problems], dtype=np.int64),
            "problem": [p[1] for p in problems],
            "value": [p[2] for p in problems],
        }
    )
