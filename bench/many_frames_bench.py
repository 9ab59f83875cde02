"""Many small frames through the workflow: wall and CPU time of a local run, and where it goes.

Issue 14's case: 300 synthetic frames of 1024 x 573 px (16^3 particles) rendered into a Time
Machine with ``snakemake --profile profiles/default`` (the same profile ``make demo`` uses),
from an empty output folder. Target: the 300-frame run within 10 minutes on this 2-core machine.

    .venv/bin/python bench/many_frames_bench.py                # 30 frames (a short run)
    .venv/bin/python bench/many_frames_bench.py --frames 300   # the target run

Prints the wall and CPU seconds of the whole run (Snakemake and every job: the CPU time of all
its processes), the per-frame figures and the 300-frame extrapolation of a short run; per rule
the jobs' wall seconds (their benchmark files) and the CPU seconds of the commands the job server
ran (pipeline/jobserver.py: exact, from wait4); the rest is Snakemake's own process (DAG,
scheduler, bookkeeping, the run: rules frame_meta and frame_list), the jobs' bash and the small
processes that hand commands to the server. (A benchmark file's CPU time is sampled once a second,
so it misses most of a short job's.) Writes bench/results/many_frames.json (or --out).
"""
from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
TARGET_FRAMES, TARGET_SECONDS = 300, 600


def bench_config(out: Path, frames: int, n: int, width: int, threads: int) -> dict:
    """The demo config (config/config.yaml) with the issue's universe and frame size."""
    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    config["output"] = str(out)
    config["synthetic"].update(n=n, snapshots=frames)
    config["resolution"] = {"width": width}
    config["threads"] = threads
    config["scene"] = str(ROOT / config["scene"])
    return config


def rule_seconds(out: Path) -> dict[str, dict[str, float]]:
    """Per rule: jobs and wall seconds summed over its benchmark files, and the CPU seconds of
    its commands in the job server (pipeline/jobserver.py)."""
    rules = {}
    for path in glob.glob(str(out / "benchmarks" / "*" / "*.tsv")):
        rule = Path(path).parent.name
        with open(path) as fh:
            row = next(csv.DictReader(fh, delimiter="\t"))
        entry = rules.setdefault(rule, {"jobs": 0, "seconds": 0.0, "cpu_seconds": 0.0})
        entry["jobs"] += 1
        entry["seconds"] += float(row["s"])
    server = out / "benchmarks" / "jobserver" / "jobserver.json"
    if server.exists():
        for command, stats in json.loads(server.read_text()).items():
            entry = rules.setdefault(command, {"jobs": 0, "seconds": 0.0, "cpu_seconds": 0.0})
            entry["cpu_seconds"] += stats["cpu_seconds"]
    return {k: {f: round(v, 2) for f, v in e.items()} for k, e in sorted(rules.items())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30, help="synthetic snapshots = frames")
    parser.add_argument("--n", type=int, default=16, help="particles per side")
    parser.add_argument("--width", type=int, default=1024, help="frame width (height from the slab)")
    parser.add_argument("--threads", type=int, default=2, help="config threads (the demo's: 2)")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--keep", action="store_true", help="keep the output folder (printed)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "many_frames.json")
    args = parser.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="many-frames-"))
    out = tmp / "out"
    configfile = tmp / "config.yaml"
    configfile.write_text(yaml.safe_dump(bench_config(out, args.frames, args.n, args.width,
                                                      args.threads)))
    command = [sys.executable, "-m", "snakemake", "--profile", "profiles/default",
               "--cores", str(args.cores), "--configfile", str(configfile)]
    print("+", " ".join(command), flush=True)
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    with open(tmp / "snakemake.log", "w") as log:
        status = subprocess.call(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    seconds = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if status != 0:
        print((tmp / "snakemake.log").read_text()[-4000:], file=sys.stderr)
        print(f"the workflow failed (exit {status}); its output: {tmp}", file=sys.stderr)
        return status
    rules = rule_seconds(out)
    jobs = sum(r["jobs"] for r in rules.values())
    job_cpu = sum(r["cpu_seconds"] for r in rules.values())
    frames = args.frames
    server_line = [line for line in (tmp / "snakemake.log").read_text().splitlines()
                   if line.startswith("job server:")]
    result = {
        "benchmark": "many_frames",
        "run": f"{frames} synthetic frames, {args.n}^3 particles, width {args.width}, "
               f"config threads {args.threads}, snakemake --profile profiles/default "
               f"--cores {args.cores}",
        "frames": frames,
        "job_server": server_line[0] if server_line else "none (jobs started cold)",
        "seconds": round(seconds, 1),
        "cpu_seconds": round(cpu, 1),
        "seconds_per_frame": round(seconds / frames, 2),
        "cpu_seconds_per_frame": round(cpu / frames, 2),
        "extrapolated_300_frames_seconds": round(seconds / frames * TARGET_FRAMES, 0),
        "target_seconds_for_300": TARGET_SECONDS,
        "jobs": jobs,
        "cpu_seconds_per_job": round(cpu / max(1, jobs), 3),
        "rules": rules,
        "rest_cpu_seconds": round(cpu - job_cpu, 1),
        "load_average_at_start": round(load, 2),
        "load_average_at_end": round(os.getloadavg()[0], 2),
        "machine": f"{platform.node()} ({os.cpu_count()} cores, shared with other work)",
        "snakemake": subprocess.run([sys.executable, "-m", "snakemake", "--version"],
                                    capture_output=True, text=True).stdout.strip(),
    }
    print(f"{frames} frames through the workflow: {seconds:.1f} s wall, {cpu:.1f} s CPU "
          f"({seconds / frames:.2f} s and {cpu / frames:.2f} CPU s per frame; {jobs} jobs, "
          f"{result['cpu_seconds_per_job']:.3f} CPU s per job); load average "
          f"{load:.1f} -> {result['load_average_at_end']:.1f}")
    if frames != TARGET_FRAMES:
        print(f"  300 frames at this rate: {result['extrapolated_300_frames_seconds']:.0f} s "
              f"(target <= {TARGET_SECONDS} s)")
    else:
        print(f"  target <= {TARGET_SECONDS} s: {'met' if seconds <= TARGET_SECONDS else 'NOT met'}")
    print(f"  {'rule':12s} {'jobs':>5s} {'wall s':>8s} {'CPU s in the job server':>8s}")
    for rule, r in rules.items():
        print(f"  {rule:12s} {r['jobs']:5d} {r['seconds']:8.1f} {r['cpu_seconds']:8.1f}")
    print(f"  the rest (Snakemake's process with frame_meta and frame_list, bash, the jobs' "
          f"client processes): {result['rest_cpu_seconds']:.1f} CPU s")
    print(f"  {result['job_server']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written {args.out}")
    if args.keep:
        print(f"output kept: {tmp}")
    else:
        subprocess.call(["rm", "-rf", str(tmp)])
    return 0


if __name__ == "__main__":
    sys.exit(main())
