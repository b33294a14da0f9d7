"""Comma-separated numeric text tables (MOTChallenge-style files): strict reading, exact writing.

Reading is fast (pandas' C parser) on good input; on bad input a slow line-by-line pass finds the
first offending line so the error can name the file, line and value. Writing renders integral
values in integer style ("760", not "760.0") and goes through a temporary file and a rename, so an
interrupted write never leaves a half-written file behind.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd


class InputError(ValueError):
    """A malformed input file: names the file, the 1-based line and the offending value."""

    def __init__(
        self, path: str | os.PathLike, line: int | None, message: str, value: object = None
    ):
        self.path = str(path)
        self.line = line
        self.message = message
        self.value = value
        where = f"{self.path}:{line}" if line is not None else self.path
        shown = f" ({value!r})" if value is not None else ""
        super().__init__(f"{where}: {message}{shown}")


def read_numeric_rows(
    path: str | os.PathLike, min_columns: int, max_columns: int | None = None
) -> np.ndarray:
    """Read a comma-separated file of numbers into a float64 array of shape (rows, columns).

    Every line must have the same number of columns, between ``min_columns`` and ``max_columns``
    (``None``: no upper bound). An empty file gives an array of shape (0, min_columns).
    Raises InputError naming the first bad line.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    if size == 0:
        return np.zeros((0, min_columns), dtype=np.float64)
    try:
        frame = pd.read_csv(
            path,
            header=None,
            dtype=np.float64,
            skip_blank_lines=False,
            engine="c",
        )
        values = frame.to_numpy(dtype=np.float64)
    except (ValueError, pd.errors.ParserError):
        values = None
    if (
        values is None
        or np.isnan(values).any()
        or not (min_columns <= values.shape[1] <= (max_columns or values.shape[1]))
    ):
        _raise_first_bad_line(path, min_columns, max_columns)
        raise InputError(path, None, "could not parse file")  # pragma: no cover - defensive
    return values


def _raise_first_bad_line(path: Path, min_columns: int, max_columns: int | None) -> None:
    expected_columns: int | None = None
    with open(path, encoding="utf-8", errors="replace", newline="") as handle:
        for number, raw in enumerate(handle, start=1):
            line = raw.rstrip("\r\n")
            if not line.strip():
                raise InputError(path, number, "empty line", line)
            fields = line.split(",")
            if expected_columns is None:
                if len(fields) < min_columns or (
                    max_columns is not None and len(fields) > max_columns
                ):
                    wanted = (
                        f"{min_columns}"
                        if max_columns == min_columns
                        else f"{min_columns} to {max_columns or 'any'}"
                    )
                    raise InputError(
                        path, number, f"expected {wanted} columns, found {len(fields)}", line
                    )
                expected_columns = len(fields)
            elif len(fields) != expected_columns:
                raise InputError(
                    path,
                    number,
                    f"expected {expected_columns} columns like line 1, found {len(fields)}",
                    line,
                )
            for field in fields:
                try:
                    value = float(field)
                except ValueError:
                    raise InputError(path, number, "not a number", field) from None
                if not np.isfinite(value):
                    raise InputError(path, number, "not a finite number", field)


def check_integral(
    path: str | os.PathLike,
    values: np.ndarray,
    column: int,
    name: str,
    minimum: float | None = None,
) -> np.ndarray:
    """Return ``values[:, column]`` as int64, raising InputError at the first non-integral or
    too-small value."""
    data = values[:, column]
    bad = data != np.round(data)
    if minimum is not None:
        bad |= data < minimum
    if bad.any():
        row = int(np.argmax(bad))
        why = f"{name} must be an integer" + (f" >= {minimum:g}" if minimum is not None else "")
        raise InputError(path, row + 1, why, _plain(data[row]))
    return data.astype(np.int64)


def check_non_negative(path: str | os.PathLike, values: np.ndarray, column: int, name: str) -> None:
    """Raise InputError at the first negative value in ``values[:, column]``."""
    bad = values[:, column] < 0
    if bad.any():
        row = int(np.argmax(bad))
        raise InputError(path, row + 1, f"negative {name}", _plain(values[row, column]))


def _plain(value: float) -> int | float:
    return int(value) if float(value).is_integer() else float(value)


def format_rows(columns: Sequence[np.ndarray]) -> str:
    """Render columns as comma-separated lines, each ending in a newline.

    Integral values are written as integers ("760"); others in the shortest form that reads back
    to the same float ("760.25").
    """
    if len(columns) == 0 or len(columns[0]) == 0:
        return ""
    table = {}
    for index, column in enumerate(columns):
        column = np.asarray(column)
        if column.dtype.kind in "iub":
            table[index] = column.astype(np.int64)
        elif np.all(np.isfinite(column)) and np.all(column == np.round(column)):
            table[index] = column.astype(np.int64)
        else:
            table[index] = np.array(
                [str(int(v)) if float(v).is_integer() else repr(float(v)) for v in column],
                dtype=object,
            )
    buffer = io.StringIO()
    pd.DataFrame(table).to_csv(buffer, header=False, index=False, lineterminator="\n")
    return buffer.getvalue()


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file private (0600); give it the permissions a plain open() would.
        os.chmod(temporary, 0o666 & ~_current_umask())
        with os.fdopen(handle, "w", encoding="utf-8", newline="") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
