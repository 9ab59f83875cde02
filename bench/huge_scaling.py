"""The terapixel plan on paper: what MassiveBlack and E5 would cost, from rates measured here.

    .venv/bin/python bench/huge_scaling.py [--quick]      # after bench/huge_bench.py

The raster's cost is modelled from rates of the current core measured in this run (one thread,
CPU seconds), as the coarse levels make it (docs/accuracy.md, "Coarse levels"): a particle's
cost is bounded whatever its support, so

    raster core-s = N · E[t_particle(hp; R)] + P · t_pixel(top; R)

* t_particle(hp; R): the marginal CPU cost of one particle of support hp pixels, whole inside
  the plane, when the plane is rendered in row windows of R rows as the job renders it (huge
  mode's chunks, `pipeline raster`'s bands), each window given the particles whose reach
  (pipeline.raster.reach) meets it: the particle's set-up is paid once per window it meets;
* t_pixel(top; R): the fixed cost per plane pixel of those windows with coarse levels 1..top in
  use: the fine plane alone (top = 0), then each level's zeroing and prolongation (per level k,
  reported per plane pixel);
* hp follows from c, N and P: c = N π ⟨hp²⟩ / P, log-normal with ``sigma_ln`` (ASSUMPTIONS);
  E[.] integrates the measured curve (log-log interpolation) over it; top is the level of the
  largest of N particles.

The other per-core rates come from bench/results/huge.json (bench/huge_bench.py: colour +
compositing/points + 8-bit conversion + tiles per pixel, remap per particle, the particle
exchange per record); the assumptions (network and file-system bandwidths, cores per node,
the frames' shapes and chunking, η, the supports' spread) are in ``ASSUMPTIONS`` and
docs/scaling.md. Writes bench/results/huge_scaling.json and bench/results/huge_scaling.md (the
tables docs/scaling.md shows) and prints them.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from raster_common import (machine, particle_cost, render_windows,  # noqa: E402
                           write_doc_section)

from pipeline.raster import PRESETS  # noqa: E402

ASSUMPTIONS = {
    "cores_per_node": 64,
    "node_network_GB_s": 10.0,        # effective injection bandwidth per node (InfiniBand class)
    "filesystem_GB_s": 20.0,          # aggregate parallel file-system read bandwidth
    "eta": 1.2,                       # max/mean particles per stripe after balancing
    "sigma_ln": 0.5,                  # spread of the supports in pixels (log-normal)
    "accuracy": "default",
    "massiveblack": {"particles": 65e9, "gas_fraction": 0.5, "pixels": 1.16e12,
                     "aspect": 5 / 3,          # width : height, as bench/huge_bench.py's still
                     "sph_layers": 1,          # gas density (the paper's still)
                     "chunk_mb": 2048.0,       # pipeline huge --chunk-mb default
                     "bytes_on_disk": 3e12, "files": 8192,
                     "bytes_read_per_gas_particle": 20, "record_bytes": 40},
    "e5": {"frames": 1367, "shape": [20480, 36570], "particles_per_frame": 1e8,
           "bytes_read_per_particle": 20},
    "paper_table2": {"pixels": 1.16e12, "hours": 10.1, "cores": 1344, "eta": 1.56},
}
C_VALUES = [8.45, 100.0, 386.0, 1000.0]   # 8.45: huge_bench's slab; 386: the paper's Table 2
SUPPORTS = [0.3, 1.0, 3.0, 10.0, 20.0, 30.0, 60.0, 100.0, 200.0, 400.0, 1000.0]


# ------------------------------------------------------------------------ the job's row windows
GAS_DENSITY = SimpleNamespace(raster_quantities=lambda: {0: []})   # a scene of one density layer


def huge_chunk_shape(ny: int, nx: int, chunk_mb: float, ranks: int,
                     scene=GAS_DENSITY, whole_rows: bool = False) -> tuple:
    """(rows, columns) of a chunk of `pipeline huge` (pipeline.huge.stripe.Stripe.chunk_shape:
    rows × columns, about ``chunk_mb``, as square as the tile alignment allows) on an ny × nx
    still over ``ranks`` ranks (their local levels as the job picks them, 254 px tiles) for
    ``scene`` (default: gas density alone, the paper's still); ``whole_rows``: as huge mode
    made them before issue 24 item 2, whole rows of ``chunk_mb``."""
    from pipeline.huge.stripe import Stripe, TileLayout, auto_local_levels
    layout = None if whole_rows else TileLayout(254, 1, "jpeg", 90,
                                                auto_local_levels(ny, 254, ranks))
    stripe = Stripe(scene, SimpleNamespace(shape=(ny, nx)), (0, 1), {}, {}, chunk_mb=chunk_mb,
                    layout=layout)
    return stripe.chunk_shape()


def raster_band_rows(nx: int, channels: int = 1) -> int:
    """Rows per band of `pipeline raster` (pipeline.stages.raster.run) at nx columns."""
    from pipeline.stages.raster import BAND_BYTES
    return max(64, BAND_BYTES // (nx * 12 * channels) // 64 * 64)


def pixel_cost(rows: int, top_max: int, repeat: int = 2) -> dict:
    """Fixed CPU seconds per plane pixel of rendering in windows of `rows` rows with coarse
    levels 1..top in use (one far-away particle per level keeps each level in every window):
    the fine plane alone, then what each level adds."""
    S = PRESETS[ASSUMPTIONS["accuracy"]].coarse_support
    nx, ny = 4096, max(2048, 4 * rows)
    ny = min(ny, max(rows, (1 << 25) // nx * 2))         # at most 64 Mpx per measurement
    px = nx * ny
    out, prev = [], None
    for top in range(0, top_max + 1):
        hp = np.array([1.0] + [S * 2 ** k * 1.4 for k in range(1, top + 1)])
        x = np.array([nx / 2] + [-20.0 * v for v in hp[1:]])   # outside: only the level is paid
        y, m = np.full(len(hp), ny / 2), np.ones(len(hp))
        t = min(render_windows(x, y, hp, m, (ny, nx), rows, ASSUMPTIONS["accuracy"], select=False)
                for _ in range(repeat))
        out.append({"top": top, "ns_per_plane_pixel": t / px * 1e9,
                    "level_adds_ns_per_plane_pixel": None if prev is None else (t - prev) / px * 1e9})
        prev = t
    return {"rows": rows, "plane": [ny, nx], "by_top": out}


def raster_rates(windows: dict, quick: bool) -> dict:
    """The raster's measured rates for each job's window height (one thread, CPU)."""
    rng = np.random.default_rng(5)
    sizes = SUPPORTS[::2] if quick else SUPPORTS
    out = {}
    for job, rows in windows.items():
        print(f"raster rates for {job} (windows of {rows} rows, one thread, CPU):", flush=True)
        curve = []
        for hp in sizes:
            c = particle_cost(hp, ASSUMPTIONS["accuracy"], rows, rng, budget=0.1 if quick else 0.3)
            curve.append(c)
            print(f"  support {hp:7.1f} px: {c['us_per_particle']:8.3f} us per particle "
                  f"({c['particles']} particles, {c['plane'][1]}x{c['plane'][0]})", flush=True)
        pix = pixel_cost(rows, 4 if quick else 7)
        for p in pix["by_top"]:
            add = p["level_adds_ns_per_plane_pixel"]
            print(f"  levels 1..{p['top']}: {p['ns_per_plane_pixel']:6.2f} ns per plane pixel"
                  + ("" if add is None else f" (level {p['top']} adds {add:.2f})"), flush=True)
        out[job] = {"rows": rows, "per_particle": curve, "per_pixel": pix}
    return out


# ----------------------------------------------------------------------------- the cost model
def level_of(hp: float, S: float) -> int:
    """core/levels.h: 0 below 2S pixels, else floor(log2(hp / S))."""
    return 0 if hp < 2 * S else int(math.floor(math.log2(hp / S)))


def raster_core_seconds(rates: dict, n: float, pixels: float, c: float) -> dict:
    """N · E[t_particle(hp)] + P · t_pixel(top) at c contributions per pixel (hp log-normal)."""
    sig = ASSUMPTIONS["sigma_ln"]
    hp_rms = math.sqrt(c * pixels / (math.pi * n))
    median = hp_rms / math.exp(sig * sig)
    hs = np.array([p["support_px"] for p in rates["per_particle"]])
    ts = np.array([max(p["us_per_particle"], 1e-4) for p in rates["per_particle"]]) * 1e-6
    z, w = np.polynomial.hermite_e.hermegauss(40)          # E over a standard normal
    hp = median * np.exp(sig * z)
    t = np.exp(np.interp(np.log(hp), np.log(hs), np.log(ts)))
    t_particle = float(np.sum(w * t) / np.sum(w))
    S = PRESETS[ASSUMPTIONS["accuracy"]].coarse_support
    z_max = math.sqrt(2 * math.log(max(n, 2.0)))           # the largest of n normal deviates
    by_top = rates["per_pixel"]["by_top"]
    top = min(level_of(median * math.exp(sig * z_max), S), by_top[-1]["top"])
    t_pixel = by_top[top]["ns_per_plane_pixel"] * 1e-9
    return {"c": c, "median_support_px": median, "rms_support_px": hp_rms, "top_level": top,
            "t_particle_us": t_particle * 1e6, "t_pixel_ns": t_pixel * 1e9,
            "particles_core_s": n * t_particle, "pixels_core_s": pixels * t_pixel,
            "core_s": n * t_particle + pixels * t_pixel}


E5_PIXEL_STAGES = ("colormap", "composite", "pyramid")   # limits: once, on the last snapshot


PIXEL_STAGES = ("colour", "points", "8-bit", "tiles")   # huge mode's per-pixel path


def rates(huge: dict, frame: dict | None, video: dict | None = None) -> dict:
    """The other per-core rates, all CPU seconds: bench/huge_bench.py's run (huge.json: the
    per-pixel path's stages per pixel rendered, slower rank; the coarse levels; its read + remap
    benchmark; the exchange), bench/e5_frame_bench.py's (each stage command on one E5 frame) for
    E5's per-pixel stages where it has them (else huge mode's), and bench/video_row_bench.py's
    video job on an E5-width row (``video``) for the Time Machine's videos."""
    ranks = huge["ranks"]
    cpu = huge["cpu_seconds_per_stage_per_rank"]
    nx = huge["shape"][1]
    rendered = huge["rows_rendered_per_rank"]
    # per pixel rendered (stripe + halo), CPU seconds of each rank, the slower rank's rate
    pixel_s = max(sum(cpu[s][r] for s in PIXEL_STAGES) / (rendered[r] * nx)
                  for r in range(ranks)) + sum(cpu["coarse"]) / huge["pixels"]
    rr = huge["read_remap_benchmark"]
    e5_pixel_s, e5_source = pixel_s, "bench/results/huge.json (colour, points, 8-bit, tiles)"
    if frame and all(k in frame.get("stages", {}) for k in E5_PIXEL_STAGES):
        e5_pixel_s = sum(frame["stages"][k]["cpu_s"] for k in E5_PIXEL_STAGES) / frame["pixels"]
        e5_source = "bench/results/e5_frame.json (CPU s of " + ", ".join(E5_PIXEL_STAGES) + ")"
    return {
        "pixel_seconds_per_core": pixel_s,
        "e5_pixel_seconds_per_core": e5_pixel_s,
        "e5_pixel_source": e5_source,
        "pixel_stages": PIXEL_STAGES,
        "pixel_stages_px_per_cpu_s": 1.0 / pixel_s,
        # read + remap of every type, charged per gas particle (the model's N)
        "remap_seconds_per_particle_per_core":
            (rr["read_cpu_s"] + rr["remap_cpu_s"]) / rr["gas_particles"],
        "remap_deposits_per_particle": sum(rr["records_by_type"].values())
            / sum(rr["particles_by_type"].values()),
        "exchange_seconds_per_record_per_core":
            huge["exchange_microbenchmark"]["seconds_per_record_per_rank"],
        "tiles_per_second_per_core": huge["tiles_per_second_per_rank"],
        "peak_rss_mib_per_rank": huge["peak_rss_mib_max"],
        "load_average_of_that_run": huge.get("machine", {}).get("load_average_before"),
        "video_seconds_per_video_pixel": video["seconds_per_video_pixel"] if video else None,
        "video_tile_stride": video.get("tile_stride", 4) if video else 4,
        "video_job": {k: video[k] for k in ("encoders", "cpu_s_reading", "cpu_s_encoding")}
        if video else None,
        "video_source": video_source("video_row.json", video) if video else None,
    }


