"""The runtime table the workflow's time limits come from (pipeline/budget.py ``seconds``,
``runtime_minutes``; docs/scaling.md "Time limits"): the synthetic demo sequence run locally
(profiles/default, one core, threads 1) at three sizes, each job's seconds read from
Snakemake's benchmark file, and fitted per stage as

    seconds = start_s + sum over units of s_per[unit] * unit

with the units the plan gives that job (``Plan.stage_units``: frame pixels, map and layer
pixels, snapshot MiB, particles written, video pixels, videos), by non-negative least squares
(the largest jobs fix the rates, the small ones the start). The three sizes separate the
stages' fixed start from their per-pixel and per-particle costs: a small frame of few
particles, 256x its pixels, and 216x its particles (the first and the last with a frame
interpolated between their two snapshots, for the interpolate stage). Each command starts cold,
as in a Slurm job (GAEPSI_JOBSERVER=off: no warm job server). The small cases run twice and
each job's least time counts (the other work on this shared machine only adds time).
(Snakemake's CPU time column counts in 0.5 s steps: too coarse for these jobs.)

    .venv/bin/python bench/runtime_bench.py [--work DIR] [--keep]

Writes pipeline/data/runtime_rates.json (the table the plan reads), bench/results/runtime.md
(per stage: the rates, and each run's measured against fitted seconds) and
bench/results/runtime.json (the table and every job's seconds and units). job_start_s, what a
Slurm job spends outside its commands, is a dry run's wall time here (`snakemake -n` on the
finished run: Snakemake reading the workflow and building its plan, as it does again inside
every Slurm job). The machine is shared (2 cores): the load average is recorded beside the
figures; run it on a quiet machine (flock /work/.bench.lock).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline import budget  # noqa: E402

RESULTS = ROOT / "bench" / "results"
SCENE = str(ROOT / "config" / "scenes" / "demo.yaml")
# (name, frame width, synthetic n, frames between the snapshots, runs: each job's least
# seconds over them): the small sequence of
# tests/test_cluster.py (and one interpolated frame), 256x its pixels, and 216x its particles
# (and one interpolated frame); two snapshots each, video tiles 256x144 as the tests.
CASES = [("small", 256, 16, 1, 2), ("wide", 4096, 16, 0, 1), ("dense", 256, 96, 1, 2)]
STAGES = ("synth", "interpolate", "remap", "raster", "limits", "colormap", "composite",
          "pyramid", "video", "timemachine")


def config_for(work: Path, width: int, n: int, between: int) -> Path:
    config = {"output": "out", "synthetic": {"n": n, "snapshots": 2, "seed": 3}, "scene": SCENE,
              "remap": {"matrix": "3,1,0;2,1,0;0,2,1"}, "resolution": {"width": width},
              "threads": 1,
              "timemachine": {"video_width": 256, "video_height": 144, "fps": 4, "encoders": 1}}
    if between:
        config["frames"] = {"between": between}
    path = work / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def snakemake(work: Path, configfile: Path, *args) -> float:
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(ROOT / "Snakefile"),
           "--directory", str(work), "--configfile", str(configfile),
           "--profile", str(ROOT / "profiles" / "default"), "--cores", "1", *args]
    t0 = time.perf_counter()
    env = dict(os.environ, GAEPSI_JOBSERVER="off")   # cold starts, as a Slurm job's commands
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    if proc.returncode:
        sys.exit(f"runtime_bench: {' '.join(cmd)} failed:\n{proc.stdout[-3000:]}")
    return time.perf_counter() - t0


def measured(work: Path) -> list[tuple[str, str, float]]:
    """(stage, key, seconds) of every job with a Snakemake benchmark file (its command's wall
    time)."""
    rows = []
    for stage in STAGES:
        for tsv in sorted((work / "out" / "benchmarks" / stage).glob("*.tsv")):
            with open(tsv) as f:
                row = next(csv.DictReader(f, delimiter="\t"))
            rows.append((stage, tsv.stem, float(row["s"])))
    return rows


def plan_for(work: Path, configfile: Path):
    """The run's plan as the workflow builds it (its snapshots now on disk; run in ``work``)."""
    from snakemake.utils import validate
    from pipeline.plan import Plan
    config = yaml.safe_load(configfile.read_text())
    validate(config, str(ROOT / "workflow" / "schemas" / "config.schema.yaml"))
    return Plan(config, check_headers=True, bases=[str(work)])


