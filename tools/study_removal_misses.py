"""Where the removal flags miss over-long track ends, starts apart from ends.

    .venv/bin/python tools/study_removal_misses.py ROOT SCAN_OUT

``ROOT``: a bench dataset with its truth (``truth/injected.csv``, as
``tools/bench_scan_quality.py`` builds them under --work); ``SCAN_OUT``: its scan with the score
floors at 0 (the bench's ``WORK/out/NAME``). For the injected ``early_start`` and ``late_end``
boxes: the share found at the default removal floor, by the length of their error, by where the
track's annotated end lies (``rules.removals.END_PLACES``) and by the detector's miss
probability of the box (``miss_probability`` of its out-of-span candidate row; ``none``: no
candidate row, the box lies in the track's supported part or was scored by another rule). For
the real end runs (out-of-span candidate runs without an injected box): how many per side, how
long, and the share of their boxes at or over the floor (false flags). Matching is
``tools/scan_truth.py``'s.

``--candidates``: also split the injected removal boxes (over-long ends and spurious tracks)
missed at the floor into those an out-of-span or spurious candidate row covers, scoring under
the floor, and those no candidate row covers (the track's supported part reaches over them,
:func:`uavdt_refine.rules.removals.removal_support`); for the latter, what supports the box
that bounds the supported part on their side (the box itself for a spurious track's): its own
detection, of another GT track, a false source or a random false positive
(``truth/detection_sources.csv``), or a proposal box alone, by the proposal track's detections'
most common source; by that support's IoU, by how many boxes lie between the missed box and the
bound, and by the track's box size. The support is recomputed from the dataset and the scan's
``proposals.parquet``.

``--support-variants``: what judging support by the proposal track it comes from would do
(:func:`support_variants`, a study, not a rule), and the rule with ``removal_twin_support``
off: per variant, the published GT boxes that would
fall outside their track's supported part (into a candidate end run or a spurious track),
real boxes (false candidates) apart from injected removal boxes (recall there is to gain).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.flags import evidence_numbers, read_flags
from uavdt_refine.formats import read_detections, read_gt
from uavdt_refine.layout import open_dataset
from uavdt_refine.rules import RulesConfig
from uavdt_refine.rules.candidates import BoxPairs, boxes_of, owned_overlap, owned_pairs
from uavdt_refine.rules.removals import END_PLACES, end_places, removal_support, supported_part

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scan_truth import match_parts  # noqa: E402

SIDES = {"early_start": "start", "late_end": "end"}
REMOVAL_KINDS = ("early_start", "late_end", "spurious_track")
IOU_BANDS = (0.0, 0.5, 0.7, 1.0)
GAP_BANDS = (-1, 0, 5, 10**9)
SIZE_BANDS = (0.0, 16.0, 32.0, 10**9)
MISS_BANDS = (0.0, 0.2, 0.4, 0.6, 1.0)
RUN_BANDS = (0, 10, 20, 10**9)


def track_end_places(root: Path, sequences: list[str], config: RulesConfig) -> pd.DataFrame:
    """Per published GT track: where its first and its last box lie (index into END_PLACES)
    and its first and last frame. Columns: sequence, id, start_place, end_place, first, last."""
    dataset = open_dataset(root)
    rows = []
    for sequence in sequences:
        gt = read_gt(dataset.gt_path(sequence, "gt"), "gt").sort_values(
            ["id", "frame"], kind="stable", ignore_index=True)
        place = end_places(boxes_of(gt), gt["frame"].to_numpy(dtype=np.int64), config)
        grouped = gt.assign(place=place).groupby("id")
        rows.append(pd.DataFrame({
            "sequence": sequence, "id": grouped["frame"].first().index.to_numpy(),
            "start_place": grouped["place"].first().to_numpy(),
            "end_place": grouped["place"].last().to_numpy(),
            "first": grouped["frame"].first().to_numpy(),
            "last": grouped["frame"].last().to_numpy()}))
    return pd.concat(rows, ignore_index=True)


def banded(values: pd.Series, edges: tuple, whole: bool = False, missing: str = "none"
           ) -> pd.Series:
    """``values`` as band labels ``low-high`` (bands closed on the right; ``whole``: counts,
    labelled by their first whole number; ``missing`` where NaN)."""
    step = 1 if whole else 0
    labels = [f"{low + step:g}-{high:g}" if high < 10**9 else f"{low + step:g}+"
              for low, high in zip(edges[:-1], edges[1:], strict=True)]
    band = pd.cut(values, list(edges), labels=labels, include_lowest=True).astype(object)
    return band.where(values.notna(), missing)


def shares(frame: pd.DataFrame, by: str) -> dict[str, list[int]]:
    """Per value of ``by``: [boxes found, boxes]."""
    grouped = frame.groupby(by, sort=True)["found"].agg(["sum", "size"])
    return {str(key): [int(row["sum"]), int(row["size"])] for key, row in grouped.iterrows()}


def study(root: Path, scan_out: Path, config: RulesConfig) -> dict:
    """The figures (see the module docstring): ``over_long[kind]`` with ``found``, ``boxes``
    and the ``by_length`` / ``by_place`` / ``by_miss`` shares; ``real_runs[side]`` with
    ``runs``, ``boxes``, ``median`` and ``p90`` boxes a run, and ``flagged`` boxes."""
    floor = config.min_removal_score
    flags = read_flags(scan_out / "flags.parquet")
    part = match_parts(root, flags, config)["removal"]
    truth = part["truth"].assign(found=part["found_at"] >= floor)
    truth["sequence"] = truth["sequence"].astype(str)
    truth["kind"] = truth["kind"].astype(str)
    truth["run_boxes"] = np.bincount(part["runs"])[part["runs"]]
    over = truth[truth["kind"].isin(list(SIDES))].copy()
    candidates = flags[flags["kind"].astype(str) == "out_of_span"].reset_index(drop=True)
    miss = (evidence_numbers(candidates["evidence"])["miss_probability"] if len(candidates)
            else np.zeros(0))
    candidates = pd.DataFrame({
        "sequence": candidates["sequence"].astype(str).to_numpy(),
        "frame": candidates["frame"].to_numpy(), "id": candidates["gt_id"].to_numpy(),
        "group": candidates["group"].to_numpy(), "score": candidates["score"].to_numpy(),
        "miss": miss})
    over = over.merge(candidates[["sequence", "frame", "id", "miss"]],
                      on=["sequence", "frame", "id"], how="left")
    places = track_end_places(root, sorted(set(truth["sequence"])
                                           | set(candidates["sequence"])), config)
    over = over.merge(places, on=["sequence", "id"], how="left")
    place = np.where(over["kind"] == "early_start", over["start_place"], over["end_place"])
    over["place"] = [END_PLACES[int(p)] for p in place]
    over["run_band"] = banded(over["run_boxes"].astype(float), RUN_BANDS, whole=True)
    over["miss_band"] = banded(over["miss"], MISS_BANDS)
    figures: dict = {"floor": floor, "over_long": {}, "real_runs": {}}
    for kind in SIDES:
        chosen = over[over["kind"] == kind]
        figures["over_long"][kind] = {
            "found": int(chosen["found"].sum()), "boxes": len(chosen),
            "by_length": shares(chosen, "run_band"), "by_place": shares(chosen, "place"),
            "by_miss": shares(chosen, "miss_band")}
    injected = pd.MultiIndex.from_frame(truth[["sequence", "frame", "id"]])
    candidates["injected"] = pd.MultiIndex.from_frame(
        candidates[["sequence", "frame", "id"]]).isin(injected)
    runs = candidates.groupby(["sequence", "id", "group"]).agg(
        boxes=("frame", "size"), first=("frame", "min"), injected=("injected", "any"),
        flagged=("score", lambda score: int((score >= floor).sum()))).reset_index()
    runs = runs.merge(places[["sequence", "id", "first"]].rename(columns={"first": "track_first"}),
                      on=["sequence", "id"], how="left")
    # A leading run reaches the track's first box; a trailing one does not.
    runs["side"] = np.where(runs["first"] == runs["track_first"], "start", "end")
    for side in SIDES.values():
        real = runs[~runs["injected"] & (runs["side"] == side)]
        figures["real_runs"][side] = {
            "runs": len(real), "boxes": int(real["boxes"].sum()),
            "median": float(np.median(real["boxes"])) if len(real) else 0.0,
            "p90": float(np.quantile(real["boxes"], 0.9)) if len(real) else 0.0,
            "flagged": int(real["flagged"].sum())}
    return figures


def _source_name(source: int, own: int) -> str:
    """A detection's source (``truth/detection_sources.csv``) seen from the GT track ``own``."""
    if source == own:
        return "own object"
    return ("other GT track" if source > 0 else "random FP" if source == -1
            else "false source" if source <= -2 else "unknown")


