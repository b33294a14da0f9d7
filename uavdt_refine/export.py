"""Export the Refined UAVDT files: apply the review journal's decisions to the ground truth.

Two layers:

* :func:`refine_sequence` is pure: one sequence's ``gt`` and ``whole`` tables, the flags table and
  the effective decisions in, the refined tables and an account of what was applied (or skipped,
  and why) out. Nothing here knows about files or the journal.
* :func:`export_dataset` writes ``OUT_DIR/GT/SEQ_gt*.txt`` for every sequence, plus
  ``PROVENANCE.json``, ``diff.json`` and ``diff.md``. It builds everything in a hidden sibling
  folder and renames it into place, so an interrupted export leaves no half-written OUT_DIR, and
  it never writes into the source dataset. Sequences without decisions are copied byte for byte.

What each effective decision does (see :mod:`uavdt_refine.journal` for the payloads):

=============================  ==============================================================
decision                       effect
=============================  ==============================================================
accept missing / gap flag      add the flag's box. ``gt_id >= 0`` (a stretch of an existing
                               track) keeps that id; ``gt_id == -1`` gets one fresh id per flag
                               group, so a whole missing track becomes one new track
edit missing / gap flag        the same with the reviewer's box (and id / attributes if given)
accept out_of_span / spurious  remove the GT box (``frame``, ``gt_id``); without a ``gt_id``, the
/ duplicate flag               box of that frame overlapping the flag's box best (IoU >= 0.5)
edit out_of_span / spurious    the reviewer corrected the box instead of removing it: change it
/ duplicate flag
accept excluded flag           put the ``SEQ_gt_whole.txt`` box (``frame``, ``gt_id``) into
                               ``SEQ_gt.txt`` under its whole-file id, in the gt row format, and
                               set its out-of-view level to 1 (not out of view) in the whole file
edit excluded flag             the same with the reviewer's box (and id / attributes if given)
accept drift flag              move the GT box to the flag's proposed box
edit drift flag                move it to the reviewer's box (and id, if given)
reject                         nothing
add / delete / modify          add a box / remove a GT box / change a GT box or its id
keyframes / merge / split /    a track edit: one decision rewriting a track (see
reid / delete_range / extend   :mod:`uavdt_refine.track_edits`), applied whole or skipped
=============================  ==============================================================

A flag's accept / reject / edit is not applied when a later track edit decided that flag, and
an extend adds the boxes of only those of its flags that no later decision took over.

New boxes get ``gt_whole`` attributes from the reviewer's edit, else ``out_of_view`` 1 (not out of
view), ``occlusion`` 1 (none) and the flag's category (else the track's, else 1, car).

``SEQ_gt.txt`` and ``SEQ_gt_whole.txt`` stay consistent. In the real data the ``gt`` boxes are
the ``whole`` boxes with the same (frame, id) and identical coordinates: in every train sequence
all of them, in every test sequence exactly those with ``out_of_view == 1``. Each sequence's
relation is detected (:func:`gt_relation`) and kept: a new or changed box enters ``gt`` when the
sequence keeps all boxes there, or when it is not out of view. Decisions are applied in decision
order, so a later decision sees the effect of an earlier one; rows are written sorted by (id,
frame), the order of the original files.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sqlite3
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sftrack.boxes import iou_matrix
from sftrack.io import InputError
from uavdt_refine.diff import DatasetDiff
from uavdt_refine.flags import ADDING_KINDS, REMOVING_KINDS
from uavdt_refine.formats import (
    BOX_COLUMNS,
    CATEGORY_NAMES,
    GT_KINDS,
    format_gt,
    gt_columns,
    gt_file_name,
    read_gt,
    sort_gt,
)
from uavdt_refine.refine_state import (
    ATTRIBUTES,
    GT_FLAG_COLUMNS,
    GT_FLAG_DEFAULTS,
    SequenceState,
    row_keys,
    unify,
)
from uavdt_refine.track_edits import (
    TRACK_ACTIONS,
    explicit_ids,
    named_flags,
    needs_fresh_id,
    plan_track_edit,
)

PROVENANCE_FILE = "PROVENANCE.json"
DIFF_JSON_FILE = "diff.json"
DIFF_MARKDOWN_FILE = "diff.md"
OUTPUT_GT_FOLDER = "GT"
AUTO_ACCEPT_REVIEWER = "auto-accept"


@dataclass(frozen=True)
class ExportConfig:
    """How decisions become boxes.

    ``default_out_of_view`` / ``default_occlusion`` / ``default_category``: ``gt_whole``
    attributes of an added box the reviewer gave none for (UAVDT codes: out_of_view 1 no-out,
    occlusion 1 no-occlusion, category 1 car). ``locate_iou``: a removing or drift flag without a
    ``gt_id`` refers to the GT box of its frame that overlaps its box best, if at least this much.
    """

    default_out_of_view: int = 1
    default_occlusion: int = 1
    default_category: int = 1
    locate_iou: float = 0.5

    def __post_init__(self) -> None:
        if self.default_out_of_view not in (1, 2, 3):
            raise ValueError("default_out_of_view must be 1, 2 or 3, "
                             f"got {self.default_out_of_view}")
        if self.default_occlusion not in (1, 2, 3, 4):
            raise ValueError(f"default_occlusion must be 1 to 4, got {self.default_occlusion}")
        if self.default_category not in CATEGORY_NAMES:
            raise ValueError(f"default_category must be one of {sorted(CATEGORY_NAMES)}, "
                             f"got {self.default_category}")
        if not 0 < self.locate_iou <= 1:
            raise ValueError(f"locate_iou must lie in (0, 1], got {self.locate_iou}")


# --- the pure part: one sequence ------------------------------------------------------------


def gt_relation(gt: pd.DataFrame, whole: pd.DataFrame) -> str:
    """How a sequence's ``gt`` boxes relate to its ``whole`` boxes.

    'all': the same (frame, id) boxes (UAVDT train sequences); 'in_view': exactly the ``whole``
    boxes with ``out_of_view == 1`` (UAVDT test sequences); 'other': anything else (then new boxes
    enter ``gt`` when not out of view, and existing memberships are kept).
    """
    in_gt = np.isin(row_keys(whole), row_keys(gt))
    if len(gt) == len(whole) and in_gt.all():
        return "all"
    if in_gt.sum() == len(gt) and np.array_equal(in_gt, whole["out_of_view"].to_numpy() == 1):
        return "in_view"
    return "other"


@dataclass
class SequenceRefinement:
    """The refined tables of one sequence and the account of the decisions behind them."""

    sequence: str
    gt: pd.DataFrame
    whole: pd.DataFrame
    relation: str
    applied: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[dict[str, Any]] = field(default_factory=list)
    track_edits: list[dict[str, Any]] = field(default_factory=list)
    """The track edits applied: decision, action, payload, frames and boxes changed."""

    @property
    def changed(self) -> bool:
        return bool(self.applied)


@dataclass
class _Operation:
    """One change to the unified table. ``kind``: add | remove | change."""

    kind: str
    decision_id: int
    frame: int
    id: int | None = None
    box: dict[str, float] = field(default_factory=dict)
    attributes: dict[str, int] = field(default_factory=dict)
    new_id: int | None = None
    locate_box: tuple[float, float, float, float] | None = None
    include: bool = False
    """A ``change`` that also puts the box into ``SEQ_gt.txt`` (an excluded whole-file box)."""
    track_action: str = ""
    """A ``track`` operation's edit (keyframes, merge, ...); its payload is ``payload``, a
    split's or an id-less extend's fresh id is ``new_id``, an extend's boxes ``stretch``."""
    payload: dict[str, Any] = field(default_factory=dict)
    stretch: list[tuple[int, dict[str, float], int | None]] = field(default_factory=list)


