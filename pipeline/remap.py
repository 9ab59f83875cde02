"""Domain remap: the periodic cube as a cuboid (Carlson & White 2010; Feng et al. 2011, Sec. 3).

A periodic cube of side ``box`` can be cut and reassembled into any cuboid whose edges are the
Gram-Schmidt orthogonalisation of the columns of a unimodular integer matrix ``M`` (det ±1): with
``M = Q R`` (QR decomposition, diag(R) > 0) the columns of ``Q`` are the cuboid's axes and
``box · diag(R)`` its sides (volume box³). Every position lands in exactly one place of the
cuboid ``[0, L1) × [0, L2) × [0, L3)``.

Conventions (docs/conventions.md, docs/remap.md):
  * ``M``'s columns are the lattice vectors (the paper's Table 1 reads this way);
  * ``Remap.qr_sides`` are the sides in QR (column) order -- the order of the paper's Table 1;
  * ``Remap.sides`` are the same sides sorted descending, L1 ≥ L2 ≥ L3: output coordinate 0 is
    x (image columns), 1 is y (image rows), 2 is the line of sight (projected out);
  * the output frame is right-handed: if sorting the axes made it left-handed, the column of M
    that becomes the line of sight is negated (``Remap.lattice_matrix``; same lattice, same sides);
  * positions are in the snapshot's length unit, anywhere in [-box, 2·box) per coordinate: they
    are taken modulo the box (GADGET writes positions a rounding error outside [0, box)); NaN,
    inf or positions farther outside are refused with ``InputError``.

The C core (core/remap.c) finds each particle's image by the triangular structure of R in O(1);
``hit_test`` is the paper's method (loop over the lattice cells that intersect the cuboid) in
numpy, kept as the independent reference the tests and the benchmark compare against.
``find_matrices`` enumerates matrices for a requested shape.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _core
from .errors import InputError
from .kernel import of_snapshot


# ----------------------------------------------------------------------------------------------
# Input checks and parsing
# ----------------------------------------------------------------------------------------------

def parse_matrix(text: str, where: str = "--matrix") -> np.ndarray:
    """``"3,1,0;2,1,0;0,2,1"`` (rows separated by ``;``) -> a 3×3 integer array (checked)."""
    rows = [r for r in str(text).replace(" ", "").split(";") if r]
    try:
        values = [[float(v) for v in r.split(",")] for r in rows]
    except ValueError:
        raise InputError("matrix must be 3 rows of 3 integers, 'a,b,c;d,e,f;g,h,i'",
                         where=where, value=text) from None
    return check_matrix(values, where=where)


def check_matrix(M, where: str = "M") -> np.ndarray:
    """A 3×3 unimodular integer matrix as int64, or ``InputError`` naming the entry/determinant."""
    try:
        arr = np.asarray(M, dtype=float)
    except (TypeError, ValueError):
        raise InputError("matrix must be a 3×3 array of integers", where=where, value=M) from None
    if arr.shape != (3, 3):
        raise InputError("matrix must be 3×3", where=where, value=list(arr.shape))
    for (i, j), v in np.ndenumerate(arr):
        if not np.isfinite(v) or v != round(v) or abs(v) > 2**31 - 1:
            raise InputError("matrix entries must be integers", where=f"{where}[{i}][{j}]",
                             value=M[i][j] if not isinstance(M, np.ndarray) else v)
    ints = [[int(v) for v in row] for row in arr]
    det = (ints[0][0] * (ints[1][1] * ints[2][2] - ints[1][2] * ints[2][1])
           - ints[0][1] * (ints[1][0] * ints[2][2] - ints[1][2] * ints[2][0])
           + ints[0][2] * (ints[1][0] * ints[2][1] - ints[1][1] * ints[2][0]))
    if abs(det) != 1:
        raise InputError("matrix is not unimodular (its determinant must be +1 or -1)",
                         where=f"{where}: determinant", value=det)
    return np.array(ints, dtype=np.int64)


def parse_aspect(text, where: str = "--shape-aspect") -> float:
    """``"16:9"``, ``"16/9"`` or ``1.78`` -> width / height as a float > 0."""
    s = str(text).strip()
    try:
        for sep in (":", "/"):
            if sep in s:
                w, h = (float(v) for v in s.split(sep))
                break
        else:
            w, h = float(s), 1.0
    except ValueError:
        raise InputError("aspect must be W:H (e.g. 16:9) or a number", where=where,
                         value=text) from None
    if not (np.isfinite(w) and np.isfinite(h) and w > 0 and h > 0):
        raise InputError("aspect must be W:H with W, H > 0", where=where, value=text)
    return w / h


def _check_box(box) -> float:
    try:
        b = float(box)
    except (TypeError, ValueError):
        raise InputError("box must be a number", where="box", value=box) from None
    if not (np.isfinite(b) and b > 0):
        raise InputError("box must be finite and > 0", where="box", value=box)
    return b


# ----------------------------------------------------------------------------------------------
# The remap
# ----------------------------------------------------------------------------------------------

class Remap:
    """The cuboid remap of a periodic cube of side ``box`` by the unimodular integer matrix ``M``.

    Attributes: ``matrix`` (M as given), ``lattice_matrix`` (M after the handedness fix),
    ``box``, ``qr_sides`` (QR column order, as in the paper's Table 1), ``sides`` (L1 ≥ L2 ≥ L3,
    the output axes), ``perm`` (output axis a is QR axis perm[a]), ``rotation`` (3×3: output =
    rotation @ (x + offset·box)), ``extent`` ((0, L1, 0, L2), the image plane).
    """

    def __init__(self, M, box):
        self.matrix = check_matrix(M)
        self.box = _check_box(box)
        q, r = np.linalg.qr(self.matrix.astype(float))
        signs = np.where(np.diag(r) < 0, -1.0, 1.0)
        q, r = q * signs, signs[:, None] * r            # diag(R) > 0
        self.qr_sides = tuple(float(v) for v in self.box * np.diag(r))
        # Output axes by descending side; stable, so equal sides keep QR order.
        self.perm = tuple(int(j) for j in np.argsort(-np.diag(r), kind="stable"))
        lattice = self.matrix.copy()
        if np.linalg.det(q[:, list(self.perm)]) < 0:     # left-handed: flip the line of sight
            j = self.perm[2]
            flip = np.ones(3)
            flip[j] = -1.0
            q, r = q * flip, flip[:, None] * r * flip
            lattice[:, j] *= -1
        self.lattice_matrix = lattice
        self._qt = q.T.copy()
        self._r = r
        self.rotation = self._qt[list(self.perm)]
        self.sides = tuple(self.qr_sides[j] for j in self.perm)
        self.extent = (0.0, self.sides[0], 0.0, self.sides[1])
        self._cells = None
        self._struct = None

    def __getstate__(self):          # picklable (multiprocessing, MPI): drop the cffi struct
        return {**self.__dict__, "_struct": None}

    def __repr__(self):
        rows = ";".join(",".join(str(v) for v in row) for row in self.matrix)
        return f"Remap('{rows}', box={self.box:g}) -> sides {tuple(round(s, 6) for s in self.sides)}"

    def _cstruct(self):
        if self._struct is None:
            s = _core.ffi.new("gaepsi_remap_t *")
            s.qt = [float(v) for v in self._qt.ravel()]
            s.r = [float(v) for v in (self.box * self._r).ravel()]
            s.m = [int(v) for v in self.lattice_matrix.ravel()]
            s.perm = list(self.perm)
            s.box = self.box
            self._struct = s
        return self._struct

    def apply(self, positions, threads: int | None = None, return_offsets: bool = False,
              out: np.ndarray | None = None):
        """Positions (N, 3) float32/float64 in the cube -> (N, 3) float64 in the cuboid frame.

        Output coordinate 0 in [0, L1) (image columns), 1 in [0, L2) (rows), 2 in [0, L3) (line
        of sight); every input lands exactly once (half-open faces; see docs/remap.md for the
        tie rule). ``return_offsets=True`` also returns the (N, 3) int32 cell offsets c with
        ``out ≈ rotation @ (x + c·box)``. ``out``: a C-contiguous (N, 3) float64 array to fill
        (a slice of a memory-mapped .npy, say) instead of a new one.
        """
        pos = np.asarray(positions)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise InputError("positions must be an (N, 3) array", where="positions",
                             value=list(pos.shape))
        if pos.dtype == np.float32:
            fn, ctype = "gaepsi_remap_f32", "float *"
        elif pos.dtype.kind in "fiu":
            pos = pos.astype(np.float64, copy=False)
            fn, ctype = "gaepsi_remap_f64", "double *"
        else:
            raise InputError("positions must be real numbers", where="positions",
                             value=str(pos.dtype))
        pos = np.ascontiguousarray(pos)
        n = pos.shape[0]
        if out is None:
            out = np.empty((n, 3), dtype=np.float64)
        elif not (isinstance(out, np.ndarray) and out.shape == (n, 3) and out.dtype == np.float64
                  and out.flags.c_contiguous and out.flags.writeable):
            raise InputError("out must be a writeable C-contiguous float64 array of the positions' "
                             "shape", where="out", value=getattr(out, "shape", type(out).__name__))
        offsets = np.empty((n, 3), dtype=np.int32) if return_offsets else None
        bad = _core.ffi.new("int64_t *")
        lib = _core.lib()
        code = getattr(lib, fn)(self._cstruct(), n, _core.ptr(pos, ctype), _core.ptr(out, "double *"),
                                _core.ptr(offsets, "int32_t *") if return_offsets else _core.ffi.NULL,
                                _core.threads(threads), bad)
        _core.check(code, "remap")
        if bad[0] >= 0:
            i = int(bad[0])
            what = ("is not finite" if not np.all(np.isfinite(pos[i])) else
                    f"lies more than one box outside [0, {self.box:g}) (wrong box or units?)")
            raise InputError(f"position {what}", where=f"positions[{i}]", value=pos[i].tolist())
        return (out, offsets) if return_offsets else out

    def inverse(self, points) -> np.ndarray:
        """Cuboid-frame points (N, 3) -> their positions in the cube [0, box)³ (float64)."""
        p = np.asarray(points, dtype=np.float64)
        x = np.mod(p @ self.rotation, self.box)
        x[x >= self.box] = 0.0          # np.mod of a tiny negative number rounds to box
        return x

    @property
    def cells(self) -> np.ndarray:
        """(K, 3) int: the lattice cells n + [0, 1)³ (box units) that intersect the cuboid.

        Found by the separating-axis test of each cell of the cuboid's axis-aligned bounding box
        against the cuboid (touching counts as intersecting). Every position of the unit cube has
        its image in exactly one of these cells.
        """
        if self._cells is None:
            self._cells = _intersecting_cells(self._qt.T, np.diag(self._r))
        return self._cells

    def meta(self) -> dict:
        return {"box": self.box, "matrix": self.matrix.tolist(),
                "lattice_matrix": self.lattice_matrix.tolist(), "sides": list(self.sides),
                "qr_sides": list(self.qr_sides), "extent": list(self.extent),
                "rotation": self.rotation.tolist()}


def _intersecting_cells(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Cells n + [0,1]³ meeting the cuboid {q @ y : 0 ≤ y ≤ lengths} (box units)."""
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)]) * lengths
    world = corners @ q.T
    lo = np.floor(world.min(axis=0) - 1e-9).astype(int)
    hi = np.ceil(world.max(axis=0) + 1e-9).astype(int)
    grid = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij"),
                    axis=-1).reshape(-1, 3)
    # Separating axes of two boxes: the 3 + 3 face normals and the 9 edge cross products.
    eye = np.eye(3)
    axes = [eye[i] for i in range(3)] + [q[:, j] for j in range(3)]
    axes += [np.cross(eye[i], q[:, j]) for i in range(3) for j in range(3)]
    axes = np.array([a / np.linalg.norm(a) for a in axes if np.linalg.norm(a) > 1e-12])
    half = lengths / 2
    centre = q @ half
    r_cuboid = np.abs(axes @ q) @ half                    # (A,)
    r_cell = 0.5 * np.abs(axes).sum(axis=1)               # (A,)
    dist = np.abs((grid + 0.5) @ axes.T - axes @ centre)  # (K, A)
    meets = np.all(dist <= r_cuboid + r_cell + 1e-9, axis=1)
    return grid[meets]


