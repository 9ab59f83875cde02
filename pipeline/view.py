"""What a frame looks at: the remap cuboid or a region of it, periodic images, the line of sight.

A ``View`` turns snapshot positions into the frame's coordinates (x → image columns, y → rows,
z → the line of sight, which the raster projects out) and says what every particle deposits
(docs/remap.md, "Periodic images" and "Regions"):

* a **periodic** snapshot is seen through the remap cuboid C = [0, L1) × [0, L2) × [0, L3) of
  ``pipeline.remap.Remap`` (the identity matrix: the box itself), or through a *region* of it;
* a **non-periodic** one (BoxSize 0, an isolated galaxy) through a region around its particles
  or around a given centre; its positions are used as they are.

The frame's volume is the box F = [x0, x1) × [y0, y1) × [z0, z1) (``View.frame_box``; C itself when
there is no region). ``View.deposits(pos, h)`` gives what the raster must draw so that the image
is the projection of exactly the mass inside F:

* every particle whose kernel (support radius h) crosses a face of C also deposits its periodic
  images p + v, for every lattice vector v (the columns of ``View.lattice``) whose kernel reaches
  C: the kernel leaving one face re-enters at another, shifted by v;
* the raster integrates the kernel along the whole line of sight, so a particle (or image) at
  depth z deposits the fraction ``F((z1 − z)/h) − F((z0 − z)/h)`` of its mass, F being the
  cumulative of the kernel's one-dimensional marginal (core/kernel.h): the part of its kernel
  between the frame's z faces. The in-plane faces need no fraction: the raster clips at the
  extent. The sum over all images of these fractions × the in-plane fraction inside the extent
  is exactly 1 for any lattice (docs/remap.md has the proof), so mass is conserved exactly;
* when a lattice vector runs along the line of sight with length L3 (the identity remap, and any
  matrix whose third output axis is a lattice vector) and F spans the whole depth, the images
  across the z faces lie on the particle's own column: the particle then deposits its whole
  column once and no z images are made ("column mode").

The order of deposits is fixed by a key ``slot · total + index`` (slot 0: the particle itself,
1, 2, ...: its images in a fixed enumeration order; ``index``: the particle's place in the
snapshot), so the workflow, ``render`` and every rank of ``huge`` sum the same contributions in
the same order.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .errors import InputError

CDF_NODES = 2048          # table intervals of the marginal's cumulative on [0, 1] (and [-1, 0])


# ----------------------------------------------------------------------------------------------
# The kernel's fraction beyond a plane
# ----------------------------------------------------------------------------------------------

@functools.lru_cache(maxsize=8)
def _cdf_table(kernel: str = "cubic") -> tuple[np.ndarray, np.ndarray]:
    """Nodes u in [-1, 1] and F(u), the fraction of the kernel with (z − z_i)/h < u, from the
    core's kernel (core/kernel.h, ``gaepsi_kernel_marginal_cdf_of``): exactly 0 at −1, ½ at 0, 1
    at 1, the nodes of u < 0 mirrored (F(−u) = 1 − F(u)), non-decreasing."""
    from . import _core
    from .kernel import kernel_id
    lib, k = _core.lib(), kernel_id(kernel)
    right = np.array([lib.gaepsi_kernel_marginal_cdf_of(k, float(u))
                      for u in np.linspace(0.0, 1.0, CDF_NODES + 1)])
    right[0], right[-1] = 0.5, 1.0
    # A cumulative must not decrease (the core's quadrature may wobble by rounding near u = 1).
    right = np.minimum(np.maximum.accumulate(right), 1.0)
    u = np.linspace(-1.0, 1.0, 2 * CDF_NODES + 1)
    return u, np.concatenate([1.0 - right[:0:-1], right])


def kernel_cdf(u, kernel: str = "cubic") -> np.ndarray:
    """F(u): the fraction of a particle's kernel mass on the side z − z_i < u·h of a plane
    (0 for u ≤ −1, 1 for u ≥ 1; a table, linearly interpolated, which is itself the exact
    cumulative of a kernel, so fractions still add up to 1). ``kernel``: a name of
    ``pipeline.kernel.NAMES``."""
    _, values = _cdf_table(kernel)
    # np.interp on the uniform nodes, without its search: t in node units, clipped to [-1, 1]
    t = (np.clip(np.asarray(u, dtype=np.float64), -1.0, 1.0) + 1.0) * CDF_NODES
    i = np.minimum(t.astype(np.int64), 2 * CDF_NODES - 1)
    lo = values[i]
    return lo + (t - i) * (values[i + 1] - lo)


def depth_fraction(z, h, z0: float, z1: float, kernel: str = "cubic") -> np.ndarray:
    """The fraction of each kernel (centre z, support h) between the planes z0 < z1."""
    z = np.asarray(z, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    return kernel_cdf((z1 - z) / h, kernel) - kernel_cdf((z0 - z) / h, kernel)


# ----------------------------------------------------------------------------------------------
# Regions
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Region:
    """``region: {center: [x, y, z], size: [lx, ly, lz]}`` or ``{center, radius: r}`` (a cube of
    side 2r). ``center`` is in the snapshot's coordinates and length unit; ``size`` along the
    frame's axes (x: image columns, y: rows, z: line of sight). Either may be left out: the
    centre of a periodic frame is then the cuboid's, of a non-periodic one the particles'; the
    size the cuboid's sides, or the particles' extent."""
    center: tuple | str | None = None
    size: tuple | None = None

    @classmethod
    def parse(cls, spec, where: str = "region") -> "Region | None":
        """A mapping (config), or None -> Region / None; bad keys and values -> InputError."""
        if spec is None:
            return None
        if isinstance(spec, Region):
            return spec
        if not isinstance(spec, dict):
            raise InputError("region must be a mapping {center: [x, y, z], size: [lx, ly, lz]} "
                             "or {center: [x, y, z], radius: r}", where=where, value=spec)
        unknown = set(spec) - {"center", "size", "radius"}
        if unknown:
            raise InputError(f"unknown key(s) {sorted(unknown)}; allowed: center, size, radius",
                             where=where)
        if "size" in spec and "radius" in spec:
            raise InputError("give size or radius, not both", where=where)
        center = spec.get("center")
        if isinstance(center, str):
            center = _auto(center, f"{where}.center")
        elif center is not None:
            center = _vector(center, f"{where}.center")
        size = None
        if spec.get("size") is not None:
            size = _vector(spec["size"], f"{where}.size", positive=True)
        elif spec.get("radius") is not None:
            r = _number(spec["radius"], f"{where}.radius", positive=True)
            size = (2 * r, 2 * r, 2 * r)
        return cls(center=center, size=size)

    @classmethod
    def from_cli(cls, center=None, size=None, radius=None) -> "Region | None":
        """``--center X,Y,Z``, ``--size LX,LY,LZ`` (or one length for a cube), ``--radius R``."""
        if center is None and size is None and radius is None:
            return None
        spec = {}
        if center is not None:
            spec["center"] = (str(center) if str(center).strip().lower().startswith("auto")
                              else _cli_numbers(center, "--center", 3))
        if size is not None:
            values = _cli_numbers(size, "--size", None)
            spec["size"] = values * 3 if len(values) == 1 else values
        if radius is not None:
            spec["radius"] = _cli_numbers(radius, "--radius", 1)[0]
        where = "--center/--size/--radius"
        if "size" in spec and "radius" in spec:
            raise InputError("give --size or --radius, not both", where=where)
        return cls.parse(spec, where=where)

    @property
    def auto(self) -> bool:
        """Whether the centre is to be found in the snapshot (``center: auto``)."""
        return isinstance(self.center, str)

    def to_dict(self) -> dict:
        return {"center": None if self.center is None else
                (self.center if self.auto else list(self.center)),
                "size": None if self.size is None else list(self.size)}


AUTO_CENTERS = ("auto", "auto:potential", "auto:shrinking")


def _auto(text: str, where: str) -> str:
    """``center: auto`` (pipeline/center.py: the potential minimum, else shrinking spheres), or
    one rule of it: ``auto:potential``, ``auto:shrinking``."""
    key = text.strip().lower()
    if key not in AUTO_CENTERS:
        raise InputError(f"a centre is three numbers [x, y, z] or one of {', '.join(AUTO_CENTERS)}",
                         where=where, value=text)
    return key


def _number(v, where: str, positive: bool = False) -> float:
    if isinstance(v, bool):
        raise InputError("must be a number", where=where, value=v)
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError("must be a number", where=where, value=v) from None
    if not np.isfinite(x) or (positive and not x > 0):
        raise InputError("must be finite" + (" and > 0" if positive else ""), where=where, value=v)
    return x


def _vector(v, where: str, positive: bool = False) -> tuple:
    if not isinstance(v, (list, tuple, np.ndarray)) or len(v) != 3:
        raise InputError("must be three numbers [x, y, z]", where=where, value=v)
    return tuple(_number(x, f"{where}[{k}]", positive) for k, x in enumerate(v))


def _cli_numbers(text, where: str, count):
    try:
        values = [float(v) for v in str(text).replace(" ", "").split(",") if v]
    except ValueError:
        raise InputError("must be comma-separated numbers", where=where, value=text) from None
    if count is not None and len(values) != count:
        raise InputError(f"must be {count} comma-separated number(s)", where=where, value=text)
    if count is None and len(values) not in (1, 3):
        raise InputError("must be one length (a cube) or three, LX,LY,LZ", where=where, value=text)
    return values


# ----------------------------------------------------------------------------------------------
# Deposits
# ----------------------------------------------------------------------------------------------

@dataclass
class Deposits:
    """What the raster draws: ``source[k]`` is the input particle, ``position[k]`` (float64, the
    frame's coordinates) where it is drawn, ``weight[k]`` the fraction of its mass drawn there,
    ``slot[k]`` 0 for the particle itself and 1, 2, ... for its periodic images; sorted by
    ``key = slot · total + index``. ``count`` is the number of input particles."""
    source: np.ndarray
    position: np.ndarray
    weight: np.ndarray
    slot: np.ndarray
    key: np.ndarray
    count: int

    @property
    def images(self) -> int:
        return int(np.count_nonzero(self.slot))

    def take(self, values) -> np.ndarray:
        """A per-particle array, one value per deposit."""
        return np.asarray(values)[self.source]

    def masses(self, masses) -> np.ndarray:
        """The masses drawn: m[source] × weight (float64; exact copies where the weight is 1)."""
        m = np.asarray(masses, dtype=np.float64)[self.source]
        return np.where(self.weight == 1.0, m, m * self.weight)


class View:
    """The frame of a snapshot: the remap (or none), the region, the frame box F.

    Attributes: ``remap`` (``pipeline.remap.Remap`` or None when not periodic), ``periodic``,
    ``frame_box`` ((x0, x1), (y0, y1), (z0, z1)), ``extent`` (x0, x1, y0, y1: the image plane),
    ``depth`` (z1 − z0), ``shift`` (added to positions, modulo the box, before remapping, so a
    region's centre lands at the cuboid's centre), ``lattice`` (3×3, columns: the lattice vectors
    in the frame's coordinates), ``column`` (column mode, see the module docstring).
    """

    def __init__(self, remap=None, frame_box=None, shift=None, region=None):
        self.remap = remap
        self.periodic = remap is not None
        self.region = region
        self.shift = None if shift is None else np.asarray(shift, dtype=np.float64)
        if frame_box is None:
            frame_box = tuple((0.0, float(s)) for s in remap.sides)
        self.frame_box = tuple((float(a), float(b)) for a, b in frame_box)
        (x0, x1), (y0, y1), (z0, z1) = self.frame_box
        self.extent = (x0, x1, y0, y1)
        self.depth = z1 - z0
        if self.periodic:
            r = remap.box * remap._r                      # upper triangular, QR order
            self._qr_lattice = r
            self.lattice = r[list(remap.perm), :]
            self.column = self._has_line_of_sight_vector() and self._full_depth()
        else:
            self._qr_lattice = None
            self.lattice = None
            self.column = False

    def __repr__(self):
        sides = " x ".join(f"{b - a:.6g}" for a, b in self.frame_box)
        return (f"View({'periodic ' + repr(self.remap) if self.periodic else 'not periodic'}, "
                f"frame {sides}{', column mode' if self.column else ''})")

    def _full_depth(self) -> bool:
        z0, z1 = self.frame_box[2]
        return z0 == 0.0 and z1 == float(self.remap.sides[2])

    def _has_line_of_sight_vector(self) -> bool:
        """Is (0, 0, L3) a lattice vector (so z images lie on the particle's own column)?"""
        L3 = float(self.remap.sides[2])
        n = np.linalg.solve(self.lattice, np.array([0.0, 0.0, L3]))
        return bool(np.all(np.abs(n - np.round(n)) < 1e-9))

    # -- positions ---------------------------------------------------------------------------
    def apply(self, positions, threads=None, out=None) -> np.ndarray:
        """Snapshot positions (N, 3) -> frame coordinates (N, 3) float64 (into ``out``, a
        C-contiguous (N, 3) float64 array, when given)."""
        if not self.periodic:
            pos = np.asarray(positions)
            if pos.ndim != 2 or pos.shape[1] != 3:
                raise InputError("positions must be an (N, 3) array", where="positions",
                                 value=list(pos.shape))
            pos = np.array(pos, dtype=np.float64)
            bad = ~np.all(np.isfinite(pos), axis=1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise InputError("position is not finite", where=f"positions[{i}]",
                                 value=pos[i].tolist())
            if out is not None:
                out[:] = pos
                return out
            return pos
        if self.shift is None:
            return self.remap.apply(positions, threads=threads, out=out)
        pos = np.asarray(positions, dtype=np.float64) + self.shift     # shift in [0, box)
        box = self.remap.box
        pos = np.where(pos >= box, pos - box, pos)     # keeps what apply accepts, [-box, 2 box)
        return self.remap.apply(pos, threads=threads, out=out)

    def inside(self, pos) -> np.ndarray:
        """Mask of frame positions inside F (points and circles layers draw those)."""
        pos = np.asarray(pos)
        m = np.ones(len(pos), dtype=bool)
        for a, (lo, hi) in enumerate(self.frame_box):
            m &= (pos[:, a] >= lo) & (pos[:, a] < hi)
        return m

    # -- deposits ----------------------------------------------------------------------------
    def _core_view(self, kernel: str, uncut: bool = False):
        """The ``gaepsi_view_t`` (core/view.h) of this view and ``kernel``'s cumulative table."""
        from . import _core
        _, values = _cdf_table(kernel)             # cached: alive as long as the module
        v = _core.ffi.new("gaepsi_view_t *")
        v.periodic, v.column, v.uncut = int(self.periodic), int(self.column), int(uncut)
        if self.periodic:
            remap = self.remap
            v.perm = [int(a) for a in remap.perm]
            v.s = [float(x) for x in np.asarray(self._qr_lattice, np.float64).ravel()]
            v.lq = [float(x) for x in remap.qr_sides]
            v.sides = [float(x) for x in remap.sides]
            v.box = float(remap.box)
        else:
            v.perm = [0, 1, 2]
        v.frame = [float(x) for pair in self.frame_box for x in pair]
        v.cdf = _core.ptr(values, "double *")
        v.nodes = CDF_NODES
        return v

    def _deposit_rows(self, pos, h, index, total, kernel, uncut=False, shifts=False,
                      particle_order=False):
        """The core's deposits (core/view.c): (source, shift or None, position, weight, slot,
        key, in key order?): in key order where ``index`` increases (unless
        ``particle_order``), else in particle order."""
        from . import _core
        lib, ffi = _core.lib(), _core.ffi
        pos = np.ascontiguousarray(pos, dtype=np.float64).reshape(-1, 3)
        h = np.ascontiguousarray(np.broadcast_to(np.asarray(h, np.float64), (len(pos),)))
        n = len(pos)
        v = self._core_view(kernel, uncut)
        counts = np.empty(n, np.int64)
        total_out, bad = ffi.new("int64_t *"), ffi.new("int64_t *")
        axis, images = ffi.new("int *"), ffi.new("int64_t *")
        threads = _core.threads(None)
        code = lib.gaepsi_deposits_count(v, n, _core.ptr(pos, "double *"),
                                         _core.ptr(h, "double *"), _core.ptr(counts, "int64_t *"),
                                         total_out, bad, axis, images, threads)
        if code == lib.GAEPSI_EINPUT:
            k, a = int(bad[0]), int(axis[0])
            raise InputError(f"a smoothing length of {h[k]:g} spans {int(images[0])} periodic "
                             f"images of the cuboid's side {self.remap.qr_sides[a]:g}: wrong "
                             "units?", where=f"SmoothingLength[{k}]")
        _core.check(code, "gaepsi_deposits_count")
        K = int(total_out[0])
        ordered = not particle_order and bool(n < 2 or np.all(index[1:] > index[:-1]))
        src, slot, key = (np.empty(K, np.int64) for _ in range(3))
        position, weight = np.empty((K, 3)), np.empty(K)
        shift = np.empty((K, 3), np.int32) if shifts else None
        code = lib.gaepsi_deposits_fill(
            v, n, _core.ptr(pos, "double *"), _core.ptr(h, "double *"),
            _core.ptr(counts, "int64_t *"), _core.ptr(index, "int64_t *"), int(total),
            int(ordered), _core.ptr(src, "int64_t *"),
            _core.ptr(shift, "int32_t *") if shifts else ffi.NULL,
            _core.ptr(position, "double *"), _core.ptr(weight, "double *"),
            _core.ptr(slot, "int64_t *"), _core.ptr(key, "int64_t *"), threads)
        _core.check(code, "gaepsi_deposits_fill")
        return src, shift, position, weight, slot, key, ordered

    def deposits(self, pos, h, index=None, total=None, kernel: str = "cubic") -> Deposits:
        """What particles at frame positions ``pos`` (N, 3) with support radii ``h`` (N,)
        deposit: themselves (weighted by their depth fraction inside F) and their periodic
        images (docs/remap.md; the rules and arithmetic in core/view.h). ``index`` (N,) int64:
        their places in the snapshot (default 0..N−1), ``total``: the snapshot's particle count
        (default N); they fix the order. ``kernel``: the SPH kernel (``pipeline.kernel.NAMES``)
        whose depth fractions are taken. Particles with non-finite or non-positive h are kept
        whole and get no images (the raster refuses them, naming the index)."""
        n = len(pos)
        index = np.arange(n, dtype=np.int64) if index is None else \
            np.ascontiguousarray(index, dtype=np.int64)
        total = n if total is None else int(total)
        src, _, position, weight, slot, key, ordered = self._deposit_rows(pos, h, index, total,
                                                                          kernel)
        if not ordered:
            order = np.argsort(key, kind="stable")
            src, position, weight, slot, key = (src[order], position[order], weight[order],
                                                slot[order], key[order])
        return Deposits(source=src, position=position, weight=weight, slot=slot, key=key,
                        count=n)

    def _images(self, pos, h, good):
        """(source, lattice shift n (K, 3) in QR order, position (K, 3)) of every particle and
        every periodic image p + lattice·n whose kernel's bounding box meets C, in particle
        order (core/view.c, nothing cut by depth or extent; ``good``: the particles with a
        usable h, the others get no images)."""
        h = np.where(good, np.asarray(h, np.float64), np.nan)
        index = np.arange(len(pos), dtype=np.int64)
        src, shift, position, _, _, _, _ = self._deposit_rows(pos, h, index, len(pos), "cubic",
                                                              uncut=True, shifts=True,
                                                              particle_order=True)
        return src, shift.astype(np.int64), position

    def meta(self) -> dict:
        return {"periodic": self.periodic, "frame": [list(f) for f in self.frame_box],
                "extent": list(self.extent), "depth": self.depth, "column": self.column,
                "shift": None if self.shift is None else self.shift.tolist(),
                "region": None if self.region is None else self.region.to_dict(),
                "remap": None if self.remap is None else {"matrix": self.remap.matrix.tolist(),
                                                          "box": self.remap.box}}

    @classmethod
    def from_meta(cls, meta: dict, where: str = "meta.json") -> "View":
        """The View a ``meta()`` describes (the workflow's raster stage rebuilds it)."""
        from .remap import Remap
        try:
            remap = Remap(meta["remap"]["matrix"], meta["remap"]["box"]) if meta["periodic"] else None
            region = Region.parse(meta.get("region"), where=f"{where}: view.region")
            return cls(remap=remap, frame_box=[tuple(f) for f in meta["frame"]], shift=meta.get("shift"),
                       region=region)
        except (KeyError, TypeError) as err:
            raise InputError(f"not a view description ({err})", where=f"{where}: view") from None



# ----------------------------------------------------------------------------------------------
# Making a view
# ----------------------------------------------------------------------------------------------


