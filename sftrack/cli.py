"""The ``sftrack`` command: track detections, evaluate results."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from sftrack.io import InputError

app = typer.Typer(
    help="SFTrack multi-object tracker for small, fast objects seen from UAVs, and MOT metrics.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode="markdown",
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


@app.callback()
def _main() -> None:
    """SFTrack multi-object tracker for small, fast objects seen from UAVs, and MOT metrics."""
    # A callback keeps `sftrack track ...` a subcommand even while it is the only command
    # (typer otherwise collapses a one-command app into the command itself).


@app.command("track")
def track(
    detections: Annotated[Path, typer.Option(
        "--detections", "-d", exists=True, dir_okay=False,
        help="Detections file: frame, -1, left, top, width, height, score[, class] per line "
             "(MOTChallenge det.txt or a UAVDT RES_DET file).")],
    out: Annotated[Path, typer.Option(
        "--out", "-o", dir_okay=False,
        help="Where to write the MOTChallenge results (frame, id, left, top, width, height, "
             "score, class, -1, -1); written atomically.")],
    images: Annotated[Path | None, typer.Option(
        "--images", file_okay=False, exists=True,
        help="Folder of the sequence's frames. Enables appearance cues and camera-motion "
             "compensation; without it the tracker runs motion-only.")] = None,
    image_pattern: Annotated[str, typer.Option(
        "--image-pattern",
        help="File name of frame N inside --images, as a Python format string such as "
             "'img{frame:06d}.jpg'; 'auto' tries img000001.jpg then 000001.jpg (and .png)."
    )] = "auto",
    preset: Annotated[str, typer.Option(
        "--preset",
        help="Ablation row: bytetrack, bytetrack-appearance, botsort, uav-mc, uav-mc-lowinit or "
             "sftrack (every switch on).")] = "sftrack",
    config: Annotated[list[str] | None, typer.Option(
        "--config",
        help="Override a setting of the preset, KEY=VALUE (e.g. high_threshold=0.6, "
             "camera.downscale=2), or a JSON file of such keys; repeatable, applied in order."
    )] = None,
    frame_rate: Annotated[float, typer.Option(
        "--frame-rate",
        help="Frames per second of the video; scales the 30-frame lost-track buffer.")] = 30.0,
    reid_model: Annotated[Path | None, typer.Option(
        "--reid-model", exists=True, dir_okay=False,
        help="ONNX Re-ID model for the appearance embedding (needs onnxruntime) instead of the "
             "hand-crafted colour-gradient descriptor.")] = None,
    online: Annotated[bool, typer.Option(
        "--online",
        help="Report tracks only from the frame they are confirmed (strictly online output); "
             "by default confirmed tracks are also reported on the frames that led to them."
    )] = False,
    quiet: Annotated[bool, typer.Option(
        "--quiet", "-q", help="No progress bar or speed line.")] = False,
) -> None:
    """Track detections with SFTrack (or an ablation row of it); write MOTChallenge results."""
    with exit_on_input_error():
        import json
        import time

        from sftrack.appearance import OnnxEmbedder
        from sftrack.results import read_detection_file, write_results
        from sftrack.tracker import config_with_overrides, preset_config, track_detections

        settings = preset_config(preset)
        for item in config or []:
            if "=" in item:
                key, _, value = item.partition("=")
                settings = config_with_overrides(settings, {key.strip(): value})
            else:
                try:
                    overrides = json.loads(Path(item).read_text(encoding="utf-8"))
                except (OSError, json.JSONDecodeError) as error:
                    raise ValueError(f"--config {item}: not KEY=VALUE and not a readable JSON "
                                     f"file ({error})") from None
                if not isinstance(overrides, dict):
                    raise ValueError(f"--config {item}: the JSON file must hold an object")
                settings = config_with_overrides(settings, _flatten(overrides))
        table = read_detection_file(detections)
        embedder = OnnxEmbedder(reid_model) if reid_model is not None else None
        load = _frame_loader(images, image_pattern) if images is not None else None
        last = int(table["frame"].max()) if len(table) else 0
        if load is not None:
            last = max(last, load.last_frame)
        started = time.perf_counter()
        with typer.progressbar(length=last, label="tracking", file=sys.stderr,
                               hidden=quiet) as bar:
            result = track_detections(
                table, settings, frame_rate=frame_rate, images=load, progress=bar.update,
                embedder=embedder, last_frame=last, report_from_first_frame=not online)
        elapsed = time.perf_counter() - started
        write_results(result, out)
        if not quiet:
            mode = "with images" if load is not None else "motion-only (no images)"
            typer.echo(f"{last} frames, {result['track_id'].nunique()} tracks, "
                       f"{last / max(elapsed, 1e-9):.0f} frames/s ({mode}, preset {preset}) "
                       f"-> {out}", err=True)
            if load is not None and load.missing:
                typer.echo(f"warning: {load.missing} frame image(s) missing; those frames were "
                           "tracked motion-only", err=True)


def _flatten(mapping: dict, prefix: str = "") -> dict[str, object]:
    flat: dict[str, object] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


class _FrameLoader:
    """Frame number -> BGR image from a folder (None when the file is missing)."""

    def __init__(self, folder: Path, pattern: str):
        import re

        self.folder = folder
        self.pattern = pattern
        self.missing = 0
        numbers = []
        for path in folder.iterdir():
            match = re.search(r"(\d+)\.(jpg|jpeg|png)$", path.name, re.IGNORECASE)
            if match:
                numbers.append(int(match.group(1)))
        self.last_frame = max(numbers, default=0)

    def __call__(self, frame: int):
        import cv2

        image = cv2.imread(str(self.folder / self.pattern.format(frame=frame)), cv2.IMREAD_COLOR)
        if image is None:
            self.missing += 1
        return image


def _frame_loader(folder: Path, pattern: str) -> _FrameLoader:
    if pattern == "auto":
        for candidate in ("img{frame:06d}.jpg", "{frame:06d}.jpg", "img{frame:06d}.png",
                          "{frame:06d}.png"):
            if (folder / candidate.format(frame=1)).exists():
                pattern = candidate
                break
        else:
            raise ValueError(f"{folder}: no img000001.jpg or 000001.jpg (or .png) here; pass "
                             "--image-pattern")
    try:
        pattern.format(frame=1)
    except (KeyError, IndexError, ValueError) as error:
        raise ValueError(f"--image-pattern {pattern!r} is not a format string with {{frame}} "
                         f"({error})") from None
    return _FrameLoader(folder, pattern)


# --- eval (issue 4) ---

#: Class numbers of the vehicle categories (UAVDT / VisDrone-vehicle numbering).
_CATEGORIES = {"car": 1, "truck": 2, "bus": 3}


@app.command("eval")
def evaluate_command(
    gt: Annotated[Path, typer.Option(
        "--gt", help="Ground truth: one MOTChallenge-style file (frame, id, left, top, width, "
        "height, ...; e.g. UAVDT SEQ_gt.txt) or a folder of SEQ_gt.txt files.")],
    results: Annotated[Path, typer.Option(
        "--results", help="Tracking results: one MOTChallenge file (frame, id, left, top, width, "
        "height, score, class, -1, -1) or a folder holding SEQ.txt or SEQ_gt.txt per GT "
        "sequence.")],
    ignore: Annotated[str, typer.Option(
        "--ignore", help="Ignore regions: 'auto' uses SEQ_gt_ignore.txt next to each GT file if "
        "present; 'none' disables them; or a file (single sequence) or folder of "
        "SEQ_gt_ignore.txt. Unmatched predictions at least half inside a region are dropped.")]
    = "auto",
    output_format: Annotated[str, typer.Option(
        "--format", help="table: the paper's columns (MOTA, IDF1, IDs, FP, FN, MT, ML, HOTA) per "
        "sequence and combined; json or csv: every metric.")] = "table",
    iou: Annotated[float, typer.Option(
        "--iou", help="IoU a predicted box needs with a GT box to match it (CLEAR MOT and "
        "IDF1).", min=0.0, max=1.0)] = 0.5,
    category: Annotated[str, typer.Option(
        "--category", help="Score one class only: car, truck, bus (or its class number); 'all' "
        "scores every box. GT classes come from SEQ_gt_whole.txt beside SEQ_gt.txt.")] = "all",
    hota: Annotated[bool, typer.Option(
        "--hota/--no-hota", help="Also compute HOTA, DetA and AssA (TrackEval definition).")]
    = True,
    output: Annotated[Path | None, typer.Option(
        "--output", help="Write the report to this file (atomically) instead of stdout.")]
    = None,
) -> None:
    """Score tracking results against ground truth: CLEAR MOT, IDF1, MT/ML and HOTA."""
    with exit_on_input_error():
        from sftrack.eval_files import FORMATS, iter_sequences, pair_sequences, render_results
        from sftrack.io import atomic_write_text
        from sftrack.metrics import EvalConfig, evaluate

        if output_format not in FORMATS:
            raise ValueError(f"--format must be one of {', '.join(FORMATS)}, got {output_format!r}")
        class_number = _category_number(category)
        pairs = pair_sequences(gt, results, ignore)
        table = evaluate(iter_sequences(pairs, need_category=class_number is not None),
                         iou_threshold=iou, category=class_number,
                         config=EvalConfig(hota=hota))
        settings = {"gt": str(gt), "results": str(results), "ignore": ignore, "iou": iou,
                    "category": category, "hota": hota}
        text = render_results(table, output_format, settings)
        if output is None:
            typer.echo(text, nl=False)
        else:
            atomic_write_text(output, text)


def _category_number(category: str) -> int | None:
    name = category.strip().lower()
    if name == "all":
        return None
    if name in _CATEGORIES:
        return _CATEGORIES[name]
    if name.isdigit() and int(name) > 0:
        return int(name)
    raise ValueError(f"--category must be all, {', '.join(_CATEGORIES)} or a class number, "
                     f"got {category!r}")


if __name__ == "__main__":
    app()
