"""What the review app knows: the inputs (read-only) and the review state (from the journal).

:class:`ReviewData` holds the dataset's ground truth, the flags in queue order and the optional
tracker proposals, indexed by frame so that drawing one frame is a binary search, not a scan.
:class:`ReviewState` mirrors the journal: each flag's effective status and the effective GT
edits. It is rebuilt from the journal whenever the journal has news, so every server process and
every browser tab converges on the same state, and a restarted server resumes exactly.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.io import InputError
from uavdt_refine.flags import ADDING_KINDS, read_flags
from uavdt_refine.formats import empty_gt, read_gt
from uavdt_refine.journal import FLAG_ACTIONS, GT_ACTIONS, Journal
from uavdt_refine.layout import DatasetRoot, open_dataset
from uavdt_refine.track_edits import TRACK_ACTIONS, named_flags, plan_track_edit

PROPOSAL_COLUMNS = ("sequence", "frame", "track_id", "left", "top", "width", "height", "score",
                    "category")
STATUSES = ("undecided",) + FLAG_ACTIONS + ("track",)
STATUS_FILTERS = ("all", "undecided", "decided", "accept", "reject", "edit", "track")
FRESH_ID_BASE = 1_000_000
"""Ids drawn for tracks a track edit creates (export picks the real fresh id); shown as "new"."""
BOX = ["left", "top", "width", "height"]


class FrameIndex:
    """The rows of a table for one frame, found by binary search on the frame column."""

    def __init__(self, table: pd.DataFrame):
        self.table = table.sort_values("frame", kind="stable", ignore_index=True)
        self._frames = self.table["frame"].to_numpy()

    def rows(self, frame: int) -> pd.DataFrame:
        start, stop = np.searchsorted(self._frames, [frame, frame + 1])
        return self.table.iloc[start:stop]

    @property
    def last_frame(self) -> int:
        return int(self._frames[-1]) if len(self._frames) else 0


def read_proposals(path: str | os.PathLike) -> pd.DataFrame:
    """Read the scan's ``proposals.parquet`` (tracker boxes that support flags)."""
    path = Path(path)
    try:
        table = pd.read_parquet(path)
    except Exception as error:  # noqa: BLE001 - any reader failure is a bad input file
        raise InputError(path, None, f"cannot read proposals table: {error}") from None
    missing = [name for name in PROPOSAL_COLUMNS if name not in table]
    if missing:
        raise InputError(path, None, f"proposals table lacks columns: {', '.join(missing)}")
    table = table[list(PROPOSAL_COLUMNS)].copy()
    table["sequence"] = table["sequence"].astype("string")
    return table


class TrackTable:
    """A sequence's GT boxes as a dict by (frame, id), for drawing the effect of track edits
    (the interface :func:`~uavdt_refine.track_edits.plan_track_edit` works on)."""

    def __init__(self, table: pd.DataFrame):
        frames, ids = table["frame"].tolist(), table["id"].tolist()
        boxes = table[BOX].to_numpy(np.float64).tolist()
        self.original = {(f, i): box for f, i, box in zip(frames, ids, boxes, strict=True)}
        self.rows = {key: {"frame": key[0], "id": key[1], **dict(zip(BOX, box, strict=True)),
                           "old_id": key[1]} for key, box in self.original.items()}
        self.by_track: dict[int, set[int]] = {}
        for frame, track in self.rows:
            self.by_track.setdefault(track, set()).add(frame)

    def get(self, key: tuple[int, int]) -> dict | None:
        row = self.rows.get(key)
        return None if row is None else dict(row)

    def keys_of_track(self, track: int) -> list[tuple[int, int]]:
        return [(frame, track) for frame in sorted(self.by_track.get(track, ()))]

    def set(self, key: tuple[int, int], row: dict | None) -> None:
        if row is None:
            self.rows.pop(key, None)
            self.by_track.get(key[1], set()).discard(key[0])
        else:
            self.rows[key] = row
            self.by_track.setdefault(key[1], set()).add(key[0])

    def drawn(self) -> pd.DataFrame:
        """Every box with how review changed it (``change``: '', added, modified, deleted;
        ``old_id``: the id it had)."""
        rows, kept = [], set()
        for row in self.rows.values():
            origin = (row["frame"], row["old_id"])
            before = self.original.get(origin)
            kept.add(origin)
            change = "added" if before is None else (
                "modified" if row["id"] != row["old_id"] or
                [row[k] for k in BOX] != before else "")
            rows.append({**row, "change": change})
        rows += [{"frame": f, "id": i, **dict(zip(BOX, box, strict=True)), "old_id": i,
                  "change": "deleted"} for (f, i), box in self.original.items()
                 if (f, i) not in kept]
        return pd.DataFrame(rows, columns=["frame", "id", *BOX, "old_id", "change"])


