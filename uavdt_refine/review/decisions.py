"""The decision commands of a review tab: flag decisions, GT box edits, notes, undo.

A mixin of :class:`~uavdt_refine.review.app.Session` (which holds the controls and the view);
every command commits to the journal first (:meth:`DecisionCommands._record`) and says "Saved"
only once the journal returned.
"""

from __future__ import annotations

import html

from uavdt_refine.flags import ADDING_KINDS
from uavdt_refine.formats import CATEGORY_NAMES
from uavdt_refine.journal import JournalError

MAX_REVIEWER_LENGTH = 64
CATEGORY_CODES = {name: code for code, name in CATEGORY_NAMES.items()}


class DecisionCommands:
    """Decisions of one tab (mixed into its Session)."""


    def _record(self, decisions: list[dict], what: str) -> list[int] | None:
        """Commit decisions; report them as saved only once the journal returned."""
        reviewer = self.reviewer.value.strip()
        if len(reviewer) > MAX_REVIEWER_LENGTH:
            self.saved.content = f"**Not saved**: reviewer name longer than {MAX_REVIEWER_LENGTH}"
            return None
        self.saved.content = "Saving..."
        try:
            ids = self.app.journal.record_many(decisions, reviewer=reviewer)
        except JournalError as error:
            self.saved.content = f"**Not saved**: {html.escape(str(error))}"
            return None
        self.own_ids.update(ids)
        self.app.reranker.decided_here(ids)
        self.undo_stack += [(decision_id, what) for decision_id in ids]
        self.state.refresh()
        self._say_saved(ids, what)
        self.app.news_arrived()
        return ids

    def _after_decision(self) -> None:
        if self.advance.value and self.position is not None:
            position = self._next(self.position, +1)
            if position is not None:
                self.goto(position)
                return
        self.render()

    def decide_flag(self, action: str) -> None:
        flag = self._flag()
        if flag is None:
            self._say_live("Select a flag first.")
            return
        flag_id = int(flag["flag_id"])
        if self._record([{"action": action, "sequence": str(flag["sequence"]),
                          "flag_id": flag_id}], f"{action} flag {flag_id}"):
            self._after_decision()

    def _box_payload(self) -> dict:
        payload = dict(zip(("left", "top", "width", "height"),
                           (float(h.value) for h in self.box_fields), strict=True))
        if int(self.track_id.value) > 0:
            payload["id"] = int(self.track_id.value)
        if self.category.value in CATEGORY_CODES:
            payload["category"] = CATEGORY_CODES[self.category.value]
        return payload

    def save_edit(self) -> None:
        flag = self._flag()
        if flag is None:
            self._say_live("Select a flag first.")
            return
        if flag["kind"] not in ADDING_KINDS + ("drift",):
            self.saved.content = (f"**Not saved**: a {flag['kind']} flag removes a GT box; "
                                  "accept or reject it, or change the GT box below")
            return
        flag_id = int(flag["flag_id"])
        if self._record([{"action": "edit", "sequence": str(flag["sequence"]),
                          "flag_id": flag_id, "payload": self._box_payload()}],
                        f"edit flag {flag_id}"):
            self._after_decision()

    def accept_group(self) -> None:
        flag = self._flag()
        if flag is None:
            self._say_live("Select a flag first.")
            return
        positions = self.data.group_positions(int(flag["group"]))
        todo = [int(p) for p in positions if self.state.status_of(int(p)) != "accept"]
        if not todo:
            self._say_live(f"Group {int(flag['group'])} is already accepted.")
            return
        decisions = [{"action": "accept", "sequence": str(self.data.flag(p)["sequence"]),
                      "flag_id": int(self.data.flag_ids[p])} for p in todo]
        if self._record(decisions, f"accept group {int(flag['group'])} ({len(todo)} flags)"):
            self._after_decision()

    def undo(self) -> None:
        history = self.app.journal.history()
        undone = set(history.loc[history["undone"], "decision_id"])
        while self.undo_stack and self.undo_stack[-1][0] in undone:
            self.undo_stack.pop()
        target = None
        if self.undo_stack:
            target = self.undo_stack[-1]
        elif self.position is not None:
            decided = self.state.effective_for(int(self.data.flag_ids[self.position]))
            if decided is not None:
                target = (int(decided["decision_id"]), f"{decided['action']} flag "
                          f"{int(decided['flag_id'])}")
        if target is None:
            self._say_live("Nothing to undo.")
            return
        row = history.loc[history["decision_id"] == target[0]].iloc[0]
        if self._record([{"action": "undo", "sequence": str(row["sequence"]),
                          "payload": {"decision_id": target[0]}}],
                        f"undo #{target[0]} ({target[1]})"):
            self.undo_stack = [item for item in self.undo_stack if item[0] != target[0]]
            self.undo_stack.pop()  # the undo itself is not undoable from the stack
            self.render()

    def add_box(self) -> None:
        payload = {"frame": self.frame, **self._box_payload()}
        if self._record([{"action": "add", "sequence": self.sequence, "payload": payload}],
                        f"add box on {self.sequence} frame {self.frame}"):
            self.render()

    def _chosen_gt(self) -> int | None:
        choice = self.gt_choice.value
        if choice == "none":
            self._say_live("No GT box on this frame.")
            return None
        return int(choice)

    def _gt_decision(self, payload: dict, what: str, action: str) -> None:
        if self._record([{"action": action, "sequence": self.sequence,
                          "payload": {"frame": self.frame, **payload}}], what):
            self.render()

    def delete_gt(self) -> None:
        gt_id = self._chosen_gt()
        if gt_id is not None:
            self._gt_decision({"id": gt_id}, f"delete GT {gt_id} on frame {self.frame}",
                              "delete")

    def reassign_gt(self) -> None:
        gt_id = self._chosen_gt()
        if gt_id is not None:
            new_id = int(self.new_id.value)
            self._gt_decision({"id": gt_id, "new_id": new_id},
                              f"GT {gt_id} -> id {new_id} on frame {self.frame}", "modify")

    def move_gt(self) -> None:
        gt_id = self._chosen_gt()
        if gt_id is not None:
            box = {k: v for k, v in self._box_payload().items()
                   if k in ("left", "top", "width", "height")}
            self._gt_decision({"id": gt_id, **box}, f"move GT {gt_id} on frame {self.frame}",
                              "modify")

    def save_note(self) -> None:
        text = self.note.value.strip()
        if not text:
            self._say_live("Write a note first.")
            return
        flag = self._flag()
        flag_id = None if flag is None else int(flag["flag_id"])
        sequence = self.sequence if flag is None else str(flag["sequence"])
        if self._record([{"action": "note", "sequence": sequence, "flag_id": flag_id,
                          "payload": {"text": text}}], "note"):
            self.note.value = ""
            self._render_history()
