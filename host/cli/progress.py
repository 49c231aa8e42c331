"""A progress bar for long runs: one line per run, rewritten in place on a terminal."""

from __future__ import annotations

import sys
import time


class Progress:
    """One line per run: a bar rewritten in place on a terminal, the finished line otherwise."""

    def __init__(self, stream=None):
        # sys.stderr as it is now, not as it was at import (a test's capture swaps it)
        stream = sys.stderr if stream is None else stream
        self.stream = stream
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.clock = time.perf_counter
        self.label, self.start, self.shown = None, 0.0, -1

    def __call__(self, label: str, fraction: float) -> None:
        if label != self.label:
            self.label, self.start, self.shown = label, self.clock(), -1
        step = int(20 * fraction)
        if fraction < 1.0 and (not self.tty or step == self.shown):
            return
        self.shown = step
        bar = "#" * step
        end = "\n" if fraction >= 1.0 else ""
        took = f"  {self.clock() - self.start:5.2f} s" if fraction >= 1.0 else ""
        self.stream.write(f"\r  {label:<16} [{bar:<20}] {100 * fraction:5.1f}%{took}{end}")
        self.stream.flush()