def video_source(name: str, video: dict) -> str:
    """How a video_row_bench result names its run in the tables."""
    return (f"bench/results/{name} ({video['preset']}, CRF {video['crf']}, tile stride "
            f"{video.get('tile_stride', 4)}, {video['encoders']} encoders per batch, "
            f"{video['videos']} videos x {video['frames']} frames of a "
            f"{video['level_width']}-wide level)")


# other measured video jobs (bench/video_row_bench.py --tile-stride / --encoders): E5's videos
# at each, beside the default's
VIDEO_VARIANTS = ("video_row_encoders8.json", "video_row_stride1.json")


def e5_video_variants(r: dict, e5_default: dict, a: dict) -> list:
    """E5 at c = 386 with each measured video job in place of the default's: the videos' core-
    hours and the total (frames as in e5_default)."""
    out = []
    for name in VIDEO_VARIANTS:
        path = RESULTS / name
        if not path.exists():
            continue
        v = json.loads(path.read_text())
        px = e5_video_pixels_per_frame(v.get("tile_stride", 4))
        hours = a["e5"]["frames"] * px * v["seconds_per_video_pixel"] / 3600
        out.append({"source": video_source(name, v), "tile_stride": v.get("tile_stride", 4),
                    "encoders": v["encoders"], "preset": v["preset"], "crf": v["crf"],
                    "seconds_per_video_pixel": v["seconds_per_video_pixel"],
                    "cpu_s_reading": v["cpu_s_reading"], "cpu_s_encoding": v["cpu_s_encoding"],
                    "video_pixels_per_frame": px, "videos_core_hours": hours,
                    "core_hours": e5_default["core_hours"] - e5_default["videos_core_hours"]
                    + hours})
    return out


