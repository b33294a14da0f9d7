"""The ``uavdt-refine`` command: synthesise, check, scan, review and export UAVDT annotations."""

from __future__ import annotations

from pathlib import Path

import typer

from sftrack.cli import exit_on_input_error

app = typer.Typer(
    help="Find and fix annotation errors in UAVDT multi-object-tracking ground truth.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="markdown",
)
manifest_app = typer.Typer(
    help="Check a UAVDT copy against the shipped manifest.", no_args_is_help=True
)
app.add_typer(manifest_app, name="manifest")
journal_app = typer.Typer(
    help="Work on a review journal without the browser.", no_args_is_help=True
)
app.add_typer(journal_app, name="journal")


# --- check and manifest (issue 2) ---


@app.command()
def check(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
) -> None:
    """Validate a dataset root: layout, every GT and detection file's format, and data problems
    (duplicate (frame, id) pairs, zero-size boxes, boxes mostly outside the 1024x540 frame),
    and list the stretches where two GT tracks of SEQ_gt.txt annotate one object (the scan's
    duplicate rule, without detections to say which track is the double). Per sequence, count
    the SEQ_gt_whole.txt boxes that SEQ_gt.txt leaves out: in view (more than 1 px from every
    image edge and outside the ignore regions: what the scan flags as `excluded`), at the
    border, in ignore regions, and in all.

    Exit code 2 on a malformed file (the message names file, line and value); data problems are
    listed but do not fail the check.
    """
    with exit_on_input_error():
        from uavdt_refine.formats import GT_KINDS, find_data_problems, read_detections, read_gt
        from uavdt_refine.layout import open_dataset, validate_dataset
        from uavdt_refine.rules.duplicates import doubled_stretches
        from uavdt_refine.rules.excluded import excluded_counts

        dataset = open_dataset(root)
        typer.echo(f"dataset root: {dataset.root}")
        typer.echo(f"ground truth: {dataset.gt_dir} ({len(dataset.sequences)} sequences)")
        detection_sets = ", ".join(sorted(dataset.detections_dirs)) or "none"
        typer.echo(f"detections: {detection_sets}")
        problems = validate_dataset(dataset)
        data_problems = doubled_count = doubled_boxes = 0
        excluded_totals = dict.fromkeys(("in_view", "at_border", "in_ignore", "total"), 0)
        for sequence in dataset.sequences:
            tables = {}
            for kind in GT_KINDS:
                path = dataset.gt_path(sequence, kind)
                if not path.is_file():
                    continue
                table = tables[kind] = read_gt(path, kind)
                if kind != "ignore":
                    found = find_data_problems(table, path)
                    data_problems += len(found)
                    for row in found.head(20).itertuples():
                        typer.echo(
                            f"data problem: {row.file}:{row.line}: {row.problem} ({row.value})"
                        )
                    if len(found) > 20:
                        typer.echo(f"data problem: {path}: {len(found) - 20} more")
                if kind == "gt":
                    doubled = doubled_stretches(table)
                    doubled_boxes += int(doubled["boxes"].sum())
                    doubled_count += len(doubled)
                    for row in doubled.itertuples():
                        typer.echo(f"annotated twice: {path}:{row.line}: id {row.id} frames "
                                   f"{row.first}-{row.last} ({row.boxes} boxes) on the object "
                                   f"of id {row.twin_id} (mean IoU {row.mean_iou:.2f})")
            if "gt" in tables and "whole" in tables:
                counts = excluded_counts(tables["gt"], tables["whole"], tables.get("ignore"))
                for name, value in counts.items():
                    excluded_totals[name] += value
                if counts["total"]:
                    typer.echo(f"excluded from {sequence}_gt.txt: {counts['in_view']} in view, "
                               f"{counts['at_border']} out of view at the border, "
                               f"{counts['in_ignore']} in ignore regions, {counts['total']} in "
                               f"all (boxes of {sequence}_gt_whole.txt)")
            for folder in dataset.detections_dirs.values():
                if (folder / f"{sequence}.txt").is_file():
                    read_detections(folder / f"{sequence}.txt")
        without_images = [s for s in dataset.sequences if not dataset.has_images(s)]
        if without_images:
            from uavdt_refine.layout import UNAVAILABLE_WITHOUT_IMAGES

            typer.echo(f"no images for {len(without_images)} of {len(dataset.sequences)} "
                       "sequences; "
                       f"unavailable there: {'; '.join(UNAVAILABLE_WITHOUT_IMAGES)}")
        for problem in problems:
            typer.echo(f"layout: {problem}")
        typer.echo(
            f"all files well-formed; {len(problems)} layout and {data_problems} data problems; "
            f"{doubled_count} stretches ({doubled_boxes} boxes) of one object annotated twice; "
            f"{excluded_totals['total']} whole-file boxes left out of SEQ_gt.txt, "
            f"{excluded_totals['in_view']} of them in view"
        )


