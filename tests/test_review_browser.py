"""The review app in a real headless Chromium: render, step, decide, crash, reconnect, conflict.

Each test starts a fresh server (viser keeps state across browser sessions) on a free port; the
crash test runs it as a subprocess so it can be SIGKILLed. Frames come from the review sample,
whose top-left patch encodes the frame number, so "the frame is on screen" is checked on the
image's pixels, not just on the DOM.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import pytest

from uavdt_refine.journal import Journal
from uavdt_refine.review import ReviewConfig, open_review
from uavdt_refine.review.sample import ReviewSample, frame_code_colour, write_review_sample
from uavdt_refine.review.state import ReviewData

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]
REPO = Path(__file__).resolve().parents[1]


def artifacts_dir() -> Path:
    """Where the tests leave their screenshots (``artifacts/``, not tracked by git; the README's
    picture in ``tests/artifacts/`` is a copy of one)."""
    path = REPO / "artifacts"
    path.mkdir(exist_ok=True)
    return path


TIMEOUT_MS = 20_000

FRAME_ON_SCREEN = """([frame, flag, colour]) => {
  const root = document.querySelector('.review-frame');
  if (!root || root.dataset.frame !== String(frame)) return false;
  if (flag !== null && !root.querySelector(`rect[data-role="current"][data-flag="${flag}"]`))
    return false;
  const img = root.querySelector('img.review-image');
  if (!img.complete || !img.naturalWidth) return false;
  const canvas = document.createElement('canvas');
  canvas.width = 4; canvas.height = 4;
  const context = canvas.getContext('2d');
  context.drawImage(img, 0, 0, 12, 12, 0, 0, 4, 4);
  const pixel = context.getImageData(2, 2, 1, 1).data;
  return [0, 1, 2].every(i => Math.abs(pixel[i] - colour[i]) < 32);
}"""
SAVED_IDS = r"Saved #(\d+)(?:-#(\d+))?"


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no Chromium at {CHROMIUM} (install Debian's chromium, or set CHROMIUM)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                             args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1700, "height": 1000})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    yield page
    context.close()


@pytest.fixture(scope="module")
def sample(tmp_path_factory) -> ReviewSample:
    return write_review_sample(tmp_path_factory.mktemp("review") / "sample", frames=20)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextmanager
def review_server(sample: ReviewSample, journal: Path, **settings) -> Iterator:
    config = ReviewConfig(port=free_port(), reviewer=settings.pop("reviewer", "ana"), **settings)
    server = open_review(sample.root, sample.flags_path, journal, config).start()
    try:
        yield server
    finally:
        server.stop()


def open_app(page, url: str) -> None:
    page.goto(url)
    page.get_by_role("button", name="Accept", exact=True).wait_for()


def wait_for_flag(page, data: ReviewData, position: int) -> None:
    flag = data.flag(position)
    page.wait_for_function(FRAME_ON_SCREEN, arg=[int(flag["frame"]), int(flag["flag_id"]),
                                                 list(frame_code_colour(int(flag["frame"])))])


def click_and_wait_saved(page, button: str, after: int) -> list[int]:
    """Click a decision button and wait until the page says it was saved; the saved ids."""
    page.get_by_role("button", name=button, exact=True).click()
    page.wait_for_function(
        """([pattern, after]) => { const m = document.body.innerText.match(new RegExp(pattern));
           return m && Number(m[2] || m[1]) > after; }""", arg=[SAVED_IDS, after])
    first, last = re.search(SAVED_IDS, page.inner_text("body")).groups()
    return list(range(int(first), int(last or first) + 1))


def text_field(page, label: str):
    """A viser text input by its label (its <label for> does not point at the input)."""
    row = page.locator("div.mantine-Flex-root").filter(
        has=page.locator(f'label:text-is("{label}")'))
    return row.locator("input, textarea").last


def choose(page, label: str, option: str) -> None:
    """Pick an option of a viser dropdown (a Mantine combobox, not a <select>)."""
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def dismiss_webgl_notice(page) -> None:
    notice = page.locator(".mantine-Notification-root").filter(has_text="Software WebGL")
    if notice.count():
        notice.locator("button").first.click()
        notice.wait_for(state="detached")


def test_render_step_accept_reject_edit_lands_in_the_journal(page, sample, tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    with review_server(sample, tmp_path / "review.db") as server:
        open_app(page, server.url)
        wait_for_flag(page, data, 0)
        page.get_by_role("button", name="Next", exact=True).click()
        wait_for_flag(page, data, 1)
        page.get_by_role("button", name="Previous", exact=True).click()
        wait_for_flag(page, data, 0)

        assert click_and_wait_saved(page, "Accept", 0) == [1]
        wait_for_flag(page, data, 1)  # advanced to the next undecided flag
        assert click_and_wait_saved(page, "Reject", 1) == [2]
        wait_for_flag(page, data, 2)
        left = page.get_by_label("Left", exact=True)
        left.fill("123.4")
        left.press("Enter")
        page.wait_for_selector('rect[data-role="draft"]')  # the server has the edited field
        assert click_and_wait_saved(page, "Save edit", 2) == [3]
        wait_for_flag(page, data, 3)
        page.get_by_text(f"Reviewed 3 / {len(data)}").wait_for()

        # back to the accepted flag: drawn in the accepted style, its history on the page
        choose(page, "Status", "all")
        page.get_by_role("button", name="Previous", exact=True).click()
        wait_for_flag(page, data, 2)
        page.get_by_text(re.compile(r"#3 edit by ana")).wait_for()
        page.wait_for_selector(f'rect[data-role="current"][data-flag="{data.flag_ids[2]}"]')

        history = server.journal.history()
    assert list(history["action"]) == ["accept", "reject", "edit"]
    assert list(history["flag_id"]) == [int(data.flag_ids[p]) for p in (0, 1, 2)]
    assert set(history["reviewer"]) == {"ana"}
    edit = history.iloc[2]["payload"]
    flag = data.flag(2)
    assert edit["left"] == pytest.approx(123.4)
    assert edit["width"] == pytest.approx(round(float(flag["width"]), 1))
    assert not (sample.root / "review.db").exists()


def test_a_scanned_synthetic_dataset_is_reviewed_a_group_at_a_time(page, tmp_path):
    """The real pipeline: synthesised UAVDT-layout data, the scan's flags and proposals."""
    from uavdt_refine.scan import run_scan
    from uavdt_refine.synth import synthesize_dataset

    synthesize_dataset(tmp_path / "data", sequences=1, frames=40, seed=1)
    run_scan(tmp_path / "data", tmp_path / "scan", progress=False, report=False)
    sample = ReviewSample(root=tmp_path / "data", flags_path=tmp_path / "scan" / "flags.parquet",
                          truth=None)
    data = ReviewData.load(sample.root, sample.flags_path)
    assert data.has_proposals() and len(data) > 0
    first = data.flag(0)
    group = data.flags.loc[data.flags["group"] == first["group"], "flag_id"]
    with review_server(sample, tmp_path / "review.db") as server:
        open_app(page, server.url)
        page.wait_for_selector(f'.review-frame[data-frame="{int(first["frame"])}"] '
                               f'rect[data-role="current"][data-flag="{int(first["flag_id"])}"]')
        page.wait_for_function("() => { const i = document.querySelector('img.review-image');"
                               " return i && i.complete && i.naturalWidth > 0; }")
        page.wait_for_selector('rect[data-role="proposal"]', state="attached")
        page.wait_for_selector(".review-filmstrip .review-thumb img")
        page.set_viewport_size({"width": 1400, "height": 900})
        page.wait_for_timeout(600)  # the docked panels settle to the new width
        dismiss_webgl_notice(page)
        page.screenshot(path=str(artifacts_dir() / "review-app.png"))
        ids = click_and_wait_saved(page, "Accept group", 0)
        history = server.journal.history()
    assert len(ids) == len(group)
    assert sorted(history["flag_id"]) == sorted(group)
    assert set(history["action"]) == {"accept"}


