"""Fault suite, the same command repairs the run (issue 27; docs/reliability.md, "Faults"): a
real local Snakemake run of the small demo, killed at a random moment of its run -- Snakemake
itself by SIGKILL, SIGTERM or SIGINT, or its job server by SIGKILL -- then the very same command
again, from the same working directory.

Each try is a chain: the run killed by one case, its rerun (the same command) killed by the
next, ... every case once in a random order, then the same command once more: it must finish
(rc 0) with final outputs byte for byte those of a clean run and no temporary name left; after
every kill no process of the killed run is left, and a rerun that gets past its plan says it
removed the stale Snakemake lock a SIGKILL left. Each moment is drawn in the run's own progress
(after k of its jobs, plus up to 0.5 s; or early, while it plans), so that a loaded machine
moves it with the run; a chain is cheaper than a clean start per case (one run's work, five
Snakemake starts), and the tries' chains run side by side."""
from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from faults_util import (SEED, TRIES, Progress, alive, clean_run, fault_config,  # noqa: F401
                         final_outputs, record, temp_leftovers, wait_gone)
from test_workflow_util import snakemake_command

pytestmark = [pytest.mark.faults, pytest.mark.slow]

CASES = [("snakemake", signal.SIGKILL), ("snakemake", signal.SIGTERM), ("snakemake", signal.SIGINT),
         ("job server", signal.SIGKILL)]


def _locked(folder: Path) -> bool:
    locks = folder / ".snakemake" / "locks"
    return locks.exists() and any(locks.iterdir())


def _chain(i: int, folder: Path, sums: dict) -> list[tuple]:
    """One try: every case once, in a random order, each killing the rerun of the one before
    (a case whose run ended before its moment is tried again, from a fresh start, at most twice);
    then the same command once more. Returns (case, moment, outcome) per case struck."""
    rng = random.Random(f"{SEED}-rerun-{i}")
    configfile = fault_config(folder)
    command = snakemake_command(folder, configfile)
    pending = rng.sample(CASES, len(CASES))
    missed = {case: 0 for case in CASES}
    history = []
    while pending:
        target, sig = pending.pop(0)
        case = f"kill {target} {sig.name}, rerun"
        locked = _locked(folder)
        run = Progress(command)
        moment = run.strike(rng, early=target == "snakemake")
        victim = None
        if moment is not None:
            if target == "snakemake":
                victim = run.proc.pid
            elif run._wait(lambda: any("pipeline.jobserver" in _cmd(p) for p in run.seen if alive(p)), 5):
                victim = next((p for p in run.seen if alive(p) and "pipeline.jobserver" in _cmd(p)), None)
        if victim is not None and run.proc.poll() is None:
            os.kill(victim, sig)
        text = run.finish()
        where = f"try {i}, {case} {moment or 'never'} (seed {SEED}; chain so far: {history})"
        gone = wait_gone(run.seen, 15)
        assert gone is not None, f"processes of the killed run alive 15 s on, {where}: " + \
            " | ".join(_cmd(p) for p in run.seen if alive(p))
        if locked and run.total is not None:
            assert "removed Snakemake's stale lock" in text, f"{where}\n{text[-2000:]}"
        if victim is None or moment is None:
            # it ended first: it must have repaired the run; the case again, from a fresh start
            assert run.proc.returncode == 0, f"{where}: ended by itself, rc {run.proc.returncode}\n{text[-3000:]}"
            assert final_outputs(folder / "out") == sums, f"outputs differ from a clean run, {where}"
            shutil.rmtree(folder / "out")
            shutil.rmtree(folder / ".snakemake")
            history.append((case, "finished before the kill", "run rc 0, outputs identical (not struck)"))
            missed[(target, sig)] += 1
            if missed[(target, sig)] <= 2:
                pending.append((target, sig))
            continue
        history.append((case, moment, f"killed (rc {run.proc.returncode}); "
                        + ("stale Snakemake lock removed by the rerun; " if _locked(folder) else "")))
    locked = _locked(folder)
    again = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           timeout=300)
    where = f"try {i} (seed {SEED}): {history}"
    assert again.returncode == 0, f"the rerun failed, {where}:\n" + again.stdout[-3000:]
    if locked:
        assert "removed Snakemake's stale lock" in again.stdout, f"{where}\n{again.stdout[-2000:]}"
    assert final_outputs(folder / "out") == sums, f"outputs differ from a clean run, {where}"
    assert not temp_leftovers(folder / "out"), temp_leftovers(folder / "out")
    return [(case, moment, outcome if "not struck" in outcome else
             outcome + "the same command repairs: rc 0, outputs identical") for case, moment, outcome in history]


def test_the_same_command_repairs_a_killed_run(tmp_path, clean_run):
    """The tries' chains run side by side (each in its own folder): on a loaded machine they
    take their share of it together, not one after another."""
    _, sums, _ = clean_run
    with ThreadPoolExecutor(TRIES) as pool:
        chains = [pool.submit(_chain, i, tmp_path / str(i), sums) for i in range(TRIES)]
        results = [chain.result() for chain in chains]
    for entries in results:
        for case, moment, outcome in entries:
            record(case, moment, outcome)
    struck = [case for entries in results for case, _, outcome in entries if "not struck" not in outcome]
    for target, sig in CASES:
        assert struck.count(f"kill {target} {sig.name}, rerun") >= TRIES, (target, sig, results)


def _cmd(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""
