"""Frames between snapshots (issue 22): accuracy and speed of `pipeline interpolate`.

    .venv/bin/python bench/interpolate_bench.py [--run DIR] [--only speed,synthetic,real] [--quick]

* **synthetic**: the synthetic universe (pipeline.synthetic) knows its truncated Zel'dovich
  trajectories at any a. Snapshots k−d and k+d of a sequence of 81 evenly spaced in ln a from
  z = 10 to 0 are interpolated to a_k and compared with the universe at a_k: mean position
  error in units of the mean interparticle spacing, against straight lines between the two.
* **real**: a GADGET-4 run of the shared Gadget-2 ICs (32³ gas + 32³ DM, 50 Mpc/h, 81 outputs
  evenly in ln a from z = 10 to 0; bench/gadget4/run.sh makes it; ``--run`` or
  GAEPSI_SIM_RUN names its output folder, skipped with a reason where absent). The midpoint of
  snapshots k−d and k+d is rendered (total matter surface density Σ, gas + DM, through the whole
  box along z, 512² px) and compared with snapshot k rendered the same way: mean |Δlog10 Σ| over
  the densest 10 % of snapshot k's pixels, against crossfades of the renders of k−d and k+d
  (the mean of Σ, and the mean of log Σ, i.e. of the displayed images). Target: at most a third
  of the better crossfade's error at d = 8 and d = 16.
* **speed**: particles per CPU second of the interpolation itself (matching, Hermite, three log
  fields; reading and writing the files reported apart), for 2 × 128³ particles (2 × 64³ with
  --quick) written in
  each snapshot's own spatial (Morton) order as codes write them, and in random order (the
  worst case); the CPU seconds of rendering the same particles beside it. Target ≥ 1e7.

Writes bench/results/interpolate.json and .md, docs/interpolation_accuracy.png and
docs/interpolation_frames.png.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pipeline import interpolate, snapshot  # noqa: E402

RESULTS = ROOT / "bench" / "results"
DOCS = ROOT / "docs"
RUN = Path(os.environ.get("GAEPSI_SIM_RUN", "/work/sim/gadget4/run/output"))
NOUT = 81
DS = (1, 2, 4, 8, 16)
SCENE = """name: sigma
description: gas and dark matter surface density (bench/interpolate_bench.py)
layers:
  - {name: gas, kind: sph, species: gas, field: density, colormap: gaepsi_gas, limits: {method: extremes}}
  - {name: dm, kind: sph, species: dm, field: density, colormap: gaepsi_gas, limits: {method: extremes}}
