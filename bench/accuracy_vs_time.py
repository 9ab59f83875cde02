"""What accuracy costs: error against time for every preset and for sweeps of the raster
parameters (summed-area table size, the rank of its factored form, the support above which pixels
take Gauss points, the number of those points).

    .venv/bin/python bench/accuracy_vs_time.py [--quick]

Error: worst L1 = Σ|M − M_exact| / Σ M_exact of one particle over supports 0.1 … 100 pixels at
random sub-pixel offsets (exact preset as reference). Time: CPU seconds of one thread for a
realistic scene (log-normal supports, median 3 px). Writes bench/results/accuracy_vs_time.md
(table) and .json, and docs/accuracy_vs_time.png (plot).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from raster_common import RESULTS, ErrorCurve, machine, realistic_scene, timed  # noqa: E402

from pipeline.raster import PRESETS, Accuracy, rasterize  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SIZES = [0.1, 0.3, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 40.0, 100.0]


def configurations():
    out = [("preset", name, PRESETS[name]) for name in ("fast", "default", "fine")]
    out += [("rank", f"rank {r}", Accuracy(rank=r)) for r in (1, 2, 3, 5, 8)]
    out += [("table_size", f"table {n}", Accuracy(table_size=n)) for n in (32, 64, 128, 256, 1024)]
    out += [("large_support", f"Gauss above {s:g} px", Accuracy(large_support=s))
            for s in (2.0, 4.0, 8.0, 16.0, 32.0)]
    out += [("large_points", f"{p}x{p} points above 4 px", Accuracy(large_support=4.0,
                                                                 large_points=p))
            for p in (1, 2, 3)]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    n, side = (50_000, 1024) if args.quick else (200_000, 2048)
    curve = ErrorCurve(SIZES if not args.quick else SIZES[:7], seed=3, threads=2)
    x, y, h, m, _ = realistic_scene(n, side)
    rows = []
    for family, label, acc in configurations():
        worst = max(max(curve.l1(hp, acc)) for hp in curve.sizes)
        stats = {}
        wall, cpu, _ = timed(lambda: rasterize(x, y, h, m, (side, side), (0, side, 0, side),
                                               accuracy=acc, threads=1, stats=stats))
        rows.append({"family": family, "label": label, "accuracy": vars(acc), "worst_l1": worst,
                     "cpu_s": cpu, "wall_s": wall,
                     "contributions_per_cpu_s": stats["contributions"] / cpu})
        print(f"{label:28s} worst L1 {worst:.2e}   {cpu:.3f} s CPU ({wall:.3f} s wall)  "
              f"{stats['contributions'] / cpu:.3g} contributions per CPU second")
    stats = {}
    sub = slice(0, n // 20)
    wall, cpu, _ = timed(lambda: rasterize(x[sub], y[sub], h[sub], m[sub], (side, side),
                                           (0, side, 0, side), accuracy="exact", threads=1,
                                           stats=stats), repeat=1)
    exact = {"cpu_s_scaled": cpu * 20, "contributions_per_cpu_s": stats["contributions"] / cpu}
    print(f"exact (reference): {exact['contributions_per_cpu_s']:.3g} contributions per CPU second")

    info = machine()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "accuracy_vs_time.json").write_text(json.dumps(
        {"machine": info, "scene": {"particles": n, "image": side}, "sizes": curve.sizes,
         "rows": rows, "exact": exact}, indent=1))
    lines = [f"# Raster accuracy against time\n",
             f"Machine: {info['cpu']}, {info['cores']} cores — {info['note']}.  ",
             f"Error: worst L1 over one particle of support {curve.sizes[0]:g}–{curve.sizes[-1]:g} px "
             f"at random sub-pixel offsets, against the exact preset. Time: one thread, {n} "
             f"particles (log-normal supports, median 3 px) on a {side}² image.\n",
             "| configuration | table_size | rank | large_support | large_points | worst L1 | CPU s | "
             "contributions / CPU s |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a = r["accuracy"]
        lines.append(f"| {r['label']} | {a['table_size']} | {a['rank']} | {a['large_support']:g} | "
                     f"{a['large_points']} | {r['worst_l1']:.1e} | {r['cpu_s']:.3f} | "
                     f"{r['contributions_per_cpu_s']:.3g} |")
    lines.append(f"| exact (reference) | – | – | – | – | ~1e-12 | {exact['cpu_s_scaled']:.1f} "
                 f"(scaled from {n // 20}) | {exact['contributions_per_cpu_s']:.3g} |")
    (RESULTS / "accuracy_vs_time.md").write_text("\n".join(lines) + "\n")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 5))
    markers = {"preset": "*", "rank": "D", "table_size": "o", "large_support": "s",
               "large_points": "^"}
    for family, marker in markers.items():
        sel = [r for r in rows if r["family"] == family]
        ax.scatter([r["cpu_s"] for r in sel], [r["worst_l1"] for r in sel], marker=marker,
                   s=140 if family == "preset" else 45, label=family.replace("_", " "))
        for r in sel:
            ax.annotate(r["label"], (r["cpu_s"], r["worst_l1"]), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
    ax.axhline(1e-3, color="gray", lw=0.8, ls="--")
    ax.axhline(1e-2, color="gray", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"CPU seconds, one thread ({n} particles, {side}² image)")
    ax.set_ylabel("worst L1 error, one particle, 0.1–100 px")
    ax.set_title(f"Raster accuracy vs time — {info['cpu']} (shared 2-core box)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = ROOT / "docs" / "accuracy_vs_time.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {RESULTS / 'accuracy_vs_time.md'}, {out}")


if __name__ == "__main__":
    main()
