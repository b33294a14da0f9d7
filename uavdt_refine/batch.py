"""A review journal without the browser: decisions imported from a CSV file
(``uavdt-refine journal import``) and the flags re-ranked from the journal
(``uavdt-refine rank``).

Both open the inputs and the journal exactly as the review app does
(:meth:`~uavdt_refine.review.state.ReviewData.load`,
:meth:`~uavdt_refine.review.state.ReviewData.open_journal`): the same flags checks, the same
binding of a journal to the flags and the dataset's GT, the same refusals. A ranked copy of the
flags (``rank``'s output) opens the journal of the flags it was ranked from, and is ranked from
its ``prior_score`` (the scan's), as the flags themselves would be.

The decisions CSV (``DECISIONS_COLUMNS``): a header line, then one row per decision with
``flag_id`` (a flag of the flags file), ``action`` (``accept`` or ``reject``), ``reviewer``
(the name recorded with it, as the app records it) and an optional ``note`` (recorded as the
app records a note on the flag). Rows are recorded in file order, all in one transaction.
"""

from __future__ import annotations

import csv
import io
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sftrack.io import InputError
from uavdt_refine.ranking import RankConfig

DECISIONS_COLUMNS = ("flag_id", "action", "reviewer")
OPTIONAL_COLUMNS = ("note",)
IMPORT_ACTIONS = ("accept", "reject")


def _load(root: str | os.PathLike, flags_path: str | os.PathLike):
    from uavdt_refine.review.state import ReviewData

    return ReviewData.load(root, flags_path, proposals=False)


def read_decisions_csv(path: str | os.PathLike, flags: pd.DataFrame) -> list[dict[str, Any]]:
    """The decisions of a CSV file, checked against ``flags``: items for
    :meth:`~uavdt_refine.journal.Journal.record_many` (a note row after its decision). Raises
    :class:`InputError` naming the line and the value of the first bad row."""
    from uavdt_refine.journal import JournalError, validate_decision
    from uavdt_refine.review.decisions import MAX_REVIEWER_LENGTH

    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "decisions file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, None, f"cannot read the decisions file: {error}") from None
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        header = next(reader, None)
    except csv.Error as error:
        raise InputError(path, 1, f"malformed CSV: {error}") from None
    if header is None:
        raise InputError(path, None, "empty file; expected the header line "
                         + ",".join(DECISIONS_COLUMNS))
    header = [name.strip() for name in header]
    missing = [name for name in DECISIONS_COLUMNS if name not in header]
    if missing:
        raise InputError(path, 1, f"the header lacks the column(s) {', '.join(missing)}",
                         ",".join(header))
    unknown = [name for name in header if name not in DECISIONS_COLUMNS + OPTIONAL_COLUMNS]
    duplicated = sorted({name for name in header if header.count(name) > 1})
    if unknown or duplicated:
        raise InputError(path, 1, "unknown or repeated column(s) "
                         f"{', '.join(unknown + duplicated)}; expected "
                         f"{','.join(DECISIONS_COLUMNS)}[,note]", ",".join(header))
    column = {name: header.index(name) for name in header}
    sequence_of = pd.Series(flags["sequence"].astype(str).to_numpy(),
                            index=flags["flag_id"].to_numpy())
    items: list[dict[str, Any]] = []
    seen: dict[int, int] = {}
    while True:
        try:
            row = next(reader, None)
        except csv.Error as error:
            raise InputError(path, reader.line_num, f"malformed CSV: {error}") from None
        if row is None:
            break
        line = reader.line_num
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise InputError(path, line, f"{len(row)} fields, the header has {len(header)}",
                             ",".join(row))
        value = {name: row[index].strip() for name, index in column.items()}
        try:
            flag_id = int(value["flag_id"])
        except ValueError:
            raise InputError(path, line, "flag_id must be an integer",
                             value["flag_id"]) from None
        if flag_id not in sequence_of.index:
            raise InputError(path, line, "no flag with this flag_id in the flags file", flag_id)
        if flag_id in seen:
            raise InputError(path, line, f"flag {flag_id} is decided twice in this file (line "
                             f"{seen[flag_id]} too)", flag_id)
        seen[flag_id] = line
        action = value["action"]
        if action not in IMPORT_ACTIONS:
            raise InputError(path, line, f"unknown action; expected one of "
                             f"{', '.join(IMPORT_ACTIONS)}", action)
        reviewer = value["reviewer"]
        if not reviewer or len(reviewer) > MAX_REVIEWER_LENGTH:
            raise InputError(path, line, "reviewer must be a name of 1 to "
                             f"{MAX_REVIEWER_LENGTH} characters", reviewer)
        sequence = str(sequence_of[flag_id])
        try:
            validate_decision(action, sequence=sequence, flag_id=flag_id)
        except JournalError as error:
            raise InputError(path, line, str(error), action) from None
        items.append({"action": action, "sequence": sequence, "flag_id": flag_id,
                      "reviewer": reviewer})
        note = value.get("note", "")
        if note:
            items.append({"action": "note", "sequence": sequence, "flag_id": flag_id,
                          "payload": {"text": note}, "reviewer": reviewer})
    return items


@dataclass(frozen=True)
class ImportResult:
    journal: Path
    created: bool
    decisions: int
    notes: int


