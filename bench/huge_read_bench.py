"""Huge mode's read and remap, end to end: particles per CPU second of one rank's ``read`` and
``remap`` stages (``pipeline.huge.read``: the files' fields read, positions into the frame,
every particle and field checked, each gas particle's deposits — periodic images and depth
fractions, core/view.c — and the records packed) on a multi-file synthetic universe remapped into
bench/huge_bench.py's thin 5:3 slab. Target (issue 24, item 3): >= 2e7 particles per CPU second.

    .venv/bin/python bench/huge_read_bench.py [--n 128] [--files 8] [--repeat 3]

One process, ``--threads`` threads (default 1: the per-core rate; CPU seconds of this process).
The figures are also the remap rate bench/huge_scaling.py charges per particle when this file
exists (bench/results/huge_read.json); huge_bench's own particles are too few to time it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

SCENE = """name: huge_read_bench
layers:
  - {name: gas, kind: sph, species: gas, field: density, colormap: gaepsi_gas}
  - {name: stars, kind: points, species: stars, color: white, size: 1.0}
"""
MATRIX = "3,-5,2;7,-6,3;7,1,1"     # bench/huge_bench.py's slab


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128, help="particles per type = n^3")
    ap.add_argument("--files", type=int, default=8)
    ap.add_argument("--shape", default="60000x100000", help="NYxNX (fixes the pixel size only)")
    ap.add_argument("--matrix", default=MATRIX, help="the remap (default: huge_bench's slab)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--work", default="/tmp/gaepsi_huge_read_bench")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "huge_read.json"))
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    from pipeline import scene as scene_mod, synthetic
    from pipeline.frame import open_frame
    from pipeline.geometry import parse_shape
    from pipeline.huge import read

    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    (work / "bench.yaml").write_text(SCENE)
    scene = scene_mod.load(work / "bench.yaml")
    data = work / f"u{args.n}x{args.files}"
    snap_path = synthetic.universe(data, scene.needs(), n=args.n, snapshots=1,
                                   nfiles=args.files, workers=1)[0]
    fr = open_frame(snap_path, scene, parse_shape(args.shape), args.matrix, quiet=True)
    needs = {p: n for p, n in fr.scene.needs().items() if p not in fr.empty}
    files = list(range(len(fr.snap.files)))
    sph = set(fr.scene.raster_quantities())
    load0 = os.getloadavg()
    best = None
    for _ in range(args.repeat):
        t, c = time.perf_counter(), time.process_time()
        data_ = read.read(fr.snap, needs, files)
        c_read = time.process_time() - c
        c = time.process_time()
        parts = read.remap(data_, fr.snap, needs, fr.view, threads=args.threads, sph=sph,
                           kernel=fr.kernel)
        c_remap = time.process_time() - c
        wall = time.perf_counter() - t
        run = {"read_cpu_s": c_read, "remap_cpu_s": c_remap, "wall_s": wall}
        if best is None or c_read + c_remap < best["read_cpu_s"] + best["remap_cpu_s"]:
            best = run
        del data_
    particles = {p: int(sum(int(h["NumPart_ThisFile"][p]) for h in fr.snap.file_headers))
                 for p in needs}
    records = {p: int(sum(len(r) for r in parts[p])) for p in needs}
    n = sum(particles.values())
    cpu = best["read_cpu_s"] + best["remap_cpu_s"]
    gas = {p: particles[p] for p in sph}
    # the gas alone (the model's N): time remap on the gas types only
    data_ = read.read(fr.snap, {p: needs[p] for p in sph}, files)
    c = time.process_time()
    read.remap(data_, fr.snap, {p: needs[p] for p in sph}, fr.view, threads=args.threads,
               sph=sph, kernel=fr.kernel)
    gas_cpu_share = time.process_time() - c
    out = {"what": "pipeline huge's read + remap stages on one rank (pipeline.huge.read)",
           "snapshot": str(snap_path), "files": len(files), "matrix": args.matrix,
           "slab_depth": fr.view.depth,
           "shape": list(parse_shape(args.shape)), "threads": args.threads,
           "particles_by_type": {str(p): v for p, v in particles.items()},
           "records_by_type": {str(p): v for p, v in records.items()},
           "fields_by_type": {str(p): list(v) for p, v in needs.items()},
           "best_of": args.repeat, **{k: round(v, 4) for k, v in best.items()},
           "particles_per_cpu_s": n / cpu,
           "read_particles_per_cpu_s": n / best["read_cpu_s"],
           "remap_particles_per_cpu_s": n / best["remap_cpu_s"],
           "gas_remap_cpu_s": round(gas_cpu_share, 4),
           "gas_particles": sum(gas.values()),
           "gas_remap_seconds_per_particle": gas_cpu_share / max(1, sum(gas.values())),
           "target_particles_per_cpu_s": 2e7,
           "machine": {"cpus": os.cpu_count(), "load_average_before": load0,
                       "load_average_after": os.getloadavg()}}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(args.out).with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(args.out)
    print(f"{n} particles ({', '.join(f'type {p}: {v}' for p, v in particles.items())}), "
          f"{sum(records.values())} records, {len(files)} files, {args.threads} thread(s)")
    print(f"read  {best['read_cpu_s']:.3f} CPU s  ({n / best['read_cpu_s']:.3g} particles/CPU s)")
    print(f"remap {best['remap_cpu_s']:.3f} CPU s  ({n / best['remap_cpu_s']:.3g} particles/CPU s)")
    print(f"read + remap: {n / cpu:.3g} particles per CPU second (target 2e7); load "
          f"{load0[0]:.1f}")
    print(f"gas remap alone: {gas_cpu_share / max(1, sum(gas.values())) * 1e9:.1f} ns per particle")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
