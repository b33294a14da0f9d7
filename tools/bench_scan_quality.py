"""How well the scan finds injected annotation errors: recall, precision, AP and PR curves.

    .venv/bin/python tools/bench_scan_quality.py [--quick] [--work DIR] [--json FILE]
        [--seeds 0,1,2] [--splits train,test] [--injection-seeds 0] [--images-only]
    .venv/bin/python tools/bench_scan_quality.py --families default,fixed-sources,\
        skipped-parked,tiny-noisy,confident-small,synthetic [--split train|test] [--quick]
        [--work DIR] [--injection-seed N]

``--families``: the robustness table. Each family of semi-real sets
(``uavdt_refine.synth.families``: detectors and annotators that differ in kind) is built on
one split (injection seed 0, or ``--injection-seed N`` for another draw of the same family,
``family-NAME_SPLIT_iN`` under --work; ``--split test`` for the held-out sequences, never
tuned on),
scanned by the scan and flagged by the plain tracker flagger (``tools/plain_flagger.py``, the
yardstick), both scored by ``evaluate`` below; ``synthetic`` adds the rendered synthetic set
scanned with images (seed 0 on train, the held-out seed 3 on test; the plain flagger never
uses images). One row per family and flagger, then each flagger's worst family per column
over the families not held out (``HELD_OUT_FAMILIES``: ``loose-boxes``, a detector of another
box convention, ``low-scores``, one of another score scale, and ``camera-blur``, frame-level
blur episodes that follow the scene's motion, which nothing is tuned on).

(the held-out synthetic seed 3 alone: ``--seeds 3 --splits ''``. The settings were tuned on
the train split's injection seeds 0-2 and synthetic seeds 0-2, later checked on the train
split's injection seeds 3-8 and synthetic seeds 20-25 and 32-43 (train side too); the test
split, whatever the injection seed, and synthetic seeds 3-19 and 26-31 are held out.)

``--subsets 1,2,4`` (with ``--families``): small datasets, as a user may bring one. Fixed
draws (``--draws``, seed ``SUBSET_DRAW_SEED``) of that many sequences of each semi-real family
are each scanned alone, as a dataset of their own, and plainly flagged; one row per family,
subset size and flagger (mean over the draws, the worst draw in brackets, and how many
sequences the prior model scored), then the full dataset's rows.

Datasets (built once under --work, reused on later runs):

- semi-real: the real UAVDT GT (``$UAVDT_SHARED_GT`` or /work/shared/data/uavdt/GT) as the
  truth, errors injected into a copy, detections simulated from the truth (size-dependent bursty
  misses, low scores for small objects, random false positives, persistent false sources moving
  with the scene), no images (``uavdt_refine.synth.build_semireal``). Train split (30 sequences,
  for tuning) and test split (20 sequences) are reported separately.
- synthetic: rendered sequences with images (``uavdt_refine.synth.synthesize_dataset``), several
  seeds, scanned with images and without.

Scoring (box-level, against ``truth/injected.csv``) is ``tools/scan_truth.py``'s: see its docstring.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from uavdt_refine.scan import ScanConfig, run_scan
from uavdt_refine.synth import (
    EXCLUDED_KINDS,
    FAMILY_NAMES,
    build_semireal,
    semireal_selection,
    synthesize_dataset,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scan_truth import (  # noqa: E402
    DEFAULT_GT,
    evaluate,
)


def scan_config(base: ScanConfig) -> ScanConfig:
    """The configuration to scan with: the defaults, score floors at 0 (for the curve)."""
    return dataclasses.replace(base, rules=dataclasses.replace(
        base.rules, min_missing_score=0.0, min_removal_score=0.0, min_drift_score=0.0,
        min_missing_score_images=0.0, min_removal_score_images=0.0))


def seed_list(text: str) -> tuple[int, ...]:
    """Comma-separated seeds ('' for none)."""
    return tuple(int(value) for value in text.split(",") if value)


def prepare(work: Path, quick: bool, gt_dir: Path, seeds: tuple[int, ...] | None = None,
            splits: tuple[str, ...] = ("train", "test"), injection_seeds: tuple[int, ...] = (0,)
            ) -> list[tuple[str, str, Path, bool]]:
    """Build (or reuse) the datasets: (name, split, root, scan with images)."""
    work.mkdir(parents=True, exist_ok=True)
    datasets = []
    for split, injection_seed in itertools.product(splits, injection_seeds):
        names, frames = semireal_selection(gt_dir, split)
        if quick:
            names = names[:4] if split == "train" else names[:3]
        seeded = f"_i{injection_seed}" if injection_seed else ""
        root = work / f"semireal_{split}{seeded}{'_quick' if quick else ''}"
        if not root.exists():
            print(f"building {root.name} ({len(names)} sequences)", file=sys.stderr)
            build_semireal(gt_dir, root, names, seed=injection_seed, frame_counts=frames)
        label = f" (injection seed {injection_seed})" if injection_seed else ""
        datasets.append((f"semi-real {split}{label}", split, root, False))
    if seeds is None:
        seeds = (0,) if quick else (0, 1, 2)
    for seed in seeds:
        root = work / f"synthetic_s{seed}{'_quick' if quick else ''}"
        if not root.exists():
            print(f"building {root.name}", file=sys.stderr)
            synthesize_dataset(root, sequences=2 if quick else 4, frames=150 if quick else 300,
                               seed=seed)
        datasets.append((f"synthetic seed {seed} images", "train", root, True))
        datasets.append((f"synthetic seed {seed} no images", "train", root, False))
    return datasets


def family_root(work: Path, family: str, split: str, quick: bool, gt_dir: Path,
                injection_seed: int = 0) -> tuple[Path, bool, float]:
    """Build (or reuse) one family's dataset: (root, scan with images, seconds spent building).
    ``injection_seed``: the seed of a semi-real family's errors and detections (0: the sets
    the settings were tuned on; another, ``_i<N>`` in the folder's name, a fresh draw of the
    same family); for the synthetic family on train, the synthetic seed."""
    suffix = "_quick" if quick else ""
    started = time.perf_counter()
    if family == "synthetic":
        seed = injection_seed if split == "train" else 3
        root = work / f"synthetic_s{seed}{suffix}"
        if not root.exists():
            print(f"building {root.name}", file=sys.stderr)
            synthesize_dataset(root, sequences=2 if quick else 4, frames=150 if quick else 300,
                               seed=seed)
        return root, True, time.perf_counter() - started
    names, frames = semireal_selection(gt_dir, split)
    if quick:
        names = names[:4] if split == "train" else names[:3]
    seeded = f"_i{injection_seed}" if injection_seed else ""
    root = work / f"family-{family}_{split}{seeded}{suffix}"
    if not root.exists():
        print(f"building {root.name} ({len(names)} sequences)", file=sys.stderr)
        build_semireal(gt_dir, root, names, seed=injection_seed, frame_counts=frames,
                       family=family)
    return root, False, time.perf_counter() - started


HELD_OUT_FAMILIES = ("loose-boxes", "low-scores", "camera-blur")
"""Families nothing is tuned on: reported in their rows, left out of the worst-family row."""

FAMILY_COLUMNS = (("missing", "recall"), ("missing", "precision"), ("missing", "ap"),
                  ("removal", "recall"), ("removal", "precision"), ("removal", "ap"))


def scan_once(args: argparse.Namespace, defaults, name: str, root: Path, images: bool,
              sequences: list[str] | None = None, label: str = ""
              ) -> tuple[Path, dict, float]:
    """Scan ``root`` (``sequences`` of it; None: all) into the bench's output folder (named
    with ``label``): (the folder, the summary, seconds). Failed sequences are named on stderr;
    the caller stops then, since figures over the sequences that did not fail would look like
    a quality drop."""
    out = args.work / "out" / f"{root.name}{'_images' if images else ''}{label}"
    started = time.perf_counter()
    summary = run_scan(root, out, sequences=sequences, use_images=images, jobs=args.jobs,
                       config=scan_config(defaults), progress=False, report=False)
    seconds = time.perf_counter() - started
    for sequence, error in summary["failed"].items():
        print(f"{name}: {sequence} FAILED: {error}", file=sys.stderr)
    return out, summary, seconds


def run_families(args: argparse.Namespace) -> int:
    """The robustness table (see the module docstring)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from plain_flagger import plain_flags

    from uavdt_refine.flags import write_flags

    defaults = ScanConfig()
    results: dict[str, dict] = {}
    subsets: dict[str, dict] = {}
    for family in args.families:
        root, images, build_seconds = family_root(args.work, family, args.split, args.quick,
                                                  args.gt, args.injection_seed)
        out, summary, scan_seconds = scan_once(args, defaults, family, root, images)
        if summary["failed"]:
            return 1
        plain_out = args.work / "out" / f"{root.name}_plain"
        started = time.perf_counter()
        write_flags(plain_flags(root), plain_out)
        plain_seconds = time.perf_counter() - started
        for flagger, folder, seconds in (("scan", out, scan_seconds),
                                         ("plain flagger", plain_out, plain_seconds)):
            figures = evaluate(root, folder, defaults.rules, images)
            figures["seconds"] = round(seconds, 1)
            results.setdefault(flagger, {})[family] = figures
        print(f"{family}: built in {build_seconds:.1f} s (0 if reused), scan {scan_seconds:.1f} s,"
              f" plain flagger {plain_seconds:.1f} s", file=sys.stderr)
        model = summary.get("removal_model", {})
        if "prior_end_error" in model:
            print(f"{family}: removal priors learnt over {model['sequences']} sequences: "
                  f"over-long ends {model['prior_end_error']:.4f} of {model['ends']}, spurious "
                  f"tracks {model['prior_spurious']:.4f} of {model['tracks']}; stray support "
                  f"{model['stray_support']}", file=sys.stderr)
        if args.subsets and family != "synthetic":
            subsets[family] = subset_figures(args, defaults, root, summary["sequences"])
    print(f"\n{args.split} split{' (quick)' if args.quick else ''}; additions = missing + gap "
          "+ excluded; recall / precision / AP at the scan's default operating point\n")
    header = ("| family | flagger | add. R | add. P | add. AP | add. boxes | rem. R | rem. P | "
              "rem. AP | rem. boxes |")
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))

    def cell(value: float) -> str:
        return "-" if value != value else f"{value:.3f}"

    for flagger, by_family in results.items():
        for family, figures in by_family.items():
            m, r = figures["missing"], figures["removal"]
            held_out = " (held out)" if family in HELD_OUT_FAMILIES else ""
            print(f"| {family}{held_out} | {flagger} | {cell(m['recall'])} | "
                  f"{cell(m['precision'])} | {cell(m['ap'])} | {m['injected_boxes']} | "
                  f"{cell(r['recall'])} | {cell(r['precision'])} | {cell(r['ap'])} | "
                  f"{r['injected_boxes']} |")
    for flagger, by_family in results.items():
        worst = []
        for part, measure in FAMILY_COLUMNS:
            values = {family: figures[part][measure] for family, figures in by_family.items()
                      if figures[part][measure] == figures[part][measure]
                      and family not in HELD_OUT_FAMILIES}
            name = min(values, key=values.get) if values else None
            worst.append(f"{cell(values[name])} ({name})" if name else "-")
        print(f"| worst family | {flagger} | {' | '.join(worst[:3])} | | "
              f"{' | '.join(worst[3:])} | |")
    print("\nremoval scores' calibration (out_of_span + spurious candidates, the scan): per "
          "score tenth, mean score / share right (candidates)\n")
    for family, figures in results.get("scan", {}).items():
        print(f"{family}: " + ", ".join(
            f"{row['band']} {row['predicted']:.2f} / {row['observed']:.2f} ({row['flags']})"
            for row in figures["removal"]["reliability"]))
    print()
    for flagger, by_family in results.items():
        for family, figures in by_family.items():
            d = figures["drift"]
            print(f"{family}, {flagger}: drift (misplaced) recall / precision / AP "
                  f"{cell(d['recall'])} / {cell(d['precision'])} / {cell(d['ap'])} "
                  f"({d['injected_boxes']} boxes)")
            by_kind = figures["missing"]["recall_by_injected_kind"]
            for kind in EXCLUDED_KINDS:
                if kind in by_kind:
                    print(f"{family}, {flagger}: recall of the {kind} boxes alone "
                          f"{by_kind[kind]:.3f}")
    if subsets:
        print_subsets(subsets, results)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({**results, "subsets": subsets} if subsets else results,
                                        indent=2) + "\n")
    return 0


