"""Progress of a long stage: one line with done/total, rate and ETA, at a bounded cadence.

A stage says how much work it has and reports as it goes::

    progress = Progress("composite snap_007", total=height, unit="rows")
    for stripe in stripes:
        ...
        progress.update(len(stripe))
    progress.done()

Lines go to stderr (a workflow job's log: the rules send stderr there) at most once every
``interval`` seconds (``GAEPSI_PROGRESS`` seconds, default 5; 0 turns it off), plus the final
line; so a log never grows by more than one line per interval, however fine the updates.
``bar=True`` draws a bar (huge mode's stripes); on a terminal the line is redrawn in place;
``announce=True`` prints a first line at once (``label: started, <total> <unit>``), so a log
shows the stage from its start; ``brief=True`` prints nothing at all for work that ends before
its first line was due (a library step that is only sometimes long: derived smoothing lengths).

``Bands`` cuts rows into bands for a stage that works band by band (the raster): a first small
band, then each sized from the rate measured so far to take about ``seconds``, so progress lines
come within seconds of the start, whatever the frame, and bands stay large where work is fast.
"""
from __future__ import annotations

import os
import sys
import time

DEFAULT_INTERVAL = 5.0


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
                 stream=None, interval: float | None = None, clock=time.monotonic,
                 announce: bool = False, brief: bool = False):
        self.brief = brief
        self.label, self.total, self.unit, self.bar = label, max(float(total), 0.0), unit, bar
        self.stream = sys.stderr if stream is None else stream
        self.interval = _interval() if interval is None else interval
        self.clock = clock
        self.start = self.last = clock()
        self.count = 0.0
        self.lines = 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.finished = False
        if announce and self.interval:
            unit = f" {self.unit}" if self.unit else ""
            self._emit(f"{self.label}: started, {_si(self.total)}{unit}", final=True)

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
        if self.count >= self.total and self.total:
            self.done()                 # the final line as soon as the work is done
            return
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
        if self.interval and not (self.brief and not self.lines):
            self._emit(self.line(), final=True)

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            self.done()
        return False


