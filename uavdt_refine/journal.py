"""The review journal: every reviewer decision, crash-safe, in one SQLite file.

The journal is the only state of a review session. The browser app writes a decision here and
shows it as saved only after the commit returned; a restarted server, a second browser tab or a
second reviewer's server reads the same file and so sees the same state. The export step reads
:meth:`Journal.effective_decisions` to build the refined ground truth.

Storage:

* ``decisions``: append-only (triggers refuse UPDATE and DELETE). One row per action, with the
  reviewer, the UTC time and a JSON payload. Conflicting decisions (two reviewers deciding the
  same flag differently) are both kept; the later one is the effective one.
* ``current_state``: a view of the effective decisions (see :meth:`Journal.effective_decisions`).
* ``meta``: the identity of the flags the journal was made for (:func:`flags_identity`: a digest
  over each flag's id, sequence, frame, kind, GT box id and box, in flag id order; not their
  scores or their order in the file, so a ranked copy of the flags (``uavdt-refine rank``)
  opens the same journal), the flags file's checksum, and the checksum of the dataset's ground
  truth. Reopening with other flags or another ground truth is refused
  (:class:`JournalMismatchError`), because flag ids and GT box ids would silently point at
  different things.

SQLite runs in WAL mode with ``synchronous=FULL``: a committed decision survives a killed process
or a power cut, and readers (the other servers polling :meth:`Journal.latest_decision_id`) never
block the writer.

Actions and their payloads (keys in brackets are optional):

==========  =========  ===================================================================
action      flag_id    payload
==========  =========  ===================================================================
accept      required   [any extra context]; the flag is right, apply it as proposed
reject      required   [any extra context]; the flag is wrong, keep the GT as it is
edit        required   left, top, width, height [id, category, out_of_view, occlusion]:
                       the flag is right but with this box (and/or track id)
add         optional   frame, left, top, width, height [id, category, out_of_view,
                       occlusion]: a box the scan missed; no id -> export picks a fresh one
delete      optional   frame, id: remove that GT box
modify      optional   frame, id and any of left, top, width, height, new_id: change a GT box
note        optional   text
undo        (copied)   decision_id: that decision no longer counts (the undo row takes the
                       target's flag_id and sequence)
keyframes,  optional   a track edit (see :mod:`uavdt_refine.track_edits`): one decision
merge, ...             that changes a whole track and is undone as one
==========  =========  ===================================================================

A flag's effective decision is the latest live decision naming it: its accept / reject / edit,
or a track edit made from it (its ``flag_id``) or covering it (an extend's ``flags``). Track
edits, like add / delete / modify, count until undone.

Rankings: the review app re-ranks the undecided queue from the decisions (see
:mod:`uavdt_refine.review.rerank`) and records each ranking in ``rankings``, append-only like
``decisions``: the model version, the latest decision it saw, how many decided flags it learnt
from, the reviewer of the app that ran it, when, and its scores (one float32 per flag, in
ascending ``flag_id`` order, as one blob: a ranking of 100k flags is one 400 kB row, written
and read in a millisecond). The latest ranking (greatest ``decision_id``, then ``ranking_id``)
orders every app's queue, so two reviewers on one journal see the same order. A ranking of the
version in force is not recorded again (two apps ranking the same labels). Only the scores of
the latest :data:`RANKINGS_KEPT` rankings of each reviewer are kept: recording a ranking empties
the scores of that reviewer's older ones (the row, who ranked and when, stays; the triggers
allow no other change).

Schema versions: 1 (the first release), 2 (track edits: the ``flag_claims`` view and a
``current_state`` that includes them), 3 (the ``rankings`` table) and 4 (``meta.flags_identity``;
the rankings' scores can be emptied). Opening an older journal migrates it in one transaction;
its decisions are not touched, only views, triggers and tables are added, ``meta.schema``
changes and ``meta.flags_identity`` is added (from the flags it is opened with when their
file's checksum is the journal's, else from the journal's own flags file when that is still in
place and unchanged).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sqlite3
import threading
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from uavdt_refine.layout import check_sequence_name
from uavdt_refine.track_edits import TRACK_ACTIONS, TrackEditError, validate_track_payload

SCHEMA_VERSION = 4
RANKINGS_KEPT = 5
ACTIONS = ("accept", "reject", "edit", "add", "delete", "modify", "note", "undo") + TRACK_ACTIONS
FLAG_ACTIONS = ("accept", "reject", "edit")
GT_ACTIONS = ("add", "delete", "modify")
BOX_KEYS = ("left", "top", "width", "height")
BUSY_TIMEOUT_MS = 30_000
HISTORY_COLUMNS = ("decision_id", "flag_id", "sequence", "action", "payload", "reviewer",
                   "decided_at", "undone")
EFFECTIVE_COLUMNS = ("decision_id", "flag_id", "sequence", "action", "payload", "reviewer",
                     "decided_at")
RANKING_COLUMNS = ("ranking_id", "version", "decision_id", "labels", "reviewer", "ranked_at",
                   "flags")
LABEL_ACTIONS = ACTIONS[:3] + ("undo",) + TRACK_ACTIONS
"""Decisions that can change what a flag is labelled (notes and GT box edits cannot)."""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS decisions (
    decision_id INTEGER PRIMARY KEY AUTOINCREMENT,
    flag_id     INTEGER,
    sequence    TEXT NOT NULL,
    action      TEXT NOT NULL,
    payload     TEXT NOT NULL,
    reviewer    TEXT NOT NULL,
    decided_at  TEXT NOT NULL,
    undoes      INTEGER REFERENCES decisions(decision_id)
);
CREATE INDEX IF NOT EXISTS decisions_flag ON decisions(flag_id);
CREATE INDEX IF NOT EXISTS decisions_undoes ON decisions(undoes);
CREATE TRIGGER IF NOT EXISTS decisions_no_update BEFORE UPDATE ON decisions
BEGIN SELECT RAISE(ABORT, 'the journal is append-only'); END;
CREATE TRIGGER IF NOT EXISTS decisions_no_delete BEFORE DELETE ON decisions
BEGIN SELECT RAISE(ABORT, 'the journal is append-only'); END;
CREATE VIEW IF NOT EXISTS live_decisions AS
    SELECT d.* FROM decisions d
    WHERE d.action NOT IN ('undo', 'note')
      AND NOT EXISTS (SELECT 1 FROM decisions u WHERE u.undoes = d.decision_id);
CREATE VIEW IF NOT EXISTS flag_claims AS
    SELECT l.flag_id AS claimed, l.decision_id FROM live_decisions l
    WHERE l.flag_id IS NOT NULL AND l.action NOT IN ('add', 'delete', 'modify')
    UNION ALL
    SELECT CAST(j.value AS INTEGER), l.decision_id
    FROM live_decisions l, json_each(l.payload, '$.flags') j
    WHERE l.action NOT IN ('accept', 'reject', 'edit', 'add', 'delete', 'modify');
CREATE VIEW IF NOT EXISTS current_state AS
    SELECT decision_id, flag_id, sequence, action, payload, reviewer, decided_at
    FROM live_decisions l
    WHERE l.action NOT IN ('accept', 'reject', 'edit')
       OR l.decision_id = (SELECT max(c.decision_id) FROM flag_claims c
                           WHERE c.claimed = l.flag_id)
    ORDER BY decision_id;
CREATE TABLE IF NOT EXISTS rankings (
    ranking_id  INTEGER PRIMARY KEY AUTOINCREMENT,
    version     TEXT NOT NULL,
    decision_id INTEGER NOT NULL,
    labels      INTEGER NOT NULL,
    reviewer    TEXT NOT NULL,
    ranked_at   TEXT NOT NULL,
    flags       INTEGER NOT NULL,
    scores      BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS rankings_latest ON rankings(decision_id, ranking_id);
CREATE TRIGGER IF NOT EXISTS rankings_only_pruned BEFORE UPDATE ON rankings
WHEN length(new.scores) > 0 OR new.ranking_id IS NOT old.ranking_id
  OR new.version IS NOT old.version OR new.decision_id IS NOT old.decision_id
  OR new.labels IS NOT old.labels OR new.reviewer IS NOT old.reviewer
  OR new.ranked_at IS NOT old.ranked_at OR new.flags IS NOT old.flags
BEGIN SELECT RAISE(ABORT, 'the journal is append-only (scores can only be emptied)'); END;
CREATE TRIGGER IF NOT EXISTS rankings_no_delete BEFORE DELETE ON rankings
BEGIN SELECT RAISE(ABORT, 'the journal is append-only'); END;
"""