SUBSET_DRAW_SEED = 23
"""Seed of the subsets' draws (``--subsets``): the same sequences on every run."""


def subset_draws(sequences: list[str], size: int, draws: int) -> list[list[str]]:
    """``draws`` fixed draws of ``size`` of ``sequences`` (sorted), distinct where the dataset
    holds enough sequences for that."""
    rng = np.random.default_rng(SUBSET_DRAW_SEED + 1000 * size)
    names = sorted(sequences)
    chosen: list[list[str]] = []
    for _ in range(50 * draws):
        draw = sorted(rng.choice(names, size=min(size, len(names)), replace=False).tolist())
        if draw not in chosen:
            chosen.append(draw)
        if len(chosen) == draws:
            break
    return chosen


def subset_figures(args: argparse.Namespace, defaults: ScanConfig, root: Path,
                   sequences: list[str]) -> dict:
    """Scan and plainly flag fixed draws of ``args.subsets`` sequences of ``root`` (a small
    dataset as a user may bring one), each scanned on its own as a dataset: per subset size
    and flagger, the figures of each draw (``evaluate`` over the draw's sequences)."""
    from plain_flagger import plain_flags

    from uavdt_refine.flags import write_flags

    figures: dict = {}
    for size in args.subsets:
        for index, draw in enumerate(subset_draws(sequences, size, args.draws)):
            label = f"_sub{size}_d{index}"
            out, summary, _ = scan_once(args, defaults, f"{root.name}{label}", root, False,
                                        draw, label)
            if summary["failed"]:
                raise SystemExit(1)
            plain_out = args.work / "out" / f"{root.name}{label}_plain"
            write_flags(plain_flags(root, sequences=draw), plain_out)
            for flagger, folder in (("scan", out), ("plain flagger", plain_out)):
                result = evaluate(root, folder, defaults.rules, False, draw)
                figures.setdefault(str(size), {}).setdefault(flagger, []).append(
                    {"sequences": draw, **{part: {key: result[part][key] for key in (
                        "recall", "precision", "ap", "injected_boxes")}
                        for part in ("missing", "removal", "drift")},
                     "scorer": summary["scorer"] if flagger == "scan" else None,
                     "drift_model": summary.get("drift_model") if flagger == "scan" else None})
    return figures


