"""The browser review app: one viser server, one :class:`Session` per browser tab.

Layout: a wide panel docked left holds the views: the frame with its overlay (an HTML
``<img>`` + SVG layer: measured ~50 ms from click to pixels here, against ~150-250 ms for an
image on viser's 3D scene canvas), next to it the flag view (a magnified crop around the
current flag), and under them the filmstrip of the flag's stretch (see
:mod:`~uavdt_refine.review.flagview`). The controls are docked right. The app is 2D: viser's
logo (an axis triad) and world axes are hidden and the camera is held still; the scene canvas
is used only while drawing a box, because viser's rectangle-select gesture (shift-drag) lives
there.

State: every decision goes to the :class:`~uavdt_refine.journal.Journal` first and is shown as
saved only after the commit returned. A poller thread watches the journal (a cheap
``max(decision_id)`` query a few times a second) and pushes news to every tab, so two tabs, two
servers or two reviewers on one journal see each other's decisions live. What a tab is looking
at (current flag, filters) is per tab and ephemeral; everything that matters is in the journal,
so a restarted server resumes exactly.
"""

from __future__ import annotations

import getpass
import html
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import viser

from uavdt_refine.formats import CATEGORY_NAMES
from uavdt_refine.journal import Journal
from uavdt_refine.layout import DatasetError, check_sequence_name
from uavdt_refine.ranking import RankConfig
from uavdt_refine.review.decisions import DecisionCommands
from uavdt_refine.review.flagview import (
    ZOOM_MAX,
    ZOOM_MIN,
    ZOOM_STEP,
    CropRegion,
    ViewConfig,
    crop_area_legend,
    crop_boxes,
    filmstrip_frames,
    filmstrip_html,
    filmstrip_marker,
    fit_crop,
    views_html,
    zoom_step,
)
from uavdt_refine.review.frames import FrameConfig, FrameSource
from uavdt_refine.review.overlay import (
    STATUS_WORDS,
    OverlayBox,
    describe_flag,
    draw_boxes,
    gt_overlay_boxes,
    legend_html,
)
from uavdt_refine.review.panel import KEYS_HELP, bind, bind_hotkeys, build_controls
from uavdt_refine.review.rerank import RankingCommands, Reranker
from uavdt_refine.review.state import ReviewData, ReviewState, next_position
from uavdt_refine.review.track_edit import TrackEditor

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
ACTION_WORDS = {"accept": "accepted", "reject": "rejected", "edit": "edited", "add": "added a box",
                "delete": "deleted a GT box", "modify": "changed a GT box", "note": "noted",
                "undo": "undid", "keyframes": "set keyframes of a track", "merge": "merged tracks",
                "split": "split a track", "reid": "renamed a track",
                "delete_range": "deleted frames of a track", "extend": "extended a track"}


def default_reviewer() -> str:
    try:
        return getpass.getuser() or "reviewer"
    except (KeyError, OSError):
        return "reviewer"


