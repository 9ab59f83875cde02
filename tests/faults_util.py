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
import re
import subprocess
import threading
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


# --- a run struck at a random moment of its own progress -------------------------------------

_STEPS = re.compile(r"^(\d+) of (\d+) steps")
_TOTAL = re.compile(r"^total\s+(\d+)\s*$")


class Progress:
    """A Snakemake run whose output is read as it goes (``lines``): its job count (``total``,
    from the job stats it prints before its first job) and jobs done (``done``), and every
    process seen below it (``seen``, polled while waiting). Moments are drawn in its progress,
    not in seconds, so that a loaded machine (a slower run) moves them with the run."""

    def __init__(self, command, env=None):
        self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=env)
        self.t0 = time.monotonic()
        self.lines: list[str] = []
        self.total: int | None = None
        self.done = 0
        self.eof = False
        self.seen: set[int] = set()
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            with self._changed:
                self.lines.append(line)
                m = _STEPS.match(line)
                if m:
                    self.done, self.total = int(m[1]), int(m[2])
                elif self.total is None and (m := _TOTAL.match(line)):
                    self.total = int(m[1])
                self._changed.notify_all()
        with self._changed:
            self.eof = True
            self._changed.notify_all()

    def _wait(self, ready, timeout: float) -> bool:
        """Poll the processes until ``ready()`` or the run's output ends; whether it was ready."""
        from test_workflow_util import descendants
        deadline = time.monotonic() + timeout
        while True:
            self.seen.update(descendants(self.proc.pid))
            with self._changed:
                if ready():
                    return True
                if self.eof or time.monotonic() > deadline:
                    return False
                self._changed.wait(0.1)   # (a /proc scan costs ~5 ms of CPU)

    def sleep(self, seconds: float) -> bool:
        """Wait ``seconds`` (processes polled); False if the run ended meanwhile."""
        until = time.monotonic() + seconds
        return self._wait(lambda: time.monotonic() >= until, seconds + 1) and self.proc.poll() is None

    def strike(self, rng: random.Random, early: bool = True) -> str | None:
        """Wait for a random moment of the run: after k of its jobs (k drawn below its job count)
        and a further 0-0.5 s, or (``early``, one draw in eight) 0.2-2.5 s after its start,
        before or while it plans. Returns where that moment fell; None if the run ended first."""
        if early and rng.random() < 1 / 8:
            delay = rng.uniform(0.2, 2.5)
            return f"{delay:.2f} s after the start" if self.sleep(delay) else None
        if not self._wait(lambda: self.total is not None, 300):
            return None
        k = rng.randrange(max(1, self.total - 1))
        delay = rng.uniform(0.0, 0.5)
        if not self._wait(lambda: self.done >= k, 300) or not self.sleep(delay):
            return None
        return f"after {k} of {self.total} jobs + {delay:.2f} s"

    def finish(self, timeout: float = 300) -> str:
        """Wait for the run's end; its output."""
        self._wait(lambda: False, timeout)
        self.proc.wait(timeout=10)
        self._reader.join(timeout=10)
        return "".join(self.lines)

    @property
    def text(self) -> str:
        with self._changed:
            return "".join(self.lines)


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
