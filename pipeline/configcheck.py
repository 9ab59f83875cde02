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


# ---------------------------------------------------------------------------------------------
# The schema, one line per error


def nearest(key: str, allowed) -> str | None:
    """The allowed key closest to a mistyped one (``difflib``), or None where none is close."""
    import difflib
    found = difflib.get_close_matches(str(key), [str(a) for a in allowed], n=1, cutoff=0.6)
    return found[0] if found else None


def key_path(parts) -> str:
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "(top level)"


def schema_error(err, where: str) -> InputError:
    """One line from a jsonschema error: the key path, what is wrong, and for an unknown key the
    nearest valid one (never the schema itself)."""
    at = f"{where}: {key_path(err.absolute_path)}"
    v = err.validator
    if v == "enum":
        return InputError(f"unknown value {err.instance!r}; choose one of "
                          f"{', '.join(map(str, err.validator_value))}", where=at)
    if v == "additionalProperties":
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed))
        key = extra[0] if extra else "?"
        guess = nearest(key, allowed)
        where_key = f"{at}.{key}" if err.absolute_path else f"{where}: {key}"
        hint = f"did you mean {guess!r}? " if guess else ""
        return InputError(f"unknown key {', '.join(map(repr, extra))}; {hint}allowed keys: "
                          f"{', '.join(allowed)}", where=where_key)
    if v == "required":
        return InputError(err.message.replace("is a required property", "is required"), where=at)
    if v in ("oneOf", "anyOf"):
        desc = err.schema.get("description", "see the docs")
        return InputError(f"{_short(err.instance)} is not valid here: expected {desc}", where=at)
    bounds = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}
    if v in bounds:
        return InputError(f"must be {bounds[v]} {err.validator_value}", where=at,
                          value=err.instance)
    if v == "type":
        return InputError(f"must be {err.validator_value}", where=at, value=_short(err.instance))
    return InputError(err.message.splitlines()[0][:300], where=at)


def _short(value, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def validate(doc, schema_path, where: str = "config") -> None:
    """``check(doc)``, then the JSON schema at ``schema_path``: the deepest error (the one that
    names the exact key; if/then and oneOf wrappers only repeat it) as one InputError line."""
    import jsonschema
    import yaml
    check(doc, where)
    with open(schema_path, encoding="utf-8") as f:
        schema = yaml.safe_load(f)
    errors = list(jsonschema.Draft202012Validator(schema).iter_errors(doc))
    if errors:
        err = max(errors, key=lambda e: len(e.absolute_path))
        raise schema_error(err, where)
