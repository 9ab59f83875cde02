"""What accuracy costs: error against time for every preset and for sweeps of the raster
parameters (summed-area table size, the rank of its factored form, the support above which pixels
take Gauss points, the number of those points).

    .venv/bin/python bench/accuracy_vs_time.py [--quick]

Error: worst L1 = Σ|M − M_exact| / Σ M_exact of one particle over supports 0.1 … 100 pixels at
random sub-pixel offsets (exact preset as reference). Time: CPU seconds of one thread for a
realistic scene (log-normal supports, median 3 px). Writes bench/results/accuracy_vs_time.md
(table) and .json, and docs/accuracy_vs_time.png (plot).

    .venv/bin/python bench/accuracy_vs_time.py --by-support [--quick]

The curves by support of the presets (coarse levels for large kernels, core/levels.h): worst L1
of one particle against exact pixel integrals (Gauss 8x8 at >= 64 px, tests/test_raster_levels.py)
and CPU microseconds per particle (one thread, particles of that support spread over a 2048²
image, the marginal cost of adding them). Writes bench/results/accuracy_by_support.{md,json} and
docs/accuracy_by_support.png.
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


BY_SUPPORT = [0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 19.0, 21.0, 30.0, 41.0, 64.0, 100.0, 300.0, 1000.0]


def by_support(quick):
    import time
    sys.path.insert(0, str(ROOT / "tests"))
    from test_raster_levels import l1, reference  # noqa: E402
    sizes = BY_SUPPORT[::2] + [1000.0] if quick else BY_SUPPORT
    side, rng = 2048, np.random.default_rng(12)
    refs = {}
    for hp in sizes:
        n = int(2 * hp + 12)
        pos = [(n / 2 + rng.random(), n / 2 + rng.random()) for _ in range(2)]
        refs[hp] = (n, pos, [reference([a], [b], [hp], [1.0], (n, n), (0, n, 0, n))
                             for a, b in pos])
    out = {}
    for preset in ("fast", "default", "fine"):
        rows = []
        for hp in sizes:
            n, pos, rr = refs[hp]
            err = max(l1(rasterize([a], [b], [hp], [1.0], (n, n), (0, n, 0, n),
                                   accuracy=preset, threads=2)[0], r)
                      for (a, b), r in zip(pos, rr))
            count = int(min(200_000, max(200, 2e8 / (hp + 1) ** 2)))
            if quick:
                count = max(100, count // 4)
            x, y = rng.uniform(0, side, 2 * count), rng.uniform(0, side, 2 * count)
            hs, ms = np.full(2 * count, hp), np.ones(2 * count)
            rasterize(x[:10], y[:10], hs[:10], ms[:10], (side, side), (0, side, 0, side),
                      accuracy=preset, threads=1)
            t = {}
            for k in (count, 2 * count):
                best = 1e30
                for _ in range(2):
                    t0 = time.process_time()
                    rasterize(x[:k], y[:k], hs[:k], ms[:k], (side, side), (0, side, 0, side),
                              accuracy=preset, threads=1)
                    best = min(best, time.process_time() - t0)
                t[k] = best
            us = max(t[2 * count] - t[count], 0.0) / count * 1e6
            rows.append({"support_px": hp, "worst_l1": err, "us_per_particle": us})
            print(f"  {preset:8s} {hp:8.2f} px: L1 {err:.2e}, {us:8.3f} us per particle")
        out[preset] = rows
    info = machine()
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "accuracy_by_support.json").write_text(json.dumps(
        {"machine": info, "image": side, "curves": out}, indent=1))
    lines = ["# Raster error and cost by support (coarse levels)\n",
             f"Machine: {info['cpu']}, {info['cores']} cores — {info['note']}.  ",
             "L1: worst of 2 sub-pixel offsets, one particle against exact pixel integrals. "
             "Cost: CPU microseconds per added particle, one thread, 2048² image.\n",
             "| support (px) | " + " | ".join(f"{p} L1 | {p} µs" for p in out) + " |",
             "|---|" + "---|---|" * len(out)]
    for i, hp in enumerate(sizes):
        lines.append(f"| {hp:g} | " + " | ".join(
            f"{out[p][i]['worst_l1']:.1e} | {out[p][i]['us_per_particle']:.3g}" for p in out) + " |")
    (RESULTS / "accuracy_by_support.md").write_text("\n".join(lines) + "\n")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for p, rows in out.items():
        a1.plot([r["support_px"] for r in rows], [r["worst_l1"] for r in rows], "o-", label=p)
        a2.plot([r["support_px"] for r in rows], [max(r["us_per_particle"], 1e-3) for r in rows],
                "o-", label=p)
    for ax, lab in ((a1, "worst L1 vs exact, one particle"), (a2, "CPU µs per particle")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("support h (pixels)")
        ax.set_ylabel(lab)
        ax.legend(fontsize=8)
    for b in (1e-2, 1e-3, 1e-4):
        a1.axhline(b, color="gray", lw=0.6, ls="--")
    fig.suptitle(f"Raster by support, coarse levels — {info['cpu']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "accuracy_by_support.png", dpi=110)
    print(f"wrote {RESULTS / 'accuracy_by_support.md'}, docs/accuracy_by_support.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--by-support", action="store_true",
                    help="the presets' error and cost curves by support (coarse levels)")
    args = ap.parse_args(argv)
    if args.by_support:
        return by_support(args.quick)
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
