"""The right panel of the review app: its controls, their callbacks and keyboard shortcuts.

Built once per tab by :class:`~uavdt_refine.review.app.Session`; each control is an attribute of
the session, and every callback runs the session's command under its lock
(:meth:`Session.guarded`). Sections, top to bottom: saved line, reviewer, Queue, Decide, Box,
Track edit, GT box on this frame, Note, View, Progress, History.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from uavdt_refine.formats import CATEGORY_NAMES
from uavdt_refine.review.state import STATUS_FILTERS

CATEGORY_CHOICES = tuple(CATEGORY_NAMES.values()) + ("unknown",)
KEYS_HELP = ("Keys (click the page first; Ctrl+K lists them): A accept, R reject, E save edit, "
             "G accept group, U undo, N / P next / previous flag, J / L previous / next frame "
             "of the stretch, I / O zoom the flag view in / out, Q re-rank the queue. Track "
             "edits: K keyframe, W save keyframes, X extend the stretch onto the Other id, "
             "M merge into it, T split at this frame, 0-9 choose the Other id.")


def build_controls(session: Any, gui: viser.GuiApi) -> None:
    """Add the panel's controls to ``gui`` as attributes of ``session``."""
    session.saved = gui.add_markdown("Nothing saved in this tab yet.")
    session.live = gui.add_markdown("")
    session.reviewer = gui.add_text("Reviewer", session.app.config.reviewer,
                                 hint="Name written with every decision of this tab.")
    with gui.add_folder("Queue"):
        session.sequence_choice = gui.add_dropdown(
            "Sequence", ("all",) + session.data.sequences,
            hint="Review one sequence, or the queue of all of them.")
        kinds = tuple(dict.fromkeys(session.data.kinds.tolist()))
        session.kind_choice = gui.add_dropdown("Kind", ("all",) + kinds,
                                            hint="Show only flags of this kind.")
        session.status_choice = gui.add_dropdown(
            "Status", STATUS_FILTERS, initial_value="undecided",
            hint="Show only flags with this review status.")
        session.position_text = gui.add_markdown("")
        session.previous_button = gui.add_button("Previous", hint="Previous flag (P)")
        session.next_button = gui.add_button("Next", hint="Next flag in the queue (N)")
        session.ranking_text = gui.add_markdown("")
        session.rerank_button = gui.add_button(
            "Re-rank", hint="Re-rank the undecided queue after this flag's group from the "
            "decisions so far, in the background (Q)")
    with gui.add_folder("Decide"):
        session.accept_button = gui.add_button("Accept", color="green",
                                            hint="The flag is right (A)")
        session.reject_button = gui.add_button("Reject", color="red",
                                            hint="The flag is wrong (R)")
        session.group_button = gui.add_button(
            "Accept group", hint="Accept every flag of this group, e.g. a whole missing "
            "track, in one transaction (G)")
        session.undo_button = gui.add_button("Undo", hint="Undo this tab's last decision, "
                                          "or the current flag's decision (U)")
        session.advance = gui.add_checkbox("Advance after deciding", True)
    with gui.add_folder("Box"):
        session.box_fields = [gui.add_number(name, 0.0, step=0.1)
                           for name in ("Left", "Top", "Width", "Height")]
        session.track_id = gui.add_number("Track id", 0, min=0, step=1,
                                       hint="GT track id for the box; 0: a new id")
        session.category = gui.add_dropdown("Category", CATEGORY_CHOICES)
        session.edit_button = gui.add_button(
            "Save edit", hint="Accept the flag with the box and track id above (E)")
        session.add_button = gui.add_button(
            "Add box", hint="Add the box above to the GT on the frame shown")
        session.draw = gui.add_checkbox(
            "Draw on canvas", False,
            hint="Shows the frame on the scene canvas: shift-drag a rectangle there to "
            "fill the box fields")
    session.tracks.build(gui)
    with gui.add_folder("GT box on this frame"):
        session.gt_choice = gui.add_dropdown("GT id", ("none",))
        session.new_id = gui.add_number("New id", 1, min=1, step=1)
        session.delete_button = gui.add_button("Delete GT box", color="red")
        session.reassign_button = gui.add_button(
            "Reassign id", hint="Give this GT box the new id (this frame only)")
        session.move_button = gui.add_button(
            "Move GT box", hint="Set this GT box to the box fields above")
    with gui.add_folder("Note"):
        session.note = gui.add_text("Note", "")
        session.note_button = gui.add_button("Save note")
    with gui.add_folder("View"):
        session.frame_slider = gui.add_slider("Frame", 1, 2, 1, 1)
        session.play = gui.add_checkbox("Play", False)
        session.show_proposals = gui.add_checkbox("Show proposals", True)
    with gui.add_folder("Progress"):
        session.counts_text = gui.add_markdown("")
    with gui.add_folder("History of this flag"):
        session.history_text = gui.add_markdown("")


