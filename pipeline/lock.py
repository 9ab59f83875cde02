"""The output-folder lock: one workflow run per output folder, whatever its working directory.

Snakemake's own lock lives in the working directory's ``.snakemake/``, so two runs started from
different directories with the same ``output`` both run and write the same frames. This lock lives
in the output folder itself: ``OUTPUT/.pipeline.lock``, an ``flock`` held by the Snakemake process
for as long as it runs (the Snakefile's ``onstart`` takes it, and checks it when the Snakefile is
parsed, before the DAG is built; docs/reliability.md, "Workflow").

* The second run stops at once with an InputError naming the folder and the holder (pid, host,
  working directory, start time, read from the lock file).
* The kernel drops an flock when its holder dies, however it dies, so a lock left by a dead
  process is simply taken over (its file is rewritten with the new holder).
* The descriptor is not inherited by jobs (close-on-exec): a stage that outlives Snakemake does
  not keep the folder locked.
* Snakemake's own lock (``.snakemake/locks/`` of the working directory) stays behind when
  Snakemake is killed outright, and the same command then stops on ``LockException``.
  ``hold_for_workflow`` (the Snakefile's parse, with this lock held: no live Snakemake process of
  any run on this folder) removes the Snakemake locks that name files under this folder, once no
  process of their run is alive: the previous holder's pid (read from this lock file, with its
  host) and every local job of it (processes whose GAEPSI_RUN names that pid) are gone; it says so
  in one line. Where some are still alive it waits for them a little, then stops naming them.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path

from .errors import InputError

LOCK_NAME = ".pipeline.lock"
_held: dict[str, int] = {}          # resolved folder -> descriptor held by this process


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text())
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info["started"]))
        return f"pid {info['pid']} on {info['host']} (working directory {info['cwd']}, started {started})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process (its lock file names no holder)"


_HELD_ELSEWHERE = (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)   # flock: another holder


def _in_use(path: Path, folder) -> InputError:
    return InputError(f"the output folder is in use by another run: {_holder(path)}; wait for it "
                      f"to finish or choose another output", where=str(folder))


def _previous(path: Path) -> dict | None:
    try:
        info = json.loads(path.read_text())
        return info if isinstance(info, dict) and isinstance(info.get("pid"), int) else None
    except (OSError, ValueError):
        return None


previous_holder: dict[str, dict | None] = {}   # resolved folder -> the holder before this process


def _not_a_folder(folder) -> InputError:
    return InputError("the output path is a file, not a folder: remove it or choose another output",
                      where=str(folder))


def acquire(folder) -> Path:
    """Lock ``folder`` (created if missing) for this process; returns the lock file's path.
    Re-entrant within one process. Raises InputError if another live process holds it, or if
    ``folder`` (or a folder above it) is a file."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise _not_a_folder(folder) from None
    except OSError as err:
        raise InputError(f"cannot create the output folder: {err.strerror}", where=str(folder)) from None
    key = os.path.realpath(folder)
    path = Path(key) / LOCK_NAME
    if key in _held:
        return path
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as err:
        raise InputError(f"cannot create the lock file: {err.strerror}", where=str(path)) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        os.close(fd)
        if err.errno in _HELD_ELSEWHERE:
            raise _in_use(path, folder) from None
        raise InputError(f"cannot lock the output folder: {err.strerror}", where=str(folder)) from None
    previous_holder[key] = _previous(path)
    info = {"pid": os.getpid(), "host": socket.gethostname(), "cwd": os.getcwd(), "started": time.time()}
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    _held[key] = fd
    return path


def release(folder) -> None:
    """Give the lock up early (it also goes when the process ends)."""
    fd = _held.pop(os.path.realpath(folder), None)
    if fd is not None:
        os.close(fd)


def check_free(folder) -> None:
    """Raise the InputError that ``acquire`` would if another live process holds ``folder``'s
    lock; hold nothing, create nothing (no folder or lock file yet: free)."""
    key = os.path.realpath(folder)
    if key in _held:
        return
    if os.path.lexists(key) and not os.path.isdir(key):
        raise _not_a_folder(folder)
    try:
        fd = os.open(Path(key) / LOCK_NAME, os.O_RDWR | os.O_CLOEXEC)
    except NotADirectoryError:               # a file above it
        raise _not_a_folder(folder) from None
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno in _HELD_ELSEWHERE:
            raise _in_use(Path(key) / LOCK_NAME, folder) from None
    finally:
        os.close(fd)                    # also drops the probe's own lock


def real_run(workflow) -> bool:
    """The main Snakemake process of a run that executes jobs (not a dry run, not a process
    running jobs). When the Snakefile is parsed the executor is not chosen yet: the dry-run flag
    is then in the output settings."""
    settings = getattr(workflow, "output_settings", None)
    return (getattr(workflow, "is_main_process", True) and not getattr(workflow, "dryrun", False)
            and not getattr(settings, "dryrun", False))