def hit_test(remap: Remap, positions, chunk: int = 1 << 17):
    """The paper's method in numpy (the reference): try every cell of ``remap.cells``.

    Returns ``(out, offsets, hits)``: ``hits[i]`` counts the cells whose image of particle i is
    inside the half-open cuboid (exactly 1 unless i lies on a face to within rounding); ``out``
    and ``offsets`` are those of the first hit in ``cells`` order (or of the least violation
    when none, clamped inside), with the meaning of ``Remap.apply(..., return_offsets=True)``.
    """
    x = np.asarray(positions, dtype=np.float64)
    box, L = remap.box, np.array(remap.qr_sides)
    cells = remap.cells
    shifts = (cells * box) @ remap._qt.T          # each cell's offset in the rotated frame
    n = x.shape[0]
    out = np.empty((n, 3))
    offsets = np.empty((n, 3), dtype=np.int64)
    hits = np.zeros(n, dtype=np.int64)
    for s in range(0, n, chunk):
        wrap = np.floor(x[s:s + chunk] / box)
        p = (x[s:s + chunk] - wrap * box) @ remap._qt.T
        first = np.full(len(p), -1)
        thin = int(np.argmin(L))          # test the thinnest axis first: it rejects most cells
        pt = p[:, thin].copy()
        for c, d in enumerate(shifts):
            qt = pt + d[thin]
            maybe = np.flatnonzero((qt >= 0) & (qt < L[thin]))
            q = p[maybe] + d
            idx = maybe[np.all(q >= 0, axis=1) & np.all(q < L, axis=1)]
            hits[s + idx] += 1
            idx = idx[first[idx] < 0]
            first[idx] = c
        lost = np.flatnonzero(first < 0)              # on a face to within rounding
        if lost.size:
            q = p[lost, None, :] + shifts[None]
            violation = np.maximum(np.maximum(-q, q - L), 0.0).max(axis=2)
            first[lost] = violation.argmin(axis=1)
        out[s:s + chunk] = np.clip(p + shifts[first], 0.0, np.nextafter(L, 0.0))
        offsets[s:s + chunk] = cells[first] - wrap
    return out[:, list(remap.perm)], offsets, hits