def massiveblack(r: dict, raster: dict, a: dict, c: float, nodes: int) -> dict:
    mb, cores = a["massiveblack"], nodes * a["cores_per_node"]
    gas = mb["particles"] * mb["gas_fraction"]
    ras = raster_core_seconds(raster, gas, mb["pixels"], c)
    pixels = mb["pixels"] * r["pixel_seconds_per_core"]
    remap = gas * r["remap_seconds_per_particle_per_core"]
    # each particle crosses the network about once (stripes are much taller than kernels)
    exchange_cpu = gas * r["exchange_seconds_per_record_per_core"]
    exchange_net = gas * mb["record_bytes"] / (nodes * a["node_network_GB_s"] * 1e9)
    read = gas * mb["bytes_read_per_gas_particle"] / (a["filesystem_GB_s"] * 1e9)
    compute = (ras["core_s"] + pixels + remap + exchange_cpu) / cores * a["eta"]
    wall = compute + exchange_net + read
    return {"nodes": nodes, "cores": cores, "c": c, "wall_hours": wall / 3600,
            "core_hours": wall * cores / 3600, "raster": ras,
            "split_core_hours": {"raster": ras["core_s"] * a["eta"] / 3600,
                                 "pixels": pixels * a["eta"] / 3600,
                                 "remap+exchange": (remap + exchange_cpu) * a["eta"] / 3600
                                 + exchange_net * cores / 3600,
                                 "read": read * cores / 3600}}