def test_keyboard_shortcuts_and_a_dataset_without_images(page, tmp_path):
    sample = write_review_sample(tmp_path / "gt-only", frames=12, images=False, proposals=False)
    data = ReviewData.load(sample.root, sample.flags_path)
    with review_server(sample, tmp_path / "review.db") as server:
        open_app(page, server.url)
        first = int(data.flag_ids[0])
        page.wait_for_selector(f'.review-frame[data-kind="blank"] '
                               f'rect[data-role="current"][data-flag="{first}"]')
        page.mouse.click(5, 990)  # focus the page, not an input
        page.keyboard.press("a")
        page.get_by_text("Saved #1").wait_for()
        page.keyboard.press("r")
        page.get_by_text("Saved #2").wait_for()
        page.keyboard.press("u")
        page.get_by_text("Saved #3").wait_for()
        page.keyboard.press("p")
        page.wait_for_selector(f'rect[data-role="current"][data-flag="{data.flag_ids[1]}"]')
        history = server.journal.history()
        assert server.journal.flag_status() == {first: "accept"}
    assert list(history["action"]) == ["accept", "reject", "undo"]
    assert history.iloc[2]["payload"] == {"decision_id": 2}


def test_shift_drag_on_the_canvas_fills_the_box_fields(page, sample, tmp_path):
    with review_server(sample, tmp_path / "review.db") as server:
        open_app(page, server.url)
        page.wait_for_selector('.review-frame rect[data-role="current"]')
        page.get_by_text("Draw on canvas").click()
        page.wait_for_timeout(800)  # the frame panel folds away, the canvas gets the frame
        canvas = max(page.locator("canvas").all(),
                     key=lambda c: (c.bounding_box() or {"width": 0})["width"])
        box = canvas.bounding_box()
        start = (box["x"] + 0.25 * box["width"], box["y"] + 0.25 * box["height"])
        end = (box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
        page.keyboard.down("Shift")
        page.mouse.move(*start)
        page.mouse.down()
        page.mouse.move(*end, steps=8)
        page.mouse.up()
        page.keyboard.up("Shift")
        width, height = server.frames.source_size(server.data.sequences[0])
        left = page.get_by_label("Left", exact=True)
        for _ in range(100):  # the fields change once the server handled the gesture
            if abs(float(left.input_value()) - 0.25 * width) < 8:
                break
            page.wait_for_timeout(100)
        values = [float(page.get_by_label(name, exact=True).input_value())
                  for name in ("Left", "Top", "Width", "Height")]
    assert values == pytest.approx([0.25 * width, 0.25 * height, 0.25 * width, 0.25 * height],
                                   abs=8)


def test_two_reviewers_and_two_tabs_see_each_other_and_conflicts_are_kept(browser, sample,
                                                                             tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    journal = tmp_path / "shared.db"
    context = browser.new_context(viewport={"width": 1700, "height": 1000})
    try:
        with review_server(sample, journal, reviewer="ana") as one, \
                review_server(sample, journal, reviewer="bo") as two:
            # A and C: two tabs of one server; B: another server process's view of the journal
            page_a, page_b, page_c = (context.new_page() for _ in range(3))
            for page, server in ((page_a, one), (page_b, two), (page_c, one)):
                page.set_default_timeout(TIMEOUT_MS)
                open_app(page, server.url)
                wait_for_flag(page, data, 0)
                page.get_by_text("Advance after deciding").click()
            flag_id = int(data.flag_ids[0])
            assert click_and_wait_saved(page_a, "Accept", 0) == [1]
            # B sees A's decision live, on the flag it is looking at
            page_b.get_by_text(f"Live: ana accepted flag {flag_id} (#1)").wait_for()
            page_b.get_by_text(f"Reviewed 1 / {len(data)}").wait_for()
            assert click_and_wait_saved(page_b, "Reject", 1) == [2]
            page_a.get_by_text(f"Live: bo rejected flag {flag_id} (#2)").wait_for()
            page_c.get_by_text(f"Live: bo rejected flag {flag_id} (#2)").wait_for()
            page_a.wait_for_selector(f'rect[data-role="current"][data-flag="{flag_id}"]')
            page_a.get_by_text(re.compile(r"flag .*rejected")).first.wait_for()
    finally:
        context.close()
    with Journal.open_for(journal, flags_path=sample.flags_path, dataset_root=sample.root) as j:
        history = j.history(flag_id)
        assert list(zip(history["action"], history["reviewer"], strict=True)) == [
            ("accept", "ana"), ("reject", "bo")]
        assert j.flag_status() == {flag_id: "reject"}


def start_subprocess_server(sample: ReviewSample, journal: Path, port: int,
                            *options: str) -> tuple:
    process = subprocess.Popen(
        [sys.executable, "-m", "uavdt_refine.cli", "review", str(sample.root), "--flags",
         str(sample.flags_path), "--journal", str(journal), "--port", str(port),
         "--reviewer", "kim", *options],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    found: dict[str, str] = {}
    ready = threading.Event()

    def read() -> None:
        for line in process.stdout:
            match = re.search(r"Review app at (http://\S+)", line)
            if match:
                found["url"] = match.group(1)
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(60) or "url" not in found:
        process.kill()
        raise AssertionError("the review server did not print its URL")
    return process, found["url"]


def test_sigkill_mid_session_loses_no_decision_shown_as_saved(page, sample, tmp_path):
    journal, port = tmp_path / "review.db", free_port()
    process, url = start_subprocess_server(sample, journal, port)
    shown: list[int] = []
    try:
        open_app(page, url)
        page.wait_for_selector('.review-frame rect[data-role="current"]')
        for button in ("Accept", "Reject", "Accept group", "Accept", "Add box"):
            shown += click_and_wait_saved(page, button, max(shown, default=0))
        note = text_field(page, "Note")
        note.fill("dust on the lens")
        note.press("Enter")
        shown += click_and_wait_saved(page, "Save note", max(shown))
        page.get_by_role("button", name="Reject", exact=True).click()  # in flight when killed
        os.kill(process.pid, signal.SIGKILL)
        assert process.wait(10) == -signal.SIGKILL

        with Journal.open_for(journal, flags_path=sample.flags_path,
                              dataset_root=sample.root) as j:
            history = j.history()
            reviewed = len(j.flag_status())
        assert set(shown) <= set(history["decision_id"])
        assert history.set_index("decision_id").loc[shown[:2], "action"].tolist() == [
            "accept", "reject"]

        # same port: the page reconnects by itself (a new tab session: nothing saved in it
        # yet) and shows the journal's state
        process, url = start_subprocess_server(sample, journal, port)
        page.get_by_text("Nothing saved in this tab yet.").wait_for(timeout=30_000)
        total = len(ReviewData.load(sample.root, sample.flags_path))
        page.get_by_text(f"Reviewed {reviewed} / {total}").wait_for()
        after = click_and_wait_saved(page, "Accept", int(history["decision_id"].max()))
        assert after[0] > max(history["decision_id"])
    finally:
        process.kill()
        process.wait(10)
    with Journal.open_for(journal, flags_path=sample.flags_path, dataset_root=sample.root) as j:
        assert set(shown + after) <= set(j.history()["decision_id"])
    # the dataset is only read: nothing was written into it
    assert sorted(p.name for p in sample.root.iterdir()) == [
        "UAV-benchmark-M", "UAV-benchmark-MOTD_v1.0"]


def test_an_excluded_flag_has_its_own_colour_kind_filter_and_caption(page, tmp_path):
    from uavdt_refine.flags import normalise_flags, read_flags, write_flags
    from uavdt_refine.review.overlay import STYLES

    sample = write_review_sample(tmp_path / "excluded", frames=12, images=False, proposals=False)
    flags = read_flags(sample.flags_path)
    evidence = json.dumps({"out_of_view": 3, "border_distance": 40.0, "support_share": 0.5,
                           "stretch_length": 1})
    extra = pd.DataFrame([{"flag_id": len(flags) + n, "sequence": flags["sequence"].iloc[0],
                           "frame": 4, "kind": "excluded", "left": 40.0 + 60 * n, "top": 300.0,
                           "width": 30.0, "height": 20.0, "gt_id": 50 + n, "proposal_id": -1,
                           "group": int(flags["group"].max()) + 1 + n, "score": 0.99 - 0.01 * n,
                           "category": 1, "evidence": evidence} for n in range(2)])
    write_flags(normalise_flags(pd.concat([flags, extra], ignore_index=True)),
                sample.flags_path.parent)
    first, second = (int(f) for f in extra["flag_id"])
    with review_server(sample, tmp_path / "review.db") as server:
        open_app(page, server.url)
        page.wait_for_selector(f'rect[data-role="current"][data-flag="{first}"]')
        other = page.locator(f'.review-frame rect[data-role="excluded"][data-flag="{second}"]')
        assert other.get_attribute("stroke") == STYLES["excluded"].colour
        assert "excluded" in page.inner_text(".review-frame")
        assert "marked out of view (small)" in page.inner_text(".review-frame")
        choose(page, "Kind", "excluded")
        page.wait_for_selector(f'rect[data-role="current"][data-flag="{first}"]')
        page.mouse.click(5, 990)
        page.keyboard.press("n")
        page.wait_for_selector(f'rect[data-role="current"][data-flag="{second}"]')


CROP_STATE = """() => {
  const crop = document.querySelector('.review-crop');
  const img = crop && crop.querySelector('img.review-image');
  if (!img || !img.complete || !img.naturalWidth) return null;
  return {frame: Number(crop.dataset.frame), zoom: Number(crop.dataset.zoom),
          region: crop.dataset.region.split(',').map(Number)};
}"""


def crop_state(page, **expected) -> dict:
    """The flag view's frame, zoom and region once it shows what ``expected`` says."""
    page.wait_for_function(
        """([state, expected]) => { const s = eval(state)();
           return s && Object.entries(expected).every(([k, v]) => s[k] === v); }""",
        arg=[CROP_STATE, expected])
    return page.evaluate(CROP_STATE)


def magenta_near(shot, x: float, y: float, reach: int = 4) -> bool:
    """Whether the current flag's colour (#ff2bd6) is drawn within ``reach`` px of (x, y)."""
    import cv2
    import numpy as np

    image = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    patch = image[max(0, round(y) - reach):round(y) + reach + 1,
                  max(0, round(x) - reach):round(x) + reach + 1].astype(int)
    return bool((np.abs(patch - (255, 43, 214)).max(axis=2) < 60).any())


@pytest.mark.parametrize("viewport", [(1400, 900), (1280, 800)])
def test_the_flag_view_magnifies_the_flag_and_the_page_is_2d_and_fits(browser, sample, tmp_path,
                                                                     viewport):
    data = ReviewData.load(sample.root, sample.flags_path)
    flag = data.flag(0)
    width, height = viewport
    context = browser.new_context(viewport={"width": width, "height": height})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    try:
        with review_server(sample, tmp_path / "review.db") as server:
            open_app(page, server.url)
            wait_for_flag(page, data, 0)
            state = crop_state(page, frame=int(flag["frame"]), zoom=1)
            page.wait_for_selector(".review-filmstrip .review-thumb img")
            dismiss_webgl_notice(page)
            page.wait_for_timeout(300)

            # the crop's pixels: the flag's box drawn in the current-flag colour where the
            # geometry says, around the magnified vehicle
            left, top, region_width, region_height = state["region"]
            view = page.locator(".review-crop .review-crop-view > div").first
            box = view.bounding_box()
            shot = view.screenshot()
            scale = box["width"] / region_width
            mid_y = (float(flag["top"]) + float(flag["height"]) / 2 - top) * scale
            left_x = (float(flag["left"]) - left) * scale
            right_x = (float(flag["left"]) + float(flag["width"]) - left) * scale
            assert magenta_near(shot, left_x, mid_y) and magenta_near(shot, right_x, mid_y)
            assert not magenta_near(shot, 5, 5)
            assert scale > 2.5  # magnified: the box is several times its size on the frame

            # all three views on the page without scrolling; the region outlined on the frame
            for selector in (".review-frame img.review-image", ".review-crop img",
                             ".review-filmstrip"):
                shown = page.locator(selector).first.bounding_box()
                assert shown["y"] >= 0 and shown["y"] + shown["height"] <= height, selector
                assert shown["x"] + shown["width"] <= width, selector
            outline = page.locator('.review-frame rect[data-role="crop_area"]')
            assert [float(outline.get_attribute(k)) for k in ("x", "y", "width", "height")] \
                == pytest.approx(state["region"])

            # 2D: no viser logo (an axis triad) and a blank scene canvas (no world axes)
            assert page.locator('[title="About Viser"]').count() == 0
            uniform = page.evaluate("""() => {
              const canvas = [...document.querySelectorAll('canvas')]
                .sort((a, b) => b.width * b.height - a.width * a.height)[0];
              const probe = document.createElement('canvas');
              probe.width = 16; probe.height = 16;
              const context = probe.getContext('2d');
              context.drawImage(canvas, 0, 0, 16, 16);
              const pixels = context.getImageData(0, 0, 16, 16).data;
              let spread = 0;
              for (let i = 0; i < pixels.length; i += 4)
                for (let c = 0; c < 3; c++) spread = Math.max(spread,
                                                              Math.abs(pixels[i + c] - pixels[c]));
              return spread;
            }""")
            assert uniform < 8

            # the zoom keys: in halves the region's width... roughly; out widens it
            page.mouse.click(width - 5, height - 5)  # focus the page, not an input
            page.keyboard.press("i")
            zoomed = crop_state(page, zoom=1.5)
            assert zoomed["region"][2] < region_width
            page.keyboard.press("o")
            page.keyboard.press("o")
            wider = crop_state(page, zoom=0.75)
            assert wider["region"][2] > region_width
            assert server.journal.history().empty
    finally:
        context.close()


def test_a_filmstrip_click_and_the_stretch_keys_move_along_the_stretch(page, sample, tmp_path):
    data = ReviewData.load(sample.root, sample.flags_path)
    flag = data.flag(0)
    stretch = sorted(data.flags.loc[data.flags["group"] == flag["group"], "frame"].astype(int))
    with review_server(sample, tmp_path / "review.db") as server:
        open_app(page, server.url)
        wait_for_flag(page, data, 0)
        thumbs = page.locator(".review-filmstrip .review-thumb")
        thumbs.first.wait_for()
        frames = [int(t.get_attribute("data-frame")) for t in thumbs.all()]
        assert frames[0] == stretch[0] and frames[-1] == stretch[-1]
        assert len(frames) == min(12, len(stretch))
        target = next(f for f in frames if f != int(flag["frame"]))
        page.locator(f'.review-filmstrip .review-thumb[data-frame="{target}"]').click()
        page.wait_for_function(FRAME_ON_SCREEN, arg=[target, None, list(frame_code_colour(target))])
        crop_state(page, frame=target)
        page.get_by_text(f"frame {target}/").first.wait_for()  # the caption
        slider = page.locator("div.mantine-Flex-root").filter(
            has=page.locator('label:text-is("Frame")')).locator("input").last
        page.wait_for_function("([el, v]) => el.value === v",
                               arg=[slider.element_handle(), str(target)])
        # the flag stays selected: the caption says where it is
        where = f"(the flag is on {flag['sequence']} frame {int(flag['frame'])})"
        page.get_by_text(where).wait_for()

        # L / J step through the stretch's frames
        page.mouse.click(5, 990)
        page.keyboard.press("l")
        after = stretch[stretch.index(target) + 1]
        page.wait_for_function(FRAME_ON_SCREEN, arg=[after, None, list(frame_code_colour(after))])
        page.keyboard.press("j")
        page.wait_for_function(FRAME_ON_SCREEN,
                               arg=[target, None, list(frame_code_colour(target))])
        outlined = """() => [...document.querySelectorAll('.review-filmstrip .review-thumb')]
          .filter(t => t.offsetParent && getComputedStyle(t).outlineStyle === 'solid')
          .map(t => Number(t.dataset.frame))"""
        page.wait_for_function(f"() => JSON.stringify(({outlined})()) === '[{target}]'")
        assert server.journal.history().empty


def number_field(page, label: str):
    """A viser number or slider input by its exact label."""
    return page.locator("div.mantine-Flex-root").filter(
        has=page.locator(f'label:text-is("{label}")')).locator("input").last


def set_number(page, label: str, value: float) -> None:
    field = number_field(page, label)
    field.fill(str(value))
    field.press("Enter")


def press_and_wait_saved(page, key: str, after: int) -> list[int]:
    page.mouse.click(5, 990)  # focus the page, not an input
    page.keyboard.press(key)
    page.wait_for_function(
        """([pattern, after]) => { const m = document.body.innerText.match(new RegExp(pattern));
           return m && Number(m[2] || m[1]) > after; }""", arg=[SAVED_IDS, after])
    first, last = re.search(SAVED_IDS, page.inner_text("body")).groups()
    return list(range(int(first), int(last or first) + 1))


def exported_rows(sample: ReviewSample, journal: Path, out: Path, sequence: str,
                  track: int) -> list[str]:
    from uavdt_refine.export import export_from_journal

    export_from_journal(sample.root, journal, out, flags_path=sample.flags_path)
    lines = (out / "GT" / f"{sequence}_gt_whole.txt").read_text().splitlines()
    return [line for line in lines if line.split(",")[1] == str(track)]


def test_a_keyframe_edit_shows_its_draft_and_lands_interpolated_in_the_export(page, sample,
                                                                              tmp_path):
    journal = tmp_path / "review.db"
    sequence = ReviewData.load(sample.root, sample.flags_path).flag(0)["sequence"]
    with review_server(sample, journal) as server:
        open_app(page, server.url)
        page.wait_for_selector('.review-frame rect[data-role="current"]')
        set_number(page, "Track", 1)
        for frame, left in ((4, 100), (8, 140)):
            set_number(page, "Frame", frame)
            page.wait_for_selector(f'.review-frame[data-frame="{frame}"]')
            for label, value in (("Left", left), ("Top", 200), ("Width", 30), ("Height", 20)):
                set_number(page, label, value)
            # the server has all four fields: viser throttles a field's updates, so a key
            # pressed right after the last one could reach the server first
            page.wait_for_selector(f'.review-frame[data-frame="{frame}"] rect[data-role="draft"]'
                                   f'[x="{left:.1f}"][y="200.0"][width="30.0"][height="20.0"]')
            page.mouse.click(5, 990)
            page.keyboard.press("k")
            page.wait_for_selector(f'.review-frame[data-frame="{frame}"] '
                                   'rect[data-role="keyframe"]')
        set_number(page, "Frame", 6)
        draft = page.locator('.review-frame[data-frame="6"] rect[data-role="interpolated"]')
        draft.wait_for()
        assert float(draft.get_attribute("x")) == pytest.approx(120)
        assert press_and_wait_saved(page, "w", 0) == [1]
        page.wait_for_selector('.review-frame[data-frame="6"] rect[data-role="gt_modified"]')
        history = server.journal.history()
    assert history["action"].tolist() == ["keyframes"]
    payload = history.iloc[0]["payload"]
    assert payload["id"] == 1 and [k["frame"] for k in payload["keyframes"]] == [4, 8]
    rows = exported_rows(sample, journal, tmp_path / "out", sequence, 1)
    assert [row for row in rows if 4 <= int(row.split(",")[0]) <= 8] == [
        f"{frame},1,{100 + 10 * (frame - 4)},200,30,20,1,1,1" for frame in range(4, 9)]


def test_merge_a_duplicate_into_its_twin_split_and_undo_from_the_keyboard(page, tmp_path):
    sample = write_review_sample(tmp_path / "tracks", frames=20, track_errors=True)
    data = ReviewData.load(sample.root, sample.flags_path)
    first = data.flag(0)
    assert first["kind"] == "duplicate" and int(first["gt_id"]) == 7
    journal = tmp_path / "review.db"
    with review_server(sample, journal) as server:
        open_app(page, server.url)
        wait_for_flag(page, data, 0)
        page.get_by_text("Other id choices: 0 = new, 1 = 1").wait_for()  # the twin, chosen
        assert press_and_wait_saved(page, "m", 0) == [1]
        # every duplicate flag of the group is decided: the queue moves past them
        page.wait_for_function(
            "(f) => !document.querySelector(`rect[data-role='current'][data-flag='${f}']`)",
            arg=int(first["flag_id"]))
        set_number(page, "Track", 2)
        set_number(page, "Frame", 15)
        page.wait_for_selector('.review-frame[data-frame="15"]')
        assert press_and_wait_saved(page, "t", 1) == [2]
        page.wait_for_selector('.review-frame[data-frame="15"] rect[data-role="gt_modified"]')
        assert press_and_wait_saved(page, "u", 2) == [3]
        page.wait_for_function("() => !document.querySelector('.review-frame[data-frame=\"15\"]"
                               " rect[data-role=\"gt_modified\"]')")
        history = server.journal.history()
        status = server.journal.flag_status()
    assert history["action"].tolist() == ["merge", "split", "undo"]
    merge = history.iloc[0]
    assert {k: merge["payload"][k] for k in ("id", "other")} == {"id": 1, "other": 7}
    duplicates = data.flags.loc[data.flags["group"] == first["group"], "flag_id"].tolist()
    assert sorted(merge["payload"]["flags"]) == sorted(duplicates)
    assert {status[f] for f in duplicates} == {"merge"}
    assert history.iloc[1]["payload"] == {"id": 2, "frame": 15}
    rows = exported_rows(sample, journal, tmp_path / "out", str(first["sequence"]), 7)
    assert rows == []  # merged into track 1; the undone split left track 2 whole
    track_2 = exported_rows(sample, journal, tmp_path / "out2", str(first["sequence"]), 2)
    assert len(track_2) == 20 - 3  # its gap of three frames


def test_sigkill_right_after_a_track_edit_is_saved_loses_nothing(page, tmp_path):
    sample = write_review_sample(tmp_path / "tracks", frames=20, track_errors=True)
    data = ReviewData.load(sample.root, sample.flags_path)
    missing = data.flags[(data.flags["kind"] == "missing") & (data.flags["proposal_id"] == 104)]
    journal, port = tmp_path / "review.db", free_port()
    process, url = start_subprocess_server(sample, journal, port)
    try:
        open_app(page, url)
        wait_for_flag(page, data, 0)
        assert press_and_wait_saved(page, "m", 0) == [1]  # merge the duplicate
        choose(page, "Kind", "missing")
        while True:  # the queue's missing flags: the stopped track's stretch comes first
            flag = page.locator('.review-frame rect[data-role="current"]').get_attribute(
                "data-flag")
            if int(flag) in set(missing["flag_id"]):
                break
            page.get_by_role("button", name="Next", exact=True).click()
            page.wait_for_timeout(200)
        shown = data.flag(data.position(int(flag)))
        stretch = missing.loc[missing["sequence"] == shown["sequence"], "flag_id"]
        page.get_by_text("1 = 4").wait_for()  # track 4 stops right before the stretch
        assert press_and_wait_saved(page, "x", 1) == [2]
        os.kill(process.pid, signal.SIGKILL)
        assert process.wait(10) == -signal.SIGKILL
    finally:
        process.kill()
        process.wait(10)
    with Journal.open_for(journal, flags_path=sample.flags_path, dataset_root=sample.root) as j:
        history = j.history()
    assert history["action"].tolist() == ["merge", "extend"]
    assert history.iloc[1]["payload"] == {"id": 4, "flags": sorted(stretch)}
    assert history.iloc[1]["flag_id"] == int(flag)
    rows = exported_rows(sample, journal, tmp_path / "out", str(shown["sequence"]), 4)
    assert len(rows) == 20  # frames 1-10 annotated, 11-20 extended
