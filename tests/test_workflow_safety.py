"""Workflow safety (issue 16 items 6 and 9, docs/reliability.md "Workflow"): the output-folder lock
with two real Snakemake processes from different working directories, a stale lock taken over,
and a stage that dies with its killed shell wrapper instead of writing its output afterwards."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from pipeline.errors import InputError
from pipeline.lock import LOCK_NAME, acquire, check_free, release
from faults_util import wait_gone
from test_workflow_util import (cmdline, descendants, failed_jobs, small_config, snakemake, snakemake_command,
                                started_jobs)


def _configs(tmp_path, **kwargs):
    """Two working directories, one output folder (absolute) between them."""
    out = tmp_path / "shared_out"
    paths = []
    for name in ("a", "b"):
        work = tmp_path / name
        work.mkdir()
        configfile = small_config(work, **kwargs)
        config = yaml.safe_load(configfile.read_text()) | {"output": str(out)}
        configfile.write_text(yaml.safe_dump(config))
        paths.append((work, configfile))
    return out, paths


def _lock_holder(out: Path) -> int | None:
    try:
        return json.loads((out / LOCK_NAME).read_text())["pid"]
    except (OSError, ValueError, KeyError):
        return None


def _wait_for_lock(out: Path, pid: int, proc, timeout=120) -> None:
    deadline = time.monotonic() + timeout
    while _lock_holder(out) != pid:
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        assert time.monotonic() < deadline, "the first run never took the lock"
        time.sleep(0.05)


def test_lock_is_reentrant_and_refuses_another_process(tmp_path):
    out = tmp_path / "o"
    acquire(out)
    acquire(out)                                        # the same process again: fine
    holder = subprocess.run([sys.executable, "-c", f"from pipeline.lock import acquire; acquire({str(out)!r})"],
                            capture_output=True, text=True)
    assert holder.returncode != 0
    assert f"{out}: the output folder is in use by another run: pid {os.getpid()} on " in holder.stderr
    release(out)
    again = subprocess.run([sys.executable, "-c", f"from pipeline.lock import acquire; acquire({str(out)!r})"],
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr


def test_lock_of_a_dead_process_is_taken_over(tmp_path):
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-c", "import sys, time; from pipeline.lock import acquire; "
                             f"acquire({str(out)!r}); print('held', flush=True); time.sleep(60)"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    with pytest.raises(InputError, match=f"pid {proc.pid} on "):
        acquire(out)
    proc.kill()
    proc.wait()
    assert _lock_holder(out) == proc.pid                # its file stays behind, naming the dead pid
    acquire(out)
    assert _lock_holder(out) == os.getpid()
    release(out)


def test_check_free_names_the_holder_and_holds_nothing(tmp_path):
    """The Snakefile's parse-time check: refused while another process holds the lock, silent
    where there is no lock yet (creating nothing) or its holder is gone."""
    out = tmp_path / "o"
    check_free(out)                                     # no folder yet: free, nothing made
    assert not out.exists()
    proc = subprocess.Popen([sys.executable, "-c", "import time; from pipeline.lock import acquire; "
                             f"acquire({str(out)!r}); print('held', flush=True); time.sleep(60)"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match=f"in use by another run: pid {proc.pid} on "):
            check_free(out)
    finally:
        proc.kill()
        proc.wait()
    check_free(out)                                     # its holder died: free
    acquire(out)                                        # and the probe held nothing
    check_free(out)                                     # this process's own lock: free
    release(out)


@pytest.mark.slow
def test_two_snakemake_runs_on_one_output(tmp_path):
    """A second run from another working directory stops at once, naming the folder and the
    first run's pid; the first one finishes; after the first is killed, its stale lock is taken."""
    out, [(wa, ca), (wb, cb)] = _configs(tmp_path, snapshots=2, width=256, video=(128, 72))
    first = subprocess.Popen(snakemake_command(wa, ca), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
    try:
        _wait_for_lock(out, first.pid, first)
        t0 = time.monotonic()
        second = snakemake(wb, cb)
        took = time.monotonic() - t0
        assert second.returncode != 0
        assert f"{out}: the output folder is in use by another run: pid {first.pid} on " in second.stdout, \
            second.stdout[-3000:]
        assert not started_jobs(second.stdout) and took < 60, second.stdout[-3000:]
        text, _ = first.communicate(timeout=600)
    finally:
        if first.poll() is None:
            first.kill()
    assert first.returncode == 0, text[-3000:]
    assert (out / "timemachine" / "tm.json").exists()

    # A run killed outright leaves its lock file behind; the next run takes it over.
    killed = subprocess.Popen(snakemake_command(wa, ca, "--forceall"), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, start_new_session=True)
    _wait_for_lock(out, killed.pid, killed)
    os.killpg(killed.pid, signal.SIGKILL)
    killed.wait()
    assert _lock_holder(out) == killed.pid
    taken = snakemake(wb, cb, "--forceall", str(out / "snapshots" / "snap_000"))
    assert taken.returncode == 0, taken.stdout[-3000:]
    assert _lock_holder(out) not in (None, killed.pid)


@pytest.mark.slow
def test_stage_dies_with_its_killed_wrapper(tmp_path):
    """Kill the shell wrapper of a running colormap job: the stage's client goes at once (SIGTERM
    from PR_SET_PDEATHSIG, or at its start if the wrapper was gone before it could ask for that),
    its command in the job server with it, Snakemake records the failure, and no output appears
    afterwards. (tests/test_faults_orphans.py kills each process of the chain at random moments.)"""
    # 12288 px wide (~80 Mpx): the colormap stage (one thread) runs for seconds, not a fraction of one
    configfile = small_config(tmp_path, snapshots=1, width=12288, video=(512, 288))
    config = yaml.safe_load(configfile.read_text())
    config["synthetic"]["n"] = 24
    configfile.write_text(yaml.safe_dump(config))
    out = tmp_path / "out"
    proc = subprocess.Popen(snakemake_command(tmp_path, configfile), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    stage = wrapper = None
    try:
        deadline = time.monotonic() + 300
        while stage is None and time.monotonic() < deadline and proc.poll() is None:
            for pid in descendants(proc.pid):
                argv = cmdline(pid).split()
                if argv and os.path.basename(argv[0]).startswith("python") and "colormap" in argv:
                    stage = pid
                    break
            time.sleep(0.01)
        assert stage, "the colormap job was never seen running"
        with open(f"/proc/{stage}/stat") as fh:
            wrapper = int(fh.read().rsplit(")", 1)[1].split()[1])
        assert "bash" in cmdline(wrapper) or "sh" in os.path.basename(cmdline(wrapper).split()[0])
        # its command: the job server's child (the server: the descendant running pipeline.jobserver)
        server = [p for p in descendants(proc.pid) if "pipeline.jobserver" in cmdline(p)]
        commands: list[int] = []
        while server and not commands and Path(f"/proc/{stage}").exists() and time.monotonic() < deadline:
            commands = descendants(server[0])
            time.sleep(0.01)
        assert Path(f"/proc/{stage}").exists(), "the stage finished before it could be killed: make it bigger"
        os.kill(wrapper, signal.SIGKILL)
        gone_after = wait_gone([stage, *commands], 30)
        text, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    # a bound for a loaded machine: the signals go at once, the server looks every 0.2 s
    assert gone_after is not None and gone_after < 5, f"the stage outlived its wrapper by {gone_after} s"
    assert ("colormap", "out/work/snap_000.layers") in failed_jobs(text), text[-3000:]
    time.sleep(2)
    assert not list((out / "work").glob("snap_000.layers*")), "the stage wrote its output after its job failed"
