"""The raster stage's periodic images in a banded frame: made once per raster job (now) against
once per band (before): CPU seconds of `pipeline raster`'s work on one slab-remapped frame.

Both paths give the same maps (tests/test_view_stages.py checks bit equality); this prints the
CPU seconds and writes bench/results/view_bands.json.
    .venv/bin/python bench/view_bench.py [--n 300000] [--rows 1024] [--bands 8]
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline import snapshot  # noqa: E402
from pipeline.stages import raster  # noqa: E402

MATRIX = "3,1,0;2,1,0;0,2,1"
SCENE = "name: g\nlayers:\n  - {name: gas, kind: sph, species: gas, field: density}\n"


def cpu(fn):
    t = time.process_time()
    out = fn()
    return time.process_time() - t, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300_000, help="gas particles")
    ap.add_argument("--rows", type=int, default=1024, help="frame rows (width: 1.5 x rows)")
    ap.add_argument("--bands", type=int, default=8, help="bands of the frame")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(1)
    box, n = 1000.0, args.n
    gas = {"Coordinates": rng.uniform(0, box, (n, 3)).astype(np.float32),
           "Masses": np.ones(n, np.float32),
           "SmoothingLength": rng.uniform(2, 20, n).astype(np.float32),
           "InternalEnergy": np.full(n, 100.0, np.float32)}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        snap = snapshot.write(tmp / "snap", {0: gas}, {"BoxSize": box, "Time": 1.0},
                              format="hdf5")[0]
        (tmp / "scene.yaml").write_text(SCENE)
        parts = tmp / "p.particles"
        subprocess.run([sys.executable, "-m", "pipeline", "remap", str(snap), "--scene",
                        str(tmp / "scene.yaml"), "--matrix", MATRIX, "--out", str(parts)],
                       check=True, capture_output=True, cwd=ROOT)
        from pipeline.scene import load
        quantities = load(tmp / "scene.yaml").raster_quantities()
        ny, nx = args.rows, args.rows * 3 // 2
        band = -(-ny // args.bands)
        rows = [(j0, min(ny, j0 + band)) for j0 in range(0, ny, band)]
        t_load, loaded = cpu(lambda: raster.load_particles_dir(parts, quantities))
        deposited = len(loaded["types"][0].pos)
        t_before, _ = cpu(lambda: [raster.raster_particles_dir(parts, quantities, (ny, nx),
                                                               rows=r) for r in rows])
        t_after, _ = cpu(lambda: [raster.raster_particles_dir(
            parts, quantities, (ny, nx), rows=r,
            loaded=raster.load_particles_dir(parts, quantities) if k == 0 else loaded)
            for k, r in enumerate(rows)])
    res = {"particles": n, "deposits": deposited, "shape": [ny, nx], "bands": len(rows),
           "matrix": MATRIX, "images_cpu_s": round(t_load, 3),
           "images_cpu_s_per_1e6": round(t_load / n * 1e6, 3),
           "before_cpu_s": round(t_before, 3), "after_cpu_s": round(t_after, 3),
           "speedup": round(t_before / t_after, 2), "machine": platform.node()}
    for k, v in res.items():
        print(f"{k:>22}: {v}")
    out = ROOT / "bench" / "results" / "view_bands.json"
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