def e5(r: dict, raster: dict, a: dict, c: float, nodes: int) -> dict:
    e, cores = a["e5"], nodes * a["cores_per_node"]
    px = e["shape"][0] * e["shape"][1]
    ras = raster_core_seconds(raster, e["particles_per_frame"], px, c)
    pixels = px * r["e5_pixel_seconds_per_core"]
    remap = e["particles_per_frame"] * r["remap_seconds_per_particle_per_core"]
    per_frame = ras["core_s"] + pixels + remap
    read = e["frames"] * e["particles_per_frame"] * e["bytes_read_per_particle"] \
        / (a["filesystem_GB_s"] * 1e9)
    videos = e5_video_pixels_per_frame(r.get("video_tile_stride", 4)) \
        * (r["video_seconds_per_video_pixel"] or 0.0)
    core_s = e["frames"] * (per_frame + videos)
    # frames first (a frame per core at a time), then the video jobs (one per level row)
    wall = max(e["frames"] * per_frame / cores, np.ceil(e["frames"] / cores) * per_frame) \
        + e["frames"] * videos / cores + read
    return {"nodes": nodes, "cores": cores, "c": c, "core_seconds_per_frame": per_frame + videos,
            "raster": ras, "split_core_seconds_per_frame": {"raster": ras["core_s"],
                                                            "pixels": pixels, "remap": remap,
                                                            "videos": videos},
            "frames_core_hours": e["frames"] * per_frame / 3600,
            "videos_core_hours": e["frames"] * videos / 3600,
            "wall_hours": wall / 3600, "core_hours": core_s / 3600 + read * cores / 3600}


def e5_video_pixels_per_frame(tile_stride: int = 4) -> float:
    """Video pixels per frame of the E5 Time Machine (pipeline.video.Layout: every level's rows
    × columns of 1424 × 800 videos at ``tile_stride``, 4 by default)."""
    from pipeline.video import Layout
    width = ASSUMPTIONS["e5"]["shape"][1]
    height = ASSUMPTIONS["e5"]["shape"][0]
    lay = Layout(width, height, tile_stride=tile_stride)
    return float(sum(i["rows"] * i["cols"] for i in lay.level_info)
                 * lay.video_width * lay.video_height)


