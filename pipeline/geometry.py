"""From what a user gives to what a frame looks at: the shape and matrix texts, whether a
snapshot is periodic, and its ``pipeline.view.View`` (the remap cuboid or a region of it).

* ``parse_shape("NYxNX")`` -> (ny, nx); ``parse_matrix("a,b,c;d,e,f;g,h,i")`` -> 3×3 int64
  (``pipeline.remap.check_matrix``); ``resolve_matrix``: the workflow's matrix or shape;
* ``is_periodic(snap)``: the snapshot's own word, else BoxSize > 0; ``check_true_box``: refuse
  a periodic one whose BoxSize is a guess;
* ``make_view(box, periodic, matrix, region, bounds, shape)``: the View; ``snapshot_view``: the
  View of an opened snapshot (a non-periodic one framed around its particles' kernels).

Lengths are in the snapshot's length unit; the frame's axes are x → image columns, y → rows,
z → the line of sight (docs/conventions.md, docs/remap.md).
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .remap import Remap, check_matrix, matrix_for_shape
from .view import Region, View


def parse_shape(text: str, where: str = "--shape") -> tuple[int, int]:
    """``"NYxNX"`` -> (ny, nx), both >= 1."""
    parts = str(text).lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise InputError("shape must be NYxNX, e.g. 1080x1920", where=where, value=text)
    ny, nx = (int(p) for p in parts)
    if ny < 1 or nx < 1:
        raise InputError("shape must be at least 1x1", where=where, value=text)
    return ny, nx


def parse_matrix(text: str, where: str = "--matrix") -> np.ndarray:
    """``"3,1,0;2,1,0;0,2,1"`` (rows separated by ``;``) -> a 3×3 integer array (checked)."""
    rows = [r for r in str(text).replace(" ", "").split(";") if r]
    try:
        values = [[float(v) for v in r.split(",")] for r in rows]
    except ValueError:
        raise InputError("matrix must be 3 rows of 3 integers, 'a,b,c;d,e,f;g,h,i'",
                         where=where, value=text) from None
    return check_matrix(values, where=where)


def resolve_matrix(matrix=None, shape: dict | None = None) -> np.ndarray:
    """The workflow's choice: an explicit ``matrix`` (text "a,b,c;d,e,f;g,h,i" or 3×3 list), or a
    ``shape`` mapping {"kind": "slab"|"bar", "aspect": "16:9", "thickness": 0.015, "nmax": 10}."""
    if (matrix is None) == (shape is None):
        raise InputError("give exactly one of a matrix or a shape", where="remap",
                         value={"matrix": matrix, "shape": shape})
    if matrix is not None:
        return parse_matrix(matrix) if isinstance(matrix, str) else check_matrix(matrix)
    unknown = set(shape) - {"kind", "aspect", "thickness", "nmax"}
    if unknown:
        raise InputError("unknown shape keys", where="remap.shape", value=sorted(unknown))
    return matrix_for_shape(shape.get("aspect", 16 / 9), shape=shape.get("kind", "slab"),
                            thickness=shape.get("thickness"), nmax=shape.get("nmax", 10))


def is_periodic(snap) -> bool:
    """The snapshot's own word (``snap.periodic``) where its reader gives one, else BoxSize > 0."""
    periodic = getattr(snap, "periodic", None)
    return bool(float(snap.header["BoxSize"]) > 0 if periodic is None else periodic)


def check_true_box(snap, where: str, remedy: str) -> None:
    """Refuse a periodic snapshot whose BoxSize is not the header's own (a header of 0, its
    reader's guess from the coordinates): a remap needs the true periodic box. ``remedy``:
    how the user gives it (``give --box``)."""
    box = snap.header.get("BoxSize")
    if is_periodic(snap) and (snap.header.get("BoxSize_source") == "inferred"
                              or not box or not float(box) > 0):
        raise InputError(f"the header's BoxSize is 0 (the coordinates suggest {float(box or 0):g}); "
                         f"the remap needs the true periodic box: {remedy}", where=where)


