"""The ``{snap}.particles`` folder (docs/stages.md) and a frame's ``meta.json``.

A particles folder holds ``PartType<p>/<Field>.npy`` (positions in the frame's coordinates:
x → image columns, y → rows, z → the line of sight; the other fields as the snapshot gives them)
and ``meta.json``. A frame's meta.json (in the folder, or the workflow's ``work/{snap}.meta.json``
from the header alone) always holds ``frame_meta``'s keys: the snapshot, its box and remap
matrix, the frame's sides and extent, the time model (``Snapshot.time_meta``) and the header.
"""
from __future__ import annotations

import numpy as np


def jsonable(value):
    """``value`` with numpy arrays and scalars as lists and numbers, bytes as latin-1 text."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return value


def frame_meta(path, snap, view) -> dict:
    """The keys every frame's meta.json holds, of the snapshot ``snap`` opened from ``path``
    seen through ``view`` (pipeline.view.View): ``snapshot``, ``box`` (0: not periodic),
    ``matrix``, ``sides`` and ``extent`` of the frame (length unit), ``a``, ``redshift``,
    ``time_gyr``, ``cosmological``, ``time_source`` and the ``header``."""
    remap = view.remap
    return {"snapshot": str(path), "box": remap.box if remap else 0.0,
            "matrix": (remap.matrix if remap else np.eye(3, dtype=int)).tolist(),
            "sides": [b - a for a, b in view.frame], "extent": list(view.extent),
            **snap.time_meta(), "header": jsonable(dict(snap.header))}