class ReviewData:
    """The read-only inputs of a review: dataset, flags (in queue order), proposals."""

    def __init__(self, dataset: DatasetRoot, flags: pd.DataFrame, flags_path: Path,
                 proposals: pd.DataFrame | None = None):
        self.dataset = dataset
        self.flags_path = flags_path
        unknown = sorted(set(flags["sequence"].unique()) - set(dataset.sequences))
        if unknown:
            raise InputError(flags_path, None, f"flags name sequences that {dataset.gt_dir} has "
                             f"no ground truth for: {', '.join(map(str, unknown))}")
        # Rows in the scan's queue order (see queue_sorted); a re-ranking reorders the queue
        # through a QueueOrder over these rows, which never move.
        self.flags = queue_sorted(flags)
        self.flag_ids = self.flags["flag_id"].to_numpy()
        self._position = pd.Series(np.arange(len(self.flags)), index=self.flag_ids)
        self.sequences = dataset.sequences
        self.sequence_codes = pd.Categorical(self.flags["sequence"].astype(str),
                                             categories=list(self.sequences)).codes
        self.kinds = self.flags["kind"].to_numpy(dtype=object)
        self.groups = self.flags["group"].to_numpy()
        self._proposals = {}
        if proposals is not None:
            self._proposals = {str(name): FrameIndex(part)
                               for name, part in proposals.groupby("sequence", sort=False)}
        self._gt: dict[tuple[str, str], FrameIndex] = {}
        self._frame_counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._by_sequence: dict[str, FrameIndex] | None = None

    @classmethod
    def load(cls, root: str | os.PathLike, flags_path: str | os.PathLike, *,
             proposals: bool = True) -> ReviewData:
        """Open the dataset and read the flags, and ``proposals.parquet`` next to the flags
        when the scan wrote one (unless ``proposals`` is False: tools that draw nothing)."""
        dataset = open_dataset(root)
        flags_path = Path(flags_path).expanduser().resolve()
        flags = read_flags(flags_path)
        proposals_path = flags_path.parent / "proposals.parquet"
        table = (read_proposals(proposals_path) if proposals and proposals_path.is_file()
                 else None)
        return cls(dataset, flags, flags_path, table)

    @property
    def _flags_by_sequence(self) -> dict[str, FrameIndex]:
        """Each sequence's flags by frame (their queue positions), built on first use: tools
        that draw nothing (``rank``) never need it."""
        with self._lock:
            if self._by_sequence is None:
                positions = self.flags.assign(position=np.arange(len(self.flags)))
                self._by_sequence = {str(name): FrameIndex(part) for name, part in
                                     positions.groupby("sequence", sort=False)}
            return self._by_sequence

    def open_journal(self, journal_path: str | os.PathLike) -> Journal:
        """Open (or create) the review journal for these flags and this dataset's GT: refused
        inside the dataset, or when it was made for other flags or another GT."""
        return Journal.open_for(journal_path, flags_path=self.flags_path,
                                dataset_root=self.dataset.root, flags=self.flags)

    def __len__(self) -> int:
        return len(self.flags)

    def position(self, flag_id: int) -> int:
        """Queue position of a flag id (KeyError if unknown)."""
        return int(self._position[int(flag_id)])

    def flag(self, position: int) -> pd.Series:
        return self.flags.iloc[position]

    def gt(self, sequence: str, kind: str = "gt") -> FrameIndex:
        """A sequence's GT boxes (``kind`` 'gt' or 'ignore'), read once; missing file: empty."""
        key = (sequence, kind)
        with self._lock:
            if key not in self._gt:
                path = self.dataset.gt_path(sequence, kind)
                table = read_gt(path, kind) if path.is_file() else empty_gt(kind)
                self._gt[key] = FrameIndex(table)
            return self._gt[key]

    def flags_at(self, sequence: str, frame: int) -> np.ndarray:
        """Queue positions of the flags on one frame."""
        index = self._flags_by_sequence.get(sequence)
        if index is None:
            return np.zeros(0, dtype=np.int64)
        return index.rows(frame)["position"].to_numpy()

    def proposals_at(self, sequence: str, frame: int) -> pd.DataFrame | None:
        index = self._proposals.get(sequence)
        return None if index is None else index.rows(frame)

    def has_proposals(self) -> bool:
        return bool(self._proposals)

    def group_positions(self, group: int) -> np.ndarray:
        return np.flatnonzero(self.groups == group)

    def frame_count(self, sequence: str) -> int:
        """Frames to offer on the slider: images, GT and flags, whichever reaches furthest
        (counted once: listing an image folder on every step would cost milliseconds)."""
        if sequence not in self._frame_counts:
            flags = self._flags_by_sequence.get(sequence)
            self._frame_counts[sequence] = max(
                1, self.dataset.image_frame_count(sequence), self.gt(sequence).last_frame,
                flags.last_frame if flags is not None else 0)
        return self._frame_counts[sequence]