def _records(table: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows as dicts of plain Python values (much faster than ``to_dict('records')`` on
    Arrow-backed string columns)."""
    columns = list(table.columns)
    return [dict(zip(columns, values, strict=True))
            for values in zip(*(table[name].tolist() for name in columns), strict=True)]


def _flag_box(flag: Mapping[str, Any]) -> dict[str, float]:
    return {name: float(flag[name]) for name in BOX_COLUMNS}


def _payload_box(payload: Mapping[str, Any]) -> dict[str, float]:
    return {name: float(payload[name]) for name in BOX_COLUMNS if name in payload}


def _payload_attributes(payload: Mapping[str, Any]) -> dict[str, int]:
    return {name: int(payload[name]) for name in ATTRIBUTES if payload.get(name) is not None}


def _track_categories(whole: pd.DataFrame) -> dict[int, int]:
    """The most common category of each track (for a stretch added to an existing track)."""
    if whole.empty:
        return {}
    counts = whole.groupby(["id", "category"]).size().reset_index(name="n")
    best = counts.sort_values(["id", "n"], ascending=[True, False]).drop_duplicates("id")
    return dict(zip(best["id"].astype(int), best["category"].astype(int), strict=True))


def _owners(decisions: pd.DataFrame) -> dict[int, tuple[int, str]]:
    """flag_id -> (decision id, action) of the latest decision naming it: its accept / reject /
    edit, a track edit made from it, an extend covering it."""
    owners: dict[int, tuple[int, str]] = {}
    for decision_id, flag_id, action, payload in zip(
            decisions["decision_id"].tolist(), decisions["flag_id"].tolist(),
            decisions["action"].tolist(), decisions["payload"].tolist(), strict=True):
        if action in FLAG_DECISIONS or action in TRACK_ACTIONS:
            for flag in named_flags(str(action), int(flag_id), payload or {}):
                if int(decision_id) > owners.get(flag, (0, ""))[0]:
                    owners[flag] = (int(decision_id), str(action))
    return owners


FLAG_DECISIONS = ("accept", "reject", "edit")


def _operations(flags: pd.DataFrame, decisions: pd.DataFrame, whole: pd.DataFrame,
                gt: pd.DataFrame, config: ExportConfig,
                skipped: list[dict[str, Any]]) -> list[_Operation]:
    """Turn the sequence's effective decisions into operations, ids resolved.

    Fresh ids start above every id in use (in the files or named by a decision); a missing group
    gets one id for all its boxes, assigned in group order, then ``add`` decisions without an id
    get one each, in decision order.
    """
    flag_rows = {int(row["flag_id"]): row for row in _records(flags)}
    categories = _track_categories(whole)
    owners = _owners(decisions)
    pending: list[tuple[str, Any, _Operation]] = []
    explicit: set[int] = set()

    for decision in _records(decisions):
        action, payload = str(decision["action"]), dict(decision["payload"] or {})
        decision_id, flag_id = int(decision["decision_id"]), int(decision["flag_id"])
        owner = owners.get(flag_id, (0, ""))
        if action in FLAG_DECISIONS and owner[0] > decision_id and owner[1] in TRACK_ACTIONS:
            continue  # a later track edit decided this flag
        if action == "reject":
            continue
        if action in TRACK_ACTIONS:
            operation = _Operation("track", decision_id, 0, track_action=action,
                                   payload=payload)
            explicit.update(explicit_ids(action, payload))
            if action == "extend":
                for flag_number in payload["flags"]:
                    flag = flag_rows.get(int(flag_number))
                    if flag is None or owners.get(int(flag_number), (0,))[0] != decision_id or \
                            str(flag["kind"]) not in ADDING_KINDS:
                        continue
                    category = int(flag["category"])
                    operation.stretch.append((int(flag["frame"]), _flag_box(flag),
                                              category if category in CATEGORY_NAMES else None))
            pending.append(("fresh" if needs_fresh_id(action, payload) else "fixed",
                            decision_id, operation))
            continue
        if action in ("accept", "edit"):
            flag = flag_rows.get(flag_id)
            if flag is None:
                skipped.append({"decision_id": decision_id, "action": action,
                                "flag_id": flag_id,
                                "reason": "flag not in the flags table of this sequence"})
                continue
            kind, frame, gt_id = str(flag["kind"]), int(flag["frame"]), int(flag["gt_id"])
            box = _payload_box(payload) if action == "edit" else _flag_box(flag)
            attributes = _payload_attributes(payload) if action == "edit" else {}
            edited_id = int(payload["id"]) if action == "edit" and "id" in payload else None
            if edited_id is not None:
                explicit.add(edited_id)
            if kind == "excluded":
                # The box is in the whole file already: change it there (in view) and include it.
                pending.append(("fixed", None, _Operation(
                    "change", decision_id, frame, id=gt_id, box=box if action == "edit" else {},
                    attributes={"out_of_view": 1, **attributes}, new_id=edited_id,
                    include=True)))
            elif kind in ADDING_KINDS:
                category = int(flag["category"])
                if category not in CATEGORY_NAMES:
                    category = categories.get(gt_id, config.default_category)
                attributes = {"out_of_view": config.default_out_of_view,
                              "occlusion": config.default_occlusion, "category": category,
                              **attributes}
                operation = _Operation("add", decision_id, frame, box=box, attributes=attributes)
                if edited_id is not None:
                    operation.id = edited_id
                    pending.append(("fixed", None, operation))
                elif gt_id >= 0:
                    operation.id = gt_id
                    pending.append(("fixed", None, operation))
                else:
                    pending.append(("group", int(flag["group"]), operation))
            else:
                remove = kind in REMOVING_KINDS and action == "accept"
                operation = _Operation(
                    "remove" if remove else "change", decision_id, frame,
                    id=gt_id if gt_id >= 0 else None,
                    box={} if remove else box, attributes=attributes, new_id=edited_id,
                    locate_box=None if gt_id >= 0 else tuple(_flag_box(flag).values()))
                pending.append(("fixed", None, operation))
        elif action == "add":
            operation = _Operation("add", decision_id, int(payload["frame"]),
                                   box=_payload_box(payload), attributes={
                                       "out_of_view": config.default_out_of_view,
                                       "occlusion": config.default_occlusion,
                                       "category": config.default_category,
                                       **_payload_attributes(payload)})
            if payload.get("id") is not None:
                operation.id = int(payload["id"])
                explicit.add(operation.id)
                pending.append(("fixed", None, operation))
            else:
                pending.append(("fresh", decision_id, operation))
        elif action == "delete":
            pending.append(("fixed", None, _Operation("remove", decision_id, int(payload["frame"]),
                                                      id=int(payload["id"]))))
        elif action == "modify":
            new_id = int(payload["new_id"]) if "new_id" in payload else None
            if new_id is not None:
                explicit.add(new_id)
            pending.append(("fixed", None, _Operation(
                "change", decision_id, int(payload["frame"]), id=int(payload["id"]),
                box=_payload_box(payload), new_id=new_id)))
        else:
            skipped.append({"decision_id": decision_id, "action": action, "flag_id": flag_id,
                            "reason": f"action {action!r} does not change boxes"})

    used = [int(whole["id"].max()) if len(whole) else 0, int(gt["id"].max()) if len(gt) else 0,
            *explicit]
    next_id = max(used) + 1
    fresh: dict[tuple[str, int], int] = {}
    for source, number, _ in sorted((p for p in pending if p[0] != "fixed"),
                                    key=lambda p: (p[0] != "group", p[1])):
        if (source, number) not in fresh:
            fresh[(source, number)] = next_id
            next_id += 1
    operations = []
    for source, number, operation in pending:
        if source != "fixed" and operation.kind == "track":
            operation.new_id = fresh[(source, number)]
        elif source != "fixed":
            operation.id = fresh[(source, number)]
        operations.append(operation)
    return operations


def _locate(state: SequenceState, operation: _Operation, config: ExportConfig
            ) -> tuple[int, int] | None:
    if operation.id is not None:
        return (operation.frame, operation.id)
    keys = state.keys_in_frame(operation.frame)
    if not keys or operation.locate_box is None:
        return None
    boxes = np.array([[state.get(key)[name] for name in BOX_COLUMNS] for key in keys])
    overlaps = iou_matrix(np.array([operation.locate_box]), boxes)[0]
    best = int(np.argmax(overlaps))
    return keys[best] if overlaps[best] >= config.locate_iou else None


def _apply_track_edit(state: SequenceState, operation: _Operation, relation: str,
                      gt_flags: tuple, config: ExportConfig, categories: dict[int, int]
                      ) -> dict[str, Any] | str:
    """Apply one track edit whole; its tally, or why it could not be applied (then nothing
    changed)."""
    def new_row(frame: int, track: int, box: Mapping[str, float], category: int | None
                ) -> dict[str, Any]:
        if category is None:
            category = categories.get(track, config.default_category)
        row = {"frame": frame, "id": track, **box, "out_of_view": config.default_out_of_view,
               "occlusion": config.default_occlusion, "category": category,
               **dict(zip(GT_FLAG_COLUMNS, gt_flags, strict=True)), "in_whole": True}
        row["in_gt"] = relation == "all" or row["out_of_view"] == 1
        return row

    plan = plan_track_edit(operation.track_action, operation.payload, state, new_row=new_row,
                           fresh_id=operation.new_id, stretch=operation.stretch)
    if isinstance(plan, str):
        return plan
    for key, row in plan.changes.items():
        state.set(key, row)
    first, last = plan.frames()
    operation.frame = first
    return {"first_frame": first, "last_frame": last, **plan.tally(),
            **({"new_id": operation.new_id} if operation.new_id is not None else {})}


def _apply(state: SequenceState, operation: _Operation, relation: str, gt_flags: tuple,
           config: ExportConfig) -> str | None:
    """Apply one operation; return why it could not be applied, or None."""
    if operation.kind == "add":
        key = (operation.frame, int(operation.id))
        if state.get(key) is not None:
            return f"track {key[1]} already has a box in frame {key[0]}"
        row = {"frame": key[0], "id": key[1], **operation.box, **operation.attributes,
               **dict(zip(GT_FLAG_COLUMNS, gt_flags, strict=True)), "in_whole": True,
               "in_gt": relation == "all" or operation.attributes["out_of_view"] == 1}
        state.set(key, row)
        return None
    key = _locate(state, operation, config)
    row = None if key is None else state.get(key)
    if row is None:
        if operation.id is None:
            return f"no GT box overlaps the flag's box in frame {operation.frame}"
        return f"track {operation.id} has no box in frame {operation.frame}"
    if operation.kind == "remove":
        state.set(key, None)
        return None
    if operation.include:
        if row["in_gt"]:
            return f"track {key[1]} is already in the evaluation file in frame {key[0]}"
        if not row["in_whole"]:
            return f"track {key[1]} has no whole-file box in frame {key[0]}"
        row.update(dict(zip(GT_FLAG_COLUMNS, gt_flags, strict=True)))
        row["in_gt"] = True
    row.update(operation.box)
    row.update(operation.attributes)
    if relation == "in_view" and "out_of_view" in operation.attributes:
        row["in_gt"] = bool(row["in_whole"]) and row["out_of_view"] == 1
    new_key = key if operation.new_id is None else (key[0], operation.new_id)
    if new_key != key:
        if state.get(new_key) is not None:
            return f"track {new_key[1]} already has a box in frame {new_key[0]}"
        row["id"] = new_key[1]
        state.set(key, None)
    state.set(new_key, row)
    return None


def _split(unified: pd.DataFrame, sequence_gt: pd.DataFrame, sequence_whole: pd.DataFrame
           ) -> tuple[pd.DataFrame, pd.DataFrame]:
    whole = unified.loc[unified["in_whole"], list(gt_columns("whole"))]
    gt = unified.loc[unified["in_gt"]].drop(columns=list(ATTRIBUTES))
    gt = gt[list(gt_columns("gt"))]
    return (sort_gt(gt.astype(sequence_gt.dtypes.to_dict())),
            sort_gt(whole.astype(sequence_whole.dtypes.to_dict())))


def refine_sequence(sequence: str, gt: pd.DataFrame, whole: pd.DataFrame, flags: pd.DataFrame,
                    decisions: pd.DataFrame, config: ExportConfig | None = None
                    ) -> SequenceRefinement:
    """Apply one sequence's effective decisions (journal order) to its ``gt`` and ``whole``.

    ``flags``: the flags table (rows of other sequences are ignored); ``decisions``: rows of
    :meth:`Journal.effective_decisions` for this sequence. A decision that cannot be applied (its
    box is gone, an added box would duplicate a (frame, id)) is skipped and listed with the reason.
    """
    config = config or ExportConfig()
    relation = gt_relation(gt, whole)
    applied: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    if decisions.empty:
        return SequenceRefinement(sequence, gt, whole, relation)
    named = set(decisions["flag_id"].tolist())
    for action, payload in zip(decisions["action"].tolist(), decisions["payload"].tolist(),
                               strict=True):
        if action in TRACK_ACTIONS:
            named.update(int(flag) for flag in (payload or {}).get("flags", ()))
    flags = flags[flags["flag_id"].isin(list(named))]
    flags = flags[flags["sequence"] == sequence]
    flag_kinds = dict(zip(flags["flag_id"].astype(int), flags["kind"].astype(str), strict=True))
    operations = _operations(flags, decisions, whole, gt, config, skipped)
    gt_flags = tuple(int(gt[name].iat[0]) for name in GT_FLAG_COLUMNS) if len(gt) \
        else GT_FLAG_DEFAULTS
    state = SequenceState(unify(gt, whole, sequence))
    by_decision = {int(row["decision_id"]): row for row in _records(decisions)}
    categories = _track_categories(whole)
    track_edits = []
    for operation in operations:
        decision = by_decision[operation.decision_id]
        if operation.kind == "track":
            outcome = _apply_track_edit(state, operation, relation, gt_flags, config,
                                        categories)
            problem = outcome if isinstance(outcome, str) else None
        else:
            problem = _apply(state, operation, relation, gt_flags, config)
        flag_id = int(decision["flag_id"])
        entry = {"decision_id": operation.decision_id, "action": str(decision["action"]),
                 "flag_id": flag_id, "kind": flag_kinds.get(flag_id, ""),
                 "reviewer": str(decision["reviewer"]), "frame": operation.frame}
        if problem is None:
            applied.append(entry)
            if operation.kind == "track":
                track_edits.append({"decision_id": operation.decision_id,
                                    "action": operation.track_action, "flag_id": flag_id,
                                    "reviewer": entry["reviewer"],
                                    "payload": operation.payload, **outcome})
        else:
            skipped.append({**entry, "reason": problem})
    if not applied:
        return SequenceRefinement(sequence, gt, whole, relation, applied, skipped)
    refined_gt, refined_whole = _split(state.table(), gt, whole)
    return SequenceRefinement(sequence, refined_gt, refined_whole, relation, applied, skipped,
                              track_edits)


# --- the journal side -------------------------------------------------------------------------


def read_journal_meta(path: str | os.PathLike) -> dict[str, Any]:
    """The ``meta`` of a journal file, read without opening it for writing (to learn which flags
    and ground truth it was made for before :meth:`Journal.open` checks them)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "journal not found")
    try:
        connection = sqlite3.connect(f"file:{path.resolve()}?mode=ro", uri=True)
        try:
            meta = dict(connection.execute("SELECT key, value FROM meta").fetchall())
        finally:
            connection.close()
    except sqlite3.DatabaseError as error:
        raise InputError(path, None, f"not a review journal ({error})") from None
    for key in ("flags_path", "flags_sha256", "gt_sha256"):
        if key not in meta:
            raise InputError(path, None, f"journal meta lacks {key}")
    return meta