@manifest_app.command("verify")
def manifest_verify(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
    manifest: Path | None = typer.Option(
        None,
        help="Manifest JSON to check against (default: the shipped data_manifests/uavdt.json).",
    ),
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
                       f"{len(report.altered)} altered files, "
                       f"{len(report.frame_counts)} frame-count "
                       f"mismatches ({report.checked_files} files checked)")
            raise typer.Exit(1)
        typer.echo(f"OK: {report.checked_files} files match the manifest")


# --- synth and demo (issue 2) ---


@app.command()
def synth(
    out: Path = typer.Argument(..., help="Folder to create (must not exist or be empty). It "
                               "appears only when complete."),
    sequences: int = typer.Option(2, "--sequences", "-n", min=1, help="Number of synthetic "
                                  "sequences (named S0101, S0102, ...)."),
    frames: int = typer.Option(150, "--frames", "-f", min=2, help="Frames per sequence."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same options and seed give "
                             "the same bytes."),
    fast_fraction: float = typer.Option(0.5, "--fast-fraction", min=0.0, max=1.0, help="Share "
                                        "of sequences with a fast camera (quick pans, strong "
                                        "rotation and zoom, more shake), spread evenly."),
    images: bool = typer.Option(True, "--images/--no-images", help="Render the JPEG frames "
                                "(--no-images: GT, detections and truth only, much faster)."),
    jpeg_quality: int = typer.Option(90, "--jpeg-quality", min=1, max=100, help="JPEG quality "
                                     "of the rendered frames."),
    from_gt: Path | None = typer.Option(None, "--from-gt", help="Semi-real mode: take this "
                                        "real UAVDT GT folder as the truth instead of "
                                        "simulating a world (no images; --sequences, --frames "
                                        "and --fast-fraction are then ignored)."),
    split: str = typer.Option("all", "--split", help="With --from-gt: use the UAVDT 'train' "
                              "or 'test' sequences, or 'all' sequences found in the folder."),
    family: str = typer.Option("default", "--family", help="With --from-gt: the detector and "
                               "annotation family (default, fixed-sources, skipped-parked, "
                               "tiny-noisy, confident-small, loose-boxes, low-scores, "
                               "camera-blur; see uavdt_refine.synth.families)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only the output folder."),
) -> None:
    """Write a dataset in the UAVDT layout with known, injected annotation errors.

    Without --from-gt: rendered 1024x540 frames of a simulated aerial traffic scene, published
    GT with injected errors (missing boxes and tracks, early starts, late ends, spurious tracks,
    gaps, drifting boxes), simulated detections in RES_DET/det_synth/, attributes in M_attr/,
    and OUT/truth/ (clean GT, injected.csv, camera_motion.csv, detection_sources.csv,
    README.txt). With --from-gt: the same from real ground truth, without images; --family
    picks a detector and annotation family other than the default one (false sources that
    start and stop in mid-image, skipped still-standing tracks, a detector weak on tiny
    objects with double boxes on big vehicles, a detector boxing in another convention).
    """
    with exit_on_input_error():
        from uavdt_refine.synth import build_semireal, synthesize_dataset

        progress = None if quiet else (lambda message: typer.echo(message, err=True))
        if from_gt is None:
            if split != "all":
                raise ValueError("--split only applies with --from-gt")
            if family != "default":
                raise ValueError("--family only applies with --from-gt")
            path = synthesize_dataset(out, sequences=sequences, frames=frames, seed=seed,
                                      fast_fraction=fast_fraction, images=images,
                                      jpeg_quality=jpeg_quality, progress=progress)
        else:
            from uavdt_refine.synth import semireal_selection

            names, frame_counts = semireal_selection(from_gt, split)
            path = build_semireal(from_gt, out, names, seed, frame_counts=frame_counts,
                                  progress=progress, family=family)
        typer.echo(str(path))