@dataclass(frozen=True)
class ReviewConfig:
    """Settings of a review server.

    host / allow_remote: the viewer has no login, so anything but a loopback address must be
        asked for explicitly with ``allow_remote=True``.
    port: viser binds the next free port when this one is taken; read :attr:`ReviewServer.url`.
    reviewer: the default name written with each decision (each tab can change it).
    poll_interval: seconds between checks for other processes' decisions; lower is livelier and
        costs one tiny query per tick.
    prefetch_flags: how many upcoming flags' frames are prepared ahead of the reviewer.
    play_fps: frame rate of the Play button.
    rerank_every: re-rank the undecided queue in the background after this many decisions
        (any reviewer's; 0: only when asked); see :mod:`~uavdt_refine.review.rerank`.
    rerank_in_process: refit in a worker process (no GIL shared with the page's callbacks;
        one more process) rather than on a thread.
    rank: the re-ranking model's settings (:class:`~uavdt_refine.ranking.RankConfig`).
    frames: display size, JPEG quality and cache size of the frames.
    view: size, fit and zoom of the flag view and the filmstrip.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    allow_remote: bool = False
    reviewer: str = field(default_factory=default_reviewer)
    poll_interval: float = 0.3
    prefetch_flags: int = 6
    play_fps: float = 10.0
    rerank_every: int = 25
    rerank_in_process: bool = True
    rank: RankConfig = field(default_factory=RankConfig)
    frames: FrameConfig = field(default_factory=FrameConfig)
    view: ViewConfig = field(default_factory=ViewConfig)

    def __post_init__(self) -> None:
        if self.host not in LOCAL_HOSTS and not self.allow_remote:
            raise ValueError(f"host {self.host!r} would expose the review app (it has no login) "
                             "to other machines; pass --allow-remote if that is intended")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be 0..65535, got {self.port}")
        if not self.reviewer.strip():
            raise ValueError("reviewer must be a non-empty name")
        if not 0.05 <= self.poll_interval <= 10:
            raise ValueError(f"poll_interval must be 0.05..10 seconds, got {self.poll_interval}")
        if not 0 <= self.prefetch_flags <= 64:
            raise ValueError(f"prefetch_flags must be 0..64, got {self.prefetch_flags}")
        if not 0.5 <= self.play_fps <= 60:
            raise ValueError(f"play_fps must be 0.5..60, got {self.play_fps}")
        if isinstance(self.rerank_every, bool) or not isinstance(self.rerank_every, int) or \
                self.rerank_every < 0:
            raise ValueError(f"rerank_every must be an integer >= 0 (0: never), got "
                             f"{self.rerank_every!r}")


HOME_CAMERA = ((0.0, 0.0, 10.0), (0.0, 0.0, 0.0))  # position, look-at: the scene is never shown
FILMSTRIP_SLOTS = 4  # filmstrips kept in the page, so going back to a group sends nothing


class ReviewServer:
    """A running review app: viser server, journal poller, player. Use :meth:`start`/:meth:`stop`
    or ``with ReviewServer(...) as server:``."""

    def __init__(self, data: ReviewData, journal: Journal, config: ReviewConfig | None = None):
        self.data = data
        self.journal = journal
        self.config = config or ReviewConfig()
        self.state = ReviewState(data, journal)
        self.frames = FrameSource(data.dataset, self.config.frames)
        self.reranker = Reranker(data, journal, reviewer=self.config.reviewer,
                                 every=self.config.rerank_every, on_ranked=self.news_arrived,
                                 in_process=self.config.rerank_in_process,
                                 rank_config=self.config.rank)
        # puts upcoming filmstrips into the tabs' pages (see Session._preload_filmstrip)
        self.preloader = ThreadPoolExecutor(1, thread_name_prefix="filmstrip-preload")
        self.sessions: dict[int, Session] = {}
        self._sessions_lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._threads: list[threading.Thread] = []
        self.server: viser.ViserServer | None = None

    @property
    def url(self) -> str:
        assert self.server is not None, "start() the server first"
        host = self.config.host
        shown = f"[{host}]" if ":" in host else host
        return f"http://{shown}:{self.server.get_port()}"

    def start(self) -> ReviewServer:
        self.server = viser.ViserServer(host=self.config.host, port=self.config.port,
                                        verbose=False)
        self.server.scene.world_axes.visible = False
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        for target, name in ((self._poll, "journal-poller"), (self._play, "player")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        self.reranker.start()
        return self

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self.reranker.stop()
        self.preloader.shutdown(wait=True, cancel_futures=True)
        for thread in self._threads:
            thread.join(timeout=5)
        if self.server is not None:
            self.server.stop()
        self.frames.close()

    def __enter__(self) -> ReviewServer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _connect(self, client: viser.ClientHandle) -> None:
        session = Session(self, client)
        with self._sessions_lock:
            self.sessions[client.client_id] = session
        session.build()

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._sessions_lock:
            self.sessions.pop(client.client_id, None)

    def _all_sessions(self) -> list[Session]:
        with self._sessions_lock:
            return list(self.sessions.values())

    def news_arrived(self) -> None:
        """Ask the poller to push the journal's news to every tab now."""
        self._wake.set()

    def _poll(self) -> None:
        checked_version = -1
        while not self._stop.is_set():
            self._wake.wait(self.config.poll_interval)
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                self.state.refresh()
                ranked = self.reranker.refresh()
                for session in self._all_sessions():
                    if session.ready and session.seen_version < self.state.version:
                        session.catch_up()
                    if session.ready:
                        session.take_ranking()
                # the tabs' own decisions refresh the state too: compare versions, not news
                if ranked or checked_version != self.state.version:
                    checked_version = self.state.version
                    self.reranker.request_if_due()
            except Exception as error:  # noqa: BLE001 - keep polling; show what went wrong
                print(f"review: journal poll failed: {error}", flush=True)

    def _play(self) -> None:
        while not self._stop.wait(1.0 / self.config.play_fps):
            for session in self._all_sessions():
                if session.ready and session.playing:
                    try:
                        session.step_frame(+1, wrap=True)
                    except Exception as error:  # noqa: BLE001 - a closed tab must not stop play
                        print(f"review: play failed: {error}", flush=True)