@dataclass(frozen=True)
class Counts:
    reviewed: int
    total: int
    per_sequence: pd.DataFrame  # sequence, reviewed, total (only sequences with flags)


class ReviewState:
    """Each flag's effective status and the effective GT edits, as the journal says.

    :meth:`refresh` is cheap when nothing changed (one ``max(decision_id)`` query), so servers
    call it a few times a second to see other processes' decisions.
    """

    def __init__(self, data: ReviewData, journal: Journal):
        self.data = data
        self.journal = journal
        self.status = np.zeros(len(data), dtype=np.int8)  # index into STATUSES
        self.version = 0
        self._effective_flag: dict[int, dict] = {}
        self._gt_edits: dict[tuple[str, int], list[dict]] = {}
        self._track_edits: dict[str, list[dict]] = {}
        self._tracked: dict[str, FrameIndex] = {}
        self._lock = threading.Lock()
        self._no_news = journal.history(since=2**62)
        self.refresh()

    def refresh(self) -> pd.DataFrame:
        """Catch up with the journal; returns the decisions that are new to this state."""
        with self._lock:
            latest = self.journal.latest_decision_id()
            if latest <= self.version:
                return self._no_news
            news = self.journal.history(since=self.version)
            effective = self.journal.effective_decisions()
            status = np.zeros(len(self.data), dtype=np.int8)
            effective_flag, gt_edits, track_edits = {}, {}, {}
            known = self.data._position
            for row in effective.itertuples(index=False):
                record = {"decision_id": row.decision_id, "flag_id": row.flag_id,
                          "action": row.action, "payload": row.payload,
                          "reviewer": row.reviewer, "decided_at": row.decided_at,
                          "sequence": str(row.sequence)}
                if row.action in FLAG_ACTIONS or row.action in TRACK_ACTIONS:
                    # in decision order, so the latest decision naming a flag is its status
                    code = STATUSES.index(row.action if row.action in FLAG_ACTIONS else "track")
                    for flag_id in named_flags(row.action, int(row.flag_id), row.payload):
                        if flag_id in known.index:
                            status[known[flag_id]] = code
                            effective_flag[flag_id] = record
                if row.action in TRACK_ACTIONS:
                    track_edits.setdefault(str(row.sequence), []).append(record)
                elif row.action in GT_ACTIONS:
                    gt_edits.setdefault((str(row.sequence), int(row.payload["frame"])),
                                        []).append(record)
            self.status, self._effective_flag, self._gt_edits = status, effective_flag, gt_edits
            self._track_edits, self._tracked = track_edits, {}
            self.version = int(news["decision_id"].max()) if len(news) else latest
            return news

    def status_of(self, position: int) -> str:
        return STATUSES[int(self.status[position])]

    def effective_for(self, flag_id: int) -> dict | None:
        """The effective accept / reject / edit of a flag (None if undecided)."""
        return self._effective_flag.get(int(flag_id))

    def gt_rows_at(self, sequence: str, frame: int) -> pd.DataFrame:
        """The GT boxes of one frame as the track edits left them: with ``change`` and
        ``old_id`` columns when the sequence has track edits (see :meth:`TrackTable.drawn`)."""
        with self._lock:
            edits = self._track_edits.get(sequence)
            if not edits:
                return self.data.gt(sequence).rows(frame)
            if sequence not in self._tracked:
                self._tracked[sequence] = FrameIndex(self._apply_track_edits(sequence, edits))
            return self._tracked[sequence].rows(frame)

    def track_edits_in(self, sequence: str) -> list[dict]:
        """Effective track edits of a sequence, in decision order."""
        return list(self._track_edits.get(sequence, ()))

    def _apply_track_edits(self, sequence: str, edits: list[dict]) -> pd.DataFrame:
        table = TrackTable(self.data.gt(sequence).table)

        def new_row(frame: int, track: int, box: dict, _category: int | None) -> dict:
            return {"frame": frame, "id": track, **box, "old_id": -1}

        for edit in edits:
            stretch = []
            if edit["action"] == "extend":
                for flag_id in edit["payload"]["flags"]:
                    owner = self._effective_flag.get(int(flag_id))
                    if owner is None or owner["decision_id"] != edit["decision_id"] or \
                            flag_id not in self.data._position.index:
                        continue
                    flag = self.data.flag(self.data.position(flag_id))
                    if flag["kind"] in ADDING_KINDS:
                        stretch.append((int(flag["frame"]),
                                        {k: float(flag[k]) for k in BOX}, None))
            plan = plan_track_edit(edit["action"], edit["payload"], table, new_row=new_row,
                                   fresh_id=FRESH_ID_BASE + int(edit["decision_id"]),
                                   stretch=stretch)
            if not isinstance(plan, str):
                for key, row in plan.changes.items():
                    table.set(key, row)
        return table.drawn()

    def gt_edits_at(self, sequence: str, frame: int) -> list[dict]:
        """Effective add / delete / modify decisions on one frame, in decision order."""
        return list(self._gt_edits.get((sequence, int(frame)), ()))

    def queue_mask(self, kind: str = "all", status: str = "all",
                   sequence: str = "all") -> np.ndarray:
        """Which queue positions pass the filters (kind, status filter, sequence)."""
        if status not in STATUS_FILTERS:
            raise ValueError(f"unknown status filter {status!r}")
        mask = np.ones(len(self.data), dtype=bool)
        if kind != "all":
            mask &= self.data.kinds == kind
        if sequence != "all":
            mask &= self.data.sequence_codes == self.data.sequences.index(sequence)
        current = self.status
        if status == "undecided":
            mask &= current == 0
        elif status == "decided":
            mask &= current != 0
        elif status != "all":
            mask &= current == STATUSES.index(status)
        return mask

    def counts(self) -> Counts:
        codes, decided = self.data.sequence_codes, self.status != 0
        bins = len(self.data.sequences)
        total = np.bincount(codes, minlength=bins)
        reviewed = np.bincount(codes, weights=decided, minlength=bins).astype(np.int64)
        present = total > 0
        per_sequence = pd.DataFrame({"sequence": np.asarray(self.data.sequences)[present],
                                     "reviewed": reviewed[present], "total": total[present]})
        return Counts(int(decided.sum()), len(self.data), per_sequence)


