"""Raster core benchmark (issue 2): error curve, mass conservation, speed, memory, determinism,
and the same particles through swiftsimio's and sarracen's projections where installed.

    .venv/bin/python bench/raster_bench.py [--quick]

Prints every figure and writes bench/results/raster_bench.json. Contributions are the
particle-pixel pairs visited (each particle's clipped pixel footprint); rates per core are
contributions / (seconds x threads), by wall clock and by CPU time of this process (the machine
is a shared 2-core box: wall clock includes time stolen by other work).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from raster_common import RESULTS, SIZES, ErrorCurve, machine, realistic_scene, timed  # noqa: E402

from pipeline import _core  # noqa: E402
from pipeline.raster import PRESETS, rasterize  # noqa: E402

TARGET_L1 = {"fast": 1e-2, "default": 1e-3, "fine": 1e-3}   # fine: no target of its own
TABLE_PRESETS = ("fast", "default", "fine")
ROUNDS = 12           # speed: rounds over all presets (best of each)


def error_curve(sizes):
    curve = ErrorCurve(sizes, threads=2)
    out = {}
    for preset in TABLE_PRESETS:
        rows = []
        for hp in sizes:
            errs = curve.l1(hp, preset)
            mass_err = max(abs(float(curve.render(hp, k, preset).sum()) - 1.0)
                           for k in range(len(errs)))
            rows.append({"support_px": hp, "l1_max": max(errs), "l1_mean": float(np.mean(errs)),
                         "offsets": len(errs), "mass_error": mass_err})
            print(f"  {preset:8s} h = {hp:8.2f} px  L1 max {max(errs):.2e}  mean "
                  f"{np.mean(errs):.2e}  |sum-1| {mass_err:.1e}")
        worst = max(r["l1_max"] for r in rows)
        out[preset] = {"curve": rows, "worst_l1": worst, "target": TARGET_L1[preset],
                       "meets_target": worst <= TARGET_L1[preset]}
        print(f"  {preset}: worst L1 {worst:.2e} (target {TARGET_L1[preset]:.0e})")
    out["exact_mass_error"] = max(abs(float(curve.exact(hp, 0).sum()) - 1.0) for hp in sizes)
    return out


def mass_conservation(big_n):
    lib = _core.lib()
    rng = np.random.default_rng(4)
    n = 100_000
    extent = (0.0, 512.0, 0.0, 384.0)
    x, y = rng.uniform(-20, 532, n), rng.uniform(-20, 404, n)
    h = np.exp(rng.uniform(np.log(0.01), np.log(40.0), n))
    m = np.exp(rng.uniform(np.log(1e-10), np.log(1e10), n))
    frac = np.array([lib.gaepsi_kernel_box((extent[0] - a) / c, (extent[1] - a) / c,
                                           (extent[2] - b) / c, (extent[3] - b) / c)
                     for a, b, c in zip(x, y, h)])
    want = math.fsum(m * frac)
    out = {"wide_range": {"particles": n, "mass_range": [float(m.min()), float(m.max())]}}
    for preset in TABLE_PRESETS + ("exact",):
        sub = slice(None) if preset != "exact" else slice(0, 2000)
        w = want if preset != "exact" else math.fsum(m[sub] * frac[sub])
        mass, _ = rasterize(x[sub], y[sub], h[sub], m[sub], (384, 512), extent, accuracy=preset)
        rel = abs(math.fsum(mass.ravel()) - w) / w
        out["wide_range"][preset] = rel
        print(f"  masses 1e-10..1e10, partly outside: {preset:8s} relative error {rel:.1e}")
    # big_n contributions into one pixel (sub-pixel particles inside pixel (2, 2))
    x32 = (2.5 + rng.uniform(-0.4, 0.4, big_n)).astype(np.float32)
    y32 = (2.5 + rng.uniform(-0.4, 0.4, big_n)).astype(np.float32)
    h32 = rng.uniform(0.01, 0.09, big_n).astype(np.float32)
    m32 = rng.uniform(0.0, 1.0, big_n).astype(np.float32)
    want = math.fsum(m32.astype(np.float64))
    t = time.perf_counter()
    mass, _ = rasterize(x32, y32, h32, m32, (5, 5), (0, 5, 0, 5))
    rel = abs(float(mass[2, 2]) - want) / want
    out["one_pixel"] = {"contributions": big_n, "relative_error": rel,
                        "seconds": time.perf_counter() - t}
    print(f"  {big_n:.1e} contributions into one pixel: relative error {rel:.1e}")
    del x32, y32, h32, m32
    return out


def speed(n, side):
    """Rates on the realistic scene; *_net: CPU time less that of the same call without particles
    (allocating and zeroing the side² image: a cost per frame, not per contribution)."""
    x, y, h, m, _ = realistic_scene(n, side)
    out = {"particles": n, "image": [side, side], "supports": "log-normal, median 3 px, sigma_ln 0.5"}
    none = np.zeros(0)
    empty = {t: timed(lambda: rasterize(none, none, none, none, (side, side), (0, side, 0, side),
                                        threads=t))[1] for t in (1, 2)}
    out["empty_image_cpu_s"] = empty
    print(f"  empty {side}^2 image: {empty[1]:.3f} s CPU (1 thread), {empty[2]:.3f} s (2 threads)")
    # rounds over every preset and both thread counts, best of each: a slow phase of the shared
    # machine then hits all of them alike instead of whichever was running
    best = {}
    for rnd in range(ROUNDS):
        for threads in (1, 2):
            for preset in TABLE_PRESETS + ("exact",):
                if preset == "exact" and rnd:
                    continue
                sub = slice(None) if preset != "exact" else slice(0, max(n // 50, 1000))
                stats = {}
                wall, cpu, _ = timed(lambda: rasterize(x[sub], y[sub], h[sub], m[sub], (side, side),
                                                       (0, side, 0, side), accuracy=preset,
                                                       threads=threads, stats=stats), repeat=1)
                key = f"{preset}/{threads}"
                old = best.get(key)
                best[key] = (min(wall, old[0]) if old else wall, min(cpu, old[1]) if old else cpu,
                             stats["contributions"])
    for preset in TABLE_PRESETS + ("exact",):
        for threads in (1, 2):
            wall, cpu, c = best[f"{preset}/{threads}"]
            rec = {"contributions": c, "wall_s": wall, "cpu_s": cpu,
                   "per_core_wall": c / wall / threads, "per_core_cpu": c / cpu,
                   "per_core_cpu_net": c / max(cpu - empty[threads], 1e-9)}
            out[f"{preset}/{threads}"] = rec
            print(f"  {preset:8s} {threads} thread(s): {c:.3g} contributions in {wall:.3f} s wall "
                  f"({cpu:.3f} s CPU): {rec['per_core_wall']:.3g}/s/core wall, "
                  f"{rec['per_core_cpu']:.3g}/s per CPU second "
                  f"({rec['per_core_cpu_net']:.3g} net of the empty image)")
    out["first_call"] = first_call(n, side)
    stats = {}
    x, y, h, m, fields = realistic_scene(n, side, nfields=2)
    wall, cpu, _ = timed(lambda: rasterize(x, y, h, m, (side, side), (0, side, 0, side),
                                           fields=fields, threads=2, stats=stats))
    out["default/2+2fields"] = {"wall_s": wall, "cpu_s": cpu,
                                "per_core_wall": stats["contributions"] / wall / 2}
    print(f"  default with 2 fields, 2 threads: {wall:.3f} s wall")
    # the same count of particles, larger or smaller: what a contribution costs against what a
    # particle costs (binning, footprint, factors: a fixed part per particle)
    sweep = {}
    for median in (1.0, 2.0, 3.0, 5.0, 8.0):
        x, y, h, m, _ = realistic_scene(n, side, median_h=median)
        stats = {}
        wall, cpu, _ = timed(lambda: rasterize(x, y, h, m, (side, side), (0, side, 0, side),
                                               threads=1, stats=stats))
        c = stats["contributions"]
        sweep[str(median)] = {"contributions": c, "cpu_s": cpu, "per_core_cpu": c / cpu,
                              "per_core_cpu_net": c / max(cpu - empty[1], 1e-9),
                              "ns_per_particle": cpu / n * 1e9}
        print(f"  default, 1 thread, median support {median:g} px: {c / n:.0f} contributions per "
              f"particle, {c / cpu:.3g}/s per CPU second ({c / max(cpu - empty[1], 1e-9):.3g} "
              f"net), {cpu / n * 1e9:.0f} ns per particle")
    out["default_by_median_support"] = sweep
    return out


FIRST_CALL = """
import json, sys, time
sys.path[:0] = {paths!r}
from raster_common import realistic_scene
from pipeline.raster import rasterize
x, y, h, m, _ = realistic_scene({n}, {side})
out = []
for k in range(2):
    st, w, c = {{}}, time.perf_counter(), time.process_time()
    rasterize(x, y, h, m, ({side}, {side}), (0, {side}, 0, {side}), threads=1, stats=st)
    out.append({{"cpu_s": time.process_time() - c, "wall_s": time.perf_counter() - w,
                "contributions": st["contributions"]}})
