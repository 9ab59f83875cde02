"""Atomic outputs: nothing half-written ever looks done.

Every stage writes through one of these: the data goes to a temporary name beside the target
(``.<name>.tmp-<host>-<pid>-<random>``) and is renamed onto the target only when complete, so a
killed or failed job leaves either the old output or none, never a partial one that Snakemake (or
a user) would take as finished. Outputs get the usual modes (0666 / 0777 less the umask: 0644
files and 0755 folders by default), not mkstemp's 0600 / mkdtemp's 0700, so that a web server
running as another user can read them.

A killed process leaves its temporary name behind; ``sweep(folder)`` (the workflow's start,
with the output lock held: pipeline/lock.py) removes those whose process is gone from this host.
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import tempfile
from pathlib import Path

HOST = socket.gethostname().replace("/", "_")
# .<name>.tmp-<host>-<pid>-<random>[suffix]  (mkstemp's random part: 8 of [a-z0-9_])
_TEMP = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<host>.+)-(?P<pid>\d+)-[a-z0-9_]{8}")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temp_prefix(target) -> str:
    """The temporary name's prefix for ``target``: ``.<name>.tmp-<host>-<pid>-``."""
    return f".{Path(target).name}.tmp-{HOST}-{os.getpid()}-"


def _temp_name(target: Path, suffix: str = "") -> Path:
    fd, name = tempfile.mkstemp(prefix=temp_prefix(target), suffix=suffix, dir=target.parent)
    os.close(fd)
    return Path(name)


def temp_dir(target) -> Path:
    """A temporary folder beside ``target`` (to be renamed onto it), with the usual folder mode."""
    target = Path(target)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(target), dir=target.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    return tmp


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep(folder) -> list[Path]:
    """Remove the temporary names (files or folders) under ``folder`` left by processes of this
    host that are gone (a killed job's); those of live processes or of other hosts stay.
    Returns what was removed."""
    removed = []
    for root, dirs, files in os.walk(folder):
        # a pyramid's tiles are written inside its temporary folder, renamed whole: not below
        dirs[:] = [d for d in dirs if not d.endswith("_files") or _TEMP.match(d)]
        for name in [*dirs, *files]:
            m = _TEMP.match(name)
            if not m or m["host"] != HOST or _alive(int(m["pid"])):
                continue
            path = Path(root) / name
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
                dirs.remove(name) if name in dirs else None
            else:
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
            removed.append(path)
    return removed


@contextlib.contextmanager
def atomic_path(target, keep_suffix: bool = True):
    """Yield a temporary file path beside ``target``; rename onto ``target`` on success.

    ``keep_suffix`` keeps the target's extension on the temporary name (libraries such as
    OpenImageIO pick the format from it). On an exception the temporary file is removed.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(target, target.suffix if keep_suffix else "")
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_dir(target):
    """Yield a temporary directory beside ``target``; it replaces ``target`` on success."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_dir(target)
    try:
        yield tmp
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text(target, text: str) -> None:
    """Write a small text file (JSON, XML) atomically."""
    with atomic_path(target) as tmp:
        Path(tmp).write_text(text)
