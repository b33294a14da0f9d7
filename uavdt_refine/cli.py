"""The ``uavdt-refine`` command: synthesise, check, scan, review and export UAVDT annotations."""

from __future__ import annotations

from pathlib import Path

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


@app.command()
def check(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
) -> None:
    """Validate a dataset root: layout, every GT and detection file's format, and data problems
    (duplicate (frame, id) pairs, zero-size boxes, boxes mostly outside the 1024x540 frame).

    Exit code 2 on a malformed file (the message names file, line and value); data problems are
    listed but do not fail the check.
    """
    with exit_on_input_error():
        from uavdt_refine.formats import GT_KINDS, find_data_problems, read_detections, read_gt
        from uavdt_refine.layout import open_dataset, validate_dataset

        dataset = open_dataset(root)
        typer.echo(f"dataset root: {dataset.root}")
        typer.echo(f"ground truth: {dataset.gt_dir} ({len(dataset.sequences)} sequences)")
        detection_sets = ", ".join(sorted(dataset.detections_dirs)) or "none"
        typer.echo(f"detections: {detection_sets}")
        problems = validate_dataset(dataset)
        data_problems = 0
        for sequence in dataset.sequences:
            for kind in GT_KINDS:
                path = dataset.gt_path(sequence, kind)
                if not path.is_file():
                    continue
                table = read_gt(path, kind)
                if kind != "ignore":
                    found = find_data_problems(table, path)
                    data_problems += len(found)
                    for row in found.head(20).itertuples():
                        typer.echo(f"data problem: {row.file}:{row.line}: {row.problem} ({row.value})")
                    if len(found) > 20:
                        typer.echo(f"data problem: {path}: {len(found) - 20} more")
            for folder in dataset.detections_dirs.values():
                if (folder / f"{sequence}.txt").is_file():
                    read_detections(folder / f"{sequence}.txt")
        without_images = [s for s in dataset.sequences if not dataset.has_images(s)]
        if without_images:
            from uavdt_refine.layout import UNAVAILABLE_WITHOUT_IMAGES

            typer.echo(f"no images for {len(without_images)} of {len(dataset.sequences)} sequences; "
                       f"unavailable there: {'; '.join(UNAVAILABLE_WITHOUT_IMAGES)}")
        for problem in problems:
            typer.echo(f"layout: {problem}")
        typer.echo(f"all files well-formed; {len(problems)} layout and {data_problems} data problems")


@manifest_app.command("verify")
def manifest_verify(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
    manifest: Path | None = typer.Option(
        None, help="Manifest JSON to check against (default: the shipped data_manifests/uavdt.json)."),
) -> None:
    """Check a UAVDT copy against the manifest: report missing, extra and altered GT files (by
    sha256, with box and track counts) and frame counts where images exist. Exit code 1 if
    anything differs."""
    with exit_on_input_error():
        from uavdt_refine.layout import open_dataset
        from uavdt_refine.manifest import DEFAULT_MANIFEST, load_manifest, verify_dataset

        dataset = open_dataset(root)
        report = verify_dataset(dataset, load_manifest(manifest or DEFAULT_MANIFEST))
        for line in report.lines():
            typer.echo(line)
        if not report.ok:
            typer.echo(f"FAILED: {len(report.missing)} missing, {len(report.extra)} extra, "
                       f"{len(report.altered)} altered files, {len(report.frame_counts)} frame-count "
                       f"mismatches ({report.checked_files} files checked)")
            raise typer.Exit(1)
        typer.echo(f"OK: {report.checked_files} files match the manifest")


# --- synth and demo (issue 2) ---


# --- scan (issue 5) ---


# --- review (issue 6) ---


# --- export and diff (issue 7) ---


if __name__ == "__main__":
    app()