"""


def machine() -> dict:
    sys.path.insert(0, str(ROOT / "bench"))
    from raster_common import machine as m
    return m()


def grid():
    """The 81 scale factors, evenly in ln a from z = 10 to 0: a_k = 11^(k/80 − 1), as the GADGET-4
    run's output list (bench/gadget4/run.sh); the last exactly 1 (11^-1 · 11 is 1 + 2e-16, a
    redshift of −2e-16 that no GADGET writer gives)."""
    return np.exp(np.log(11.0) * (np.arange(NOUT) / (NOUT - 1) - 1))


def periodic(d, box):
    return (d + box / 2) % box - box / 2


# -- synthetic universe ---------------------------------------------------------------------------
def bench_synthetic(n=32, ks=None, box=50000.0):
    """Position errors against the universe's own trajectories, by d."""
    from pipeline.synthetic import Universe
    uni = Universe(n=n, box=box, seed=7)
    needs = {1: ["Velocities"], 0: ["Velocities"]}
    a = grid()
    out = {}
    spacing = box / n
    with tempfile.TemporaryDirectory() as tmp:
        cache = {}

        def path(k):
            if k not in cache:
                parts, head = uni.snapshot(a[k], needs)
                head["MassTable"] = [0.0] * 6
                for t in parts:
                    parts[t].setdefault("Masses", np.full(len(parts[t]["ParticleIDs"]), uni.dm_mass))
                cache[k] = snapshot.write(f"{tmp}/s{k:03d}.hdf5", parts, head, format="hdf5", double=True)[0]
            return cache[k]

        for d in DS:
            errs, lines, moves = [], [], []
            for k in (ks or range(16, 65, 8)):
                if k - d < 0 or k + d >= NOUT:
                    continue
                sa, sb = snapshot.open(path(k - d)), snapshot.open(path(k + d))
                parts, _ = interpolate.between(sa, sb, scale_factor=float(a[k]), needs={0: [], 1: []})
                truth, _ = uni.snapshot(a[k], {0: [], 1: []})
                for t in (0, 1):
                    ids = parts[t]["ParticleIDs"]
                    x = parts[t]["Coordinates"][np.argsort(ids)]
                    xt = np.asarray(truth[t]["Coordinates"], np.float64)[np.argsort(truth[t]["ParticleIDs"])]
                    xa = _by_id(sa, t)
                    xb = _by_id(sb, t)
                    errs.append(np.linalg.norm(periodic(x - xt, box), axis=1).mean())
                    line = xa + 0.5 * periodic(xb - xa, box)      # straight line, at the midpoint
                    lines.append(np.linalg.norm(periodic(line - xt, box), axis=1).mean())
                    moves.append(np.linalg.norm(periodic(xb - xa, box), axis=1).mean())
            out[d] = {"hermite": float(np.mean(errs)) / spacing, "linear": float(np.mean(lines)) / spacing,
                      "displacement": float(np.mean(moves)) / spacing}
            print(f"synthetic d={d:2d}: Hermite {out[d]['hermite']:.3g}, straight line {out[d]['linear']:.3g}, "
                  f"displacement {out[d]['displacement']:.3g} mean spacings", flush=True)
    return {"n": n, "box": box, "unit": "mean interparticle spacing", "by_d": out}


def _by_id(snap, t):
    ids = snap.read(t, "ParticleIDs")
    return np.asarray(snap.read(t, "Coordinates"), np.float64)[np.argsort(ids)]


# -- the real run ---------------------------------------------------------------------------------
def _sigma(path, scene, shape):
    """Total matter surface density (mass per pixel area; gas + DM) of a snapshot file."""
    from pipeline.frame import open_frame, raster_maps, read_particles
    fr = open_frame(str(path), scene, shape, quiet=True)
    particles = read_particles(fr.snap, fr.scene, fr.view)
    maps = raster_maps(fr.scene, particles, shape, fr.view.extent, view=fr.view, kernel=fr.kernel)
    total = sum(m for m, _ in maps.values())
    x0, x1, y0, y1 = fr.view.extent
    return total / ((x1 - x0) / shape[1] * (y1 - y0) / shape[0])


def _position_errors(parts, snaps, box) -> dict:
    """Mean |x − x_k| (gas and DM, by ID) of the interpolated particles and of the straight line
    between snapshots k−d and k+d, in mean interparticle spacings (of each type)."""
    sa, sk, sb = snaps
    out = {"pos_hermite": [], "pos_linear": []}
    for t in (0, 1):
        ids = parts[t]["ParticleIDs"]
        x = np.asarray(parts[t]["Coordinates"], np.float64)[np.argsort(ids)]
        xk, xa, xb = _by_id(sk, t), _by_id(sa, t), _by_id(sb, t)
        spacing = box / len(ids) ** (1 / 3)
        out["pos_hermite"].append(np.linalg.norm(periodic(x - xk, box), axis=1).mean() / spacing)
        line = xa + 0.5 * periodic(xb - xa, box)
        out["pos_linear"].append(np.linalg.norm(periodic(line - xk, box), axis=1).mean() / spacing)
    return {key: float(np.mean(v)) for key, v in out.items()}


