"""The ``sftrack`` command: track detections, evaluate results."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

import typer

from sftrack.io import InputError

app = typer.Typer(
    help="SFTrack multi-object tracker for small, fast objects seen from UAVs, and MOT metrics.",
    no_args_is_help=True,
    add_completion=False,
)


@contextlib.contextmanager
def exit_on_input_error() -> Iterator[None]:
    """Turn bad-input errors into one clear line on stderr and exit code 2."""
    try:
        yield
    except (InputError, ValueError, FileNotFoundError) as error:
        typer.echo(f"error: {error}", err=True)
        sys.exit(2)


# --- track (issue 3) ---


# --- eval (issue 4) ---


if __name__ == "__main__":
    app()
