"""pipeline.progress: rate and ETA right, lines bounded by the interval, the bar."""
from __future__ import annotations

import io

from pipeline.progress import Progress


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_rate_eta_and_bounded_cadence():
    clock, out = Clock(), io.StringIO()
    p = Progress("raster snap_001", total=1_000_000, unit="px", stream=out, interval=10, clock=clock)
    for _ in range(100_000):                      # 10 px every 1 ms: 1e4 px/s, 100 s in all
        clock.t += 0.001
        p.update(10)
    p.done()
    lines = out.getvalue().splitlines()
    assert len(lines) == 10                       # at 10, 20, ... 90 s, and the final line
    assert lines[0] == "raster snap_001:  10.0% (100k/1M px), 10k px/s, ETA 1 min 30 s"
    assert lines[4].endswith("50.0% (500k/1M px), 10k px/s, ETA 50 s")
    assert lines[-1] == "raster snap_001: 100.0% (1M/1M px), 10k px/s, 1 min 40 s"
    p.done()
    assert len(out.getvalue().splitlines()) == 10  # done() prints once


def test_bar_and_off():
    clock, out = Clock(), io.StringIO()
    p = Progress("huge still", total=40, unit="stripes", bar=True, stream=out, interval=1, clock=clock)
    for _ in range(10):
        clock.t += 1.0
        p.update(1)
    assert out.getvalue().splitlines()[-1] == \
        "huge still: [########......................]  25.0% (10/40 stripes), 1 stripes/s, ETA 30 s"
    silent = io.StringIO()
    q = Progress("x", total=5, stream=silent, interval=0, clock=clock)
    for _ in range(5):
        clock.t += 100
        q.update()
    q.done()
    assert silent.getvalue() == ""
