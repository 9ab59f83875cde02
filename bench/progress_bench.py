"""What progress costs the raster (issue 26 item 6): the same frame rasterised as one band (no
progress until the end), in ``pipeline.progress.Bands`` (64 rows first, then ~3 s bands: what
``pipeline raster`` and ``pipeline render`` do) and in fixed 64-row bands (the worst case, a
line every 64 rows); the bytes must be identical, the times are the cost. Also: how long until
the first progress figure (the end of the first band).

    .venv/bin/python bench/progress_bench.py [--n 64] [--shape 1080x1920] [--accuracy default]

Writes bench/results/progress_bands.json. Timings on a shared machine are noisy; each case is
run ``--repeat`` times, best kept, with the load average recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline.progress import Bands, band_seconds  # noqa: E402
from pipeline.raster import rasterize  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def particles(n, seed=1):
    """n³ particles in clumps over a unit plane, h from a local-density proxy (0.002 .. 0.1)."""
    rng = np.random.default_rng(seed)
    count = n ** 3
    centres = rng.uniform(0, 1, (64, 2))
    pos = np.mod(centres[rng.integers(0, 64, count)] + rng.normal(0, 0.05, (count, 2)), 1.0)
    h = np.clip(rng.lognormal(np.log(0.01), 0.7, count), 0.002, 0.1)
    m = rng.uniform(0.5, 1.5, count)
    return pos[:, 0], pos[:, 1], h, m


def run(x, y, h, m, shape, accuracy, bands, threads):
    ny, nx = shape
    out = np.empty(shape)
    t0 = time.perf_counter()
    first = None
    for j0, j1 in bands:
        mass, _ = rasterize(x, y, h, m, shape, (0, 1, 0, 1), accuracy=accuracy, threads=threads,
                            rows=(j0, j1))
        out[j0:j1] = mass
        if first is None:
            first = time.perf_counter() - t0
    return time.perf_counter() - t0, first, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--shape", default="1080x1920")
    ap.add_argument("--accuracy", default="default")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    ny, nx = (int(v) for v in args.shape.split("x"))
    x, y, h, m = particles(args.n)
    cases = {
        "one band": lambda: [(0, ny)],
        "Bands (64 rows, then ~3 s)": lambda: Bands(ny, ny, seconds=band_seconds(len(x))),
        "fixed 64-row bands": lambda: [(j, min(ny, j + 64)) for j in range(0, ny, 64)],
    }
    rows, ref = {}, None
    for name, make in cases.items():
        best = None
        for _ in range(args.repeat):
            total, first, out = run(x, y, h, m, (ny, nx), args.accuracy, make(), args.threads)
            if best is None or total < best[0]:
                best = (total, first)
            if ref is None:
                ref = out
            assert np.array_equal(out, ref), f"{name}: the bands changed the map's bytes"
        rows[name] = {"seconds": round(best[0], 3), "first_figure_s": round(best[1], 3)}
        print(f"{name:<28} {best[0]:8.2f} s   first figure after {best[1]:6.2f} s", flush=True)
    # one more band's own cost: a one-row band, by particle count
    per_band = {}
    for count in (10, len(x)):
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            rasterize(x[:count], y[:count], h[:count], m[:count], (ny, nx), (0, 1, 0, 1),
                      accuracy=args.accuracy, threads=args.threads, rows=(ny // 2, ny // 2 + 1))
            times.append(time.perf_counter() - t0)
        per_band[count] = min(times)
    slope = (per_band[len(x)] - per_band[10]) / (len(x) - 10)
    print(f"one more band: {per_band[10] * 1e3:.1f} ms + {slope * 1e9:.1f} ns per particle")
    base = rows["one band"]["seconds"]
    for r in rows.values():
        r["over_one_band"] = round(r["seconds"] / base, 3)
    result = {"particles": len(x), "shape": [ny, nx], "accuracy": args.accuracy,
              "threads": args.threads, "cases": rows, "identical_bytes": True,
              "band_cost_s": round(per_band[10], 4), "band_cost_per_particle_ns": round(slope * 1e9, 1),
              "load_average": os.getloadavg(), "cores": os.cpu_count()}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "progress_bands.json").write_text(json.dumps(result, indent=1) + "\n")
    print(f"load average {os.getloadavg()}; wrote {RESULTS / 'progress_bands.json'}")


if __name__ == "__main__":
    main()