def huge_bench_check(huge: dict, r: dict, raster: dict) -> dict:
    """The model against bench/huge_bench.py's still (the run the rates come from): per rank,
    its deposits at the still's supports (gas_support_px_quantiles) through the raster curve of
    its own chunk height, its rendered pixels at the fixed cost and the per-pixel path's rate,
    its share of read + remap and the exchange; the slower rank against the measured wall and
    that rank's CPU seconds."""
    hs = np.array([p["support_px"] for p in raster["per_particle"]])
    ts = np.array([max(p["us_per_particle"], 1e-4) for p in raster["per_particle"]]) * 1e-6
    q = huge["gas_support_px_quantiles"]
    mid = np.sqrt(np.maximum(np.array(q[:-1]), 1e-3) * np.maximum(np.array(q[1:]), 1e-3))
    t_particle = float(np.mean(np.exp(np.interp(np.log(mid), np.log(hs), np.log(ts)))))
    S = PRESETS[ASSUMPTIONS["accuracy"]].coarse_support
    by_top = raster["per_pixel"]["by_top"]
    top = min(level_of(q[-1], S), by_top[-1]["top"])
    nx = huge["shape"][1]
    ranks = huge["ranks"]
    n_all = huge["particles"]["per_type"]
    out = []
    for rank in range(ranks):
        deposits = int(huge["particles_by_type_per_rank"][rank].get("0", 0))
        px = huge["rows_rendered_per_rank"][rank] * nx
        parts = {"raster_particles": deposits * t_particle,
                 "raster_pixels": px * by_top[top]["ns_per_plane_pixel"] * 1e-9,
                 "pixel_path": px * (r["pixel_seconds_per_core"]),
                 "read_remap": n_all / ranks * r["remap_seconds_per_particle_per_core"],
                 "exchange": huge["particles_per_stripe"][rank]
                 * r["exchange_seconds_per_record_per_core"]}
        cpu = huge["cpu_seconds_per_stage_per_rank"]
        measured = sum(v[rank] for v in cpu.values())
        out.append({"rank": rank, "deposits": deposits, "pixels": px, "model_s": parts,
                    "model_total_s": sum(parts.values()), "measured_cpu_s": measured,
                    "measured_raster_cpu_s": cpu["raster"][rank]})
    worst = max(out, key=lambda o: o["model_total_s"])
    return {"t_particle_us": t_particle * 1e6, "top_level": top, "ranks": out,
            "model_s": worst["model_total_s"], "measured_wall_s": huge["wall_seconds"],
            "measured_cpu_s_slower_rank": max(o["measured_cpu_s"] for o in out),
            "model_over_wall": worst["model_total_s"] / huge["wall_seconds"],
            "model_over_cpu": worst["model_total_s"] / max(o["measured_cpu_s"] for o in out),
            "model_raster_over_measured": (worst["model_s"]["raster_particles"]
                                           + worst["model_s"]["raster_pixels"])
            / max(1e-9, worst["measured_raster_cpu_s"])}


def e5_real_frame_check(raster_e5: dict) -> dict | None:
    """The model against bench/e5_raster_bench.py's measured frame (its own supports)."""
    path = RESULTS / "e5_raster.json"
    if not path.exists():
        return None
    res = json.loads(path.read_text())
    q = res.get("frame", {}).get("support_px_quantiles")
    if not q or "ours" not in res.get("stage", {}):
        return None
    ny, nx = res["shape"]
    hs = np.array([p["support_px"] for p in raster_e5["per_particle"]])
    ts = np.array([max(p["us_per_particle"], 1e-4) for p in raster_e5["per_particle"]]) * 1e-6
    mid = np.sqrt(np.array(q[:-1]) * np.array(q[1:]))      # 100 equal-count bins
    t_particle = float(np.mean(np.exp(np.interp(np.log(mid), np.log(hs), np.log(ts)))))
    S = PRESETS[ASSUMPTIONS["accuracy"]].coarse_support
    by_top = raster_e5["per_pixel"]["by_top"]
    top = min(level_of(q[-1], S), by_top[-1]["top"])
    n = res["frame"]["deposits"]
    model = n * t_particle + ny * nx * by_top[top]["ns_per_plane_pixel"] * 1e-9
    return {"frame": f"{nx}x{ny}", "deposits": n, "model_core_s": model,
            "measured_stage_cpu_s": res["stage"]["ours"]["cpu_s"],
            "measured_core_cpu_s": res.get("core_same_deposits", {}).get("ours", {}).get("cpu_s"),
            "measured_core_cpu_s_one_thread":
                res.get("core_same_deposits", {}).get("ours", {}).get("cpu_s_one_thread"),
            "cut_by_the_frame_edges": res["frame"].get("cut_by_the_frame_edges"),
            "measured_threads": res["threads"],
            "note": "model: one thread, windows of the E5 job's band height; measured: the "
                    "whole raster stage (reading, periodic images, writing the maps too)"}


