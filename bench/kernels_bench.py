"""The SPH kernels (core/kernel.h): accuracy of every raster preset and speed, per kernel.

    .venv/bin/python bench/kernels_bench.py [--full]

Error: worst L1 = Σ|M − M_exact| / Σ M_exact of one particle at random sub-pixel offsets, over
supports 0.01 … 100 pixels (--full: … 1000), against the exact preset of the same kernel
(bench/raster_common.ErrorCurve). Time: CPU seconds of one thread for a realistic scene
(log-normal supports, median 3 px; best of 3, tables already built), per kernel and preset, and
its ratio to the cubic spline's in the same run; the exact preset (per-pixel quadrature of Σ) on
a twentieth of the scene; and the time to build each kernel's factored tables (once per process).
Writes bench/results/kernels.md and .json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from raster_common import RESULTS, SIZES, ErrorCurve, machine, realistic_scene, timed  # noqa: E402

from pipeline.kernel import NAMES  # noqa: E402
from pipeline.raster import rasterize  # noqa: E402

PRESETS = ("fast", "default", "fine")
BOUNDS = {"fast": 1e-2, "default": 1e-3, "fine": 1e-4}      # issue 13's targets, every kernel


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="supports up to 1000 px (slow)")
    args = ap.parse_args(argv)
    sizes = SIZES if args.full else [s for s in SIZES if s <= 100]
    n, side = 200_000, 2048
    x, y, h, m, _ = realistic_scene(n, side)
    sub = slice(0, n // 20)
    rows = []
    for name in NAMES:
        row = {"kernel": name, "worst_l1": {}, "cpu_s": {}, "table_build_s": {}}
        for preset in PRESETS:                  # first call builds the kernel's table
            c = time.process_time()
            rasterize([1.0], [1.0], [0.5], [1.0], (2, 2), (0, 2, 0, 2), accuracy=preset,
                      threads=1, kernel=name)
            row["table_build_s"][preset] = time.process_time() - c
        curve = ErrorCurve(sizes, seed=3, threads=2, kernel=name)
        for preset in PRESETS:
            row["worst_l1"][preset] = max(max(curve.l1(hp, preset)) for hp in curve.sizes)
            row["cpu_s"][preset] = timed(lambda: rasterize(
                x, y, h, m, (side, side), (0, side, 0, side), accuracy=preset, threads=1,
                kernel=name))[1]
        row["cpu_s"]["exact"] = timed(lambda: rasterize(
            x[sub], y[sub], h[sub], m[sub], (side, side), (0, side, 0, side), accuracy="exact",
            threads=1, kernel=name), repeat=1)[1]
        rows.append(row)
        print(f"{name:10s} worst L1 " + "  ".join(f"{p} {row['worst_l1'][p]:.2e}" for p in PRESETS)
              + "   CPU s " + "  ".join(f"{p} {row['cpu_s'][p]:.3f}" for p in (*PRESETS, "exact"))
              + "   tables " + "  ".join(f"{row['table_build_s'][p]:.2f}" for p in PRESETS) + " s",
              flush=True)
    cubic = rows[0]["cpu_s"]
    for row in rows:
        row["cpu_vs_cubic"] = {p: row["cpu_s"][p] / cubic[p] for p in cubic}
        row["within_bounds"] = all(row["worst_l1"][p] <= BOUNDS[p] for p in PRESETS)

    info = machine()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "kernels.json").write_text(json.dumps(
        {"machine": info, "sizes": sizes, "scene": {"particles": n, "image": side},
         "bounds": BOUNDS, "rows": rows}, indent=1))
    lines = ["# SPH kernels: raster accuracy and speed per kernel (bench/kernels_bench.py)\n",
             f"Machine: {info['cpu']}, {info['cores']} cores — {info['note']}.  ",
             f"Error: worst L1 of one particle of support {sizes[0]:g}–{sizes[-1]:g} px at random "
             "sub-pixel offsets against the exact preset of the same kernel (bounds: fast "
             f"{BOUNDS['fast']:g}, default {BOUNDS['default']:g}, fine {BOUNDS['fine']:g}). "
             f"Time: one thread, {n} particles (log-normal supports, median 3 px) on a {side}² "
             f"image, best of 3 (exact: {n // 20} particles, once); × cubic: ratio to the cubic "
             "spline in this run. Tables: CPU s to build the kernel's factored table per preset "
             "(once per process).\n",
             "| kernel | fast L1 | default L1 | fine L1 | fast s (× cubic) | default s (× cubic) "
             "| fine s (× cubic) | exact s (× cubic) | tables s (fast/default/fine) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = " | ".join(f"{r['cpu_s'][p]:.3f} ({r['cpu_vs_cubic'][p]:.2f})"
                       for p in (*PRESETS, "exact"))
        b = "/".join(f"{r['table_build_s'][p]:.2f}" for p in PRESETS)
        lines.append(f"| {r['kernel']} | " + " | ".join(f"{r['worst_l1'][p]:.2e}" for p in PRESETS)
                     + f" | {t} | {b} |")
    (RESULTS / "kernels.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {RESULTS / 'kernels.md'}")
    return 0 if all(r["within_bounds"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