def import_decisions(root: str | os.PathLike, flags_path: str | os.PathLike,
                     journal_path: str | os.PathLike,
                     decisions_path: str | os.PathLike) -> ImportResult:
    """The ``uavdt-refine journal import`` workflow: check every row first, then open (or
    create) the journal as the app does and record all rows in one transaction. Nothing is
    written when any row or the journal's binding is refused."""
    data = _load(root, flags_path)
    items = read_decisions_csv(decisions_path, data.flags)
    journal_path = Path(journal_path).expanduser()
    created = not (journal_path.exists() and journal_path.stat().st_size > 0)
    with data.open_journal(journal_path) as journal:
        journal.record_many(items, reviewer=items[0]["reviewer"] if items else "import")
        path = journal.path
    notes = sum(item["action"] == "note" for item in items)
    return ImportResult(journal=path, created=created, decisions=len(items) - notes,
                        notes=notes)


def scan_flags(flags: pd.DataFrame, flags_path: str | os.PathLike) -> pd.DataFrame:
    """The flags to rank, by flag id, with the scan's scores: ``flags`` (read from
    ``flags_path``) as they are, or, for a ranked copy (a file with a ``prior_score`` column),
    with ``score`` set back to its ``prior_score``; so a ranking of the copy is the ranking of
    the scan's flags (the same scores and version)."""
    import pyarrow.parquet

    flags = flags.sort_values("flag_id", kind="stable", ignore_index=True)
    path = Path(flags_path)
    if path.suffix != ".parquet" or "prior_score" not in pyarrow.parquet.read_schema(path).names:
        return flags
    prior = pd.read_parquet(path, columns=["flag_id", "prior_score"]).set_index("flag_id")
    values = prior["prior_score"].reindex(flags["flag_id"]).to_numpy(dtype=float)
    if not ((values >= 0) & (values <= 1)).all():
        raise InputError(path, None, "prior_score must lie in [0, 1] for every flag")
    return flags.assign(score=values)


def write_parquet_atomically(table: pd.DataFrame, path: Path) -> None:
    """``table`` to ``path`` through a temporary file in the same folder and a rename."""
    import pyarrow as pa
    import pyarrow.parquet

    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp",
                                         dir=path.parent)
    os.close(handle)
    try:
        pyarrow.parquet.write_table(pa.Table.from_pandas(table, preserve_index=False),
                                    temporary)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def rank_from_journal(root: str | os.PathLike, flags_path: str | os.PathLike,
                      journal_path: str | os.PathLike, out_path: str | os.PathLike,
                      config: RankConfig | None = None,
                      detections: str | os.PathLike | None = None, jobs: int = 1,
                      images: bool = False):
    """The ``uavdt-refine rank`` workflow: the journal's decisions as labels, every flag
    rescored (:func:`~uavdt_refine.ranking.rank_flags`, with ``config``, its features
    measured in the dataset with ``detections``: see
    :func:`~uavdt_refine.rank_features.detections_folder`, in ``jobs`` worker processes;
    ``images``: the image cues in the root's frames too),
    written to ``out_path`` in the new queue order (score, then sequence, frame, flag id).
    Returns the :class:`~uavdt_refine.ranking.Ranking`."""
    from uavdt_refine.rank_features import MeasuredFeatures
    from uavdt_refine.ranking import flag_features, labels_from_decisions, rank_flags

    data = _load(root, flags_path)
    journal_path = Path(journal_path).expanduser()
    if not journal_path.is_file():
        raise InputError(journal_path, None, "journal not found (a review or 'uavdt-refine "
                         "journal import' makes one)")
    out_path = Path(out_path).expanduser().resolve()
    if out_path == data.flags_path:
        raise InputError(out_path, None, "--out must not overwrite the flags file")
    if out_path.is_relative_to(data.dataset.root):
        raise InputError(out_path, None, "--out must lie outside the source dataset "
                         f"{data.dataset.root}")
    flags = scan_flags(data.flags, data.flags_path)
    # The workers measure the dataset while this process reads the journal and the flags'
    # evidence.
    with MeasuredFeatures.start(data.dataset, flags, detections, jobs=jobs,
                                scan_summary=data.flags_path.parent / "summary.json"
                                ) as measuring:
        with data.open_journal(journal_path) as journal:
            decisions = journal.effective_decisions()
        try:
            labels = labels_from_decisions(flags, decisions)
        except ValueError as error:
            raise InputError(journal_path, None, str(error)) from None
        features = flag_features(flags, data.dataset, detections, images=images,
                                 measuring=measuring)
    ranking = rank_flags(flags, labels, config=config, features=features)
    table = ranking.table.sort_values(["score", "sequence", "frame", "flag_id"],
                                      ascending=[False, True, True, True], kind="stable",
                                      ignore_index=True)
    write_parquet_atomically(table, out_path)
    return ranking


def format_rank_summary(summary: dict[str, Any], config: RankConfig | None = None) -> str:
    """The stderr lines of ``uavdt-refine rank`` (``config``: the settings it ranked with)."""
    config = config or RankConfig()
    labels = "; ".join(f"{kind} {counts['real']} real, {counts['not_real']} not"
                       for kind, counts in summary["labels"].items()) or "none"
    top = summary["top"]
    checks = "; ".join(
        f"{name} " + (f"refit, {check['weight']:g} of its change" if check["refit"]
                      else "scan scores kept")
        + (f" (held-out AUC {check['refit_auc']:.3f} against the scan's {check['scan_auc']:.3f}, "
           f"gain needed {check['needed_gain']:.3f})" if "refit_auc" in check
           else " (rejects alone)" if check["refit"] else "")
        for name, check in summary.get("families", {}).items() if check["groups"]) or "none"
    return (f"model {summary['version']}\n"
            f"families: {checks}\n"
            f"labels used: {labels}\n"
            f"undecided flags: {summary['undecided']} (a kind with fewer than "
            f"{config.min_groups} decided groups keeps the scan's score)\n"
            f"top {top['size']} of the undecided queue: {top['new_in_top']} new, median "
            f"{top['median_places_moved']:g} places moved")