@app.command()
def demo(
    out: Path = typer.Argument(Path("demo-output"), help="Folder for every output: new, empty, "
                               "or an earlier demo's output (replaced)."),
    sequences: int = typer.Option(2, "--sequences", "-n", min=1, help="Synthetic sequences."),
    frames: int = typer.Option(150, "--frames", "-f", min=10, help="Frames per sequence."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the synthetic data."),
    auto_accept: float = typer.Option(0.5, "--auto-accept", min=0.0, max=1.0, help="Flags "
                                      "scored at or above this are accepted for the export."),
    jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Worker processes for the scan."),
) -> None:
    """Run the whole workflow on built-in demo data: synthesise a small UAVDT-layout dataset
    with known annotation errors, scan it with SFTrack, write the report, export the refined GT
    with high-scoring flags auto-accepted, and diff it against the published GT and the truth.
    Prints where each output is and how to open the review app."""
    with exit_on_input_error():
        from uavdt_refine.demo import PLACEMENT_IOU, run_demo

        result = run_demo(out, sequences=sequences, frames=frames, seed=seed,
                          auto_accept=auto_accept, jobs=jobs, say=typer.echo)
        boxes = result.summary["counts"]["boxes"]
        counts = ", ".join(f"{n} {kind}" for kind, n in boxes.items() if n) or "no flags"
        typer.echo("")
        typer.echo(f"dataset (UAVDT layout):  {result.dataset}")
        typer.echo(f"  injected errors:       {result.dataset / 'truth' / 'injected.csv'}")
        typer.echo(f"flags:                   {result.scan / 'flags.parquet'} "
                   f"(also flags.csv): {counts} boxes")
        typer.echo(f"report (open in a browser): {result.scan / 'report.html'}")
        typer.echo(f"journal:                 {result.journal}")
        typer.echo(f"refined GT:              {result.refined / 'GT'}")
        typer.echo(f"  provenance and diff:   {result.refined / 'PROVENANCE.json'}, "
                   f"{result.refined / 'diff.md'}")
        typer.echo("")
        typer.echo("published GT -> refined GT:")
        typer.echo(result.diff_vs_published)
        before, after = result.errors_before, result.errors_after
        typer.echo(f"against the synthetic truth: {before['missing']} boxes missing, "
                   f"{before['extra']} extra and {before['misplaced']} misplaced (IoU < "
                   f"{PLACEMENT_IOU} with the true box: drifted) before the refinement; "
                   f"{after['missing']} missing, {after['extra']} extra and "
                   f"{after['misplaced']} misplaced after it")
        if after["inexact"]:
            typer.echo(f"  and {after['inexact']} boxes within IoU {PLACEMENT_IOU} of the truth "
                       f"but not identical to it (added or corrected boxes drawn where the "
                       f"tracker saw the object; median IoU {after['inexact_median_iou']:.2f}; "
                       f"{before['inexact']} before)")
        typer.echo("")
        typer.echo("review the flags in a browser:")
        typer.echo(f"  uavdt-refine review {result.dataset} --flags {result.scan / 'flags.parquet'}"
                   f" --journal {result.journal}")


# --- scan (issue 5) ---


@app.command()
def scan(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for flags.parquet, flags.csv, "
                             "proposals.parquet, summary.json and report.html (created if "
                             "needed)."),
    detections: str | None = typer.Option(
        None, "--detections", help="Folder with one SEQ.txt per sequence (UAVDT RES_DET or "
        "MOTChallenge det rows), or the NAME of the root's RES_DET/det_NAME folder. Default: the "
        "root's only detection set."),
    sequences: str | None = typer.Option(
        None, "--sequences", help="Comma-separated sequences to scan, e.g. M0101,M0203 "
        "(default: all with ground truth)."),
    no_images: bool = typer.Option(
        False, "--no-images", help="Track on detections only (motion cues), even where frames "
        "exist: much faster, no appearance or camera-motion cues, no report thumbnails."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Sequences scanned in parallel "
                             "(worker processes; memory grows with one sequence per worker)."),
    config: Path | None = typer.Option(
        None, "--config", help="TOML or JSON file with proposals, rules and scan sections (tables) "
        "overriding the default settings (see uavdt_refine/scan.py)."),
    gt: str | None = typer.Option(
        None, "--gt", help="Ground truth to check: 'gt' (SEQ_gt.txt, the evaluation boxes; the "
        "default) or 'whole' (SEQ_gt_whole.txt). Overrides the config file's scan.gt_kind."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress output."),
) -> None:
    """Find where the ground truth disagrees with the tracker and detections: missing boxes and
    tracks, gaps, track ends with no support (out_of_span), unsupported (spurious) tracks, GT
    boxes that annotate an object another GT track already annotates there (duplicate), GT
    boxes that drift off the object the tracker follows (drift) and, checking SEQ_gt.txt,
    SEQ_gt_whole.txt boxes it leaves out although they lie in the image (excluded; scored by
    how the detector sees them next to the annotated tracks; off with `[scan] excluded = false`).

    Writes OUT/flags.parquet and flags.csv (one row per flagged box, scored 0..1), proposals,
    summary.json and a self-contained report.html. Exit code 1 if some sequence failed (the
    others are still written), 2 on bad input.
    """
    with exit_on_input_error():
        import dataclasses

        from uavdt_refine.scan import ScanConfig, load_config, run_scan

        settings = load_config(config) if config is not None else ScanConfig()
        if gt is not None and gt != settings.gt_kind:
            settings = dataclasses.replace(settings, gt_kind=gt)
        selected = [s.strip() for s in sequences.split(",") if s.strip()] if sequences else None
        summary = run_scan(root, out, detections=detections, sequences=selected,
                           use_images=not no_images, jobs=jobs, config=settings,
                           progress=not quiet)
        counts = ", ".join(f"{n} {k}" for k, n in summary["counts"]["boxes"].items() if n)
        typer.echo(f"{len(summary['per_sequence'])} sequences scanned in "
                   f"{summary['seconds']:.1f} s: {counts or 'no flags'} -> "
                   f"{Path(out) / 'flags.parquet'}")
        if summary["failed"]:
            for sequence, error in summary["failed"].items():
                typer.echo(f"error: {sequence}: {error.splitlines()[0]}", err=True)
            raise typer.Exit(1)


# --- review (issue 6) ---


# RankConfig.min_groups, for `review` and `rank` (the summary line of `rank` prints it)
MIN_GROUPS_OPTION = typer.Option(5, "--min-groups", min=1, help="A kind's undecided flags are "
                                 "re-scored once this many of its groups (of a group longer "
                                 "than 30 flags, runs of 30) are decided (fewer: they keep the "
                                 "scan's score).")


@app.command()
def review(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (frames are optional: "
                                "without them the boxes are drawn on a blank canvas)."),
    flags: Path = typer.Option(..., "--flags", help="The scan's flags.parquet (or flags.csv); a "
                               "proposals.parquet next to it is drawn too."),
    journal: Path = typer.Option(..., "--journal", help="Review journal (SQLite) to create or "
                                 "resume; must be outside the dataset. A journal made for other "
                                 "flags or another GT is refused."),
    reviewer: str | None = typer.Option(None, "--reviewer", help="Name recorded with each "
                                        "decision (default: the login name)."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on. Anything but "
                             "a loopback address needs --allow-remote."),
    port: int = typer.Option(8080, "--port", help="Port to listen on; if taken, the next free "
                             "one is used and printed."),
    allow_remote: bool = typer.Option(False, "--allow-remote", help="Allow a non-loopback "
                                      "--host. The app has no login: anyone who reaches it can "
                                      "see the data and write decisions."),
    display_width: int = typer.Option(512, "--display-width", help="Width the whole frame is "
                                      "sent and shown at, next to the magnified flag view "
                                      "(smaller: faster on slow links)."),
    jpeg_quality: int = typer.Option(80, "--jpeg-quality", help="JPEG quality of the frames and "
                                     "crops sent to the browser, 1-100."),
    rerank_every: int = typer.Option(25, "--rerank-every", min=0, help="Re-rank the undecided "
                                     "queue from the decisions after every N of them, in the "
                                     "background (0: only with the Re-rank button or Q)."),
    min_groups: int = MIN_GROUPS_OPTION,
) -> None:
    """Review the scan's flags in a browser: accept, reject or edit each, add, delete or re-id GT
    boxes, with every decision committed to a crash-safe journal (resumable, shareable by several
    tabs and reviewers). The source dataset is never written; export applies the journal."""
    with exit_on_input_error():
        from uavdt_refine.ranking import RankConfig
        from uavdt_refine.review import (
            FrameConfig,
            ReviewConfig,
            open_review,
            print_start,
            serve_forever,
        )
        from uavdt_refine.review.app import default_reviewer

        config = ReviewConfig(host=host, port=port, allow_remote=allow_remote,
                              reviewer=reviewer or default_reviewer(),
                              rerank_every=rerank_every, rank=RankConfig(min_groups=min_groups),
                              frames=FrameConfig(display_width=display_width,
                                                 jpeg_quality=jpeg_quality))
        server = open_review(root, flags, journal, config).start()
        print_start(server, typer.echo)
    serve_forever(server)


# --- batch review and re-ranking (issue 24) ---


@journal_app.command("import")
def journal_import(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
    flags: Path = typer.Option(..., "--flags", help="The scan's flags.parquet (or flags.csv) "
                               "the decisions are about."),
    journal: Path = typer.Option(..., "--journal", help="Review journal (SQLite) to add to, "
                                 "created if absent, bound to the flags and the GT as the "
                                 "review app binds it; must be outside the dataset."),
    decisions: Path = typer.Option(..., "--decisions", help="CSV file with the header "
                                   "flag_id,action,reviewer[,note]; action is accept or "
                                   "reject."),
) -> None:
    """Record decisions made elsewhere, or in batch, in a review journal: every row is checked
    first (a flag of the flags file, a known action, a reviewer name; the journal made for
    these flags and this GT), then all rows are recorded in one transaction, as if made in
    the app. A bad row is an error naming its line and value, exit code 2, nothing written."""
    with exit_on_input_error():
        from uavdt_refine.batch import import_decisions

        result = import_decisions(root, flags, journal, decisions)
        notes = f" and {result.notes} notes" if result.notes else ""
        typer.echo(f"recorded {result.decisions} decisions{notes} in "
                   f"{'a new journal ' if result.created else ''}{result.journal}")


@app.command()
def rank(
    root: Path = typer.Argument(..., help="Dataset root in the UAVDT layout (or a GT folder)."),
    flags: Path = typer.Option(..., "--flags", help="The scan's flags.parquet (or flags.csv) "
                               "the journal was made for."),
    journal: Path = typer.Option(..., "--journal", help="Review journal (SQLite) whose "
                                 "decisions are the labels; it is only read."),
    out: Path = typer.Option(..., "--out", help="RANKED.parquet to write (atomically): the "
                             "flags' columns with the new score, and prior_score, the scan's."),
    min_groups: int = MIN_GROUPS_OPTION,
    detections: str = typer.Option(None, "--detections", help="Detections to measure each "
                                   "flag's support with: a folder of SEQ.txt files or the NAME "
                                   "of RES_DET/det_NAME (default: the root's only set; a root "
                                   "without detections: the detector's features are left "
                                   "out)."),
    jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Sequences measured in parallel "
                             "(worker processes)."),
    images: bool = typer.Option(False, "--images", help="Also measure what the root's frames "
                                "show of the flags tied to a GT track (the scan's image cues; "
                                "each frame a flag asks for is decoded once)."),
) -> None:
    """Re-rank the flags from the reviewer's decisions: accepted, edited and group-accepted
    flags count as real errors, rejected ones as not (the latest decision per flag, undo
    applied); the scan's score is refitted with them, on the flags' evidence and what the
    dataset's GT and detections say about each flag, and every undecided flag rescored. Decided
    flags and kinds without any decision keep the scan's score. The same journal and flags give
    the same bytes. A short summary goes to stderr: labels per kind, how far the top of the
    undecided queue moved, the model's version."""
    with exit_on_input_error():
        from uavdt_refine.batch import format_rank_summary, rank_from_journal
        from uavdt_refine.ranking import RankConfig

        config = RankConfig(min_groups=min_groups)
        ranking = rank_from_journal(root, flags, journal, out, config, detections, jobs,
                                    images)
        typer.echo(format_rank_summary(ranking.summary, config), err=True)
        typer.echo(f"{len(ranking.table)} flags ranked -> {out}", err=True)


