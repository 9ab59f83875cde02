"""The limits file (``limits.json``, the limits stage's; docs/stages.md): layer name ->
``{"vmin", "vmax"}`` (and ``mmin``, ``mmax`` of intensity layers), the colour scale every frame's
reference-normalised layers take.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..errors import InputError


def write_limits(path, limits: dict) -> None:
    """``limits`` (layer name -> its limits) into ``path``, atomically."""
    from ..atomic import write_text
    write_text(path, json.dumps(limits, indent=2) + "\n")


def read_limits(path) -> dict:
    """A limits file -> layer name -> limits (each with vmin and vmax)."""
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError("no such limits file", where=str(path)) from None
    except json.JSONDecodeError as err:
        raise InputError(f"not valid JSON: {err}", where=str(path)) from None
    for name, lim in doc.items():
        if not isinstance(lim, dict) or not {"vmin", "vmax"} <= set(lim):
            raise InputError("each layer needs vmin and vmax", where=f"{path}: {name}")
    return doc
