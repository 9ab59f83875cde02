"""The fault suite's table: runs tests/test_faults_*.py (pytest -m faults) with every try's outcome
recorded, then writes bench/results/faults.json and the table of docs/reliability.md ("Faults",
between its markers): per case the tries, where they struck (random moments, places or fill
levels) and what came of them, with the suite's wall time and the machine's load.

    .venv/bin/python bench/faults_bench.py [--tries N] [--seed S] [--report-only]

Run it under the suite lock (flock /work/.suite.lock ...): the suite starts real Snakemake runs.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from raster_common import RESULTS, machine, write_doc_section  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def run_suite(tries: int, seed: str | None) -> dict:
    with tempfile.NamedTemporaryFile("r", suffix=".jsonl") as rec:
        env = {**os.environ, "GAEPSI_FAULT_RECORD": rec.name, "GAEPSI_FAULT_TRIES": str(tries)}
        if seed:
            env["GAEPSI_FAULT_SEED"] = seed
        load0 = os.getloadavg()
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "faults", "-p", "no:cacheprovider",
                               *sorted(str(p) for p in (ROOT / "tests").glob("test_faults_*.py"))],
                              cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.monotonic() - t0
        entries = [json.loads(line) for line in Path(rec.name).read_text().splitlines() if line.strip()]
    summary = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    return {"tries_per_case": tries, "wall_s": round(wall, 1), "pytest": summary, "rc": proc.returncode,
            "load_before": load0, "machine": machine(), "tries": entries,
            "failures": proc.stdout[-4000:] if proc.returncode else ""}


def table(doc: dict) -> str:
    cases = collections.OrderedDict()
    for e in doc["tries"]:
        cases.setdefault(e["case"], []).append(e)
    lines = ["| case | tries | struck at | outcomes |", "|---|---|---|---|"]
    for case, entries in cases.items():
        moments = [e["moment"] for e in entries]
        if all(isinstance(m, (int, float)) for m in moments):
            struck = ", ".join(f"{m:.2f} s" for m in moments)
        else:
            struck = ", ".join(sorted({str(m) for m in moments}))[:80]
        outcomes = collections.Counter(e["outcome"] for e in entries)
        lines.append(f"| {case} | {len(entries)} | {struck} | "
                     + "; ".join(f"{n}× {o}" for o, n in outcomes.items()) + " |")
    load = doc["machine"]["load_average"]
    lines.append("")
    lines.append(f"{sum(len(v) for v in cases.values())} tries of {len(cases)} cases in {doc['wall_s']:.0f} s "
                 f"(pytest: {doc['pytest']}; load average {load[0]:.1f} at the end, "
                 f"{doc['load_before'][0]:.1f} at the start; {doc['machine']['cores']} cores; seeds "
                 f"{', '.join(sorted({str(e['seed']) for e in doc['tries']}))}). Written by bench/faults_bench.py.")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tries", type=int, default=3)
    ap.add_argument("--seed")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    out = RESULTS / "faults.json"
    if args.report_only:
        doc = json.loads(out.read_text())
    else:
        doc = run_suite(args.tries, args.seed)
        RESULTS.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(doc, indent=1) + "\n")
    text = table(doc)
    print(text)
    if doc["rc"]:
        print(doc["failures"])
    write_doc_section(ROOT / "docs" / "reliability.md", "faults", text)
    return doc["rc"]


if __name__ == "__main__":
    sys.exit(main())
