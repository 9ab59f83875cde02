"""Issue 28, item 1: populations on a log scale against the exact preset.

    .venv/bin/python bench/log_population_bench.py [--no-write]

Maps of 256² (one thread per preset; exact on two threads): an isolated halo (tests/
test_raster_log.py's: density ~ r^-2, supports 2 + 0.8 r px), the shared SWIFT galaxy's gas
(../shared/data/swift_mw_galaxy.hdf5, 391 particles) and the shared AREPO piece's gas cells
(arepo_auriga_cosmo.hdf5, 5319 cells, smoothing lengths from the reader), each at several zooms
(square views centred on the gas's median position, widths: the whole extent / 4 / 16 / 64).
Per map and preset, with the bench/log_accuracy_bench.py thresholds (t_pos, t_log) relative to
the exact map's largest pixel: holes, lit (pixels the exact map leaves at 0), log10 p99.9, and the
same three relative to the faintest particle's own peak (m_min Σ(0) / h_max² in pixels), which is
what the edges of a population show. Writes bench/results/log_population.{json,md}.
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
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))
from log_accuracy_bench import TARGETS  # noqa: E402
from raster_common import RESULTS, machine  # noqa: E402

import pipeline  # noqa: E402
from pipeline.raster import rasterize  # noqa: E402

N = 256
DATA = ROOT.parent / "shared" / "data"


def halo_case():
    from test_raster_log import halo
    x, y, h, m = halo(400)
    return [("halo r^-2 (400)", x, y, h, m, (0.0, N, 0.0, N))]


def snapshot_cases(name, label):
    path = DATA / name
    if not path.exists():
        return []
    s = pipeline.open(path)
    pos = s.read(0, "Coordinates").astype(np.float64)
    h = s.read(0, "SmoothingLength").astype(np.float64)
    m = s.read(0, "Masses").astype(np.float64)
    c = np.median(pos, axis=0)
    w0 = float(np.max(pos.max(0)[:2] - pos.min(0)[:2]))
    out = []
    for z in (1, 4, 16, 64):
        w = w0 / z
        ext = (c[0] - w / 2, c[0] + w / 2, c[1] - w / 2, c[1] + w / 2)
        out.append((f"{label} 1/{z}", pos[:, 0], pos[:, 1], h, m, ext))
    return out


def measure(ours, ref, faint, preset):
    t_pos, t_log, _ = TARGETS[preset]
    row = {}
    for key, peak in (("map", float(ref.max())), ("faint", faint)):
        sel = ref >= t_log * peak
        with np.errstate(divide="ignore", invalid="ignore"):
            lg = np.abs(np.log10(np.where(ours[sel] > 0, ours[sel], 0) / ref[sel]))
        lg = np.where(np.isfinite(lg), lg, np.inf)
        row[key] = {"holes": int(np.count_nonzero((ours <= 0) & (ref >= t_pos * peak))),
                    "lit": int(np.count_nonzero((ours > t_pos * peak) & (ref == 0))),
                    "log_p999": float(np.quantile(lg, 0.999, method="higher")) if lg.size
                    else 0.0}
    row["l1"] = float(np.abs(ours - ref).sum() / ref.sum())
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.time()
    cases = halo_case() + snapshot_cases("swift_mw_galaxy.hdf5", "SWIFT galaxy") + \
        snapshot_cases("arepo_auriga_cosmo.hdf5", "AREPO piece")
    rows = []
    for label, x, y, h, m, ext in cases:
        ref = rasterize(x, y, h, m, (N, N), ext, accuracy="exact", threads=2)[0]
        dx = (ext[1] - ext[0]) / N
        hp = h / dx
        one = rasterize([N / 2], [N / 2], [float(hp.max())], [1.0], (N, N), (0, N, 0, N),
                        accuracy="exact")[0]
        faint = float(one.max() * m.min())     # mass per pixel, as ref
        for preset in ("fast", "default", "fine"):
            t = time.process_time()
            ours = rasterize(x, y, h, m, (N, N), ext, accuracy=preset, threads=1)[0]
            cpu = time.process_time() - t
            rows.append({"case": label, "preset": preset, "median_px": float(np.median(hp)),
                         "max_px": float(hp.max()), "cpu_s": cpu,
                         **measure(ours, ref, faint, preset)})
    lines = ["| case | median / max support px | preset | holes | lit | log10 p99.9 (target) | "
             "holes, lit, log10 p99.9 vs the faintest particle's peak | L1 |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mp, fp = r["map"], r["faint"]
        lines.append(f"| {r['case']} | {r['median_px']:.3g} / {r['max_px']:.3g} | {r['preset']} | "
                     f"{mp['holes']} | {mp['lit']} | {mp['log_p999']:.3g} "
                     f"({TARGETS[r['preset']][2]:g}) | {fp['holes']}, {fp['lit']}, "
                     f"{fp['log_p999']:.3g} | {r['l1']:.2g} |")
    stamp = (f"{len(rows)} maps in {time.time() - t0:.0f} s; {machine()['cpu']}, load "
             f"{' '.join(f'{v:.1f}' for v in os.getloadavg())}; library "
             f"{os.environ.get('GAEPSI_CORE_LIB', 'core/build/libgaepsi.so')}")
    text = "\n".join(lines) + "\n\n" + stamp
    print(text)
    if not a.no_write:
        RESULTS.mkdir(exist_ok=True)
        for suffix, body in ((".json", json.dumps({"rows": rows, "stamp": stamp}, indent=1)),
                             (".md", "# Populations on a log scale (bench/log_population_bench.py)"
                                     "\n\n" + text + "\n")):
            tmp = RESULTS / f"log_population{suffix}.tmp"
            tmp.write_text(body)
            tmp.replace(RESULTS / f"log_population{suffix}")
    return rows


if __name__ == "__main__":
    main()
