"""A small progress bar for long CLI work: count, rate and time left, on stderr."""

from __future__ import annotations

import sys
import time


def _fmt_seconds(s: float) -> str:
    if s != s or s == float("inf"):
        return "--:--"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m:02d}:{sec:02d}"


class Progress:
    """``Progress(label, unit)`` then ``update(done, total)``; ``close()`` ends the line.

    On a terminal the bar redraws in place; elsewhere (logs, CI) it prints a line at most
    every ``log_every`` seconds so logs stay readable.
    """

    def __init__(self, label: str, unit: str, stream=None, width: int = 28, log_every: float = 10.0):
        self.label, self.unit, self.width = label, unit, width
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.start_done: int | None = None
        self.last_draw = 0.0
        self.log_every = log_every
        self.done = self.total = 0

    def update(self, done: int, total: int) -> None:
        self.done, self.total = done, total
        if self.start_done is None:
            self.start_done = done  # work found already done (resume) does not count as speed
        now = time.perf_counter()
        if done < total and now - self.last_draw < (0.1 if self.tty else self.log_every):
            return
        self.last_draw = now
        self._draw(now)

    def _draw(self, now: float) -> None:
        elapsed = now - self.t0
        made = self.done - (self.start_done or 0)
        rate = made / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        bar = "#" * fill + "-" * (self.width - fill)
        line = (f"{self.label} [{bar}] {self.done}/{self.total} {self.unit}  "
                f"{rate:6.1f} {self.unit}/s  {_fmt_seconds(elapsed)} elapsed, {_fmt_seconds(left)} left")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
