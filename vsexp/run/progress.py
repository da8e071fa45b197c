"""Progress of a run: episodes done, rate and time left.

On a terminal it redraws one line in place; elsewhere (a log file, CI, `--quiet` off but no TTY) it
prints a plain line at most every few seconds; with `quiet` it prints nothing.

The rate (and the time left from it) is the steady one: episodes finished after every worker
finished its first chunk, over the time since. A worker's first chunk carries its start-up and
numba's compiling or cache loading (seconds, against a fraction of a second for a later chunk),
so a rate from the start would promise far too long a wait. Until every worker has finished one
chunk, the rate is from the start, marked `~`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def _clock(seconds: float) -> str:
    s = round(seconds)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Counts finished episodes against a total and reports them to `stream`."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False,
                 tty: bool | None = None, every_s: float = 5.0, width: int = 30,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.quiet = quiet
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s
        self.width = width
        self.total = self.done = self.skipped = 0
        self.t0 = self.last = 0.0
        self.lanes = 1
        self.reports = 0
        self.warm: tuple[float, int] | None = None  # (time, done) once every lane reported

    def start(self, total: int, skipped: int = 0, lanes: int = 1) -> None:
        """Begin counting `total` episodes of which `skipped` are already stored, finished by
        `lanes` workers in parallel (1 for chunks run in this process)."""
        self.total, self.skipped, self.done = total, skipped, skipped
        self.lanes, self.reports, self.warm = max(lanes, 1), 0, None
        self.t0 = self.last = self.clock()
        if self.tty and not self.quiet:
            self._draw()

    def rate(self) -> tuple[float, bool]:
        """(episodes per second, whether it is the steady rate): see the module's docstring."""
        now = self.clock()
        if self.warm is not None and self.done > self.warm[1] and now > self.warm[0]:
            return (self.done - self.warm[1]) / (now - self.warm[0]), True
        return (self.done - self.skipped) / max(now - self.t0, 1e-9), False

    def line(self) -> str:
        """The current state as text: done/total, rate and time left."""
        elapsed = max(self.clock() - self.t0, 1e-9)
        rate, steady = self.rate()
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        pct = 100.0 * self.done / self.total if self.total else 100.0
        steady = steady or self.done >= self.total  # at the end, the rate from the start is it
        eta = ("" if steady else "~") + _clock(left) if left == left else "?"
        return (f"{self.done}/{self.total} episodes ({pct:.0f}%)  {'' if steady else '~'}"
                f"{rate:,.0f} episodes/s  elapsed {_clock(elapsed)}  left {eta}")

    def _draw(self) -> None:
        filled = int(self.width * self.done / self.total) if self.total else self.width
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(f"\r[{bar}] {self.line()}\x1b[K")
        self.stream.flush()

    def advance(self, n: int) -> None:
        """Count `n` more finished episodes."""
        self.done += n
        self.reports += 1
        now = self.clock()
        if self.warm is None and self.reports >= self.lanes:
            self.warm = (now, self.done)
        if self.quiet:
            return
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
