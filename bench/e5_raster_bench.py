"""The real E5 frame's raster stage (issue 13): the e5 scene on a 96³ synthetic snapshot at
z = 0, 16384 × 9175 px, through `pipeline raster` exactly as the workflow's raster rule runs it,
with this checkout's core and with a baseline checkout built beside it (before the coarse
levels, e.g. `git worktree add /tmp/raster-base 95f73c5 && make -C /tmp/raster-base/core`).

    .venv/bin/python bench/e5_raster_bench.py [--n 96] [--shape 9175x16384] [--threads 2]
        [--base /tmp/raster-base] [--base-rows 0] [--work DIR] [--skip-core] [--quick]

Each checkout runs its own code and CLI in its own process (cwd and PYTHONPATH set to the
checkout, this interpreter): `pipeline remap` of the one synthetic snapshot (written once with
this checkout's `pipeline synth`, as bench/e5_frame_bench.py does), then `pipeline raster`.
Their pipelines may differ (the baseline deposits no periodic images), so a second comparison
times the two cores alone on identical deposits: this checkout's deposits of the frame (images
included) saved once and rasterised whole by each checkout's `rasterize` in a child process.

--base-rows R > 0: the baseline renders only the central R rows of the frame (the same plane, the
particles' extent cut to those rows) and its time is scaled by ny / R; ours is timed on the same
cut too, so that the ratio is taken on the same work (ours also on the whole frame). The cores'
comparison then renders the same R rows.

Times: CPU seconds (user + system) of the stage process and wall seconds, --threads threads.
Prints a table; writes bench/results/e5_raster.json (other --n, --shape or --base-rows:
e5_raster_n<N>_<shape>_rows<R>.json).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from scene_bench import _child  # noqa: E402

MATRIX = "3,1,0;2,1,0;0,2,1"          # the workflow's default remap (config/config.yaml)

# Rasterise saved deposits (x, y, h, m .npy, meta.json) whole with the checkout in argv[1].
CORE_WORKER = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np
from pipeline.raster import rasterize
import pipeline.raster as pr
d, spec = sys.argv[2], json.loads(sys.argv[3])
x, y, h, m = (np.load(f"{d}/{k}.npy") for k in "xyhm")
ny, nx = spec["shape"]
rasterize(x[:10], y[:10], h[:10], m[:10], (ny, nx), spec["extent"], threads=1)   # the table
st = {}
w, c = time.perf_counter(), time.process_time()
mass, _ = rasterize(x, y, h, m, (ny, nx), spec["extent"], threads=spec["threads"], stats=st)
out = {"cpu_s": time.process_time() - c, "wall_s": time.perf_counter() - w,
       "contributions": int(st["contributions"]), "mass": float(mass.sum()), "module": pr.__file__}
if spec.get("one_thread"):            # the same on one thread (what a core-second model charges)
    del mass
    c = time.process_time()
    rasterize(x, y, h, m, (ny, nx), spec["extent"], threads=1)
    out["cpu_s_one_thread"] = time.process_time() - c
print(json.dumps(out))
"""


def checkout_cmd(root: Path, args: list) -> list:
    """`python -m pipeline ...` of the checkout at root (its own code, this interpreter)."""
    return ["env", "-C", str(root), f"PYTHONPATH={root}", sys.executable, "-m", "pipeline",
            *map(str, args)]


def window(ny: int, rows: int) -> int:
    """The first row of the central window of `rows` rows of the frame."""
    return (ny - rows) // 2


def cut_extent(extent, rows: int, ny: int):
    """The extent of the frame's central window of `rows` rows (the same pixels)."""
    x0, x1, y0, y1 = extent
    j0 = window(ny, rows)
    dy = (y1 - y0) / ny
    return [x0, x1, y0 + j0 * dy, y0 + (j0 + rows) * dy]


def cut_rows(particles: Path, rows: int, ny: int, out: Path) -> Path:
    """A particles directory of the same plane cut to its central `rows` rows: the arrays
    linked, meta.json's extent shortened to those rows (pixel rows of the full plane)."""
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(particles, out, symlinks=True,
                    copy_function=lambda s, d: os.symlink(os.path.abspath(s), d))
    meta = json.loads((particles / "meta.json").read_text())
    meta["extent"] = cut_extent(meta["extent"], rows, ny)
    (out / "meta.json").unlink()
    (out / "meta.json").write_text(json.dumps(meta))
    return out


