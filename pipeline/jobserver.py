"""Cheap job starts for a local workflow run: a fork server with the stages already imported.

A workflow job is ``pipeline STAGE ... > LOG 2>&1`` (a rule's shell command). Started cold, each
such process spends most of a small frame's time importing numpy, cffi, h5py, the scene's schema
and the stage modules (bench/results/many_frames.json). For a local run the Snakefile's onstart
starts this server once (``start``), with those modules imported and the C core loaded, and puts
its socket in ``GAEPSI_JOBSERVER`` for the jobs. ``pipeline`` (pipeline/cli.py) then hands its
arguments, working directory, environment and its stdin/stdout/stderr to the server (``forward``)
and waits; the server forks a child that runs the command on those descriptors and sends back
its exit status, which the command exits with. So every job stays the rule's own process in
Snakemake's eyes (its shell command, log, exit status and kill), only without the imports. Its
benchmark file then measures the small waiting process: the command's own CPU seconds and peak
RSS are the last line of its log.

Isolation as before: each command runs in its own forked process (a crash or a leak ends with
it); the server runs no stage code itself, so no OpenMP team or open file is inherited. A
command whose client is killed (Snakemake cancelling a job) is sent SIGTERM; the children die
with the server, and the server with its parent (PR_SET_PDEATHSIG). Without a reachable server
(Slurm jobs, a plain ``pipeline`` call, a server gone) the command runs in its own process as
always; but once the server has taken a command (its "started" answer), a server lost meanwhile
fails the job with one line: the command is never run a second time outside the server
(docs/reliability.md, "No orphans"). docs/workflow.md, "Job start".

No orphans: a local run's Snakemake process puts its pid in ``GAEPSI_RUN`` (pipeline/runtime.py);
every ``pipeline`` command started with it (``watch_run``) stops if that process is not among its
ancestors (its job's wrapper already killed) and, while it runs, as soon as that process ends
(a pidfd, else a 0.5 s poll). So no command outlives the run that started it, whichever process
of the chain (Snakemake, the job's shell, the job server) is killed, and however.
"""
from __future__ import annotations

import json
import os
import select
import signal
import socket
import struct
import sys
import time

ENV = "GAEPSI_JOBSERVER"
DIR_PREFIX = "gaepsi-jobs-"     # the server's folder in the temporary directory: DIR_PREFIX<run pid>-...
RUN_ENV = "GAEPSI_RUN"          # the pid of the local run's Snakemake process (pipeline/runtime.py)
# The stage modules a workflow job imports (pipeline/stages/: COMMANDS), imported once here.
# and what their first call imports (the scene's schema check and colours, the image codecs).
PRELOAD = ("numpy", "pipeline.snapshot", "pipeline.scene", "pipeline.stages.remap",
           "pipeline.stages.raster", "pipeline.stages.limits", "pipeline.stages.colormap",
           "pipeline.stages.composite", "pipeline.stages.pyramid", "pipeline.stages.video",
           "pipeline.stages.timemachine", "jsonschema", "matplotlib.colors", "OpenImageIO", "PIL.Image", "scipy.spatial")
_HEADER = struct.Struct("!I")


def _send(conn: socket.socket, obj) -> None:
    data = json.dumps(obj).encode()
    conn.sendall(_HEADER.pack(len(data)) + data)


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise ConnectionError("the job server closed the connection")
        data += chunk
    return data


def _recv(conn: socket.socket):
    (n,) = _HEADER.unpack(_recv_exact(conn, _HEADER.size))
    return json.loads(_recv_exact(conn, n))


# --- the client side (pipeline/cli.py) ------------------------------------------------------

def _mpi_rank() -> bool:
    """Whether this process is an MPI rank (mpiexec/srun's PMI context is this process's own)."""
    return any(k.startswith(("PMI_", "PMIX_", "OMPI_", "HYDRA_", "MPI_LOCALRANKID"))
               for k in os.environ)


class ServerLost(Exception):
    """The job server went away after it had taken the command (see ``forward``)."""


def forward(argv: list[str]) -> int | None:
    """Run ``pipeline ARGV`` in the job server named by GAEPSI_JOBSERVER, on this process's
    stdin/stdout/stderr and working directory; its exit status. None where no server takes the
    command (then the caller runs it itself), and for MPI: ``pipeline huge`` and any MPI rank.
    Raises ``ServerLost`` where the server took the command (it answered "started") and went
    away before its exit status came: the command may have run in part, in a process that is
    gone with the server; it must not run again here."""
    path = os.environ.get(ENV)
    if not path or (argv and argv[0] == "huge") or _mpi_rank():
        return None
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        try:
            conn.connect(path)
            request = json.dumps({"argv": argv, "cwd": os.getcwd(), "env": dict(os.environ)}).encode()
            socket.send_fds(conn, [_HEADER.pack(len(request))], [0, 1, 2])
            conn.sendall(request)
            started = _recv(conn)
        except (OSError, ConnectionError, ValueError):
            return None          # no server, or it went away before it started the command
        if not isinstance(started, dict) or "started" not in started:
            return None
        try:
            reply = _recv(conn)
        except (OSError, ConnectionError, ValueError) as err:
            raise ServerLost(f"the job server (pid {started.get('server')}) went away while it ran "
                             f"this command (pid {started['started']}): the job fails, the command "
                             f"is not run again outside its run") from err
    finally:
        conn.close()
    # The job's benchmark file measures this small process; the command's own figures go to
    # its log (the job's stderr) instead.
    print(f"job server: {reply['command']} took {reply['cpu_seconds']:.2f} CPU s, max RSS "
          f"{reply['max_rss_mb']:.0f} MB", file=sys.stderr)
    return int(reply["status"])


