"""Accuracy as the eye sees it (issue 28): one particle's map on a log colour scale, per preset and
kernel, against the exact preset.

    .venv/bin/python bench/log_accuracy_bench.py [--quick] [--kernels cubic,...] [--no-write]

One particle of support h = 0.01 .. 1000 px on a 256² plane of unit pixels, at random sub-pixel
offsets (two per support; one for h >= 150). Up to h = 120 the particle sits at the plane's centre;
above, its centre lies below the plane so that its rim crosses the plane (the plane holds radii
h - 200 .. h + 60 along its column), where the holes and rims of large kernels are. Measures per
map, with "peak" the exact map's largest pixel and thresholds per preset (the issue's targets):

  * holes: pixels <= 0 where exact >= t_pos x peak;
  * lit: pixels > t_pos x peak where exact is 0 (the pixel misses the support);
  * log p99.9: the 99.9th percentile of |log10(ours / exact)| over the pixels where exact >=
    t_log x peak (a zero pixel there counts as infinite);

      preset   t_pos   t_log   log target
      fast     1e-4    1e-3    0.05
      default  1e-6    1e-5    0.01
      fine     1e-8    1e-7    0.002

  and the issue's table columns: zero pixels inside r < h - 2, lit pixels beyond r > h + 1.5 (r:
  pixel centre's distance from the particle, pixels), the largest lit pixel beyond, of the peak.

Exact maps are cached in $GAEPSI_BENCH_CACHE (default /tmp/gaepsi_log_accuracy_cache). Writes
bench/results/log_accuracy.json and .md and, from a full run, the tables of docs/accuracy.md
between its "log_accuracy" markers.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from pipeline.kernel import NAMES  # noqa: E402
from raster_common import machine, write_doc_section  # noqa: E402
from pipeline.raster import rasterize  # noqa: E402

RESULTS = ROOT / "bench" / "results"
N = 256
SUPPORTS = [0.01, 0.03, 0.1, 0.3, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 11.9, 12.1, 16.5, 20.0,
            23.9, 24.1, 31.9, 32.5, 40.0, 47.9, 48.1, 64.5, 90.0, 120.0, 150.0, 300.0, 600.0,
            1000.0]
QUICK = [0.3, 3.0, 12.1, 16.5, 40.0, 90.0, 150.0, 600.0]
TARGETS = {"fast": (1e-4, 1e-3, 0.05), "default": (1e-6, 1e-5, 0.01),
           "fine": (1e-8, 1e-7, 0.002)}
CACHE = Path(os.environ.get("GAEPSI_BENCH_CACHE", "/tmp/gaepsi_log_accuracy_cache"))


def placements(h: float, seed: int = 7):
    """Particle centres (pixels) for support h: sub-pixel offsets, the rim in the plane."""
    rng = np.random.default_rng(int(h * 1000) + seed)
    k = 1 if h >= 150 else 2
    out = []
    for _ in range(k):
        fx, fy = rng.random(), rng.random()
        if h <= 120:
            out.append((N / 2 + fx, N / 2 + fy))
        else:
            out.append((N / 2 + fx, N - 60 - h + fy))
    return out


def render(x, y, h, accuracy, kernel):
    mass, _ = rasterize([x], [y], [h], [1.0], (N, N), (0.0, N, 0.0, N), accuracy=accuracy,
                        threads=1, kernel=kernel)
    return mass


def exact_map(x, y, h, kernel):
    CACHE.mkdir(parents=True, exist_ok=True)
    f = CACHE / f"{kernel}_{x!r}_{y!r}_{h!r}_{N}.npy"
    if f.exists():
        return np.load(f)
    m = render(x, y, h, "exact", kernel)
    tmp = f.with_suffix(f".{os.getpid()}.tmp.npy")
    np.save(tmp, m)
    tmp.replace(f)
    return m


def measures(ours, ref, x, y, h, preset):
    """The measures of one map (see the module docstring)."""
    t_pos, t_log, _ = TARGETS[preset]
    peak = float(ref.max())
    jj, ii = np.mgrid[0:N, 0:N]
    r = np.hypot(ii + 0.5 - x, jj + 0.5 - y)
    holes = int(np.count_nonzero((ours <= 0) & (ref >= t_pos * peak)))
    lit = int(np.count_nonzero((ours > t_pos * peak) & (ref == 0)))
    sel = ref >= t_log * peak
    with np.errstate(divide="ignore", invalid="ignore"):
        lg = np.abs(np.log10(np.where(ours[sel] > 0, ours[sel], 0) / ref[sel]))
    lg = np.where(np.isfinite(lg), lg, np.inf)
    p999 = float(np.quantile(lg, 0.999, method="higher")) if lg.size else 0.0
    beyond = r > h + 1.5
    return {"holes": holes, "lit": lit, "log_p999": p999,
            "zero_inside": int(np.count_nonzero((ours <= 0) & (r < h - 2))),
            "lit_beyond": int(np.count_nonzero((ours > 0) & beyond)),
            "max_beyond": float(ours[beyond].max() / peak) if beyond.any() else 0.0,
            "l1": float(np.abs(ours - ref).sum() / ref.sum())}


def single_particle(kernels, supports, presets=("fast", "default", "fine")):
    rows = []
    for kernel in kernels:
        for h in supports:
            for (x, y) in placements(h):
                ref = exact_map(x, y, h, kernel)
                for preset in presets:
                    t = time.process_time()
                    ours = render(x, y, h, preset, kernel)
                    cpu = time.process_time() - t
                    row = {"kernel": kernel, "h": h, "x": x, "y": y, "preset": preset,
                           "cpu_s": cpu, **measures(ours, ref, x, y, h, preset)}
                    rows.append(row)
    return rows


def fmt(v):
    return f"{v:.2g}" if isinstance(v, float) else str(v)


def summary(rows):
    """Per preset and kernel: the worst of each measure over supports and offsets."""
    out = {}
    for r in rows:
        key = (r["preset"], r["kernel"])
        s = out.setdefault(key, {"holes": 0, "lit": 0, "log_p999": 0.0, "l1": 0.0,
                                 "worst_log_h": None, "cases": 0, "failing": 0})
        t_pos, t_log, tol = TARGETS[r["preset"]]
        s["cases"] += 1
        s["holes"] = max(s["holes"], r["holes"])
        s["lit"] = max(s["lit"], r["lit"])
        s["l1"] = max(s["l1"], r["l1"])
        if r["log_p999"] >= s["log_p999"]:
            s["log_p999"], s["worst_log_h"] = r["log_p999"], r["h"]
        s["failing"] += int(r["holes"] > 0 or r["lit"] > 0 or r["log_p999"] > tol)
    return out


def tables(rows, summ):
    out = ["The issue's table (cubic, support h px; one line per offset):", "",
           "| preset | h | zero pixels inside r < h - 2 | lit pixels beyond r > h + 1.5 | "
           "largest lit pixel beyond (of the peak) |", "|---|---|---|---|---|"]
    for r in rows:
        if r["kernel"] == "cubic" and r["h"] in (40.0, 90.0, 150.0):
            out.append(f"| {r['preset']} | {r['h']:g} | {r['zero_inside']} | {r['lit_beyond']} | "
                       f"{r['max_beyond']:.2g} |")
    out += ["", "Targets per preset and kernel (worst over the supports and offsets; holes: pixels "
            "<= 0 where exact >= t_pos x peak; lit: pixels > t_pos x peak where exact is 0; log: "
            "the 99.9th percentile of |log10(ours / exact)| where exact >= t_log x peak):", "",
            "| preset | kernel | holes (target 0) | lit outside (target 0) | log10 p99.9 "
            "(target) | at h | worst L1 | cases failing |", "|---|---|---|---|---|---|---|---|"]
    for (preset, kernel), s in summ.items():
        tol = TARGETS[preset][2]
        out.append(f"| {preset} | {kernel} | {s['holes']} | {s['lit']} | {s['log_p999']:.3g} "
                   f"({tol:g}) | {s['worst_log_h']:g} | {s['l1']:.2g} | {s['failing']} of "
                   f"{s['cases']} |")
    by_h = {}
    for r in rows:
        if r["kernel"] == "cubic" and r["preset"] == "default":
            by_h[r["h"]] = max(by_h.get(r["h"], 0.0), r["log_p999"])
    out += ["", "default, cubic: log10 p99.9 by support (worst offset): " + ", ".join(
        f"{h:g} px {v:.2g}" for h, v in by_h.items())]
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer supports")
    ap.add_argument("--kernels", default=",".join(NAMES))
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--tag", default="", help="write log_accuracy_TAG.{json,md}, not docs/ "
                    "(e.g. another build through GAEPSI_CORE_LIB)")
    a = ap.parse_args(argv)
    kernels = [k for k in a.kernels.split(",") if k]
    supports = QUICK if a.quick else SUPPORTS
    t0 = time.time()
    rows = single_particle(kernels, supports)
    summ = summary(rows)
    text = tables(rows, summ)
    lib = os.environ.get("GAEPSI_CORE_LIB", "core/build/libgaepsi.so")
    stamp = (f"{len(rows)} maps in {time.time() - t0:.0f} s; one thread; {machine()['cpu']}, "
             f"load {' '.join(f'{v:.1f}' for v in os.getloadavg())}; library {lib}")
    print(text + "\n\n" + stamp)
    if not a.no_write:
        RESULTS.mkdir(exist_ok=True)
        doc = {"machine_load": os.getloadavg(), "targets": TARGETS, "supports": supports,
               "single": rows,
               "summary": [{"preset": p, "kernel": k, **s} for (p, k), s in summ.items()]}
        name = "log_accuracy" + (f"_{a.tag}" if a.tag else "")
        tmp = RESULTS / f"{name}.json.tmp"
        tmp.write_text(json.dumps(doc, indent=1))
        tmp.replace(RESULTS / f"{name}.json")
        md = RESULTS / f"{name}.md.tmp"
        md.write_text("# One particle on a log scale (bench/log_accuracy_bench.py)\n\n" + text
                      + "\n\n" + stamp + "\n")
        md.replace(RESULTS / f"{name}.md")
        if not a.quick and not a.tag and kernels == list(NAMES):
            write_doc_section(ROOT / "docs" / "accuracy.md", "log_accuracy",
                              text + "\n\n" + stamp + " (bench/results/log_accuracy.md)")
    return rows


if __name__ == "__main__":
    main()