def journal_digest(history: pd.DataFrame) -> str:
    """sha256 over every decision of the journal (undone ones and notes included), in order:
    identifies the review state an export was made from, independent of SQLite's file layout."""
    digest = hashlib.sha256()
    for row in history.to_dict("records"):
        record = {key: (value if isinstance(value, (dict, list)) else str(value))
                  for key, value in row.items()}
        digest.update(json.dumps(record, sort_keys=True).encode())
        digest.update(b"\n")
    return digest.hexdigest()


def auto_accept(journal: Any, flags: pd.DataFrame, min_score: float,
                reviewer: str = AUTO_ACCEPT_REVIEWER) -> list[int]:
    """Record 'accept' for every flag with ``score >= min_score`` that has no effective decision
    yet, in one transaction, as ``reviewer``; the payload records the threshold, so the batch can
    be reviewed (and undone) later. Returns the new decision ids."""
    if not 0 <= min_score <= 1:
        raise ValueError(f"--auto-accept score must lie in [0, 1], got {min_score}")
    decided = set(journal.flag_status())
    chosen = flags[(flags["score"].to_numpy() >= min_score)
                   & ~flags["flag_id"].isin(list(decided)).to_numpy()]
    return journal.record_many(
        [{"action": "accept", "sequence": str(row["sequence"]), "flag_id": int(row["flag_id"]),
          "payload": {"auto_accept_score": float(min_score)}}
         for row in chosen[["sequence", "flag_id"]].to_dict("records")],
        reviewer=reviewer)