def deposits(particles: Path, shape):
    """This checkout's gas deposits of the frame (periodic images applied), in pixels: for the
    core comparison and c = Σ π hp² / P (kernel footprints, the baseline's contributions)."""
    from pipeline.stages.raster import load_particles_dir
    loaded = load_particles_dir(particles, {0: []})
    dep = loaded["types"][0]
    x, y, h, m = dep.pos[:, 0], dep.pos[:, 1], dep.h, dep.m
    ny, nx = shape
    x0, x1, y0, y1 = loaded["extent"]
    dx = (x1 - x0) / nx
    hp = np.asarray(h) / dx
    px, py = (np.asarray(x) - x0) / dx, (np.asarray(y) - y0) / dx
    cut = (px - hp < 0) | (px + hp > nx) | (py - hp < 0) | (py + hp > ny)
    return (np.asarray(x), np.asarray(y), np.asarray(h), np.asarray(m), loaded["extent"],
            {"deposits": int(len(hp)), "median_support_px": float(np.median(hp)),
             "cut_by_the_frame_edges": float(cut.mean()),
             "c_footprint": float(np.pi * np.sum(hp * hp) / (ny * nx)),
             "support_px_quantiles": np.quantile(hp, np.linspace(0, 1, 101)).tolist()})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=96, help="synthetic n³ particles per type")
    ap.add_argument("--shape", default="9175x16384", help="NYxNX of the frame")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--base", default="/tmp/raster-base", help="baseline checkout ('' for none)")
    ap.add_argument("--base-rows", type=int, default=0,
                    help="baseline renders only this many rows, scaled to the frame (0: whole)")
    ap.add_argument("--work", default=None, help="folder kept between runs (default: temporary)")
    ap.add_argument("--skip-core", action="store_true", help="no core-only comparison")
    ap.add_argument("--quick", action="store_true",
                    help="a 1/16 frame (48³ particles, 2294x4096; a few minutes, not the E5 frame)")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.shape = 48, "2294x4096"
    ny, nx = (int(v) for v in args.shape.lower().split("x"))
    base = Path(args.base) if args.base else None
    if base is not None and not (base / "core" / "build" / "libgaepsi.so").exists():
        print(f"no baseline core at {base}: ours only")
        base = None
    work = Path(args.work or tempfile.mkdtemp(prefix="e5-raster-"))
    work.mkdir(parents=True, exist_ok=True)
    snap = work / "snapshots" / "snap_000"
    th = ["--threads", args.threads]
    checkouts = {"ours": ROOT} | ({"base": base} if base else {})
    out = {"shape": [ny, nx], "pixels": ny * nx, "n": args.n, "threads": args.threads,
           "scene": "e5", "matrix": MATRIX, "load_average_start": os.getloadavg(),
           "base": str(base) if base else None, "stage": {}, "core_same_deposits": {}}
    if base:
        rev = subprocess.run(["git", "-C", str(base), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True)
        out["base_commit"] = rev.stdout.strip()
    ours_rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True)
    out["ours_commit"] = ours_rev.stdout.strip()
    for name, root in checkouts.items():      # each stage imports its own checkout's pipeline
        where = subprocess.run(["env", "-C", str(root), f"PYTHONPATH={root}", sys.executable,
                                "-c", "import pipeline; print(pipeline.__file__)"],
                               capture_output=True, text=True, check=True).stdout.strip()
        assert where.startswith(str(root)), f"{name}: imports {where}, not {root}"
    try:
        if not any(snap.parent.glob("snap_000*")):
            r = _child(checkout_cmd(ROOT, ["synth", "--out", snap.parent, "--scene", "e5",
                                           "--n", args.n, "--snapshots", 1, "--z-start", 0,
                                           "--z-end", 0]))
            print(f"synth {args.n}^3: {r['wall_s']:.0f} s wall", flush=True)
        for name, root in checkouts.items():
            parts = work / f"{name}.particles"
            if not (parts / "meta.json").exists():
                _child(checkout_cmd(root, ["remap", snap, "--scene", "e5", "--matrix", MATRIX,
                                           "--out", parts]))
        dep = deposits(work / "ours.particles", (ny, nx))
        x, y, h, m, extent, out["frame"] = dep
        print(f"{nx}x{ny} frame ({ny * nx / 1e6:.0f} Mpx), {args.n}^3 gas, "
              f"{out['frame']['deposits']} deposits with images, median support "
              f"{out['frame']['median_support_px']:.1f} px, c = Σπhp²/P = "
              f"{out['frame']['c_footprint']:.0f}; {args.threads} threads", flush=True)

        def stage(name, root, particles, rows):
            cmd = checkout_cmd(root, ["raster", particles, "--scene", "e5", "--shape",
                                      f"{rows}x{nx}", "--accuracy", "default", *th, "--out",
                                      work / f"{name}.maps.exr"])
            r = _child(cmd)
            (work / f"{name}.maps.exr").unlink(missing_ok=True)
            r["rows"] = rows
            r["scale"] = ny / rows
            print(f"  stage {name:14s} {rows:6d} rows: {r['cpu_s']:8.1f} CPU s "
                  f"{r['wall_s']:8.1f} s wall, peak RSS {r['peak_rss_mib']:.0f} MiB"
                  + (f" (x{ny / rows:.2f} for the frame)" if rows != ny else ""), flush=True)
            return r

        print("pipeline raster, each checkout's own remap and CLI:")
        out["stage"]["ours"] = stage("ours", ROOT, work / "ours.particles", ny)
        if base:
            rows = args.base_rows if 0 < args.base_rows < ny else ny
            if rows != ny:
                cut_b = cut_rows(work / "base.particles", rows, ny, work / "base_cut.particles")
                cut_o = cut_rows(work / "ours.particles", rows, ny, work / "ours_cut.particles")
                out["stage"]["ours_cut"] = stage("ours_cut", ROOT, cut_o, rows)
                out["stage"]["base_cut"] = stage("base_cut", base, cut_b, rows)
                ref = out["stage"]["ours_cut"]
                b = out["stage"]["base_cut"]
            else:
                out["stage"]["base"] = b = stage("base", base, work / "base.particles", ny)
                ref = out["stage"]["ours"]
            out["stage"]["speedup_cpu"] = b["cpu_s"] / ref["cpu_s"]
            out["stage"]["speedup_wall"] = b["wall_s"] / ref["wall_s"]
            out["stage"]["base_frame_cpu_s"] = b["cpu_s"] * b["scale"]
            out["stage"]["base_frame_wall_s"] = b["wall_s"] * b["scale"]
            print(f"  raster stage: {out['stage']['speedup_cpu']:.1f}x less CPU, "
                  f"{out['stage']['speedup_wall']:.1f}x less wall (target >= 10x); baseline "
                  f"frame {out['stage']['base_frame_cpu_s']:.0f} CPU s", flush=True)

        if base and not args.skip_core:
            d = work / "deposits"
            d.mkdir(exist_ok=True)
            for k, v in zip("xyhm", (x, y, h, m)):
                np.save(d / f"{k}.npy", v)
            rows = args.base_rows if 0 < args.base_rows < ny else ny
            spec = json.dumps({"shape": [rows, nx], "threads": args.threads, "one_thread": 1,
                               "extent": list(extent) if rows == ny else
                               cut_extent(extent, rows, ny)})
            out["core_same_deposits"]["rows"] = rows
            print("the two cores alone, identical deposits (this checkout's), "
                  + ("whole frame:" if rows == ny else f"the central {rows} rows:"))
            for name, root in checkouts.items():
                if name == "base":            # its one-thread run would double the baseline's
                    spec = json.dumps({**json.loads(spec), "one_thread": 0})
                res = subprocess.run([sys.executable, "-c", CORE_WORKER, str(root), str(d), spec],
                                     capture_output=True, text=True, check=True, cwd=root)
                r = json.loads(res.stdout.strip().splitlines()[-1])
                assert str(r.pop("module")).startswith(str(root)), "wrong checkout imported"
                out["core_same_deposits"][name] = r
                print(f"  core {name:5s}: {r['cpu_s']:8.1f} CPU s {r['wall_s']:8.1f} s wall, "
                      f"{r['contributions'] / (rows * nx):.0f} contributions per pixel"
                      + (f"; one thread {r['cpu_s_one_thread']:.1f} CPU s"
                         if "cpu_s_one_thread" in r else ""), flush=True)
            c = out["core_same_deposits"]
            c["speedup_cpu"] = c["base"]["cpu_s"] / c["ours"]["cpu_s"]
            c["speedup_wall"] = c["base"]["wall_s"] / c["ours"]["wall_s"]
            c["mass_relative_difference"] = abs(c["base"]["mass"] / c["ours"]["mass"] - 1)
            print(f"  cores alone: {c['speedup_cpu']:.1f}x less CPU, {c['speedup_wall']:.1f}x "
                  f"less wall; total mass agrees to {c['mass_relative_difference']:.1e}")
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)
    out["load_average_end"] = os.getloadavg()
    RESULTS.mkdir(parents=True, exist_ok=True)
    default = (args.n, args.shape.lower(), args.base_rows) == (96, "9175x16384", 0)
    res = RESULTS / ("e5_raster.json" if default else
                     f"e5_raster_n{args.n}_{args.shape.lower()}_rows{args.base_rows}.json")
    res.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {res}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
