"""What a refinement changed: box and track statistics between two ground-truth folders.

Refinements renumber track ids (the public Refined UAVDT release does), so boxes are never paired
by (frame, id). Within each frame, boxes with exactly the same coordinates are paired first (an
exact join, which settles the vast majority of boxes at once and also pairs zero-area boxes, whose
IoU is undefined); the rest are matched by IoU with the Hungarian algorithm
(:func:`sftrack.matching.match_boxes_per_frame`, threshold 0.5). Then, per sequence:

* ``boxes_added``: refined boxes without an original partner; ``boxes_removed``: the reverse;
* ``boxes_moved``: matched pairs whose coordinates differ (IoU < 1). A box moved further than
  the IoU threshold (a drift correction) is still moved, not removed and added, when it stays in
  its track: after the IoU matching, the tracks of the two sides are put in correspondence (an
  original track and a refined track correspond when each is where most of the other's matched
  boxes went), and a leftover original box and a leftover refined box of corresponding tracks in
  the same frame are paired;
* ``tracks_before`` / ``tracks_after``: distinct ids in each file (counted per sequence and summed,
  as the Refined UAVDT release counts them);
* ``frames_touched``: frames holding an added, removed or moved box. An id change alone does not
  touch a frame, since wholesale renumbering would otherwise count every frame.

By default the ``SEQ_gt.txt`` files (the evaluation boxes) are compared; ``kind="whole"`` compares
``SEQ_gt_whole.txt`` instead.

Track edits (review decisions that rewrite a whole track: keyframes, merge, split, ...) show in
the box counts as the changes they are; their number per kind comes from the export's
``PROVENANCE.json`` (when the refined folder has one) and is reported as ``track_edits``.
"""

from __future__ import annotations

import filecmp
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.formats import BOX_COLUMNS, GT_FILE_SUFFIX, empty_gt, gt_file_name, read_gt

STATISTICS = ("boxes_before", "boxes_after", "boxes_added", "boxes_removed", "boxes_moved",
              "tracks_before", "tracks_after", "frames_touched")


@dataclass(frozen=True)
class SequenceDiff:
    """The statistics of one sequence (see the module docstring for their definitions)."""

    sequence: str
    boxes_before: int = 0
    boxes_after: int = 0
    boxes_added: int = 0
    boxes_removed: int = 0
    boxes_moved: int = 0
    tracks_before: int = 0
    tracks_after: int = 0
    frames_touched: int = 0

    @property
    def changed(self) -> bool:
        """Whether any box was added, removed or moved, or the number of tracks differs."""
        return bool(self.boxes_added or self.boxes_removed or self.boxes_moved
                    or self.tracks_before != self.tracks_after)

    def statistics(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in STATISTICS}


@dataclass(frozen=True)
class DatasetDiff:
    """Per-sequence statistics and their totals, for the ground-truth files of one ``kind``."""

    per_sequence: tuple[SequenceDiff, ...]
    kind: str = "gt"
    track_edits: tuple[tuple[str, int], ...] = ()
    """(kind, count) of the track edits the refinement applied, when known (from an export)."""

    def total(self) -> SequenceDiff:
        sums = {name: sum(getattr(item, name) for item in self.per_sequence) for name in STATISTICS}
        return SequenceDiff(sequence="total", **sums)

    @property
    def sequences_changed(self) -> list[str]:
        return [item.sequence for item in self.per_sequence if item.changed]

    def to_dict(self) -> dict:
        """The JSON form: the totals, ``sequences_changed`` and ``per_sequence`` (name -> stats)."""
        data = {
            **self.total().statistics(),
            "sequences_changed": self.sequences_changed,
            "per_sequence": {item.sequence: item.statistics() for item in self.per_sequence},
        }
        if self.track_edits:
            data["track_edits"] = dict(self.track_edits)
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    @classmethod
    def from_dict(cls, data: dict, kind: str = "gt") -> DatasetDiff:
        return cls(tuple(SequenceDiff(sequence=name, **stats)
                         for name, stats in data["per_sequence"].items()), kind,
                   tuple(sorted(data.get("track_edits", {}).items())))


