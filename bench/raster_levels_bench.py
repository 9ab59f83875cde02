"""The raster's coarse levels (issue 13): cost by support, the large-kernel frames, swiftsimio,
and the accuracy promises, against a baseline core built beside this one.

    .venv/bin/python bench/raster_levels_bench.py [--base DIR] [--quick]

--base: a checkout of the raster before the coarse levels with its core built, e.g.
    git worktree add /tmp/raster-base 95f73c5 && make -C /tmp/raster-base/core
Each case runs in a child process per library, alternating ours / base, best of the rounds;
times are CPU seconds of one thread (the machine is shared). Cases:
  * cost per particle by median support (log-normal, sigma_ln 0.5, 2048^2): the marginal cost
    (T(2n) - T(n)) / n (ours with 5x the baseline's n at >= 30 px, where the levels' fixed cost
    would otherwise hide it), and the ratio 100 px / 3 px;
  * real-data-like: 32768 particles, median support 100 px (sigma_ln 0.3), 2048^2;
  * c ~ 400 frame, scaled: the e5 frame (16384 x 9175, a 96^3 z = 0 snapshot) has c ~ 400
    contributions per pixel; here 1/16 of its pixels (4096 x 2294) and of its particles (55296)
    with supports in pixels log-normal (sigma_ln 0.5) of the same c, so that per-particle and
    per-pixel work are those of the frame (the ratio carries over; the frame itself takes
    16x longer);
  * swiftsimio `fast` (centre sampling; pip install -e '.[bench]') at median 12 and 100 px,
    alternating, best of 5 rounds;
  * worst L1 against exact pixel integrals, one particle 0.01..1000 px and a mixed population.
Writes bench/results/raster_levels.json and prints every figure.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"

WORKER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from pipeline.raster import rasterize
spec = json.loads(sys.argv[2])
rng = np.random.default_rng(spec["seed"])
n, ny, nx = spec["n"], spec["ny"], spec["nx"]
x, y = rng.uniform(0, nx, n), rng.uniform(0, ny, n)
h = spec["median"] * np.exp(rng.normal(0, spec["sigma"], n))
m = rng.uniform(0.5, 2.0, n)
fields = {"T": rng.uniform(1e3, 1e7, n)} if spec.get("fields") else None
rasterize(x[:10], y[:10], h[:10], m[:10], (ny, nx), (0, nx, 0, ny), threads=1)   # the table
out = {}
for k in spec["counts"]:
    best = 1e30
    for _ in range(spec["repeat"]):
        st = {}
        t = time.process_time()
        rasterize(x[:k], y[:k], h[:k], m[:k], (ny, nx), (0, nx, 0, ny),
                  fields=None if fields is None else {"T": fields["T"][:k]}, threads=1, stats=st)
        best = min(best, time.process_time() - t)
    out[str(k)] = {"cpu_s": best, "contributions": st["contributions"]}
print(json.dumps(out))
"""