# --- every command process -----------------------------------------------------------------

PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int | None = None) -> None:
    """Ask the kernel to SIGTERM this process when its parent dies (Linux PR_SET_PDEATHSIG).

    A workflow job is ``bash -c '... pipeline STAGE ...'`` under Snakemake (or under a Slurm job
    step); if that wrapper is killed, Snakemake records the job as failed, and the stage must not
    go on to write its output afterwards (docs/reliability.md, "No orphans"). Outputs are written
    atomically (pipeline/atomic.py), so a stage killed here leaves no output that looks done.
    ``parent``: the pid the parent must still have (a forked child passes its parent's pid from
    before the fork); by default this process's parent now. A parent gone before the request
    took effect: SIGTERM now. A no-op where prctl does not exist."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return
    if parent is None:
        parent = os.getppid()
    if prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        return
    if os.getppid() != parent:             # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


def _parent_of(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def is_ancestor(pid: int, of: int | None = None) -> bool:
    """Whether ``pid`` is an ancestor of process ``of`` (this one by default), from /proc."""
    current = os.getpid() if of is None else of
    for _ in range(64):
        current = _parent_of(current)
        if current is None or current <= 1:
            return pid == current
        if current == pid:
            return True
    return False


def _orphaned(run: int, argv) -> None:
    what = " ".join(["pipeline", *argv[:1]])
    print(f"error: {what}: its workflow run (Snakemake pid {run}) is gone; stopping (no job "
          f"outlives its run)", file=sys.stderr, flush=True)
    os.kill(os.getpid(), signal.SIGTERM)


def watch_run(argv=(), environ=os.environ) -> int | None:
    """Stop this command (SIGTERM) when the workflow run named by GAEPSI_RUN ends: at once if
    that process is not an ancestor of this one (the job's shell was killed before this process
    could ask to die with it), else from a daemon thread as soon as it exits. Returns the run's
    pid, or None where no run is named (a plain ``pipeline`` call, a Slurm job)."""
    try:
        run = int(environ.get(RUN_ENV, ""))
    except ValueError:
        return None
    if not is_ancestor(run):
        _orphaned(run, list(argv))
        return run
    import threading

    try:
        fd = os.pidfd_open(run)
    except (AttributeError, OSError):
        fd = None
    if fd is not None and not is_ancestor(run):     # the pidfd may name a reused pid: look again
        os.close(fd)
        _orphaned(run, list(argv))
        return run

    def wait():
        if fd is not None:
            select.select([fd], [], [])
        else:
            while is_ancestor(run):
                time.sleep(0.5)
        _orphaned(run, list(argv))

    threading.Thread(target=wait, name="gaepsi-run-watch", daemon=True).start()
    return run


# --- the server side ------------------------------------------------------------------------

def _child(request: dict, fds: list[int], server: int) -> None:
    """In the forked child: run the command on the client's descriptors; never returns."""
    status = 1
    try:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        die_with_parent(server)              # the server gone (even before the fork): the command goes too
        from .stages import run_command as main
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        sys.argv = ["pipeline", *request["argv"]]
        try:
            status = main(request["argv"])
        except SystemExit as exit_:
            status = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
        except BaseException:  # noqa: BLE001 -- a traceback like the command's own
            import traceback
            traceback.print_exc()
            status = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(status & 0xFF if isinstance(status, int) else 1)


def _status(wait_status: int) -> int:
    """A child's exit status as a shell reports it (128 + signal for a killed one)."""
    if os.WIFSIGNALED(wait_status):
        return 128 + os.WTERMSIG(wait_status)
    return os.WEXITSTATUS(wait_status)


