"""Huge mode benchmark: a still far larger than memory, streamed stripe by stripe into tiles.

    .venv/bin/python bench/huge_bench.py                       # 100000 x 60000 px on 2 ranks
    .venv/bin/python bench/huge_bench.py --shape 6000x10000    # the quick variant

1. writes a multi-file synthetic universe (pipeline.synthetic; ``--n``³ particles per type,
   ``--files`` files) into a work folder outside the repository;
2. takes the normalisation limits from a 1/100-size render (``pipeline huge --limits-out``) —
   percentile limits of a multi-gigapixel frame are not gathered; the paper also takes them from
   a reference;
3. renders the still with ``mpiexec -n RANKS pipeline huge ... --limits`` (Deep Zoom, JPEG tiles
   by default) and reads its report: seconds per stage per rank, η, peak RSS per rank
   (getrusage), tiles; adds pixels/s, tiles/s and the bytes on disk;
4. times the particle exchange alone (``MPI_Alltoallv`` of 48-byte records, global re-sort)
   for the cost per particle that docs/scaling.md extrapolates from;
5. prints the figures and writes bench/results/huge.json. The tiles are deleted unless --keep.

The machine is shared and small (2 cores): the figures are what this run measured, with the
load average recorded beside them.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv" / "bin"
SCENE = """name: huge_bench
description: gas density (limits from a reference render) + white stars + green black holes
layers:
  - {name: gas, kind: sph, species: gas, field: density, colormap: gaepsi_gas,
     limits: {method: percentile, percentiles: [0.5, 99.8], reference: first}}
  - {name: stars, kind: points, species: stars, color: white, size: 1.0, opacity: 0.7}
  - {name: bh, kind: circles, species: bh, color: [0.2, 1.0, 0.2], width: 1.5,
     radius: {by: log_mass, scale: 4.0, mass_unit: 1.0e10, min: 3, max: 48}}
