"""Shared pieces of the raster benchmarks (bench/raster_bench.py, bench/accuracy_vs_time.py):
the single-particle error measurement against the exact preset, the realistic scene, timing.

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
            "note": "shared 2-core box (eight engineers working at once): timings are noisy"}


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