# --- writing a dataset -----------------------------------------------------------------------


@dataclass
class ExportResult:
    out_dir: Path
    refinements: dict[str, SequenceRefinement]
    diff: DatasetDiff
    provenance: dict[str, Any]

    @property
    def changed_sequences(self) -> list[str]:
        return [name for name, item in self.refinements.items() if item.changed]


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_out_dir(out_dir: str | os.PathLike, dataset_root: str | os.PathLike,
                  force: bool = False) -> Path:
    """Validate where an export may go, before anything is recorded or written.

    Refuses OUT_DIR inside the source dataset (or holding it), and an existing OUT_DIR unless
    ``force``; even with ``force`` only an empty folder or an earlier export (one holding
    PROVENANCE.json) is replaced, never an unrelated folder.
    """
    out = Path(out_dir).expanduser().resolve()
    root = Path(dataset_root).expanduser().resolve()
    if _inside(out, root) or _inside(root, out):
        raise ValueError(f"{out}: the export must not be written into the source dataset {root} "
                         "(nor replace a folder holding it); choose an OUT_DIR outside it")
    if out.exists() or out.is_symlink():
        if not force:
            raise ValueError(f"{out} already exists; use --force to replace it")
        if not out.is_dir() or out.is_symlink():
            raise ValueError(f"{out} exists and is not a folder; refusing to replace it")
        if any(out.iterdir()) and not (out / PROVENANCE_FILE).is_file():
            raise ValueError(f"{out} is not an earlier export (no {PROVENANCE_FILE}) and not "
                             "empty; refusing to replace it even with --force")
    if not out.parent.is_dir():
        raise ValueError(f"{out.parent}: no such folder for the export")
    return out