# --- export and diff (issue 7) ---


@app.command()
def export(
    root: Path = typer.Argument(..., help="Source dataset root in the UAVDT layout (or its GT "
                                "folder). It is only read, never written."),
    journal: Path = typer.Option(..., "--journal", help="Review journal (SQLite file written by "
                                 "'uavdt-refine review'). It names the flags file it was made "
                                 "for; with --flags it is created if it does not exist."),
    out: Path = typer.Option(..., "--out", help="Folder to create: OUT/GT/SEQ_gt*.txt for every "
                             "sequence, PROVENANCE.json, diff.json and diff.md. Must lie outside "
                             "ROOT."),
    flags: Path | None = typer.Option(None, "--flags", help="Flags file (flags.parquet or "
                                      "flags.csv from 'uavdt-refine scan'). Needed to create a "
                                      "journal for batch mode; otherwise overrides where the "
                                      "journal's flags file is (its checksum must still match)."),
    auto_accept: float | None = typer.Option(None, "--auto-accept", min=0.0, max=1.0,
                                             help="Before exporting, accept every flag with score "
                                             ">= SCORE (0..1) that has no decision yet; recorded "
                                             "in the journal as reviewer 'auto-accept', so the "
                                             "batch can be reviewed or undone later."),
    force: bool = typer.Option(False, "--force", help="Replace OUT if it exists (only an empty "
                               "folder or an earlier export holding PROVENANCE.json)."),
) -> None:
    """Write the Refined UAVDT files: apply the journal's effective decisions (accepted flags,
    edits, added / deleted / modified boxes) to ROOT's ground truth.

    Sequences without decisions are copied byte for byte. The export is built in a hidden sibling
    folder and renamed into place, so an interrupted export leaves no half-written OUT.
    """
    with exit_on_input_error():
        from uavdt_refine.diff import format_diff_text
        from uavdt_refine.export import (
            DIFF_JSON_FILE,
            DIFF_MARKDOWN_FILE,
            PROVENANCE_FILE,
            export_from_journal,
        )

        result = export_from_journal(root, journal, out, flags_path=flags,
                                     auto_accept_score=auto_accept, force=force)
        auto = result.provenance.get("auto_accept")
        if auto:
            typer.echo(f"auto-accepted {auto['decisions_recorded']:,} flags with score >= "
                       f"{auto['min_score']:g} (journaled as reviewer 'auto-accept')")
        skipped = result.provenance["decisions_skipped"]
        typer.echo(f"applied {result.provenance['decisions_applied']:,} decisions to "
                   f"{len(result.changed_sequences)} sequences"
                   + (f"; skipped {skipped:,} (reasons in {PROVENANCE_FILE})" if skipped else ""))
        typer.echo(format_diff_text(result.diff), nl=False)
        typer.echo(f"refined ground truth: {result.out_dir / 'GT'}")
        for name in (PROVENANCE_FILE, DIFF_JSON_FILE, DIFF_MARKDOWN_FILE):
            typer.echo(f"{name}: {result.out_dir / name}")


