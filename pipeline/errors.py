"""The one error path: every bad input becomes an ``InputError`` that names what was wrong.

Raise it with the *place* (a file, a config key, an array index) and what was found, e.g.::

    raise InputError("h must be > 0", where="h[17]", value=-1.0)
    raise InputError("record markers disagree (8 != 12)", where=f"{path}: block POS at byte 268")

``str(err)`` reads ``"<where>: <message> (got <value>)"``. It subclasses ``ValueError`` so callers
that only know Python's built-ins still catch it.
"""
from __future__ import annotations

_UNSET = object()


class InputError(ValueError):
    """Bad input, refused before heavy work: names the file, field, index or key."""

    def __init__(self, message: str, where: str | None = None, value=_UNSET):
        self.message = message
        self.where = where
        self.value = None if value is _UNSET else value
        text = message if where is None else f"{where}: {message}"
        if value is not _UNSET:
            text += f" (got {value!r})"
        super().__init__(text)


class CoreError(RuntimeError):
    """The C core returned an error code that the Python side did not foresee."""


class one_line_errors:
    """``with one_line_errors(): ...`` where Snakemake reads the workflow (Snakefile,
    workflow/rules/common.smk): an ``InputError`` raised inside is printed as one line
    ``error: <where>: <message>`` on stderr and the process exits with status 1 — without
    Snakemake's "InputError in file common.smk, line N" and its stack frames."""

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is not None and issubclass(kind, InputError):
            import sys
            print(f"error: {value}", file=sys.stderr, flush=True)
            raise SystemExit(1)
        return False


# --- I/O errors: one line naming the file and the cause -----------------------------------------
# A full disk (ENOSPC, EDQUOT), a read-only file system (EROFS), no permission (EACCES, EPERM), a
# file where a folder should be (ENOTDIR): the command prints ``error: <file>: <cause>``
# (pipeline/stages run_command), whichever library met it.

def os_error_line(err: OSError) -> str:
    """``<file>: <cause>`` for an OSError (the cause lower-case, as the C library words it)."""
    import errno as errno_
    import os

    cause = err.strerror or (os.strerror(err.errno) if err.errno else None) or str(err) or type(err).__name__
    cause = cause[:1].lower() + cause[1:]
    if err.errno in (errno_.ENOSPC, errno_.EDQUOT):
        cause += " (free some space, or choose another output)"
    where = err.filename
    if err.filename2 is not None:
        where = f"{err.filename} -> {err.filename2}"
    return f"{where}: {cause}" if where is not None else cause


def io_error(path, detail: str = "") -> OSError:
    """An OSError for ``path`` with the cause found where a library only says that it failed
    (OpenImageIO's "write failed"): the folder's file system read-only, full (under 1 MiB
    free, or no inodes), or not writable by this process; else EIO with the library's words."""
    import errno as errno_
    import os

    folder = os.path.dirname(os.path.abspath(str(path))) or "."
    code = errno_.EIO
    try:
        st = os.statvfs(folder)
        if st.f_flag & os.ST_RDONLY:
            code = errno_.EROFS
        elif st.f_bavail * st.f_frsize < (1 << 20) or (st.f_favail == 0 and st.f_files):
            code = errno_.ENOSPC
        elif not os.access(folder, os.W_OK):
            code = errno_.EACCES
    except OSError as err:
        code = err.errno or code
    message = os.strerror(code) + (f" ({detail})" if detail and code == errno_.EIO else "")
    return OSError(code, message, str(path))
