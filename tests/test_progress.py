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


# --- issue 26 item 6: bands, the render's meter, the workflow's frames --------------------------

def test_announce_and_final_line_when_the_work_is_done():
    clock, out = Clock(), io.StringIO()
    p = Progress("raster x", total=100, unit="px", stream=out, interval=10, clock=clock,
                 announce=True)
    assert out.getvalue() == "raster x: started, 100 px\n"
    clock.t = 4.0
    p.update(100)                                  # done: the final line at once
    assert out.getvalue().splitlines()[-1] == "raster x: 100.0% (100/100 px), 25 px/s, 4 s"
    p.done()
    assert len(out.getvalue().splitlines()) == 2


def test_bands_start_small_then_take_seconds_each():
    """64 rows first; then bands sized from the measured rate to take ~3 s, whole multiples of
    64 rows, at most `most`; together exactly [0, n)."""
    from pipeline.progress import Bands
    clock = Clock()
    bands = []
    for j0, j1 in Bands(10000, most=2048, seconds=3.0, clock=clock):
        bands.append((j0, j1))
        clock.t += (j1 - j0) / 100.0               # 100 rows per second
    assert bands[0] == (0, 64)
    assert bands[1] == (64, 64 + 256)              # 3 s at 100 rows/s: 300 -> 256 (x 64)
    assert all(b[1] == c[0] for b, c in zip(bands, bands[1:])) and bands[-1][1] == 10000
    assert all((j1 - j0) % 64 == 0 for j0, j1 in bands[:-1])
    fast, clock.t = [], 0.0
    for j0, j1 in Bands(10000, most=2048, seconds=3.0, clock=clock):
        fast.append((j0, j1))
        clock.t += (j1 - j0) / 1e6                 # very fast: bands of `most` rows
    assert [j1 - j0 for j0, j1 in fast[1:-1]] == [2048] * (len(fast) - 2)


def test_band_seconds_grow_with_the_particles():
    from pipeline.progress import band_seconds
    assert band_seconds(1000) == 3.0
    assert band_seconds(10 ** 9) > 600              # a band's own cost stays under 5%


def test_raster_in_bands_is_the_same_bytes_and_reports():
    """frame.raster_maps with a meter: bands (rasterize rows=...) give the whole frame's bytes
    and the meter sees every pixel."""
    import numpy as np
    from pipeline.frame import raster_maps, raster_pixels
    from pipeline.scene import Scene, SphLayer
    rng = np.random.default_rng(1)
    n = 3000
    particles = {0: {"Coordinates": rng.uniform(0, 1, (n, 3)), "SmoothingLength":
                     rng.uniform(0.005, 0.05, n), "Masses": np.ones(n),
                     "Temperature": rng.uniform(1, 2, n)}}
    scene = Scene("t", (SphLayer("g", 0, field="Temperature"),))
    shape, extent = (300, 200), (0, 1, 0, 1)
    whole = raster_maps(scene, particles, shape, extent, "fast")
    out = io.StringIO()
    meter = Progress("raster", raster_pixels(scene, shape), "px", stream=out, interval=1e-9)
    banded = raster_maps(scene, particles, shape, extent, "fast", meter=meter)
    assert np.array_equal(whole[0][0], banded[0][0])
    assert np.array_equal(whole[0][1]["Temperature"], banded[0][1]["Temperature"],
                          equal_nan=True)
    assert meter.count == 300 * 200 and meter.finished
    assert "ETA" in out.getvalue().splitlines()[0]          # a line after the first band


