"""Progress of a long stage: one line with done/total, rate and ETA, at a bounded cadence.

A stage says how much work it has and reports as it goes::

    progress = Progress("composite snap_007", total=height, unit="rows")
    for stripe in stripes:
        ...
        progress.update(len(stripe))
    progress.done()

Lines go to stderr (a workflow job's log: the rules send stderr there) at most once every
``interval`` seconds (``GAEPSI_PROGRESS`` seconds, default 10; 0 turns it off), plus the final
line; so a log never grows by more than one line per interval, however fine the updates.
``bar=True`` draws a bar (huge mode's stripes); on a terminal the line is redrawn in place.
"""
from __future__ import annotations

import os
import sys
import time

DEFAULT_INTERVAL = 10.0


def _interval() -> float:
    try:
        return max(0.0, float(os.environ.get("GAEPSI_PROGRESS", DEFAULT_INTERVAL)))
    except ValueError:
        return DEFAULT_INTERVAL


def _si(x: float) -> str:
    for div, suffix in ((1e12, "T"), (1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:.3g}{suffix}"
    return f"{x:.3g}"


def _duration(s: float) -> str:
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{s // 60:.0f} min {s % 60:02.0f} s"
    return f"{s // 3600:.0f} h {s % 3600 // 60:02.0f} min"


class Progress:
    """done/total of one stage; ``update`` is cheap (a clock read) between lines."""

    def __init__(self, label: str, total: float, unit: str = "", bar: bool = False,
                 stream=None, interval: float | None = None, clock=time.monotonic):
        self.label, self.total, self.unit, self.bar = label, max(float(total), 0.0), unit, bar
        self.stream = sys.stderr if stream is None else stream
        self.interval = _interval() if interval is None else interval
        self.clock = clock
        self.start = self.last = clock()
        self.count = 0.0
        self.lines = 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.finished = False

    def line(self, now: float | None = None) -> str:
        now = self.clock() if now is None else now
        elapsed = max(now - self.start, 1e-9)
        rate = self.count / elapsed
        frac = self.count / self.total if self.total else 1.0
        unit = f" {self.unit}" if self.unit else ""
        head = f"{self.label}: "
        if self.bar:
            width = 30
            filled = int(round(width * min(frac, 1.0)))
            head += f"[{'#' * filled}{'.' * (width - filled)}] "
        text = f"{head}{frac:6.1%} ({_si(self.count)}/{_si(self.total)}{unit}), {_si(rate)}{unit}/s"
        if self.count >= self.total:
            return text + f", {_duration(elapsed)}"
        eta = (self.total - self.count) / rate if rate > 0 else float("inf")
        return text + (f", ETA {_duration(eta)}" if eta != float("inf") else ", ETA unknown")

    def _emit(self, text: str, final: bool = False) -> None:
        if self.tty:
            self.stream.write("\r" + text + ("\n" if final else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.lines += 1

    def update(self, n: float = 1) -> None:
        self.count += n
        if not self.interval:
            return
        now = self.clock()
        if now - self.last >= self.interval and self.count < self.total:
            self.last = now
            self._emit(self.line(now))

    def done(self) -> None:
        """The final line (once), with the total time."""
        if self.finished:
            return
        self.finished = True
        self.count = max(self.count, self.total)
        if self.interval:
            self._emit(self.line(), final=True)

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            self.done()
        return False
