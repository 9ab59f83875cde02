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


def test_an_output_path_that_is_a_file_is_one_line(tmp_path):
    """lock.check_free and acquire: a file where the folder should be (or above it) is said."""
    path = tmp_path / "out"
    path.write_text("not a folder")
    for call in (check_free, acquire):
        for target in (path, path / "sub"):
            with pytest.raises(InputError, match="the output path is a file, not a folder"):
                call(target)


def _stale_run(tmp_path, out: Path):
    """A killed run's traces: its Snakemake lock files naming files under ``out`` and the output
    lock file naming its (dead) holder; a live process of it (GAEPSI_RUN = its pid) if asked."""
    locks = tmp_path / ".snakemake" / "locks"
    locks.mkdir(parents=True)
    # (Snakemake writes the paths as the rules give them: relative to the working directory)
    (locks / "0.output.lock").write_text(f"{out.name}/frames/a.png\n{out}/pyramids/a.dzi\n")
    (locks / "0.input.lock").write_text(f"{out}/snapshots/a\n")
    (locks / "1.output.lock").write_text(f"{tmp_path}/other/frames/a.png\n")   # another output's run
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    out.mkdir()
    (out / LOCK_NAME).write_text(json.dumps({"pid": int(dead), "host": os.uname().nodename,
                                             "cwd": str(tmp_path), "started": time.time()}))
    return locks, int(dead)


def test_stale_snakemake_lock_removed_once_no_process_of_its_run_is_alive(tmp_path, monkeypatch):
    import io

    from pipeline import lock

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    locks, dead = _stale_run(tmp_path, out)
    # a job of that run still alive (its GAEPSI_RUN names the dead Snakemake): not unlocked
    job = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                           env={**os.environ, lock.RUN_ENV: str(dead)})
    try:
        acquire(out)
        assert lock.previous_holder[os.path.realpath(out)]["pid"] == dead
        with pytest.raises(InputError, match=f"processes of that run \\(pid {dead}\\) are still alive: {job.pid}"):
            lock.unlock_stale(out, err=io.StringIO(), wait=0.3)
        assert (locks / "0.output.lock").exists()
    finally:
        job.kill()
        job.wait()
    err = io.StringIO()
    assert [p.name for p in lock.unlock_stale(out, err=err)] == ["0.output.lock", "0.input.lock"]
    assert err.getvalue() == (f"removed Snakemake's stale lock (0.output.lock, 0.input.lock) of a killed "
                              f"run on {out} (pid {dead} on {os.uname().nodename}): none of its "
                              f"processes is alive\n")
    assert sorted(p.name for p in locks.iterdir()) == ["1.output.lock"]   # another output's: kept
    release(out)


def test_leftovers_of_killed_processes_are_swept(tmp_path):
    from pipeline import atomic, jobserver

    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)
    out = tmp_path / "out"
    (out / "work").mkdir(parents=True)
    gone = out / "work" / f".snap.maps.exr.tmp-{atomic.HOST}-{dead}-abcd1234.exr"
    gone_dir = out / "pyramids" / f".snap_files.tmp-{atomic.HOST}-{dead}-abcd_234"
    live = out / "work" / f".snap.layers.tmp-{atomic.HOST}-{os.getpid()}-abcd1234"
    other_host = out / "work" / f".snap.png.tmp-node-17-{dead}-abcd1234.png"
    gone.write_bytes(b"x")
    (gone_dir / "0").mkdir(parents=True)
    live.mkdir()
    other_host.write_bytes(b"x")
    servers = tmp_path / "tmp"
    (servers / f"{jobserver.DIR_PREFIX}{dead}-x1").mkdir(parents=True)
    (servers / f"{jobserver.DIR_PREFIX}{os.getpid()}-x2").mkdir()
    assert sorted(atomic.sweep(out)) == sorted([gone, gone_dir])
    assert live.exists() and other_host.exists()
    assert jobserver.sweep(str(servers)) == [str(servers / f"{jobserver.DIR_PREFIX}{dead}-x1")]
    assert [p.name for p in servers.iterdir()] == [f"{jobserver.DIR_PREFIX}{os.getpid()}-x2"]


def test_outputs_are_world_readable(tmp_path):
    """Files 0644 and folders 0755 under the usual umask, pyramid tile folders included."""
    import numpy as np

    from pipeline.atomic import atomic_dir, write_text
    from pipeline.pyramid import DeepZoomWriter

    old = os.umask(0o022)
    try:
        write_text(tmp_path / "a.json", "{}")
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "x").write_text("x")
        with DeepZoomWriter(tmp_path / "p.dzi", 300, 200, tile_size=128) as dz:
            dz.write_rows(np.zeros((200, 300, 3), np.uint8))
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755
    folders = [tmp_path / "p_files", *[p for p in (tmp_path / "p_files").rglob("*") if p.is_dir()]]
    assert {p.stat().st_mode & 0o777 for p in folders} == {0o755}
    tiles = [p for p in (tmp_path / "p_files").rglob("*") if p.is_file()]
    assert tiles and {p.stat().st_mode & 0o777 for p in tiles} == {0o644}
