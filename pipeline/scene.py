"""Scenes: what a frame shows, and from that exactly what must be read and computed.

A scene is a YAML file (config/scenes/*.yaml, format in docs/scenes.md) validated against
workflow/schemas/scene.schema.yaml. It lists layers, stacked bottom to top over opaque black:

* ``sph``: a raster-core map of one species, shown through a colour map: ``field: density``
  (volume-weighted mean density, mass / (pixel area × cuboid depth L3)) or the mass-weighted
  mean of a field (Temperature, StarFormationRate, ...), in ``simple`` or ``intensity`` mode;
* ``points``: particles (usually stars) as antialiased points of one colour;
* ``circles``: particles (usually black holes) as antialiased circles, radius ∝ log10(mass).

``load(path)`` returns a ``Scene``; ``Scene.needs()`` says which particle types and fields must
be read (nothing else is), ``Scene.raster_quantities()`` which mass-weighted means the raster
must make, ``Scene.check(snapshot)`` refuses a scene the snapshot cannot serve.
"""
from __future__ import annotations

import functools
import re
import sys
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import yaml

from .colortable import table  # validates a layer's colour map (name or list of colours)
from .constants import MAX_TYPE, SPECIES, SPECIES_NAME, TYPE_NAMES, species_name  # noqa: F401  (scene.SPECIES is public)
from .errors import InputError

ROOT = Path(__file__).resolve().parent.parent
SCHEMA = ROOT / "workflow" / "schemas" / "scene.schema.yaml"
SCENES = ROOT / "config" / "scenes"

DENSITY = "density"  # the volume-weighted mean density of an sph layer (from the mass map)


@dataclass(frozen=True)
class Limits:
    """How a layer's values (and, in intensity mode, masses) are normalised.

    ``method``: ``extremes`` (min and max of the positive finite pixels), ``percentile``
    (``percentiles`` of those), ``fixed`` (``vmin``/``vmax``; intensity mode also needs the
    layer's ``intensity.mmin``/``mmax``). ``reference``: when set (``first``, ``last`` or a
    snapshot name) the limits are taken once from that snapshot's maps by ``pipeline limits``
    and used for every frame (the paper's rule against flicker).
    """
    method: str = "extremes"
    percentiles: tuple[float, float] = (0.5, 99.5)
    vmin: float | None = None
    vmax: float | None = None
    reference: str | None = None


@dataclass(frozen=True)
class Intensity:
    """Intensity-mode parameters (docs/scenes.md): opacity f_m from the log of the pixel mass.

    u = (log M − log Mmin)/(log Mmax − log Mmin);  f_m = clip((u − a)/(b − a), 0, 1) ** gamma.
    a > 0 under-exposes (faint pixels vanish), b < 1 over-exposes (bright pixels saturate).
    """
    a: float = 0.0
    b: float = 1.0
    gamma: float = 1.0
    mmin: float | None = None
    mmax: float | None = None


@dataclass(frozen=True)
class SphLayer:
    name: str
    species: int
    field: str = DENSITY
    colormap: object = "gaepsi_gas"     # a name (matplotlib or gaepsi_gas) or a list of colours
    mode: str = "simple"                # simple | intensity
    limits: Limits = dc_field(default_factory=Limits)
    intensity: Intensity = dc_field(default_factory=Intensity)
    opacity: float = 1.0
    optional: bool = False
    kind: str = "sph"

    @property
    def needs(self) -> list[str]:
        extra = [] if self.field in (DENSITY, "Masses", "SmoothingLength") else [self.field]
        return ["Coordinates", "SmoothingLength", "Masses"] + extra


@dataclass(frozen=True)
class PointsLayer:
    """Particles as antialiased squares of ``size`` pixels a side (coverage = exact overlap area)."""
    name: str
    species: int
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    size: float = 1.0
    opacity: float = 1.0
    optional: bool = False
    kind: str = "points"

    @property
    def needs(self) -> list[str]:
        return ["Coordinates"]


@dataclass(frozen=True)
class CirclesLayer:
    """Particles as antialiased rings ``width`` pixels wide.

    ``radius_by="log_mass"``: r = clip(scale · log10(mass · mass_unit), min, max) pixels, mass in
    the snapshot's unit (GADGET 1e10 Msun/h, so mass_unit 1e10 gives log10 of Msun/h);
    ``radius_by="fixed"``: r = scale pixels (reads no mass).
    """
    name: str
    species: int
    color: tuple[float, float, float] = (0.0, 1.0, 0.0)
    width: float = 1.5
    radius_by: str = "log_mass"
    scale: float = 1.0
    mass_unit: float = 1e10
    rmin: float = 2.0
    rmax: float = 256.0
    opacity: float = 1.0
    optional: bool = False
    kind: str = "circles"

    @property
    def mass_field(self) -> str:
        return "BH_Mass" if self.species == 5 else "Masses"

    @property
    def needs(self) -> list[str]:
        return ["Coordinates"] + ([self.mass_field] if self.radius_by == "log_mass" else [])


