"""Shared pieces of the raster benchmarks (bench/raster_bench.py, bench/accuracy_vs_time.py,
bench/huge_scaling.py): the single-particle error measurement against the exact preset, the
realistic scene, timing, the marginal cost of a particle by support (whole plane or windows).

Timings on a shared machine are noisy: every rate is reported both per wall-clock second and per
CPU second of this process (the CPU figure is what one core delivers when it is not stolen).
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np

from pipeline.raster import rasterize

RESULTS = Path(__file__).resolve().parent / "results"
SIZES = [0.01, 0.03, 0.1, 0.3, 1.0, 2.0, 3.0, 5.0, 10.0, 16.0, 30.0, 100.0, 300.0, 1000.0]


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model, "cores": os.cpu_count(), "load_average": os.getloadavg(),
            "python": platform.python_version(),
            "note": "shared 2-core box (several engineers working at once): timings are noisy"}


def offsets_for(hp: float) -> int:
    """Random sub-pixel offsets per support size (fewer where the exact reference is costly)."""
    return 1 if hp >= 300 else 2 if hp >= 100 else 4


class ErrorCurve:
    """One particle of support hp pixels at random sub-pixel offsets; exact maps cached.
    ``kernel``: the SPH kernel (pipeline.kernel.NAMES)."""

    def __init__(self, sizes=SIZES, seed=1, threads=None, kernel="cubic"):
        self.sizes, self.threads, self.kernel = list(sizes), threads, kernel
        rng = np.random.default_rng(seed)
        self.cases = {hp: [(rng.random(), rng.random()) for _ in range(offsets_for(hp))]
                      for hp in self.sizes}
        self._exact = {}

    def _plane(self, hp):
        n = int(2 * np.ceil(hp)) + 4
        return n, (0.0, float(n), 0.0, float(n))

    def render(self, hp, k, accuracy):
        n, extent = self._plane(hp)
        fx, fy = self.cases[hp][k]
        c = n // 2
        mass, _ = rasterize([c + fx], [c + fy], [hp], [1.0], (n, n), extent, accuracy=accuracy,
                            threads=self.threads, kernel=self.kernel)
        return mass

    def exact(self, hp, k):
        if (hp, k) not in self._exact:
            self._exact[(hp, k)] = self.render(hp, k, "exact")
        return self._exact[(hp, k)]

    def l1(self, hp, accuracy) -> list[float]:
        out = []
        for k in range(len(self.cases[hp])):
            ref = self.exact(hp, k)
            out.append(float(np.abs(self.render(hp, k, accuracy) - ref).sum() / ref.sum()))
        return out


def realistic_scene(n=1_000_000, side=4096, median_h=3.0, sigma_ln=0.5, seed=1, nfields=0):
    """n particles uniform over a side² image of unit pixels, log-normal supports (pixels)."""
    rng = np.random.default_rng(seed)
    x = rng.random(n) * side
    y = rng.random(n) * side
    h = np.exp(rng.normal(np.log(median_h), sigma_ln, n))
    m = rng.uniform(0.5, 1.5, n)
    fields = {f"F{k}": rng.uniform(1e3, 1e7, n) for k in range(nfields)}
    return x, y, h, m, fields


def timed(fn, repeat=3):
    """(best wall seconds, best CPU seconds of this process, last result)."""
    best_wall = best_cpu = float("inf")
    out = None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        best_wall = min(best_wall, time.perf_counter() - w)
        best_cpu = min(best_cpu, time.process_time() - c)
    return best_wall, best_cpu, out


def render_windows(x, y, h, m, shape, rows=None, accuracy="default", select=True):
    """CPU seconds of one thread to render the plane (unit pixels, shape (ny, nx)) in windows of
    `rows` rows (None: whole), each window given the particles whose reach
    (pipeline.raster.reach) meets it, as huge mode's chunks and `pipeline raster`'s bands are
    (all of them with select=False)."""
    from pipeline.raster import reach
    ny, nx = shape
    rows = rows or ny
    r = reach(h, 1.0, 1.0, accuracy) + 1.0
    t = time.process_time()
    for j0 in range(0, ny, rows):
        j1 = min(ny, j0 + rows)
        s = (y + r > j0) & (y - r < j1) if select and rows < ny else slice(None)
        rasterize(x[s], y[s], h[s], m[s], shape, (0, nx, 0, ny), accuracy=accuracy, threads=1,
                  rows=(j0, j1))
    return time.process_time() - t


def particle_cost(hp, accuracy="default", rows=None, rng=None, budget=0.3, repeat=2,
                  inside=True, side=2048):
    """CPU seconds of one thread per particle of support hp pixels, as T(n particles) - T(the
    same n moved out of the plane's columns) over n, best of `repeat` alternated: what the
    particles add to the plane's fixed cost, which the twin pays in full (its particles take the
    same levels and windows, and are dropped by the core on sight). inside=True: every particle
    whole inside the plane (a plane just large enough), rendered in windows of `rows` rows (None:
    whole); inside=False: centred uniformly over a side² plane, so that large ones are cut by its
    edges. n grows until the particles' part is at least half of max(budget, the fixed part)."""
    from pipeline.raster import reach
    rng = rng if rng is not None else np.random.default_rng(5)
    r = float(reach(np.array([hp]), 1.0, 1.0, accuracy)[0]) + 8
    if inside:
        nx = max(1024, int(2 * r) + 64)
        ny = max(2 * (rows or 0), int(2 * r) + 64, 512)
        lo_x, hi_x, lo_y, hi_y = r, nx - r, r, ny - r
    else:
        nx = ny = side
        lo_x, hi_x, lo_y, hi_y = 0, nx, 0, ny

    def sample(n):
        return (rng.uniform(lo_x, hi_x, n), rng.uniform(lo_y, hi_y, n), np.full(n, float(hp)),
                rng.uniform(0.5, 2.0, n))

    def pair(n, parts):
        x, y, h, m = (a[:n] for a in parts)
        away = x - (nx + 2 * r + 16)
        t_in = t_out = float("inf")
        for _ in range(repeat):
            t_in = min(t_in, render_windows(x, y, h, m, (ny, nx), rows, accuracy))
            t_out = min(t_out, render_windows(away, y, h, m, (ny, nx), rows, accuracy))
        return t_in - t_out, t_out

    n, cap = 100, 200_000
    while True:                       # grow n until the particles' part stands out of the noise
        d, fixed = pair(n, sample(n))
        want = max(budget, fixed)
        if d >= 0.5 * want or n >= cap:
            break
        n = int(min(cap, max(2 * n, n * want / max(d, want / 64))))
    return {"support_px": float(hp), "rows": rows, "particles": n, "plane": [ny, nx],
            "inside": inside, "fixed_cpu_s": fixed, "us_per_particle": max(d, 0.0) / n * 1e6}


def write_doc_section(doc: Path, name: str, text: str) -> bool:
    """Replace the text between ``<!-- begin NAME -->`` and ``<!-- end NAME -->`` in doc (a
    docs/ page) by text, so that the page shows the bench's own tables; False (doc untouched)
    where the markers are missing."""
    doc = Path(doc)
    page = doc.read_text()
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    i, j = page.find(begin), page.find(end)
    if i < 0 or j < i:
        print(f"{doc}: no {begin} … {end} markers: not updated")
        return False
    doc.write_text(page[:i + len(begin)] + "\n" + text.strip("\n") + "\n" + page[j:])
    print(f"updated {doc} ({name})")
    return True
