"""The speed targets of issue 28, measured in one run (one thread, CPU seconds):

    .venv/bin/python bench/log_speed_bench.py [--quick] [--base LIB] [--no-write] [--tag TAG]

  * a scene of 1e6 particles (0.25e6 with --quick) uniform over a 2048² plane of unit pixels,
    log-normal supports of median 12 px (σ_ln 0.8): fast, default and fine against swiftsimio's
    `fast` backend (its own kernel, the same support radius, one thread) -- target: swiftsimio
    fast / default >= 5;
  * the marginal cost per particle (bench/raster_common.particle_cost) of the default preset at
    3 and 100 px -- target: 100 px / 3 px <= 30;
  * fine / default per particle at supports 0.3 .. 300 px -- target: <= 3 at every support
    (us_per_particle of particle_cost; --quick: 3, 12 and 100 px and a 0.25e6 scene).

With --base LIB (another build's libgaepsi.so, e.g. main's before a change), the scene and the
per-particle costs are measured with it too, in child processes alternated with this checkout's,
so that a change's cost is read from one run. Writes bench/results/log_speed.json (with --tag,
log_speed_TAG.json: e.g. a --quick --base comparison beside the full run).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from raster_common import RESULTS, particle_cost, realistic_scene, timed  # noqa: E402

SUPPORTS = [0.3, 1.0, 3.0, 8.0, 12.0, 20.0, 40.0, 100.0, 300.0]
PRESETS = ("fast", "default", "fine")


def scene_times(n, side, repeat):
    from pipeline.raster import rasterize
    x, y, h, m, _ = realistic_scene(n, side, median_h=12.0, sigma_ln=0.8, seed=3)
    out = {}
    for p in PRESETS:
        _, cpu, _ = timed(lambda: rasterize(x, y, h, m, (side, side), (0, side, 0, side),
                                            accuracy=p, threads=1), repeat=repeat)
        out[p] = cpu
    return out


def per_particle(supports):
    out = {}
    for p in ("default", "fine"):
        out[p] = {str(hp): particle_cost(hp, accuracy=p, repeat=3)["us_per_particle"]
                  for hp in supports}
    return out


def child(args):
    """Runs one measurement in this process; prints its JSON (used for --base)."""
    kind, n, side, repeat = args[0], int(args[1]), int(args[2]), int(args[3])
    if kind == "scene":
        print(json.dumps(scene_times(n, side, repeat)))
    else:
        print(json.dumps(per_particle([float(s) for s in args[4].split(",")])))


def run_child(lib, *args):
    env = dict(os.environ)
    if lib:
        env["GAEPSI_CORE_LIB"] = lib
    env["OMP_NUM_THREADS"] = "1"
    r = subprocess.run([sys.executable, __file__, "--child", *map(str, args)], env=env,
                       capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def swiftsimio_fast(n, side, repeat):
    try:
        from swiftsimio.visualisation.projection_backends import backends
        from swiftsimio.visualisation.projection_backends.kernels import kernel_gamma
    except ImportError as err:
        return f"not installed ({err})"
    x, y, h, m, _ = realistic_scene(n, side, median_h=12.0, sigma_ln=0.8, seed=3)
    xs, ys = (x / side).astype(np.float64), (y / side).astype(np.float64)
    hs = (h / side / float(kernel_gamma)).astype(np.float32)   # the same support radius
    ms = m.astype(np.float32)
    backends["fast"](xs[:10], ys[:10], ms[:10], hs[:10], 64)   # compile
    _, cpu, _ = timed(lambda: backends["fast"](xs, ys, ms, hs, side), repeat=repeat)
    return cpu


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--child":
        return child(argv[1:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--base", help="another build's libgaepsi.so, measured alongside")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--tag", default="", help="write log_speed_TAG.json instead")
    a = ap.parse_args(argv)
    n, side, repeat = (250_000, 2048, 2) if a.quick else (1_000_000, 2048, 3)
    supports = [3.0, 12.0, 100.0] if a.quick else SUPPORTS
    load0 = os.getloadavg()
    t0 = time.time()
    res = {"n": n, "side": side, "median_px": 12.0, "sigma_ln": 0.8, "threads": 1}
    libs = {"this": None} | ({"base": a.base} if a.base else {})
    for name, lib in libs.items():
        res[f"scene_{name}"] = run_child(lib, "scene", n, side, repeat)
    res["swiftsimio_fast_cpu_s"] = swiftsimio_fast(n, side, repeat)
    for name, lib in libs.items():
        res[f"particle_{name}"] = run_child(lib, "particle", n, side, repeat,
                                            ",".join(map(str, supports)))
    res["load"] = [load0, os.getloadavg()]
    res["wall_s"] = time.time() - t0
    sc, pp = res["scene_this"], res["particle_this"]
    sw = res["swiftsimio_fast_cpu_s"]
    print(f"scene: {n} particles, median 12 px (σ_ln 0.8), {side}², 1 thread, CPU s:")
    for name in libs:
        print("  " + name + ": " + ", ".join(f"{p} {v:.3f}" for p, v in res[f"scene_{name}"].items()))
    if isinstance(sw, float):
        res["swiftsimio_fast_over_default"] = sw / sc["default"]
        print(f"  swiftsimio fast {sw:.3f} s: {sw / sc['default']:.2f}x default (target >= 5)")
    else:
        print(f"  swiftsimio: {sw}")
    r100 = pp["default"]["100.0"] / pp["default"]["3.0"]
    res["default_100_over_3"] = r100
    print(f"default per particle: 3 px {pp['default']['3.0']:.3g} us, 100 px "
          f"{pp['default']['100.0']:.3g} us: {r100:.1f}x (target <= 30)")
    res["fine_over_default"] = {s: pp["fine"][s] / pp["default"][s] for s in pp["default"]}
    print("fine / default per particle (target <= 3): " + ", ".join(
        f"{s} px {v:.2f}" for s, v in res["fine_over_default"].items()))
    if "particle_base" in res:
        for p in ("default", "fine"):
            print(f"{p} per particle, this / base: " + ", ".join(
                f"{s} px {pp[p][s] / res['particle_base'][p][s]:.2f}" for s in pp[p]))
    print(f"load {load0} -> {os.getloadavg()}; {res['wall_s']:.0f} s")
    if not a.no_write:
        RESULTS.mkdir(exist_ok=True)
        name = "log_speed" + (f"_{a.tag}" if a.tag else "") + ".json"
        tmp = RESULTS / (name + ".tmp")
        tmp.write_text(json.dumps(res, indent=1))
        tmp.replace(RESULTS / name)
    return res


if __name__ == "__main__":
    main()