def print_subsets(subsets: dict, results: dict) -> None:
    """Per family and subset size: additions and removals recall / precision / AP, the mean
    over the draws and the worst draw, then the full dataset's rows."""
    print("\nsmall datasets: fixed draws of n sequences, each scanned alone; mean over draws "
          "(worst draw)\n")
    header = ("| family | n | flagger | add. R | add. P | add. AP | rem. R | rem. P | rem. AP "
              "| drift R | drift P | drift AP | prior-scored seqs | drift prior draws |")
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))

    def cell(values: list[float]) -> str:
        values = [value for value in values if value == value]
        return f"{np.mean(values):.3f} ({min(values):.3f})" if values else "-"

    for family, by_size in subsets.items():
        for size, by_flagger in by_size.items():
            for flagger, draws in by_flagger.items():
                parts = [cell([draw[part][measure] for draw in draws])
                         for part in ("missing", "removal", "drift")
                         for measure in ("recall", "precision", "ap")]
                prior = ("-" if flagger != "scan" else
                         str(sum(len(draw["scorer"].get("prior", [])) for draw in draws)))
                drift_prior = ("-" if flagger != "scan" else str(sum(
                    not (draw["drift_model"] or {}).get("learnt", True) for draw in draws)))
                print(f"| {family} | {size} | {flagger} | {' | '.join(parts)} | {prior} | "
                      f"{drift_prior} |")
        for flagger, by_family in results.items():
            figures = by_family[family]
            parts = [f"{figures[part][measure]:.3f}" for part in ("missing", "removal", "drift")
                     for measure in ("recall", "precision", "ap")]
            print(f"| {family} | all | {flagger} | {' | '.join(parts)} | | |")