# ----------------------------------------------------------------------------------------------
# Finding a matrix for a shape
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Candidate:
    """A matrix found by ``find_matrices``: sides in units of the box side, L1 ≥ L2 ≥ L3."""
    matrix: np.ndarray
    sides: tuple
    score: float

    @property
    def aspect(self) -> float:
        return self.sides[0] / self.sides[1]

    @property
    def thickness(self) -> float:
        return self.sides[2]


SHAPES = ("slab", "bar")
DEFAULT_THICKNESS = 1 / 64


def _score(sides: np.ndarray, shape: str, aspect: float, thickness: float,
           thickness_weight: float) -> np.ndarray:
    """Distance of sorted unit-volume sides (K, 3) from the requested shape (0 = exact)."""
    ln = np.log(sides)
    err_aspect = np.abs(ln[:, 0] - ln[:, 1] - math.log(aspect))
    if shape == "slab":
        return err_aspect + thickness_weight * np.abs(ln[:, 2] - math.log(thickness))
    return err_aspect + np.abs(ln[:, 1] - ln[:, 2])      # bar: square cross-section


def find_matrices(shape: str = "slab", aspect: float | str = 16 / 9,
                  thickness: float | None = None, nmax: int = 10, count: int = 10,
                  thickness_weight: float = 0.1) -> list[Candidate]:
    """Unimodular matrices (first two columns in [-nmax, nmax]) whose cuboid has the requested shape.

    ``shape="slab"``: a wide thin slab for images, L1 : L2 = ``aspect`` (W:H of the image) and
    L3 = ``thickness`` (units of the box side, default 1/64); score = |ln(L1/L2) − ln aspect| +
    thickness_weight · |ln(L3/thickness)|. ``shape="bar"``: a long bar, L1 : L2 = ``aspect``
    with L2 = L3; score = |ln(L1/L2) − ln aspect| + |ln(L2/L3)|. Sides sorted L1 ≥ L2 ≥ L3.

    The sides depend only on the first two columns c1, c2 (L1 = |c1|, L1·L2 = |c1 × c2|,
    L3 = 1/|c1 × c2|), and (c1, c2) extend to a unimodular matrix iff c1 × c2 is primitive; c1
    is enumerated up to the 48 symmetries of the cube (0 ≤ c1x ≤ c1y ≤ c1z), c2 over the whole
    range, and the third column is the shortest solution of (c1 × c2)·c3 = 1 modulo c1, c2.
    Returns up to ``count`` candidates with distinct sides, best first.
    """
    if shape not in SHAPES:
        raise InputError(f"shape must be one of {', '.join(SHAPES)}", where="shape", value=shape)
    aspect = parse_aspect(aspect, where="aspect")
    if aspect < 1:
        raise InputError("aspect L1:L2 must be >= 1 (x, the image columns, is the long side; "
                         "docs/conventions.md)", where="aspect", value=aspect)
    if thickness is None:
        thickness = DEFAULT_THICKNESS
    if not (np.isfinite(thickness) and 0 < thickness <= 1):
        raise InputError("thickness is L3 in units of the box side, in (0, 1]",
                         where="thickness", value=thickness)
    if not (isinstance(nmax, (int, np.integer)) and 1 <= nmax <= 12):
        raise InputError("nmax (largest |entry|) must be an integer in [1, 12]", where="nmax",
                         value=nmax)
    rng = np.arange(-nmax, nmax + 1)
    c2 = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    found_c1, found_c2, found_sides, found_score = [], [], [], []
    for a in range(nmax + 1):
        for b in range(a, nmax + 1):
            for c in range(max(b, 1), nmax + 1):
                if math.gcd(a, b, c) != 1:
                    continue
                c1 = np.array([a, b, c])
                w = np.cross(c1, c2)
                ok = np.gcd.reduce(np.abs(w), axis=1) == 1
                if not ok.any():
                    continue
                wn = np.linalg.norm(w[ok], axis=1)
                l1 = math.sqrt(a * a + b * b + c * c)
                sides = -np.sort(-np.stack([np.full_like(wn, l1), wn / l1, 1 / wn], axis=1), axis=1)
                score = _score(sides, shape, aspect, thickness, thickness_weight)
                keep = np.argsort(score, kind="stable")[:8 * count]
                found_c1.append(np.repeat(c1[None], len(keep), axis=0))
                found_c2.append(c2[ok][keep])
                found_sides.append(sides[keep])
                found_score.append(score[keep])
    c1s, c2s = np.concatenate(found_c1), np.concatenate(found_c2)
    sides, score = np.concatenate(found_sides), np.concatenate(found_score)
    simplicity = np.maximum(np.abs(c1s).max(axis=1), np.abs(c2s).max(axis=1))
    order = np.lexsort((simplicity, score))
    out: list[Candidate] = []
    seen = set()
    for i in order:
        key = tuple(np.round(sides[i], 9))
        if key in seen:
            continue
        seen.add(key)
        M = np.stack([c1s[i], c2s[i], _third_column(c1s[i], c2s[i])], axis=1)
        out.append(Candidate(M.astype(np.int64), tuple(float(v) for v in sides[i]), float(score[i])))
        if len(out) == count:
            break
    return out