def bind(session: Any) -> None:
    """Connect the controls to the session's commands."""
    def user(handler: Callable[[], None]) -> Callable[[viser.GuiEvent], None]:
        # viser also calls update callbacks when the server itself assigns a value; only
        # a person's action (an event with a client) should do anything.
        def callback(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            session.guarded(handler)
        return callback

    session.next_button.on_click(user(lambda: session.step_flag(+1)))
    session.previous_button.on_click(user(lambda: session.step_flag(-1)))
    session.rerank_button.on_click(user(session.rerank_now))
    session.accept_button.on_click(user(lambda: session.decide_flag("accept")))
    session.reject_button.on_click(user(lambda: session.decide_flag("reject")))
    session.edit_button.on_click(user(session.save_edit))
    session.group_button.on_click(user(session.accept_group))
    session.undo_button.on_click(user(session.undo))
    session.add_button.on_click(user(session.add_box))
    session.delete_button.on_click(user(session.delete_gt))
    session.reassign_button.on_click(user(session.reassign_gt))
    session.move_button.on_click(user(session.move_gt))
    session.note_button.on_click(user(session.save_note))
    session.sequence_choice.on_update(user(session.sequence_changed))
    session.kind_choice.on_update(user(session.filters_changed))
    session.status_choice.on_update(user(session.filters_changed))
    session.frame_slider.on_update(
        user(lambda: session.show_frame(int(session.frame_slider.value))))
    session.show_proposals.on_update(user(session.render))
    session.zoom.on_update(user(lambda: session.set_zoom(float(session.zoom.value))))
    session.stretch_frames.on_click(user(session.stretch_frame_chosen))
    session.draw.on_update(user(session.draw_changed))
    for handle in (*session.box_fields, session.track_id):
        handle.on_update(user(session.render))

    @session.client.scene.on_rect_select(modifier="shift")
    def _(event: viser.SceneRectSelectEvent) -> None:
        with session.lock:
            if session.drawing:
                session.rectangle_drawn(event.screen_min, event.screen_max)

    session.tracks.bind(user)


def bind_hotkeys(session: Any) -> None:
    """Keyboard shortcuts through viser's command palette (Ctrl/Cmd+K lists them)."""
    shortcuts = (("Accept flag", "A", lambda: session.decide_flag("accept")),
                 ("Reject flag", "R", lambda: session.decide_flag("reject")),
                 ("Next flag", "N", lambda: session.step_flag(+1)),
                 ("Previous flag", "P", lambda: session.step_flag(-1)),
                 ("Save edit", "E", session.save_edit),
                 ("Accept group", "G", session.accept_group),
                 ("Undo", "U", session.undo),
                 ("Zoom in (flag view)", "I", lambda: session.step_zoom(+1)),
                 ("Zoom out (flag view)", "O", lambda: session.step_zoom(-1)),
                 ("Previous frame of the stretch", "J", lambda: session.step_stretch(-1)),
                 ("Next frame of the stretch", "L", lambda: session.step_stretch(+1)),
                 ("Re-rank the queue", "Q", session.rerank_now),
                 *session.tracks.shortcuts())
    for label, key, handler in shortcuts:
        command = session.client.gui.add_command(label, hotkey=key)

        def triggered(_event: object, handler: Callable[[], None] = handler) -> None:
            session.guarded(handler)
        command.on_trigger(triggered)
