"""Helpers of the fault suite (tests/test_faults_*.py; no tests here; docs/reliability.md,
"Faults"): each case is tried ``TRIES`` times (GAEPSI_FAULT_TRIES, default 3) at moments drawn
from a seeded generator (GAEPSI_FAULT_SEED, else a fresh seed printed in the failure message),
and every try's outcome is appended to GAEPSI_FAULT_RECORD (JSON lines) when that is set:
bench/faults_bench.py runs the suite so and writes the table of docs/reliability.md from it.
"""
from __future__ import annotations

import hashlib
import json
import os
import random
import time
import zlib
from pathlib import Path

import pytest
import yaml

TRIES = max(1, int(os.environ.get("GAEPSI_FAULT_TRIES", "3")))
SEED = int(os.environ.get("GAEPSI_FAULT_SEED") or random.SystemRandom().randrange(2**31))


def moments(case: str, low: float, high: float, n: int = TRIES) -> list[float]:
    """``n`` moments (seconds) in [low, high), the same for one case and seed."""
    rng = random.Random(SEED ^ zlib.crc32(case.encode()))
    return [rng.uniform(low, high) for _ in range(n)]


def record(case: str, moment: float | str, outcome: str, **detail) -> None:
    """One try's outcome, for the docs table (only where GAEPSI_FAULT_RECORD names a file)."""
    path = os.environ.get("GAEPSI_FAULT_RECORD")
    if not path:
        return
    entry = {"case": case, "moment": moment if isinstance(moment, str) else round(moment, 3),
             "outcome": outcome, "seed": SEED, "time": time.time(), **detail}
    with open(path, "a") as fh:
        fh.write(json.dumps(entry) + "\n")


def alive(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def wait_gone(pids, timeout: float) -> float | None:
    """Seconds until none of ``pids`` is alive; None if some still are after ``timeout``."""
    t0 = time.monotonic()
    while any(alive(p) for p in pids):
        if time.monotonic() - t0 > timeout:
            return None
        time.sleep(0.01)
    return time.monotonic() - t0


def temp_leftovers(folder: Path) -> list[str]:
    """The atomic writers' temporary names (``.NAME.tmp-...``) under ``folder``."""
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob(".*.tmp-*"))


# --- a clean run of the small demo: what every repaired run must equal --------------------------

FINAL = ("frames", "pyramids", "timemachine", "limits.json")


def final_outputs(out: Path) -> dict[str, str]:
    """sha256 of every final output file under ``out`` (not logs, benchmarks, work/, the lock)."""
    sums = {}
    for top in FINAL:
        base = Path(out) / top
        for path in ([base] if base.is_file() else sorted(base.rglob("*"))):
            if path.is_file():
                sums[str(path.relative_to(out))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return sums


def fault_config(folder: Path) -> Path:
    """The small demo (2 frames, 128 px wide), its particles and layers kept (the damage cases
    need them)."""
    from test_workflow_util import small_config

    folder.mkdir(parents=True, exist_ok=True)
    configfile = small_config(folder, snapshots=2, width=128, video=(128, 72))
    config = yaml.safe_load(configfile.read_text()) | {"keep": ["particles", "layers"]}
    configfile.write_text(yaml.safe_dump(config))
    return configfile


@pytest.fixture(scope="session")
def clean_run(tmp_path_factory):
    """(folder, final outputs' sha256, seconds it took) of one undisturbed run."""
    from test_workflow_util import snakemake

    folder = tmp_path_factory.mktemp("clean")
    t0 = time.monotonic()
    run = snakemake(folder, fault_config(folder))
    took = time.monotonic() - t0
    assert run.returncode == 0, run.stdout[-3000:]
    return folder, final_outputs(folder / "out"), took
