"""Fault suite, no orphans (issue 27; docs/reliability.md, "No orphans"): the process chain of a
local workflow job -- the run's process with GAEPSI_RUN set and the real job server
(pipeline/jobserver.py), a bash wrapper ``pipeline raster ... > log 2>&1`` as Snakemake starts
it, the ``pipeline`` client and the server's forked command -- and one of them killed at a
random moment, from before the client could ask to die with its parent to mid-raster:

* the wrapper (SIGKILL): the client and the command go at once, no output appears afterwards;
* the run (SIGKILL, SIGTERM, SIGINT): the job server, the client and the command all go;
* the job server (SIGKILL): a command it had taken fails its job with one line and is not run a
  second time in the client; one it had not taken yet runs in the client and finishes.

The same chain as Snakemake's (tests/test_workflow_safety.py kills a real Snakemake job's
wrapper); here each case is cheap enough to try at several moments."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from faults_util import TRIES, SEED, alive, moments, record, wait_gone
from test_workflow_util import SCENE, descendants

pytestmark = [pytest.mark.faults, pytest.mark.slow]

PIPELINE = str(Path(sys.executable).with_name("pipeline"))
SHAPE = "3072x6144"        # a raster of a second or two on one thread

RUN = r"""
import json, os, subprocess, sys
from pipeline import jobserver
os.environ[jobserver.RUN_ENV] = str(os.getpid())       # what runtime.Run.start does
srv = jobserver.start()
wrapper = subprocess.Popen(["bash", "-c", sys.argv[1]])
print(json.dumps({"wrapper": wrapper.pid, "server": srv.proc.pid}), flush=True)
wrapper.wait()
srv.stop()
"""


@pytest.fixture(scope="module")
def particles(tmp_path_factory):
    base = tmp_path_factory.mktemp("orphans")
    for argv in (["synth", "--out", str(base / "snaps"), "--n", "20", "--snapshots", "1", "--seed", "3"],
                 ["remap", str(base / "snaps" / "snap_000"), "--scene", SCENE, "--matrix",
                  "3,1,0;2,1,0;0,2,1", "--out", str(base / "snap.particles")]):
        proc = subprocess.run([PIPELINE, *argv], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
    return base / "snap.particles"


def _start(tmp_path, particles):
    out = tmp_path / "maps.exr"
    command = (f"{PIPELINE} raster {particles} --scene {SCENE} --shape {SHAPE} --threads 1"
               f" --out {out} > {tmp_path / 'job.log'} 2>&1; echo $? > {tmp_path / 'job.rc'}")
    env = {k: v for k, v in os.environ.items() if not k.startswith("GAEPSI_JOBSERVER")}
    run = subprocess.Popen([sys.executable, "-c", RUN, command], stdout=subprocess.PIPE, text=True,
                           env=env)
    pids = json.loads(run.stdout.readline())
    return run, pids, out


def _watch(run, until: float) -> set[int]:
    """The run's processes seen until ``until`` (monotonic), polled every 10 ms."""
    seen = set()
    while time.monotonic() < until:
        seen.update(descendants(run.pid))
        time.sleep(0.01)
    return seen


def _finish(run):
    try:
        run.wait(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()


CASES = [("wrapper", signal.SIGKILL), ("run", signal.SIGKILL), ("run", signal.SIGTERM),
         ("run", signal.SIGINT)]


@pytest.mark.parametrize("target,sig", CASES, ids=[f"{t}-{s.name}" for t, s in CASES])
def test_no_process_outlives_its_killed_parent(tmp_path, particles, target, sig):
    case = f"kill {target} {sig.name}"
    for i, moment in enumerate(moments(case, 0.0, 2.0)):
        folder = tmp_path / str(i)
        folder.mkdir()
        run, pids, out = _start(folder, particles)
        t0 = time.monotonic()
        seen = _watch(run, t0 + moment)
        victim = pids["wrapper"] if target == "wrapper" else run.pid
        running = alive(pids["wrapper"]) and not out.exists()
        os.kill(victim, sig)
        killed, killed_at = time.monotonic(), time.time()
        command = seen - {pids["server"], run.pid} if target == "wrapper" else seen | {run.pid}
        gone = wait_gone(command, 10)
        _finish(run)
        time.sleep(0.3)
        log = (folder / "job.log").read_text() if (folder / "job.log").exists() else ""
        where = f"try {i} at {moment:.2f} s (seed {SEED}): {log[-1500:]}"
        if not running:
            outcome = "finished before the kill"
            assert out.exists(), where
        else:
            assert gone is not None, f"{case}: processes alive 10 s after the kill: " + where
            # (an output renamed into place as the signal went out is no orphan's)
            late = out.exists() and out.stat().st_mtime > killed_at + 0.1
            assert not late, f"{case}: the output appeared after the kill, " + where
            outcome = f"all gone in {gone:.2f} s, " + ("output renamed at the kill" if out.exists()
                                                       else "no output")
        record(case, moment, outcome, gone_s=gone, after_kill_s=round(time.monotonic() - killed, 2))


def test_a_lost_job_server_fails_the_job_once_it_took_the_command(tmp_path, particles):
    case = "kill job server SIGKILL"
    outcomes = []
    for i, moment in enumerate(moments(case, 0.3, 3.0)):
        folder = tmp_path / str(i)
        folder.mkdir()
        run, pids, out = _start(folder, particles)
        t0 = time.monotonic()
        _watch(run, t0 + moment)
        taken = bool([p for p in descendants(pids["server"])])
        os.kill(pids["server"], signal.SIGKILL)
        _finish(run)
        log = (folder / "job.log").read_text()
        rc = int((folder / "job.rc").read_text())
        where = f"try {i} at {moment:.2f} s (seed {SEED}): rc {rc}: {log[-1500:]}"
        if "went away while it ran this command" in log:
            assert rc == 1 and not out.exists(), where
            assert "Traceback" not in log and "raster" not in log.split("went away")[1], where
            outcome = "failed with one line, not run again"
        else:
            # the server died before it took the command: the client ran it itself
            assert not taken and rc == 0 and out.exists(), where
            outcome = "not taken yet: ran in the client"
        outcomes.append(outcome)
        record(case, moment, outcome)
    assert len(outcomes) == TRIES
