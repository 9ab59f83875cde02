"""What accuracy costs: error against time for every preset and for sweeps of the raster
parameters (summed-area table size, the rank of its factored form, the support above which pixels
take Gauss points, the number of those points).

    .venv/bin/python bench/accuracy_vs_time.py [--quick]

Error: worst L1 = Σ|M − M_exact| / Σ M_exact of one particle over supports 0.1 … 100 pixels at
random sub-pixel offsets (exact preset as reference), and on a log colour scale (issue 28) the
worst holes, lit pixels and log10 p99.9 of one particle over 0.01 … 1000 px
(bench/log_accuracy_bench.py's maps and measures: the default preset's thresholds for every
configuration; each preset's own, and every kernel, in the table per preset and kernel). Time: CPU
seconds of one thread for a realistic scene (log-normal supports, median 3 px), per configuration
and per preset and kernel. Writes bench/results/accuracy_vs_time.md (tables) and .json, and
docs/accuracy_vs_time.png (plot: L1 and log10 p99.9 against time).

    .venv/bin/python bench/accuracy_vs_time.py --by-support [--quick] [--base DIR] [--report-only]

The curves by support of the presets (coarse levels for large kernels, core/levels.h): worst L1
of one particle from 0.01 to 1000 px and of a mixed population of 0.1–1000 px against exact
pixel integrals (Gauss 8x8 at >= 64 px; bench/raster_levels_bench.py's measurement, the
references of tests/test_raster_levels.py), and the marginal CPU microseconds per particle (one
thread; bench/raster_common.particle_cost) of particles whole inside the plane and of particles
centred uniformly over a 2048² plane (cut by its edges), with the baseline checkout's (--base,
before the coarse levels) beside them. Writes bench/results/accuracy_by_support.{json,md,png},
docs/accuracy_by_support.png and the tables of docs/accuracy.md between its markers
(--report-only: those from the last results, without measuring).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from raster_common import (RESULTS, ErrorCurve, machine, particle_cost,  # noqa: E402
                           realistic_scene, timed, write_doc_section)

from pipeline.kernel import NAMES  # noqa: E402
from pipeline.raster import PRESETS, Accuracy, rasterize  # noqa: E402
import log_accuracy_bench as log_bench  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SIZES = [0.1, 0.3, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0, 40.0, 100.0]


def log_measure(acc, kernel="cubic", thresholds="default", supports=None):
    """Worst holes, lit pixels and log10 p99.9 of one particle over log_accuracy_bench's supports
    and sub-pixel offsets (its 256² maps; exact ones cached), at the thresholds of the preset
    `thresholds` (log_accuracy_bench.TARGETS)."""
    worst = {"holes": 0, "lit": 0, "log_p999": 0.0}
    for h in supports or log_bench.SUPPORTS:
        for (x, y) in log_bench.placements(h):
            m = log_bench.measures(log_bench.render(x, y, h, acc, kernel),
                                   log_bench.exact_map(x, y, h, kernel), x, y, h, thresholds)
            for k in worst:
                worst[k] = max(worst[k], m[k])
    return worst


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


BY_SUPPORT = [0.01, 0.1, 0.3, 1.0, 3.0, 10.0, 15.8, 16.2, 21.0, 30.0, 33.0, 64.0, 100.0, 300.0,
              1000.0]   # default's S = 8: each side of 2S, and 4S
BASE_SUPPORTS = [0.3, 3.0, 10.0, 30.0, 100.0, 300.0]


def base_cost(base, hp, quick):
    """The baseline core's (bench/raster_levels_bench.py's worker, its own checkout) marginal
    CPU µs per particle of support hp, centred uniformly over 2048² (one thread)."""
    from raster_levels_bench import run
    n = int(min(100_000, max(20, 4e7 / (1 + hp) ** 2 / (4 if quick else 1))))
    t = run(base, {"seed": 7, "n": 2 * n, "ny": 2048, "nx": 2048, "median": hp, "sigma": 0.0,
                   "counts": [n, 2 * n], "repeat": 2})
    return max(t[str(2 * n)]["cpu_s"] - t[str(n)]["cpu_s"], 0.0) / n * 1e6


def by_support(quick, base):
    """Worst L1 by support and of the mixed population (raster_levels_bench.accuracy, the
    references of tests/test_raster_levels.py), and the marginal cost per particle by support
    (raster_common.particle_cost): whole inside the plane, and centred over a 2048² plane."""
    from raster_levels_bench import accuracy as level_accuracy
    sizes = BY_SUPPORT[::2] + [1000.0] if quick else BY_SUPPORT
    print("worst L1 against exact pixel integrals (Gauss 8x8 at >= 64 px):")
    errors = level_accuracy(quick)
    rng = np.random.default_rng(12)
    out = {}
    for preset in ("fast", "default", "fine"):
        rows = []
        for hp in sizes:
            whole = particle_cost(hp, preset, rng=rng, budget=0.05 if quick else 0.2)
            cut = particle_cost(hp, preset, rng=rng, budget=0.05 if quick else 0.2,
                                inside=False)
            rows.append({"support_px": hp, "us_per_particle_inside": whole["us_per_particle"],
                         "us_per_particle_2048": cut["us_per_particle"]})
            print(f"  {preset:8s} {hp:8.2f} px: {whole['us_per_particle']:8.3f} us per particle "
                  f"inside, {cut['us_per_particle']:8.3f} centred over 2048²", flush=True)
        out[preset] = rows
    baseline = None
    if base is not None:
        baseline = {"checkout": str(base), "rows": []}
        for hp in BASE_SUPPORTS:
            us = base_cost(base, hp, quick)
            baseline["rows"].append({"support_px": hp, "us_per_particle_2048": us})
            print(f"  baseline {hp:8.2f} px: {us:10.3f} us per particle centred over 2048²",
                  flush=True)
    data = {"machine": machine(), "image": 2048, "errors": errors, "cost": out,
            "baseline": baseline}
    RESULTS.mkdir(exist_ok=True)
    name = "accuracy_by_support_quick" if quick else "accuracy_by_support"
    (RESULTS / f"{name}.json").write_text(json.dumps(data, indent=1, default=str))
    by_support_report(json.loads((RESULTS / f"{name}.json").read_text()), name, docs=not quick)


def by_support_report(data, name="accuracy_by_support", docs=True):
    """bench/results/NAME.md and .png from the results (and docs/accuracy.md's table between
    its markers, docs/accuracy_by_support.png, where docs)."""
    info, errors, out, baseline = data["machine"], data["errors"], data["cost"], data["baseline"]
    sizes = [r["support_px"] for r in next(iter(out.values()))]
    presets = list(out)
    lines = ["# Raster error and cost by support (coarse levels)\n",
             f"Machine: {info['cpu']}, {info['cores']} cores, load "
             f"{info['load_average'][0]:.1f} — {info['note']}.  ",
             "L1: Σ|M − M_ref| / Σ M_ref, worst of 2 sub-pixel offsets of one particle, against "
             "exact pixel integrals (8×8 Gauss points per pixel at ≥ 64 px; "
             "tests/test_raster_levels.py). Cost: marginal CPU µs per particle, one thread, "
             "whole inside the plane (\"inside\") and centred uniformly over a 2048² plane "
             "(\"2048²\": large ones cut by its edges pay their exact fraction inside it).\n",
             "**Worst L1, one particle** (and the mixed population):\n",
             "| support (px) | " + " | ".join(presets) + " |", "|---|" + "---|" * len(presets)]
    for hp in errors[presets[0]]["l1_by_support_px"]:
        lines.append(f"| {float(hp):g} | " + " | ".join(
            f"{errors[p]['l1_by_support_px'][hp]:.1e}" for p in presets) + " |")
    lines.append("| **worst** | " + " | ".join(
        f"**{errors[p]['worst_l1_one_particle']:.1e}** (bound {errors[p]['bound']:g})"
        for p in presets) + " |")
    lines.append("| mixed population 0.1–1000 px | " + " | ".join(
        f"{errors[p]['l1_mixed_population']:.1e}" for p in presets) + " |")
    lines += ["\n**CPU µs per particle** (marginal, one thread):\n",
              "| support (px) | " + " | ".join(f"{p} inside | {p} 2048²" for p in presets)
              + (" | baseline 2048² |" if baseline else " |"),
              "|---|" + "---|---|" * len(presets) + ("---|" if baseline else "")]
    bmap = {r["support_px"]: r["us_per_particle_2048"] for r in (baseline or {"rows": []})["rows"]}
    for i, hp in enumerate(sizes):
        cells = [f"{out[p][i]['us_per_particle_inside']:.3g} | {out[p][i]['us_per_particle_2048']:.3g}"
                 for p in presets]
        extra = ""
        if baseline:
            extra = f" | {bmap[hp]:.3g}" if hp in bmap else " | –"
        lines.append(f"| {hp:g} | " + " | ".join(cells) + extra + " |")
    (RESULTS / f"{name}.md").write_text("\n".join(lines) + "\n")
    if docs:
        write_doc_section(ROOT / "docs" / "accuracy.md", "accuracy_by_support",
                          "\n".join(lines[1:]))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for p in presets:
        curve = errors[p]["l1_by_support_px"]
        line, = a1.plot([float(k) for k in curve], list(curve.values()), "o-", label=p)
        a1.axhline(errors[p]["l1_mixed_population"], color=line.get_color(), lw=0.8, ls=":")
        a2.plot(sizes, [max(r["us_per_particle_inside"], 1e-3) for r in out[p]], "o-",
                color=line.get_color(), label=f"{p}, inside")
        a2.plot(sizes, [max(r["us_per_particle_2048"], 1e-3) for r in out[p]], "x--",
                color=line.get_color(), lw=0.8, label=f"{p}, centred over 2048²")
    if baseline:
        a2.plot(list(bmap), list(bmap.values()), "s-", color="k", label=f"baseline ({baseline['checkout']}), 2048²")
    for b in (1e-2, 1e-3, 1e-4):
        a1.axhline(b, color="gray", lw=0.6, ls="--")
    for ax, lab in ((a1, "worst L1 vs exact, one particle (dotted: mixed population)"),
                    (a2, "CPU µs per particle, one thread")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("support h (pixels)")
        ax.set_ylabel(lab, fontsize=8)
        ax.legend(fontsize=7)
    fig.suptitle(f"Raster by support, coarse levels — {info['cpu']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}.png", dpi=110)
    if docs:
        fig.savefig(ROOT / "docs" / "accuracy_by_support.png", dpi=110)
    print(f"wrote {RESULTS / (name + '.md')}, .json, .png" + (" and docs/accuracy_by_support.png"
                                                              if docs else ""))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--by-support", action="store_true",
                    help="the presets' error and cost curves by support (coarse levels)")
    ap.add_argument("--base", default="/tmp/raster-base",
                    help="with --by-support: baseline checkout for its cost curve ('' for none)")
    ap.add_argument("--report-only", action="store_true",
                    help="with --by-support: the tables, plot and docs from the last results")
    args = ap.parse_args(argv)
    if args.by_support and args.report_only:
        return by_support_report(json.loads((RESULTS / "accuracy_by_support.json").read_text()))
    if args.by_support:
        base = Path(args.base) if args.base else None
        if base is not None and not (base / "core" / "build" / "libgaepsi.so").exists():
            base = None
        return by_support(args.quick, base)
    n, side = (50_000, 1024) if args.quick else (200_000, 2048)
    curve = ErrorCurve(SIZES if not args.quick else SIZES[:7], seed=3, threads=2)
    log_supports = log_bench.QUICK if args.quick else log_bench.SUPPORTS
    x, y, h, m, _ = realistic_scene(n, side)
    rows = []
    for family, label, acc in configurations():
        worst = max(max(curve.l1(hp, acc)) for hp in curve.sizes)
        logm = log_measure(acc, supports=log_supports)
        stats = {}
        wall, cpu, _ = timed(lambda: rasterize(x, y, h, m, (side, side), (0, side, 0, side),
                                               accuracy=acc, threads=1, stats=stats))
        rows.append({"family": family, "label": label, "accuracy": vars(acc), "worst_l1": worst,
                     **logm, "cpu_s": cpu, "wall_s": wall,
                     "contributions_per_cpu_s": stats["contributions"] / cpu})
        print(f"{label:28s} worst L1 {worst:.2e}  log10 p99.9 {logm['log_p999']:.3g} (holes "
              f"{logm['holes']}, lit {logm['lit']})  {cpu:.3f} s CPU ({wall:.3f} s wall)  "
              f"{stats['contributions'] / cpu:.3g} contributions per CPU second")
    per_kernel = []                    # each preset and kernel, at the preset's own thresholds
    for kernel in NAMES:
        kcurve = ErrorCurve(curve.sizes, seed=3, threads=2, kernel=kernel)
        for preset in ("fast", "default", "fine"):
            worst = max(max(kcurve.l1(hp, preset)) for hp in kcurve.sizes)
            logm = log_measure(preset, kernel, preset, log_supports)
            _, cpu, _ = timed(lambda: rasterize(x, y, h, m, (side, side), (0, side, 0, side),
                                                accuracy=preset, threads=1, kernel=kernel))
            per_kernel.append({"preset": preset, "kernel": kernel, "worst_l1": worst, **logm,
                               "log_target": log_bench.TARGETS[preset][2], "cpu_s": cpu})
            print(f"{preset:8s} {kernel:10s} worst L1 {worst:.2e}  log10 p99.9 "
                  f"{logm['log_p999']:.3g} (target {log_bench.TARGETS[preset][2]:g}; holes "
                  f"{logm['holes']}, lit {logm['lit']})  {cpu:.3f} s CPU")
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
         "log_supports": log_supports, "log_targets": log_bench.TARGETS, "rows": rows,
         "per_kernel": per_kernel, "exact": exact}, indent=1))
    lines = [f"# Raster accuracy against time\n",
             f"Machine: {info['cpu']}, {info['cores']} cores — {info['note']}.  ",
             f"Error: worst L1 over one particle of support {curve.sizes[0]:g}–{curve.sizes[-1]:g} px "
             f"at random sub-pixel offsets, against the exact preset. Log scale (issue 28; "
             f"bench/log_accuracy_bench.py): one particle of {log_supports[0]:g}–"
             f"{log_supports[-1]:g} px on 256², worst holes (pixels ≤ 0 where exact ≥ t_pos × "
             f"peak) / lit (pixels > t_pos × peak where exact is 0) / log10 p99.9 (of "
             f"|log10(ours/exact)| where exact ≥ t_log × peak), at the default preset's "
             f"thresholds (t_pos 1e-6, t_log 1e-5; target 0.01). Time: one thread, {n} "
             f"particles (log-normal supports, median 3 px) on a {side}² image.\n",
             "| configuration | table_size | rank | large_support | large_points | worst L1 | "
             "holes / lit / log10 p99.9 | CPU s | contributions / CPU s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a = r["accuracy"]
        lines.append(f"| {r['label']} | {a['table_size']} | {a['rank']} | {a['large_support']:g} | "
                     f"{a['large_points']} | {r['worst_l1']:.1e} | {r['holes']} / {r['lit']} / "
                     f"{r['log_p999']:.2g} | {r['cpu_s']:.3f} | "
                     f"{r['contributions_per_cpu_s']:.3g} |")
    lines.append(f"| exact (reference) | – | – | – | – | ~1e-12 | 0 / 0 / 0 | "
                 f"{exact['cpu_s_scaled']:.1f} (scaled from {n // 20}) | "
                 f"{exact['contributions_per_cpu_s']:.3g} |")
    lines += ["", "Per preset and kernel (the log measures at the preset's own thresholds: fast "
              "1e-4 / 1e-3, default 1e-6 / 1e-5, fine 1e-8 / 1e-7; the scene with that kernel):",
              "", "| preset | kernel | worst L1 | holes / lit / log10 p99.9 (target) | CPU s |",
              "|---|---|---|---|---|"]
    for r in per_kernel:
        lines.append(f"| {r['preset']} | {r['kernel']} | {r['worst_l1']:.1e} | {r['holes']} / "
                     f"{r['lit']} / {r['log_p999']:.2g} ({r['log_target']:g}) | "
                     f"{r['cpu_s']:.3f} |")
    (RESULTS / "accuracy_vs_time.md").write_text("\n".join(lines) + "\n")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 5.2))
    markers = {"preset": "*", "rank": "D", "table_size": "o", "large_support": "s",
               "large_points": "^"}
    for family, marker in markers.items():
        sel = [r for r in rows if r["family"] == family]
        for axis, key, low in ((ax, "worst_l1", 0.0), (bx, "log_p999", 1e-4)):
            axis.scatter([r["cpu_s"] for r in sel], [max(r[key], low) for r in sel],
                         marker=marker, s=140 if family == "preset" else 45,
                         label=family.replace("_", " "))
            for r in sel:
                axis.annotate(r["label"], (r["cpu_s"], max(r[key], low)), fontsize=7,
                              xytext=(4, 3), textcoords="offset points")
    colours = {"fast": "tab:blue", "default": "tab:orange", "fine": "tab:green"}
    for preset, colour in colours.items():
        sel = [r for r in per_kernel if r["preset"] == preset]
        bx.scatter([r["cpu_s"] for r in sel], [max(r["log_p999"], 1e-4) for r in sel],
                   marker="x", color=colour, s=30,
                   label=f"{preset}, each kernel (own thresholds)")
        bx.axhline(log_bench.TARGETS[preset][2], color=colour, lw=0.8, ls="--")
    ax.axhline(1e-3, color="gray", lw=0.8, ls="--")
    ax.axhline(1e-2, color="gray", lw=0.8, ls=":")
    for axis in (ax, bx):
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel(f"CPU seconds, one thread ({n} particles, {side}² image)")
        axis.legend(fontsize=7)
    ax.set_ylabel("worst L1 error, one particle, 0.1–100 px")
    bx.set_ylabel(f"worst log10 p99.9, one particle, {log_supports[0]:g}–{log_supports[-1]:g} px "
                  "(dashed: targets)")
    ax.set_title(f"Raster accuracy vs time — {info['cpu']} (shared 2-core box)", fontsize=9)
    bx.set_title("On a log colour scale (issue 28): default's thresholds; x: each preset and "
                 "kernel at its own", fontsize=9)
    fig.tight_layout()
    out = ROOT / "docs" / "accuracy_vs_time.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {RESULTS / 'accuracy_vs_time.md'}, {out}")


if __name__ == "__main__":
    main()
