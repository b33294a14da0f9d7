"""The scan's report for people: one self-contained HTML file (no external assets).

Per sequence: the flag counts, a timeline of the flagged boxes over the frames (inline SVG, one
lane per kind), the top flag groups by score, the top ``excluded`` stretches in a table of their
own (they can be many: whole tracks the evaluation file leaves out; they would crowd the other
kinds out of the first), and, when the frames exist, thumbnails of those groups (JPEG crops
embedded as base64) with the GT boxes (green), the proposal boxes (orange) and the flagged box
(red) drawn in.
"""

from __future__ import annotations

import base64
import html
import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from sftrack.io import atomic_write_text
from uavdt_refine.flags import FLAG_KINDS

KIND_COLOURS = {"missing": "#d62728", "gap": "#ff7f0e", "out_of_span": "#1f77b4",
                "spurious": "#9467bd", "duplicate": "#8c564b", "drift": "#2ca02c",
                "excluded": "#17becf"}
GT_BGR = (60, 200, 60)
PROPOSAL_BGR = (0, 160, 255)
FLAG_BGR = (40, 40, 230)
THUMBNAIL_SIZE = 220

STYLE = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:24px;color:#222;
max-width:1100px}
h1{font-size:22px} h2{font-size:18px;margin-top:32px;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:13px;margin:8px 0}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:right}
th{background:#f4f4f4} td.l,th.l{text-align:left}
.thumbs{display:flex;flex-wrap:wrap;gap:10px}
.thumb{font-size:12px;width:220px} .thumb img{width:220px;height:220px;border:1px solid #ccc}
.legend span{display:inline-block;margin-right:14px;font-size:12px}
.swatch{display:inline-block;width:10px;height:10px;margin-right:4px;vertical-align:middle}
.fail{color:#b00}
"""


def group_table(flags: pd.DataFrame) -> pd.DataFrame:
    """One row per flag group: sequence, group, kind, first/last frame, boxes, score (max),
    gt_id, proposal_id, the row of its middle box (for thumbnails) and, for a duplicate, the
    GT track whose object it annotates twice (``twin_id``; -1 otherwise)."""
    if len(flags) == 0:
        return pd.DataFrame(columns=["sequence", "group", "kind", "first", "last", "boxes",
                                     "score", "gt_id", "proposal_id", "middle", "twin_id"])
    ordered = flags.sort_values(["group", "frame"], kind="stable")
    grouped = ordered.groupby("group", sort=False)
    table = grouped.agg(sequence=("sequence", "first"), kind=("kind", "first"),
                        first=("frame", "min"), last=("frame", "max"), boxes=("frame", "size"),
                        score=("score", "max"), gt_id=("gt_id", "first"),
                        proposal_id=("proposal_id", "first"),
                        evidence=("evidence", "first")).reset_index()
    position = grouped.cumcount().to_numpy()
    size = grouped["frame"].transform("size").to_numpy()
    middle = ordered.index.to_numpy()[position == size // 2]
    table["middle"] = middle
    twin = np.full(len(table), -1, dtype=np.int64)
    for row in np.flatnonzero((table["kind"] == "duplicate").to_numpy()):
        twin[row] = int(json.loads(table["evidence"].iat[row] or "{}").get("twin_id", -1))
    table["twin_id"] = twin
    return table.drop(columns="evidence")


def timeline_svg(flags: pd.DataFrame, frames: int, width: int = 760, lane: int = 22) -> str:
    """Inline SVG: one lane per flag kind present, bars = flagged boxes per frame bin."""
    # Plain arrays: a pandas string comparison per kind cost more than drawing the lanes.
    flag_kind = flags["kind"].to_numpy(dtype=object)
    flag_frame = flags["frame"].to_numpy(dtype=np.int64)
    kinds = [k for k in FLAG_KINDS if (flag_kind == k).any()]
    frames = max(int(frames), int(flag_frame.max()) if len(flags) else 1, 1)
    if not kinds:
        return "<p>No flags.</p>"
    label = 90
    bins = min(frames, 380)
    bin_width = (width - label) / bins
    height = lane * len(kinds) + 20
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
             f'role="img" aria-label="flags over frames">']
    for row, kind in enumerate(kinds):
        frame = flag_frame[flag_kind == kind]
        counts = np.bincount(np.clip(((frame - 1) * bins) // frames, 0, bins - 1), minlength=bins)
        top = row * lane
        parts.append(f'<text x="0" y="{top + lane * 0.65:.1f}" font-size="11">{kind}</text>')
        parts.append(f'<rect x="{label}" y="{top + 1}" width="{width - label}" height="{lane - 2}" '
                     'fill="#f6f6f6"/>')
        peak = max(int(counts.max()), 1)
        # The bars' numbers as whole arrays, formatted from plain Python numbers.
        index = np.flatnonzero(counts)
        bar = np.maximum((lane - 4) * counts[index] / peak, 1.5)
        colour = KIND_COLOURS.get(kind, "#555")
        bar_width = f"{max(bin_width, 1):.1f}"
        parts.extend(
            f'<rect x="{x:.1f}" y="{y:.1f}" width="{bar_width}" height="{height:.1f}" '
            f'fill="{colour}"><title>{kind}: {count} boxes near frame {near}</title></rect>'
            for x, y, height, count, near in zip(
                (label + index * bin_width).tolist(), ((top + lane - 2) - bar).tolist(),
                bar.tolist(), counts[index].tolist(), (1 + index * frames // bins).tolist(),
                strict=True))
    axis = lane * len(kinds) + 14
    for tick in np.linspace(1, frames, 5).astype(int):
        x = label + (tick - 1) / frames * (width - label)
        parts.append(f'<text x="{min(x, width - 30):.1f}" y="{axis}" font-size="10">{tick}</text>')
    parts.append("</svg>")
    return "".join(parts)


def thumbnail(image: np.ndarray, box: np.ndarray, gt_boxes: np.ndarray,
              proposal_boxes: np.ndarray, size: int = THUMBNAIL_SIZE) -> bytes:
    """A JPEG crop around ``box`` (tlwh) with GT, proposal and flag boxes drawn."""
    import cv2

    height, width = image.shape[:2]
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    side = max(4 * max(box[2], box[3]), 96)
    x0 = int(np.clip(cx - side / 2, 0, max(width - side, 0)))
    y0 = int(np.clip(cy - side / 2, 0, max(height - side, 0)))
    x1, y1 = int(min(x0 + side, width)), int(min(y0 + side, height))
    crop = np.ascontiguousarray(image[y0:y1, x0:x1])
    scale = size / max(crop.shape[0], crop.shape[1], 1)
    size_out = (max(int(crop.shape[1] * scale), 1), max(int(crop.shape[0] * scale), 1))
    crop = cv2.resize(crop, size_out,
                      interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    canvas = np.full((size, size, 3), 255, dtype=np.uint8)
    canvas[:crop.shape[0], :crop.shape[1]] = crop

    def draw(boxes: np.ndarray, colour: tuple[int, int, int], thickness: int) -> None:
        for left, top, w, h in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
            p0 = (int(round((left - x0) * scale)), int(round((top - y0) * scale)))
            p1 = (int(round((left + w - x0) * scale)), int(round((top + h - y0) * scale)))
            cv2.rectangle(canvas, p0, p1, colour, thickness)

    draw(gt_boxes, GT_BGR, 1)
    draw(proposal_boxes, PROPOSAL_BGR, 1)
    draw(box, FLAG_BGR, 2)
    ok, encoded = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:
        raise ValueError("could not encode a report thumbnail")
    return encoded.tobytes()


def _thumbnails(sequence: str, groups: pd.DataFrame, flags: pd.DataFrame,
                proposals: pd.DataFrame | None, dataset, gt_kind: str) -> list[str]:
    import cv2

    from uavdt_refine.formats import read_gt

    gt = read_gt(dataset.gt_path(sequence, gt_kind), gt_kind)
    gt_by_frame = gt.groupby("frame")
    props = None
    if proposals is not None and len(proposals):
        props = proposals[proposals["sequence"] == sequence].groupby("frame")
    cells = []
    for group in groups.itertuples():
        row = flags.loc[group.middle]
        frame = int(row["frame"])
        path = dataset.image_path(sequence, frame)
        image = cv2.imread(str(path), cv2.IMREAD_COLOR) if path is not None else None
        if image is None:
            continue
        box = row[["left", "top", "width", "height"]].to_numpy(dtype=np.float64)
        columns = ["left", "top", "width", "height"]
        gt_boxes = (gt_by_frame.get_group(frame)[columns].to_numpy()
                    if frame in gt_by_frame.groups else np.zeros((0, 4)))
        prop_boxes = (props.get_group(frame)[columns].to_numpy()
                      if props is not None and frame in props.groups else np.zeros((0, 4)))
        data = base64.b64encode(thumbnail(image, box, gt_boxes, prop_boxes)).decode("ascii")
        caption = (f"{html.escape(str(group.kind))} · frame {frame} · score {group.score:.2f}"
                   f"<br>group {group.group}, {group.boxes} boxes, GT id {group.gt_id}")
        cells.append(f'<div class="thumb"><img alt="flag group {group.group}" '
                     f'src="data:image/jpeg;base64,{data}"><div>{caption}</div></div>')
    return cells


def render_report(flags: pd.DataFrame, summary: dict, proposals: pd.DataFrame | None = None,
                  dataset=None, gt_kind: str = "gt", thumbnails_per_sequence: int = 4,
                  top_groups: int = 10) -> str:
    """The report as an HTML string (see the module docstring)."""
    escape = html.escape
    kinds = [k for k in FLAG_KINDS]
    groups = group_table(flags)
    per_sequence = summary.get("per_sequence", {})
    out = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
           "<title>uavdt-refine scan report</title>", f"<style>{STYLE}</style></head><body>",
           "<h1>Annotation discrepancy scan</h1>",
           f"<p>Dataset <code>{escape(str(summary.get('dataset_root', '')))}</code>, ground truth "
           f"<code>{escape(str(summary.get('gt_kind', gt_kind)))}</code>, detections "
           f"<code>{escape(str(summary.get('detections_dir', '')))}</code>; "
           f"uavdt-refine {escape(str(summary.get('version', '')))}, "
           f"{escape(str(summary.get('created_at', '')))}, "
           f"{summary.get('seconds', 0):.1f} s.</p>"]
    legend = "".join(f'<span><i class="swatch" style="background:{KIND_COLOURS[k]}"></i>{k}</span>'
                     for k in kinds)
    out.append(f'<p class="legend">{legend}<span>thumbnails: '
               '<b style="color:#3c3">GT</b> · <b style="color:#f90">proposals</b> · '
               '<b style="color:#e22">flagged box</b></span></p>')
    failed = summary.get("failed", {})
    if failed:
        out.append("<h2 class='fail'>Failed sequences</h2><ul>")
        out.extend(f"<li class='fail'><b>{escape(s)}</b>: {escape(str(e).splitlines()[0])}</li>"
                   for s, e in failed.items())
        out.append("</ul>")

    out.append("<h2>Summary</h2><table><tr><th class='l'>sequence</th><th>frames</th>"
               "<th>GT boxes</th><th>detections</th><th>proposal tracks</th>"
               + "".join(f"<th>{k}</th>" for k in kinds) + "<th>images</th><th>s</th></tr>")
    totals = dict.fromkeys(kinds, 0)
    for sequence, stats in per_sequence.items():
        counts = stats.get("flags", {})
        for kind in kinds:
            totals[kind] += counts.get(kind, 0)
        link = f"<a href='#seq-{escape(sequence)}'>{escape(sequence)}</a>"
        out.append(f"<tr><td class='l'>{link}</td>"
                   f"<td>{stats.get('frames', 0)}</td><td>{stats.get('gt_boxes', 0)}</td>"
                   f"<td>{stats.get('detections', 0)}</td>"
                   f"<td>{stats.get('proposal_tracks', 0)}</td>"
                   + "".join(f"<td>{counts.get(k, 0)}</td>" for k in kinds)
                   + f"<td>{'yes' if stats.get('images_used') else 'no'}</td>"
                   f"<td>{stats.get('seconds', {}).get('total', 0):.1f}</td></tr>")
    out.append("<tr><th class='l'>all</th><th></th><th></th><th></th><th></th>"
               + "".join(f"<th>{totals[k]}</th>" for k in kinds)
               + "<th></th><th></th></tr></table>")
    out.append("<p>Counts are flagged boxes. Scores rank flags by how sure the scan is that they "
               "are real errors; review from the top.</p>")

    # Each sequence's rows by position, found once (a boolean mask over the whole table per
    # sequence would copy every column, the evidence strings too, 50 times over).
    lanes = flags[["kind", "frame"]]
    rows_of = flags.groupby("sequence", sort=False, observed=True).indices if len(flags) else {}
    no_rows = np.zeros(0, dtype=np.int64)
    for sequence, stats in per_sequence.items():
        rows = lanes.iloc[rows_of.get(sequence, no_rows)]
        sequence_groups = groups[groups["sequence"] == sequence].sort_values(
            ["score", "boxes"], ascending=False, kind="stable")
        out.append(f"<h2 id='seq-{escape(sequence)}'>{escape(sequence)}</h2>")
        counts = ", ".join(f"{n} {k}" for k, n in stats.get("flags", {}).items() if n) or "no flags"
        out.append(f"<p>{stats.get('frames', 0)} frames, {stats.get('gt_boxes', 0)} GT boxes in "
                   f"{stats.get('gt_tracks', 0)} tracks; flagged boxes: {escape(counts)}.</p>")
        if stats.get("unavailable_cues"):
            out.append("<p>Without images: " + escape("; ".join(stats["unavailable_cues"]))
                       + " unavailable.</p>")
        out.append(timeline_svg(rows, stats.get("frames", 1)))
        is_excluded = (sequence_groups["kind"] == "excluded").to_numpy()
        excluded_groups = sequence_groups[is_excluded]
        sequence_groups = sequence_groups[~is_excluded]
        if len(sequence_groups):
            out.append("<table><tr><th>group</th><th class='l'>kind</th><th>frames</th>"
                       "<th>boxes</th><th>score</th><th>GT id</th><th>proposal</th></tr>")
            for group in sequence_groups.head(top_groups).itertuples():
                kind = str(group.kind) + (f" (of GT {group.twin_id})" if group.twin_id >= 0
                                          else "")
                out.append(f"<tr><td>{group.group}</td><td class='l'>{escape(kind)}</td>"
                           f"<td>{group.first}–{group.last}</td><td>{group.boxes}</td>"
                           f"<td>{group.score:.3f}</td><td>{group.gt_id}</td>"
                           f"<td>{group.proposal_id}</td></tr>")
            out.append("</table>")
        if len(excluded_groups):
            out.append(_excluded_table(excluded_groups, flags, top_groups))
        if dataset is not None and thumbnails_per_sequence and dataset.has_images(sequence):
            shown = sequence_groups.head(thumbnails_per_sequence)
            shown = pd.concat([shown, excluded_groups.head(thumbnails_per_sequence - len(shown))])
            cells = _thumbnails(sequence, shown, flags, proposals, dataset, gt_kind)
            if cells:
                out.append("<div class='thumbs'>" + "".join(cells) + "</div>")
    out.append("</body></html>\n")
    return "\n".join(out)


def _excluded_table(groups: pd.DataFrame, flags: pd.DataFrame, top_groups: int) -> str:
    """The top ``excluded`` stretches of a sequence (``groups``: its rows of
    :func:`group_table`, best first) with the whole file's attributes and the detector's
    support, from the evidence of each stretch's middle box."""
    out = [f"<p>Excluded from the evaluation file although in the image: "
           f"{int(groups['boxes'].sum())} boxes in {len(groups)} stretches of "
           f"{groups['gt_id'].nunique()} whole-file tracks (score: the share of this sequence's "
           "annotated tracks that the detector sees less well).</p>",
           "<table><tr><th>group</th><th>frames</th><th>boxes</th><th>score</th>"
           "<th>whole id</th><th>out of view</th><th>support share</th>"
           "<th>mean det. score</th><th>to border (px)</th></tr>"]
    for group in groups.head(top_groups).itertuples():
        evidence = json.loads(flags.at[group.middle, "evidence"] or "{}")
        out.append(f"<tr><td>{group.group}</td><td>{group.first}–{group.last}</td>"
                   f"<td>{group.boxes}</td><td>{group.score:.3f}</td><td>{group.gt_id}</td>"
                   f"<td>{evidence.get('out_of_view', '')}</td>"
                   f"<td>{evidence.get('support_share', 0):.2f}</td>"
                   f"<td>{evidence.get('mean_detection_score', 0):.2f}</td>"
                   f"<td>{evidence.get('border_distance', 0):.0f}</td></tr>")
    out.append("</table>")
    return "".join(out)


def write_report(path: str | os.PathLike, flags: pd.DataFrame, summary: dict,
                 proposals: pd.DataFrame | None = None, dataset=None, gt_kind: str = "gt",
                 thumbnails_per_sequence: int = 4) -> Path:
    """Render the report and write it atomically to ``path``."""
    path = Path(path)
    atomic_write_text(path, render_report(flags, summary, proposals, dataset, gt_kind,
                                          thumbnails_per_sequence))
    return path