def _egcd(a: int, b: int) -> tuple[int, int, int]:
    """(g, s, t) with s·a + t·b = g = gcd(a, b) ≥ 0."""
    s0, s1, t0, t1 = 1, 0, 0, 1
    while b:
        k, a, b = a // b, b, a % b
        s0, s1, t0, t1 = s1, s0 - k * s1, t1, t0 - k * t1
    return (a, s0, t0) if a >= 0 else (-a, -s0, -t0)


def _third_column(c1, c2) -> np.ndarray:
    """The shortest integer c3 with det[c1 c2 c3] = +1 (c1 × c2 must be primitive)."""
    w = [int(v) for v in np.cross(c1, c2)]
    g01, s, t = _egcd(w[0], w[1])
    g, u, v = _egcd(g01, w[2])
    assert g == 1, "c1 x c2 is not primitive"
    c3 = np.array([u * s, u * t, v], dtype=np.int64)
    # Adding integer combinations of c1 and c2 keeps the determinant and the sides.
    basis = np.stack([c1, c2], axis=1).astype(float)
    coef = np.linalg.lstsq(basis, c3.astype(float), rcond=None)[0]
    best = None
    for da in (-1, 0, 1):
        for db in (-1, 0, 1):
            cand = c3 - int(round(coef[0]) + da) * np.asarray(c1) - int(round(coef[1]) + db) * np.asarray(c2)
            key = (int(np.abs(cand).max()), int(cand @ cand))
            if best is None or key < best[0]:
                best = (key, cand)
    return best[1]


