"""Dry run of the full E5 plan: how long Snakemake takes to build the DAG, and how many jobs.

The paper's E5 animation: 1367 snapshots rendered into 36570 x 20480 frames, each cut into a Deep
Zoom pyramid, every level's video-tile rows encoded across all frames, one Time Machine. The plan
is made without the snapshot files (config `plan.without_files`, the box size given), with the
real Snakefile, scene (config/scenes/e5.yaml) and Time Machine layout. Target: under 60 s on a
2-core machine.

    .venv/bin/python bench/dryrun_bench.py [--snapshots 1367] [--shape 20480x36570]

Prints the time, the job count per rule and the disk/memory estimate the dry run prints
(pipeline/budget.py); writes bench/results/dryrun.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent


def e5_config(out: Path, snapshots: int, shape: tuple[int, int]) -> dict:
    return {
        "output": str(out / "e5"),
        # E5 snapshots are not here: only their names (multi-file prefixes) are planned.
        "snapshots": [f"/data/e5/snapdir_{i:04d}/snap_{i:04d}" for i in range(snapshots)],
        "plan": {"without_files": True, "header": {"BoxSize": 33750.0}},
        "scene": str(ROOT / "config" / "scenes" / "e5.yaml"),
        "remap": {"matrix": "3,1,0;2,1,0;0,2,1"},
        "resolution": {"shape": list(shape)},
        "threads": 2,
        "timemachine": {"video_width": 1424, "video_height": 800, "fps": 12},
    }


def job_stats(text: str) -> dict[str, int]:
    """Snakemake's 'Job stats' table (job, count) -> {rule: count}, with 'total'."""
    counts = {}
    block = text.split("Job stats:", 1)[1] if "Job stats:" in text else ""
    for line in block.splitlines():
        m = re.match(r"^\s*([A-Za-z_]\w*)\s+(\d+)\s*$", line)
        if m:
            counts[m[1]] = int(m[2])
        elif counts and not line.strip():
            break
    return counts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--snapshots", type=int, default=1367)
    parser.add_argument("--shape", default="20480x36570", help="frame HEIGHTxWIDTH")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "dryrun.json")
    args = parser.parse_args(argv)
    shape = tuple(int(v) for v in args.shape.split("x"))
    with tempfile.TemporaryDirectory(prefix="dryrun-") as tmp:
        tmp = Path(tmp)
        configfile = tmp / "e5.yaml"
        configfile.write_text(yaml.safe_dump(e5_config(tmp, args.snapshots, shape)))
        command = [sys.executable, "-m", "snakemake", "-n", "--quiet", "rules", "--cores", "2",
                   "--snakefile", str(ROOT / "Snakefile"), "--directory", str(ROOT),
                   "--configfile", str(configfile)]
        start = time.perf_counter()
        proc = subprocess.run(command, capture_output=True, text=True)
        seconds = time.perf_counter() - start
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        print(proc.stdout[-3000:], proc.stderr[-3000:], sep="\n", file=sys.stderr)
        return proc.returncode
    counts = job_stats(proc.stdout + proc.stderr)
    result = {
        "benchmark": "dryrun",
        "plan": f"E5: {args.snapshots} snapshots, {shape[1]} x {shape[0]} frames",
        "seconds": round(seconds, 2),
        "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 2),
        "load_average": os.getloadavg()[0],
        "target_seconds": 60,
        "jobs": counts.get("total"),
        "jobs_per_rule": {k: v for k, v in counts.items() if k != "total"},
        "estimate": [line for line in (proc.stdout + proc.stderr).splitlines()
                     if line.startswith("plan: ")],
        "machine": f"{platform.node()} ({os.cpu_count()} cores, shared with other work)",
        "snakemake": subprocess.run([sys.executable, "-m", "snakemake", "--version"],
                                    capture_output=True, text=True).stdout.strip(),
    }
    print(f"E5 dry run: DAG of {result['jobs']} jobs in {seconds:.1f} s (target < 60 s), "
          f"{result['cpu_seconds']:.1f} s CPU, load average {result['load_average']:.1f}")
    for rule, n in result["jobs_per_rule"].items():
        print(f"  {rule:12s} {n}")
    print("\n".join(result["estimate"]) or "no disk/memory estimate printed")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
