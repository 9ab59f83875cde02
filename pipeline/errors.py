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
