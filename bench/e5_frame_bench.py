"""One E5 frame (36570 × 20480 px, 0.75 Gpx) through the per-frame stage commands, each in its
own process as a Slurm job would run it, with its peak RSS against the 8 GB job of the E5 plan
(issue 14; docs/stages.md). The particle count is small (synthetic n³, default 16³ at z = 0):
the point is the per-pixel stages' memory, not the raster's speed.

    .venv/bin/python bench/e5_frame_bench.py [--n 16] [--shape 20480x36570] [--threads 2]
        [--work DIR] [--smooth-maps]    # --smooth-maps: only the per-pixel stages (minutes)

Needs ~12 GB of disk under --work (maps 4 B, layers 8 B per pixel; removed at the end) and
about 2 GB of memory per stage. Prints a table; writes bench/results/e5_frame.json.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from scene_bench import _child  # noqa: E402

JOB_MIB = 8 * 1024


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=16)
    parser.add_argument("--shape", default="20480x36570", help="NYxNX")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--work", default=None, help="folder for the stage files (default: a "
                        "temporary folder, removed)")
    parser.add_argument("--smooth-maps", action="store_true", help="skip synth, remap and raster "
                        "(~40 min at this size): write a smooth log-normal maps file as "
                        "bench/scene_bench.py does and run the per-pixel stages on it")
    args = parser.parse_args(argv)
    ny, nx = (int(v) for v in args.shape.lower().split("x"))
    px = ny * nx
    work = Path(args.work or tempfile.mkdtemp(prefix="e5-frame-"))
    work.mkdir(parents=True, exist_ok=True)
    py = [sys.executable, "-m", "pipeline"]
    th = ["--threads", str(args.threads)]
    snap = work / "snapshots" / "snap_000"
    f = work / "snap_000"
    steps = {
        "synth": py + ["synth", "--out", work / "snapshots", "--scene", "e5", "--n", str(args.n),
                       "--snapshots", "1", "--z-start", "0", "--z-end", "0"],
        "remap": py + ["remap", snap, "--scene", "e5", "--matrix", "3,1,0;2,1,0;0,2,1",
                       "--out", f"{f}.particles"],
        "raster": py + ["raster", f"{f}.particles", "--scene", "e5", "--shape", args.shape, *th,
                        "--out", f"{f}.maps.exr"],
        "limits": py + ["limits", f"{f}.maps.exr", "--scene", "e5", "--out", work / "limits.json"],
        "colormap": py + ["colormap", f"{f}.maps.exr", "--scene", "e5", "--limits",
                          work / "limits.json", *th, "--out", f"{f}.layers"],
        "composite": py + ["composite", f"{f}.layers", "--scene", "e5", *th,
                           "--out", f"{f}.png"],
        "pyramid": py + ["pyramid", f"{f}.png", "--out", f"{f}.dzi", *th],
    }
    if args.smooth_maps:
        from pipeline.formats.maps import channel, write_maps
        from scene_bench import smooth_field
        for name in ("synth", "remap", "raster"):
            del steps[name]
        write_maps(f"{f}.maps.exr", {channel(0): smooth_field(ny, nx)},
                   attributes={"extent": json.dumps([0.0, float(nx), 0.0, float(ny)]),
                               "sides": json.dumps([float(nx), float(ny), 100.0])})
    out = {"shape": [ny, nx], "pixels": px, "n": args.n, "threads": args.threads,
           "job_mib": JOB_MIB, "maps": "smooth log-normal field" if args.smooth_maps else
           f"synthetic {args.n}^3 rendered by the raster stage", "stages": {}}
    print(f"{nx}x{ny} frame ({px / 1e9:.2f} Gpx), {args.n}^3 particles, {args.threads} threads")
    print(f"{'stage':10s} {'wall s':>8s} {'CPU s':>8s} {'px/CPU s':>10s} {'peak RSS':>10s}")
    t0 = time.perf_counter()
    try:
        for name, cmd in steps.items():
            r = _child([str(c) for c in cmd])
            r["px_per_cpu_s"] = px / r["cpu_s"]
            out["stages"][name] = r
            print(f"{name:10s} {r['wall_s']:8.1f} {r['cpu_s']:8.1f} {r['px_per_cpu_s']:10.3g} "
                  f"{r['peak_rss_mib']:8.0f} M", flush=True)
            if name == "raster":
                out["maps_bytes_per_px"] = Path(f"{f}.maps.exr").stat().st_size / px
            if name == "colormap":
                out["layers_bytes_per_px"] = sum(p.stat().st_size for p in
                                                 Path(f"{f}.layers").iterdir()) / px
                Path(f"{f}.maps.exr").unlink()          # as temp() would, to spare the disk
            if name == "composite":
                shutil.rmtree(f"{f}.layers")
        out["frame_bytes_per_px"] = Path(f"{f}.png").stat().st_size / px
        out["wall_s"] = time.perf_counter() - t0
        peak = max(r["peak_rss_mib"] for r in out["stages"].values())
        out["peak_rss_mib"] = peak
        out["fits_job"] = peak <= JOB_MIB
        print(f"largest peak RSS {peak:.0f} MiB of the {JOB_MIB} MiB job: "
              f"{'fits' if peak <= JOB_MIB else 'does NOT fit'}; wall {out['wall_s']:.0f} s")
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)
    res = ROOT / "bench" / "results" / "e5_frame.json"
    if args.smooth_maps and res.exists():     # keep the last full run's raster figures beside
        previous = json.loads(res.read_text())
        previous = previous.get("full_run", previous)
        out["full_run"] = previous
    res.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {res}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