# Migrations: the statements that take a journal from schema N to N + 1, run in the opening
# transaction. Rows are never rewritten (the journal is append-only); views may change.
_MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: ("DROP VIEW IF EXISTS current_state",),
    2: (),  # 2 -> 3: _SCHEMA adds ``rankings``
    3: ("DROP TRIGGER IF EXISTS rankings_no_update",),  # _SCHEMA adds rankings_only_pruned
}
IDENTITY_COLUMNS = ("flag_id", "sequence", "frame", "kind", "gt_id", "left", "top", "width",
                    "height")


class JournalError(ValueError):
    """A journal that cannot be used: not a journal, wrong place, bad decision."""


class JournalMismatchError(JournalError):
    """The journal was made for other flags or another dataset's ground truth."""


@dataclass(frozen=True)
class RankingRecord:
    """One ranking of the queue as the journal holds it.

    ``scores``: the ranking's score of every flag in ascending ``flag_id`` order (float32, as
    stored); :meth:`by_flag` puts the flag ids on them."""

    ranking_id: int
    version: str
    decision_id: int
    labels: int
    reviewer: str
    ranked_at: str
    flags: int
    scores: np.ndarray

    def by_flag(self, flag_ids: Iterable[int]) -> pd.Series:
        """The scores indexed by flag id, given the flags' ids (those the journal is bound
        to); a ranking of another number of flags is refused."""
        ids = np.sort(np.asarray(list(flag_ids), dtype=np.int64))
        if len(ids) != len(self.scores):
            raise JournalError(f"ranking {self.ranking_id} scores {len(self.scores)} flags, "
                               f"the flags file has {len(ids)}")
        return pd.Series(self.scores.astype(np.float64), index=ids, name="score")


