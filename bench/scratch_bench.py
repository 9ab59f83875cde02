"""Scratch of a multi-snapshot run through the workflow: how many frames' intermediates are on
disk at once, against the bound the plan prints (docs/workflow.md, "Frames in flight").

    .venv/bin/python bench/scratch_bench.py                   # 81 snapshots, 2048 px, all cores
    .venv/bin/python bench/scratch_bench.py --snapshots 12 --width 512 --n 16   # quick
    .venv/bin/python bench/scratch_bench.py --run /work/sim/gadget4/run/output --threads 1
        # the real 81-snapshot GADGET-4 run (bench/gadget4/run.sh; GAEPSI_SIM_RUN names it)

Runs the real Snakefile (profiles/default) on the synthetic universe, or with ``--run`` on a
real simulation's snapshot_*.hdf5 files, to the whole Time Machine,
sampling OUT/work every ``--interval`` s: its bytes, and the frames in flight (snapshots that
have a particles folder, maps or layers there). Prints and writes bench/results/scratch.json:
the peak bytes, the peak in frames' intermediates (peak bytes / the plan's peak per frame),
the most frames in flight, the bound the plan printed and the target 2 × cores + 2.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))
DOC = ROOT / "docs" / "scaling.md"


def report(result: dict) -> str:
    """The markdown of a run (bench/results/scratch.md, docs/scaling.md "Scratch")."""
    per = result["plan_peak_bytes_per_frame"]
    rows = [("frames", f"{result['snapshots']} ({result['source']})"),
            ("frame", f"{result['width']} px wide; {result['cores']} cores, {result['threads']} "
                      "thread(s) per job"),
            ("wall", f"{result['wall_seconds']:.0f} s, load {result['load_average_before'][0]:.1f} "
                     f"before, {result['load_average_after'][0]:.1f} after"),
            ("plan: peak per frame in flight (printed)",
             f"{per / 1e6:.1f} MB" if per else "not printed"),
            ("plan: bound (printed)", f"{result['plan_bound_frames']} frame(s) in flight"),
            ("measured: peak of OUT/work", f"{result['peak_bytes'] / 1e6:.1f} MB"),
            ("measured: peak in frames' intermediates",
             f"{result['peak_frames_intermediates']}" if per else "-"),
            ("measured: most frames in flight", f"{result['peak_frames_in_flight']}"),
            ("target: 2 x cores + 2", f"{result['target_frames']} frames"),
            ("met", "yes" if result["peak_frames_in_flight"] <= result["target_frames"] and
             (not per or result["peak_frames_intermediates"] <= result["target_frames"]) else "NO")]
    return ("Measured by `bench/scratch_bench.py` (bench/results/scratch.json): intermediates "
            "under OUT/work sampled every "
            f"{result.get('interval', 0.25)} s during a whole workflow run to the Time Machine "
            "(the particles' size is not in the plan's peak where the snapshots' headers are not "
            "read, so the measured peak in frames counts them on top).\n\n"
            "| | |\n|---|---|\n" + "".join(f"| {a} | {b} |\n" for a, b in rows))


def write_outputs(result: dict, out: Path) -> None:
    """scratch.json (+ .md beside it) written atomically, and the docs/scaling.md section."""
    from raster_common import write_doc_section
    out.parent.mkdir(parents=True, exist_ok=True)
    for path, text in ((out, json.dumps(result, indent=1) + "\n"),
                       (out.with_suffix(".md"), "# Scratch of a workflow run\n\n" + report(result))):
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    write_doc_section(DOC, "scratch", report(result))


def sample(work: Path) -> tuple[int, set]:
    """(bytes under work/, the snapshots with an intermediate there)."""
    from pipeline.runtime import tree_bytes

    total, frames = tree_bytes(work), set()
    try:
        for entry in os.listdir(work):
            m = re.match(r"^(.+)\.(particles|maps\.exr|layers)$", entry)
            if m:
                frames.add(m[1])
    except FileNotFoundError:
        pass
    return total, frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--snapshots", type=int, default=81)
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--n", type=int, default=48, help="synthetic particles per side")
    ap.add_argument("--run", default=None,
                    help="a real run's output folder: its snapshot_*.hdf5 instead of the synthetic "
                         "universe (default: $GAEPSI_SIM_RUN if set)")
    ap.add_argument("--cores", type=int, default=os.cpu_count())
    ap.add_argument("--threads", type=int, default=2, help="config threads (per job)")
    ap.add_argument("--interval", type=float, default=0.25)
    ap.add_argument("--work", default="/tmp/gaepsi_scratch_bench")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "scratch.json"))
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite scratch.md and the docs section from --out's measured json")
    args = ap.parse_args(argv)
    if args.report_only:
        write_outputs(json.loads(Path(args.out).read_text()), Path(args.out))
        return 0
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    run = args.run or os.environ.get("GAEPSI_SIM_RUN")
    if run:
        files = sorted(Path(run).glob("snapshot_*.hdf5"))
        if not files:
            sys.exit(f"{run}: no snapshot_*.hdf5 files (--run / GAEPSI_SIM_RUN)")
        source = {"snapshots": [str(f) for f in files]}
    else:
        source = {"synthetic": {"n": args.n, "snapshots": args.snapshots, "seed": 1}}
    config = {"output": "out", **source,
              "scene": str(ROOT / "config" / "scenes" / "demo.yaml"),
              "remap": {"matrix": "3,1,0;2,1,0;0,2,1"}, "resolution": {"width": args.width},
              "threads": args.threads,
              "timemachine": {"video_width": 1424, "video_height": 800, "fps": 6}}
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(ROOT / "Snakefile"),
           "--directory", str(work), "--configfile", str(work / "config.yaml"),
           "--profile", str(ROOT / "profiles" / "default"), "--cores", str(args.cores)]
    load0, t0 = os.getloadavg(), time.perf_counter()
    log = open(work / "snakemake.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    peak = {"bytes": 0, "frames": 0, "frames_at_peak_bytes": 0}
    trace = []

    def watch():
        while proc.poll() is None:
            b, f = sample(work / "out" / "work")
            trace.append((round(time.perf_counter() - t0, 2), b, len(f)))
            if b > peak["bytes"]:
                peak["bytes"], peak["frames_at_peak_bytes"] = b, len(f)
            peak["frames"] = max(peak["frames"], len(f))
            time.sleep(args.interval)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    rc = proc.wait()
    thread.join()
    wall = time.perf_counter() - t0
    text = (work / "snakemake.log").read_text()
    if rc:
        sys.exit(f"snakemake failed ({rc}); see {work / 'snakemake.log'}\n{text[-3000:]}")
    m = re.search(r"peak ([\d.]+) (\w?B) per frame in flight", text)
    bound = re.search(r"at most (\d+) frame\(s\) in flight", text)
    units = {"B": 1, "kB": 1e3, "MB": 1e6, "GB": 1e9, "TB": 1e12}
    per_frame = float(m[1]) * units[m[2]] if m else None
    result = {
        "what": "intermediates on disk during a whole workflow run (bench/scratch_bench.py)",
        "source": run or "synthetic",
        "snapshots": len(source["snapshots"]) if run else args.snapshots,
        "width": args.width, "n": None if run else args.n, "cores": args.cores,
        "threads": args.threads, "interval": args.interval, "wall_seconds": round(wall, 1),
        "load_average_before": load0, "load_average_after": os.getloadavg(),
        "peak_bytes": peak["bytes"], "plan_peak_bytes_per_frame": per_frame,
        "peak_frames_intermediates": round(peak["bytes"] / per_frame, 2) if per_frame else None,
        "peak_frames_in_flight": peak["frames"],
        "frames_in_flight_at_peak_bytes": peak["frames_at_peak_bytes"],
        "plan_bound_frames": int(bound[1]) if bound else None,
        "target_frames": 2 * args.cores + 2,
        "trace": trace[:: max(1, len(trace) // 400)],
    }
    write_outputs(result, Path(args.out))
    print(json.dumps({k: v for k, v in result.items() if k != "trace"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
