"""What every parsed config and scene document must be before its schema is checked.

JSON Schema cannot say these, and without them a document breaks the code behind the schema
(docs/reliability.md, "Config and scenes"):

* bounded: at most ``MAX_NODES`` values and ``MAX_DEPTH`` levels, counted with YAML aliases
  expanded — a "billion laughs" document of anchors is tiny as text and as parsed objects but
  would take hours to validate, and a self-referencing alias never ends;
* keys are strings;
* numbers are finite (``.nan`` and ``.inf`` pass every ``minimum`` of a schema, since comparisons
  with NaN are false) and integers fit in 64 bits.

``check(doc, where)`` raises an InputError naming the key path (``where: a.b[2]``).
"""
from __future__ import annotations

import math

from .errors import InputError

MAX_NODES = 100_000
MAX_DEPTH = 64
_INT64 = 2 ** 63


def _join(path: str, key) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else str(key)


MAX_TEXT = 1 << 20                 # bytes of a config or scene file


def check_text(text: str, where: str) -> None:
    """Before parsing: a bounded size and flow nesting (PyYAML's scanner takes quadratic time in
    the depth of ``[[[[...`` and then fails with RecursionError)."""
    if len(text) > MAX_TEXT:
        raise InputError(f"{len(text)} characters: larger than any config or scene ({MAX_TEXT} at most)",
                         where=where)
    depth = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise InputError(f"nested deeper than {MAX_DEPTH} levels", where=where)
        elif ch in "]}":
            depth = max(0, depth - 1)


def check(doc, where: str = "config") -> None:
    """Refuse an unbounded document, a non-string key or a non-finite or oversized number."""
    stack = [(doc, "", 0)]
    nodes = 0
    while stack:
        value, path, depth = stack.pop()
        nodes += 1
        here = f"{where}: {path or '(top level)'}"
        if nodes > MAX_NODES:
            raise InputError(f"more than {MAX_NODES} values (YAML anchors and aliases expanded): not a "
                             "config a person wrote", where=here)
        if depth > MAX_DEPTH:
            raise InputError(f"nested deeper than {MAX_DEPTH} levels", where=here)
        if isinstance(value, bool) or value is None or isinstance(value, str):
            continue
        if isinstance(value, float):
            if not math.isfinite(value):
                raise InputError("must be a finite number", where=here, value=value)
        elif isinstance(value, int):
            if not -_INT64 <= value < _INT64:
                raise InputError(f"integer out of range: {value.bit_length()} bits, at most 64",
                                 where=here)
        elif isinstance(value, dict):
            for key, item in value.items():
                if not isinstance(key, str):
                    raise InputError(f"keys must be strings, not {type(key).__name__}",
                                     where=f"{where}: {_join(path, repr(key))}")
                stack.append((item, _join(path, key), depth + 1))
        elif isinstance(value, (list, tuple)):
            for i, item in enumerate(value):
                stack.append((item, _join(path, i), depth + 1))