def serve(path: str, ready=None, stats_path: str | None = None) -> None:
    """Preload, listen on the Unix socket ``path`` and run commands until SIGTERM/SIGINT; then
    write the commands' count and CPU seconds per stage to ``stats_path`` (JSON)."""
    import importlib

    try:
        die_with_parent(int(os.environ[RUN_ENV]))     # the run's Snakemake process
    except (KeyError, ValueError):
        die_with_parent()
    for name in PRELOAD:
        importlib.import_module(name)
    from . import _core, scene
    from ._core import passive_openmp
    passive_openmp()                   # before the core (libgomp) loads: what the stages want
    _core.lib()
    scene._schema()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(64)
    running: dict[int, tuple] = {}          # child pid -> (its client's connection, command)
    stats: dict[str, dict] = {}
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    if ready is not None:
        ready.write("ready\n")
        ready.flush()
    while not stop:
        try:
            readable, _, _ = select.select([listener, *(c for c, _ in running.values())], [], [],
                                           0.2)
        except InterruptedError:
            continue
        for conn in readable:
            if conn is listener:
                _accept(listener, running)
            else:                            # a client gone while its command runs
                pid = next(p for p, (c, _) in running.items() if c is conn)
                try:
                    os.kill(pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        _reap(running, stats)
    for pid in list(running):
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    while running:
        pid, _ = os.waitpid(-1, 0)
        entry = running.pop(pid, None)
        if entry is not None:
            entry[0].close()
    listener.close()
    if stats_path:
        with open(stats_path, "w") as fh:
            json.dump(stats, fh, indent=1)


def _accept(listener: socket.socket, running: dict) -> None:
    conn, _ = listener.accept()
    try:
        header, fds, _, _ = socket.recv_fds(conn, _HEADER.size, 3)
        if len(header) != _HEADER.size or len(fds) != 3:
            raise ConnectionError("a malformed request")
        (n,) = _HEADER.unpack(header)
        request = json.loads(_recv_exact(conn, n))
    except (OSError, ConnectionError, ValueError):
        conn.close()
        return
    sys.stdout.flush()
    sys.stderr.flush()
    server = os.getpid()
    pid = os.fork()
    if pid == 0:
        for other in (listener, conn, *(c for c, _ in running.values())):
            other.close()                    # only the server answers clients
        _child(request, fds, server)
    for fd in fds:
        os.close(fd)
    argv = request["argv"]
    running[pid] = (conn, argv[0] if argv else "")
    try:
        _send(conn, {"started": pid, "server": server})    # from now on the command is the server's
    except OSError:
        pass                                 # its client is gone: the select loop sends SIGTERM


def _reap(running: dict, stats: dict) -> None:
    while running:
        try:
            pid, wait_status, usage = os.wait4(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        entry = running.pop(pid, None)
        if entry is None:
            continue
        conn, command = entry
        total = stats.setdefault(command, {"commands": 0, "cpu_seconds": 0.0})
        total["commands"] += 1
        total["cpu_seconds"] += usage.ru_utime + usage.ru_stime
        try:
            _send(conn, {"status": _status(wait_status), "command": command,
                         "cpu_seconds": usage.ru_utime + usage.ru_stime,
                         "max_rss_mb": usage.ru_maxrss / 1024})
        except OSError:
            pass
        conn.close()


class Server:
    """The server process of a local run (Snakefile onstart .. onsuccess/onerror)."""

    def __init__(self):
        import subprocess
        import tempfile

        self.dir = tempfile.mkdtemp(prefix=f"{DIR_PREFIX}{os.getpid()}-")   # sweep() knows it
        self.path = os.path.join(self.dir, "socket")
        self.stats_path = os.path.join(self.dir, "stats.json")
        self.proc = subprocess.Popen([sys.executable, "-m", "pipeline.jobserver", self.path,
                                      self.stats_path],
                                     stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()      # after the imports: jobs start warm
        if line.strip() != "ready":
            self.proc.wait()
            raise RuntimeError(f"the job server did not start (exit {self.proc.returncode})")
        os.environ[ENV] = self.path

    def stop(self, stats_out: str | None = None) -> dict:
        """Stop the server (its running commands get SIGTERM) and remove its socket; the
        commands' count and CPU seconds per stage (also written to ``stats_out``, JSON)."""
        os.environ.pop(ENV, None)
        if self.proc.poll() is None:
            self.proc.terminate()
        self.proc.wait()                        # reaped: its CPU time counts for the run
        stats = {}
        if not os.path.isdir(self.dir):          # stopped already
            return stats
        if os.path.exists(self.stats_path):
            with open(self.stats_path) as fh:
                stats = json.load(fh)
            if stats_out:
                from .atomic import write_text
                os.makedirs(os.path.dirname(stats_out) or ".", exist_ok=True)
                write_text(stats_out, json.dumps(stats, indent=1) + "\n")
        for name in os.listdir(self.dir):
            os.unlink(os.path.join(self.dir, name))
        os.rmdir(self.dir)
        return stats


def sweep(tmp: str | None = None) -> list[str]:
    """Remove the job server folders (socket, counts) whose run's process is gone from this
    host: a run killed outright leaves its server's folder in the temporary directory."""
    import shutil
    import tempfile

    tmp = tmp or tempfile.gettempdir()
    removed = []
    try:
        names = os.listdir(tmp)
    except OSError:
        return removed
    for name in names:
        if not name.startswith(DIR_PREFIX):
            continue
        try:
            pid = int(name[len(DIR_PREFIX):].split("-", 1)[0])
        except ValueError:
            continue
        try:
            os.kill(pid, 0)
            continue                                   # its run is alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        shutil.rmtree(os.path.join(tmp, name), ignore_errors=True)
        removed.append(os.path.join(tmp, name))
    return removed


def start() -> Server:
    """Start a job server for this process's jobs (they inherit GAEPSI_JOBSERVER)."""
    return Server()


if __name__ == "__main__":
    serve(sys.argv[1], ready=sys.stdout, stats_path=sys.argv[2] if len(sys.argv) > 2 else None)
