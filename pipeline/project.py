"""``pipeline.project``: one call from a snapshot to a map with units, as a notebook user expects.

    import pipeline
    p = pipeline.project("snap_007", field="density", shape=(512, 512))
    p.map            # unyt_array (ny, nx), e.g. Msun/kpc**3 (physical units)
    p.extent         # unyt_array [x0, x1, y0, y1] in kpc (physical): imshow(p.map, extent=p.extent)
    p.view           # pipeline.view.View: what the map looks at (remap, region, periodic images)

The map is made exactly as the stages make it (pipeline/frame.py: ``open_frame`` →
``read_particles`` → ``raster_maps``, the path of ``pipeline render``): the remap cuboid or a
region of it (``pipeline.view.Region``; docs/remap.md), every particle's periodic images and the
fraction of its kernel inside the frame's depth (``View.deposits``), the kernel–pixel overlap
integrals of the C core (pipeline/raster.py). So ``field="mass"`` is the mass per pixel and
``p.map.sum()`` is the mass in view, to rounding, including what lies beyond the box's faces.

Fields (``field=``):

* ``"mass"``: mass per pixel (Msun);
* ``"surface_density"``: mass / pixel area (Msun/kpc²; what swiftsimio's ``project_gas`` and
  pynbody's ``image(..., av_z=False)`` give);
* ``"density"``: mass / (pixel area × the frame's depth), the volume-weighted mean density along
  the line of sight (Msun/kpc³; what a scene's ``field: density`` layer shows);
* any other field the snapshot has or derives (``Temperature``, ``Metallicity``, ...): its
  mass-weighted mean per pixel, in the field's physical unit where it is known
  (``FIELD_DIMENSIONS``, or the dataset's own unit attributes in SWIFT files), NaN where no mass
  falls.

Units are unyt's (docs/python.md says why unyt rather than astropy): the snapshot's unit system
(``Snapshot.units``: cgs values of its length and mass units) converted to physical units (× a
for comoving lengths, ÷ h where the units carry 1/h: ``pipeline.snapshot.fields.physical_factor``),
then to kpc and Msun.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from .errors import InputError

MASS_FIELDS = ("mass", "surface_density", "density")

# A field's dimensions in the file's unit system, as exponents of (length, mass, velocity), for
# fields whose files carry no unit attributes (GADGET). Temperature is in K whatever the code.
FIELD_DIMENSIONS = {
    "Masses": (0, 1, 0), "SmoothingLength": (1, 0, 0), "Coordinates": (1, 0, 0),
    "Velocities": (0, 0, 1), "InternalEnergy": (0, 0, 2), "Potential": (0, 0, 2),
    "Density": (-3, 1, 0), "Volume": (3, 0, 0), "BH_Mass": (0, 1, 0),
    "Metallicity": (0, 0, 0), "ElectronAbundance": (0, 0, 0),
    "NeutralHydrogenAbundance": (0, 0, 0), "StellarFormationTime": (0, 0, 0),
}


@dataclass
class Projection:
    """A map and what it shows. ``map``: (ny, nx) unyt_array, row j = y, column i = x (pixel
    (i, j) spans [x0 + i·dx, x0 + (i+1)·dx) × [y0 + j·dy, ...): ``imshow(map, origin="lower",
    extent=extent)``); ``extent``: unyt_array [x0, x1, y0, y1] (physical kpc); ``view``: the
    ``pipeline.view.View`` (code units: ``view.extent``, ``view.frame_box``); ``field``, ``species``
    (particle type); ``mass``: the mass per pixel map (unyt, Msun) the map was made from."""
    map: object
    extent: object
    view: object
    field: str
    species: int
    mass: object

    def __iter__(self):
        """``image, extent, view = pipeline.project(...)``."""
        return iter((self.map, self.extent, self.view))

    def __repr__(self):
        ny, nx = self.map.shape
        return (f"Projection({self.field!r} of type {self.species}, {nx}x{ny} px, "
                f"unit {self.map.units}, {self.view!r})")


def _shape(shape) -> tuple[int, int]:
    if isinstance(shape, str):
        from .geometry import parse_shape
        return parse_shape(shape, where="shape")
    if isinstance(shape, (int, np.integer)):
        shape = (shape, shape)
    try:
        ny, nx = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise InputError("shape must be (ny, nx), one number for a square or 'NYxNX'",
                         where="shape", value=shape) from None
    if ny < 1 or nx < 1 or (ny, nx) != tuple(shape):
        raise InputError("shape must be two integers >= 1", where="shape", value=shape)
    return ny, nx


def _species(species) -> int:
    from .constants import TYPE_NAMES
    if isinstance(species, (int, np.integer)) and not isinstance(species, bool):
        return int(species)
    key = str(species).strip().lower()
    if key.startswith("parttype") and key[8:].isdigit():
        return int(key[8:])
    if key not in TYPE_NAMES:
        raise InputError(f"unknown species; give a type number or one of {', '.join(TYPE_NAMES)}",
                         where="species", value=species)
    return TYPE_NAMES[key]


def _region(region, center=None, size=None, radius=None, snap=None, species=0, progress=None):
    """A ``Region`` (or None) from ``region`` (Region or mapping) and/or center/size/radius;
    ``center="auto"`` is found in the snapshot (pipeline.center)."""
    from .view import Region
    if region is not None and not isinstance(region, (Region, dict)):
        raise InputError("region must be a pipeline.view.Region or a mapping "
                         "{center: [x, y, z], size: [lx, ly, lz]} or {center, radius}",
                         where="region", value=region)
    spec = region.to_dict() if isinstance(region, Region) else dict(region or {})
    spec = {k: v for k, v in spec.items() if v is not None}
    for key, value in (("center", center), ("size", size), ("radius", radius)):
        if value is not None:
            spec[key] = value
    if isinstance(spec.get("size"), (int, float, np.integer, np.floating)):
        spec["size"] = [spec["size"]] * 3
    return Region.parse(spec or None, where="region")      # center "auto": open_frame finds it


def physical_units(snap, ptype: int = 0):
    """(length, mass) of the snapshot's positions and masses as physical unyt quantities (× a
    for comoving coordinates, ÷ h where its units carry 1/h)."""
    import unyt
    from .snapshot.fields import physical_factor
    length = unyt.unyt_quantity(snap.units["length_cm"] * physical_factor(snap, ptype, "Coordinates"),
                                "cm").to("kpc")
    mass = unyt.unyt_quantity(snap.units["mass_g"] * physical_factor(snap, ptype, "Masses"),
                              "g").to("Msun")
    return length, mass


def field_unit(snap, ptype: int, name: str):
    """(factor, unit): a stored ``name`` value × factor is the physical value in ``unit`` (a unyt
    Unit); (1, dimensionless) with a note on stderr where neither the file nor
    ``FIELD_DIMENSIONS`` says what the field's unit is."""
    import unyt
    from .snapshot.fields import physical_factor
    if name == "Temperature":
        return 1.0, unyt.Unit("K")
    attrs = snap.field_units(ptype, name)
    if name == "StarFormationRate" and not attrs:
        return 1.0, unyt.Unit("Msun/yr")     # GADGET-2/3/4, AREPO, GIZMO write Msun/yr whatever the units
    try:
        phys = physical_factor(snap, ptype, name)
    except InputError:
        phys = None
    cgs_key = next((k for k in attrs if k.startswith("Conversion factor to CGS (not")), None)
    if cgs_key is not None and "U_L exponent" in attrs:
        dims = {s: float(attrs.get(f"U_{s} exponent", 0.0)) for s in ("L", "M", "t", "T", "I")}
        base = unyt.Unit("cm") ** dims["L"] * unyt.Unit("g") ** dims["M"] \
            * unyt.Unit("s") ** dims["t"] * unyt.Unit("K") ** dims["T"]
        factor = float(np.ravel(attrs[cgs_key])[0])
    elif name in FIELD_DIMENSIONS:
        lexp, mexp, vexp = FIELD_DIMENSIONS[name]
        u = snap.units
        factor = u["length_cm"] ** lexp * u["mass_g"] ** mexp * u["velocity_cm_s"] ** vexp
        base = unyt.Unit("cm") ** lexp * unyt.Unit("g") ** mexp * (unyt.Unit("cm/s")) ** vexp
    else:
        print(f"note: the unit of {name} (PartType{ptype}) is not known: the map is in the "
              "file's own units, marked dimensionless", file=sys.stderr)
        return (1.0 if phys is None else phys), unyt.dimensionless
    if phys is None:
        print(f"note: how {name} (PartType{ptype}) scales with a and h is not known: the map "
              "holds its stored (comoving) values", file=sys.stderr)
        phys = 1.0
    nice = _nice_unit(base)
    return factor * phys * float(unyt.unyt_quantity(1.0, base).to(nice).value), nice


