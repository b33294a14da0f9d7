"""Review app latency: "Next flag" click -> frame, flag view and filmstrip drawn in the browser.

Runs the review app on a synthetic 1024x540 sample, drives headless Chromium (1400x900) with
real mouse clicks (Playwright), and measures inside the page from the click event to the first
animation frame on which the new flag's frame is on screen (the image decoded and its
frame-code pixels read back through a 2D canvas) together with its overlay (the current flag's
SVG box), the flag view's crop of that frame and the filmstrip of the flag's group (its crops
decoded), plus one more animation frame for the paint. Reported as p50 / p95 over the measured
steps, after warm-up steps (the first interactions after page load are slower).

Bytes per step: every websocket message the server sends (viser's zstd-compressed msgpack, as
it goes on the wire), summed from one click to the next. (viser's websocket lives in a web
worker, which Playwright's DevTools sessions do not reach, so it is counted at the server.)

Same-run comparisons:
  * the app with prefetch and cache disabled (every frame decoded and encoded on demand);
  * the platform floor: a bare viser app whose button changes a markdown text;
  * re-ranking: the app with a queue the size of a real scan's (the sample's flags, then
    ``--rerank-flags`` rows of a real scan's flags table, below the sample's scores, on
    GT-only sequences of their own (blank frames), so each frame holds as many flags as in
    the scan; without it, copies of the sample's flags), with and
    without the app's re-ranker (:mod:`uavdt_refine.review.rerank`) at work: in one run,
    rankings alternate with pauses as long as the ranking took, and each click counts as
    "ranking" when a ranking ran at its start or end, else "idle", so the two figures share
    the machine's load (before each ranking a simulated second reviewer rejects one flag at
    the end of the queue, so each ranking has a new decision to learn from, and the tab
    takes each new ranking as it would). One run with the refit in the worker process (the
    default), one with it on a thread. These runs step to whatever flag the tab shows next
    (the order changes under them), so they are timed against each other, not against the
    first figure.

    .venv/bin/python tools/bench_review_latency.py            # 120 steps
    .venv/bin/python tools/bench_review_latency.py --quick    # 50 steps, < 1 min
    .venv/bin/python tools/bench_review_latency.py --rerank-flags SCAN/flags.parquet

Timing is noisy when other work shares the machine; compare figures from one run.
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]

# The end of a watcher: t0 at the next click event (capture phase), t1 one animation frame
# after its shown() first holds (-1 after 10 s).
TIMED_CLICK = """  const tick = () => {
    if (t0 !== null && shown()) {
      requestAnimationFrame(() => { window.__result = performance.now() - t0; });
      return;
    }
    if (t0 !== null && performance.now() - t0 > 10000) { window.__result = -1; return; }
    requestAnimationFrame(tick);
  };
  document.addEventListener("click", () => { t0 = performance.now(); },
                            {capture: true, once: true});
  requestAnimationFrame(tick);
}"""

# Arms a one-shot watcher: t0 at the click event (capture phase), t1 one animation frame after
# the predicate first holds.
WATCH = """([frame, flag, colour, group]) => {
  window.__result = undefined;
  let t0 = null;
  const canvas = document.createElement('canvas');
  canvas.width = 4; canvas.height = 4;
  const context = canvas.getContext('2d', {willReadFrequently: true});
  const shown = () => {
    const root = document.querySelector('.review-frame');
    if (!root || root.dataset.frame !== String(frame)) return false;
    if (flag !== null &&
        !root.querySelector(`rect[data-role="current"][data-flag="${flag}"]`)) return false;
    const img = root.querySelector('img.review-image');
    if (!img.complete || !img.naturalWidth) return false;
    context.drawImage(img, 0, 0, 12, 12, 0, 0, 4, 4);
    const pixel = context.getImageData(2, 2, 1, 1).data;
    if (![0, 1, 2].every(i => Math.abs(pixel[i] - colour[i]) < 32)) return false;
    if (group === null) return true;
    const crop = document.querySelector('.review-crop');
    const cropImg = crop && crop.querySelector('img.review-image');
    if (!crop || crop.dataset.frame !== String(frame) || !cropImg.complete ||
        !cropImg.naturalWidth) return false;
    const strip = [...document.querySelectorAll('.review-filmstrip')]
      .find(s => s.offsetParent !== null);
    if (!strip || strip.dataset.group !== String(group)) return false;
    return [...strip.querySelectorAll('img')].every(i => i.complete && i.naturalWidth);
  };
""" + TIMED_CLICK

# The same for "whatever flag comes next" (the queue may be re-ranked under the clicks): the
# current flag differs from ``before``; its frame, crop and group are read from the page and
# window.__groups (flag id -> group).
WATCH_NEXT = """(before) => {
  window.__result = undefined;
  let t0 = null;
  const canvas = document.createElement('canvas');
  canvas.width = 4; canvas.height = 4;
  const context = canvas.getContext('2d', {willReadFrequently: true});
  const code = (f) => [(f * 53) % 200 + 30, (f * 97) % 200 + 30, (f * 29) % 200 + 30];
  const shown = () => {
    const root = document.querySelector('.review-frame');
    const current = root && root.querySelector('rect[data-role="current"]');
    if (!current || Number(current.dataset.flag) === before) return false;
    const frame = root.dataset.frame, colour = code(Number(frame));
    const img = root.querySelector('img.review-image');
    if (!img.complete || !img.naturalWidth) return false;
    if (root.dataset.kind === 'image') {  // a frame of the sample: its frame-code pixels
      context.drawImage(img, 0, 0, 12, 12, 0, 0, 4, 4);
      const pixel = context.getImageData(2, 2, 1, 1).data;
      if (![0, 1, 2].every(i => Math.abs(pixel[i] - colour[i]) < 32)) return false;
    }
    const crop = document.querySelector('.review-crop');
    const cropImg = crop && crop.querySelector('img.review-image');
    if (!crop || crop.dataset.frame !== frame || !cropImg.complete ||
        !cropImg.naturalWidth) return false;
    const strip = [...document.querySelectorAll('.review-filmstrip')]
      .find(s => s.offsetParent !== null);
    if (!strip || strip.dataset.group !== String(window.__groups[current.dataset.flag]))
      return false;
    return [...strip.querySelectorAll('img')].every(i => i.complete && i.naturalWidth);
  };
""" + TIMED_CLICK

WATCH_TEXT = """(text) => {
  window.__result = undefined;
  let t0 = null;
  const tick = () => {
    if (t0 !== null && document.body.innerText.includes(text)) {
      requestAnimationFrame(() => { window.__result = performance.now() - t0; });
      return;
    }
    requestAnimationFrame(tick);
  };
  document.addEventListener("click", () => { t0 = performance.now(); },
                            {capture: true, once: true});
  requestAnimationFrame(tick);
}"""


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def count_websocket_bytes() -> dict:
    """A counter of the bytes of every websocket message the server sends (all clients)."""
    from websockets.asyncio.connection import Connection

    counter = {"bytes": 0}
    send = Connection.send

    async def counted(self, message, text=None):
        if isinstance(message, bytes | bytearray | memoryview | str):
            counter["bytes"] += len(message)
        return await send(self, message, text)

    Connection.send = counted
    return counter


def bytes_summary(name: str, sizes: list[int]) -> str:
    values = np.array(sizes) / 1000
    return (f"{name:<44} n={len(values):3d}  p50 {np.percentile(values, 50):6.1f} kB  "
            f"p95 {np.percentile(values, 95):6.1f} kB  mean {values.mean():6.1f} kB")


def summary(name: str, times: list[float]) -> str:
    values = np.array(times)
    failed = int((values < 0).sum())
    values = values[values >= 0]
    return (f"{name:<44} n={len(values):3d}  p50 {np.percentile(values, 50):6.1f} ms  "
            f"p95 {np.percentile(values, 95):6.1f} ms  max {values.max():6.1f} ms"
            + (f"  ({failed} timed out)" if failed else ""))


def open_app_page(browser, url: str):
    """A 1400x900 page on the review app, once its frame, flag and filmstrip are drawn; the page
    and its Next button."""
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    page.goto(url)
    next_button = page.get_by_role("button", name="Next", exact=True)
    next_button.wait_for()
    page.wait_for_selector('.review-frame rect[data-role="current"]')
    page.wait_for_selector(".review-filmstrip .review-thumb img")
    return page, next_button


def measure_app(browser, sample, steps: int, warmup: int, prefetch: bool,
                received: dict) -> tuple[list, list, dict]:
    from uavdt_refine.review import FrameConfig, ReviewConfig, open_review
    from uavdt_refine.review.sample import frame_code_colour

    frames = FrameConfig() if prefetch else FrameConfig(cache_frames=1)
    config = ReviewConfig(port=free_port(), reviewer="bench", frames=frames,
                          prefetch_flags=6 if prefetch else 0)
    with tempfile.TemporaryDirectory() as journal_dir:
        server = open_review(sample.root, sample.flags_path, Path(journal_dir) / "bench.db",
                             config).start()
        try:
            page, next_button = open_app_page(browser, server.url)
            data = server.data
            times, sizes = [], []
            for step in range(1, warmup + steps + 1):
                flag = data.flag(step)
                frame = int(flag["frame"])
                page.evaluate(WATCH, [frame, int(flag["flag_id"]),
                                      list(frame_code_colour(frame)), int(flag["group"])])
                before = received["bytes"]
                next_button.click()
                page.wait_for_function("() => window.__result !== undefined", timeout=15000)
                page.wait_for_timeout(60)  # the step's last messages (button labels, marker)
                if step > warmup:
                    times.append(page.evaluate("window.__result"))
                    sizes.append(received["bytes"] - before)
            stats = {"cache_entries": len(server.frames), "cache_limit": frames.cache_frames,
                     "hits": server.frames.hits, "misses": server.frames.misses}
            page.close()
        finally:
            server.stop()
    return times, sizes, stats


def pad_flags(sample, total: int, source: Path | None) -> int:
    """Give the sample's flags file a real scan's size: ``total`` flags, the sample's first,
    then rows of ``source`` (else copies of the sample's flags), with new ids and groups and
    scores below the sample's, each source sequence (and copy) on a GT-only sequence of its
    own (``R`` + its name: a one-box GT file, no frames) so the flags per frame stay the
    source's. Returns the count."""
    import pandas as pd

    from uavdt_refine.flags import read_flags, write_flags
    from uavdt_refine.layout import open_dataset

    base = read_flags(sample.flags_path)
    pool = read_flags(source) if source is not None else base
    repeats = -(-max(0, total - len(base)) // len(pool))
    extra = pd.concat([pool] * repeats, ignore_index=True).iloc[: total - len(base)].copy()
    copy = (np.arange(len(extra)) // len(pool)).astype(str)
    extra["sequence"] = "R" + extra["sequence"].astype(str) + np.where(copy == "0", "",
                                                                       "c" + copy)
    gt_dir = open_dataset(sample.root).gt_dir
    for sequence in extra["sequence"].unique():
        (gt_dir / f"{sequence}_gt.txt").write_text("1,1,10,10,20,20,1,1,1\n")
    extra["flag_id"] = int(base["flag_id"].max()) + 1 + np.arange(len(extra))
    extra["group"] = int(base["group"].max()) + 1 + pd.factorize(
        extra["group"].astype(str) + "/" + copy)[0]
    extra["score"] = extra["score"] * float(base["score"].min()) * 0.99
    write_flags(pd.concat([base, extra], ignore_index=True), sample.flags_path.parent)
    return len(base) + len(extra)


def measure_reranking(browser, sample, steps: int, warmup: int,
                      rerank: str) -> tuple[list, list, dict]:
    """Next-flag latency on the padded sample while rankings alternate with pauses (the refit
    in a "process" or on a "thread"): the clicks during a ranking, those without, and the
    rankings done with their durations."""
    import threading

    from uavdt_refine.review import ReviewConfig, open_review

    config = ReviewConfig(port=free_port(), reviewer="bench", rerank_every=0,
                          rerank_in_process=rerank == "process")
    with tempfile.TemporaryDirectory() as journal_dir:
        server = open_review(sample.root, sample.flags_path, Path(journal_dir) / "bench.db",
                             config).start()
        data, journal, reranker = server.data, server.journal, server.reranker
        # a second reviewer's earlier work at the end of the queue: labels to learn from
        tail = [int(p) for p in range(len(data) - 1, -1, -1)]
        journal.record_many([{"action": "reject" if n % 3 else "accept",
                              "sequence": str(data.flag(p)["sequence"]),
                              "flag_id": int(data.flag_ids[p])} for n, p in
                             enumerate(tail[:300])], reviewer="other")
        stop, durations = threading.Event(), []

        def keep_ranking() -> None:
            for n, position in enumerate(tail[300:]):
                if stop.is_set():
                    return
                journal.record("reject", reviewer="other",
                               sequence=str(data.flag(position)["sequence"]),
                               flag_id=int(data.flag_ids[position]))
                start = time.perf_counter()
                reranker.request()
                while reranker.busy and not stop.is_set():
                    time.sleep(0.01)
                durations.append(time.perf_counter() - start)
                if n == 0:
                    first.set()
                else:
                    stop.wait(durations[-1])  # as long idle as it was busy

        first = threading.Event()
        try:
            page, next_button = open_app_page(browser, server.url)
            groups = dict(zip(data.flags["flag_id"].astype(int).astype(str).tolist(),
                              data.flags["group"].astype(int).tolist(), strict=True))
            page.evaluate("(groups) => { window.__groups = groups; }", groups)
            loader = threading.Thread(target=keep_ranking, daemon=True)
            loader.start()
            first.wait(180)  # the first ranking (the first fit, or the process start, is slow)
            busy, idle = [], []
            for step in range(1, warmup + steps + 1):
                current = int(page.locator('.review-frame rect[data-role="current"]')
                              .get_attribute("data-flag"))
                page.evaluate(WATCH_NEXT, current)
                ranking = reranker.busy
                next_button.click()
                page.wait_for_function("() => window.__result !== undefined", timeout=15000)
                ranking = ranking or reranker.busy
                page.wait_for_timeout(60)
                if step > warmup:
                    (busy if ranking else idle).append(page.evaluate("window.__result"))
            stop.set()
            if loader.is_alive():
                loader.join(60)
            page.close()
            stats = {"rankings": len(journal.rankings()), "flags": len(data),
                     "seconds": durations[1:]}
        finally:
            server.stop()
    return busy, idle, stats


def measure_floor(browser, steps: int, warmup: int) -> list[float]:
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    counter = {"n": 0}
    text = server.gui.add_markdown("count 0")
    button = server.gui.add_button("Tick")

    @button.on_click
    def _(_event) -> None:
        counter["n"] += 1
        text.content = f"count {counter['n']}"

    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        tick = page.get_by_role("button", name="Tick", exact=True)
        tick.wait_for()
        times = []
        for step in range(1, warmup + steps + 1):
            page.evaluate(WATCH_TEXT, f"count {step}")
            tick.click()
            page.wait_for_function("() => window.__result !== undefined", timeout=15000)
            if step > warmup:
                times.append(page.evaluate("window.__result"))
        page.close()
    finally:
        server.stop()
    return times


def server_side(sample) -> str:
    """Server work per step, without the browser: cold frame and crop preparation and the
    overlay."""
    from uavdt_refine.review.flagview import ViewConfig, fit_crop
    from uavdt_refine.review.frames import FrameConfig, FrameSource
    from uavdt_refine.review.overlay import OverlayBox, overlay_html
    from uavdt_refine.review.state import ReviewData

    data = ReviewData.load(sample.root, sample.flags_path)
    source, view = FrameSource(data.dataset, FrameConfig()), ViewConfig()
    prepare, cropping, overlay, crop_bytes = [], [], [], []
    for position in range(min(40, len(data))):
        flag = data.flag(position)
        sequence, number = str(flag["sequence"]), int(flag["frame"])
        start = time.perf_counter()
        source._decoded.clear()  # uncached: decode included
        frame = source.prepare(sequence, number)
        prepare.append(time.perf_counter() - start)
        region = fit_crop([flag[k] for k in ("left", "top", "width", "height")],
                          source.source_size(sequence), aspect=view.aspect)
        start = time.perf_counter()
        crop = source.prepare(sequence, number, region.as_tuple(), view.crop_size)
        cropping.append(time.perf_counter() - start)
        crop_bytes.append(len(crop.data_uri))
        boxes = [OverlayBox(r.left, r.top, r.width, r.height, "gt", str(r.id))
                 for r in data.gt(str(flag["sequence"])).rows(int(flag["frame"])).itertuples()]
        start = time.perf_counter()
        overlay_html(frame, boxes, "caption")
        overlay.append(time.perf_counter() - start)
    source.close()
    size = len(frame.data_uri) / 1000
    return (f"server side: frame decode+encode (cold) p50 {np.median(prepare) * 1000:.1f} ms, "
            f"crop from the decoded frame p50 {np.median(cropping) * 1000:.1f} ms, "
            f"overlay HTML p50 {np.median(overlay) * 1000:.2f} ms;\n  one frame {size:.0f} kB "
            f"as data URI at {frame.width}x{frame.height}, one crop "
            f"{np.median(crop_bytes) / 1000:.0f} kB at {crop.width}x{crop.height}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="50 steps per figure (< 1 min)")
    parser.add_argument("--steps", type=int, default=None, help="measured steps per figure")
    parser.add_argument("--rerank-flags", type=Path, default=None,
                        help="a real scan's flags.parquet whose rows fill the re-ranking runs' "
                        "queue (default: copies of the sample's flags)")
    parser.add_argument("--rerank-size", type=int, default=60_000,
                        help="flags in the re-ranking runs' queue (default 60000)")
    parser.add_argument("--no-rerank", action="store_true", help="skip the re-ranking runs")
    parser.add_argument("--rerank-only", action="store_true",
                        help="only the re-ranking runs (idle and busy)")
    args = parser.parse_args()
    steps = args.steps or (50 if args.quick else 120)
    warmup = 10
    from playwright.sync_api import sync_playwright

    from uavdt_refine.review.sample import write_review_sample

    with tempfile.TemporaryDirectory() as folder:
        sequences = ("M0101", "M0102", "M0103", "M0104")[: 2 if args.quick else 4]
        frames = 40  # ~40 flags per sequence
        sample = write_review_sample(Path(folder) / "sample", sequences=sequences,
                                     frames=int(frames), detail=10.0)
        print(f"sample: {len(sequences)} sequences x {int(frames)} frames at 1024x540, "
              f"{steps} measured steps after {warmup} warm-up steps")
        print(server_side(sample))
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                                 args=CHROMIUM_ARGS)
            received = count_websocket_bytes()
            if not args.rerank_only:
                app, sizes, stats = measure_app(browser, sample, steps, warmup, True, received)
                cold, _, _ = measure_app(browser, sample, steps, warmup, False, received)
                floor = measure_floor(browser, steps, warmup)
            if not args.no_rerank:
                size = pad_flags(sample, args.rerank_size, args.rerank_flags)
                reranking = {mode: measure_reranking(browser, sample, steps, warmup, mode)
                             for mode in ("process", "thread")}
            browser.close()
    if not args.rerank_only:
        print(summary("review app, Next -> frame, crop, filmstrip", app))
        print(summary("  same, prefetch and cache off (baseline)", cold))
        print(summary("  bare viser: click -> markdown text (floor)", floor))
        print(bytes_summary("  bytes received per Next step", sizes))
    if not args.no_rerank:
        source = args.rerank_flags or "copies of the sample's flags"
        print(f"re-ranking runs: {size} flags in the queue ({source})")
        for mode, (busy, idle, ranked) in reranking.items():
            print(f"  refit in a {mode}:")
            print(summary("    Next -> next flag, no ranking running", idle))
            print(summary("    Next -> next flag, a ranking running", busy))
            seconds = np.array(ranked["seconds"] or [np.nan])
            p95 = np.percentile([t for t in busy if t >= 0], 95)
            print(f"    {ranked['rankings']} rankings recorded, each {np.median(seconds):.1f} s "
                  f"median from request to recorded; p95 <= 150 ms while ranking: "
                  f"{'met' if p95 <= 150 else 'NOT met'} ({p95:.0f} ms)")
    if not args.rerank_only:
        print(f"frame cache: {stats['cache_entries']} of at most {stats['cache_limit']} "
              f"entries, {stats['hits']} hits / {stats['misses']} misses")
        target = np.percentile([t for t in app if t >= 0], 95)
        print(f"target p95 <= 150 ms: {'met' if target <= 150 else 'NOT met'} "
              f"({target:.0f} ms)")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