def test_render_prints_rate_and_eta_within_the_raster(tmp_path):
    """``pipeline render``: a 'render: raster:' line with rate and ETA before the raster ends
    (GAEPSI_PROGRESS=0.001: a line after every band)."""
    import os
    import subprocess
    import sys
    import numpy as np
    from pipeline import snapshot
    rng = np.random.default_rng(4)
    n = 4000
    gas = {"Coordinates": rng.uniform(0, 100, (n, 3)).astype(np.float32),
           "Masses": np.ones(n, np.float32), "SmoothingLength": np.full(n, 3.0, np.float32),
           "InternalEnergy": np.full(n, 100.0, np.float32)}
    path = snapshot.write(tmp_path / "s", {0: gas}, {"BoxSize": 100.0, "Time": 1.0},
                          format="gadget2")[0]
    env = dict(os.environ, GAEPSI_PROGRESS="0.001")
    res = subprocess.run([sys.executable, "-m", "pipeline", "render", str(path), "--scene", "demo",
                          "--shape", "512x512", "--out", str(tmp_path / "s.png")],
                         capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.startswith("render: raster:")]
    assert lines[0] == "render: raster: started, 262k px"
    assert any("px/s, ETA" in line for line in lines[1:-1]), lines
    assert lines[-1].startswith("render: raster: 100.0% (262k/262k px)")


def test_frame_watch_counts_frames_with_rate_and_eta(tmp_path):
    """Frames done / total from the files, rate and ETA; frames done before the run apart."""
    from pipeline.progress import FrameWatch
    clock, out = Clock(), io.StringIO()
    frames = {f"snap_{k:03d}": [str(tmp_path / f"snap_{k:03d}.dzi")] for k in range(5)}
    (tmp_path / "snap_000.dzi").write_text("x")            # done by an earlier run
    watch = FrameWatch(frames, stream=out, interval=1.0, clock=clock, poll=3600)
    watch.start()
    assert out.getvalue().splitlines() == ["workflow: 4 frame(s) to make (1 done before this run)"]
    clock.t = 60.0
    (tmp_path / "snap_001.dzi").write_text("x")
    watch.check()
    assert out.getvalue().splitlines()[-1] == \
        "workflow: frames 2/5 (1 done before this run), 1 frames/min, ETA 3 min 00 s"
    clock.t = 120.0
    for k in (2, 3, 4):
        (tmp_path / f"snap_{k:03d}.dzi").write_text("x")
    watch.stop()
    assert out.getvalue().splitlines()[-1] == \
        "workflow: frames 5/5 (1 done before this run), 2 frames/min, 2 min 00 s"


def test_brief_says_nothing_for_short_work_and_all_for_long():
    clock, out = Clock(), io.StringIO()
    p = Progress("x", total=10, unit="particles", stream=out, interval=5, clock=clock, brief=True)
    clock.t = 4.0
    p.update(10)                                   # done before its first line was due
    assert out.getvalue() == ""
    q = Progress("y", total=10, unit="particles", stream=out, interval=5, clock=clock, brief=True)
    for _ in range(10):
        clock.t += 1.0
        q.update(1)
    lines = out.getvalue().splitlines()
    assert lines == ["y:  50.0% (5/10 particles), 1 particles/s, ETA 5 s",
                     "y: 100.0% (10/10 particles), 1 particles/s, 10 s"]


def test_derived_smoothing_lengths_report_their_progress(monkeypatch, capsys):
    """A snapshot without smoothing lengths: their neighbour search (seconds to minutes for 1e6
    particles) prints rate and ETA lines naming the file and the field, and nothing where it is
    short (the default interval)."""
    import numpy as np

    from pipeline.snapshot import derived
    rng = np.random.default_rng(3)
    pos, mass = rng.random((6000, 3)) * 100.0, np.ones(6000)
    h = derived.smoothing_length(pos, mass, 100.0, label="snap: PartType0 SmoothingLength")
    assert capsys.readouterr().err == ""           # well under the default 5 s
    monkeypatch.setenv("GAEPSI_PROGRESS", "1e-9")  # a line at every chunk
    again = derived.smoothing_length(pos, mass, 100.0, label="snap: PartType0 SmoothingLength")
    lines = capsys.readouterr().err.splitlines()
    assert np.array_equal(h, again)
    assert len(lines) >= 2 and all(l.startswith("snap: PartType0 SmoothingLength: ") for l in lines)
    assert "particles/s" in lines[0] and "ETA" in lines[0]
    assert lines[-1].split(": ", 2)[2].startswith("100.0% (6k/6k particles)")