def matrix_for_shape(aspect, shape: str = "slab", thickness: float | None = None,
                     nmax: int = 10) -> np.ndarray:
    """The best matrix of ``find_matrices`` for the requested shape (a 3×3 int64 array)."""
    return find_matrices(shape=shape, aspect=aspect, thickness=thickness, nmax=nmax, count=1)[0].matrix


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


# ----------------------------------------------------------------------------------------------
# The stage: pipeline remap SNAPSHOT --scene SCENE --matrix M --out {snap}.particles
# ----------------------------------------------------------------------------------------------

def add_arguments(parser) -> None:
    parser.add_argument("snapshot", help="snapshot file, or the prefix of a multi-file snapshot")
    parser.add_argument("--scene", help="scene file or name: only its needs() are read")
    parser.add_argument("--needs", help='instead of --scene: "0:Coordinates,Masses;4:Coordinates"')
    how = parser.add_mutually_exclusive_group(required=True)
    how.add_argument("--matrix", help='unimodular integer matrix, rows ";"-separated: "3,1,0;2,1,0;0,2,1"')
    how.add_argument("--shape-aspect", metavar="W:H",
                     help="find a slab matrix with this image aspect (see find_matrices)")
    parser.add_argument("--thickness", type=float, default=None,
                        help="with --shape-aspect: slab thickness L3 / box (default 1/64)")
    parser.add_argument("--box", type=float, default=None,
                        help="periodic box side (default: the header's BoxSize)")
    parser.add_argument("--center", default=None, metavar="X,Y,Z",
                        help="a region's centre in the snapshot's coordinates (docs/remap.md, Regions)")
    parser.add_argument("--size", default=None, metavar="LX,LY,LZ",
                        help="the region's sides along the frame's axes (one length: a cube)")
    parser.add_argument("--radius", default=None, metavar="R", help="instead of --size: a cube of side 2R")
    parser.add_argument("--threads", type=int, default=None, help="OpenMP threads (default: all cores)")
    parser.add_argument("--out", required=True, help="output directory {snap}.particles")


