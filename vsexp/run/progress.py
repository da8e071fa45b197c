"""Progress of a run: episodes done, rate and time left.

On a terminal it redraws one line in place; elsewhere (a log file, CI, `--quiet` off but no TTY) it
prints a plain line at most every few seconds; with `quiet` it prints nothing.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _clock(seconds: float) -> str:
    s = round(seconds)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Counts finished episodes against a total and reports them to `stream`."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False,
                 tty: bool | None = None, every_s: float = 5.0, width: int = 30) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s
        self.width = width
        self.total = self.done = self.skipped = 0
        self.t0 = self.last = 0.0

    def start(self, total: int, skipped: int = 0) -> None:
        """Begin counting `total` episodes of which `skipped` are already stored."""
        self.total, self.skipped, self.done = total, skipped, skipped
        self.t0 = self.last = time.perf_counter()
        if self.tty and not self.quiet:
            self._draw()

    def line(self) -> str:
        """The current state as text: done/total, rate and time left."""
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        new = self.done - self.skipped
        rate = new / elapsed
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        pct = 100.0 * self.done / self.total if self.total else 100.0
        eta = _clock(left) if left == left else "?"
        return (f"{self.done}/{self.total} episodes ({pct:.0f}%)  {rate:,.0f} episodes/s  "
                f"elapsed {_clock(elapsed)}  left {eta}")

    def _draw(self) -> None:
        filled = int(self.width * self.done / self.total) if self.total else self.width
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(f"\r[{bar}] {self.line()}\x1b[K")
        self.stream.flush()

    def advance(self, n: int) -> None:
        """Count `n` more finished episodes."""
        self.done += n
        if self.quiet:
            return
        now = time.perf_counter()
        if self.tty:
            self._draw()
        elif now - self.last >= self.every_s or self.done >= self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self.last = now

    def close(self) -> None:
        """End the redrawn line on a terminal."""
        if self.tty and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