def calibrate(mbs: list, e5s: list, check: dict | None, a: dict) -> dict | None:
    """The c = 386 totals with the raster's part scaled by the real E5 frame's measured / model
    ratio (the core alone, one thread): what the model leaves out (deposits cut by the frame's
    edges, the tiles' and levels' overheads) charged to MassiveBlack and E5 alike."""
    if not check or not check.get("measured_core_cpu_s_one_thread"):
        return None
    f = check["measured_core_cpu_s_one_thread"] / check["model_core_s"]
    mb = [m for m in mbs if m["c"] == 386.0 and m["cores"] == a["paper_table2"]["cores"]]
    e = [m for m in e5s if m["c"] == 386.0]
    if not mb or not e:
        return None
    mb, e = mb[0], e[0]
    e5_raster_h = e["split_core_seconds_per_frame"]["raster"] * a["e5"]["frames"] / 3600
    return {"factor": f,
            "massiveblack_core_hours": mb["core_hours"] + (f - 1) * mb["split_core_hours"]["raster"],
            "massiveblack_raster_core_hours": f * mb["split_core_hours"]["raster"],
            "e5_core_hours": e["core_hours"] + (f - 1) * e5_raster_h,
            "e5_raster_core_hours": f * e5_raster_h}


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--huge", default=str(RESULTS / "huge.json"), help="bench/huge_bench.py output")
    ap.add_argument("--quick", action="store_true", help="fewer supports and levels")
    ap.add_argument("--reuse", action="store_true",
                    help="take the raster rates from bench/results/huge_scaling.json (measured "
                         "by an earlier run) and recompute the model and the tables only")
    ap.add_argument("--no-docs", action="store_true", help="leave docs/scaling.md alone")
    args = ap.parse_args(argv)
    huge = json.loads(Path(args.huge).read_text())
    a = ASSUMPTIONS
    mb = a["massiveblack"]
    mb_nx = int(round(math.sqrt(mb["pixels"] * mb["aspect"])))
    mb_chunk = huge_chunk_shape(int(round(mb["pixels"] / mb_nx)), mb_nx, mb["chunk_mb"],
                                a["paper_table2"]["cores"])
    # MassiveBlack's chunks as huge mode makes them (rows x columns), and as it made them before
    # (issue 24 item 2: whole rows of --chunk-mb), for the same-run comparison
    mb_rows = huge_chunk_shape(1, mb_nx, mb["chunk_mb"], 1, whole_rows=True)[0]
    windows = {"massiveblack": mb_chunk[0],
               "massiveblack_whole_rows": mb_rows,
               "e5": raster_band_rows(a["e5"]["shape"][1]),
               "huge_bench": huge["chunk_rows"]}
    t0 = time.process_time()
    if args.reuse:
        old = json.loads((RESULTS / "huge_scaling.json").read_text())
        raster, info, measured = old["raster_rates"], old["machine"], old["measured_cpu_s"]
        assert old["windows_rows"] == windows, "the windows changed: measure again"
    else:
        raster, measured = raster_rates(windows, args.quick), None
        info = machine()
    frame_path = RESULTS / "e5_frame.json"
    video_path = RESULTS / "video_row.json"
    r = rates(huge, json.loads(frame_path.read_text()) if frame_path.exists() else None,
              json.loads(video_path.read_text()) if video_path.exists() else None)
    mbs = [massiveblack(r, raster["massiveblack"], a, c, n) for c in C_VALUES
           for n in (21, 128)]
    e5s = [e5(r, raster["e5"], a, c, n) for c in C_VALUES for n in (16, 128)]
    bench_check = huge_bench_check(huge, r, raster["huge_bench"])
    check = e5_real_frame_check(raster["e5"])
    calibrated = calibrate(mbs, e5s, check, a)
    paper = a["paper_table2"]
    out = {"machine": info, "measured_cpu_s": measured or time.process_time() - t0,
           "method": "raster: rates of this checkout's core measured in this run (one thread, "
                     "CPU seconds); other rates: bench/results/huge.json and e5_frame.json",
           "windows_rows": windows, "massiveblack_width_px": mb_nx, "raster_rates": raster,
           "rates": r, "assumptions": a, "massiveblack": mbs,
           "massiveblack_chunk": {"rows": mb_chunk[0], "columns": mb_chunk[1]}, "e5": e5s,
           "e5_video_pixels_per_frame": e5_video_pixels_per_frame(r["video_tile_stride"]),
           "e5_video_variants_at_c386": e5_video_variants(
               r, next(m for m in e5s if m["c"] == 386.0 and m["nodes"] == 16), a),
           "huge_bench_check": bench_check, "huge_shape": huge["shape"],
           "e5_real_frame_check": check, "calibrated_at_c386": calibrated,
           "paper_core_hours": paper["hours"] * paper["cores"]}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "huge_scaling.json").write_text(json.dumps(out, indent=2) + "\n")
    text = report(out)
    (RESULTS / "huge_scaling.md").write_text(f"# MassiveBlack and E5 from measured rates "
                                             f"(bench/huge_scaling.py)\n\n{text}")
    print(text)
    print(f"wrote {RESULTS / 'huge_scaling.json'}, {RESULTS / 'huge_scaling.md'}")
    if not args.no_docs and not args.quick:
        write_doc_section(ROOT / "docs" / "scaling.md", "huge_scaling", text)
    return 0


