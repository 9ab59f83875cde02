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


def acquire(folder) -> Path:
    """Lock ``folder`` (created if missing) for this process; returns the lock file's path.
    Re-entrant within one process. Raises InputError if another live process holds it."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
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
    try:
        fd = os.open(Path(key) / LOCK_NAME, os.O_RDWR | os.O_CLOEXEC)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno in _HELD_ELSEWHERE:
            raise _in_use(Path(key) / LOCK_NAME, folder) from None
    finally:
        os.close(fd)                    # also drops the probe's own lock


def _real_run(workflow) -> bool:
    """The main Snakemake process of a run that executes jobs (not a dry run, not a process
    running jobs). When the Snakefile is parsed the executor is not chosen yet: the dry-run flag
    is then in the output settings."""
    settings = getattr(workflow, "output_settings", None)
    return (getattr(workflow, "is_main_process", True) and not getattr(workflow, "dryrun", False)
            and not getattr(settings, "dryrun", False))


def check_free_for_workflow(workflow, folder) -> None:
    """When the Snakefile is parsed, before the DAG is built: a second run stops there, naming
    the holder, instead of building its DAG from files the first run is writing and deleting
    (Snakemake then fails on a vanished temp file); an output folder that cannot be made (a
    file in its path, no write permission) stops there too, as one line, before Snakemake makes
    its rules' folders. The lock itself is taken by onstart."""
    if _real_run(workflow):
        check_creatable(folder)
        check_free(folder)


def check_creatable(folder) -> None:
    """Raise the InputError that ``acquire`` would where ``folder`` cannot be made: its nearest
    existing ancestor is no folder, or one this process cannot write into. Creates nothing."""
    path = Path(os.path.abspath(folder))
    if path.is_dir():
        return
    parent = path
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        why = "Not a directory"
    elif not os.access(parent, os.W_OK | os.X_OK):
        why = "Permission denied"
    else:
        return
    raise InputError(f"cannot create the output folder: {why} ({parent})", where=str(folder))


def hold_for_workflow(workflow, folder) -> None:
    """The Snakefile's onstart hook: lock ``folder`` in the main Snakemake process of a real run
    (not in a dry run, and not in the Snakemake processes that run jobs)."""
    if _real_run(workflow):
        acquire(folder)