@dataclass(frozen=True)
class Scene:
    name: str
    layers: tuple
    description: str = ""
    path: str | None = None

    def needs(self) -> dict[int, list[str]]:
        """Particle type -> HDF5-convention fields to read (Coordinates first), nothing more."""
        out: dict[int, list[str]] = {}
        for layer in self.layers:
            names = out.setdefault(layer.species, [])
            names.extend(n for n in layer.needs if n not in names)
        return dict(sorted(out.items()))

    def raster_quantities(self) -> dict[int, list[str]]:
        """Particle type -> fields whose mass-weighted means the sph layers show (mass map implied)."""
        out: dict[int, list[str]] = {}
        for layer in self.sph_layers:
            names = out.setdefault(layer.species, [])
            if layer.field != DENSITY and layer.field not in names:
                names.append(layer.field)
        return dict(sorted(out.items()))

    @property
    def sph_layers(self) -> list[SphLayer]:
        return [layer for layer in self.layers if layer.kind == "sph"]

    def reference_layers(self) -> list[SphLayer]:
        """The sph layers whose limits come from a reference snapshot (``limits.reference``)."""
        return [layer for layer in self.sph_layers if layer.limits.reference]

    def missing(self, layer, have) -> list[str]:
        """The fields ``layer`` needs that ``have`` (a set of field names of its species) lacks."""
        return [name for name in layer.needs if name not in have]

    def without(self, names) -> "Scene":
        """This scene without the layers named in ``names``."""
        names = set(names or ())
        return Scene(name=self.name, layers=tuple(l for l in self.layers if l.name not in names),
                     description=self.description, path=self.path)

    def served(self, snapshot, where: str | None = None) -> "Scene":
        """This scene without its optional layers (``optional: true``) that need a field the
        snapshot neither stores nor derives; one line on stderr names each layer skipped and
        the missing field. Required layers are left to ``check``, which refuses them."""
        where = where or str(getattr(snapshot, "path", "snapshot"))
        skipped = []
        for layer in self.layers:
            if not layer.optional or _count(snapshot, layer.species) == 0:
                continue
            lacking = self.missing(layer, set(snapshot.fields(layer.species)))
            if lacking:
                skipped.append(layer.name)
                print(f"note: {where}: optional layer {layer.name!r} skipped: the snapshot has no "
                      f"{', '.join(map(repr, lacking))} for {species_name(layer.species)} "
                      f"(type {layer.species})", file=sys.stderr)
        return self.without(skipped) if skipped else self

    def check(self, snapshot, where: str | None = None) -> list[int]:
        """Refuse (InputError) a scene the snapshot cannot serve, before any heavy work.

        A field a layer needs that the snapshot neither stores nor derives is an error naming
        the layer. A species the snapshot has no particles of is *not* an error: the layer is
        drawn empty (transparent) and a warning goes to stderr; the returned list names those
        particle types. ``snapshot`` needs ``.fields(ptype)`` and ``.count(ptype)`` (or a header
        ``NumPart_Total``).
        """
        where = where or str(getattr(snapshot, "path", "snapshot"))
        empty = []
        for k, layer in enumerate(self.layers):
            count = _count(snapshot, layer.species)
            if count == 0:
                if layer.species not in empty:
                    empty.append(layer.species)
                print(f"warning: {where}: layer {layer.name!r} shows "
                      f"{species_name(layer.species)} (type {layer.species}) but the snapshot "
                      "has none of them; the layer is drawn empty", file=sys.stderr)
                continue
            have = set(snapshot.fields(layer.species))
            for name in layer.needs:
                if name not in have:
                    raise InputError(
                        f"the snapshot has no field {name!r} for particle type {layer.species} "
                        f"(needed by layer {layer.name!r}); it has {sorted(have)}",
                        where=f"{where}: layers[{k}]")
        return empty


def skipped_layers(path) -> list[str]:
    """The optional layers the remap stage skipped for a snapshot (``Scene.served``), as its
    ``{snap}.particles/meta.json`` records them and the raster and colormap stages pass them on
    (the attribute ``skipped_layers`` of the maps' EXR and of the ``{snap}.layers/meta.json``):
    ``path`` is any of these."""
    import json
    path = Path(path)
    if path.is_dir():
        try:
            meta = json.loads((path / "meta.json").read_text())
        except (FileNotFoundError, ValueError):
            return []       # the stage reading the folder reports what is wrong with it
        value = meta.get("skipped_layers", (meta.get("attributes") or {}).get("skipped_layers"))
    else:
        from .formats.oiio import spec_of
        value = next((a.value for a in spec_of(path).extra_attribs if a.name == "skipped_layers"),
                     None)
    if value is None:
        return []
    try:
        names = json.loads(value) if isinstance(value, str) else value
    except ValueError:
        names = None
    if not isinstance(names, list):
        raise InputError("skipped_layers is not a list of layer names", where=str(path), value=value)
    return [str(n) for n in names]