def run(root: Path, spec: dict) -> dict:
    res = subprocess.run([sys.executable, "-c", WORKER, str(root), json.dumps(spec)],
                         capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def both(base: Path | None, spec: dict, rounds: int = 2, ours_spec: dict | None = None) -> dict:
    """{ours: {...}, base: {...}} alternating, the best CPU time per count (ours_spec: ours' own
    counts and repeats where they differ from the baseline's)."""
    out = {"ours": None, "base": None}
    for _ in range(rounds):
        for name, root in (("ours", ROOT), ("base", base)):
            if root is None:
                continue
            r = run(root, ours_spec if name == "ours" and ours_spec else spec)
            if out[name] is None:
                out[name] = r
            else:
                for k, v in r.items():
                    if v["cpu_s"] < out[name][k]["cpu_s"]:
                        out[name][k] = v
    return out


def cost_by_support(base, quick):
    side = 2048
    res = {}
    for median, n in ((0.5, 200_000), (3.0, 100_000), (12.0, 20_000), (30.0, 8000),
                      (100.0, 4000), (300.0, 1000)):
        if quick:
            n //= 4
        spec = {"seed": 1, "n": 2 * n, "ny": side, "nx": side, "median": median, "sigma": 0.5,
                "counts": [n, 2 * n], "repeat": 2}
        # ours: enough particles that the marginal work (>= 20 ms) stands above the fixed cost
        # of the levels and the noise; the baseline's cost per particle is large enough at n
        k = 5 if median >= 30 else 1
        mine = {**spec, "n": 2 * k * n, "counts": [k * n, 2 * k * n], "repeat": 3}
        big_base = base if median <= 30 or not quick else None
        r = both(big_base, spec, rounds=1 if median >= 100 else 2, ours_spec=mine)
        row = {}
        for name, t in r.items():
            if t is None:
                continue
            c = sorted(t, key=int)
            n0, n1 = int(c[0]), int(c[1])
            marg = (t[c[1]]["cpu_s"] - t[c[0]]["cpu_s"]) / (n1 - n0)
            row[name] = {"marginal_us_per_particle": marg * 1e6,
                         "mean_us_per_particle": t[c[1]]["cpu_s"] / n1 * 1e6,
                         "particles": n1, "cpu_s": t[c[1]]["cpu_s"],
                         "contributions": t[c[1]]["contributions"]}
        res[median] = row
        print(f"  median {median:6.1f} px: " + "  ".join(
            f"{k} {v['marginal_us_per_particle']:9.2f} us/particle (mean {v['mean_us_per_particle']:.2f})"
            for k, v in row.items()))
    out = {"by_median_px": res}
    for name in ("ours", "base"):
        if name in res[100.0] and name in res[3.0]:
            out[f"{name}_ratio_100px_over_3px"] = (res[100.0][name]["marginal_us_per_particle"] /
                                                   res[3.0][name]["marginal_us_per_particle"])
            print(f"  {name}: a 100 px particle costs "
                  f"{out[f'{name}_ratio_100px_over_3px']:.1f}x a 3 px one (target <= 30x)")
    return out


def frame(base, name, n, ny, nx, median, sigma, fields, repeat=1):
    spec = {"seed": 2, "n": n, "ny": ny, "nx": nx, "median": median, "sigma": sigma,
            "counts": [n], "repeat": repeat, "fields": fields}
    r = both(base, spec, rounds=1)
    out = {k: v[str(n)] for k, v in r.items() if v is not None}
    c = out["ours"]["contributions"] / (ny * nx)
    if "base" in out:
        c = out["base"]["contributions"] / (ny * nx)
        out["speedup"] = out["base"]["cpu_s"] / out["ours"]["cpu_s"]
    out["contributions_per_pixel_exact_footprints"] = c
    print(f"  {name}: ours {out['ours']['cpu_s']:.3f} s" +
          (f", base {out['base']['cpu_s']:.3f} s, {out['speedup']:.1f}x faster (target >= 10x)"
           if "base" in out else "") + f"; c = {c:.0f} contributions per pixel")
    return out


def swiftsimio_compare(quick):
    try:
        from swiftsimio.visualisation.projection_backends import backends
        from swiftsimio.visualisation.projection_backends.kernels import kernel_gamma
    except ImportError as err:
        print(f"  swiftsimio not installed ({err}): pip install -e '.[bench]'")
        return {"error": str(err)}
    from pipeline.raster import rasterize
    side = 2048
    out = {}
    for median, n in ((12.0, 100_000), (100.0, 8000)):
        if quick:
            n //= 4
        rng = np.random.default_rng(4)
        x, y = rng.uniform(0, side, n), rng.uniform(0, side, n)
        h = median * np.exp(rng.normal(0, 0.5, n))
        m = rng.uniform(0.5, 2.0, n)
        xs, ys = x / side, y / side
        hs = (h / side / float(kernel_gamma)).astype(np.float32)
        ms = m.astype(np.float32)
        backends["fast"](xs[:10], ys[:10], ms[:10], hs[:10], 64)       # compile
        rasterize(x[:10], y[:10], h[:10], m[:10], (side, side), (0, side, 0, side), threads=1)
        best = {"ours": 1e30, "swiftsimio_fast": 1e30}
        for _ in range(5):        # alternating, best of 5: the shared host's slow phases
            # slow our cache-bound deposits more than swiftsimio's compute-bound loop
            t = time.process_time()
            rasterize(x, y, h, m, (side, side), (0, side, 0, side), threads=1)
            best["ours"] = min(best["ours"], time.process_time() - t)
            t = time.process_time()
            backends["fast"](xs, ys, ms, hs, side)
            best["swiftsimio_fast"] = min(best["swiftsimio_fast"], time.process_time() - t)
        ratio = best["swiftsimio_fast"] / best["ours"]
        out[median] = {**best, "ours_faster_by": ratio}
        print(f"  median {median:5.1f} px, {n} particles: ours {best['ours']:.3f} s, swiftsimio fast "
              f"{best['swiftsimio_fast']:.3f} s: ours {ratio:.1f}x faster "
              f"(target >= {5 if median < 50 else 3}x)")
    return out


def accuracy(quick):
    sys.path.insert(0, str(ROOT / "tests"))
    from test_raster_levels import BOUND, _population, l1, reference  # noqa: E402

    from pipeline.raster import PRESETS, rasterize
    sizes = [0.01, 0.03, 0.1, 0.3, 1, 3, 10, 30, 64, 100, 200, 333, 600, 1000]
    # each side of every preset's first two level boundaries (2S, 4S): the worst places
    edges = sorted({round(f * 2 * PRESETS[p].coarse_support * m, 2)
                    for p in ("fast", "default", "fine") for m in (1, 2) for f in (0.99, 1.01)})
    sizes = sorted(set(sizes) | set(edges))
    if quick:
        sizes = [0.01, 0.3, 3, edges[2], 100, 1000]
    out = {}
    rng = np.random.default_rng(9)
    refs = {}
    for hp in sizes:
        n = int(2 * hp + 12)
        pos = [(n / 2 + rng.random(), n / 2 + rng.random()) for _ in range(2)]
        refs[hp] = (n, pos, [reference([x], [y], [hp], [1.0], (n, n), (0, n, 0, n)) for x, y in pos])
    for preset in ("fast", "default", "fine"):
        curve = {}
        for hp in sizes:
            n, pos, rr = refs[hp]
            errs = [l1(rasterize([x], [y], [hp], [1.0], (n, n), (0, n, 0, n), accuracy=preset,
                                 threads=2)[0], r) for (x, y), r in zip(pos, rr)]
            curve[hp] = max(errs)
        side = 600
        x, y, h, m, _ = _population(200, side)
        x, y = x * 0.5 + side / 4, y * 0.5 + side / 4
        ref = reference(x, y, h, m, (side, side), (0, side, 0, side))
        got = rasterize(x, y, h, m, (side, side), (0, side, 0, side), accuracy=preset,
                        threads=2)[0]
        mixed = l1(got, ref)
        worst = max(curve.values())
        out[preset] = {"worst_l1_one_particle": worst, "l1_by_support_px": curve,
                       "l1_mixed_population": mixed, "bound": BOUND[preset],
                       "coarse_support": PRESETS[preset].coarse_support}
        print(f"  {preset:8s} S = {PRESETS[preset].coarse_support:g}: worst L1 one particle "
              f"{worst:.2e}, mixed 0.1-1000 px {mixed:.2e} (bound {BOUND[preset]:g})")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="/tmp/raster-base",
                    help="checkout of the baseline raster with its core built ('' for none)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip", default="", help="comma-separated: cost,real,c400,swift,accuracy (their figures in the results file stay those of the last run)")
    args = ap.parse_args(argv)
    base = Path(args.base) if args.base else None
    if base is not None and not (base / "core" / "build" / "libgaepsi.so").exists():
        print(f"no baseline core at {base}: running ours only")
        base = None
    skip = set(filter(None, args.skip.split(",")))
    res = {"baseline": str(base) if base else None}
    if "cost" not in skip:
        print("cost per particle by median support (2048^2, one thread, CPU):")
        res["cost_by_support"] = cost_by_support(base, args.quick)
    if "real" not in skip:
        print("real-data-like (32768 particles, median 100 px, 2048^2, one thread):")
        res["real_data_like"] = frame(base, "32768 x ~100 px", 32768, 2048, 2048, 100.0, 0.3,
                                      fields=True)
    if "c400" not in skip:
        print("c ~ 400 frame, 1/16 scale (4096 x 2294, 55296 particles, one thread):")
        # c = n pi <hp^2> / P ~ 400 with hp log-normal (sigma 0.5): <hp^2> = med^2 e^{2 s^2}
        ny, nx, n = 2294, 4096, 55296
        med = float(np.sqrt(400 * ny * nx / (n * np.pi) / np.exp(2 * 0.25)))
        res["c400_scaled"] = frame(base if not args.quick else None, "c ~ 400 (scaled)", n, ny,
                                   nx, med, 0.5, fields=True)
        res["c400_scaled"]["median_support_px"] = med
    if "swift" not in skip:
        print("against swiftsimio fast (2048^2, one thread, CPU):")
        res["swiftsimio"] = swiftsimio_compare(args.quick)
    if "accuracy" not in skip:
        print("worst L1 against exact pixel integrals (Gauss 8x8 at >= 64 px):")
        res["accuracy"] = accuracy(args.quick)
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = "raster_levels_quick.json" if args.quick else "raster_levels.json"
    if skip and (RESULTS / name).exists():          # --skip: the skipped sections stay the last run's
        res = {**json.loads((RESULTS / name).read_text()), **res}
    (RESULTS / name).write_text(json.dumps(res, indent=1, default=str) + "\n")
    print(f"wrote {RESULTS / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