def bench_real(run: Path, ks=None, shape=(512, 512), keep_example=(40, 16)):
    from pipeline import scene as scene_mod
    files = [run / f"snapshot_{k:03d}.hdf5" for k in range(NOUT)]
    missing = [f for f in files if not f.exists()]
    if missing:
        print(f"real: skipped, {len(missing)} of the run's 81 snapshots are absent (first {missing[0]}); "
              "bench/gadget4/run.sh GADGET4_SOURCE makes the run")
        return None
    a = np.array([interpolate.epoch(snapshot.open(f)).a for f in files])
    box = float(snapshot.open(files[0]).header["BoxSize"])
    spacing = np.diff(np.log(a))
    with tempfile.TemporaryDirectory() as tmp:
        scene_path = Path(tmp) / "sigma.yaml"
        scene_path.write_text(SCENE)
        scene = scene_mod.load(str(scene_path))
        sig = {}

        def real(k):
            if k not in sig:
                sig[k] = _sigma(files[k], scene, shape)
            return sig[k]

        out, example = {}, None
        for d in DS:
            rows = []
            for k in (ks or range(16, 65, 8)):
                if k - d < 0 or k + d >= NOUT:
                    continue
                mid = Path(tmp) / f"mid_{k}_{d}.hdf5"
                rep = interpolate.Report()
                parts, head = interpolate.between(snapshot.open(files[k - d]), snapshot.open(files[k + d]),
                                                  scale_factor=float(a[k]), needs={0: ["SmoothingLength"], 1: []},
                                                  report=rep)
                interpolate.write(mid, parts, head)
                pos = _position_errors(parts, [snapshot.open(files[j]) for j in (k - d, k, k + d)], box)
                s_int, s_real = _sigma(mid, scene, shape), real(k)
                s_a, s_b = real(k - d), real(k + d)
                fade_lin = 0.5 * (s_a + s_b)
                fade_log = np.sqrt(s_a * s_b)
                dense = s_real >= np.quantile(s_real, 0.9)
                err = lambda s: float(np.mean(np.abs(np.log10(s[dense]) - np.log10(s_real[dense]))))  # noqa: E731
                rows.append({"k": k, "interpolated": err(s_int), "crossfade_sigma": err(fade_lin),
                             "crossfade_log": err(fade_log), "z": float(1 / a[k] - 1), **pos})
                if (k, d) == keep_example:
                    example = (s_real, s_int, fade_lin, k, d)
                mid.unlink()
            r = {key: float(np.mean([row[key] for row in rows])) for key in
                 ("interpolated", "crossfade_sigma", "crossfade_log", "pos_hermite", "pos_linear")}
            r["best_crossfade"] = min(r["crossfade_sigma"], r["crossfade_log"])
            r["ratio"] = r["interpolated"] / r["best_crossfade"]
            r["rows"] = rows
            out[d] = r
            print(f"real d={d:2d}: interpolated {r['interpolated']:.4f} dex, crossfade {r['crossfade_sigma']:.4f} "
                  f"(of Sigma) / {r['crossfade_log']:.4f} (of log Sigma) dex; ratio {r['ratio']:.3f} over "
                  f"{len(rows)} midpoints; positions: Hermite {r['pos_hermite']:.3g}, straight line "
                  f"{r['pos_linear']:.3g} mean spacings", flush=True)
    return {"run": str(run), "shape": list(shape), "dlna": [float(spacing.min()), float(spacing.max())],
            "by_d": out, "example": example}