def _count(snapshot, ptype: int) -> int:
    if hasattr(snapshot, "count"):
        return int(snapshot.count(ptype))
    header = snapshot.header
    total = header.get("NumPart_Total", header.get("Npart"))
    return int(total[ptype])


# ---------------------------------------------------------------------------------------------
# Loading and validation


class _Loader(yaml.SafeLoader):
    """YAML 1.1 reads ``1e10`` as a string; scenes are written by people who mean a number."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)?(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789."))


@functools.lru_cache(maxsize=1)
def _schema() -> dict:
    return yaml.safe_load(SCHEMA.read_text())


def _names_hint(path) -> str:
    """For a bare name that names no scene: the nearest scene names of config/scenes/."""
    p = Path(str(path))
    if p.suffix or len(p.parts) != 1:
        return ""
    import difflib
    names = sorted(f.stem for f in SCENES.glob("*.yaml"))
    near = difflib.get_close_matches(p.name, names, n=1)
    return (f"; did you mean {near[0]!r}?" if near else "") + f" (scene names: {', '.join(names)})"


def find(path, bases=(), where: str = "scene") -> str:
    """The scene file a config's ``scene`` names: a bare name (``e5``) is config/scenes/e5.yaml;
    an absolute path is itself; a relative one is taken from the working directory if it is
    there, else from the first of ``bases`` (the config file's folder) that has it, else from
    the checkout (so ``snakemake -s /path/to/Snakefile`` run elsewhere finds
    ``config/scenes/e5.yaml``). A path found nowhere is an InputError naming where it looked."""
    p = Path(str(path))
    if not p.suffix and len(p.parts) == 1 and not p.is_file() and (SCENES / f"{p}.yaml").is_file():
        return str(SCENES / f"{p}.yaml")
    if p.is_file():
        return str(p)
    looked = [Path.cwd()]
    if not p.is_absolute():
        looked += [Path(b) for b in bases] + [ROOT]
        for base in looked[1:]:
            if (base / p).is_file():
                return str(base / p)
    raise InputError(f"no such scene file (looked in {', '.join(map(str, dict.fromkeys(looked)))})"
                     + _names_hint(path), where=where, value=str(path))


def resolve(path) -> Path:
    """The scene file ``path`` names: itself, or for a bare scene name (``massiveblack``) that
    is no file here, config/scenes/<name>.yaml. ``load`` uses it (the workflow's plan: ``find``)."""
    path = Path(path)
    if not path.is_file() and not path.suffix and (SCENES / f"{path}.yaml").exists():
        path = SCENES / f"{path}.yaml"
    return path


def load(path) -> Scene:
    """Read and validate a scene file -> ``Scene``. ``path`` may also be a bare scene name
    (``massiveblack``), looked up in config/scenes/ (``resolve``)."""
    from .configcheck import check_text
    path = resolve(path)
    try:
        text = path.read_text(encoding="utf-8")
        check_text(text, str(path))
        doc = yaml.load(text, Loader=_Loader)
    except FileNotFoundError:
        raise InputError("no such scene file" + _names_hint(path), where=str(path)) from None
    except IsADirectoryError:
        raise InputError("a folder, not a scene file", where=str(path)) from None
    except UnicodeDecodeError as err:
        raise InputError(f"not UTF-8 text (byte {err.start})", where=str(path)) from None
    except (yaml.YAMLError, ValueError, RecursionError) as err:   # ValueError: an int of > 4300 digits
        raise InputError(f"not valid YAML: {err}"[:500], where=str(path)) from None
    return from_dict(doc, where=str(path))


def from_dict(doc, where: str = "scene") -> Scene:
    """Validate a scene given as a dict (the parsed YAML) -> ``Scene``."""
    import jsonschema

    from .configcheck import check, schema_error
    check(doc, where)                      # bounded, string keys, finite numbers (before the schema)
    validator = jsonschema.Draft202012Validator(_schema())
    errors = sorted(validator.iter_errors(doc), key=lambda e: (len(e.absolute_path), e.path))
    if errors:
        # The deepest error names the exact key; if/then wrappers only repeat it.
        err = max(errors, key=lambda e: len(e.absolute_path))
        raise schema_error(err, where)
    layers, seen = [], set()
    for k, spec in enumerate(doc["layers"]):
        at = f"{where}: layers[{k}]"
        if spec["name"] in seen:
            raise InputError(f"layer name {spec['name']!r} is used twice", where=f"{at}.name")
        seen.add(spec["name"])
        layers.append(_layer(spec, at))
    return Scene(name=doc["name"], layers=tuple(layers), description=doc.get("description", ""),
                 path=where)


def _layer(spec: dict, at: str):
    common = dict(name=spec["name"], species=_species(spec["species"], f"{at}.species"),
                  opacity=float(spec.get("opacity", 1.0)), optional=bool(spec.get("optional", False)))
    if spec["kind"] == "sph":
        return _sph_layer(spec, at, common)
    color = _color(spec.get("color", "white" if spec["kind"] == "points" else "lime"), f"{at}.color")
    if spec["kind"] == "points":
        return PointsLayer(color=color, size=float(spec.get("size", 1.0)), **common)
    radius = spec.get("radius", {})
    layer = CirclesLayer(color=color, width=float(spec.get("width", 1.5)),
                         radius_by=radius.get("by", "log_mass"),
                         scale=float(radius.get("scale", 1.0)),
                         mass_unit=float(radius.get("mass_unit", 1e10)),
                         rmin=float(radius.get("min", 2.0)), rmax=float(radius.get("max", 256.0)),
                         **common)
    if layer.rmin >= layer.rmax:
        raise InputError(f"radius.min ({layer.rmin}) must be < radius.max ({layer.rmax})",
                         where=f"{at}.radius")
    return layer


def _species(spec, where: str) -> int:
    """A layer's particle type: a name of ``TYPE_NAMES`` (any case) or ``{type: N}``."""
    if isinstance(spec, dict):
        return int(spec["type"])       # the schema checks 0 <= N <= MAX_TYPE
    key = spec.strip().lower()
    if key not in TYPE_NAMES:
        raise InputError(f"unknown species; give one of {', '.join(TYPE_NAMES)} or {{type: N}} "
                         f"(N = 0..{MAX_TYPE})", where=where, value=spec)
    return TYPE_NAMES[key]


def _sph_layer(spec: dict, at: str, common: dict) -> SphLayer:
    cmap = spec.get("colormap", "gaepsi_gas")
    if isinstance(cmap, list):
        cmap = tuple(tuple(c) if isinstance(c, list) else c for c in cmap)
    table(cmap, where=f"{at}.colormap")
    lim = spec.get("limits", {})
    limits = Limits(method=lim.get("method", "extremes"),
                    percentiles=tuple(float(p) for p in lim.get("percentiles", (0.5, 99.5))),
                    vmin=lim.get("vmin"), vmax=lim.get("vmax"), reference=lim.get("reference"))
    if limits.method == "percentile" and not limits.percentiles[0] < limits.percentiles[1]:
        raise InputError(f"percentiles {list(limits.percentiles)} must be increasing",
                         where=f"{at}.limits.percentiles")
    mode = spec.get("mode", "simple")
    ins = spec.get("intensity", {})
    intensity = Intensity(a=float(ins.get("a", 0.0)), b=float(ins.get("b", 1.0)),
                          gamma=float(ins.get("gamma", 1.0)), mmin=ins.get("mmin"),
                          mmax=ins.get("mmax"))
    if intensity.gamma < 0:  # the schema says so too; kept for layers built in code
        raise InputError("gamma must be >= 0", where=f"{at}.intensity.gamma", value=intensity.gamma)
    if not intensity.a < intensity.b:
        raise InputError(f"under-exposure a ({intensity.a}) must be < over-exposure b "
                         f"({intensity.b})", where=f"{at}.intensity")
    if limits.method == "fixed":
        if limits.vmin is None or limits.vmax is None:
            raise InputError("method fixed needs vmin and vmax", where=f"{at}.limits")
        if not limits.vmin < limits.vmax:
            raise InputError(f"vmin ({limits.vmin}) must be < vmax ({limits.vmax})",
                             where=f"{at}.limits")
        if mode == "intensity" and (intensity.mmin is None or intensity.mmax is None):
            raise InputError("method fixed in intensity mode needs intensity.mmin and mmax",
                             where=f"{at}.intensity")
    if (intensity.mmin is not None and intensity.mmax is not None
            and not intensity.mmin < intensity.mmax):
        raise InputError(f"mmin ({intensity.mmin}) must be < mmax ({intensity.mmax})",
                         where=f"{at}.intensity")
    return SphLayer(field=spec.get("field", DENSITY), colormap=cmap, mode=mode, limits=limits,
                    intensity=intensity, **common)


def _color(spec, where: str) -> tuple[float, float, float]:
    import matplotlib.colors as mcolors
    try:
        return tuple(float(c) for c in mcolors.to_rgb(tuple(spec) if isinstance(spec, list) else spec))
    except ValueError:
        raise InputError(f"unknown colour {spec!r}; give a matplotlib colour name, '#rrggbb' or "
                         "[r, g, b] in 0..1", where=where) from None