"""
MATRIX = "3,-5,2;7,-6,3;7,1,1"   # a thin 5:3 slab of the box (pipeline.remap.find_matrices)


def mpiexec(ranks, *args, log=None):
    cmd = [str(VENV / "mpiexec"), "-n", str(ranks), str(VENV / "python"), *map(str, args)]
    t = time.perf_counter()
    res = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if log:
        Path(log).write_text(res.stdout)
    if res.returncode:
        sys.exit(f"failed ({res.returncode}): {' '.join(cmd)}\n{res.stdout[-4000:]}")
    return time.perf_counter() - t, res.stdout


def exchange_worker(n_per_rank: int, repeats: int, out: str) -> None:
    """Under mpiexec: exchange n records per rank, each to 1-2 random stripes, in global order."""
    import numpy as np
    from mpi4py import MPI
    from pipeline.huge.decompose import destinations, exchange
    comm = MPI.COMM_WORLD
    rng = np.random.default_rng(comm.rank)
    dtype = np.dtype([("index", np.int64), ("x", np.float64), ("y", np.float64),
                      ("SmoothingLength", np.float32), ("Masses", np.float32),
                      ("f1", np.float64), ("f2", np.float64)])   # 48 bytes, as a gas record
    rec = np.zeros(n_per_rank, dtype)
    rec["index"] = comm.rank * n_per_rank + np.arange(n_per_rank)
    y = rng.uniform(0, 1000, n_per_rank)
    h = rng.lognormal(0, 1, n_per_rank)
    ranges = [(r * 1000 // comm.size, (r + 1) * 1000 // comm.size) for r in range(comm.size)]
    first, last = destinations(y - h, y + h, ranges)
    times = []
    for _ in range(repeats):
        comm.Barrier()
        t = time.perf_counter()
        got = exchange(comm, rec, first, last)
        comm.Barrier()
        times.append(time.perf_counter() - t)
    sent = int(comm.allreduce(int((last - first + 1).clip(0).sum())))
    if comm.rank == 0:
        best = min(times)
        Path(out).write_text(json.dumps({
            "ranks": comm.size, "records_per_rank": n_per_rank, "record_bytes": dtype.itemsize,
            "records_sent_total": sent, "seconds_best": best,
            "seconds_per_record_per_rank": best / (sent / comm.size),
            "bytes_per_second_per_rank": sent / comm.size * dtype.itemsize / best}))
    del got


def gas_supports(snap, scene_path, shape) -> list:
    """Percentiles 0..100 of the gas supports in pixels of the still (h / pixel size; the
    raster's part of bench/huge_scaling.py's check of this run)."""
    import numpy as np
    from pipeline import scene as scene_mod
    from pipeline.frame import open_frame
    fr = open_frame(snap, scene_mod.load(scene_path), shape, MATRIX, quiet=True)
    x0, x1, y0, y1 = fr.view.extent
    px = min((x1 - x0) / shape[1], (y1 - y0) / shape[0])
    h = np.concatenate([np.asarray(fr.snap.read_file(i, 0, "SmoothingLength"), np.float64)
                        for i in range(len(fr.snap.files))
                        if fr.snap.file_headers[i]["NumPart_ThisFile"][0]])
    return [float(v) for v in np.percentile(h / px, np.arange(101))]


def rows_rendered(report: dict, ny: int) -> list:
    """Rows each rank rendered: its stripe and the halo (pipeline.huge.stripe.halo)."""
    from pipeline.huge.stripe import halo
    e = halo(report.get("overlap", 1), report["local_levels"])
    return [min(ny, b + e) - max(0, a - e) for a, b in report["stripes"]]


def chunk_shape(scene_path, shape, chunk_mb: float, report: dict) -> tuple:
    """(rows, columns) of a chunk of the still (pipeline.huge.stripe.Stripe.chunk_shape, with
    the run's tile layout)."""
    from types import SimpleNamespace
    from pipeline import scene as scene_mod
    from pipeline.huge.stripe import Stripe, TileLayout
    layout = TileLayout(report.get("tile_size", 254), report.get("overlap", 1), "jpeg", 90,
                        report["local_levels"])
    stripe = Stripe(scene_mod.load(scene_path), SimpleNamespace(shape=tuple(shape)), (0, 1), {},
                    {}, chunk_mb=chunk_mb, layout=layout)
    return stripe.chunk_shape()


SHOWN = ("read", "remap", "exchange", "select", "raster", "colour", "points", "8-bit", "tiles",
         "coarse", "setup", "publish")


def table(res: dict) -> str:
    """The run as docs/scaling.md shows it: CPU and wall seconds per stage per rank."""
    ranks = res["ranks"]
    cpu, wall = res["cpu_seconds_per_stage_per_rank"], res["seconds_per_stage_per_rank"]
    ny, nx = res["shape"]
    m = res["machine"]
    rr = res["read_remap_benchmark"]
    lines = [f"{nx} × {ny} px ({res['pixels'] / 1e9:.1f} Gpx) on {ranks} ranks, {res['format']} "
             f"tiles, chunks of {res['chunk_rows']} rows × {res.get('chunk_cols', nx)} columns "
             f"(`--chunk-mb {res['chunk_mb']:g}`), "
             f"{res['particles']['per_type']} particles per type in {res['particles']['files']} "
             f"files; load average {m['load_average_before'][0]:.1f} before, "
             f"{res['load_average_during'][0]:.1f} at the end of the still "
             f"({m['cpus']} cores, shared). **Wall {res['wall_seconds']:.0f} s** "
             f"({res['wall_seconds'] / 60:.1f} min).", "",
             "| stage | " + " | ".join(f"rank {r} CPU s (wall s)" for r in range(ranks)) + " |",
             "|---|" + "---|" * ranks]
    for stage in SHOWN:
        if stage in cpu and max(wall[stage]) > 0:
            lines.append(f"| {stage} | " + " | ".join(
                f"{cpu[stage][r]:.1f} ({wall[stage][r]:.1f})" for r in range(ranks)) + " |")
    lines.append("| **all** | " + " | ".join(
        f"**{sum(v[r] for v in cpu.values()):.0f}** ({sum(v[r] for v in wall.values()):.0f})"
        for r in range(ranks)) + " |")
    px = [rows * nx for rows in res["rows_rendered_per_rank"]]
    path = [sum(cpu[s][r] for s in ("colour", "points", "8-bit", "tiles")) for r in range(ranks)]
    lines += ["", "| per rank | " + " | ".join(f"rank {r}" for r in range(ranks)) + " |",
              "|---|" + "---|" * ranks,
              "| rows rendered (stripe + halo) | " + " | ".join(
                  str(v) for v in res["rows_rendered_per_rank"]) + " |",
              "| records received | " + " | ".join(
                  str(v) for v in res["particles_per_stripe"]) + " |",
              "| per-pixel path (colour + points + 8-bit + tiles), px per CPU s | " + " | ".join(
                  f"{p / max(c, 1e-9):.3g}" for p, c in zip(px, path)) + " |",
              "| raster, px per CPU s | " + " | ".join(
                  f"{p / max(c, 1e-9):.3g}" for p, c in zip(px, cpu["raster"])) + " |",
              "| peak RSS (MiB) | " + " | ".join(
                  f"{v:.0f}" for v in res["peak_rss_mib_per_rank"]) + " |", "",
              f"{res['tiles']} tiles ({res['tile_bytes'] / 1e6:.0f} MB), η = {res['eta']:.3f}. "
              "Read + remap (" + ", ".join(f"{v} of type {k}" for k, v in
                                           rr["particles_by_type"].items()) + " particles, "
              f"{sum(rr['records_by_type'].values())} records, one thread): "
              f"{rr['particles_per_cpu_s']:.3g} particles per CPU second "
              f"({rr['read_particles_per_cpu_s']:.3g} reading, "
              f"{rr['remap_particles_per_cpu_s']:.3g} remapping). Exchange: "
              f"{res['exchange_microbenchmark']['seconds_per_record_per_rank'] * 1e9:.0f} ns per "
              "record per rank."]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", default="60000x100000", help="NYxNX of the still")
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--n", type=int, default=64, help="particles per type = n^3")
    ap.add_argument("--files", type=int, default=8)
    ap.add_argument("--format", default="jpg", choices=("jpg", "png"))
    ap.add_argument("--accuracy", default="default")
    ap.add_argument("--chunk-mb", type=float, default=3072.0,
                    help="rows rendered at once per rank (tall chunks amortise each particle's "
                    "per-window raster set-up)")
    ap.add_argument("--read-n", type=int, default=128,
                    help="particles per type = n^3 of the read + remap benchmark")
    ap.add_argument("--work", default="/tmp/gaepsi_huge_bench", help="work folder (tiles, data)")
    ap.add_argument("--keep", action="store_true", help="keep the tiles")
    ap.add_argument("--docs", action="store_true",
                    help="write the table into docs/scaling.md (the full run's figures)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "huge.json"))
    ap.add_argument("--exchange-worker", nargs=3, metavar=("N", "REPEATS", "OUT"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.exchange_worker:
        n, repeats, out = args.exchange_worker
        exchange_worker(int(n), int(repeats), out)
        return 0

    sys.path.insert(0, str(ROOT))
    from pipeline import scene as scene_mod, synthetic
    from pipeline.geometry import parse_shape
    ny, nx = parse_shape(args.shape)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    (work / "bench.yaml").write_text(SCENE)
    load0 = os.getloadavg()
    t = time.perf_counter()
    data = work / f"u{args.n}x{args.files}"
    snap = synthetic.universe(data, scene_mod.load(work / "bench.yaml").needs(), n=args.n,
                              snapshots=1, nfiles=args.files, workers=1)[0]
    t_synth = time.perf_counter() - t
    print(f"synthetic universe: {snap} ({args.files} files, {t_synth:.1f} s)", flush=True)

    common = [snap, "--scene", work / "bench.yaml", "--matrix", MATRIX, "--format", args.format,
              "--accuracy", args.accuracy]
    small = f"{max(1, ny // 100)}x{max(1, nx // 100)}"
    mpiexec(args.ranks, "-m", "pipeline", "huge", *common, "--shape", small,
            "--out", work / "ref.dzi", "--limits-out", work / "limits.json", "--quiet")
    print(f"limits from a {small} render: {(work / 'limits.json').read_text().strip()}", flush=True)

    still = work / "still.dzi"
    wall, _ = mpiexec(args.ranks, "-m", "pipeline", "huge", *common, "--shape", args.shape,
                      "--chunk-mb", args.chunk_mb,
                      "--limits", work / "limits.json", "--out", still,
                      "--report", work / "still.huge.json", log=work / "still.log")
    load_during = os.getloadavg()
    report = json.loads((work / "still.huge.json").read_text())
    files = list((work / "still_files").rglob(f"*.{args.format}"))
    disk = sum(p.stat().st_size for p in files)
    print((work / "still.log").read_text()[-3000:], flush=True)

    ex_out = work / "exchange.json"
    mpiexec(args.ranks, __file__, "--exchange-worker", 1_000_000, 3, ex_out)
    ex = json.loads(ex_out.read_text())
    # read + remap per particle: the still's particles are too few to time them (its stages
    # last milliseconds), so the same stages run on a 128^3-per-type universe, one thread
    rr_out = work / "read_remap.json"
    subprocess.run([str(VENV / "python"), str(ROOT / "bench" / "huge_read_bench.py"), "--n",
                    str(args.read_n), "--files", str(args.files), "--shape", args.shape,
                    "--work", str(work / "read_bench"), "--out", str(rr_out)], check=True,
                   cwd=ROOT)
    read_remap = json.loads(rr_out.read_text())
    supports = gas_supports(snap, work / "bench.yaml", (ny, nx))

    pixels = ny * nx
    per_rank_busy = [sum(report["seconds_per_rank"][s][r] for s in
                         ("raster", "colour", "points", "tiles")) for r in range(args.ranks)]
    result = {
        "what": "pipeline huge: one still streamed into Deep Zoom tiles by MPI stripes",
        "machine": {"cpus": os.cpu_count(), "memory_gib": round(os.sysconf("SC_PAGE_SIZE")
                    * os.sysconf("SC_PHYS_PAGES") / 2**30, 1),
                    "load_average_before": load0, "load_average_after": os.getloadavg(),
                    "note": "shared by several concurrent jobs; figures are this run's"},
        "shape": [ny, nx], "pixels": pixels, "ranks": args.ranks,
        "particles": {"n": args.n, "per_type": args.n ** 3, "files": args.files},
        "format": args.format, "accuracy": args.accuracy, "matrix": MATRIX,
        "chunk_mb": args.chunk_mb,
        "wall_seconds": round(wall, 1),
        "seconds_per_stage_per_rank": report["seconds_per_rank"],
        "seconds_per_stage_max": report["seconds_max"],
        "peak_rss_mib_per_rank": report["peak_rss_mib_per_rank"],
        "peak_rss_mib_max": max(report["peak_rss_mib_per_rank"]),
        "full_frame_float_gib": round(pixels * (8 + 16 + 12) / 2**30, 1),
        "full_frame_rgb8_gib": round(pixels * 3 / 2**30, 1),
        "eta": report["eta"], "eta_equal_stripes": report["eta_equal_stripes"],
        "stripes": report["stripes"], "particles_per_stripe": report["particles_per_stripe"],
        "tiles": len(files), "tile_bytes": disk,
        "tiles_per_second_per_rank": round(len(files) / max(1e-9, max(
            report["seconds_per_rank"]["tiles"])) / args.ranks, 1),
        "megapixels_per_second_per_rank": round(pixels / args.ranks / max(per_rank_busy) / 1e6, 3),
        "exchange_microbenchmark": ex,
        "read_remap_benchmark": read_remap,
        "cpu_seconds_per_stage_per_rank": report["cpu_seconds_per_rank"],
        "rows_rendered_per_rank": rows_rendered(report, ny),
        **dict(zip(("chunk_rows", "chunk_cols"),
                   chunk_shape(work / "bench.yaml", (ny, nx), args.chunk_mb, report))),
        "particles_by_type_per_rank": report.get("particles_by_type_per_rank"),
        "gas_support_px_quantiles": supports,
        "load_average_during": load_during,
        "synthetic_seconds": round(t_synth, 1),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: result[k] for k in ("shape", "wall_seconds", "seconds_per_stage_max",
                                             "peak_rss_mib_max", "eta", "tiles",
                                             "megapixels_per_second_per_rank")}, indent=1))
    print(f"exchange: {ex['seconds_per_record_per_rank'] * 1e9:.0f} ns per record per rank "
          f"({ex['bytes_per_second_per_rank'] / 1e6:.0f} MB/s per rank)")
    print(f"wrote {args.out}")
    text = table(result)
    Path(args.out).with_suffix(".md").write_text(text + "\n")
    print(text)
    if args.docs:
        sys.path.insert(0, str(ROOT / "bench"))
        from raster_common import write_doc_section
        write_doc_section(ROOT / "docs" / "scaling.md", "huge_bench", text)
    if not args.keep:
        shutil.rmtree(work / "still_files", ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