def parse_needs(text: str) -> dict[int, list[str]]:
    """``"0:Coordinates,Masses;4:Coordinates"`` -> {0: [...], 4: [...]}."""
    needs: dict[int, list[str]] = {}
    for part in (p for p in text.replace(" ", "").split(";") if p):
        ptype, sep, names = part.partition(":")
        if not sep or not ptype.isdigit() or not names:
            raise InputError('expected "TYPE:Field,Field;TYPE:..."', where="--needs", value=part)
        needs[int(ptype)] = [n for n in names.split(",") if n]
    return needs


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return value


def _remap_coordinates(snap, ptype, remap, path, threads) -> int:
    """Remap one type's Coordinates file by file into a memory-mapped .npy (memory: one file's
    particles, not the snapshot's). ``remap``: a ``Remap`` or a ``pipeline.view.View`` (the
    frame's coordinates). Returns the particle count."""
    per_file = [int(h["NumPart_ThisFile"][ptype]) for h in snap.file_headers]
    total = sum(per_file)
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=(total, 3))
    start = 0
    for i, n in enumerate(per_file):
        if not n:
            continue
        coords = snap.read_file(i, ptype, "Coordinates")   # the reader names its own bad values
        try:
            remap.apply(coords, threads=threads, out=out[start:start + n])
        except InputError as err:
            index = int(err.where[len("positions["):-1])      # "positions[<i>]" in this file
            raise InputError(err.message, where=f"{snap.files[i]}: PartType{ptype}/Coordinates"
                             f"[{start + index}] (particle {index} of this file)",
                             value=err.value) from None
        start += n
    out.flush()
    del out
    return total