class Bands:
    """Row bands ``(j0, j1)`` covering ``[0, n)``: the first ``first`` rows, then each sized from
    the rows per second measured so far (all bands so far, timed between iterations) to take
    about ``seconds``, a multiple of ``quantum`` rows (but the last), between ``quantum`` and
    ``most`` rows. The bands do not change a raster's bytes (``rasterize(rows=...)`` is
    bit-identical to the whole plane's rows), only when progress can be reported."""

    def __init__(self, n: int, most: int, seconds: float = 3.0, first: int | None = None,
                 quantum: int = 64, clock=time.monotonic):
        self.n, self.quantum = int(n), max(1, int(quantum))
        self.most = max(self.quantum, int(most) // self.quantum * self.quantum)
        self.first = min(self.most, max(self.quantum, int(first or self.quantum)))
        self.seconds, self.clock = float(seconds), clock

    def __iter__(self):
        j, spent = 0, 0.0
        while j < self.n:
            if j == 0:
                rows = self.first
            else:
                rate = j / max(spent, 1e-6)
                rows = int(rate * self.seconds) // self.quantum * self.quantum
                rows = min(self.most, max(self.quantum, rows))
            j1 = min(self.n, j + rows)
            t0 = self.clock()
            yield j, j1
            spent += self.clock() - t0
            j = j1


# What one more band costs the raster (a call of pipeline.raster.rasterize with rows=...): a
# constant and a prepass over every particle it is given, measured by bench/progress_bench.py
# (bench/results/progress_bands.json: ~0.05 s + ~55 ns per particle on this 2-core machine).
BAND_CALL_S = 0.05
BAND_PARTICLE_S = 6e-8


def band_seconds(particles: int, seconds: float = 3.0, overhead: float = 0.05) -> float:
    """How long a band of a raster of ``particles`` particles should take so that the bands'
    own cost (``BAND_CALL_S`` + ``BAND_PARTICLE_S`` per particle each) stays under ``overhead``
    of the work: at least ``seconds``."""
    return max(float(seconds), (BAND_CALL_S + BAND_PARTICLE_S * max(0, int(particles))) / overhead)


class FrameWatch:
    """Frames done / total, with rate and ETA, for a whole workflow run (the Snakefile's
    onstart starts it, onsuccess/onerror stop it): a frame is done when every file of
    ``frames[name]`` exists (its pyramid's .dzi, written last). A thread looks every ``poll``
    seconds and prints a line when frames were finished, at most one per ``interval``
    (``GAEPSI_PROGRESS``, default 5 s; 0: silent), and at the end. Frames done before the run
    started are counted apart (a rerun after a fault makes only the rest)::

        workflow: frames 3/10 (2 done before this run), 1.2 frames/min, ETA 4 min 10 s

    ``say``: where a line goes (default: ``stream``); the Snakefile gives Snakemake's logger.
    """

    def __init__(self, frames: dict, label: str = "workflow", stream=None, interval=None,
                 poll: float = 2.0, clock=time.monotonic, say=None):
        import os.path
        self.frames = {name: list(paths) for name, paths in frames.items()}
        self.exists = os.path.exists
        self.label, self.poll, self.clock = label, float(poll), clock
        self.stream = sys.stderr if stream is None else stream
        self.say = say          # one line out (the Snakefile: Snakemake's logger, under its lock)
        self.interval = _interval() if interval is None else interval
        self._thread = self._stop = None
        self.before = self.done = 0
        self.said = 0          # frames done at the last line
        self.lines = []

    def _finished(self, names) -> set:
        return {n for n in names if all(self.exists(p) for p in self.frames[n])}

    def start(self) -> "FrameWatch":
        import threading
        self.pending = set(self.frames) - self._finished(self.frames)
        self.before = len(self.frames) - len(self.pending)
        self.start_time = self.last = self.clock()
        self.todo = len(self.pending)
        self._say(f"{self.label}: {self.todo} frame(s) to make"
                  + (f" ({self.before} done before this run)" if self.before else ""))
        if self.interval and self.todo:
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._watch, name="gaepsi-frames",
                                            daemon=True)
            self._thread.start()
        return self

    def check(self, final: bool = False) -> None:
        """Look at the files once; a line when frames were finished (or ``final``)."""
        now_done = self._finished(self.pending)
        self.pending -= now_done
        changed = bool(now_done)
        self.done += len(now_done)
        now = self.clock()
        if (final and self.done != self.said) or (changed and now - self.last >= self.interval):
            self.last, self.said = now, self.done
            self._say(self.line(now))

    def line(self, now=None) -> str:
        now = self.clock() if now is None else now
        elapsed = max(now - self.start_time, 1e-9)
        total = len(self.frames)
        text = (f"{self.label}: frames {self.before + self.done}/{total}"
                + (f" ({self.before} done before this run)" if self.before else ""))
        if not self.done:
            return text + f", {_duration(elapsed)} in, ETA unknown"
        rate = self.done / elapsed
        text += f", {_si(rate * 60)} frames/min"
        left = self.todo - self.done
        return text + (f", ETA {_duration(left / rate)}" if left else f", {_duration(elapsed)}")

    def _say(self, text: str) -> None:
        if not self.interval:
            return
        self.lines.append(text)
        if self.say is not None:
            self.say(text)
            return
        self.stream.write(text + "\n")
        self.stream.flush()

    def _watch(self) -> None:
        while not self._stop.wait(self.poll):
            self.check()
            if not self.pending:
                break

    def stop(self) -> None:
        """The last line (once): frames done and the time taken."""
        if self._stop is not None:
            self._stop.set()
            self._thread.join(timeout=5)
            self._stop = None
        if self.todo and hasattr(self, "start_time"):
            self.check(final=True)
            self.todo = 0