def _sequence_decisions(decisions: pd.DataFrame, flags: pd.DataFrame,
                        sequences: tuple[str, ...]) -> tuple[dict[str, pd.DataFrame], list[dict]]:
    """Decisions per sequence; flag decisions go to their flag's sequence."""
    skipped = []
    if decisions.empty:
        return {}, skipped
    decisions = decisions[~decisions["action"].isin(["note", "undo"])]
    flag_sequence = dict(zip(flags["flag_id"].astype(int), flags["sequence"].astype(str),
                             strict=True))
    names = []
    for row in decisions[["decision_id", "flag_id", "sequence"]].to_dict("records"):
        name = str(row["sequence"])
        if row["flag_id"] >= 0 and flag_sequence.get(int(row["flag_id"]), name) != name:
            skipped.append({"decision_id": int(row["decision_id"]), "flag_id": int(row["flag_id"]),
                            "reason": f"decision is for sequence {name}, its flag for "
                                      f"{flag_sequence[int(row['flag_id'])]}"})
            name = ""
        elif name not in sequences:
            skipped.append({"decision_id": int(row["decision_id"]), "flag_id": int(row["flag_id"]),
                            "reason": f"sequence {name} is not in the dataset"})
            name = ""
        names.append(name)
    decisions = decisions.assign(_target=names)
    return ({name: part.drop(columns="_target") for name, part in decisions.groupby("_target")
             if name}, skipped)