def _nice_unit(base):
    """A unit people read for a cgs combination: km/s, (km/s)², Msun/kpc³, kpc, Msun, else cgs."""
    import unyt
    for name in ("kpc", "Msun", "km/s", "km**2/s**2", "Msun/kpc**3", "kpc**3", "Msun/yr"):
        u = unyt.Unit(name)
        if u.dimensions == base.dimensions:
            return u
    return base if base.dimensions != 1 else unyt.dimensionless


def project(snap_or_path, field: str = "density", shape=(512, 512), region=None, matrix=None,
            kernel=None, accuracy: str = "default", species="gas", center=None, size=None,
            radius=None, box=None, threads=None, progress: bool = False) -> Projection:
    """Project one species of a snapshot onto a map (see the module docstring).

    ``snap_or_path``: a path (a file, or the prefix of a multi-file snapshot) or an opened
    ``pipeline.snapshot.Snapshot``; ``field``: "mass", "surface_density", "density" or a field
    name; ``shape``: (ny, nx), one number (square) or "NYxNX"; ``region``: a
    ``pipeline.view.Region`` or {center: [x, y, z], size: [lx, ly, lz]} / {center, radius} in the
    snapshot's coordinates and length unit (``center="auto"``: the densest place, pipeline.center),
    or the keywords ``center``, ``size`` (three sides or one: a cube) and ``radius``; ``matrix``:
    a remap (text "a,b,c;d,e,f;g,h,i" or 3×3; default identity: the whole box along z);
    ``kernel``: the SPH kernel (default the snapshot's); ``accuracy``: a raster preset
    (docs/accuracy.md); ``species``: gas, dm, stars, bh or a type number; ``box``: the periodic
    side where the header's is 0 or wrong; ``progress``: print each step on stderr.
    """
    import unyt

    from .budget import check_frame_memory
    from .frame import check_pixels, open_frame, raster_maps, read_particles
    from .scene import DENSITY, Scene, SphLayer
    from .snapshot import open as open_snapshot

    shape = _shape(shape)
    ptype = _species(species)
    say = (lambda message: print(f"project: {message}", file=sys.stderr, flush=True)) \
        if progress else None
    snap = snap_or_path if hasattr(snap_or_path, "read") else open_snapshot(snap_or_path, box=box)
    if not isinstance(field, str) or not field:
        raise InputError("field must be a name: mass, surface_density, density or a field",
                         where="field", value=field)
    mean = field not in MASS_FIELDS
    layer = SphLayer(name=field, species=ptype, field=field if mean else DENSITY)
    scene = Scene(name="project", layers=(layer,), path="pipeline.project")
    if not _count(snap, ptype):
        raise InputError(f"the snapshot has no particles of type {ptype}", where="species",
                         value=species)
    check_frame_memory(shape, scene, where="shape", rgb=False)
    reg = _region(region, center, size, radius, snap, ptype, say)
    fr = open_frame(snap, scene, shape, matrix, box, region=reg, kernel=kernel)
    check_pixels(fr, shape, where="shape")
    if say:
        say(f"{fr.view}")
    particles = read_particles(fr.snap, fr.scene, fr.view, fr.empty, threads=threads,
                               progress=say)
    maps = raster_maps(fr.scene, particles, shape, fr.extent, accuracy, threads, progress=say,
                       view=fr.view, kernel=fr.kernel)
    mass_map, means = maps[ptype]
    if not np.any(mass_map > 0):
        raise InputError(f"no particles of type {ptype} in view: the region holds none",
                         where="region", value=None if reg is None else reg.to_dict())
    length, mass_unit = physical_units(snap, ptype)
    mass = unyt.unyt_array(mass_map * float(mass_unit.value), "Msun")
    dx_, dy_ = fr.dx * float(length.value), fr.dy * float(length.value)
    if field == "mass":
        out = mass
    elif field == "surface_density":
        out = mass / unyt.unyt_quantity(dx_ * dy_, "kpc**2")
    elif field == "density":
        out = mass / unyt.unyt_quantity(dx_ * dy_ * fr.view.depth * float(length.value), "kpc**3")
    else:
        factor, unit = field_unit(snap, ptype, field)
        out = unyt.unyt_array(means[field] * factor, unit)
    extent = unyt.unyt_array(snapshot_extent(fr.view) * float(length.value), "kpc")
    return Projection(map=out, extent=extent, view=fr.view, field=field, species=ptype, mass=mass)


def snapshot_extent(view) -> np.ndarray:
    """The image plane [x0, x1, y0, y1] in the snapshot's coordinates (code units) where the
    frame's axes are the snapshot's (the identity remap, or no remap): a region's extent is then
    its centre ± half its sides, as the user gave it; otherwise the frame's own (the cuboid's)
    coordinates, ``view.extent``."""
    ext = np.asarray(view.extent, np.float64).copy()
    region = view.region
    if (view.periodic and region is not None and region.center is not None
            and np.array_equal(view.remap.matrix, np.eye(3))):
        (x0, x1), (y0, y1), _ = view.frame_box
        ext[:2] += region.center[0] - (x0 + x1) / 2
        ext[2:] += region.center[1] - (y0 + y1) / 2
    return ext


def _count(snap, ptype: int) -> int:
    counts = getattr(snap, "counts", None)
    if counts is None:
        counts = snap.header["NumPart_Total"]
    return int(counts[ptype]) if ptype < len(counts) else 0


class _CallableModule(type(sys)):
    """``pipeline.project(...)`` calls ``pipeline.project.project(...)`` (the module, once
    imported, is the package's attribute ``project``)."""

    def __call__(self, *args, **kwargs):
        return project(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
