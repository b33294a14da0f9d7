"""How much sooner a review finds the real errors when the queue is re-ranked from its decisions.

    .venv/bin/python tools/bench_active_review.py [--families default,fixed-sources,\
        skipped-parked,tiny-noisy,confident-small,synthetic] [--queues scan,scan-all,\
        prior-all,plain] [--split train|test] [--quick] [--injection-seed N] [--work DIR]
    .venv/bin/python tools/bench_active_review.py --speed [--work DIR]

A simulated reviewer decides the flags by the truth of the semi-real and synthetic sets
(``tools/bench_scan_quality.py``: its datasets, its scans and its matching of flags to the
injected errors). The queues (``--queues``), each in the review app's order:

- ``scan``: the scan's output at its default operating point (the score floors of the default
  settings; every excluded flag): a strong ranking;
- ``scan-all``: every candidate the scan scored, no floor (``min_missing_score`` /
  ``min_removal_score`` 0), so the queue's tail is mostly false flags;
- ``prior-all``: the same with ``rules.scorer = prior`` (the scan's prior model for missing
  stretches instead of the model it learns from the dataset; a scan of its own, cached as
  ``WORK/out/<dataset>_prior``): a weak ranking;
- ``plain``: the plain tracker flagger's whole output, whose scores are all 1: a flagger that
  ranks nothing.

The reviewer works from the top, a whole group at a time as in the app (each flag of the group
accepted when it is a real error, rejected otherwise; flags the truth counts neither way are
rejected and left out of the figures), in batches of ``--batch`` flags, or ``--grow`` times the
flags decided so far when that is more (so a queue of 100k flags is re-ranked some 60 times,
not 1,000). After each batch the queue is re-ranked (``labels_from_decisions``, ``rank_flags``)
from the decisions as the journal's ``effective_decisions`` would give them (built here, not
read back from SQLite; the first batch goes into a real journal as well and its labels are
checked to be the same; ``--journal``: every batch through a real journal). The static run
reviews the queue's own order.

Figures, per family and queue, static next to re-ranked:

- real errors found (flags that are real errors, decided) after N flags reviewed;
- flags reviewed before 90% of the real errors in the queue are found;
- the AP of the undecided remainder after ``--ap-after`` decisions, for the kinds that add a box
  (missing, gap, excluded) and for those that remove one (out_of_span, spurious, duplicate):
  the flags still undecided, ranked by their score at that point, against their truth. Three
  figures: the static run's remainder by the scan's score and by a model refitted on the static
  run's decisions (the same flags ranked two ways), and the re-ranked run's own remainder (other
  flags: a re-ranking that finds the easy errors sooner leaves a harder remainder);
- the ceiling of the re-ranked run's remainder: its AP in the best order that gives a group's
  flags one score (the groups by their share of real errors; 1 where no group mixes real
  errors and false flags);
- the issue's targets against them: additions remainder AP (re-ranked run) >= static + 0.05
  ("impossible" where the ceiling is below that), removals remainder AP never lower; per
  queue, the worst family's change in flags to 90%.

The model's label-free features (``flag_features``, measured in the family's dataset as
``uavdt-refine rank --images`` measures them: the image cues where the family has frames) are
computed once per queue, for both runs.

``--speed``: ``uavdt-refine journal import`` and ``uavdt-refine rank`` (the commands, in a
subprocess each; wall and CPU seconds, the workers' included) on the default family's queue
over all 50 sequences (train and test scans joined, and their detections, with the
``summary.json`` a scan of the 50 writes of the detections' conventions beside the flags),
``rank`` once more without that summary (the conventions learnt again), against the same run's
floor of reading the flags and writing them back; the features and ``rank_flags`` in process;
and whether the ``rank`` runs give the same bytes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_scan_quality import (  # noqa: E402
    family_list,
    family_root,
    scan_config,
    scan_once,
)
from scan_truth import DEFAULT_GT, curve, match_parts  # noqa: E402

from uavdt_refine.flags import read_flags, write_flags  # noqa: E402
from uavdt_refine.journal import Journal  # noqa: E402
from uavdt_refine.ranking import (  # noqa: E402
    FlagFeatures,
    RankConfig,
    flag_features,
    labels_from_decisions,
    rank_flags,
)
from uavdt_refine.scan import ScanConfig, run_scan  # noqa: E402

REVIEWER = "simulated"
CHECKPOINTS = (500, 1000, 2000, 5000, 10000)
ERROR_SHARE = 0.9
QUEUES = ("scan", "scan-all", "prior-all", "plain")
TARGET_GAIN = 0.05
AP_DIGITS = 9


def reviewer_queue(args: argparse.Namespace, family: str, split: str, queue: str = "scan"
                   ) -> tuple[Path, Path, pd.DataFrame]:
    """(dataset root, the queue's flags file, per flag: ``real``, ``counted``, ``part``). The
    scans and the plain flagger's flags are the families table's, reused when they exist."""
    defaults = ScanConfig()
    root, images, _ = family_root(args.work, family, split, args.quick, args.gt,
                                  args.injection_seed)
    if queue == "plain":
        from plain_flagger import plain_flags

        out, images = args.work / "out" / f"{root.name}_plain", False
        if not (out / "flags.parquet").is_file():
            write_flags(plain_flags(root), out)
    elif queue == "prior-all":
        out = args.work / "out" / f"{root.name}_prior"
        if not (out / "flags.parquet").is_file():
            prior = dataclasses.replace(defaults, rules=dataclasses.replace(
                defaults.rules, scorer="prior"))
            summary = run_scan(root, out, use_images=images, jobs=args.jobs,
                               config=scan_config(prior), progress=False, report=False)
            if summary["failed"]:
                print(f"{family}: failed sequences {summary['failed']}", file=sys.stderr)
                raise SystemExit(1)
    else:
        out = args.work / "out" / f"{root.name}{'_images' if images else ''}"
        if not (out / "flags.parquet").is_file():
            out, summary, _ = scan_once(args, defaults, family, root, images)
            if summary["failed"]:
                raise SystemExit(1)
    flags = read_flags(out / "flags.parquet")
    truth = []
    for name, part in match_parts(root, flags, defaults.rules, images).items():
        rows = part["rows"]
        # the raw score: excluded flags have no floor and rank by their own score in the app
        raw = flags.set_index("flag_id").loc[rows["flag_id"], "score"].to_numpy()
        in_queue = ((raw >= part["threshold"]) | (rows["kind"] == "excluded").to_numpy()
                    | queue.endswith("-all"))
        truth.append(pd.DataFrame({"flag_id": rows["flag_id"].to_numpy(), "part": name,
                                   "real": part["correct"] & ~part["neutral_hit"],
                                   "counted": ~part["neutral_hit"]})[in_queue])
    truth = pd.concat(truth, ignore_index=True).set_index("flag_id").sort_index()
    queue_dir = args.work / "active" / f"{out.name}_{queue}"
    queue_path, _ = write_flags(flags[flags["flag_id"].isin(truth.index)], queue_dir)
    truth.to_parquet(queue_dir / "truth.parquet")
    return root, queue_path, truth


def queue_order(flags: pd.DataFrame, scores: np.ndarray) -> np.ndarray:
    """Queue positions in the review app's order (score, then sequence, frame, flag id)."""
    return np.lexsort((flags["flag_id"].to_numpy(), flags["frame"].to_numpy(),
                       flags["sequence"].astype(str).to_numpy(), -scores))


def remainder_ap(scores: np.ndarray, real: np.ndarray, chosen: np.ndarray) -> float:
    """AP of the chosen flags ranked by score against their truth (each real flag found at its
    own score)."""
    scores, real = scores[chosen], real[chosen]
    return curve(scores, real, scores[real])["ap"]


def ceiling_ap(groups: np.ndarray, real: np.ndarray, chosen: np.ndarray) -> float:
    """The AP of the best order of the chosen flags that gives a group's flags one score (the
    app shows and decides a group together): the groups by their share of real errors. Below
    1 where groups mix real errors and false flags; 1 where none does."""
    scores = np.zeros(len(real))
    scores[chosen] = pd.Series(real[chosen].astype(np.float64)).groupby(
        groups[chosen]).transform("mean").to_numpy()
    return remainder_ap(scores, real, chosen)


def direct_decisions(flag_ids: list[int], actions: list[str]) -> pd.DataFrame:
    """The simulated decisions as ``Journal.effective_decisions`` gives them: one live decision
    per flag (the reviewer never undoes or decides a flag twice), ids in the order made."""
    return pd.DataFrame({"decision_id": np.arange(1, len(flag_ids) + 1, dtype=np.int64),
                         "flag_id": np.asarray(flag_ids, dtype=np.int64),
                         "action": actions, "payload": [None] * len(flag_ids)})


def simulate(root: Path, flags_path: Path, truth: pd.DataFrame, rerank: bool,
             args: argparse.Namespace, features: FlagFeatures) -> dict:
    """One simulated review (see the module docstring): the order flags were decided in, the
    remainder APs after ``args.ap_after`` decisions, the re-ranking time. ``features``:
    :func:`flag_features` of the queue's flags, measured in ``root``."""
    flags = read_flags(flags_path)
    flag_ids = flags["flag_id"].to_numpy()
    real = truth.loc[flag_ids, "real"].to_numpy()
    counted = truth.loc[flag_ids, "counted"].to_numpy()
    part = truth.loc[flag_ids, "part"].to_numpy()
    groups = flags["group"].to_numpy()
    sequences = flags["sequence"].astype(str).to_numpy()
    members = pd.Series(np.arange(len(flags))).groupby(groups).apply(np.asarray).to_dict()
    scores = flags["score"].to_numpy(np.float64)
    decided = np.zeros(len(flags), dtype=bool)
    order: list[int] = []
    actions: list[str] = []
    ap: dict[str, float] = {}
    goal = ERROR_SHARE * real.sum()
    rank_seconds = []
    positions = queue_order(flags, scores)
    with tempfile.TemporaryDirectory() as folder:
        journal = Journal.open_for(Path(folder) / "review.db", flags_path=flags_path,
                                   dataset_root=root)
        with journal:

            def labels_now() -> pd.Series:
                if args.journal:
                    return labels_from_decisions(flags, journal.effective_decisions())
                return labels_from_decisions(flags, direct_decisions(
                    flag_ids[np.asarray(order)].tolist(), actions))

            while not decided.all():
                size = max(args.batch, int(args.grow * len(order))) if rerank else args.batch
                batch: list[int] = []
                for position in positions[~decided[positions]]:
                    if len(batch) >= size:
                        break
                    if not decided[position]:
                        todo = [p for p in members[groups[position]] if not decided[p]]
                        batch += todo
                        decided[todo] = True
                made = ["accept" if real[p] else "reject" for p in batch]
                if args.journal or not order:
                    journal.record_many([{"action": action, "sequence": sequences[p],
                                          "flag_id": int(flag_ids[p])}
                                         for p, action in zip(batch, made, strict=True)],
                                        reviewer=REVIEWER)
                order += batch
                actions += made
                if len(order) == len(batch) and not args.journal:
                    # the labels built here are the journal's: checked on the first batch
                    if not labels_now().equals(labels_from_decisions(
                            flags, journal.effective_decisions())):
                        raise AssertionError("direct decisions give other labels than the "
                                             "journal's")
                if rerank:
                    started = time.perf_counter()
                    scores = rank_flags(flags, labels_now(), features=features,
                                        config=args.rank_config).table[
                        "score"].to_numpy()
                    positions = queue_order(flags, scores)
                    rank_seconds.append(time.perf_counter() - started)
                if len(order) >= args.ap_after and not ap:
                    refit = scores
                    if not rerank:
                        # the same remainder, ranked by a model fitted on its decisions
                        refit = rank_flags(flags, labels_now(), features=features,
                                           config=args.rank_config).table[
                            "score"].to_numpy()
                    for name in ("missing", "removal"):
                        chosen = ~decided & counted & (part == name)
                        ap[name] = remainder_ap(scores, real, chosen)
                        ap[f"{name} refit"] = remainder_ap(refit, real, chosen)
                        ap[f"{name} ceiling"] = ceiling_ap(groups, real, chosen)
                if ap and real[order].sum() >= goal:
                    break
    found = np.cumsum(real[np.asarray(order)])
    return {"found": found, "to_goal": int(np.searchsorted(found, goal) + 1), "ap": ap,
            "rank_seconds": rank_seconds, "order": np.asarray(order)}


def cell(value: float) -> str:
    return "-" if value != value else f"{value:.3f}"


def targets(static: dict, ranked: dict) -> str:
    """The issue's remainder-AP targets for one row: additions +0.05 (met, missed, or
    impossible where the ceiling of the re-ranked run's remainder is below the static AP +
    0.05), removals never lower."""
    # The same AP summed in another order (equal-scored flags of another tie order) differs
    # in the last bits: compared at AP_DIGITS decimals.
    add, add_ranked, rem, rem_ranked = (round(run["ap"].get(name, np.nan), AP_DIGITS)
                                        for name in ("missing", "removal")
                                        for run in (static, ranked))
    if add != add or add_ranked != add_ranked:
        additions = "-"
    elif add_ranked >= add + TARGET_GAIN:
        additions = "met"
    elif ranked["ap"]["missing ceiling"] < add + TARGET_GAIN:
        additions = "impossible"
    else:
        additions = "missed"
    removals = ("-" if rem != rem or rem_ranked != rem_ranked
                else "kept" if rem_ranked >= rem else "LOWER")
    return f"{additions} / {removals}"


def ap_cells(static: dict, ranked: dict, name: str) -> list[str]:
    """Static / refit / re-ranked remainder AP and the ceiling of the re-ranked run's
    remainder, for one part."""
    return [cell(static["ap"].get(name, np.nan)), cell(static["ap"].get(f"{name} refit", np.nan)),
            cell(ranked["ap"].get(name, np.nan)), cell(ranked["ap"].get(f"{name} ceiling",
                                                                         np.nan))]


def run_families(args: argparse.Namespace) -> int:
    rows = []
    for family in args.families:
        for queue in args.queues:
            root, flags_path, truth = reviewer_queue(args, family, args.split, queue)
            runs = {}
            started = time.perf_counter()
            features = flag_features(read_flags(flags_path), root, images=True)
            feature_seconds = time.perf_counter() - started
            for label, rerank in (("static", False), ("re-ranked", True)):
                started = time.perf_counter()
                runs[label] = simulate(root, flags_path, truth, rerank, args, features)
                runs[label]["seconds"] = time.perf_counter() - started
            real = int(truth["real"].sum())
            static, ranked = runs["static"], runs["re-ranked"]
            print(f"{family}, {queue}: {len(truth)} flags, {real} real errors; features "
                  f"{feature_seconds:.1f} s, static run "
                  f"{static['seconds']:.1f} s, re-ranked run {ranked['seconds']:.1f} s "
                  f"({len(ranked['rank_seconds'])} rankings, median "
                  f"{np.median(ranked['rank_seconds']):.3f} s)", file=sys.stderr)
            rows.append((family, queue, len(truth), real, static, ranked))
            print(f"  flags to 90%: static {static['to_goal']}, re-ranked {ranked['to_goal']}; "
                  "remainder AP static / refitted on the same remainder / re-ranked run / "
                  "its ceiling: " + ", ".join(f"{name} {' / '.join(ap_cells(static, ranked, name))}"
                                              for name in ("missing", "removal")),
                  file=sys.stderr, flush=True)
    seeded = f", injection seed {args.injection_seed}" if args.injection_seed else ""
    print(f"\n{args.split} split{' (quick)' if args.quick else ''}{seeded}; queues: "
          f"{', '.join(args.queues)} (see the module docstring); batches of {args.batch} "
          f"flags or {args.grow:.0%} of the "
          f"flags decided; 'fewest': flags to 90% if every real error came first; AP of the "
          f"undecided remainder after {args.ap_after} decisions: the static run's remainder by "
          "the queue's score ('static') and by a model fitted on its decisions ('refit'), and "
          "the re-ranked run's own remainder, and the ceiling of that remainder (its groups "
          "in the best order: by their share of real errors); targets: additions AP +0.05 "
          "(impossible where the ceiling is below it) / removals AP not lower, re-ranked run "
          "against static\n")
    print("| family | queue | flags | real | flags to 90%: static | re-ranked | change | "
          "fewest | add. AP: static | refit | re-ranked | ceiling | rem. AP: static | refit | "
          "re-ranked | ceiling | targets |")
    print("|" + " --- |" * 17)
    for family, queue, total, real, static, ranked in rows:
        change = ranked["to_goal"] / static["to_goal"] - 1
        print(f"| {family} | {queue} | {total:,} | {real:,} | {static['to_goal']:,} | "
              f"{ranked['to_goal']:,} | {change:+.1%} | {int(np.ceil(ERROR_SHARE * real)):,} | "
              + " | ".join(" | ".join(ap_cells(static, ranked, name))
                           for name in ("missing", "removal"))
              + f" | {targets(static, ranked)} |")
    print("\nreal errors found after N flags reviewed, static / re-ranked:")
    for family, queue, _, _, static, ranked in rows:
        points = [f"{n}: {static['found'][n - 1]} / {ranked['found'][n - 1]}"
                  for n in CHECKPOINTS if n <= min(len(static["found"]), len(ranked["found"]))]
        print(f"  {family}, {queue}: " + ", ".join(points))
    for queue in args.queues:
        mine = [row for row in rows if row[1] == queue]
        worst = max(mine, key=lambda row: row[5]["to_goal"] / row[4]["to_goal"])
        print(f"{queue}: worst family for flags to 90%: {worst[0]} "
              f"({worst[5]['to_goal'] / worst[4]['to_goal'] - 1:+.1%}; target -25%)")
    return 0


# --- speed ---------------------------------------------------------------------------------------


def joined_queue(args: argparse.Namespace, folder: Path) -> tuple[Path, Path, pd.DataFrame]:
    """The default family's train and test queues as one dataset of 50 sequences: a GT folder
    and a detections folder beside it linking both splits' files, and one flags file (flag ids
    and groups renumbered)."""
    gt = folder / "dataset" / "GT"  # the journal and outputs go next to it, not inside
    gt.mkdir(parents=True)
    detections = folder / "dataset" / "RES_DET" / "det_joined"
    detections.mkdir(parents=True)
    parts, offset, group_offset = [], 0, 0
    truths = []
    for split in ("train", "test"):
        root, flags_path, truth = reviewer_queue(args, "default", split)
        for path in sorted((root / "UAV-benchmark-MOTD_v1.0" / "GT").glob("*.txt")):
            os.symlink(path, gt / path.name)
        for path in sorted((root / "UAV-benchmark-MOTD_v1.0" / "RES_DET").glob("det_*/*.txt")):
            os.symlink(path, detections / path.name)
        flags = read_flags(flags_path)
        truths.append(truth.set_index(truth.index + offset))
        parts.append(flags.assign(flag_id=flags["flag_id"] + offset,
                                  group=flags["group"] + group_offset))
        offset = int(parts[-1]["flag_id"].max()) + 1
        group_offset = int(parts[-1]["group"].max()) + 1
    flags_path, _ = write_flags(pd.concat(parts, ignore_index=True), folder / "scan")
    write_joined_summary(gt, detections, flags_path.parent / "summary.json")
    return gt, flags_path, pd.concat(truths)


def write_joined_summary(gt: Path, detections: Path, path: Path) -> None:
    """The joined queue's ``summary.json``, as a scan of its 50 sequences writes what ``rank``
    reads of it: the input digests and the detections' conventions (the score scale learnt
    over the 50, each sequence's box convention), learnt here as the scan learns them (each
    split's scan learnt its scale over its own 25 sequences)."""
    from concurrent.futures import ProcessPoolExecutor

    from uavdt_refine.checksums import files_digest, gt_digest
    from uavdt_refine.layout import open_dataset
    from uavdt_refine.score_convention import learn_conventions

    dataset = open_dataset(gt)
    with ProcessPoolExecutor(2) as pool:
        conventions = learn_conventions(dataset, detections, dataset.sequences,
                                        mapper=pool.map)
    scan = ScanConfig()
    summary = {
        "tool": "uavdt-refine scan", "gt_kind": scan.gt_kind,
        "inputs": {"gt_sha256": gt_digest(dataset.gt_dir), "detections_sha256": files_digest(
            sorted(detections.glob("*.txt")))},
        "settings": scan.as_dict(), "score_scale": conventions.score_scale.summary(),
        "per_sequence": {name: {"box_convention": convention.summary()}
                         for name, convention in conventions.boxes.items()}}
    path.write_text(json.dumps(summary, indent=2) + "\n")


def run_speed(args: argparse.Namespace) -> int:
    command = [sys.executable, "-m", "uavdt_refine.cli"]
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        gt, flags_path, truth = joined_queue(args, folder)
        flags = read_flags(flags_path)
        sequences = flags["sequence"].nunique()
        # The reviewer's first hour: the queue's top 2,000 flags decided by the truth.
        top = flags.sort_values("score", ascending=False, kind="stable").head(2000)
        decisions = pd.DataFrame({"flag_id": top["flag_id"],
                                  "action": np.where(truth.loc[top["flag_id"], "real"],
                                                     "accept", "reject"),
                                  "reviewer": REVIEWER})
        decisions.to_csv(folder / "decisions.csv", index=False)
        timings, cpu_seconds = {}, {}
        started = time.perf_counter()
        floor = read_flags(flags_path)
        floor.to_parquet(folder / "copy.parquet", index=False)
        timings["read the flags and write them back (floor)"] = time.perf_counter() - started
        steps = (("journal import", ["journal", "import", str(gt), "--flags", str(flags_path),
                                     "--journal", str(folder / "review.db"), "--decisions",
                                     str(folder / "decisions.csv")]),
                 ("rank", ["rank", str(gt), "--flags", str(flags_path), "--journal",
                           str(folder / "review.db"), "--out", str(folder / "ranked.parquet")]),
                 ("rank again", ["rank", str(gt), "--flags", str(flags_path), "--journal",
                                 str(folder / "review.db"), "--out",
                                 str(folder / "again.parquet")]),
                 ("rank without the scan's summary (conventions learnt)",
                  ["rank", str(gt), "--flags", str(flags_path), "--journal",
                   str(folder / "review.db"), "--out", str(folder / "learnt.parquet")]))
        for label, arguments in steps:
            if label.startswith("rank without"):
                (flags_path.parent / "summary.json").rename(folder / "summary.json")
            started = time.perf_counter()
            cpu = os.times()
            done = subprocess.run(command + arguments, capture_output=True, text=True)
            timings[f"uavdt-refine {label}"] = time.perf_counter() - started
            cpu_seconds[f"uavdt-refine {label}"] = sum(
                after - before for after, before in zip(os.times()[2:4], cpu[2:4], strict=True))
            if done.returncode:
                print(done.stderr, file=sys.stderr)
                return 1
            if label == "rank":
                print(done.stderr.strip())
        started = time.perf_counter()
        features = flag_features(flags, gt)
        timings["flag_features in process (measured in the dataset)"] = (
            time.perf_counter() - started)
        rank_flags(flags, labels_from_decisions(flags, pd.DataFrame(
            {"decision_id": np.arange(len(top)), "flag_id": top["flag_id"].to_numpy(),
             "action": decisions["action"].to_numpy(), "payload": [{}] * len(top)})),
            features=features)
        timings["rank_flags in process (features included)"] = time.perf_counter() - started
        ranked = (folder / "ranked.parquet").read_bytes()
        same = ranked == (folder / "again.parquet").read_bytes()
        same_learnt = ranked == (folder / "learnt.parquet").read_bytes()
        shutil.copy(folder / "ranked.parquet", args.work / "ranked_50.parquet")
    print(f"\n{len(flags)} flags over {sequences} sequences, {len(top)} decisions\n")
    print("| step | seconds | CPU seconds |")
    print("| --- | --- | --- |")
    for label, seconds in timings.items():
        cpu = f"{cpu_seconds[label]:.2f}" if label in cpu_seconds else "-"
        print(f"| {label} | {seconds:.2f} | {cpu} |")
    print(f"\ntwo rank runs byte-identical: {same}; with the scan's summary and without it "
          f"(conventions learnt): {same_learnt}")
    return 0


def queue_list(text: str) -> tuple[str, ...]:
    queues = tuple(text.split(","))
    unknown = [name for name in queues if name not in QUEUES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown queue {unknown[0]!r}; known: "
                                         f"{', '.join(QUEUES)}")
    return queues


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--families", type=family_list,
                        default=("default", "fixed-sources", "skipped-parked", "tiny-noisy",
                                 "confident-small", "synthetic"), help="comma-separated families")
    parser.add_argument("--queues", type=queue_list, default=QUEUES,
                        help=f"comma-separated queues to review: {', '.join(QUEUES)}")
    parser.add_argument("--split", choices=("train", "test"), default="train")
    parser.add_argument("--quick", action="store_true", help="the families' small datasets")
    parser.add_argument("--injection-seed", type=int, default=0,
                        help="the seed of the semi-real families' errors and detections "
                        "(bench_scan_quality.py --injection-seed; 0: the tuned draw)")
    parser.add_argument("--work", type=Path, default=Path("artifacts/bench_scan"),
                        help="bench_scan_quality's folder (datasets and scans, reused)")
    parser.add_argument("--gt", type=Path,
                        default=Path(os.environ.get("UAVDT_SHARED_GT", DEFAULT_GT)),
                        help="real UAVDT GT folder for the semi-real sets")
    parser.add_argument("--jobs", type=int, default=2, help="scan worker processes")
    parser.add_argument("--batch", type=int, default=100, help="flags decided per batch")
    parser.add_argument("--grow", type=float, default=0.1,
                        help="a batch is at least this share of the flags decided so far")
    parser.add_argument("--journal", action="store_true",
                        help="every batch through a real journal (slower on large queues)")
    parser.add_argument("--ap-after", type=int, default=500,
                        help="decisions after which the remainder's AP is measured")
    parser.add_argument("--speed", action="store_true",
                        help="time journal import and rank on all 50 sequences instead")
    parser.add_argument("--ridge", type=float, default=RankConfig.ridge,
                        help="the re-ranking model's ridge penalty (RankConfig.ridge)")
    args = parser.parse_args(argv)
    args.rank_config = RankConfig(ridge=args.ridge)
    return run_speed(args) if args.speed else run_families(args)


if __name__ == "__main__":
    sys.exit(main())
