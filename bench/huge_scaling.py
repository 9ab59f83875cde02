"""The terapixel plan on paper: what MassiveBlack and E5 would cost, from rates measured here.

    .venv/bin/python bench/huge_scaling.py      # after bench/huge_bench.py

Inputs, all measured on this machine (bench/results/huge.json from bench/huge_bench.py, plus a
raster probe run here): per-core seconds per pixel of colour + compositing/points + 8-bit
conversion + tiles (+ rank 0's coarse levels), raster contributions per second per core and the
contributions per pixel of the benchmark scene, remap seconds per particle, the particle
exchange's seconds per record (MPI_Alltoallv on one node, shared memory). Assumptions, stated in
``ASSUMPTIONS`` and in docs/scaling.md: network and file-system bandwidths, cores per node, the
contributions per pixel c of the target images (the one unknown that matters most), η.

Writes bench/results/huge_scaling.json and prints the tables docs/scaling.md shows.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"

ASSUMPTIONS = {
    "cores_per_node": 64,
    "node_network_GB_s": 10.0,        # effective injection bandwidth per node (InfiniBand class)
    "filesystem_GB_s": 20.0,          # aggregate parallel file-system read bandwidth
    "eta": 1.2,                       # max/mean particles per stripe after balancing
    "massiveblack": {"particles": 65e9, "gas_fraction": 0.5, "pixels": 1.16e12,
                     "bytes_on_disk": 3e12, "files": 8192,
                     "bytes_read_per_gas_particle": 20, "record_bytes": 40},
    "e5": {"frames": 1367, "pixels_per_frame": 36570 * 20480, "particles_per_frame": 1e8,
           "bytes_read_per_particle": 20},
    "paper_table2": {"pixels": 1.16e12, "hours": 10.1, "cores": 1344, "eta": 1.56},
}


# the raster rate the plan uses: contributions per second per core inside the benchmark run
# (chunked windows, the real code path); the probe's rate on tall windows is reported beside it
RATE = "raster_contributions_per_s_per_core_in_run"


def raster_probe(work: Path, n: int = 64, files: int = 8, windows: int = 3, rows: int = 300):
    """Contributions per pixel and per CPU-second (1 thread) of the benchmark scene at the
    benchmark's full resolution, on a few tall windows (as huge mode renders them)."""
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "bench"))
    from huge_bench import MATRIX, SCENE
    from pipeline import scene as scene_mod, snapshot, synthetic
    from pipeline.raster import rasterize
    from pipeline.remap import Remap, parse_matrix
    from pipeline.frame import read_particles
    work.mkdir(parents=True, exist_ok=True)
    (work / "bench.yaml").write_text(SCENE)
    scene = scene_mod.load(work / "bench.yaml")
    data = work / f"u{n}x{files}"
    snap_path = synthetic.universe(data, scene.needs(), n=n, snapshots=1, nfiles=files,
                                   workers=1)[0]
    snap = snapshot.open(snap_path)
    remap = Remap(parse_matrix(MATRIX), float(snap.header["BoxSize"]))
    gas = read_particles(snap, scene, remap)[0]
    L1, L2, _ = remap.sides
    ny, nx = 60000, 100000
    dy = L2 / ny
    y, h = gas["Coordinates"][:, 1] / dy, gas["SmoothingLength"] / dy
    out = {"contributions": 0, "pixels": 0, "cpu_seconds": 0.0}
    for j0 in np.linspace(0, ny - rows, windows).astype(int):
        sel = (y - h - 1 < j0 + rows) & (y + h + 1 > j0)
        stats = {}
        t = time.process_time()
        rasterize(gas["Coordinates"][sel, 0], gas["Coordinates"][sel, 1],
                  gas["SmoothingLength"][sel], gas["Masses"][sel], (ny, nx), (0, L1, 0, L2),
                  threads=1, rows=(int(j0), int(j0) + rows), stats=stats)
        out["cpu_seconds"] += time.process_time() - t
        out["contributions"] += int(stats["contributions"])
        out["pixels"] += rows * nx
    out["per_pixel"] = out["contributions"] / out["pixels"]
    out["per_cpu_second"] = out["contributions"] / out["cpu_seconds"]
    return out


def rates(huge: dict, probe: dict) -> dict:
    """Per-core rates from the benchmark's report (slowest rank: what the wall clock sees)."""
    ranks = huge["ranks"]
    px_rank = huge["pixels"] / ranks
    sec = huge["seconds_per_stage_per_rank"]
    worst = max(range(ranks), key=lambda r: sum(sec[s][r] for s in sec))
    pixel_s = sum(sec[s][worst] for s in ("colour", "points", "tiles")) / px_rank \
        + max(sec["coarse"]) / huge["pixels"]
    particles = huge["particles"]["per_type"]                    # gas particles remapped
    return {
        "pixel_seconds_per_core": pixel_s,
        "raster_seconds_per_pixel_per_core_at_bench_c": sec["raster"][worst] / px_rank,
        "bench_contributions_per_pixel": probe["per_pixel"],
        "raster_contributions_per_s_per_core": probe["per_cpu_second"],
        "raster_contributions_per_s_per_core_in_run": probe["per_pixel"] * px_rank
        / sec["raster"][worst],
        "remap_seconds_per_particle_per_core": max(sec["remap"]) * ranks / particles,   # gas n³ dominates
        "exchange_seconds_per_record_per_core":
            huge["exchange_microbenchmark"]["seconds_per_record_per_rank"],
        "tiles_per_second_per_core": huge["tiles_per_second_per_rank"],
        "peak_rss_mib_per_rank": huge["peak_rss_mib_max"],
    }