class Session(DecisionCommands, RankingCommands):
    """One browser tab: what it shows (sequence, frame, current flag, filters) and its controls.
    Every GUI callback runs under the session's lock, so a tab's view changes one at a time."""

    def __init__(self, app: ReviewServer, client: viser.ClientHandle):
        self.app = app
        self.client = client
        self.data = app.data
        self.state = app.state
        self.lock = threading.RLock()
        self.position: int | None = None
        self.sequence = self.data.sequences[0]
        self.frame = 1
        self.seen_version = 0
        # this tab's queue order: the ranking in force as the tab took it (see take_ranking)
        in_force = app.reranker.in_force
        self.queue = in_force.order
        self.ranking_seen = 0 if in_force.record is None else in_force.record.ranking_id
        self.undo_stack: list[tuple[int, str]] = []
        self.own_ids: set[int] = set()  # decisions made in this tab: not announced as "live"
        self.ready = False
        self.drawing = False
        self.zoom_level = app.config.view.zoom
        self._filmstrip_slots: list[tuple | None] = [None] * FILMSTRIP_SLOTS  # content keys
        self._filmstrip_lru = list(range(FILMSTRIP_SLOTS))  # least recently shown first
        self._filmstrip_serials = [0] * FILMSTRIP_SLOTS  # names the slots' contents in the page
        self._filmstrip_serial = 0
        self._stretches: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.tracks = TrackEditor(self)

    # --- building the page -----------------------------------------------------------------

    def build(self) -> None:
        gui = self.client.gui
        with self.lock:
            gui.configure_theme(control_width="medium", show_share_button=False,
                                show_logo=False)
            gui.set_panel_label("UAVDT review")
            self.frame_panel = gui.add_panel()
            with self.frame_panel.add_tab("Frame"):
                self._build_views()
            self.frame_panel.dock_left()
            self.frame_panel.set_width(self.app.config.frames.display_width +
                                       self.app.config.view.crop_width + 48)
            gui.main_panel.dock_right()
            self._hold_camera()

            build_controls(self, gui)
            bind(self)
            bind_hotkeys(self)
            self.seen_version = self.state.version
            self.goto(self._next(None, +1))
            self.render_ranking()
            self.ready = True

    def _build_views(self) -> None:
        """The left panel, top to bottom: overview and flag view side by side, zoom, legend,
        the filmstrip of the stretch and its frame buttons. Each section is built here and
        drawn by its own ``_render_*`` method, so more sections (e.g. track edits along the
        stretch) can be added under the filmstrip."""
        gui = self.client.gui
        self.frame_html = gui.add_html("")
        self.zoom = gui.add_slider("Zoom", ZOOM_MIN, ZOOM_MAX, ZOOM_STEP, self.zoom_level,
                                   hint="Magnification of the flag view over its automatic "
                                   "fit (I: zoom in, O: zoom out)")
        gui.add_html(legend_html() + crop_area_legend() +
                     f'<div style="font:12px sans-serif;color:#666;padding-top:3px">'
                     f'{html.escape(KEYS_HELP)}</div>')
        self.filmstrips = [gui.add_html("") for _ in range(FILMSTRIP_SLOTS)]
        self.filmstrip_mark = gui.add_html("")
        self.stretch_frames = gui.add_button_group(
            "Go to frame", ("-",), visible=False,
            hint="Show this frame of the stretch (J / L: previous / next frame of it)")

    def _hold_camera(self) -> None:
        """Keep viser's 3D camera still: arrow keys and drags would otherwise orbit it (the
        scene has no content, but drawing mode shows the canvas)."""
        camera = self.client.camera
        camera.position, camera.look_at = HOME_CAMERA

        @camera.on_update
        def _(handle: viser.CameraHandle) -> None:
            position, look_at = HOME_CAMERA
            if not (np.allclose(handle.position, position, atol=1e-3)
                    and np.allclose(handle.look_at, look_at, atol=1e-3)):
                handle.position, handle.look_at = position, look_at

    def guarded(self, handler: Callable[[], None]) -> None:
        """Run a user action under the tab's lock; a bad value from the browser (a forged
        sequence name, an unparsable id) is reported on the page instead of crashing."""
        with self.lock:
            try:
                handler()
            except (ValueError, KeyError) as error:
                self.saved.content = f"**Not done**: {html.escape(str(error))}"

    # --- what is shown -----------------------------------------------------------------------

    @property
    def playing(self) -> bool:
        return bool(self.play.value)

    def _mask(self) -> np.ndarray:
        return self.state.queue_mask(self.kind_choice.value, self.status_choice.value,
                                     self.sequence_choice.value)

    def _next(self, current: int | None, step: int, mask: np.ndarray | None = None) -> int | None:
        """The next / previous flag of the filter in this tab's queue order."""
        return next_position(self._mask() if mask is None else mask, current, step, self.queue)

    def _flag(self):
        return None if self.position is None else self.data.flag(self.position)

    def goto(self, position: int | None) -> None:
        """Show a flag (or, with None, keep the current frame with no flag selected)."""
        self.position = position
        flag = self._flag()
        if flag is not None:
            self.sequence, self.frame = str(flag["sequence"]), int(flag["frame"])
            decided = self.state.effective_for(int(flag["flag_id"]))
            box = (decided["payload"] if decided is not None and decided["action"] == "edit"
                   else flag)
            for handle, name in zip(self.box_fields, ("left", "top", "width", "height"),
                                    strict=True):
                handle.value = round(float(box[name]), 1)
            track = int(box["id"]) if box is not flag and "id" in box else int(flag["gt_id"])
            self.track_id.value = max(0, track)
            self.category.value = CATEGORY_NAMES.get(int(flag["category"]), "unknown")
            self.tracks.flag_shown(flag)
        self.render()
        self._sync_slider()
        self._prefetch()
        self._preload_filmstrip()

    def step_flag(self, step: int) -> None:
        position = self._next(self.position, step)
        if position is None:
            self._say_live("No " + ("further" if step > 0 else "earlier") +
                           " flag in this filter.")
            return
        self.goto(position)

    def show_frame(self, frame: int) -> None:
        self.frame = int(np.clip(frame, 1, self.data.frame_count(self.sequence)))
        self.render()
        count = self.data.frame_count(self.sequence)
        frames = range(self.frame + 1, min(self.frame + 8, count) + 1)
        ahead: list[tuple] = [(self.sequence, f) for f in frames]
        crop_size = self.app.config.view.crop_size
        ahead += [(self.sequence, f, region.as_tuple(), crop_size) for f in frames
                  if (region := self._crop_region(f)) is not None]
        self.app.frames.prefetch(ahead)

    def step_frame(self, step: int, wrap: bool = False) -> None:
        with self.lock:
            count = self.data.frame_count(self.sequence)
            frame = self.frame + step
            if frame > count:
                frame = 1 if wrap else count
            self.show_frame(frame)
            self.frame_slider.value = self.frame

    def sequence_changed(self) -> None:
        choice = self.sequence_choice.value
        if choice != "all":
            check_sequence_name(choice)
            if choice not in self.data.sequences:
                raise DatasetError(f"unknown sequence {choice!r}")
        position = self._next(None, +1)
        if position is None and choice != "all":
            self.position, self.sequence, self.frame = None, choice, 1
            self.render()
            self._sync_slider()
            return
        self.goto(position)

    def filters_changed(self) -> None:
        mask = self._mask()
        if self.position is not None and mask[self.position]:
            self.render()
            return
        position = self._next(self.position, +1, mask)
        if position is None:
            position = self._next(None, +1, mask)
        self.goto(position)

    def _sync_slider(self) -> None:
        count = self.data.frame_count(self.sequence)
        if self.frame_slider.max != count:
            self.frame_slider.max = count
        self.frame_slider.value = self.frame

    def _prefetch(self) -> None:
        """Prepare the next flags' frames and flag-view crops, and the filmstrips of their
        groups (the next flag's first, as it is the likeliest step), plus the previous flag's
        views."""
        mask, position, upcoming = self._mask(), self.position, []
        for _ in range(self.app.config.prefetch_flags):
            position = self._next(position, +1, mask)
            if position is None:
                break
            upcoming.append(self.data.flag(position))
        previous = self._next(self.position, -1, mask) if self.position is not None else None
        current = self._flag()
        groups = set() if current is None else {int(current["group"])}
        strips = []
        for flag in upcoming:
            if int(flag["group"]) not in groups:
                groups.add(int(flag["group"]))
                strips.append(self._thumb_requests(flag))
        views = [request for flag in upcoming for request in self._view_requests(flag)]
        if previous is not None:
            views += self._view_requests(self.data.flag(previous))
        wanted = views[:2] + (strips[0] if strips else []) + views[2:]
        self.app.frames.prefetch(wanted + [r for strip in strips[1:] for r in strip])

    def _boxes(self, other: tuple[str, int] | None = None) -> list[OverlayBox]:
        """The boxes of the frame shown, or of ``other`` (sequence, frame) for a filmstrip:
        drawn without the current-flag style and the draft there, so a filmstrip does not
        change (and is not sent again) while stepping along its stretch."""
        thumbnail = other is not None
        data, state = self.data, self.state
        sequence, frame = other if thumbnail else (self.sequence, self.frame)
        boxes = [OverlayBox(r.left, r.top, r.width, r.height, "ignore")
                 for r in data.gt(sequence, "ignore").rows(frame).itertuples()]
        proposals = data.proposals_at(sequence, frame) if self.show_proposals.value else None
        if proposals is not None:
            boxes += [OverlayBox(r.left, r.top, r.width, r.height, "proposal", f"p{r.track_id}")
                      for r in proposals.itertuples()]
        edits = state.gt_edits_at(sequence, frame)
        flagged = [data.flag(int(position)) for position in data.flags_at(sequence, frame)]
        drifted = {int(f["gt_id"]) for f in flagged if f["kind"] == "drift" and (
            state.effective_for(int(f["flag_id"])) or {}).get("action") != "reject"}
        boxes += gt_overlay_boxes(state.gt_rows_at(sequence, frame), edits, drifted)
        current = self._flag()
        current_id = -1 if current is None or thumbnail else int(current["flag_id"])
        for flag in flagged:
            flag_id = int(flag["flag_id"])
            decided = state.effective_for(flag_id)
            box = flag
            if decided is not None and decided["action"] == "edit":
                box = decided["payload"]
            # Excluded boxes (whole-file boxes the evaluation file leaves out) in their own
            # colour; a rejected flag of any kind is grey.
            base = "excluded" if flag["kind"] == "excluded" else "flag"
            # a flag decided by a track edit is drawn as accepted
            status = None if decided is None else (
                decided["action"] if decided["action"] in STATUS_WORDS else "track")
            style = base if status is None else (
                "flag_reject" if status == "reject" else
                f"{base}_{'accept' if status == 'track' else status}")
            label = f"f{flag_id}"
            if flag_id == current_id:
                style = "current"
                label = f"flag {flag_id} {flag['kind']}"
                if status is not None:
                    label += f" ({STATUS_WORDS[status]})"
            boxes.append(OverlayBox(float(box["left"]), float(box["top"]), float(box["width"]),
                                    float(box["height"]), style, label, flag_id))
        if not thumbnail:
            boxes += self.tracks.draft_boxes(sequence, frame)
        draft = [float(handle.value) for handle in self.box_fields]
        if not thumbnail and draft[2] > 0 and draft[3] > 0 and \
                not self._draft_matches_flag(draft):
            boxes.append(OverlayBox(*draft, "draft", "draft"))
        return boxes

    def _draft_matches_flag(self, draft: list[float]) -> bool:
        flag = self._flag()
        if flag is None or str(flag["sequence"]) != self.sequence or \
                int(flag["frame"]) != self.frame:
            return False
        decided = self.state.effective_for(int(flag["flag_id"]))
        box = decided["payload"] if decided is not None and decided["action"] == "edit" else flag
        reference = [float(box[k]) for k in ("left", "top", "width", "height")]
        return bool(np.allclose(draft, reference, atol=0.051))

    def _caption(self) -> str:
        count = self.data.frame_count(self.sequence)
        text = f"{self.sequence} frame {self.frame}/{count}"
        flag = self._flag()
        if flag is None:
            return text + " - no flag selected"
        text += " - " + describe_flag(flag, self.state.status_of(self.position))
        if str(flag["sequence"]) != self.sequence or int(flag["frame"]) != self.frame:
            text += f" (the flag is on {flag['sequence']} frame {int(flag['frame'])})"
        return text

    def render(self) -> None:
        """Redraw the views (frame, flag view, filmstrip) and the texts that depend on the
        state."""
        frame = self.app.frames.get(self.sequence, self.frame)
        boxes = self._boxes()
        region = self._crop_region(self.frame)
        crop, in_crop = None, []
        if region is not None:
            crop = self.app.frames.get(self.sequence, self.frame, region.as_tuple(),
                                       self.app.config.view.crop_size)
            in_crop = crop_boxes(boxes, region)
            boxes.append(OverlayBox(*region.as_tuple(), "crop_area"))
        self.frame_html.content = views_html(frame, boxes, self._caption(), crop, in_crop,
                                             self.zoom_level, self._crop_title(region))
        self._render_filmstrip()
        if self.drawing:  # the canvas is large: send the frame at its full size there
            whole = (0, 0, frame.source_width, frame.source_height)
            full = self.app.frames.get(self.sequence, self.frame, whole)
            self.client.scene.set_background_image(
                draw_boxes(full.rgb(), boxes, frame.source_width, frame.source_height),
                format="jpeg", jpeg_quality=self.app.config.frames.jpeg_quality)
        self._render_texts()

    # --- flag view and filmstrip -------------------------------------------------------------

    def _stretch_of(self, flag: pd.Series) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A flag's stretch: the frames of its group in its sequence, with the group's flag id
        and box on each (the first flag where a frame has several), by frame."""
        group = int(flag["group"])
        if group not in self._stretches:
            rows = self.data.flags.iloc[self.data.group_positions(group)]
            rows = rows[rows["sequence"].astype(str) == str(flag["sequence"])]
            rows = rows.sort_values("frame", kind="stable").drop_duplicates("frame")
            self._stretches[group] = (
                rows["frame"].to_numpy(np.int64), rows["flag_id"].to_numpy(np.int64),
                rows[["left", "top", "width", "height"]].to_numpy(np.float64))
        return self._stretches[group]

    def _stretch(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The current flag's stretch, when its sequence is the one shown."""
        flag = self._flag()
        if flag is None or str(flag["sequence"]) != self.sequence:
            return None
        return self._stretch_of(flag)

    def _flag_box(self, flag_id: int, box: np.ndarray) -> tuple[float, ...]:
        """A flag's box as reviewed: an edit's box once the flag is edited."""
        decided = self.state.effective_for(int(flag_id))
        if decided is not None and decided["action"] == "edit":
            return tuple(float(decided["payload"][k]) for k in ("left", "top", "width", "height"))
        return tuple(float(v) for v in box)

    def _fit(self, sequence: str, box: tuple[float, ...], zoom: float) -> CropRegion:
        view = self.app.config.view
        return fit_crop(box, self.app.frames.source_size(sequence), aspect=view.aspect,
                        context=view.context, min_crop=view.min_crop, zoom=zoom)

    def _crop_region(self, frame: int, flag: pd.Series | None = None) -> CropRegion | None:
        """The flag view's region on ``frame``: around the stretch's box on that frame, or
        the flag's own box when the frame is not in the stretch; None without a flag."""
        if flag is None:
            flag = self._flag()
            if flag is None or str(flag["sequence"]) != self.sequence:
                return None
        frames, flag_ids, boxes = self._stretch_of(flag)
        at = int(np.searchsorted(frames, frame))
        if at == len(frames) or frames[at] != frame:
            at = int(np.flatnonzero(flag_ids == int(flag["flag_id"]))[0])
        return self._fit(str(flag["sequence"]), self._flag_box(flag_ids[at], boxes[at]),
                         self.zoom_level)

    def _crop_title(self, region: CropRegion | None) -> str:
        if region is None:
            return ""
        magnified = self.app.config.view.crop_width / region.width
        return (f"Flag view: {region.width}x{region.height} px at ({region.left}, "
                f"{region.top}), shown {magnified:.1f}x; zoom {self.zoom_level:g} (I / O)")

    def _thumb_requests(self, flag: pd.Series) -> list[tuple]:
        """The filmstrip crops of a flag's stretch, as frame-source requests."""
        frames, flag_ids, boxes = self._stretch_of(flag)
        sequence, size = str(flag["sequence"]), self.app.config.view.thumb_size
        chosen = filmstrip_frames(frames, self.app.config.view.filmstrip)
        requests = []
        for at in np.searchsorted(frames, chosen):
            region = self._fit(sequence, self._flag_box(flag_ids[at], boxes[at]), 1.0)
            requests.append((sequence, int(frames[at]), region.as_tuple(), size))
        return requests

    def _view_requests(self, flag: pd.Series) -> list[tuple]:
        """The frame and the flag-view crop of a flag, as frame-source requests."""
        sequence, frame = str(flag["sequence"]), int(flag["frame"])
        region = self._crop_region(frame, flag)
        return [(sequence, frame),
                (sequence, frame, region.as_tuple(), self.app.config.view.crop_size)]

    def _filmstrip_key(self, flag: pd.Series, requests: list[tuple]) -> tuple:
        """What a filmstrip's pixels depend on: its crops and the decisions drawn on them."""
        sequence = str(flag["sequence"])

        def decided(frame: int) -> tuple:
            flags = tuple((self.state.effective_for(int(self.data.flag_ids[p])) or {})
                          .get("decision_id", -1) for p in self.data.flags_at(sequence, frame))
            edits = tuple(e["decision_id"] for e in self.state.gt_edits_at(sequence, frame))
            return flags, edits
        return (int(flag["group"]), bool(self.show_proposals.value), tuple(requests),
                tuple(decided(request[1]) for request in requests),
                tuple(e["decision_id"] for e in self.state.track_edits_in(sequence)))

    def _filmstrip_slot(self, flag: pd.Series, keep: int | None = None) -> int:
        """The slot holding the filmstrip of a flag's group, filled now if none does (in the
        least recently shown slot other than ``keep``)."""
        requests = self._thumb_requests(flag)
        key = self._filmstrip_key(flag, requests)
        if key in self._filmstrip_slots:
            return self._filmstrip_slots.index(key)
        slot = next(s for s in self._filmstrip_lru if s != keep)
        thumbs = []
        for request in requests:
            thumb = self.app.frames.get(*request)
            boxes = self._boxes((thumb.sequence, thumb.frame))
            thumbs.append((thumb, crop_boxes(boxes, CropRegion(*thumb.view_box), labels=False)))
        self._filmstrip_serial += 1
        frames = self._stretch_of(flag)[0]
        self.filmstrips[slot].content = filmstrip_html(int(flag["group"]), thumbs, len(frames),
                                                       self._filmstrip_serial)
        self._filmstrip_slots[slot] = key
        self._filmstrip_serials[slot] = self._filmstrip_serial
        return slot

    def _preload_filmstrip(self) -> None:
        """Put the next flag's filmstrip in the page ahead of the step to it (hidden), once
        its crops are prepared: off the tab's lock while they are, so clicks are not held."""
        if self.position is None:
            return
        position = self._next(self.position, +1)
        if position is None or self.data.groups[position] == self.data.groups[self.position]:
            return
        flag = self.data.flag(position)
        requests = self._thumb_requests(flag)

        def preload() -> None:
            for request in requests:
                self.app.frames.get(*request)
            with self.lock:
                if self.app.stopping or self.app.sessions.get(self.client.client_id) is not self:
                    return  # the tab or the server has gone
                shown = self._filmstrip_lru[-1]
                slot = self._filmstrip_slot(flag, keep=shown)
                if slot != shown:  # next to be shown: the last slot to be reused
                    self._filmstrip_lru.remove(slot)
                    self._filmstrip_lru.insert(len(self._filmstrip_lru) - 1, slot)

        self.app.preloader.submit(preload)

    def _render_filmstrip(self) -> None:
        """Show the current flag's filmstrip: one of a few filmstrip elements kept in the page
        (shown again, not sent again, when the queue comes back to a group; a style rule picks
        the one shown), and outline the frame shown in it."""
        stretch = self._stretch()
        if stretch is None:
            self.stretch_frames.visible = False
            self.filmstrip_mark.content = filmstrip_marker(None, None)
            return
        flag = self._flag()
        requests = self._thumb_requests(flag)
        slot = self._filmstrip_slot(flag)
        self._filmstrip_lru.remove(slot)
        self._filmstrip_lru.append(slot)
        self.filmstrip_mark.content = filmstrip_marker(self._filmstrip_serials[slot],
                                                      self.frame)
        self.stretch_frames.options = tuple(str(request[1]) for request in requests)
        self.stretch_frames.visible = True

    def set_zoom(self, zoom: float) -> None:
        self.zoom_level = float(np.clip(zoom, ZOOM_MIN, ZOOM_MAX))
        self.render()
        self._prefetch()

    def step_zoom(self, direction: int) -> None:
        self.zoom.value = zoom_step(self.zoom_level, direction)
        self.set_zoom(float(self.zoom.value))

    def step_stretch(self, step: int) -> None:
        """The previous / next frame of the current flag's stretch (its group's frames)."""
        stretch = self._stretch()
        if stretch is None:
            self._say_live("Select a flag first.")
            return
        frames = stretch[0]
        ahead = frames[frames > self.frame] if step > 0 else frames[frames < self.frame][::-1]
        if not len(ahead):
            self._say_live(("Last" if step > 0 else "First") + " frame of the stretch.")
            return
        self.show_frame(int(ahead[0]))
        self._sync_slider()

    def stretch_frame_chosen(self) -> None:
        self.show_frame(int(self.stretch_frames.value))
        self._sync_slider()

    def _render_position(self) -> None:
        """The line under the filters: where the current flag is in the filtered queue."""
        mask = self._mask()
        if self.position is None:
            where = "no flag selected"
        else:
            flag = self._flag()
            rank = self.queue.count_up_to(mask, self.position) if mask[self.position] else None
            where = (f"flag {int(flag['flag_id'])}: " +
                     (f"{rank} of {int(mask.sum())} in this filter" if rank is not None
                      else f"not in this filter ({int(mask.sum())} flags are)"))
        self.position_text.content = where

    def _render_texts(self) -> None:
        self._render_position()
        counts = self.state.counts()
        lines = [f"**Reviewed {counts.reviewed} / {counts.total}**", "",
                 "| sequence | reviewed | flags |", "|---|---|---|"]
        lines += [f"| {r.sequence} | {r.reviewed} | {r.total} |"
                  for r in counts.per_sequence.itertuples()]
        self.counts_text.content = "\n".join(lines)
        self._render_history()
        gt_ids = self.data.gt(self.sequence).rows(self.frame)["id"].astype(int).tolist()
        options = tuple(str(i) for i in sorted(set(gt_ids))) or ("none",)
        if tuple(self.gt_choice.options) != options:
            self.gt_choice.options = options
        flag = self._flag()
        if flag is not None and str(int(flag["gt_id"])) in options:
            self.gt_choice.value = str(int(flag["gt_id"]))

    def _render_history(self) -> None:
        flag = self._flag()
        if flag is None:
            self.history_text.content = ""
            return
        history = self.app.journal.history(int(flag["flag_id"]))
        if not len(history):
            self.history_text.content = "No decisions yet."
            return
        lines = []
        for row in history.itertuples():
            text = (f"#{row.decision_id} {row.action} by {html.escape(str(row.reviewer))} at "
                    f"{str(row.decided_at)[:19].replace('T', ' ')} UTC")
            if row.action == "undo":
                text += f" (of #{row.payload['decision_id']})"
            lines.append(f"- ~~{text}~~" if row.undone else f"- {text}")
        self.history_text.content = "\n".join(lines)

    def _say_saved(self, ids: list[int], what: str) -> None:
        span = f"#{ids[0]}" if len(ids) == 1 else f"#{ids[0]}-#{ids[-1]}"
        self.saved.content = f"**Saved {span}**: {html.escape(what)}"

    def _say_live(self, text: str) -> None:
        self.live.content = html.escape(text)

    def catch_up(self) -> None:
        """Show decisions that arrived through the journal (other tabs, servers, reviewers)."""
        with self.lock:
            news = self.app.journal.history(since=self.seen_version)
            self.seen_version = max(self.state.version, int(news["decision_id"].max())
                                    if len(news) else 0)
            others = news[~news["decision_id"].isin(self.own_ids)]
            if not len(others):
                return  # this tab's own decisions: already drawn when they were saved
            last = others.iloc[-1]
            target = f" flag {int(last['flag_id'])}" if last["flag_id"] >= 0 else ""
            self._say_live(f"Live: {last['reviewer']} {ACTION_WORDS[last['action']]}"
                           f"{target} (#{int(last['decision_id'])})"
                           + (f" and {len(others) - 1} more" if len(others) > 1 else ""))
            self.render()

    # --- drawing on the scene canvas ---------------------------------------------------------

    def draw_changed(self) -> None:
        self.drawing = bool(self.draw.value)
        if self.drawing:
            self.frame_panel.minimize()
            self.render()
        else:
            self.client.scene.set_background_image(None)
            self.frame_panel.expand()

    def rectangle_drawn(self, low: tuple[float, float], high: tuple[float, float]) -> None:
        """A shift-drag on the canvas (corners as fractions of the canvas, which the background
        image fills exactly) becomes the box in the edit fields."""
        width, height = self.app.frames.source_size(self.sequence)
        left, top = min(low[0], high[0]) * width, min(low[1], high[1]) * height
        right, bottom = max(low[0], high[0]) * width, max(low[1], high[1]) * height
        if right - left < 1 or bottom - top < 1:
            return
        for handle, value in zip(self.box_fields, (left, top, right - left, bottom - top),
                                 strict=True):
            handle.value = round(float(value), 1)
        self.render()


def print_start(server: ReviewServer, echo: Callable[[str], None] = print) -> None:
    """Tell the user where the app is, and warn when it is reachable from other machines."""
    counts = server.state.counts()
    if server.config.host not in LOCAL_HOSTS:
        echo(f"WARNING: the review app listens on {server.config.host}: anyone who can reach "
             "this machine can see the dataset and write decisions (there is no login).")
    echo(f"Review app at {server.url}  ({counts.total} flags, {counts.reviewed} reviewed; "
         f"journal {server.journal.path})")


def serve_forever(server: ReviewServer) -> None:
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
