"""Throughput of the per-pixel stages: first the C core's steps (colour mapping simple and
intensity, Porter–Duff over, points, circles, dithered quantisation) at 1 and 2 threads and the
numpy transcription of the colour map, then the stage commands themselves on one frame, each in
its own process as the workflow runs them: limits, colormap, composite, pyramid — pixels per CPU
second (user + system of the process) and peak RSS, against the targets of docs/stages.md
(>= 3e7 px per CPU second; peak RSS <= 16 B per frame pixel + 1 GiB).

    .venv/bin/python bench/scene_bench.py [--size 2048] [--stars 1000000] [--repeat 3]
        [--frame 1536x2744] [--threads 2]      # --frame 16384x9175: the 150 Mpx frame of E5 tests
        [--baseline DIR]      # another checkout (core built): its stage commands in the same run

The frame's maps are a smooth log-normal density field written as the raster stage writes them
(pipeline.formats.maps.write_maps), so the raster itself is not timed. Ratios within one run; the
machine may be shared, so figures are noisy. Prints tables; writes bench/results/scene_bench.json
(the stage figures under "stages", keyed by the frame shape).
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

from pipeline import scene  # noqa: E402
from pipeline.colormap import shade, table  # noqa: E402
from pipeline.limits import compute_limits  # noqa: E402
from pipeline.composite import draw_points, over  # noqa: E402


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def numpy_shade(lay, mass, lim):
    tab = table(lay.colormap).astype(np.float64)
    with np.errstate(all="ignore"):
        t = np.clip(np.log10(mass / lim["vmin"]) / np.log10(lim["vmax"] / lim["vmin"]), 0, 1)
        x = np.nan_to_num(t) * (len(tab) - 1)
        k = np.minimum(x.astype(np.int64), len(tab) - 2)
        f = (x - k)[..., None]
        return ((1 - f) * tab[k] + f * tab[k + 1]).astype(np.float32)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=2048)
    parser.add_argument("--stars", type=int, default=1_000_000)
    parser.add_argument("--circles", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frame", default="1536x2744", help="NYxNX of the stage-command run "
                        "(16384x9175: the 150 Mpx frame); 0 skips it")
    parser.add_argument("--threads", type=int, default=2, help="threads of the stage commands")
    parser.add_argument("--keep", default=None, help="folder to keep the stage files in")
    parser.add_argument("--baseline", default=None, help="another checkout of the project (its "
                        "core built) whose stage commands run in the same run, each right before "
                        "ours on the same maps: the before/after figures of a change")
    parser.add_argument("--baseline-name", default="", help="what the baseline is (e.g. its "
                        "commit; `git archive COMMIT | tar -x -C DIR && make -C DIR/core`)")
    args = parser.parse_args(argv)
    n = args.size
    rng = np.random.default_rng(0)
    mass = rng.lognormal(-6, 2, (n, n))
    s = scene.from_dict({"name": "b", "layers": [
        {"name": "simple", "kind": "sph", "species": "gas"},
        {"name": "intensity", "kind": "sph", "species": "gas", "mode": "intensity",
         "intensity": {"a": 0.1, "b": 0.9, "gamma": 0.8}},
        {"name": "stars", "kind": "points", "species": "stars", "size": 1.5, "opacity": 0.7},
        {"name": "bh", "kind": "circles", "species": "bh"}]})
    simple, intensity, stars, bh = s.layers
    lim = compute_limits(simple, mass, {})
    sx, sy = rng.uniform(0, n, args.stars), rng.uniform(0, n, args.stars)
    bx, by = rng.uniform(0, n, args.circles), rng.uniform(0, n, args.circles)
    bm = rng.lognormal(-4, 1.5, args.circles)
    rgba = shade(simple, mass, {}, lim, 1.0, 1.0)
    rgb = np.zeros((n, n, 3), np.float32)
    mpix = n * n / 1e6
    results = {"size": [n, n], "stars": args.stars, "circles": args.circles,
               "cpus": len(os.sched_getaffinity(0)), "note": "shared machine; best of "
               f"{args.repeat}", "timings_s": {}}
    rows = []
    for threads in (1, 2):
        t = {
            "shade_simple": best(lambda: shade(simple, mass, {}, lim, 1.0, 1.0, threads=threads), args.repeat),
            "shade_intensity": best(lambda: shade(intensity, mass, {}, lim, 1.0, 1.0, threads=threads), args.repeat),
            "over": best(lambda: over(rgb, rgba, threads=threads), args.repeat),
            "points": best(lambda: draw_points(rgb, stars, sx, sy, None, (0, n, 0, n), (n, n),
                                               threads=threads), args.repeat),
            "circles": best(lambda: draw_points(rgb, bh, bx, by, bm, (0, n, 0, n), (n, n),
                                                threads=threads), args.repeat),
        }
        results["timings_s"][f"threads={threads}"] = t
        rows.append((threads, t))
    t_np = best(lambda: numpy_shade(simple, mass, lim), args.repeat)
    results["timings_s"]["numpy_shade_simple"] = t_np
    one, two = rows[0][1], rows[1][1]
    results["derived"] = {
        "shade_simple_mpix_per_s_1t": mpix / one["shade_simple"],
        "shade_intensity_mpix_per_s_1t": mpix / one["shade_intensity"],
        "over_mpix_per_s_1t": mpix / one["over"],
        "points_mstars_per_s_1t": args.stars / 1e6 / one["points"],
        "speedup_2t": {k: one[k] / two[k] for k in one},
        "numpy_over_core_shade_1t": t_np / one["shade_simple"],
    }
    print(f"{n}x{n} frame, {args.stars} stars, {args.circles} circles ({results['note']})")
    print(f"{'step':18s} {'1 thread':>10s} {'2 threads':>10s}")
    for k in one:
        print(f"{k:18s} {one[k]:10.4f} {two[k]:10.4f} s")
    print(f"numpy colour map   {t_np:10.4f} s  ({results['derived']['numpy_over_core_shade_1t']:.1f}x the core at 1 thread)")
    from pipeline.quantize import quantize
    frame = np.clip(rgb + rng.random((n, n, 3), dtype=np.float32) * 0.1, 0, 1)
    t_q = {th: best(lambda: quantize(frame, 8, threads=th), args.repeat) for th in (1, 2)}
    results["timings_s"]["quantize8_dithered"] = t_q
    print(f"quantize8 dithered {t_q[1]:10.4f} {t_q[2]:10.4f} s")
    out = ROOT / "bench" / "results" / "scene_bench.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        results["stages"] = json.loads(out.read_text()).get("stages", {})
    if args.frame != "0":
        results.setdefault("stages", {})[args.frame] = stages(args)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


def smooth_field(ny: int, nx: int, seed: int = 0) -> np.ndarray:
    """A smooth log-normal 'density' (float32): log-space noise on a coarse grid, interpolated
    bilinearly, stripe by stripe (a few bytes per pixel), plus empty (zero) voids."""
    rng = np.random.default_rng(seed)
    cy, cx = max(2, ny // 64), max(2, nx // 64)
    coarse = rng.normal(0.0, 1.5, (cy + 1, cx + 1))
    out = np.empty((ny, nx), np.float32)
    xs = np.linspace(0, cx, nx, endpoint=False)
    i0 = xs.astype(int)
    fx = (xs - i0)[None, :]
    for j0 in range(0, ny, 1024):
        ys = np.linspace(0, cy, ny, endpoint=False)[j0:j0 + 1024]
        k0 = ys.astype(int)
        fy = (ys - k0)[:, None]
        a, b = coarse[k0][:, i0], coarse[k0][:, i0 + 1]
        c, d = coarse[k0 + 1][:, i0], coarse[k0 + 1][:, i0 + 1]
        g = (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)
        v = np.exp(g - 6.0)
        v[g < -2.5] = 0.0
        out[j0:j0 + 1024] = v
    return out


# A small launcher process runs each command and reports its rusage: a child's peak RSS counts
# the pages of the process it was forked from, so the bench (hundreds of MB) must not fork it.
_LAUNCH = """import json, os, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.Popen(sys.argv[1:], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
text = p.stdout.read().decode()
_, status, u = os.wait4(p.pid, 0)
print(json.dumps({"rc": os.waitstatus_to_exitcode(status), "text": text[-4000:],
                  "wall_s": time.perf_counter() - t0, "cpu_s": u.ru_utime + u.ru_stime,
                  "peak_rss_mib": u.ru_maxrss / 1024.0}))
"""


def _child(cmd, env=None, cwd=None) -> dict:
    """Run one stage command in its own process: its wall and CPU seconds and peak RSS."""
    import subprocess
    done = subprocess.run([sys.executable, "-c", _LAUNCH, *cmd], capture_output=True, text=True,
                          check=True, env=env, cwd=cwd)
    r = json.loads(done.stdout)
    if r.pop("rc"):
        raise SystemExit(f"{' '.join(map(str, cmd))} failed:\n{r['text']}")
    r.pop("text")
    return r


def stages(args) -> dict:
    """The stage commands on one frame of the e5 scene (reference limits, as the workflow runs
    it): limits (on this frame), colormap, composite, pyramid."""
    import shutil
    import tempfile
    from pipeline.formats.maps import channel, write_maps
    ny, nx = (int(v) for v in args.frame.lower().split("x"))
    px = ny * nx
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="scene-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        maps = work / "f.maps.exr"
        t0 = time.perf_counter()
        write_maps(maps, {channel(0): smooth_field(ny, nx)},
                   attributes={"extent": json.dumps([0.0, float(nx), 0.0, float(ny)]),
                               "sides": json.dumps([float(nx), float(ny), 100.0])})
        print(f"\n{nx}x{ny} frame ({px / 1e6:.0f} Mpx), maps written in "
              f"{time.perf_counter() - t0:.1f} s; stage commands, {args.threads} threads each")
        py = [sys.executable, "-m", "pipeline"]
        th = ["--threads", str(args.threads)]

        def commands(f):
            return {
                "limits": py + ["limits", maps, "--scene", "e5", "--out", work / "limits.json"],
                "colormap": py + ["colormap", maps, "--scene", "e5", "--limits",
                                  work / "limits.json", *th, "--out", work / f"{f}.layers"],
                "composite": py + ["composite", work / f"{f}.layers", "--scene", "e5", *th,
                                   "--out", work / f"{f}.png"],
                "pyramid": py + ["pyramid", work / f"{f}.png", "--out", work / f"{f}.dzi", *th],
            }
        runs, base_runs = commands("f"), commands("b")
        base_env = None
        if args.baseline:
            import os
            base_env = dict(os.environ, PYTHONPATH=str(Path(args.baseline).resolve()))
        out = {"shape": [ny, nx], "threads": args.threads, "pixels": px,
               "rss_target_mib": (16 * px + (1 << 30)) / 2**20, "rate_target": 3e7}
        print(f"{'stage':10s} {'wall s':>8s} {'CPU s':>8s} {'px/CPU s':>10s} {'peak RSS':>9s}"
              f" {'B/px':>6s}" + ("   baseline px/CPU s, peak RSS; ratio" if base_env else ""))
        for name, cmd in runs.items():
            line = ""
            if base_env is not None and name != "limits":
                b = _child([str(c) for c in base_runs[name]], env=base_env, cwd=args.baseline)
                b["px_per_cpu_s"] = px / b["cpu_s"]
                out.setdefault("baseline", {"checkout": str(args.baseline)})[name] = b
            r = _child([str(c) for c in cmd])
            r["px_per_cpu_s"] = px / r["cpu_s"]
            r["rss_bytes_per_px"] = r["peak_rss_mib"] * 2**20 / px
            r["meets_rate_target"] = r["px_per_cpu_s"] >= out["rate_target"]
            out[name] = r
            if base_env is not None and name != "limits":
                r["speedup_over_baseline"] = b["cpu_s"] / r["cpu_s"]
                line = (f"   {b['px_per_cpu_s']:10.3g} {b['peak_rss_mib']:7.0f} M;"
                        f" {r['speedup_over_baseline']:.2f}x")
            print(f"{name:10s} {r['wall_s']:8.2f} {r['cpu_s']:8.2f} {r['px_per_cpu_s']:10.3g} "
                  f"{r['peak_rss_mib']:7.0f} M {r['rss_bytes_per_px']:6.2f}" + line, flush=True)
        if base_env is not None:        # the baseline uses the limits file this run made
            out["baseline"]["bytes_per_px"] = {"frame": (work / "b.png").stat().st_size / px}
            out["baseline"]["name"] = args.baseline_name
        sizes = {"maps": maps.stat().st_size,
                 "layers": sum(f.stat().st_size for f in (work / "f.layers").iterdir()),
                 "frame": (work / "f.png").stat().st_size}
        out["bytes_per_px"] = {k: v / px for k, v in sizes.items()}
        print("files, bytes per frame pixel: " + ", ".join(f"{k} {v / px:.2f}"
                                                            for k, v in sizes.items()))
        return out
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