def export_dataset(dataset_root: str | os.PathLike, out_dir: str | os.PathLike,
                   flags: pd.DataFrame, decisions: pd.DataFrame, *, force: bool = False,
                   config: ExportConfig | None = None,
                   provenance: Mapping[str, Any] | None = None) -> ExportResult:
    """Write the refined ground truth of every sequence to ``out_dir/GT/``, with
    ``PROVENANCE.json``, ``diff.json`` and ``diff.md`` (statistics of ``SEQ_gt.txt``).

    ``decisions``: :meth:`Journal.effective_decisions` (an empty table reproduces the source byte
    for byte). ``provenance``: extra entries for PROVENANCE.json (the journal's, from the CLI).
    """
    from sftrack import __version__
    from uavdt_refine.checksums import file_sha256, gt_digest
    from uavdt_refine.diff import diff_tables, format_diff_markdown, unchanged_diff
    from uavdt_refine.flags import normalise_flags
    from uavdt_refine.layout import open_dataset

    config = config or ExportConfig()
    dataset = open_dataset(dataset_root)
    out = check_out_dir(out_dir, dataset.root, force)
    flags = normalise_flags(flags)
    by_sequence, skipped_globally = _sequence_decisions(decisions, flags, dataset.sequences)
    source_files = {path.name: file_sha256(path) for path in sorted(dataset.gt_dir.glob("*.txt"))
                    if path.is_file()}

    building = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        # mkdtemp makes a private (0700) folder; the published export gets ordinary permissions.
        umask = os.umask(0)
        os.umask(umask)
        building.chmod(0o777 & ~umask)
        gt_out = building / OUTPUT_GT_FOLDER
        gt_out.mkdir()
        refinements: dict[str, SequenceRefinement] = {}
        statistics = []
        for sequence in dataset.sequences:
            sources = {kind: dataset.gt_path(sequence, kind) for kind in GT_KINDS}
            part = by_sequence.get(sequence)
            original_gt = read_gt(sources["gt"], "gt")
            if part is None or part.empty:
                for path in sources.values():
                    if path.is_file():
                        shutil.copyfile(path, gt_out / path.name)
                statistics.append(unchanged_diff(original_gt, sequence))
                continue
            refinement = refine_sequence(sequence, original_gt, read_gt(sources["whole"], "whole"),
                                         flags, part, config)
            refinements[sequence] = refinement
            statistics.append(diff_tables(original_gt, refinement.gt, sequence)
                              if refinement.changed else unchanged_diff(original_gt, sequence))
            for kind, path in sources.items():
                if kind == "ignore" or not refinement.changed:
                    if path.is_file():
                        shutil.copyfile(path, gt_out / path.name)
                    continue
                table = refinement.gt if kind == "gt" else refinement.whole
                (gt_out / path.name).write_text(format_gt(table, kind), encoding="utf-8",
                                                newline="")
        edits = [edit for item in refinements.values() for edit in item.track_edits]
        edit_counts: dict[str, int] = {}
        for edit in edits:
            edit_counts[edit["action"]] = edit_counts.get(edit["action"], 0) + 1
        diff = DatasetDiff(tuple(statistics), kind="gt",
                           track_edits=tuple(sorted(edit_counts.items())))
        (building / DIFF_JSON_FILE).write_text(diff.to_json(), encoding="utf-8")
        (building / DIFF_MARKDOWN_FILE).write_text(
            format_diff_markdown(diff, title="Refined UAVDT: changes to SEQ_gt.txt"),
            encoding="utf-8")
        applied = [entry for item in refinements.values() for entry in item.applied]
        reviewers: dict[str, int] = {}
        for entry in applied:
            reviewers[entry["reviewer"]] = reviewers.get(entry["reviewer"], 0) + 1
        record = {
            "tool": "uavdt-refine export",
            "version": __version__,
            "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
            "source": {"dataset_root": str(dataset.root), "gt_dir": str(dataset.gt_dir),
                       "gt_sha256": gt_digest(dataset.gt_dir), "files": source_files},
            **dict(provenance or {}),
            "reviewers": dict(sorted(reviewers.items())),
            "decisions_applied": len(applied),
            "decisions_skipped": sum(len(item.skipped) for item in refinements.values())
            + len(skipped_globally),
            "skipped_outside_sequences": skipped_globally,
            "track_edits": {"counts": dict(sorted(edit_counts.items())),
                            "edits": [{"sequence": name, **edit}
                                      for name, item in refinements.items()
                                      for edit in item.track_edits]},
            "sequences": {
                name: {"gt_relation": item.relation, "changed": item.changed,
                       "applied": _applied_summary(item.applied), "skipped": item.skipped,
                       "output_sha256": {kind: file_sha256(gt_out / gt_file_name(name, kind))
                                         for kind in ("gt", "whole")}}
                for name, item in refinements.items()},
            "diff": {key: value for key, value in diff.to_dict().items() if key != "per_sequence"},
        }
        (building / PROVENANCE_FILE).write_text(json.dumps(record, indent=2) + "\n",
                                                encoding="utf-8")
        _fsync_tree(building)
        _replace_folder(building, out)
    except BaseException:
        shutil.rmtree(building, ignore_errors=True)
        raise
    return ExportResult(out, refinements, diff, record)


