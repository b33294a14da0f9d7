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
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from uavdt_refine.flags import evidence_numbers, read_flags
from uavdt_refine.formats import read_gt
from uavdt_refine.layout import open_dataset
from uavdt_refine.rules import RulesConfig
from uavdt_refine.rules.candidates import boxes_of
from uavdt_refine.rules.removals import END_PLACES, end_places

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scan_truth import match_parts  # noqa: E402

SIDES = {"early_start": "start", "late_end": "end"}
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("scan_out", type=Path)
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