def check_free_for_workflow(workflow, folder) -> None:
    """When the Snakefile is parsed, before the DAG is built: a second run stops there, naming
    the holder, instead of building its DAG from files the first run is writing and deleting
    (Snakemake then fails on a vanished temp file). The lock itself is taken by onstart."""
    if real_run(workflow):
        check_free(folder)


def hold_for_workflow(workflow, folder, err=None) -> None:
    """When the Snakefile is parsed and in onstart: lock ``folder`` in the main Snakemake process
    of a real run (not in a dry run, and not in the Snakemake processes that run jobs); the first
    time, remove the stale Snakemake locks of a killed run on it (``unlock_stale``)."""
    if real_run(workflow):
        first = os.path.realpath(folder) not in _held
        acquire(folder)
        if first:
            unlock_stale(folder, err=err)
            leftovers(folder, err=err)


def leftovers(folder, err=None) -> int:
    """Remove what killed processes left: the atomic writers' temporary names under ``folder``
    and the job servers' folders in the temporary directory (pipeline.atomic.sweep,
    pipeline.jobserver.sweep); one line saying how many, if any."""
    import sys

    from .atomic import sweep
    from .jobserver import sweep as sweep_servers

    removed = sweep(folder)
    servers = sweep_servers()
    if removed or servers:
        print(f"removed what killed processes left: {len(removed)} temporary output(s) under {folder}"
              f"{f', {len(servers)} job server folder(s)' if servers else ''}", file=err or sys.stderr)
    return len(removed) + len(servers)


# --- Snakemake's stale lock -------------------------------------------------------------------

RUN_ENV = "GAEPSI_RUN"         # = pipeline.jobserver.RUN_ENV (not imported: this module is light)


def _start_time(pid: int) -> float | None:
    """A process's start (seconds since the epoch), from /proc; None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        if fields[0] == "Z":
            return None
        with open("/proc/stat") as fh:
            boot = next(float(line.split()[1]) for line in fh if line.startswith("btime "))
        return boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError, StopIteration):
        return None


def run_processes(holder: dict) -> list[int]:
    """The processes of the run that ``holder`` (a lock file's record) names that are alive on
    this host: its Snakemake process (the same pid started before it took the lock, not a
    reused one) and its local jobs (GAEPSI_RUN=pid in their environment)."""
    pid = holder.get("pid")
    alive = []
    started = _start_time(pid) if isinstance(pid, int) and pid > 0 else None
    if started is not None and started <= float(holder.get("started", 0)) + 1:
        alive.append(pid)
    needle = f"\0{RUN_ENV}={pid}\0".encode()
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in (os.getpid(), pid):
            continue
        try:
            with open(f"/proc/{entry}/environ", "rb") as fh:
                env = b"\0" + fh.read()
        except OSError:
            continue
        if needle in env and _start_time(int(entry)) is not None:
            alive.append(int(entry))
    return alive


def _names_folder(lockfile: Path, folder: str) -> bool:
    try:
        keys = lockfile.read_text().split("\n")
    except OSError:
        return False
    prefix = folder.rstrip("/") + "/"
    return any(os.path.realpath(k.strip()).startswith(prefix) for k in keys if k.strip())


def stale_snakemake_locks(folder, workdir=".") -> list[Path]:
    """Snakemake's lock files in ``workdir/.snakemake/locks`` (N.input.lock, N.output.lock) of a
    run whose output lock names files under ``folder``."""
    locks = Path(workdir) / ".snakemake" / "locks"
    key = os.path.realpath(folder)
    found = []
    for output in sorted(locks.glob("*.output.lock")):
        if _names_folder(output, key):
            found.append(output)
            partner = output.with_name(output.name.replace(".output.", ".input."))
            if partner.exists():
                found.append(partner)
    return found


def unlock_stale(folder, workdir=".", err=None, wait: float = 10.0) -> list[Path]:
    """With ``folder``'s lock held by this process (so no Snakemake process of a run on it is
    alive): remove the Snakemake locks of the killed run on it once no process of that run is
    alive here (waiting up to ``wait`` s for its jobs to stop), saying so in one line on ``err``.
    Returns the lock files removed. Raises InputError naming the processes still alive."""
    import sys

    stale = stale_snakemake_locks(folder, workdir)
    if not stale:
        return []
    holder = previous_holder.get(os.path.realpath(folder)) or {}
    here = holder.get("host") in (None, socket.gethostname())
    deadline = time.monotonic() + wait
    alive = run_processes(holder) if here and holder else []
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = run_processes(holder)
    if alive:
        raise InputError(f"Snakemake's lock of an earlier run on this output stays: processes of "
                         f"that run (pid {holder.get('pid')}) are still alive: "
                         f"{', '.join(map(str, alive))}; wait for them or end them",
                         where=str(Path(workdir) / ".snakemake" / "locks"))
    for path in stale:
        try:
            path.unlink()
        except FileNotFoundError:
            pass
    who = (f"pid {holder['pid']} on {holder.get('host')}" if holder else "a run that left no record")
    print(f"removed Snakemake's stale lock ({', '.join(p.name for p in stale)}) of a killed run on "
          f"{folder} ({who}): none of its processes is alive", file=err or sys.stderr)
    return stale