@app.command()
def diff(
    original: Path = typer.Argument(..., help="Original GT folder (or a dataset root / a folder "
                                    "holding GT/)."),
    refined: Path = typer.Argument(..., help="Refined GT folder (or an export's OUT folder)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON for scripts (keys "
                                 "boxes_before, boxes_after, boxes_added, boxes_removed, "
                                 "boxes_moved, tracks_before, tracks_after, frames_touched, "
                                 "sequences_changed, per_sequence)."),
    kind: str = typer.Option("gt", "--kind", help="Which files to compare: 'gt' (SEQ_gt.txt, the "
                             "evaluation boxes; default) or 'whole' (SEQ_gt_whole.txt, all "
                             "boxes)."),
    iou_threshold: float = typer.Option(0.5, "--iou", min=0.0, max=1.0,
                                        help="Minimum IoU for two boxes of a frame to count as "
                                        "the same object (moved rather than removed + added)."),
) -> None:
    """Statistics of what a refinement changed: boxes before / after / added / removed / moved,
    tracks, frames touched, per sequence and in total.

    Boxes are matched per frame (identical boxes first, then Hungarian on IoU), never by id, since
    refinements renumber track ids. A box moved further than --iou still counts as moved when it
    stays in its track (tracks put in correspondence by their matched boxes).
    """
    with exit_on_input_error():
        from uavdt_refine.diff import diff_gt_dirs, format_diff_text

        result = diff_gt_dirs(original, refined, kind=kind, iou_threshold=iou_threshold)
        typer.echo(result.to_json() if as_json else format_diff_text(result), nl=False)


if __name__ == "__main__":
    app()
