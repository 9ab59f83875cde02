"""The job server of local workflow runs (pipeline/jobserver.py): a `pipeline` command handed to
it runs in a process forked from the server, on the caller's descriptors, working directory and
environment, and exits with the caller; without a server the command runs as before."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline import jobserver

PIPELINE = [sys.executable, "-m", "pipeline"]


@pytest.fixture
def server():
    srv = jobserver.start()
    try:
        yield srv
    finally:
        srv.stop()
    assert jobserver.ENV not in os.environ


def _env(srv):
    return {**os.environ, jobserver.ENV: srv.path}


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(p) for p in (task / "children").read_text().split()]
    return out


def test_command_runs_in_the_server_with_callers_cwd_fds_and_env(server, tmp_path):
    log = tmp_path / "synth.log"
    with open(log, "w") as fh:
        proc = subprocess.run(PIPELINE + ["synth", "--out", "snaps", "--n", "8", "--snapshots", "2",
                                          "--seed", "5"], cwd=tmp_path, stdout=fh,
                              stderr=subprocess.STDOUT, env=_env(server), timeout=120)
    assert proc.returncode == 0, log.read_text()
    assert "job server: synth took" in log.read_text().splitlines()[-1]   # its own CPU and RSS
    assert sorted(p.name for p in (tmp_path / "snaps").iterdir())[:2] == ["snap_000", "snap_001"]
    # an InputError: exit status 2 and its one line on the caller's stderr, no traceback
    proc = subprocess.run(PIPELINE + ["inspect", "no_such_snapshot"], cwd=tmp_path,
                          capture_output=True, text=True, env=_env(server), timeout=60)
    assert proc.returncode == 2
    assert "error:" in proc.stderr and "no_such_snapshot" in proc.stderr
    assert "Traceback" not in proc.stderr
    stats = server.stop()
    assert stats["synth"]["commands"] == 1 and stats["inspect"]["commands"] == 1
    assert stats["synth"]["cpu_seconds"] > 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _start_serve(srv, tmp_path):
    port = _free_port()
    client = subprocess.Popen(PIPELINE + ["serve", str(tmp_path), "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(srv))
    deadline = time.monotonic() + 60
    while not _listening(port):
        assert client.poll() is None and time.monotonic() < deadline, "serve never listened"
        time.sleep(0.05)
    [child] = _children(srv.proc.pid)            # the command: a child of the server
    return client, child, port


def test_killed_caller_takes_its_command_along(server, tmp_path):
    client, child, port = _start_serve(server, tmp_path)
    client.kill()                                # Snakemake cancelling the job
    client.wait()
    deadline = time.monotonic() + 5
    while _listening(port) or child in _children(server.proc.pid):
        assert time.monotonic() < deadline, "the command outlived its caller"
        time.sleep(0.05)


def test_command_killed_by_a_signal_exits_the_caller_as_a_shell_reports_it(server, tmp_path):
    client, child, _ = _start_serve(server, tmp_path)
    os.kill(child, signal.SIGKILL)               # a crash of the command: the server lives on
    assert client.wait(timeout=10) == 128 + signal.SIGKILL
    assert server.proc.poll() is None


def test_without_a_server_the_command_runs_itself(tmp_path):
    env = {**os.environ, jobserver.ENV: str(tmp_path / "no-such-socket")}
    proc = subprocess.run(PIPELINE + ["inspect", "no_such_snapshot"], cwd=tmp_path,
                          capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 2 and "no_such_snapshot" in proc.stderr