def report(out: dict) -> str:
    """The tables of bench/results/huge_scaling.md and docs/scaling.md from the results."""
    a, r, raster, windows = out["assumptions"], out["rates"], out["raster_rates"], out["windows_rows"]
    mbs, e5s, check, mb_nx = out["massiveblack"], out["e5"], out["e5_real_frame_check"], \
        out["massiveblack_width_px"]
    paper = a["paper_table2"]
    info = out["machine"]
    lines = [f"Machine: {info['cpu']}, {info['cores']} cores, load {info['load_average'][0]:.1f}. "
             f"Raster rates: this run, one thread, CPU seconds, accuracy {a['accuracy']}; "
             f"windows of {windows['massiveblack']} rows (MassiveBlack, `pipeline huge` chunks of "
             f"rows × columns, {out.get('massiveblack_chunk', {}).get('columns', mb_nx)} columns "
             f"of {mb_nx}) and {windows['e5']} rows (E5, `pipeline raster` bands). "
             "Other rates: bench/results/huge.json (huge mode's per-pixel path — colour, "
             f"points, 8-bit, tiles — {r['pixel_stages_px_per_cpu_s']:.3g} px per CPU second; "
             f"read + remap {1 / r['remap_seconds_per_particle_per_core']:.3g} gas particles "
             "per CPU second; the exchange); E5's per-pixel stages: "
             f"{r['e5_pixel_source']}.\n",
             "**Raster cost per particle** (µs, CPU, one thread, whole inside the plane):\n",
             "| support (px) | " + " | ".join(f"{j} ({w} rows)" for j, w in windows.items()) + " |",
             "|---|" + "---|" * len(windows)]
    for i, p in enumerate(raster["e5"]["per_particle"]):
        lines.append(f"| {p['support_px']:g} | " + " | ".join(
            f"{raster[j]['per_particle'][i]['us_per_particle']:.3g}" for j in windows) + " |")
    lines += ["\n**Raster fixed cost per plane pixel** (ns, CPU, one thread), coarse levels 1..top "
              "in use:\n",
              "| top level | " + " | ".join(f"{j} ({w} rows)" for j, w in windows.items()) + " |",
              "|---|" + "---|" * len(windows)]
    for i, p in enumerate(raster["e5"]["per_pixel"]["by_top"]):
        lines.append(f"| {p['top']} | " + " | ".join(
            f"{raster[j]['per_pixel']['by_top'][i]['ns_per_plane_pixel']:.3g}" for j in windows)
            + " |")
    lines += ["\n**MassiveBlack** (3.25e10 gas particles, 1.16 Tpx; core-hours by part):\n",
              "| c | median hp (px) | nodes (cores) | wall [h] | core-hours | raster | of which "
              "particles | of which pixels | colour+points+8-bit+tiles | remap+exchange | read |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in mbs:
        s, ras = m["split_core_hours"], m["raster"]
        lines.append(f"| {m['c']:.3g} | {ras['median_support_px']:.0f} | {m['nodes']} "
                     f"({m['cores']}) | {m['wall_hours']:.2f} | **{m['core_hours']:.0f}** | "
                     f"{s['raster']:.1f} | {ras['particles_core_s'] * a['eta'] / 3600:.1f} | "
                     f"{ras['pixels_core_s'] * a['eta'] / 3600:.1f} | {s['pixels']:.1f} | "
                     f"{s['remap+exchange']:.1f} | {s['read']:.1f} |")
    lines.append(f"| paper, Table 2 | | {paper['cores']} cores | {paper['hours']} | "
                 f"{paper['hours'] * paper['cores']:.0f} | | | | | | |")
    video_px = out.get("e5_video_pixels_per_frame")
    lines += ["\n**E5** (1367 frames of 36570 × 20480, 1e8 particles each, and the Time "
              f"Machine's videos: {video_px:.3g} video pixels per frame, every level's 1424 × 800 "
              f"videos at tile stride {r.get('video_tile_stride', 4)}, at "
              f"{r.get('video_source') or 'no measured rate'}; "
              "core-s per frame by part):\n",
              "| c | median hp (px) | nodes (cores) | core-s per frame | raster | per-pixel stages "
              "| remap | videos | wall [h] | core-hours (frames + videos) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for m in e5s:
        s = m["split_core_seconds_per_frame"]
        lines.append(f"| {m['c']:.3g} | {m['raster']['median_support_px']:.0f} | {m['nodes']} "
                     f"({m['cores']}) | {m['core_seconds_per_frame']:.0f} | {s['raster']:.0f} | "
                     f"{s['pixels']:.0f} | {s['remap']:.0f} | {s.get('videos', 0):.0f} | "
                     f"{m['wall_hours']:.2f} | **{m['core_hours']:.0f}** "
                     f"({m.get('frames_core_hours', 0):.0f} + {m.get('videos_core_hours', 0):.0f}) |")
    goal = [m for m in mbs if m["c"] == 386.0 and m["cores"] == paper["cores"]]
    e5_goal = [m for m in e5s if m["c"] == 386.0 and m["nodes"] == 16]
    if goal and e5_goal:
        g, e = goal[0], e5_goal[0]
        floor_mb = g["core_hours"] - g["raster"]["particles_core_s"] * a["eta"] / 3600
        floor_e5 = e["core_hours"] - e["raster"]["particles_core_s"] * a["e5"]["frames"] / 3600
        lines.append(f"\n**At c = 386:** MassiveBlack {g['core_hours']:.0f} core-hours on "
                     f"{g['cores']} cores (goal ≤ 100; the paper's Table 2: "
                     f"{paper['hours'] * paper['cores']:,.0f}, "
                     f"{paper['hours'] * paper['cores'] / g['core_hours']:.0f}× more), of which "
                     f"the raster {g['split_core_hours']['raster']:.0f} and the per-pixel path "
                     f"{g['split_core_hours']['pixels']:.0f}; E5 "
                     f"{e['core_hours']:.0f} core-hours on {e['cores']} cores (goal ≤ 200), "
                     f"frames {e['frames_core_hours']:.0f} (of which the raster "
                     f"{e['split_core_seconds_per_frame']['raster'] * a['e5']['frames'] / 3600:.0f}) "
                     f"and videos {e['videos_core_hours']:.0f}.")
        lines.append(f"\n**The floor** (what no particle changes: the per-pixel stages, the "
                     "raster's fixed cost per pixel, read, remap and exchange, the videos; the "
                     f"core-hours as c → 0): MassiveBlack {floor_mb:.0f} core-hours, E5 "
                     f"{floor_e5:.0f}.")
        var = out.get("e5_video_variants_at_c386") or []
        if var:
            lines += [f"\n**E5's videos by video job** (c = 386, {e['cores']} cores; frames "
                      f"{e['frames_core_hours']:.0f} core-hours in each; the CPU s are those of "
                      "the bench's one row job of 10 frames):\n",
                      "| video job | tile stride | encoders per batch | CPU s reading | CPU s "
                      "encoding | video px per frame | videos [core-h] | E5 total [core-h] |",
                      "|---|---|---|---|---|---|---|---|",
                      f"| default: {r.get('video_source')} | {r['video_tile_stride']} | "
                      f"{r['video_job']['encoders']} | {r['video_job']['cpu_s_reading']:.1f} | "
                      f"{r['video_job']['cpu_s_encoding']:.1f} | {video_px:.3g} | "
                      f"{e['videos_core_hours']:.0f} | **{e['core_hours']:.0f}** |"]
            for v in var:
                lines.append(f"| {v['source']} | {v['tile_stride']} | {v['encoders']} | "
                             f"{v['cpu_s_reading']:.1f} | {v['cpu_s_encoding']:.1f} | "
                             f"{v['video_pixels_per_frame']:.3g} | {v['videos_core_hours']:.0f} | "
                             f"**{v['core_hours']:.0f}** |")
    hb = out.get("huge_bench_check")
    if hb:
        lines.append(f"\n**Check against the run the rates come from** (bench/huge_bench.py, "
                     f"{out['huge_shape'][1]} × {out['huge_shape'][0]} on {len(hb['ranks'])} ranks, "
                     f"chunks of {windows['huge_bench']} rows): the model gives the slower rank "
                     f"{hb['model_s']:.0f} CPU s (raster {hb['model_raster_over_measured']:.2f}× "
                     f"its measured raster); measured {hb['measured_cpu_s_slower_rank']:.0f} CPU s "
                     f"on that rank and {hb['measured_wall_s']:.0f} s wall: model / measured CPU "
                     f"= {hb['model_over_cpu']:.2f}, model / wall = {hb['model_over_wall']:.2f}.")
    if check:
        lines.append(f"\nModel check on the measured E5 frame ({check['frame']}, "
                     f"{check['deposits']} deposits, bench/results/e5_raster.json): model "
                     f"{check['model_core_s']:.1f} core-s of raster; measured "
                     + (f"{check['measured_core_cpu_s_one_thread']:.1f} CPU s for the core "
                        "alone on one thread, "
                        if check.get("measured_core_cpu_s_one_thread") else "")
                     + (f"{check['measured_core_cpu_s']:.1f} CPU s for the core alone and "
                        if check.get("measured_core_cpu_s") else "")
                     + f"{check['measured_stage_cpu_s']:.1f} CPU s for the whole stage "
                     f"({check['measured_threads']} threads; the stage also reads the "
                     "particles, makes their periodic images and writes the maps)"
                     + (f"; {check['cut_by_the_frame_edges']:.1%} of its deposits are cut by the "
                        "frame's edges, which the model leaves out" if
                        check.get("cut_by_the_frame_edges") is not None else "") + ".")
    cal = out.get("calibrated_at_c386")
    if cal:
        lines.append(f"\n**Calibrated by that frame** (the raster's part × {cal['factor']:.2f}, the "
                     "measured core over the model): MassiveBlack "
                     f"{cal['massiveblack_core_hours']:.0f} core-hours at c = 386 (raster "
                     f"{cal['massiveblack_raster_core_hours']:.0f}), E5 "
                     f"{cal['e5_core_hours']:.0f} (raster {cal['e5_raster_core_hours']:.0f}).")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