def _sequence_supports(dataset, sequence: str, gt: pd.DataFrame, proposals: pd.DataFrame,
                       sources: np.ndarray | None, config: RulesConfig
                       ) -> tuple[pd.DataFrame, object]:
    """One sequence's published GT (sorted by id, frame) with, per box, its support's kind
    (``detection``, ``proposal`` or ``none``), source (:func:`_source_name`; a proposal box's:
    its proposal track's most common detection source) and IoU; and its
    :class:`RemovalSupport`."""
    from uavdt_refine.scan import resolve_detections
    from uavdt_refine.score_convention import conform_detections

    whole = dataset.gt_path(sequence, "whole")
    attributes = read_gt(whole, "whole") if whole.is_file() else None
    path = resolve_detections(dataset, None) / f"{sequence}.txt"
    raw = read_detections(path)
    detections, _ = conform_detections(raw, gt)
    if sources is None or len(sources) != len(detections):
        sources = np.zeros(len(detections), dtype=np.int64)
    proposals = proposals.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    support = removal_support(gt, detections, proposals, config, attributes)
    proposal_iou, proposal_row = owned_overlap(gt, proposals)
    # Each proposal track's most common source among the detections its detected boxes took.
    taken = proposals[proposals["detected"].to_numpy(dtype=bool)]
    pairs = BoxPairs.of(taken, detections)
    iou, row = pairs.best_of_a
    took = pd.DataFrame({"track_id": taken["track_id"].to_numpy(),
                         "source": np.where((row >= 0) & (iou >= 0.5),
                                            sources[np.maximum(row, 0)], 0)})
    took = took[took["source"] != 0]
    track_source = (took.groupby("track_id")["source"].agg(lambda v: v.value_counts().index[0])
                    if len(took) else pd.Series(dtype=np.int64))
    own = gt["id"].to_numpy(dtype=np.int64)
    detected = support.detected
    kind = np.where(detected, "detection", np.where(support.supported, "proposal", "none"))
    det_source = np.where(support.detection_row >= 0,
                          sources[np.maximum(support.detection_row, 0)] if len(sources) else 0, 0)
    prop_track = np.where(proposal_row >= 0,
                          proposals["track_id"].to_numpy()[np.maximum(proposal_row, 0)]
                          if len(proposals) else -1, -1)
    prop_source = track_source.reindex(prop_track).fillna(0).to_numpy(dtype=np.int64)
    source = np.where(detected, det_source, prop_source)
    names = [_source_name(int(s), int(o)) if k != "none" else "none"
             for s, o, k in zip(source, own, kind, strict=True)]
    table = gt.assign(support=kind, source=names,
                      support_iou=np.where(detected, support.detection_iou,
                                           proposal_iou))
    return table, support