def _exact_pairs(frames_a: np.ndarray, boxes_a: np.ndarray, frames_b: np.ndarray,
                 boxes_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (index_a, index_b) of identical boxes in the same frame, one partner each.

    Both sides are sorted together by (frame, box, side); in each run of equal keys the k-th box
    of ``a`` pairs with the k-th box of ``b``, so duplicated identical boxes pair in order of
    appearance and never two with one partner.
    """
    count_a = len(frames_a)
    keys = np.vstack([np.column_stack([frames_a, boxes_a]), np.column_stack([frames_b, boxes_b])])
    side = np.repeat(np.array([0, 1], dtype=np.int8), [count_a, len(frames_b)])
    if len(keys) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order = np.lexsort((side, *keys.T[::-1]))
    ordered = keys[order]
    starts = np.r_[True, np.any(ordered[1:] != ordered[:-1], axis=1)]
    run = np.cumsum(starts) - 1
    run_start = np.flatnonzero(starts)
    from_a = side[order] == 0
    a_in_run = np.bincount(run, weights=from_a).astype(np.int64)
    # Within a run the a's come first (sorted by side): a b's rank among the b's of its run is
    # its offset past the a's; its partner is the a of the same rank.
    rank_b = np.arange(len(order)) - run_start[run] - a_in_run[run]
    paired = ~from_a & (rank_b < a_in_run[run])
    partner = run_start[run[paired]] + rank_b[paired]
    return order[partner].astype(np.int64), (order[paired] - count_a).astype(np.int64)


def match_sequence_boxes(frames_a: np.ndarray, boxes_a: np.ndarray, frames_b: np.ndarray,
                         boxes_b: np.ndarray, iou_threshold: float = 0.5
                         ) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one pairs (index_a, index_b) between two sets of per-frame boxes (tlwh).

    Identical boxes first, then Hungarian IoU matching of the remainder with IoU >= threshold.
    """
    from sftrack.matching import match_boxes_per_frame

    frames_a = np.asarray(frames_a, dtype=np.int64)
    frames_b = np.asarray(frames_b, dtype=np.int64)
    boxes_a = np.asarray(boxes_a, dtype=np.float64).reshape(-1, 4)
    boxes_b = np.asarray(boxes_b, dtype=np.float64).reshape(-1, 4)
    exact_a, exact_b = _exact_pairs(frames_a, boxes_a, frames_b, boxes_b)
    rest_a = np.setdiff1d(np.arange(len(frames_a)), exact_a, assume_unique=True)
    rest_b = np.setdiff1d(np.arange(len(frames_b)), exact_b, assume_unique=True)
    if len(rest_a) and len(rest_b):
        index_a, index_b, _ = match_boxes_per_frame(frames_a[rest_a], boxes_a[rest_a],
                                                    frames_b[rest_b], boxes_b[rest_b],
                                                    iou_threshold=iou_threshold)
        hungarian_a = rest_a[np.asarray(index_a, dtype=np.int64)]
        hungarian_b = rest_b[np.asarray(index_b, dtype=np.int64)]
    else:
        hungarian_a = hungarian_b = np.zeros(0, dtype=np.int64)
    return np.concatenate([exact_a, hungarian_a]), np.concatenate([exact_b, hungarian_b])


def _corresponding_tracks(ids_a: np.ndarray, ids_b: np.ndarray) -> pd.Series:
    """The refined track of each original track, from the ids of matched box pairs: the pair of
    tracks that hold most of each other's matched boxes (mutual majority)."""
    pairs = pd.DataFrame({"a": ids_a, "b": ids_b}).value_counts().reset_index(name="count")
    ranked = pairs.sort_values("count", ascending=False, kind="stable")
    mutual = ranked.drop_duplicates("a").merge(ranked.drop_duplicates("b")[["a", "b"]],
                                               on=["a", "b"])
    return pd.Series(mutual["b"].to_numpy(), index=mutual["a"].to_numpy())


def _same_track_pairs(frames_a: np.ndarray, ids_a: np.ndarray, frames_b: np.ndarray,
                      ids_b: np.ndarray, index_a: np.ndarray, index_b: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (index_a, index_b) of boxes left unmatched on both sides that belong to
    corresponding tracks and the same frame (one partner each)."""
    rest_a = np.setdiff1d(np.arange(len(frames_a)), index_a, assume_unique=True)
    rest_b = np.setdiff1d(np.arange(len(frames_b)), index_b, assume_unique=True)
    if len(index_a) == 0 or len(rest_a) == 0 or len(rest_b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    track_of = _corresponding_tracks(ids_a[index_a], ids_b[index_b])
    left = pd.DataFrame({"frame": frames_a[rest_a], "b": track_of.reindex(ids_a[rest_a]).to_numpy(),
                         "index_a": rest_a}).dropna(subset=["b"])
    right = pd.DataFrame({"frame": frames_b[rest_b], "b": ids_b[rest_b].astype(np.float64),
                          "index_b": rest_b})
    pairs = (left.drop_duplicates(["frame", "b"])
             .merge(right.drop_duplicates(["frame", "b"]), on=["frame", "b"]))
    return pairs["index_a"].to_numpy(np.int64), pairs["index_b"].to_numpy(np.int64)


def paired_boxes(original: pd.DataFrame, refined: pd.DataFrame, iou_threshold: float = 0.5
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Row positions (in ``original``, in ``refined``) of the boxes the diff takes for one
    object on both sides: identical boxes, then IoU matches, then far moves within
    corresponding tracks (see the module docstring)."""
    frames_a = original["frame"].to_numpy(np.int64)
    frames_b = refined["frame"].to_numpy(np.int64)
    index_a, index_b = match_sequence_boxes(
        frames_a, original[list(BOX_COLUMNS)].to_numpy(np.float64), frames_b,
        refined[list(BOX_COLUMNS)].to_numpy(np.float64), iou_threshold)
    far_a, far_b = _same_track_pairs(frames_a, original["id"].to_numpy(np.int64), frames_b,
                                     refined["id"].to_numpy(np.int64), index_a, index_b)
    return np.concatenate([index_a, far_a]), np.concatenate([index_b, far_b])


def diff_tables(original: pd.DataFrame, refined: pd.DataFrame, sequence: str = "",
                iou_threshold: float = 0.5) -> SequenceDiff:
    """Statistics between two ground-truth tables of one sequence (any kind: only frame, id and
    the box columns are used)."""
    frames_a = original["frame"].to_numpy(np.int64)
    frames_b = refined["frame"].to_numpy(np.int64)
    boxes_a = original[list(BOX_COLUMNS)].to_numpy(np.float64)
    boxes_b = refined[list(BOX_COLUMNS)].to_numpy(np.float64)
    index_a, index_b = paired_boxes(original, refined, iou_threshold)
    moved = np.any(boxes_a[index_a] != boxes_b[index_b], axis=1)
    unmatched_a = np.ones(len(frames_a), dtype=bool)
    unmatched_a[index_a] = False
    unmatched_b = np.ones(len(frames_b), dtype=bool)
    unmatched_b[index_b] = False
    touched = np.unique(np.concatenate([frames_a[unmatched_a], frames_b[unmatched_b],
                                        frames_a[index_a[moved]]]))
    return SequenceDiff(
        sequence=sequence,
        boxes_before=len(frames_a),
        boxes_after=len(frames_b),
        boxes_added=int(unmatched_b.sum()),
        boxes_removed=int(unmatched_a.sum()),
        boxes_moved=int(moved.sum()),
        tracks_before=int(original["id"].nunique()),
        tracks_after=int(refined["id"].nunique()),
        frames_touched=len(touched),
    )


def unchanged_diff(table: pd.DataFrame, sequence: str = "") -> SequenceDiff:
    """The statistics of a sequence compared with an identical copy of itself."""
    boxes, tracks = len(table), int(table["id"].nunique())
    return SequenceDiff(sequence=sequence, boxes_before=boxes, boxes_after=boxes,
                        tracks_before=tracks, tracks_after=tracks)


def gt_folder(path: str | os.PathLike) -> Path:
    """The GT folder of ``path``: any folder holding ground-truth files, a dataset root in the
    UAVDT layout, or a folder holding ``GT/`` (an export's OUT folder)."""
    from uavdt_refine.layout import open_dataset

    folder = Path(path).expanduser()
    if folder.is_dir() and any(_sequences_in(folder, kind) for kind in ("gt", "whole")):
        return folder
    return open_dataset(folder).gt_dir


def _sequences_in(folder: Path, kind: str) -> set[str]:
    suffix = GT_FILE_SUFFIX[kind]
    return {entry.name[: -len(suffix)] for entry in os.scandir(folder)
            if entry.name.endswith(suffix)}


def diff_gt_dirs(original: str | os.PathLike, refined: str | os.PathLike, kind: str = "gt",
                 iou_threshold: float = 0.5, sequences: list[str] | None = None) -> DatasetDiff:
    """Compare every sequence's ``kind`` file ('gt' or 'whole') of two GT folders.

    ``original`` and ``refined`` may be dataset roots or GT folders. A sequence whose file exists
    on one side only counts as all boxes added (or removed).
    """
    if kind not in ("gt", "whole"):
        raise ValueError(f"diff compares 'gt' or 'whole' files, not {kind!r}")
    folder_a, folder_b = gt_folder(original), gt_folder(refined)
    names = sorted(_sequences_in(folder_a, kind) | _sequences_in(folder_b, kind)
                   if sequences is None else sequences)
    results = []
    for name in names:
        path_a, path_b = folder_a / gt_file_name(name, kind), folder_b / gt_file_name(name, kind)
        if path_a.is_file() and path_b.is_file() and filecmp.cmp(path_a, path_b, shallow=False):
            results.append(unchanged_diff(read_gt(path_a, kind), name))
            continue
        table_a = read_gt(path_a, kind) if path_a.is_file() else empty_gt(kind)
        table_b = read_gt(path_b, kind) if path_b.is_file() else empty_gt(kind)
        results.append(diff_tables(table_a, table_b, name, iou_threshold))
    return DatasetDiff(tuple(results), kind, _provenance_track_edits(refined))


def _provenance_track_edits(refined: str | os.PathLike) -> tuple[tuple[str, int], ...]:
    """The track-edit counts an export recorded in its PROVENANCE.json (none without one)."""
    path = Path(refined) / "PROVENANCE.json"
    if not path.is_file():
        return ()
    try:
        counts = json.loads(path.read_text(encoding="utf-8")).get("track_edits", {})
        return tuple(sorted((str(k), int(v)) for k, v in counts.get("counts", {}).items()))
    except (ValueError, AttributeError, TypeError):
        return ()


def _track_edit_line(diff: DatasetDiff) -> str:
    return "track edits: " + ", ".join(f"{kind} {count:,}" for kind, count in diff.track_edits)


def _summary_line(item: SequenceDiff) -> str:
    """The refinement's own summary style: "refined N frames, +M annotations, A -> B objects,
    +T tracks"."""
    return (f"refined {item.frames_touched:,} frames, {item.boxes_after - item.boxes_before:+,} "
            f"annotations, {item.boxes_before:,} -> {item.boxes_after:,} objects, "
            f"{item.tracks_after - item.tracks_before:+,} tracks")


def _detail(item: SequenceDiff) -> str:
    return (f"added {item.boxes_added:,}, removed {item.boxes_removed:,}, "
            f"moved {item.boxes_moved:,}; tracks {item.tracks_before:,} -> {item.tracks_after:,}")


def _what(kind: str) -> str:
    return ("SEQ_gt.txt (evaluation boxes)" if kind == "gt"
            else "SEQ_gt_whole.txt (all boxes with attributes)")


def format_diff_text(diff: DatasetDiff) -> str:
    """Human-readable report: one line per changed sequence, then the total."""
    changed = [item for item in diff.per_sequence if item.changed]
    lines = [f"compared {_what(diff.kind)} of {len(diff.per_sequence)} sequences: "
             f"{len(changed)} changed"]
    width = max((len(item.sequence) for item in changed), default=0)
    for item in changed:
        lines.append(f"  {item.sequence:<{width}}  {_summary_line(item)} ({_detail(item)})")
    total = diff.total()
    lines.append(f"total: {_summary_line(total)}")
    lines.append(f"       {_detail(total)}")
    if changed:
        lines.append(f"       sequences changed: {' '.join(item.sequence for item in changed)}")
    if diff.track_edits:
        lines.append(f"       {_track_edit_line(diff)}")
    return "\n".join(lines) + "\n"


def format_diff_markdown(diff: DatasetDiff, title: str = "Refinement diff") -> str:
    """A Markdown report: the summary sentence and a table of every sequence plus the total."""
    total = diff.total()
    changed = diff.sequences_changed
    header = ("| sequence | boxes before | boxes after | added | removed | moved | tracks before "
              "| tracks after | frames touched |")
    rows = [header, "|" + "---|" * 9]
    for item in (*diff.per_sequence, total):
        name = f"**{item.sequence}**" if item is total else item.sequence
        cells = [name] + [f"{getattr(item, n):,}" for n in STATISTICS]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join([
        f"# {title}", "",
        f"Compared {_what(diff.kind)}; boxes matched per frame by IoU (Hungarian, identical boxes "
        "first), so renumbered track ids do not count as changes.", "",
        f"**Total: {_summary_line(total)}** ({_detail(total)}).", "",
        f"Sequences changed ({len(changed)} of {len(diff.per_sequence)}): "
        + (", ".join(changed) if changed else "none") + ".", "",
        *([f"{_track_edit_line(diff).capitalize()}.", ""] if diff.track_edits else []),
        *rows, "",
    ])


__all__ = [
    "STATISTICS", "DatasetDiff", "SequenceDiff", "diff_gt_dirs", "diff_tables",
    "format_diff_markdown", "format_diff_text", "gt_folder", "match_sequence_boxes",
    "unchanged_diff",
]