# -- speed ----------------------------------------------------------------------------------------
def _morton(x, box, bits=10):
    q = np.minimum((x / box * (1 << bits)).astype(np.uint64), (1 << bits) - 1)
    key = np.zeros(len(x), np.uint64)
    for b in range(bits):
        for c in range(3):
            key |= ((q[:, c] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + c)
    return key


def bench_speed(n=128, repeat=3):
    from pipeline.synthetic import Universe
    uni = Universe(n=n, box=100000.0, seed=3)
    needs = {0: ["Velocities", "Density", "SmoothingLength", "InternalEnergy"], 1: ["Velocities"]}
    out = {"n": n}
    with tempfile.TemporaryDirectory() as tmp:
        for order in ("morton", "random"):
            paths = []
            rng = np.random.default_rng(5)
            for k, a in enumerate((0.5, 0.55)):
                parts, head = uni.snapshot(a, needs)
                head["MassTable"] = [0.0] * 6
                for t, fields in parts.items():
                    fields.setdefault("Masses", np.full(len(fields["ParticleIDs"]), uni.dm_mass))
                    perm = (np.argsort(_morton(np.asarray(fields["Coordinates"], np.float64), uni.box))
                            if order == "morton" else rng.permutation(len(fields["ParticleIDs"])))
                    parts[t] = {name: np.asarray(v)[perm] for name, v in fields.items()}
                paths.append(snapshot.write(f"{tmp}/{order}{k}.hdf5", parts, head, format="hdf5")[0])
            best = None
            for _ in range(repeat):
                rep = interpolate.Report()
                sa, sb = snapshot.open(paths[0]), snapshot.open(paths[1])
                # one thread: CPU seconds are the cost (OpenMP's waiting threads spin on a loaded box)
                parts, head = interpolate.between(sa, sb, fraction=0.5, needs={0: ["Density", "SmoothingLength",
                                                                                 "InternalEnergy"], 1: []},
                                                  report=rep, threads=1)
                c0 = time.process_time()
                interpolate.write(f"{tmp}/out.hdf5", parts, head)
                write_s = time.process_time() - c0
                row = {"particles": rep.pairs, "interpolate_cpu_s": rep.interpolate_cpu_s,
                       "read_cpu_s": rep.read_cpu_s, "write_cpu_s": write_s,
                       "per_cpu_s": rep.pairs / rep.interpolate_cpu_s,
                       "with_io_per_cpu_s": rep.pairs / (rep.interpolate_cpu_s + rep.read_cpu_s + write_s),
                       "load": os.getloadavg()[0]}
                if best is None or row["interpolate_cpu_s"] < best["interpolate_cpu_s"]:
                    best = row
            out[order] = best
            print(f"speed ({order} order): {best['particles']} particles, interpolation {best['interpolate_cpu_s']:.3f} "
                  f"CPU s = {best['per_cpu_s']:.3g}/CPU s; read {best['read_cpu_s']:.2f}, write "
                  f"{best['write_cpu_s']:.2f} CPU s ({best['with_io_per_cpu_s']:.3g}/CPU s with I/O), load "
                  f"{best['load']:.1f}", flush=True)
        # rendering the same particles: the gas and DM surface density at 2048² (default accuracy)
        from pipeline import scene as scene_mod
        scene_path = Path(tmp) / "sigma.yaml"
        scene_path.write_text(SCENE)
        c0 = time.process_time()
        _sigma(f"{tmp}/out.hdf5", scene_mod.load(str(scene_path)), (2048, 2048))
        out["render_2048_cpu_s"] = time.process_time() - c0
        print(f"rendering the same {out['morton']['particles']} particles at 2048²: {out['render_2048_cpu_s']:.2f} "
              "CPU s (SmoothingLength of the DM derived by the reader included)", flush=True)
    return out


# -- report -------------------------------------------------------------------------------------------
def figures(res):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    syn = res.get("synthetic")
    if syn:
        ds = sorted(int(d) for d in syn["by_d"])
        ax = axes[0]
        ax.loglog(ds, [syn["by_d"][d]["hermite"] for d in ds], "o-", label="Hermite (pipeline interpolate)")
        ax.loglog(ds, [syn["by_d"][d]["linear"] for d in ds], "s--", label="straight line")
        ax.loglog(ds, [syn["by_d"][d]["displacement"] for d in ds], ":", color="gray", label="displacement A→B")
        ax.set_xlabel("d (snapshots k−d, k+d of 81 in ln a, z = 10…0)")
        ax.set_ylabel("mean position error / mean spacing")
        ax.set_title(f"synthetic universe {syn['n']}³ (truncated Zel'dovich)")
        ax.legend(fontsize=8)
    real = res.get("real")
    ax = axes[1]
    if real:
        ds = sorted(int(d) for d in real["by_d"])
        ax.loglog(ds, [real["by_d"][d]["interpolated"] for d in ds], "o-", label="interpolated midpoint")
        ax.loglog(ds, [real["by_d"][d]["crossfade_sigma"] for d in ds], "s--", label="crossfade (mean of Σ)")
        ax.loglog(ds, [real["by_d"][d]["crossfade_log"] for d in ds], "^--", label="crossfade (mean of log Σ)")
        ax.loglog(ds, [real["by_d"][d]["best_crossfade"] / 3 for d in ds], ":", color="gray", label="target: 1/3 of crossfade")
        ax.set_xlabel("d")
        ax.set_ylabel("mean |Δ log10 Σ|, densest 10 % of pixels")
        ax.set_title("GADGET-4 run of the shared ICs (32³ + 32³)")
        ax.legend(fontsize=8)
        ax = axes[2]
        if all("pos_hermite" in real["by_d"][d] for d in ds):
            ax.loglog(ds, [real["by_d"][d]["pos_hermite"] for d in ds], "o-", label="Hermite (pipeline interpolate)")
            ax.loglog(ds, [real["by_d"][d]["pos_linear"] for d in ds], "s--", label="straight line")
            ax.set_xlabel("d")
            ax.set_ylabel("mean |x − x_k| / mean spacing")
            ax.set_title("GADGET-4 run: positions against snapshot k")
            ax.legend(fontsize=8)
    else:
        for ax in axes[1:]:
            ax.text(0.5, 0.5, "real run absent", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(DOCS / "interpolation_accuracy.png", dpi=110)
    plt.close(fig)
    if real and real.get("example") is not None:
        s_real, s_int, fade, k, d = real["example"]
        fig, axes = plt.subplots(1, 3, figsize=(12, 4.3))
        lo, hi = np.log10(np.quantile(s_real, 0.02)), np.log10(s_real.max())
        for ax, img, title in zip(axes, (s_real, s_int, fade),
                                  (f"snapshot {k} (real)", f"interpolated from {k - d} and {k + d}",
                                   f"crossfade of {k - d} and {k + d}")):
            ax.imshow(np.log10(np.maximum(img, 1e-30)), vmin=lo, vmax=hi, cmap="magma", origin="lower")
            ax.set_title(title, fontsize=10)
            ax.set_xticks([])
            ax.set_yticks([])
        fig.tight_layout()
        fig.savefig(DOCS / "interpolation_frames.png", dpi=100)
        plt.close(fig)


def tables(res) -> dict:
    """name -> markdown table of each part measured."""
    out = {}
    if res.get("synthetic"):
        lines = ["| d | Hermite | straight line | displacement A→B |", "|---|---|---|---|"]
        for d, r in sorted(res["synthetic"]["by_d"].items(), key=lambda kv: int(kv[0])):
            lines.append(f"| {d} | {r['hermite']:.3g} | {r['linear']:.3g} | {r['displacement']:.3g} |")
        out["synthetic"] = ("Mean position error in units of the mean interparticle spacing, at the midpoint "
                            "of snapshots k−d and k+d:\n\n" + "\n".join(lines))
    if res.get("real"):
        lines = ["| d | interpolated | crossfade of Σ | crossfade of log Σ | ratio to the better | target ≤ 1/3 "
                 "| positions: Hermite | positions: straight line |",
                 "|---|---|---|---|---|---|---|---|"]
        for d, r in sorted(res["real"]["by_d"].items(), key=lambda kv: int(kv[0])):
            lines.append(f"| {d} | {r['interpolated']:.4f} | {r['crossfade_sigma']:.4f} | {r['crossfade_log']:.4f} | "
                         f"{r['ratio']:.3f} | {'met' if r['ratio'] <= 1 / 3 else 'not met'} | "
                         f"{r['pos_hermite']:.3g} | {r['pos_linear']:.3g} |")
        out["real"] = ("Mean |Δlog10 Σ| (dex) over the densest 10 % of pixels, averaged over the midpoints; and the "
                       "mean distance of the particles (gas and DM, by ID) from their places in snapshot k, in mean "
                       "interparticle spacings, interpolated and on the straight line between k−d and k+d:"
                       "\n\n" + "\n".join(lines))
    if res.get("speed"):
        sp = res["speed"]
        lines = ["| particle order | particles | interpolation CPU s | particles / CPU s | read CPU s | write CPU s "
                 "| with I/O, / CPU s | load |", "|---|---|---|---|---|---|---|---|"]
        for order in ("morton", "random"):
            r = sp[order]
            lines.append(f"| {order} | {r['particles']} | {r['interpolate_cpu_s']:.3f} | {r['per_cpu_s']:.3g} | "
                         f"{r['read_cpu_s']:.2f} | {r['write_cpu_s']:.2f} | {r['with_io_per_cpu_s']:.3g} | "
                         f"{r['load']:.1f} |")
        out["speed"] = ("Target: ≥ 1e7 particles per CPU second for the interpolation itself (matching, Hermite "
                        "step, three log fields, assembling the output arrays; one thread, as the `interpolate` rule runs it), "
                        f"on 2 × {sp.get('n', round((sp['morton']['particles'] / 2) ** (1 / 3)))}³ particles of the "
                        "synthetic universe written in each snapshot's own spatial (Morton) order as codes write "
                        "them, and in random order (the worst case: every gather a cache miss); reading and "
                        "writing the HDF5 files are counted apart. Machine: "
                        f"{res['machine']['cpu']}, shared by several sessions (load beside each row).\n\n"
                        + "\n".join(lines) + "\n\nRendering the same particles (Σ of gas and DM at 2048², default "
                        f"accuracy, the dark matter's h derived by the reader): {sp['render_2048_cpu_s']:.2f} CPU s.")
    return out


def markdown(res) -> str:
    lines = ["# Interpolation between snapshots (bench/interpolate_bench.py)", "",
             f"machine: {res['machine']['cpu']}, {res['machine']['cores']} cores, load "
             f"{res['machine']['load_average'][0]:.1f} at the start", ""]
    titles = {"synthetic": "Synthetic universe", "real": "GADGET-4 run of the shared ICs", "speed": "Speed"}
    for name, text in tables(res).items():
        lines += [f"## {titles[name]}", "", text, ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=RUN, help="the GADGET-4 run's output folder")
    ap.add_argument("--only", default="synthetic,real,speed")
    ap.add_argument("--quick", action="store_true", help="fewer midpoints and a smaller speed test")
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    path = RESULTS / "interpolate.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    for part in ("synthetic", "real"):         # JSON keys are strings: d back to int
        if res.get(part):
            res[part]["by_d"] = {int(k): v for k, v in res[part]["by_d"].items()}
    res["machine"] = machine()
    ks = [24, 40, 56] if args.quick else None
    if "synthetic" in only:
        res["synthetic"] = bench_synthetic(ks=ks)
    if "real" in only:
        real = bench_real(args.run, ks=ks)
        if real is not None:
            res["real"] = real
    if "speed" in only:
        res["speed"] = bench_speed(n=64 if args.quick else 128)
    example = res.get("real", {}).pop("example", None) if res.get("real") else None
    path.write_text(json.dumps(res, indent=1) + "\n")
    (RESULTS / "interpolate.md").write_text(markdown(res) + "\n")
    if res.get("real") is not None:
        res["real"]["example"] = example
    figures(res)
    from raster_common import write_doc_section
    for name, text in tables(res).items():
        write_doc_section(DOCS / "interpolation.md", f"interpolation-{name}", text)
    print(f"wrote {path}, bench/results/interpolate.md, docs/interpolation_accuracy.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