print(json.dumps(out))
"""


def first_call(n, side):
    """`default`, 1 thread, in a fresh process, as a workflow job renders one frame: the first call
    builds the factored table (~0.07 s) and maps fresh pages for its output and scratch; the
    second call reuses them (what every repeat in speed() measures)."""
    here = Path(__file__).resolve().parent
    code = FIRST_CALL.format(paths=[str(here.parent), str(here)], n=n, side=side)
    runs = [json.loads(subprocess.run([sys.executable, "-c", code], check=True, text=True,
                                      capture_output=True).stdout) for _ in range(3)]
    best = [min((r[k] for r in runs), key=lambda v: v["cpu_s"]) for k in (0, 1)]
    out = {}
    for name, rec in zip(("first", "second"), best):
        rec["per_core_cpu"] = rec["contributions"] / rec["cpu_s"]
        out[name] = rec
        print(f"  default, 1 thread, {name} call in a fresh process (best of 3 processes): "
              f"{rec['cpu_s']:.3f} s CPU, {rec['per_core_cpu']:.3g}/s per CPU second")
    return out


def others(n, side):
    """swiftsimio (fast, subsampled) and sarracen (exact) on the same particles."""
    x, y, h, m, _ = realistic_scene(n, side)
    out = {}
    try:
        import numba
        from swiftsimio.visualisation.projection_backends import backends, backends_parallel
        from swiftsimio.visualisation.projection_backends.kernels import kernel_gamma
    except ImportError as err:
        out["swiftsimio"] = f"not installed ({err})"
    else:
        xs, ys = (x / side).astype(np.float64), (y / side).astype(np.float64)
        hs = (h / side / float(kernel_gamma)).astype(np.float32)   # same support radius
        ms = m.astype(np.float32)
        for name in ("fast", "subsampled"):
            backends[name](xs[:10], ys[:10], ms[:10], hs[:10], 64)          # compile
            backends_parallel[name](xs[:10], ys[:10], ms[:10], hs[:10], 64)
            for threads, fn in ((1, backends[name]), (numba.config.NUMBA_NUM_THREADS,
                                                      backends_parallel[name])):
                wall, cpu, _ = timed(lambda: fn(xs, ys, ms, hs, side), repeat=2)
                out[f"swiftsimio_{name}/{threads}"] = {"wall_s": wall, "cpu_s": cpu}
                print(f"  swiftsimio {name:10s} {threads} thread(s): {wall:.3f} s wall "
                      f"({cpu:.3f} s CPU)")
        # their accuracy on single particles, against their most accurate CPU backend
        # ("subsampled_extreme"; their kernel is Wendland C2, so not against our exact)
        errs = {}
        for name in ("fast", "subsampled"):
            worst = 0.0
            for hp in (0.3, 1.0, 3.0, 10.0, 30.0):
                npx = int(2 * hp) + 8
                rng = np.random.default_rng(2)
                for _ in range(3):
                    px, py = (npx / 2 + rng.random()) / npx, (npx / 2 + rng.random()) / npx
                    args = (np.array([px]), np.array([py]), np.array([1.0], np.float32),
                            np.array([hp / npx / float(kernel_gamma)], np.float32), npx)
                    ref = backends["subsampled_extreme"](*args).astype(np.float64)
                    got = backends[name](*args).astype(np.float64)
                    worst = max(worst, float(np.abs(got - ref).sum() / ref.sum()))
            errs[name] = worst
            print(f"  swiftsimio {name}: worst L1 vs its subsampled_extreme (0.3-30 px) {worst:.2e}")
        out["swiftsimio_l1_vs_subsampled_extreme"] = errs
    try:
        from sarracen.interpolate.cpu_backend import CPUBackend
        from sarracen.kernels import CubicSplineKernel
    except ImportError as err:
        out["sarracen"] = f"not installed ({err})"
    else:
        k = CubicSplineKernel()
        sub = slice(0, max(n // 200, 500))
        # sarracen's M4 cubic spline has support 2h: the same kernel with h_sarracen = h / 2
        args = (x[sub], y[sub], m[sub], h[sub] / 2, k.w, k.get_radius(), side, side, 0.0,
                float(side), 0.0, float(side), True)
        CPUBackend.interpolate_3d_projection(x[:5], y[:5], m[:5], h[:5] / 2, k.w, k.get_radius(),
                                             32, 32, 0.0, 32.0, 0.0, 32.0, True)   # compile
        wall, cpu, img = timed(lambda: CPUBackend.interpolate_3d_projection(*args), repeat=1)
        stats = {}
        ew, ec, (ours, _) = timed(lambda: rasterize(x[sub], y[sub], h[sub], m[sub], (side, side),
                                                    (0, side, 0, side), accuracy="exact",
                                                    stats=stats), repeat=1)
        dw, dc, (dflt, _) = timed(lambda: rasterize(x[sub], y[sub], h[sub], m[sub], (side, side),
                                                    (0, side, 0, side)), repeat=3)
        theirs = np.asarray(img, dtype=np.float64)      # surface density: x pixel area (1)
        diff = float(np.abs(theirs - ours).sum() / ours.sum())
        out["sarracen_exact"] = {"particles": sub.stop, "wall_s": wall, "cpu_s": cpu,
                                 "ours_exact_wall_s": ew, "ours_default_wall_s": dw,
                                 "l1_sarracen_vs_ours_exact": diff,
                                 "l1_default_vs_ours_exact": float(np.abs(dflt - ours).sum()
                                                                   / ours.sum())}
        print(f"  sarracen exact on {sub.stop} particles: {wall:.3f} s wall; ours exact {ew:.3f} s, "
              f"default {dw:.3f} s; L1(sarracen - ours exact) {diff:.2e}")
    return out


def peak_memory(n, side):
    """Peak resident memory of one default render in a fresh process, from the moment the
    particles exist (VmHWM reset through /proc/self/clear_refs), against image + particles."""
    code = f"""
import sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
from raster_common import realistic_scene
from pipeline.raster import rasterize
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1]) * 1024
x, y, h, m, _ = realistic_scene({n}, {side})
open("/proc/self/clear_refs", "w").write("5")
base = status("VmRSS")
mass, _ = rasterize(x, y, h, m, ({side}, {side}), (0, {side}, 0, {side}), threads=2)
print(base, status("VmHWM"))
"""
    base, peak = (int(v) for v in subprocess.check_output([sys.executable, "-c", code],
                                                          text=True).split())
    image, particles = side * side * 8, n * 4 * 8
    out = {"peak_rss_bytes": peak, "rss_before_bytes": base, "image_bytes": image,
           "particle_bytes": particles, "growth_bytes": peak - base,
           "growth_over_image_plus_particles": (peak - base) / (image + particles)}
    print(f"  peak RSS growth {(peak - base) / 2**20:.0f} MiB for a {image / 2**20:.0f} MiB image + "
          f"{particles / 2**20:.0f} MiB of particles (ratio "
          f"{out['growth_over_image_plus_particles']:.2f})")
    return out


def determinism(n, side):
    x, y, h, m, fields = realistic_scene(n, side, median_h=4.0, sigma_ln=1.0, nfields=1)
    out = {}
    for preset in TABLE_PRESETS:
        ref, rm = rasterize(x, y, h, m, (side, side), (0, side, 0, side), fields, preset, threads=1)
        same = True
        for threads in (2, 3, 8):
            mass, means = rasterize(x, y, h, m, (side, side), (0, side, 0, side), fields, preset,
                                    threads=threads)
            same &= np.array_equal(mass, ref) and np.array_equal(means["F0"], rm["F0"], equal_nan=True)
        cuts = [0, 1, side // 3, side // 3 + 7, side - 5, side]
        parts = [rasterize(x, y, h, m, (side, side), (0, side, 0, side), fields, preset, threads=2,
                           rows=(a, b))[0] for a, b in zip(cuts[:-1], cuts[1:])]
        same_w = np.array_equal(np.concatenate(parts), ref)
        out[preset] = {"threads_1_2_3_8": bool(same), "row_windows": bool(same_w)}
        print(f"  {preset}: bit-identical for 1/2/3/8 threads: {same}; for row windows {cuts}: {same_w}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--sections", default="error,mass,speed,memory,determinism",
                    help="comma-separated subset; results merge into the existing JSON")
    args = ap.parse_args(argv)
    q, sections = args.quick, set(args.sections.split(","))
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / ("raster_bench_quick.json" if q else "raster_bench.json")
    res = json.loads(path.read_text()) if path.exists() else {}
    res.update({"machine": machine(), "presets": {k: vars(v) for k, v in PRESETS.items()}})
    print("machine:", res["machine"])
    if "error" in sections:
        print("error curve (one particle, random sub-pixel offsets, vs exact):")
        res["error"] = error_curve([s for s in SIZES if not q or s <= 100])
    if "mass" in sections:
        print("mass conservation:")
        res["mass"] = mass_conservation(10**6 if q else 10**8)
    n, side = (200_000, 2048) if q else (1_000_000, 4096)
    if "speed" in sections:
        print(f"speed ({n} particles, {side}^2):")
        res["speed"] = speed(n, side)
        print("other codes on the same particles:")
        res["others"] = others(n, side)
        res["ratios"] = ratios(res)
    if "memory" in sections:
        print("memory:")
        res["memory"] = peak_memory(n, side)
    if "determinism" in sections:
        print("determinism:")
        res["determinism"] = determinism(100_000 if q else 300_000, 1024)
    path.write_text(json.dumps(res, indent=1, default=float))
    md = path.with_suffix(".md")
    md.write_text(summary(res))
    print(f"wrote {path} and {md}")


def summary(res) -> str:
    """The headline figures of the results (whatever sections they hold) as markdown."""
    lines = ["# Raster benchmark (bench/raster_bench.py)", "",
             f"Machine: {res['machine']['cpu']}, {res['machine']['cores']} cores — "
             f"{res['machine']['note']}.", ""]
    err, sp = res.get("error", {}), res.get("speed", {})
    if sp:
        empty = {str(k): v for k, v in sp.get("empty_image_cpu_s", {}).items()}
        lines += [f"Realistic scene: {sp['particles']} particles on {sp['image'][0]}² "
                  f"({sp['supports']}); contributions / CPU s per core, best of {ROUNDS} rounds "
                  f"over all presets; net = less the CPU time of the same call without particles "
                  f"(zeroing the image, its pages reused: {empty.get('1', float('nan')):.3f} s "
                  f"CPU).", "",
                  "| preset | worst L1 (target) | 1 thread | 1 thread, net | 2 threads | "
                  "2 threads, net |", "|---|---|---|---|---|---|"]
        for preset in TABLE_PRESETS + ("exact",):
            e = err.get(preset, {})
            l1 = f"{e['worst_l1']:.1e} (≤ {e['target']:.0e})" if e else "~1e-11 (reference)"
            cells = []
            for t in (1, 2):
                r = sp.get(f"{preset}/{t}", {})
                cells += [f"{r.get('per_core_cpu', float('nan')):.3g}",
                          f"{r.get('per_core_cpu_net', float('nan')):.3g}"]
            lines.append(f"| `{preset}` | {l1} | " + " | ".join(cells) + " |")
        lines.append("")
        fc = sp.get("first_call")
        if fc:
            lines += [f"`default`, 1 thread, in a fresh process (a workflow job's one frame): "
                      f"first call {fc['first']['cpu_s']:.3f} s CPU "
                      f"({fc['first']['per_core_cpu']:.3g}/s, with the table's construction and "
                      f"fresh pages), second call {fc['second']['cpu_s']:.3f} s "
                      f"({fc['second']['per_core_cpu']:.3g}/s).", ""]
        sweep = sp.get("default_by_median_support")
        if sweep:
            lines += ["`default`, 1 thread, the same particles scaled to other median supports: " +
                      "; ".join(f"{k} px: {v['per_core_cpu']:.3g} ({v['per_core_cpu_net']:.3g} net, "
                                f"{v['ns_per_particle']:.0f} ns per particle)"
                                for k, v in sweep.items()) + ".", ""]
    if "mass" in res:
        wr = res["mass"]["wide_range"]
        lines.append("Mass (masses 1e-10…1e10, partly outside): relative error " + ", ".join(
            f"{k} {wr[k]:.1e}" for k in TABLE_PRESETS + ("exact",) if k in wr) +
            f"; {res['mass']['one_pixel']['contributions']:.0e} contributions into one pixel: "
            f"{res['mass']['one_pixel']['relative_error']:.1e}.")
    if "determinism" in res:
        lines.append("Bit-identical output: " + "; ".join(
            f"{k}: 1/2/3/8 threads {v['threads_1_2_3_8']}, row windows {v['row_windows']}"
            for k, v in res["determinism"].items()) + ".")
    return "\n".join(lines) + "\n"


def ratios(res):
    out = {}
    sw = res["others"].get("swiftsimio_fast/1")
    if isinstance(sw, dict):
        for name in ("fast", "subsampled"):
            for t in ("1", str(max(int(k.split("/")[1]) for k in res["others"]
                                   if k.startswith("swiftsimio_fast/")))):
                theirs = res["others"][f"swiftsimio_{name}/{t}"]
                ours = res["speed"][f"default/{min(int(t), 2)}"]
                out[f"swiftsimio_{name}_over_default_{t}thread_wall"] = theirs["wall_s"] / ours["wall_s"]
                out[f"swiftsimio_{name}_over_default_{t}thread_cpu"] = theirs["cpu_s"] / ours["cpu_s"]
    s = res["others"].get("sarracen_exact")
    if isinstance(s, dict):
        out["sarracen_exact_over_ours_exact_wall"] = s["wall_s"] / s["ours_exact_wall_s"]
        out["sarracen_exact_over_ours_default_wall"] = s["wall_s"] / s["ours_default_wall_s"]
    for k, v in out.items():
        print(f"  ratio {k}: {v:.2f}")
    return out


if __name__ == "__main__":
    main()