def massiveblack(r: dict, a: dict, c: float, nodes: int) -> dict:
    mb, cores = a["massiveblack"], nodes * a["cores_per_node"]
    gas = mb["particles"] * mb["gas_fraction"]
    raster = c * mb["pixels"] / r[RATE]
    pixels = mb["pixels"] * r["pixel_seconds_per_core"]
    remap = gas * r["remap_seconds_per_particle_per_core"]
    # each particle crosses the network about once (stripes are much taller than kernels)
    exchange_cpu = gas * r["exchange_seconds_per_record_per_core"]
    exchange_net = gas * mb["record_bytes"] / (nodes * a["node_network_GB_s"] * 1e9)
    read = gas * mb["bytes_read_per_gas_particle"] / (a["filesystem_GB_s"] * 1e9)
    compute = (raster + pixels + remap + exchange_cpu) / cores * a["eta"]
    wall = compute + max(exchange_net, 0) + read
    return {"nodes": nodes, "cores": cores, "c": c, "wall_hours": wall / 3600,
            "core_hours": wall * cores / 3600,
            "split_hours": {"raster": raster / cores * a["eta"] / 3600,
                            "pixels": pixels / cores * a["eta"] / 3600,
                            "remap+exchange": (remap + exchange_cpu) / cores * a["eta"] / 3600
                            + exchange_net / 3600, "read": read / 3600},
            "memory_per_core_mib": None}


def e5(r: dict, a: dict, c: float, nodes: int) -> dict:
    e, cores = a["e5"], nodes * a["cores_per_node"]
    per_frame = (c * e["pixels_per_frame"] / r[RATE]
                 + e["pixels_per_frame"] * r["pixel_seconds_per_core"]
                 + e["particles_per_frame"] * r["remap_seconds_per_particle_per_core"])
    read = e["frames"] * e["particles_per_frame"] * e["bytes_read_per_particle"] \
        / (a["filesystem_GB_s"] * 1e9)
    core_s = e["frames"] * per_frame
    wall = max(core_s / cores, np.ceil(e["frames"] / cores) * per_frame) + read
    return {"nodes": nodes, "cores": cores, "c": c, "core_seconds_per_frame": per_frame,
            "wall_hours": wall / 3600, "core_hours": core_s / 3600 + read * cores / 3600}


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--huge", default=str(RESULTS / "huge.json"), help="bench/huge_bench.py output")
    ap.add_argument("--out", default=str(RESULTS / "huge_scaling.json"))
    ap.add_argument("--work", default="/tmp/gaepsi_huge_bench", help="synthetic data folder")
    args = ap.parse_args(argv)
    huge = json.loads(Path(args.huge).read_text())
    probe = raster_probe(Path(args.work), n=huge["particles"]["n"], files=huge["particles"]["files"])
    r = rates(huge, probe)
    a = ASSUMPTIONS
    paper = a["paper_table2"]
    paper_core_s = paper["hours"] * 3600 * paper["cores"]
    # what the paper's time would mean in contributions per pixel at our raster rate
    c_paper = (paper_core_s / paper["eta"] - paper["pixels"] * r["pixel_seconds_per_core"]) \
        * r[RATE] / paper["pixels"]
    cs = [r["bench_contributions_per_pixel"], 100.0, c_paper]
    mb = [massiveblack(r, a, c, n) for c in cs for n in (21, 128, 1024)]
    e5s = [e5(r, a, c, n) for c in cs for n in (1, 16, 128)]
    out = {"rates": r, "assumptions": a, "raster_probe": probe, "massiveblack": mb, "e5": e5s,
           "paper_implied_contributions_per_pixel_at_our_rates": c_paper}
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(r, indent=1))
    print(f"paper Table 2 ({paper['hours']} h on {paper['cores']} cores, eta {paper['eta']}) at our "
          f"per-core rates means c = {c_paper:.3g} contributions per pixel")
    print("\n| c (contrib/px) | nodes × 64 cores | wall [h] | core-hours | raster | pixels | remap+exchange | read |")
    print("|---|---|---|---|---|---|---|---|")
    for m in mb:
        s = m["split_hours"]
        print(f"| {m['c']:.3g} | {m['nodes']} ({m['cores']}) | {m['wall_hours']:.2f} | "
              f"{m['core_hours']:.3g} | {s['raster']:.2f} | {s['pixels']:.2f} | "
              f"{s['remap+exchange']:.3f} | {s['read']:.3f} |")
    print("\n| c (contrib/px) | nodes × 64 cores | core-s per frame | wall [h] | core-hours |")
    print("|---|---|---|---|---|")
    for m in e5s:
        print(f"| {m['c']:.3g} | {m['nodes']} ({m['cores']}) | {m['core_seconds_per_frame']:.0f} | "
              f"{m['wall_hours']:.2f} | {m['core_hours']:.3g} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