@dataclass(frozen=True)
class Decision:
    """One validated decision, ready to be appended."""

    action: str
    sequence: str
    flag_id: int | None
    payload: dict[str, Any]


def flags_identity(flags: pd.DataFrame) -> str:
    """sha256 over what each flag names (:data:`IDENTITY_COLUMNS`: id, sequence, frame, kind, GT
    box id, box), in ascending flag id order: the same for the scan's flags file and a ranked
    copy of it (other scores, other row order, a ``prior_score`` column), different as soon as
    one flag names another box."""
    table = flags[list(IDENTITY_COLUMNS)].sort_values("flag_id", kind="stable")
    digest = hashlib.sha256(f"flags-identity/1/{len(table)}\n".encode())
    for name in ("flag_id", "frame", "gt_id"):
        digest.update(table[name].to_numpy(np.int64).astype("<i8").tobytes())
    for name in ("left", "top", "width", "height"):
        digest.update(table[name].to_numpy(np.float64).astype("<f8").tobytes())
    for name in ("sequence", "kind"):
        digest.update("\0".join(table[name].astype(str).tolist()).encode() + b"\n")
    return digest.hexdigest()


def flags_file_identity(path: str | os.PathLike) -> str:
    """:func:`flags_identity` of a flags file."""
    from uavdt_refine.flags import read_flags

    return flags_identity(read_flags(path))


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def _number(payload: Mapping[str, Any], key: str, action: str) -> float:
    value = payload[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise JournalError(f"{action}: {key} must be a finite number, got {value!r}")
    return float(value)


def _integer(payload: Mapping[str, Any], key: str, action: str, minimum: int) -> int:
    value = payload[key]
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise JournalError(f"{action}: {key} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_keys(payload: Mapping[str, Any], action: str, required: Iterable[str],
                optional: Iterable[str]) -> None:
    required, allowed = set(required), set(required) | set(optional)
    missing = sorted(required - set(payload))
    if missing:
        raise JournalError(f"{action}: payload lacks {', '.join(missing)}")
    unknown = sorted(set(payload) - allowed)
    if unknown:
        raise JournalError(f"{action}: unknown payload keys {', '.join(unknown)}")


def _clean_box(payload: Mapping[str, Any], action: str, keys: Iterable[str]) -> dict[str, float]:
    box = {key: _number(payload, key, action) for key in keys if key in payload}
    for key in ("width", "height"):
        if key in box and box[key] <= 0:
            raise JournalError(f"{action}: {key} must be > 0, got {box[key]:g}")
    return box


_ATTRIBUTE_LIMITS = {"category": -1, "out_of_view": 0, "occlusion": 0}


def validate_decision(action: str, *, sequence: str, flag_id: int | None = None,
                      payload: Mapping[str, Any] | None = None) -> Decision:
    """Check one decision and return it normalised (numbers as float/int, no unknown keys).

    Raises :class:`JournalError` with a sentence naming the problem.
    """
    if action not in ACTIONS:
        raise JournalError(f"unknown action {action!r}; expected one of {', '.join(ACTIONS)}")
    try:
        check_sequence_name(sequence)
    except ValueError as error:
        raise JournalError(str(error)) from None
    if flag_id is not None:
        if isinstance(flag_id, bool) or not isinstance(flag_id, int) or flag_id < 0:
            raise JournalError(f"{action}: flag_id must be an integer >= 0, got {flag_id!r}")
        flag_id = int(flag_id)
    payload = dict(payload or {})
    attributes = tuple(_ATTRIBUTE_LIMITS)
    clean: dict[str, Any]
    if action in ("accept", "reject"):
        if flag_id is None:
            raise JournalError(f"{action} needs a flag_id")
        try:
            json.dumps(payload)
        except (TypeError, ValueError):
            raise JournalError(f"{action}: payload is not JSON-serialisable") from None
        clean = payload
    elif action == "edit":
        if flag_id is None:
            raise JournalError("edit needs a flag_id")
        _check_keys(payload, action, BOX_KEYS, ("id",) + attributes)
        clean = _clean_box(payload, action, BOX_KEYS)
        if "id" in payload:
            clean["id"] = _integer(payload, "id", action, 1)
    elif action == "add":
        _check_keys(payload, action, ("frame",) + BOX_KEYS, ("id",) + attributes)
        clean = {"frame": _integer(payload, "frame", action, 1),
                 **_clean_box(payload, action, BOX_KEYS)}
        if payload.get("id") is not None:
            clean["id"] = _integer(payload, "id", action, 1)
    elif action == "delete":
        _check_keys(payload, action, ("frame", "id"), ())
        clean = {"frame": _integer(payload, "frame", action, 1),
                 "id": _integer(payload, "id", action, 1)}
    elif action == "modify":
        _check_keys(payload, action, ("frame", "id"), BOX_KEYS + ("new_id",))
        clean = {"frame": _integer(payload, "frame", action, 1),
                 "id": _integer(payload, "id", action, 1),
                 **_clean_box(payload, action, BOX_KEYS)}
        if "new_id" in payload:
            clean["new_id"] = _integer(payload, "new_id", action, 1)
        if len(clean) == 2:
            raise JournalError("modify: give at least one of left, top, width, height, new_id")
    elif action == "note":
        _check_keys(payload, action, ("text",), ())
        if not isinstance(payload["text"], str) or not payload["text"].strip():
            raise JournalError("note: text must be a non-empty string")
        clean = {"text": payload["text"]}
    elif action in TRACK_ACTIONS:
        try:
            clean = validate_track_payload(action, payload)
        except TrackEditError as error:
            raise JournalError(str(error)) from None
    else:  # undo
        _check_keys(payload, action, ("decision_id",), ())
        clean = {"decision_id": _integer(payload, "decision_id", action, 1)}
    if action in ("edit", "add"):
        for key, minimum in _ATTRIBUTE_LIMITS.items():
            if payload.get(key) is not None:
                clean[key] = _integer(payload, key, action, minimum)
    return Decision(action=action, sequence=sequence, flag_id=flag_id, payload=clean)


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


class Journal:
    """An open review journal. Build it with :meth:`Journal.open`; safe to share between threads
    (one connection behind a lock) and between processes (SQLite locking, WAL)."""

    def __init__(self, path: Path, connection: sqlite3.Connection):
        self.path = path
        self._connection = connection
        self._lock = threading.Lock()

    # --- opening -----------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | os.PathLike, *, flags_path: str | os.PathLike, flags_sha256: str,
             gt_sha256: str, dataset_root: str | os.PathLike,
             flags_identity: str | None = None) -> Journal:
        """Create the journal at ``path``, or reopen it if it exists.

        A new journal records the flags' identity (``flags_identity``, see
        :func:`flags_identity`) and the checksums; an existing one must have been made for the
        same flags (the same identity, or without one the same flags file content,
        ``flags_sha256``) and the same ground truth (``gt_sha256``), else
        :class:`JournalMismatchError` says which differs. The journal must not lie inside
        ``dataset_root``: the source dataset is never written.
        """
        path = Path(path).expanduser().resolve()
        root = Path(dataset_root).expanduser().resolve()
        if _inside(path, root):
            raise JournalError(
                f"{path}: the journal must not be inside the source dataset {root}; "
                "put it next to the flags instead")
        if path.is_dir():
            raise JournalError(f"{path}: is a folder, not a journal file")
        if not path.parent.is_dir():
            raise JournalError(f"{path.parent}: no such folder for the journal")
        existed = path.exists() and path.stat().st_size > 0
        if existed:
            with open(path, "rb") as handle:
                if handle.read(16) != b"SQLite format 3\x00":
                    raise JournalError(f"{path}: not a review journal (not an SQLite file)")
        # Opening takes locks SQLite may refuse at once rather than wait for (switching a new
        # file to WAL while another process does the same): such a refusal is retried until
        # the busy timeout has passed. Once open, writes wait in SQLite's busy handler.
        deadline = time.monotonic() + BUSY_TIMEOUT_MS / 1000
        while True:
            connection = sqlite3.connect(path, timeout=BUSY_TIMEOUT_MS / 1000,
                                         isolation_level=None, check_same_thread=False)
            try:
                connection.execute(f"PRAGMA busy_timeout = {BUSY_TIMEOUT_MS}")
                mode = connection.execute("PRAGMA journal_mode = WAL").fetchone()[0]
                if mode.lower() != "wal":
                    raise JournalError(f"{path}: cannot switch SQLite to WAL mode (got {mode})")
                connection.execute("PRAGMA synchronous = FULL")
                connection.execute("PRAGMA foreign_keys = ON")
                journal = cls(path, connection)
                journal._initialise(flags_path=Path(flags_path).expanduser().resolve(),
                                    flags_sha256=flags_sha256, gt_sha256=gt_sha256,
                                    dataset_root=root, existed=existed,
                                    flags_identity=flags_identity)
                return journal
            except sqlite3.OperationalError as error:
                connection.close()
                if "locked" not in str(error) or time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
            except BaseException:
                connection.close()
                raise

    @classmethod
    def open_for(cls, path: str | os.PathLike, *, flags_path: str | os.PathLike,
                 dataset_root: str | os.PathLike, flags: pd.DataFrame | None = None
                 ) -> Journal:
        """:meth:`open`, computing the flags' identity, the checksums of the flags file and of
        the dataset's GT folder. ``flags``: the table already read from ``flags_path`` (any
        row order), so the identity is taken from it instead of reading the file again."""
        from uavdt_refine.checksums import file_sha256, gt_digest
        from uavdt_refine.layout import open_dataset

        dataset = open_dataset(dataset_root)
        return cls.open(path, flags_path=flags_path, flags_sha256=file_sha256(flags_path),
                        gt_sha256=gt_digest(dataset.gt_dir), dataset_root=dataset.root,
                        flags_identity=flags_file_identity(flags_path) if flags is None
                        else flags_identity(flags))

    def _initialise(self, *, flags_path: Path, flags_sha256: str, gt_sha256: str,
                    dataset_root: Path, existed: bool, flags_identity: str | None) -> None:
        with self._transaction() as cursor:
            tables = {row[0] for row in cursor.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            if existed and "meta" not in tables:
                raise JournalError(f"{self.path}: an SQLite file but not a review journal")
            if "meta" in tables:
                # checked before migrating, so a refused journal is left as it was
                meta = dict(cursor.execute("SELECT key, value FROM meta"))
                identity = self._check_bindings(meta, flags_path, flags_sha256, gt_sha256,
                                                dataset_root, flags_identity)
                self._migrate(cursor)
                if meta and "flags_identity" not in meta and identity is not None:
                    cursor.execute("INSERT INTO meta (key, value) VALUES ('flags_identity', ?)",
                                   (identity,))
            for statement in _SCHEMA.split(";\n"):
                if statement.strip():
                    cursor.execute(statement)
            meta = dict(cursor.execute("SELECT key, value FROM meta"))
            if not meta:
                wanted = {"schema": str(SCHEMA_VERSION), "flags_path": str(flags_path),
                          "flags_sha256": flags_sha256, "gt_sha256": gt_sha256,
                          "dataset_root": str(dataset_root), "created_at": _now()}
                if flags_identity is not None:
                    wanted["flags_identity"] = flags_identity
                cursor.executemany("INSERT INTO meta (key, value) VALUES (?, ?)", wanted.items())

    def _check_bindings(self, meta: dict[str, str], flags_path: Path, flags_sha256: str,
                        gt_sha256: str, dataset_root: Path,
                        flags_identity: str | None) -> str | None:
        """Refuse other flags or another ground truth; returns the journal's flags identity
        when it is known (to record it in an older journal that lacks it)."""
        if not meta:
            return None
        known = meta.get("flags_identity")
        if known is None and flags_identity is not None:
            if meta["flags_sha256"] == flags_sha256:
                known = flags_identity
            else:  # an older journal opened with a ranked copy: its own flags, if in place
                from uavdt_refine.checksums import file_sha256

                original = Path(meta["flags_path"])
                if original.is_file() and file_sha256(original) == meta["flags_sha256"]:
                    known = flags_file_identity(original)
        if known is not None and flags_identity is not None:
            if known != flags_identity:
                raise JournalMismatchError(
                    f"{self.path}: this journal was made for other flags: the flags' ids or "
                    f"boxes differ (journal {known[:12]}… from {meta['flags_path']}, given "
                    f"{flags_identity[:12]}… from {flags_path})")
        elif meta["flags_sha256"] != flags_sha256:
            raise JournalMismatchError(
                f"{self.path}: this journal was made for other flags: flags checksum differs "
                f"(journal {meta['flags_sha256'][:12]}… from {meta['flags_path']}, "
                f"given {flags_sha256[:12]}… from {flags_path})")
        if meta["gt_sha256"] != gt_sha256:
            raise JournalMismatchError(
                f"{self.path}: this journal was made for another dataset: ground-truth checksum "
                f"differs (journal {meta['gt_sha256'][:12]}… for {meta['dataset_root']}, "
                f"given {gt_sha256[:12]}… for {dataset_root})")
        return known

    def _migrate(self, cursor: sqlite3.Cursor) -> None:
        """Bring an older journal to :data:`SCHEMA_VERSION` inside the opening transaction (a
        failure rolls everything back); a newer one is refused."""
        row = cursor.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
        if row is None:
            return
        try:
            version = int(row[0])
        except ValueError:
            raise JournalError(f"{self.path}: journal schema {row[0]!r} is not a number") from None
        if version > SCHEMA_VERSION:
            raise JournalError(f"{self.path}: journal schema {version}, this version reads "
                               f"schema {SCHEMA_VERSION} and older; update uavdt-refine")
        if version == SCHEMA_VERSION:
            return
        while version < SCHEMA_VERSION:
            for statement in _MIGRATIONS[version]:
                cursor.execute(statement)
            version += 1
        cursor.execute("UPDATE meta SET value = ? WHERE key = 'schema'", (str(version),))

    def close(self) -> None:
        with self._lock:
            self._connection.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # --- writing -----------------------------------------------------------------------------

    class _Transaction:
        def __init__(self, journal: Journal):
            self.journal = journal

        def __enter__(self) -> sqlite3.Cursor:
            self.journal._lock.acquire()
            try:
                self.cursor = self.journal._connection.cursor()
                # IMMEDIATE takes the write lock up front, so the checks made inside the
                # transaction (undo targets) cannot be invalidated by another process.
                self.cursor.execute("BEGIN IMMEDIATE")
            except BaseException:
                self.journal._lock.release()
                raise
            return self.cursor

        def __exit__(self, exc_type: object, *rest: object) -> None:
            try:
                self.cursor.execute("COMMIT" if exc_type is None else "ROLLBACK")
            finally:
                self.cursor.close()
                self.journal._lock.release()

    def _transaction(self) -> Journal._Transaction:
        return Journal._Transaction(self)

    def record(self, action: str, *, reviewer: str, sequence: str, flag_id: int | None = None,
               payload: Mapping[str, Any] | None = None) -> int:
        """Append one decision and return its ``decision_id``; it is committed (on disk) when
        this returns. Raises :class:`JournalError` for an invalid decision."""
        return self.record_many([{"action": action, "sequence": sequence, "flag_id": flag_id,
                                  "payload": payload}], reviewer=reviewer)[0]

    def record_many(self, decisions: Iterable[Mapping[str, Any]], *, reviewer: str) -> list[int]:
        """Append several decisions in one transaction (all or none), e.g. accepting a whole
        group. Each item has keys ``action``, ``sequence`` and optionally ``flag_id``,
        ``payload`` and ``reviewer`` (who made that one, instead of ``reviewer``: a batch of
        decisions made elsewhere). Returns the decision ids in order."""
        checked, reviewers = [], []
        for item in decisions:
            unknown = set(item) - {"action", "sequence", "flag_id", "payload", "reviewer"}
            if unknown:
                raise JournalError(f"unknown decision fields: {', '.join(sorted(unknown))}")
            name = item.get("reviewer", reviewer)
            if not isinstance(name, str) or not name.strip():
                raise JournalError("reviewer must be a non-empty name")
            checked.append(validate_decision(item["action"], sequence=item["sequence"],
                                             flag_id=item.get("flag_id"),
                                             payload=item.get("payload")))
            reviewers.append(name.strip())
        if not isinstance(reviewer, str) or not reviewer.strip():
            raise JournalError("reviewer must be a non-empty name")
        if not checked:
            return []
        ids = []
        with self._transaction() as cursor:
            for decision, name in zip(checked, reviewers, strict=True):
                flag_id, undoes = decision.flag_id, None
                if decision.action == "undo":
                    undoes = decision.payload["decision_id"]
                    target = cursor.execute(
                        "SELECT action, flag_id, sequence FROM decisions WHERE decision_id = ?",
                        (undoes,)).fetchone()
                    if target is None:
                        raise JournalError(f"undo: no decision {undoes}")
                    if target[0] == "undo":
                        raise JournalError(
                            f"undo: decision {undoes} is itself an undo; record the decision "
                            "again instead")
                    if target[2] != decision.sequence:
                        raise JournalError(f"undo: decision {undoes} is for sequence "
                                           f"{target[2]}, not {decision.sequence}")
                    flag_id = target[1]
                cursor.execute(
                    "INSERT INTO decisions (flag_id, sequence, action, payload, reviewer, "
                    "decided_at, undoes) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (flag_id, decision.sequence, decision.action,
                     json.dumps(decision.payload, sort_keys=True), name, _now(),
                     undoes))
                ids.append(int(cursor.lastrowid))
        return ids

    def record_ranking(self, scores: pd.Series, *, version: str, decision_id: int,
                       labels: int, reviewer: str) -> int | None:
        """Record a ranking of the queue: ``scores`` indexed by ``flag_id`` (every flag once,
        finite), made by model ``version`` from the decisions up to ``decision_id`` with
        ``labels`` decided flags. Returns its ``ranking_id``, or None when the journal already
        holds a ranking from that decision or a later one (another app got there first: the
        latest wins, and an older ranking is not recorded after it), or the ranking in force is
        of the same ``version`` (the same model on the same labels: nothing new). The scores
        of this reviewer's rankings older than the latest :data:`RANKINGS_KEPT` are emptied
        in the same transaction."""
        if not isinstance(version, str) or not version.strip():
            raise JournalError("ranking: version must be a non-empty string")
        if not isinstance(reviewer, str) or not reviewer.strip():
            raise JournalError("reviewer must be a non-empty name")
        flag_ids = scores.index.to_numpy()
        if flag_ids.dtype.kind not in "iu" or len(np.unique(flag_ids)) != len(flag_ids):
            raise JournalError("ranking: scores must be indexed by distinct integer flag ids")
        values = scores.to_numpy(np.float64)
        if not np.isfinite(values).all():
            raise JournalError("ranking: every score must be finite")
        blob = values[np.argsort(flag_ids, kind="stable")].astype("<f4").tobytes()
        with self._transaction() as cursor:
            newer = cursor.execute("SELECT 1 FROM rankings WHERE decision_id >= ? LIMIT 1",
                                   (int(decision_id),)).fetchone()
            in_force = cursor.execute("SELECT version FROM rankings ORDER BY decision_id DESC, "
                                      "ranking_id DESC LIMIT 1").fetchone()
            if newer is not None or (in_force is not None and in_force[0] == version):
                return None
            cursor.execute(
                "INSERT INTO rankings (version, decision_id, labels, reviewer, ranked_at, flags, "
                "scores) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (version, int(decision_id), int(labels), reviewer.strip(), _now(),
                 len(values), blob))
            ranking_id = int(cursor.lastrowid)
            cursor.execute(
                "UPDATE rankings SET scores = X'' WHERE reviewer = ? AND length(scores) > 0 "
                "AND ranking_id NOT IN (SELECT ranking_id FROM rankings WHERE reviewer = ? "
                "ORDER BY ranking_id DESC LIMIT ?)",
                (reviewer.strip(), reviewer.strip(), RANKINGS_KEPT))
            return ranking_id

    # --- reading -----------------------------------------------------------------------------

    def labels_snapshot(self) -> tuple[int, pd.DataFrame]:
        """The latest decision id and :meth:`effective_decisions` read in one snapshot, so a
        ranking can say exactly which decisions it learnt from."""
        with self._lock:
            cursor = self._connection.cursor()
            try:
                cursor.execute("BEGIN")
                latest = cursor.execute(
                    "SELECT coalesce(max(decision_id), 0) FROM decisions").fetchone()[0]
                rows = cursor.execute("SELECT * FROM current_state").fetchall()
                cursor.execute("COMMIT")
            finally:
                cursor.close()
        return int(latest), _decisions_table(rows, EFFECTIVE_COLUMNS)

    def label_decisions_since(self, decision_id: int) -> int:
        """How many decisions after ``decision_id`` can change a flag's label (accept, reject,
        edit, track edits and undos; not notes or GT box edits)."""
        marks = ", ".join("?" * len(LABEL_ACTIONS))
        return int(self._query(f"SELECT count(*) FROM decisions WHERE decision_id > ? "
                               f"AND action IN ({marks})",
                               (int(decision_id), *LABEL_ACTIONS))[0][0])

    def latest_ranking_id(self) -> int:
        """The newest ranking id (0 without rankings): a cheap check for a new ranking."""
        return int(self._query("SELECT coalesce(max(ranking_id), 0) FROM rankings")[0][0])

    def latest_ranking(self) -> RankingRecord | None:
        """The ranking in force: the one from the latest decision (then the newest), with its
        scores; None before the first ranking."""
        rows = self._query(f"SELECT {', '.join(RANKING_COLUMNS)}, scores FROM rankings "
                           "ORDER BY decision_id DESC, ranking_id DESC LIMIT 1")
        if not rows:
            return None
        *fields, blob = rows[0]
        scores = np.frombuffer(blob, dtype="<f4").copy()
        if len(scores) != fields[-1]:
            raise JournalError(f"{self.path}: ranking {fields[0]} holds {len(scores)} scores "
                               f"for {fields[-1]} flags")
        return RankingRecord(*fields, scores=scores)

    def rankings(self) -> pd.DataFrame:
        """Every ranking recorded, oldest first, without the scores (``RANKING_COLUMNS``, and
        ``scores_kept``: False once its scores were emptied)."""
        rows = self._query(f"SELECT {', '.join(RANKING_COLUMNS)}, length(scores) > 0 "
                           "FROM rankings ORDER BY ranking_id")
        table = pd.DataFrame(rows, columns=[*RANKING_COLUMNS, "scores_kept"])
        return table.astype({"scores_kept": bool})

    def _query(self, sql: str, parameters: tuple = ()) -> list[tuple]:
        with self._lock:
            return self._connection.execute(sql, parameters).fetchall()

    def latest_decision_id(self) -> int:
        """The newest decision id (0 for an empty journal): a cheap check for news."""
        return int(self._query("SELECT coalesce(max(decision_id), 0) FROM decisions")[0][0])

    def meta(self) -> dict[str, Any]:
        """flags_path, flags_sha256, gt_sha256, dataset_root, created_at, schema and (schema 4,
        or an older journal once opened with its flags) flags_identity."""
        meta: dict[str, Any] = dict(self._query("SELECT key, value FROM meta"))
        meta["schema"] = int(meta["schema"])
        return meta

    def history(self, flag_id: int | None = None, *, since: int = 0) -> pd.DataFrame:
        """Every decision (of one flag, if given; after decision ``since``, if given) in order,
        undos and notes included; ``undone`` tells whether a later undo cancelled it."""
        sql = ("SELECT d.decision_id, d.flag_id, d.sequence, d.action, d.payload, d.reviewer, "
               "d.decided_at, EXISTS (SELECT 1 FROM decisions u WHERE u.undoes = d.decision_id) "
               "FROM decisions d WHERE d.decision_id > ?")
        parameters: tuple = (since,)
        if flag_id is not None:
            sql += " AND d.flag_id = ?"
            parameters += (int(flag_id),)
        rows = self._query(sql + " ORDER BY d.decision_id", parameters)
        table = _decisions_table(rows, HISTORY_COLUMNS)
        table["undone"] = table["undone"].astype(bool)
        return table

    def effective_decisions(self) -> pd.DataFrame:
        """The current state: per flag the latest not-undone accept / reject / edit (unless a
        later track edit decided the flag), plus every not-undone add / delete / modify and
        track edit, in decision order (notes and undos excluded).
        ``flag_id`` is -1 where a decision has none."""
        rows = self._query("SELECT * FROM current_state")
        return _decisions_table(rows, EFFECTIVE_COLUMNS)

    def flag_status(self) -> dict[int, str]:
        """flag_id -> effective action for every decided flag: accept / reject / edit, or the
        track edit (merge, extend, ...) that decided it last."""
        rows = self._query(
            "SELECT c.claimed, d.action FROM flag_claims c JOIN decisions d "
            "ON d.decision_id = c.decision_id "
            "WHERE c.decision_id = (SELECT max(o.decision_id) FROM flag_claims o "
            "WHERE o.claimed = c.claimed)")
        return {int(flag_id): action for flag_id, action in rows}


def _decisions_table(rows: list[tuple], columns: tuple[str, ...]) -> pd.DataFrame:
    table = pd.DataFrame(rows, columns=list(columns))
    table["decision_id"] = table["decision_id"].astype("int64")
    table["flag_id"] = table["flag_id"].fillna(-1).astype("int64")
    table["payload"] = [json.loads(text) for text in table["payload"]]
    for name in ("sequence", "action", "reviewer", "decided_at"):
        table[name] = table[name].astype("string")
    return table