def run(args) -> int:
    from .atomic import atomic_dir
    from . import snapshot as snapshot_mod

    if (args.scene is None) == (args.needs is None):
        raise InputError("give exactly one of --scene or --needs", where="pipeline remap")
    scene = None
    if args.scene is not None:
        from . import scene as scene_mod
        scene = scene_mod.load(args.scene)
        needs = scene.needs()
    else:
        needs = parse_needs(args.needs)
    needs = {int(t): (["Coordinates"] + [f for f in fields if f != "Coordinates"])
             for t, fields in needs.items()}
    if args.thickness is not None and args.shape_aspect is None:
        raise InputError("--thickness goes with --shape-aspect", where="--thickness", value=args.thickness)
    matrix = (parse_matrix(args.matrix) if args.matrix is not None else
              matrix_for_shape(parse_aspect(args.shape_aspect), thickness=args.thickness))

    snap = snapshot_mod.open(args.snapshot, box=args.box)
    header = dict(snap.header)
    box = header.get("BoxSize")
    from .frame import is_periodic, snapshot_view
    from .view import Region
    region = Region.from_cli(args.center, args.size, args.radius)
    periodic = is_periodic(snap)
    if periodic and (header.get("BoxSize_source") == "inferred" or not box or not float(box) > 0):
        raise InputError(f"the header's BoxSize is 0 (a guess from the coordinates is {box}); the remap "
                         "needs the true periodic box: give --box", where=f"{args.snapshot}: BoxSize")
    skipped = []
    if scene is not None:                    # names the layer that needs a missing field
        served = scene.served(snap, where=str(args.snapshot))
        skipped = [l.name for l in scene.layers if l not in served.layers]
        served.check(snap, where=str(args.snapshot))
        needs = {int(t): (["Coordinates"] + [f for f in fields if f != "Coordinates"])
                 for t, fields in served.needs().items()}
    for ptype, fields in needs.items():      # refuse before any heavy work
        have = snap.fields(ptype) if snap.counts[ptype] else fields
        missing = [f for f in fields if f not in have]
        if missing:
            raise InputError(f"the scene needs {missing}, the snapshot has (or can derive) only {have}",
                             where=f"{args.snapshot}: PartType{ptype}")
    sph = {p for p, fields in needs.items() if "SmoothingLength" in fields}
    view = snapshot_view(snap, needs, sph, None, matrix, region, where=str(args.snapshot))
    remap = view.remap

    counts = {}
    with atomic_dir(args.out) as tmp:
        for ptype, fields in needs.items():
            folder = Path(tmp) / f"PartType{ptype}"
            folder.mkdir()
            coords = folder / "Coordinates.npy"
            counts[str(ptype)] = _remap_coordinates(snap, ptype, view, coords, args.threads)
            keep = None
            if ptype not in sph and counts[str(ptype)]:   # points: those inside the frame box
                pos = np.load(coords)
                keep = view.inside(pos)
                if keep.all():
                    keep = None
                else:
                    np.save(coords, pos[keep])
                    counts[str(ptype)] = int(keep.sum())
                del pos
            for name in fields[1:]:
                values = np.asarray(snap.read(ptype, name))
                np.save(folder / f"{name}.npy", values if keep is None else values[keep])
        sides = [b - a for a, b in view.frame]
        meta = {"snapshot": str(args.snapshot), "box": remap.box if remap else 0.0,
                "matrix": (remap.matrix if remap else np.eye(3, dtype=int)).tolist(),
                "sides": sides, "extent": list(view.extent),
                **snap.time_meta(), "header": _jsonable(header), "counts": counts,
                "remap": remap.meta() if remap else None, "view": _jsonable(view.meta()),
                "skipped_layers": skipped, "kernel": of_snapshot(snap)}
        (Path(tmp) / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"{args.out}: {sum(counts.values())} particles in the frame "
          f"{' x '.join(f'{s:.6g}' for s in sides)}{'' if remap else ' (not periodic)'}")
    return 0
