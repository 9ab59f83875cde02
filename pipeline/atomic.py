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
TEMP_NAME = _TEMP     # (public: the tests tell temporaries from outputs by it)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _name_it(err: BaseException, target: Path) -> None:
    """An OSError that names no file (write() on a full disk) names the output it was for; one
    without an errno (numpy's "4096 requested and 3056 written") gets the cause found at the
    target's folder (errors.io_error)."""
    if not isinstance(err, OSError) or err.filename is not None:
        return
    if not err.errno:
        from .errors import io_error

        found = io_error(target, str(err))
        err.errno, err.strerror = found.errno, found.strerror
    err.filename = str(target)


@contextlib.contextmanager
def naming(target):
    """Within: an OSError that names no file (a write on a full disk) names ``target``."""
    try:
        yield
    except OSError as err:
        _name_it(err, Path(target))
        raise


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
    except BaseException as err:
        _name_it(err, target)              # (before the space is freed: the cause is seen)
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


# --- the completion marker of a folder ------------------------------------------------------
# A folder output is renamed into place whole, but Snakemake deletes a temp() folder file by file
# once its consumers are done: killed meanwhile, it leaves a folder that looks made (and newer
# than what was made from it). So each folder carries a marker written last, listing its files
# and their sizes (and, for final outputs, their sha256): a folder whose marker is missing, or
# whose files are not those it lists, is incomplete -- refused by its consumers, removed by the
# next run's start so that Snakemake makes it again (pipeline/repair.py).

MARKER = ".complete.json"


def _sha256(path: Path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_marker(folder, checksums: bool = False) -> dict:
    """List ``folder``'s files (relative path -> size, or [size, sha256]) in its marker, last."""
    import json

    folder = Path(folder)
    files = {}
    for root, _, names in os.walk(folder):
        for name in sorted(names):
            path = Path(root) / name
            rel = str(path.relative_to(folder))
            if rel == MARKER:
                continue
            size = path.stat().st_size
            files[rel] = [size, _sha256(path)] if checksums else size
    doc = {"files": files}
    (folder / MARKER).write_text(json.dumps(doc, indent=0, sort_keys=True) + "\n")
    return doc


def incomplete(folder, sizes: bool = True, checksums: bool = False) -> str | None:
    """Why ``folder`` is not a complete output (None: it is): no folder, no marker, or a file
    it lists missing (``sizes``: or of another size; ``checksums``: or of another sha256 where
    the marker has one)."""
    import json

    folder = Path(folder)
    if not folder.is_dir():
        return "not a folder"
    try:
        files = json.loads((folder / MARKER).read_text())["files"]
    except FileNotFoundError:
        return f"no completion marker ({MARKER}): it was never finished, or partly deleted"
    except (OSError, ValueError, KeyError, TypeError) as err:
        return f"its completion marker is damaged ({err})"
    for rel, entry in sorted(files.items()):
        size, digest = (entry if isinstance(entry, list) else (entry, None))
        path = folder / rel
        try:
            found = path.stat().st_size
        except OSError:
            return f"{rel} is missing"
        if sizes and found != size:
            return f"{rel} has {found} bytes, {size} when it was made"
        if checksums and digest and _sha256(path) != digest:
            return f"{rel} differs from when it was made (sha256)"
    return None


def check_complete(folder, what: str = "folder") -> None:
    """Raise the one-line InputError for an incomplete folder input (``incomplete``). A folder
    without any marker is taken as made by hand (the workflow's start removes such folders from
    its own intermediates: pipeline/repair.py); one with a marker must hold what it lists."""
    if not (Path(folder) / MARKER).exists() and (Path(folder) / "meta.json").exists():
        return
    reason = incomplete(folder, sizes=False)     # (its meta.json may be edited by hand)
    if reason is not None:
        from .errors import InputError

        raise InputError(f"an incomplete {what}: {reason}; the workflow's next run makes it again",
                         where=str(folder))


@contextlib.contextmanager
def atomic_dir(target, checksums: bool = False):
    """Yield a temporary directory beside ``target``; it replaces ``target`` on success, its
    completion marker written last (``checksums``: with each file's sha256)."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_dir(target)
    try:
        yield tmp
        write_marker(tmp, checksums)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException as err:
        _name_it(err, target)
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_text(target, text: str) -> None:
    """Write a small text file (JSON, XML) atomically."""
    with atomic_path(target) as tmp:
        Path(tmp).write_text(text)
