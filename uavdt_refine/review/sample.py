"""A small, self-contained review sample: UAVDT-layout frames and GT, flags and proposals.

Used by the review tests and the latency benchmark, and handy to try the app. Each sequence
shows a few vehicles driving straight across a textured road; the ground truth has the four kinds
of error the scan looks for, and the flags point at them:

* ``missing``: a vehicle on screen that the GT never annotated (one group, gt_id -1);
* ``gap``: a few frames where an annotated track's boxes are absent;
* ``out_of_span``: a GT track that goes on after its vehicle left the picture;
* ``spurious``: a GT track with no vehicle under it at all.

With ``track_errors=True`` two errors that track edits fix are added: track 4's annotation stops
halfway though its vehicle drives on (a ``missing`` stretch without a GT id: extend it onto
track 4), and track 7 annotates vehicle 1 a second time on frames 5-14 (``duplicate`` flags with
``twin_id`` 1: merge track 7 into 1).

Every frame has a colour patch in its top-left corner that encodes the frame number
(:func:`frame_code_colour`), so a browser test can tell from the pixels which frame is on screen.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from uavdt_refine.flags import write_flags
from uavdt_refine.formats import GT_ATTRIBUTE_COLUMNS, gt_file_name, sort_gt, write_gt
from uavdt_refine.layout import DETECTIONS_FOLDER, GT_FOLDER, IMAGES_FOLDER, MOTD_FOLDER

CODE_PATCH = 24  # pixels: side of the frame-code patch in the top-left corner


def frame_code_colour(frame: int) -> tuple[int, int, int]:
    """The RGB colour of the top-left patch of ``frame`` (distinct for consecutive frames)."""
    return ((frame * 53) % 200 + 30, (frame * 97) % 200 + 30, (frame * 29) % 200 + 30)


@dataclass(frozen=True)
class ReviewSample:
    root: Path  # the dataset root (UAVDT layout)
    flags_path: Path  # SCAN/flags.parquet (proposals.parquet next to it)
    truth: pd.DataFrame  # what is really on screen: sequence, frame, id, left, top, width, height


def _tracks(frames: int, rng: np.random.Generator, width: int, height: int) -> list[dict]:
    """Six straight-line vehicles that stay inside the picture for the whole sequence."""
    tracks = []
    for track_id in range(1, 7):
        w, h = rng.uniform(28, 46), rng.uniform(18, 30)
        start = np.array([rng.uniform(40, width - 320), rng.uniform(130, height - 80)])
        velocity = np.array([rng.uniform(150, 250), rng.uniform(-40, 40)]) / frames
        tracks.append({"id": track_id, "first": 1, "size": (w, h), "start": start,
                       "velocity": velocity})
    return tracks


def _box(track: dict, frame: int) -> tuple[float, float, float, float]:
    x, y = track["start"] + track["velocity"] * (frame - track["first"])
    w, h = track["size"]
    return round(float(x), 1), round(float(y), 1), round(w, 1), round(h, 1)


def write_review_sample(out: str | os.PathLike, *, sequences: tuple[str, ...] = ("M0101", "M0102"),
                        frames: int = 30, images: bool = True, width: int = 1024,
                        height: int = 540, proposals: bool = True, detail: float = 0.0,
                        seed: int = 0, track_errors: bool = False) -> ReviewSample:
    """Write OUT/dataset (UAVDT layout) and OUT/scan/flags.parquet (+ proposals.parquet).

    ``detail`` adds per-pixel noise of that amplitude (grey levels) to the road, so the JPEGs
    weigh about what real aerial frames do (10 gives ~150 kB JPEGs at 1024x540).
    """
    if frames < 12:
        raise ValueError(f"frames must be >= 12 for the sample's error stretches, got {frames}")
    out = Path(out)
    root = out / "dataset"
    gt_dir = root / MOTD_FOLDER / GT_FOLDER
    gt_dir.mkdir(parents=True, exist_ok=True)
    (root / MOTD_FOLDER / DETECTIONS_FOLDER).mkdir(exist_ok=True)
    rng = np.random.default_rng(seed)
    flag_rows, proposal_rows, truth_rows = [], [], []
    group = 0  # flag groups are numbered across sequences: unique in the file
    for sequence in sequences:
        tracks = _tracks(frames, rng, width, height)
        # track 6 is the vehicle nobody annotated; track 5 the annotation with no vehicle
        on_screen = {1, 2, 3, 4, 6}
        annotated = {1, 2, 3, 4, 5}
        gap = range(frames // 3, frames // 3 + 3)  # track 2 absent from the GT here
        leaves = frames - 4  # track 3's vehicle is gone from this frame on; its GT goes on
        gt_rows = []
        cut = frames // 2 if track_errors else frames + 1  # track 4's GT ends here
        twin = range(5, 15) if track_errors else range(0)  # track 7 doubles vehicle 1
        for frame in range(1, frames + 1):
            if frame in twin:
                left, top, w, h = _box(tracks[0], frame)
                gt_rows.append((frame, 7, left + 1, top + 1, w, h))
            for track in tracks:
                box = _box(track, frame)
                visible = track["id"] in on_screen and not (track["id"] == 3 and frame >= leaves)
                if visible:
                    truth_rows.append((sequence, frame, track["id"], *box))
                    if proposals:
                        jitter = rng.normal(0, 0.6, 4)
                        proposal_rows.append((sequence, frame, 100 + track["id"],
                                              *(np.array(box) + jitter * [1, 1, 0.3, 0.3]),
                                              float(rng.uniform(0.55, 0.95)), 1))
                if track["id"] in annotated and not (track["id"] == 2 and frame in gap) \
                        and not (track["id"] == 4 and frame > cut):
                    gt_rows.append((frame, track["id"], *box))
        gt = pd.DataFrame(gt_rows, columns=["frame", "id", "left", "top", "width", "height"])
        gt = sort_gt(gt)
        for kind, values in (("gt", (1, 1, -1)), ("whole", (1, 1, 1))):
            table = gt.copy()
            for name, value in zip(GT_ATTRIBUTE_COLUMNS[kind], values, strict=True):
                table[name] = value
            write_gt(table, gt_dir / gt_file_name(sequence, kind), kind)
        ignore = pd.DataFrame({"frame": np.arange(1, frames + 1), "id": 1,
                               "left": float(width - 160), "top": 20.0, "width": 140.0,
                               "height": 90.0, "flag": 1, "flag2": -1, "flag3": -1})
        write_gt(ignore, gt_dir / gt_file_name(sequence, "ignore"), "ignore")

        stretches = (("missing", 6, range(2, frames // 2), -1, 106, 0.85),
                     ("gap", 2, gap, 2, 102, 0.7),
                     ("out_of_span", 3, range(leaves, frames + 1), 3, -1, 0.6),
                     ("spurious", 5, range(1, frames // 3), 5, -1, 0.45))
        if track_errors:
            stretches += (("missing", 4, range(cut + 1, min(cut + 41, frames + 1)), -1, 104, 0.9),
                          ("duplicate", 1, twin, 7, -1, 0.95))
        for kind, track_id, stretch, gt_id, proposal, base_score in stretches:
            group += 1
            for frame in stretch:
                flag_rows.append({
                    "sequence": sequence, "frame": frame, "kind": kind,
                    **dict(zip(("left", "top", "width", "height"),
                               _box(tracks[track_id - 1], frame), strict=True)),
                    "gt_id": gt_id, "proposal_id": proposal, "group": group,
                    "score": float(np.clip(base_score + rng.normal(0, 0.04), 0, 1)),
                    "category": 1,
                    "evidence": json.dumps({"track_length": len(stretch), "rule": kind,
                                            **({"twin_id": 1} if kind == "duplicate" else {})}),
                })
        if images:
            _write_frames(root / IMAGES_FOLDER / sequence, tracks, on_screen, leaves, frames,
                          width, height, detail, rng)
    flags = pd.DataFrame(flag_rows)
    flags.insert(0, "flag_id", np.arange(len(flags), dtype=np.int64))
    scan = out / "scan"
    flags_path, _ = write_flags(flags, scan)
    if proposals:
        table = pd.DataFrame(proposal_rows, columns=["sequence", "frame", "track_id", "left",
                                                     "top", "width", "height", "score",
                                                     "category"])
        table.to_parquet(scan / "proposals.parquet", index=False)
    truth = pd.DataFrame(truth_rows, columns=["sequence", "frame", "id", "left", "top", "width",
                                              "height"])
    return ReviewSample(root=root, flags_path=flags_path, truth=truth)


def _write_frames(folder: Path, tracks: list[dict], on_screen: set[int], leaves: int,
                  frames: int, width: int, height: int, detail: float,
                  rng: np.random.Generator) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    # grey asphalt with soft blotches, lighter lane markings
    small = rng.integers(95, 125, (height // 24, width // 24, 1), dtype=np.uint8)
    background = cv2.resize(np.repeat(small, 3, axis=2), (width, height),
                            interpolation=cv2.INTER_LINEAR)
    if detail > 0:
        noise = rng.normal(0, detail, (height, width, 1))
        background = np.clip(background + noise, 0, 255).astype(np.uint8)
    for lane in range(60, height, 120):
        cv2.line(background, (0, lane), (width, lane), (200, 200, 200), 2)
    colours = {track["id"]: tuple(int(c) for c in rng.integers(0, 255, 3)) for track in tracks}
    for frame in range(1, frames + 1):
        image = background.copy()
        for track in tracks:
            if track["id"] not in on_screen or (track["id"] == 3 and frame >= leaves):
                continue
            left, top, w, h = _box(track, frame)
            first, second = (round(left), round(top)), (round(left + w), round(top + h))
            cv2.rectangle(image, first, second, colours[track["id"]], -1)
            cv2.rectangle(image, first, second, (20, 20, 20), 2)
        red, green, blue = frame_code_colour(frame)
        image[:CODE_PATCH, :CODE_PATCH] = (blue, green, red)
        cv2.imwrite(str(folder / f"img{frame:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
