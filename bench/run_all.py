"""Run every benchmark in turn (``make bench``); each prints its figures and writes them to
bench/results/. ``--quick`` passes --quick to the benchmarks that have a short mode.

The benchmarks measure; they do not pass or fail. Run them on a quiet machine: the figures in
README and docs/ say which machine and load they were taken on.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# (script, extra arguments, accepts --quick); huge_bench renders a still far larger than memory
# and takes long, so it runs only when asked for with --huge.
BENCHES = [
    ("raster_bench.py", [], True),
    ("accuracy_vs_time.py", [], True),
    ("accuracy_vs_time.py", ["--by-support"], True),
    ("remap_bench.py", [], False),
    ("snapshot_io.py", [], False),
    ("synthetic_bench.py", [], False),
    ("scene_bench.py", [], False),
    ("pyramid_bench.py", [], False),
    ("dryrun_bench.py", [], False),
    ("huge_scaling.py", [], False),
    ("runtime_bench.py", [], False),   # the time limits' table, pipeline/data/runtime_rates.json
]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short modes where a benchmark has one")
    parser.add_argument("--huge", action="store_true", help="also run bench/huge_bench.py (long)")
    parser.add_argument("only", nargs="*", help="run only these scripts (e.g. remap_bench.py)")
    args = parser.parse_args()
    benches = BENCHES + ([("huge_bench.py", [], False)] if args.huge else [])
    if args.only:
        benches = [b for b in benches if b[0] in args.only]
    failed = []
    for script, extra, quick in benches:
        cmd = [sys.executable, str(HERE / script), *extra] + (["--quick"] if quick and args.quick else [])
        print(f"\n=== {script}", flush=True)
        t0 = time.perf_counter()
        if subprocess.call(cmd) != 0:
            failed.append(script)
        print(f"=== {script}: {time.perf_counter() - t0:.1f} s", flush=True)
    if failed:
        print("failed:", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
