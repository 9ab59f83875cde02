"""Helpers of the fault suite (tests/test_faults_*.py; no tests here; docs/reliability.md,
"Faults"): each case is tried ``TRIES`` times (GAEPSI_FAULT_TRIES, default 3) at moments drawn
from a seeded generator (GAEPSI_FAULT_SEED, else a fresh seed printed in the failure message),
and every try's outcome is appended to GAEPSI_FAULT_RECORD (JSON lines) when that is set:
bench/faults_bench.py runs the suite so and writes the table of docs/reliability.md from it.
"""
from __future__ import annotations

import json
import os
import random
import time
import zlib
from pathlib import Path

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
