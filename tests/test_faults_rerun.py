"""Fault suite, the same command repairs the run (issue 27; docs/reliability.md, "Faults"): a
real local Snakemake run of the small demo, killed at a random moment of its run -- Snakemake
itself by SIGKILL, SIGTERM or SIGINT, or its job server by SIGKILL -- then the very same command
again, from the same working directory: it must finish (rc 0) with final outputs byte for byte
those of a clean run, no process of the killed run left, no temporary name left in the output.
After a SIGKILL, Snakemake's own lock is left behind and the rerun says it removed it."""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from faults_util import (SEED, alive, clean_run, fault_config, final_outputs, moments,  # noqa: F401
                         record, temp_leftovers, wait_gone)
from test_workflow_util import descendants, snakemake_command

pytestmark = [pytest.mark.faults, pytest.mark.slow]

CASES = [("snakemake", signal.SIGKILL), ("snakemake", signal.SIGTERM), ("snakemake", signal.SIGINT),
         ("job server", signal.SIGKILL)]


@pytest.mark.parametrize("target,sig", CASES, ids=[f"{t.replace(' ', '')}-{s.name}" for t, s in CASES])
def test_the_same_command_repairs_a_killed_run(tmp_path, clean_run, target, sig):
    _, sums, took = clean_run
    case = f"kill {target} {sig.name}, rerun"
    for i, moment in enumerate(moments(case, 0.5, max(1.0, 0.9 * took))):
        folder = tmp_path / str(i)
        configfile = fault_config(folder)
        command = snakemake_command(folder, configfile)
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        seen: set[int] = set()
        victim = None
        deadline = time.monotonic() + moment
        while time.monotonic() < deadline and proc.poll() is None:
            seen.update(descendants(proc.pid))
            time.sleep(0.02)
        if target == "snakemake":
            victim = proc.pid
        else:
            victim = next((p for p in seen if alive(p) and "pipeline.jobserver" in _cmd(p)), None)
        finished = proc.poll() is not None
        if victim is not None and not finished:
            os.kill(victim, sig)
        first, _ = proc.communicate(timeout=300)
        gone = wait_gone(seen, 15)
        where = f"try {i} at {moment:.2f} s (seed {SEED})"
        assert gone is not None, f"{case}: processes of the killed run alive 15 s on, {where}: " + \
            " | ".join(_cmd(p) for p in seen if alive(p))
        locked = (folder / ".snakemake" / "locks").exists() and any((folder / ".snakemake" / "locks").iterdir())
        again = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               timeout=300)
        assert again.returncode == 0, f"{case}: the rerun failed, {where}:\n{first[-1500:]}\n---\n" + \
            again.stdout[-3000:]
        if locked:
            assert "removed Snakemake's stale lock" in again.stdout, again.stdout[-2000:]
        assert final_outputs(folder / "out") == sums, f"{case}: outputs differ from a clean run, {where}"
        assert not temp_leftovers(folder / "out"), temp_leftovers(folder / "out")
        outcome = ("finished before the kill; " if finished or victim is None else
                   f"killed (rc {proc.returncode}); ") + \
            ("stale Snakemake lock removed; " if locked else "") + "rerun rc 0, outputs identical"
        record(case, moment, outcome)


def _cmd(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""
