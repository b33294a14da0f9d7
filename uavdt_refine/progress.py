"""The scan's progress on the terminal: one line over sequences and frames."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from uavdt_refine.scan import SequenceResult


class ProgressBar:
    """A one-line progress bar over sequences and frames on a terminal; plain lines otherwise."""

    def __init__(self, sequences: list[str], stream=None, enabled: bool = True):
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.total_sequences = len(sequences)
        self.frames: dict[str, tuple[int, int]] = {}
        self.finished = 0
        self.started = time.monotonic()

    def update(self, sequence: str, done: int, total: int) -> None:
        self.frames[sequence] = (done, total)
        self._draw()

    def finish_sequence(self, result: SequenceResult) -> None:
        self.finished += 1
        if result.error is None:
            total = result.stats.get("frames", 0)
            self.frames[result.sequence] = (total, total)
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\033[K")
        if result.error is None:
            if "flags" in result.stats:
                counts = ", ".join(f"{n} {k}" for k, n in result.stats["flags"].items() if n)
            else:  # the floors come once every sequence is scored
                counts = f"{result.stats.get('candidates', 0)} candidates"
            line = (f"{result.sequence}: {result.stats['frames']} frames, "
                    f"{counts or 'no flags'} ({result.stats['seconds']['total']:.1f} s)")
        else:
            line = f"{result.sequence}: FAILED: {result.error.splitlines()[0]}"
        self.stream.write(line + "\n")
        self._draw()

    def _draw(self) -> None:
        if not self.tty:
            return
        done = sum(d for d, _ in self.frames.values())
        known = sum(t for _, t in self.frames.values())
        # Finished sequences count whole; running ones by their share of frames done.
        running = sum(d / t for d, t in self.frames.values() if 0 < t and d < t)
        fraction = min((self.finished + running) / max(self.total_sequences, 1), 1.0)
        width = 30
        filled = int(round(fraction * width))
        elapsed = time.monotonic() - self.started
        self.stream.write(f"\r\033[K[{'#' * filled}{'.' * (width - filled)}] "
                          f"{self.finished}/{self.total_sequences} sequences, "
                          f"{done}/{known} frames, {elapsed:.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\r\033[K")
            self.stream.flush()