def _applied_summary(applied: list[dict[str, Any]]) -> dict[str, Any]:
    """The decisions applied to one sequence: their ids, and counts per action (and flag kind)."""
    counts: dict[str, int] = {}
    for entry in applied:
        label = f"{entry['action']} {entry['kind']}".strip()
        counts[label] = counts.get(label, 0) + 1
    return {"decision_ids": [entry["decision_id"] for entry in applied],
            "counts": dict(sorted(counts.items()))}


def _fsync_tree(folder: Path) -> None:
    """Flush every file to disk before the rename publishes the folder."""
    for path in folder.rglob("*"):
        if path.is_file():
            with open(path, "rb") as handle:
                os.fsync(handle.fileno())


def _replace_folder(building: Path, out: Path) -> None:
    """Rename ``building`` to ``out``; an existing ``out`` (already checked replaceable) is moved
    aside first and removed only once the new folder is in place."""
    if not out.exists():
        os.rename(building, out)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.rmdir(aside)
    os.rename(out, aside)
    try:
        os.rename(building, out)
    except BaseException:
        os.rename(aside, out)
        raise
    shutil.rmtree(aside, ignore_errors=True)


def journal_provenance(journal: Any, flags_path: Path, auto_accepted: list[int],
                       min_score: float | None) -> dict[str, Any]:
    """The journal's part of PROVENANCE.json."""
    from uavdt_refine.checksums import file_sha256

    history = journal.history()
    meta = journal.meta()
    return {
        "journal": {"path": str(Path(journal.path).resolve()), "digest": journal_digest(history),
                    "decisions_recorded": len(history), "created_at": meta.get("created_at"),
                    "gt_sha256": meta.get("gt_sha256")},
        "flags": {"path": str(flags_path.resolve()), "sha256": file_sha256(flags_path)},
        "auto_accept": None if min_score is None else {
            "min_score": min_score, "reviewer": AUTO_ACCEPT_REVIEWER,
            "decisions_recorded": len(auto_accepted)},
    }


