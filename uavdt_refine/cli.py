"""The ``uavdt-refine`` command: synthesise, check, scan, review and export UAVDT annotations."""

from __future__ import annotations

import typer

from sftrack.cli import exit_on_input_error

app = typer.Typer(
    help="Find and fix annotation errors in UAVDT multi-object-tracking ground truth.",
    no_args_is_help=True,
    add_completion=False,
)
manifest_app = typer.Typer(help="Check a UAVDT copy against the shipped manifest.", no_args_is_help=True)
app.add_typer(manifest_app, name="manifest")


# --- check and manifest (issue 2) ---


# --- synth and demo (issue 2) ---


# --- scan (issue 5) ---


# --- review (issue 6) ---


# --- export and diff (issue 7) ---


if __name__ == "__main__":
    app()