def candidate_misses(root: Path, scan_out: Path, config: RulesConfig) -> dict:
    """The ``--candidates`` figures (see the module docstring): per injected removal kind, its
    ``boxes``, the ``missed`` ones, ``below_floor`` (a candidate row scores them under the
    floor) and ``no_candidate``, and for the latter the counts ``by_source`` (``detection:
    SOURCE`` or ``proposal: SOURCE``, the bound's support), ``by_iou``, ``by_gap`` and
    ``by_size``."""
    floor = config.min_removal_score
    flags = read_flags(scan_out / "flags.parquet")
    part = match_parts(root, flags, config)["removal"]
    truth = part["truth"].assign(found_at=part["found_at"])
    truth["sequence"] = truth["sequence"].astype(str)
    truth["kind"] = truth["kind"].astype(str)
    boxes_of_kind = truth["kind"].value_counts()
    missed = truth[truth["kind"].isin(REMOVAL_KINDS) & (truth["found_at"] < floor)]
    rows = flags[flags["kind"].astype(str).isin(["out_of_span", "spurious"])]
    covered = pd.MultiIndex.from_arrays([rows["sequence"].astype(str), rows["frame"],
                                         rows["gt_id"]])
    has_row = pd.MultiIndex.from_frame(missed[["sequence", "frame", "id"]]).isin(covered)
    missed = missed.assign(has_row=has_row)
    dataset = open_dataset(root)
    proposals = pd.read_parquet(scan_out / "proposals.parquet")
    proposals["sequence"] = proposals["sequence"].astype(str)
    source_path = root / "truth" / "detection_sources.csv"
    sources = (pd.read_csv(source_path, dtype={"sequence": str}) if source_path.is_file()
               else None)
    described = []
    for sequence, boxes in missed[~missed["has_row"]].groupby("sequence"):
        gt = read_gt(dataset.gt_path(sequence, "gt"), "gt").sort_values(
            ["id", "frame"], kind="stable", ignore_index=True)
        own = None
        if sources is not None:
            chosen = sources[sources["sequence"] == sequence].sort_values("line")
            own = chosen["source"].to_numpy(dtype=np.int64)
        table, support = _sequence_supports(
            dataset, sequence, gt, proposals[proposals["sequence"] == sequence], own, config)
        position = pd.Series(np.arange(len(gt)), index=pd.MultiIndex.from_frame(
            gt[["frame", "id"]]))
        at = position.reindex(pd.MultiIndex.from_frame(boxes[["frame", "id"]])).to_numpy()
        boxes = boxes[~np.isnan(at)].copy()
        at = at[~np.isnan(at)].astype(np.int64)
        ident = gt["id"].to_numpy(dtype=np.int64)
        supported = support.supported
        # The bound: the supported part's first box for an early start, its last for a late
        # end; for a spurious track's box, the box itself or its track's nearest supported box.
        bound = np.where(boxes["kind"].to_numpy() == "early_start", support.first_supported[at],
                         support.last_supported[at])
        spurious = boxes["kind"].to_numpy() == "spurious_track"
        for index in np.flatnonzero(spurious):
            rows_of = np.flatnonzero((ident == ident[at[index]]) & supported)
            bound[index] = (rows_of[np.argmin(np.abs(rows_of - at[index]))] if len(rows_of)
                            else at[index])
        bound = np.clip(bound, 0, len(gt) - 1)
        size = np.sqrt(gt["width"].to_numpy() * gt["height"].to_numpy())
        boxes["bound_support"] = [f"{k}: {s}" for k, s in zip(
            table["support"].to_numpy()[bound], table["source"].to_numpy()[bound], strict=True)]
        boxes["bound_iou"] = table["support_iou"].to_numpy()[bound]
        boxes["gap"] = np.abs(at - bound).astype(float)
        boxes["size"] = size[at]
        described.append(boxes)
    figures: dict = {"floor": floor}
    described = pd.concat(described, ignore_index=True) if described else None
    for kind in REMOVAL_KINDS:
        chosen = missed[missed["kind"] == kind]
        row = {"boxes": int(boxes_of_kind.get(kind, 0)), "missed": len(chosen),
               "below_floor": int(chosen["has_row"].sum()),
               "no_candidate": int((~chosen["has_row"]).sum())}
        if described is not None:
            mine = described[described["kind"] == kind].assign(found=True)
            mine["iou_band"] = banded(mine["bound_iou"], IOU_BANDS)
            mine["gap_band"] = banded(mine["gap"], GAP_BANDS, whole=True)
            mine["size_band"] = banded(mine["size"], SIZE_BANDS)
            row.update({name: {key: boxes for key, (_, boxes) in shares(mine, column).items()}
                        for name, column in (("by_source", "bound_support"),
                                             ("by_iou", "iou_band"), ("by_gap", "gap_band"),
                                             ("by_size", "size_band"))})
        figures[kind] = row
    return figures