def queue_sorted(flags: pd.DataFrame) -> pd.DataFrame:
    """Flags in queue order: the most certain errors first, so a reviewer's first hour removes
    most of the damage; ties by sequence, frame, flag id (stable and reproducible)."""
    return flags.sort_values(["score", "sequence", "frame", "flag_id"],
                             ascending=[False, True, True, True], kind="stable",
                             ignore_index=True)


@dataclass(frozen=True)
class QueueOrder:
    """An order of the queue over :class:`ReviewData`'s rows (its "positions", which never
    move): ``order`` lists the positions first to last, ``rank`` is its inverse."""

    order: np.ndarray
    rank: np.ndarray

    @classmethod
    def of(cls, order: np.ndarray) -> QueueOrder:
        order = np.asarray(order, dtype=np.int64)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        return cls(order, rank)

    @classmethod
    def scan(cls, data: ReviewData) -> QueueOrder:
        """The scan's order: the rows as they are."""
        return cls.of(np.arange(len(data)))

    @classmethod
    def ranked(cls, data: ReviewData, scores: pd.Series) -> QueueOrder:
        """The order of a ranking: ``scores`` (by flag id) sorted as :func:`queue_sorted`
        sorts the scan's."""
        table = data.flags[["sequence", "frame", "flag_id"]].assign(
            score=scores.reindex(data.flag_ids).to_numpy(), position=np.arange(len(data)))
        if table["score"].isna().any():
            raise ValueError("the ranking has no score for some flags of the queue")
        return cls.of(queue_sorted(table)["position"].to_numpy())

    def continued(self, ranked: QueueOrder, current: int | None,
                  group: np.ndarray) -> QueueOrder:
        """``ranked`` as a tab showing ``current`` takes it: the queue up to the current flag
        stays, then the rest of the current flag's ``group`` (the positions of its group) in
        this order, then every other flag in the ranked order. So the flag on screen and its
        group stay where they are and only what comes after them is reordered."""
        if current is None:
            return ranked
        here = int(self.rank[current])
        group = np.asarray(group, dtype=np.int64)
        rest_of_group = group[self.rank[group] > here]
        pinned = np.concatenate([self.order[: here + 1],
                                 rest_of_group[np.argsort(self.rank[rest_of_group])]])
        placed = np.zeros(len(self.order), dtype=bool)
        placed[pinned] = True
        return QueueOrder.of(np.concatenate([pinned, ranked.order[~placed[ranked.order]]]))

    def count_up_to(self, mask: np.ndarray, position: int) -> int:
        """How many positions passing ``mask`` come before ``position`` or are it."""
        return int(mask[self.order[: int(self.rank[position]) + 1]].sum())


def next_position(mask: np.ndarray, current: int | None, step: int,
                  order: QueueOrder | None = None) -> int | None:
    """The next (step=+1) or previous (step=-1) queue position passing ``mask`` after
    ``current`` in ``order`` (default: the rows' own order); from the start (or end) when
    ``current`` is None; None when there is none."""
    if order is None:
        candidates = np.flatnonzero(mask)
        ranks = candidates
        here = current
    else:
        candidates = order.order[mask[order.order]]
        ranks = order.rank[candidates]
        here = None if current is None else int(order.rank[current])
    if not len(candidates):
        return None
    if here is None:
        return int(candidates[0] if step > 0 else candidates[-1])
    if step > 0:
        at = int(np.searchsorted(ranks, here, side="right"))
        return int(candidates[at]) if at < len(candidates) else None
    at = int(np.searchsorted(ranks, here, side="left")) - 1
    return int(candidates[at]) if at >= 0 else None