def make_view(box, periodic: bool = True, matrix=None, region: Region | None = None,
              bounds=None, shape=None, where: str = "snapshot") -> View:
    """The View of a snapshot.

    ``box``: the periodic box side; ``periodic``: False for isolated runs (BoxSize 0); ``matrix``:
    the remap (default identity); ``region``: a ``Region`` or None; ``bounds``: for a
    non-periodic snapshot without a full region, ((lo), (hi)) of the particles' kernels
    (min(x − h), max(x + h) per axis), which the frame then encloses; ``shape``: (ny, nx) — a
    frame sized from the bounds is widened along x or y so its pixels are square.
    """
    if matrix is not None and not isinstance(matrix, np.ndarray):
        matrix = parse_matrix(matrix) if isinstance(matrix, str) else check_matrix(matrix)
    if region is not None and region.auto:
        raise InputError("center auto is found in a snapshot's particles: use snapshot_view "
                         "(or geometry.resolve_region) first", where=f"{where}: region.center")
    if periodic:
        remap = Remap(np.eye(3, dtype=int) if matrix is None else matrix, box)
        if region is None:
            return View(remap)
        sides = np.asarray(remap.sides, dtype=np.float64)
        size = sides if region.size is None else np.asarray(region.size)
        if np.any(size > sides * (1 + 1e-12)):
            raise InputError(f"region size {list(size)} exceeds the cuboid's sides "
                             f"{[round(float(s), 6) for s in sides]}", where="region.size",
                             value=list(size))
        size = np.minimum(size, sides)
        shift = None
        if region.center is not None:
            _note_wrapped(region.center, remap.box, where)
            # The world point that the cuboid's centre shows, and the shift bringing the
            # region's centre there (modulo the box; a shift of the torus changes nothing else).
            mid = remap.inverse(sides[None, :] / 2)[0]
            shift = np.mod(mid - np.asarray(region.center), remap.box)
            shift[shift >= remap.box] = 0.0
        lo, hi = sides / 2 - size / 2, sides / 2 + size / 2
        frame = [(float(a), float(b)) for a, b in zip(lo, hi)]
        for a in range(3):
            if size[a] == sides[a]:
                frame[a] = (0.0, float(sides[a]))
        return View(remap, frame_box=frame, shift=shift, region=region)
    if matrix is not None and not np.array_equal(matrix, np.eye(3, dtype=int)):
        raise InputError("a remap needs a periodic box, and this snapshot is not periodic "
                         "(BoxSize 0 or an isolated run); give --box if it is", where=f"{where}: BoxSize")
    region = region or Region()
    if region.center is not None and region.size is not None:
        c, size = np.asarray(region.center), np.asarray(region.size)
    else:
        if bounds is None:
            raise InputError("a non-periodic snapshot needs a region, or its particles' bounds",
                             where=f"{where}: region")
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
            raise InputError("no particles to frame", where=f"{where}: region")
        c = (lo + hi) / 2 if region.center is None else np.asarray(region.center)
        if region.size is not None:
            size = np.asarray(region.size)
        else:
            size = 2 * np.maximum(hi - c, c - lo)
            size = np.where(size > 0, size, 1.0)
            if shape is not None:
                ny, nx = shape
                px = max(size[0] / nx, size[1] / ny)
                size[0], size[1] = px * nx, px * ny
    frame = [(float(a - s / 2), float(a + s / 2)) for a, s in zip(c, size)]
    return View(None, frame_box=frame, region=region)


def _note_wrapped(center, box: float, where: str) -> None:
    """One line on stderr where a region's centre lies outside the periodic box [0, box): the
    box is a torus, so the centre is wrapped into it (and the line says where to)."""
    import sys
    c = np.asarray(center, dtype=np.float64)
    if np.all((c >= 0) & (c < box)):
        return
    wrapped = np.mod(c, box)
    text = lambda v: "(" + ", ".join(f"{x:.6g}" for x in v) + ")"  # noqa: E731
    print(f"note: {where}: region centre {text(c)} lies outside the periodic box [0, {box:.6g}); "
          f"wrapped to {text(wrapped)}", file=sys.stderr)


def kernel_bounds(positions_and_h) -> tuple[np.ndarray, np.ndarray] | None:
    """((lo), (hi)): min(x − h) and max(x + h) per axis over [(pos (N, 3), h (N,) or 0), ...]."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for pos, h in positions_and_h:
        pos = np.asarray(pos, dtype=np.float64)
        if not len(pos):
            continue
        r = np.asarray(h, dtype=np.float64).reshape(-1, 1) if np.ndim(h) else float(h)
        lo = np.minimum(lo, np.min(pos - r, axis=0))
        hi = np.maximum(hi, np.max(pos + r, axis=0))
    return (lo, hi) if np.all(np.isfinite(lo)) else None


def snapshot_view(snap, needs, sph, shape=None, matrix=None, region=None, empty=(),
                  where="snapshot"):
    """The ``View`` of a snapshot (``pipeline.view.make_view``); for a non-periodic one without
    a full region, its frame encloses the kernels of the types in ``sph`` and the positions of
    the other types in ``needs`` (ptype -> fields, e.g. ``Scene.needs()``)."""
    region = resolve_region(snap, region, where)
    periodic = is_periodic(snap)
    bounds = None
    if not periodic and (region is None or region.center is None or region.size is None):
        shown = []
        for ptype in needs:
            if ptype in empty or not _count(snap, ptype):
                continue
            pos = np.asarray(snap.read(ptype, "Coordinates"))
            h = np.asarray(snap.read(ptype, "SmoothingLength")) if ptype in sph else 0.0
            shown.append((pos, h))
        bounds = kernel_bounds(shown)
    return make_view(float(snap.header["BoxSize"]), periodic=periodic, matrix=matrix,
                     region=region, bounds=bounds, shape=shape, where=where)


def resolve_region(snap, region, where: str = "snapshot"):
    """``region`` with a ``center: auto`` found in ``snap`` (pipeline/center.py; the centre is
    printed on stderr); any other region (or None) as it is."""
    if region is None or not getattr(region, "auto", False):
        return region
    from .center import resolve_center
    center = resolve_center(snap, region.center, where=f"{where}: region.center")
    return Region(center=tuple(center), size=region.size)


def _count(snap, ptype: int) -> int:
    counts = getattr(snap, "counts", None)
    return int(counts[ptype]) if counts is not None else int(snap.header["NumPart_Total"][ptype])