def fit(samples: list[tuple[dict, float]]) -> dict:
    """start_s and s_per[unit] >= 0 minimising the squared error of the samples' seconds (the
    largest jobs fix the rates per unit, the many small ones the start)."""
    from scipy.optimize import nnls
    units = sorted({k for u, _ in samples for k in u})
    a = np.array([[1.0] + [u.get(k, 0.0) for k in units] for u, _ in samples])
    b = np.array([s for _, s in samples])
    scale = np.maximum(a.max(axis=0), 1e-12)         # columns of comparable size for nnls
    x, _ = nnls(a / scale, b)
    x = x / scale
    return {"start_s": round(float(x[0]), 4),
            "s_per": {k: float(f"{v:.4g}") for k, v in zip(units, x[1:])}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default="/tmp/gaepsi_runtime_bench")
    parser.add_argument("--keep", action="store_true", help="keep the runs' folders")
    args = parser.parse_args(argv)
    # the workflow reads the table: a provisional one (zeros) for what it lacks yet
    table = {"provisional": True, "job_start_s": 0.0, "synthetic_bytes_per_particle": 0.0,
             "stages": {}}
    if os.path.exists(budget.RATES_PATH):
        table = json.loads(Path(budget.RATES_PATH).read_text())
    if any(s not in table["stages"] for s in STAGES):
        for stage in STAGES:
            table["stages"].setdefault(stage, {"start_s": 0.0, "s_per": {}})
        os.makedirs(os.path.dirname(budget.RATES_PATH), exist_ok=True)
        Path(budget.RATES_PATH).write_text(json.dumps(table, indent=1) + "\n")
    load_before = os.getloadavg()
    runs, samples, bpp = [], {s: [] for s in STAGES}, []
    for name, width, n, between, repeats in CASES:
        work = Path(args.work) / name
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        configfile = config_for(work, width, n, between)
        wall = snakemake(work, configfile)
        best = {(stage, key): s for stage, key, s in measured(work)}
        for _ in range(repeats - 1):       # again, every job: the least of each job's times
            snakemake(work, configfile, "--forceall")
            for stage, key, s in measured(work):
                best[stage, key] = min(best[stage, key], s)
        dry = min(snakemake(work, configfile, "-n", "--quiet") for _ in range(3))
        cwd = os.getcwd()
        os.chdir(work)                  # the plan's paths are relative to the run's folder
        try:
            plan = plan_for(work, configfile)
            jobs = [(stage, key, s, plan.stage_units(
                        stage, None if stage in ("synth", "limits", "timemachine") else key))
                    for (stage, key), s in sorted(best.items())]
            bpp.append(plan.snapshot_mb(plan.names[0]) * 2**20 / n ** 3)
        finally:
            os.chdir(cwd)
        for stage, _, s, units in jobs:
            samples[stage].append((units, s))
        runs.append({"case": name, "width": width, "height": plan.height, "n": n,
                     "frames_between": between,
                     "wall_s": round(wall, 2), "dry_run_s": round(dry, 2),
                     "jobs": [{"stage": st, "key": k, "s": s, "units": u} for st, k, s, u in jobs]})
        print(f"{name}: {plan.width}x{plan.height} px, n={n}: run {wall:.1f} s, dry run {dry:.2f} s, "
              f"{len(jobs)} jobs", flush=True)
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    table = {
        "what": "seconds of each stage's command = start_s + sum(s_per[unit] * unit), units from "
                "Plan.stage_units; written by bench/runtime_bench.py",
        "measured": {"date": time.strftime("%Y-%m-%d"), "cpus": os.cpu_count(), "threads": 1,
                     "load_average_before": [round(x, 2) for x in load_before],
                     "load_average_after": [round(x, 2) for x in os.getloadavg()],
                     "cases": [{k: r[k] for k in ("case", "width", "height", "n",
                                                   "frames_between", "wall_s", "dry_run_s")}
                               for r in runs]},
        # Snakemake's start in each Slurm job: the largest dry run (the plan grows with the run)
        "job_start_s": max(r["dry_run_s"] for r in runs),
        "synthetic_bytes_per_particle": round(float(np.mean(bpp)), 2),
        "stages": {stage: fit(samples[stage]) for stage in STAGES},
    }
    raw = RESULTS / "runtime.json"            # every job's seconds and units, for a look
    Path(f"{raw}.tmp").write_text(json.dumps({"table": table, "runs": runs}, indent=1) + "\n")
    os.replace(f"{raw}.tmp", raw)
    tmp = budget.RATES_PATH + ".tmp"
    Path(tmp).write_text(json.dumps(table, indent=1) + "\n")
    os.replace(tmp, budget.RATES_PATH)
    budget.rates.cache_clear()

    lines = [f"Measured by `bench/runtime_bench.py` ({table['measured']['date']}; "
             f"{os.cpu_count()} cores; load average {load_before[0]:.1f} before, "
             f"{os.getloadavg()[0]:.1f} after): the demo sequence (2 snapshots) run locally on one "
             "core at three sizes, each command started cold; each job's least seconds over "
             "the runs from Snakemake's benchmark file, fitted per stage. The table is pipeline/data/runtime_rates.json; Slurm jobs ask for "
             f"{budget.RUNTIME_MARGIN} x (job start {table['job_start_s']:.1f} s + the estimate), "
             "in whole minutes (docs/scaling.md, \"Time limits\").", "",
             "| stage | start [s] | seconds per unit | " + " | ".join(
                 f"{c} measured / fitted [s]" for c, *_ in CASES) + " |",
             "|---|---|---|" + "---|" * len(CASES)]
    for stage in STAGES:
        rate = table["stages"][stage]
        per = ", ".join(f"{v:.3g} per {k}" for k, v in rate["s_per"].items()) or "-"
        cells = []
        for run in runs:
            js = [j for j in run["jobs"] if j["stage"] == stage]
            got = max((j["s"] for j in js), default=0.0)
            est = max((budget.seconds(stage, j["units"], table) for j in js), default=0.0)
            cells.append(f"{got:.2f} / {est:.2f}" if js else "-")
        lines.append(f"| {stage} | {rate['start_s']:.2f} | {per} | " + " | ".join(cells) + " |")
    (RESULTS / "runtime.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