VARIANTS = ("track home", "neighbour's track", "brief visitor", "detected boxes only",
            "no twins")


def support_variants(gt: pd.DataFrame, proposals: pd.DataFrame, support, config: RulesConfig
                     ) -> dict[str, np.ndarray]:
    """Per variant of :data:`VARIANTS`, the supported mask of ``gt``'s rows (sorted by id,
    frame; ``support``: their :class:`RemovalSupport` by ``proposals``, sorted by track, frame)
    when a proposal box, and a detection a detected proposal box over the row stands for, counts
    only if: its proposal track's home (the GT track most of its boxes overlap best, at any
    IoU; none if most overlap no GT box) is the row's track (``track home``); unless its home
    is another GT track whose box of the frame it overlaps too (``neighbour's track``); unless
    its home is elsewhere and it covers under half of the row's track (``brief visitor``);
    and, apart, a filled proposal box (neither detected nor image matched) supports nothing
    (``detected boxes only``). (``no twins``, the rule's own ``removal_twin_support`` off, is
    :func:`variant_figures`'.)"""
    ident = gt["id"].to_numpy(dtype=np.int64)
    pairs = BoxPairs.of(gt, proposals)
    _, track_code = np.unique(proposals["track_id"].to_numpy(dtype=np.int64),
                              return_inverse=True)
    _, gt_code = np.unique(ident, return_inverse=True)
    codes = int(gt_code.max()) + 2
    best_row = pairs.best_of_b[1]
    lies = np.where(best_row >= 0, gt_code[np.maximum(best_row, 0)] + 1, 0)
    keys, counts = np.unique(track_code * codes + lies, return_counts=True)
    order = np.lexsort((-counts, keys // codes))
    first = order[np.r_[True, (keys // codes)[order][1:] != (keys // codes)[order][:-1]]]
    most = np.zeros(int(track_code.max()) + 1, dtype=np.int64)
    home = np.zeros_like(most)
    most[keys[first] // codes], home[keys[first] // codes] = counts[first], keys[first] % codes
    at_home = np.zeros(len(proposals), dtype=bool)
    at_home[pairs.b[gt_code[pairs.a] + 1 == home[track_code[pairs.b]]]] = True
    chosen = (pairs.iou >= config.support_iou) & owned_pairs(gt, pairs)
    a, b = pairs.a[chosen], pairs.b[chosen]
    key = track_code[b] * codes + gt_code[a] + 1
    slot = np.minimum(np.searchsorted(keys, key), len(keys) - 1)
    here = np.where(keys[slot] == key, counts[slot], 0)
    home_b = home[track_code[b]]
    away = (home_b != gt_code[a] + 1) & (here < most[track_code[b]])
    taken = proposals["detected"].to_numpy(dtype=bool)[b]
    evidence = taken | proposals["image_matched"].to_numpy(dtype=bool)[b]
    inside = ~support.outside
    out = {}
    for name, elsewhere in (
            ("track home", away), ("neighbour's track", away & (home_b > 0) & at_home[b]),
            ("brief visitor", away & (2 * here < np.bincount(gt_code)[gt_code[a]]))):
        own = np.zeros(len(gt), dtype=bool)
        own[a[~elsewhere]] = True
        vetoed = np.zeros(len(gt), dtype=bool)
        vetoed[a[taken & elsewhere]] = True
        kept = np.zeros(len(gt), dtype=bool)
        kept[a[taken & ~elsewhere]] = True
        out[name] = ((support.detected & ~(vetoed & ~kept)) | own) & inside
    own = np.zeros(len(gt), dtype=bool)
    own[a[evidence]] = True
    out["detected boxes only"] = (support.detected | own) & inside
    return out


def variant_figures(root: Path, scan_out: Path, config: RulesConfig) -> dict:
    """The ``--support-variants`` figures: per variant, ``real`` and ``injected`` boxes (of the
    early-start, late-end and spurious-track kinds) that fall outside their track's supported
    part under it and lie inside it as the scan judges support, of ``real_boxes`` and
    ``injected_boxes`` in all."""
    dataset = open_dataset(root)
    injected = read_injected_removals(root)
    proposals = pd.read_parquet(scan_out / "proposals.parquet")
    proposals["sequence"] = proposals["sequence"].astype(str)
    figures = {name: {"real": 0, "injected": 0} for name in VARIANTS}
    real_boxes = injected_boxes = 0
    for sequence in sorted(set(proposals["sequence"])):
        gt = read_gt(dataset.gt_path(sequence, "gt"), "gt").sort_values(
            ["id", "frame"], kind="stable", ignore_index=True)
        mine = proposals[proposals["sequence"] == sequence]
        _, support = _sequence_supports(dataset, sequence, gt, mine, None, config)
        wrong = pd.MultiIndex.from_frame(gt[["frame", "id"]]).isin(pd.MultiIndex.from_frame(
            injected.loc[injected["sequence"] == sequence, ["frame", "id"]]))
        position = np.arange(len(gt))
        ident = gt["id"].to_numpy(dtype=np.int64)
        inside = (position >= support.first_supported) & (position <= support.last_supported)
        real_boxes += int((~wrong).sum())
        injected_boxes += int(wrong.sum())
        sorted_mine = mine.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
        variants = support_variants(gt, sorted_mine, support, config)
        variants["no twins"] = _sequence_supports(
            dataset, sequence, gt, mine, None,
            dataclasses.replace(config, removal_twin_support=False))[1].supported
        for name, supported in variants.items():
            first, last = supported_part(ident, supported, config)
            leaves = inside & ~((position >= first) & (position <= last))
            figures[name]["real"] += int((leaves & ~wrong).sum())
            figures[name]["injected"] += int((leaves & wrong).sum())
    return {"variants": figures, "real_boxes": real_boxes, "injected_boxes": injected_boxes}


def read_injected_removals(root: Path) -> pd.DataFrame:
    """The injected boxes of ``REMOVAL_KINDS`` (``truth/injected.csv``)."""
    injected = pd.read_csv(root / "truth" / "injected.csv", dtype={"sequence": str})
    return injected[injected["kind"].isin(REMOVAL_KINDS)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("scan_out", type=Path)
    parser.add_argument("--candidates", action="store_true",
                        help="also split the missed removal boxes by candidate row and support")
    parser.add_argument("--support-variants", action="store_true",
                        help="also count what judging support by proposal track would change")
    args = parser.parse_args(argv)
    figures = study(args.root, args.scan_out, RulesConfig())

    def cells(counts: dict[str, list[int]]) -> str:
        return ", ".join(f"{key} {found}/{boxes}" for key, (found, boxes) in counts.items())

    print(f"{args.root.name}: injected over-long boxes found at the floor {figures['floor']}")
    for kind, row in figures["over_long"].items():
        print(f"- {kind}: {row['found']}/{row['boxes']}; by error length: "
              f"{cells(row['by_length'])}; by place: {cells(row['by_place'])}; by miss "
              f"probability: {cells(row['by_miss'])}")
    print("real end runs (no injected box): runs, boxes a run median / 90th percentile, boxes "
          "at or over the floor")
    for side, row in figures["real_runs"].items():
        print(f"- {side}: {row['runs']} runs, {row['median']:g} / {row['p90']:g} boxes, "
              f"{row['flagged']} of {row['boxes']} boxes flagged")
    if args.candidates:
        misses = candidate_misses(args.root, args.scan_out, RulesConfig())
        print("injected removal boxes missed at the floor: under the floor in a candidate row / "
              "in no candidate row (what supports the bound, its IoU, boxes to the bound, size)")
        for kind in REMOVAL_KINDS:
            row = misses[kind]
            text = (f"- {kind}: {row['missed']} of {row['boxes']} missed, "
                    f"{row['below_floor']} under the floor, {row['no_candidate']} no candidate")
            for name in ("by_source", "by_iou", "by_gap", "by_size"):
                if name in row:
                    text += f"; {name[3:]}: " + ", ".join(
                        f"{key} {count}" for key, count in row[name].items())
            print(text)
    if args.support_variants:
        found = variant_figures(args.root, args.scan_out, RulesConfig())
        print(f"support judged by proposal track: boxes leaving the supported part, real (of "
              f"{found['real_boxes']}) / injected removal boxes (of {found['injected_boxes']})")
        for name, row in found["variants"].items():
            print(f"- {name}: {row['real']} / {row['injected']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