def export_from_journal(dataset_root: str | os.PathLike, journal_path: str | os.PathLike,
                        out_dir: str | os.PathLike, *, flags_path: str | os.PathLike | None = None,
                        auto_accept_score: float | None = None, force: bool = False,
                        config: ExportConfig | None = None) -> ExportResult:
    """The ``uavdt-refine export`` workflow.

    Opens the journal (its meta names the flags file; ``flags_path`` overrides the location, and
    creates a new journal for batch mode when none exists), checks that the flags and the
    dataset's GT are the ones it was made for, optionally auto-accepts flags at or above
    ``auto_accept_score`` (journaled as reviewer "auto-accept"), and exports.
    """
    from uavdt_refine.flags import read_flags
    from uavdt_refine.journal import Journal
    from uavdt_refine.layout import open_dataset

    dataset = open_dataset(dataset_root)
    check_out_dir(out_dir, dataset.root, force)
    if auto_accept_score is not None and not 0 <= auto_accept_score <= 1:
        raise ValueError(f"--auto-accept score must lie in [0, 1], got {auto_accept_score}")
    journal_path = Path(journal_path).expanduser()
    if journal_path.exists():
        meta = read_journal_meta(journal_path)
        chosen = Path(flags_path if flags_path is not None else meta["flags_path"])
        if not chosen.is_file():
            raise InputError(chosen, None, "the journal's flags file is missing; give --flags "
                             "with its new location")
        journal = Journal.open_for(journal_path, flags_path=chosen, dataset_root=dataset.root)
    else:
        if flags_path is None:
            raise InputError(journal_path, None, "journal not found; give --flags FLAGS to "
                             "create one (batch mode)")
        chosen = Path(flags_path)
        journal = Journal.open_for(journal_path, flags_path=chosen, dataset_root=dataset.root)
    with journal:
        flags = read_flags(chosen)
        accepted = [] if auto_accept_score is None else auto_accept(journal, flags,
                                                                    auto_accept_score)
        decisions = journal.effective_decisions()
        extra = journal_provenance(journal, chosen, accepted, auto_accept_score)
    return export_dataset(dataset.root, out_dir, flags, decisions, force=force, config=config,
                          provenance=extra)
