"""Keystrokes per decision: a scripted keyboard-only reviewer fixes tracks in the review app.

Runs the review app on the review sample with its track errors (``write_review_sample(...,
track_errors=True)``, 84 frames: a track whose annotation stops halfway, leaving a 40-frame
missing stretch; a vehicle never annotated, a 40-frame missing stretch; a track annotating
another vehicle twice, duplicate flags with their twin), and drives headless Chromium with key
presses only (Playwright). For each task it counts the keys pressed from the moment the flag is
on screen to the moment the page says "Saved", and checks the journal row:

* extend a 40-frame missing stretch onto the existing track it continues (``X``);
* accept a 40-frame missing stretch as a new track (``0`` ``X``);
* merge a duplicate flag's track into its twin (``M``).

Reports keystrokes per decision and decisions per minute (wall time from the first key to the
last "Saved", over every task and sequence).

    .venv/bin/python tools/bench_review_keystrokes.py
"""

from __future__ import annotations

import argparse
import re
import socket
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]
SAVED = r"Saved #(\d+)"


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sequences", type=int, default=2)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from playwright.sync_api import sync_playwright

    from uavdt_refine.review import ReviewConfig, open_review
    from uavdt_refine.review.sample import write_review_sample
    from uavdt_refine.review.state import ReviewData

    names = tuple(f"M01{n + 1:02d}" for n in range(args.sequences))
    work = Path(tempfile.mkdtemp(prefix="bench-keys-"))
    sample = write_review_sample(work / "sample", sequences=names, frames=84, track_errors=True)
    data = ReviewData.load(sample.root, sample.flags_path)
    flags = data.flags
    server = open_review(sample.root, sample.flags_path, work / "review.db",
                         ReviewConfig(port=free_port(), reviewer="bench")).start()
    results: dict[str, list[int]] = {}
    try:
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                                 args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1700, "height": 1000})
            page.set_default_timeout(20_000)
            page.goto(server.url)
            page.get_by_role("button", name="Accept", exact=True).wait_for()
            page.mouse.click(5, 990)  # focus the page, not an input
            saved = 0
            started = None

            def shown_flag() -> int:
                return int(page.locator('.review-frame rect[data-role="current"]')
                           .get_attribute("data-flag"))

            def decide(keys: list[str], task: str) -> None:
                nonlocal saved, started
                started = started or time.perf_counter()
                for key in keys:
                    page.keyboard.press(key)
                page.wait_for_function(
                    """([pattern, after]) => { const m = document.body.innerText.match(
                       new RegExp(pattern)); return m && Number(m[1]) > after; }""",
                    arg=[SAVED, saved])
                saved = int(re.search(SAVED, page.inner_text("body")).group(1))
                results.setdefault(task, []).append(len(keys))

            # the queue, highest score first: each sequence's duplicate flags, its stopped
            # track's stretch, its untracked vehicle's stretch; everything else is skipped
            # with N (navigation, not counted)
            done = 0
            while done < 3 * len(names):
                page.wait_for_selector('.review-frame rect[data-role="current"]')
                flag = flags.loc[flags["flag_id"] == shown_flag()].iloc[0]
                if flag["kind"] == "duplicate":
                    decide(["m"], "merge a duplicate into its twin")
                elif flag["kind"] == "missing" and int(flag["proposal_id"]) == 104:
                    page.get_by_text("1 = 4").wait_for()
                    decide(["x"], "extend a 40-frame stretch onto its track")
                elif flag["kind"] == "missing" and int(flag["proposal_id"]) == 106:
                    decide(["0", "x"], "a 40-frame stretch as a new track")
                else:
                    page.keyboard.press("n")
                    page.wait_for_function(
                        "(f) => !document.querySelector("
                        "`rect[data-role='current'][data-flag='${f}']`)", arg=int(flag["flag_id"]))
                    continue
                done += 1
                page.wait_for_function(
                    "(f) => !document.querySelector(`rect[data-role='current'][data-flag='${f}']`)",
                    arg=int(flag["flag_id"]))
            elapsed = time.perf_counter() - started
            browser.close()
        history = server.journal.history()
    finally:
        server.stop()
    actions = history["action"].tolist()
    assert actions.count("merge") == actions.count("extend") / 2 == len(names), actions
    extends = history[history["action"] == "extend"]
    assert sorted(len(p["flags"]) for p in extends["payload"]) == [40] * 2 * len(names)
    assert sorted(p.get("id", 0) for p in extends["payload"]) == [0] * len(names) + [4] * len(
        names)
    print(f"review sample: {len(names)} sequences x 84 frames; keyboard-only reviewer")
    print(f"{'task':<45} {'decisions':>9} {'keys/decision':>13}")
    for task, keys in results.items():
        print(f"{task:<45} {len(keys):>9} {sum(keys) / len(keys):>13.1f}")
    count = sum(len(keys) for keys in results.values())
    print(f"{count} decisions ({len(history)} journal rows) in {elapsed:.1f} s: "
          f"{60 * count / elapsed:.0f} decisions per minute")
    return 0


if __name__ == "__main__":
    sys.exit(main())