def family_list(text: str) -> tuple[str, ...]:
    names = tuple(name for name in text.split(",") if name)
    unknown = [name for name in names if name not in (*FAMILY_NAMES, "synthetic")]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown families {', '.join(unknown)}; known: {', '.join(FAMILY_NAMES)}, synthetic")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small datasets (< 1 min once built)")
    parser.add_argument("--work", type=Path, default=Path("artifacts/bench_scan"),
                        help="folder for the datasets and scan outputs (reused)")
    parser.add_argument("--gt", type=Path,
                        default=Path(os.environ.get("UAVDT_SHARED_GT", DEFAULT_GT)),
                        help="real UAVDT GT folder for the semi-real sets")
    parser.add_argument("--jobs", type=int, default=2, help="scan worker processes")
    parser.add_argument("--json", type=Path, help="also write all figures to this JSON file")
    parser.add_argument("--curves", action="store_true", help="print the full PR curves")
    parser.add_argument("--seeds", type=seed_list,
                        help="synthetic seeds, comma-separated (default 0,1,2; 3 is held out; "
                        "'' none)")
    parser.add_argument("--splits", type=lambda text: tuple(text.split(",")),
                        default=("train", "test"),
                        help="semi-real splits, comma-separated (default train,test; '' none)")
    parser.add_argument("--injection-seeds", type=seed_list, default=(0,),
                        help="seeds of the semi-real errors and detections, comma-separated "
                        "(default 0)")
    parser.add_argument("--images-only", action="store_true",
                        help="scan the synthetic seeds with images only (not also without)")
    parser.add_argument("--families", type=family_list,
                        help="the robustness table over these families instead (comma-separated:"
                        f" {', '.join(FAMILY_NAMES)}, synthetic)")
    parser.add_argument("--split", choices=("train", "test"), default="train",
                        help="with --families: the semi-real split (default train)")
    parser.add_argument("--injection-seed", type=int, default=0,
                        help="with --families: the seed of the semi-real families' errors and "
                        "detections (default 0, the tuned draw; on train, the synthetic seed "
                        "too)")
    parser.add_argument("--subsets", type=seed_list, default=(),
                        help="with --families: also scan fixed draws of this many sequences of "
                        "each semi-real family, each draw alone (comma-separated, e.g. 1,2,4)")
    parser.add_argument("--draws", type=int, default=3,
                        help="with --subsets: draws per subset size (default 3)")
    args = parser.parse_args(argv)
    if args.injection_seed and not args.families:
        parser.error("--injection-seed goes with --families (the other datasets take "
                     "--injection-seeds)")
    if args.families:
        return run_families(args)

    defaults = ScanConfig()
    results = {}
    splits = tuple(split for split in args.splits if split)
    for name, _split, root, images in prepare(args.work, args.quick, args.gt, args.seeds, splits,
                                              args.injection_seeds):
        if args.images_only and name.startswith("synthetic") and not images:
            continue
        out, summary, seconds = scan_once(args, defaults, name, root, images)
        if summary["failed"]:
            return 1
        figures = evaluate(root, out, defaults.rules, images)
        figures["seconds"] = round(seconds, 1)
        results[name] = figures
        m, r, d = figures["missing"], figures["removal"], figures["drift"]
        print(f"{name:32s} missing R {m['recall']:.3f} P {m['precision']:.3f} AP {m['ap']:.3f} "
              f"({m['injected_boxes']} inj, {m['flags']} flags) | removal R {r['recall']:.3f} "
              f"P {r['precision']:.3f} AP {r['ap']:.3f} ({r['injected_boxes']} inj, "
              f"{r['flags']} flags) | drift R {d['recall']:.3f} P {d['precision']:.3f} "
              f"AP {d['ap']:.3f} ({d['injected_boxes']} inj, {d['flags']} flags) | "
              f"{seconds:.1f} s")
        print(f"    missing/gap scorer: pooled on {len(summary['scorer'].get('pooled', []))} "
              f"sequences, fitted on {len(summary['scorer']['fitted'])}, "
              f"prior on {len(summary['scorer']['prior'])}")
        print("    errors found (>= half of their boxes): " + "; ".join(
            f"{part} {figures[part]['error_recall']:.3f} of {figures[part]['injected_errors']} ("
            + ", ".join(f"{kind} {found}/{total}" for kind, (found, total)
                        in figures[part]["errors_found_by_injected_kind"].items()) + ")"
            for part in ("missing", "removal", "drift")))
        print("    missing boxes not found: " + ", ".join(
            f"{cause.replace('_', ' ')} {count}"
            for cause, count in m["missed_by_cause"].items())
            + f"; {m['ignore_region_boxes']} dropped inside ignore regions not counted (recall "
            f"counting them {m['recall_counting_ignore_regions']:.3f})")
        print("    removal boxes of over-long ends found, by the length of their error: "
              + ", ".join(f"{length} {found}/{total}"
                          for length, (found, total) in r["recall_by_run_length"].items())
            + "; removal flags right, by score: " + ", ".join(
            f"{band} {right}/{total}" for band, (right, total)
            in r["precision_by_score"].items()))
        for part in ("missing", "removal", "drift"):
            by_kind = figures[part]
            recall = ", ".join(f"{k} {v:.3f}"
                               for k, v in by_kind["recall_by_injected_kind"].items())
            precision = ", ".join(f"{k} {v:.3f}"
                                  for k, v in by_kind["precision_by_flag_kind"].items())
            print(f"    {part}: recall by kind: {recall}; precision by flag kind: {precision}")
            if args.curves:
                for point in figures[part]["points"]:
                    print(f"      score >= {point['threshold']:.2f}: P {point['precision']:.3f} "
                          f"R {point['recall']:.3f} ({point['flags']} flags)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
