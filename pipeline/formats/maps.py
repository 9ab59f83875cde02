"""Float maps: the raster stage's ``{snap}.maps.exr`` (docs/stages.md), several named channels
of one (ny, nx) plane in float32, uncompressed scanline OpenEXR by default (``.exr``; TIFF
``.tif`` too), readable by ``oiiotool``; the frame's geometry and what the remap stage recorded
go in string attributes (``extent``, ``sides``, ``redshift``, ``time``, ``kernel``,
``skipped_layers``; JSON text).

The channels of a frame: ``channel(p)`` = ``PartType<p>.mass``, the mass each pixel receives
from particle type p (the snapshot's mass unit), and ``channel(p, field)`` =
``PartType<p>.<field>``, the field's mass-weighted mean (NaN where the mass is 0): the one
place these names are spelled. Written band by band (``MapWriter``), read stripe by stripe
(``MapReader``; ``RasterMaps``: a scene's channels), atomically (pipeline.atomic).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, naming
from ..errors import InputError, io_error
from .oiio import RowsOut, image_size, openimageio, read_region


def channel(ptype: int, field: str | None = None) -> str:
    """The maps file's channel of particle type ``ptype``: its mass map (``field`` None), or the
    mass-weighted mean of ``field``."""
    return f"PartType{ptype}.{'mass' if field is None else field}"


def channel_names(scene) -> list[str]:
    """The channels of a scene's maps, in file order: each sph species' mass, then its means."""
    names = []
    for ptype, fields in scene.raster_quantities().items():
        names += [channel(ptype)] + [channel(ptype, f) for f in fields]
    return names


def channels_of(quantities: dict, maps: dict) -> dict:
    """``pipeline.raster.maps``' ptype -> (mass, {field: mean}) as the file's channel -> plane,
    in file order (types ascending, each mass then its fields in ``quantities``' order)."""
    out = {}
    for ptype, names in sorted(quantities.items()):
        mass, means = maps[ptype]
        out[channel(ptype)] = mass
        for name in names:
            out[channel(ptype, name)] = means[name]
    return out


def split_channels(scene, maps: dict):
    """{channel: map} -> (mass by ptype, means by ptype)."""
    quantities = scene.raster_quantities()
    mass = {p: maps[channel(p)] for p in quantities}
    means = {p: {f: maps[channel(p, f)] for f in fields} for p, fields in quantities.items()}
    return mass, means


# Maps are uncompressed scanline EXR by default: decoding ZIP, or 64² tiles, cost more than
# shading the pixels (docs/stages.md, raster; bench/results/scene_bench.json).
MAPS_COMPRESSION = "none"


class MapWriter(RowsOut):
    """Named float planes of one (ny, nx) image written band by band, top to bottom, as one
    float32 EXR/TIFF (``write_maps``' format): ``write_rows(j0, {name: (rows, nx)})``. Scanline
    by default; ``tile`` > 0 writes tiles of that size (then bands are whole tile rows, the last
    one may end at the image's bottom). Only the band is in memory; the file appears
    (atomically) at ``close()``."""

    def __init__(self, path, names, shape, attributes: dict | None = None, tile: int = 0,
                 compression: str | None = None):
        oiio = openimageio()
        self.path, self.names, self.tile = Path(path), list(names), tile
        self.height, self.width = shape
        self.rows = 0
        if not self.names:
            raise InputError("no channels to write", where=str(path))
        spec = oiio.ImageSpec(self.width, self.height, len(self.names), oiio.FLOAT)
        spec.channelnames = tuple(self.names)
        if tile:
            spec.tile_width = spec.tile_height = tile
        spec.attribute("compression", compression or MAPS_COMPRESSION)
        for key, value in (attributes or {}).items():
            spec.attribute(str(key), str(value))
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        self._out = oiio.ImageOutput.create(str(self._tmp))
        if self._out is None or not self._out.open(str(self._tmp), spec):
            self._ctx.__exit__(OSError, OSError(), None)
            raise io_error(path, f"cannot write: {oiio.geterror()}")

    def band_rows(self, bytes_per_row: float, budget: int = 64 << 20) -> int:
        """Rows per band near ``budget`` bytes (a multiple of the tile size)."""
        t = self.tile or 1
        return max(t, int(budget // max(1.0, bytes_per_row)) // t * t)

    def write_rows(self, j0: int, channels: dict) -> None:

        n = len(channels[self.names[0]])
        if j0 != self.rows or (self.tile and j0 + n != self.height and n % self.tile):
            raise InputError(f"band [{j0}, {j0 + n}) out of order or not whole tile rows",
                             where=str(self.path))
        data = np.empty((n, self.width, len(self.names)), dtype=np.float32)
        for k, name in enumerate(self.names):
            plane = channels[name]
            if np.shape(plane) != (n, self.width):
                raise InputError(f"channel shape {np.shape(plane)} differs from {(n, self.width)}",
                                 where=f"{self.path}: channel {name}")
            data[:, :, k] = plane
        ok = (self._out.write_tiles(0, self.width, j0, j0 + n, 0, 1, data) if self.tile else
              self._out.write_scanlines(j0, j0 + n, 0, data))
        if not ok:
            raise io_error(self.path, f"write failed: {self._out.geterror()}")
        self.rows += n


def write_maps(path, channels: dict, attributes: dict | None = None, tile: int = 0,
               compression: str | None = None) -> None:
    """Write named float planes (all the same shape) as one float32 image (``MapWriter``;
    uncompressed scanline EXR by default; ``tile``, ``compression`` e.g. 64, ``zip``)."""
    names = list(channels)
    if not names:
        raise InputError("no channels to write", where=str(path))
    shape = np.shape(channels[names[0]])
    for name in names:
        if np.shape(channels[name]) != shape or len(shape) != 2:
            raise InputError(f"channel shape {np.shape(channels[name])} differs from {shape}",
                             where=f"{path}: channel {name}")
    out = MapWriter(path, names, shape, attributes, tile, compression)
    try:
        rows = out.band_rows(shape[1] * 4 * len(names))
        for j0 in range(0, shape[0], rows):
            out.write_rows(j0, {n: np.asarray(channels[n])[j0:j0 + rows] for n in names})
    except BaseException:
        out.abort()
        raise
    out.close()


def read_maps(path, names=None, rows: tuple[int, int] | None = None):
    """Read float planes by channel name -> (dict name -> (ny, nx) float32 array, attributes).

    ``rows=(j0, j1)`` reads only those scanlines (a stripe), without reading the rest.
    """
    oiio = openimageio()
    spec, pixels = read_region(path, rows, oiio.FLOAT)
    have = list(spec.channelnames)
    want = have if names is None else list(names)
    for name in want:
        if name not in have:
            raise InputError(f"no channel {name!r}; channels are {have}", where=str(path))
    attrs = {p.name: p.value for p in spec.extra_attribs}
    return {name: np.ascontiguousarray(pixels[:, :, have.index(name)]) for name in want}, attrs


class MapReader:
    """Float maps read stripe by stripe from one open file (``write_maps``' tiled EXR/TIFF, or
    a scanline file): ``.stripes(names, height)`` yields (j0, j1, {name: (rows, nx) float32}).
    Stripes are multiples of the tile height, so every tile is decoded once."""

    def __init__(self, path):
        oiio = openimageio()
        self.path = str(path)
        self._in = oiio.ImageInput.open(self.path)
        if self._in is None:
            raise InputError(f"cannot open: {oiio.geterror()}", where=self.path)
        spec = self._in.spec()
        self.spec, self.height, self.width = spec, spec.height, spec.width
        self.channels = list(spec.channelnames)
        self.attributes = {p.name: p.value for p in spec.extra_attribs}
        self.tile = spec.tile_height or 0

    def stripe_rows(self, bytes_per_row: float, budget: int = 64 << 20) -> int:
        rows = max(1, int(budget // max(1.0, bytes_per_row)))
        if self.tile:
            rows = max(self.tile, rows // self.tile * self.tile)
        return rows

    def read(self, j0: int, j1: int, names) -> dict:
        oiio = openimageio()
        for name in names:
            if name not in self.channels:
                raise InputError(f"no channel {name!r}; channels are {self.channels}",
                                 where=self.path)
        idx = [self.channels.index(n) for n in names]
        c0, c1 = min(idx), max(idx) + 1
        s = self.spec
        if self.tile:
            px = self._in.read_tiles(0, 0, s.x, s.x + s.width, s.y + j0, s.y + j1, s.z,
                                     s.z + max(1, s.depth), c0, c1, oiio.FLOAT)
        else:
            px = self._in.read_scanlines(0, 0, s.y + j0, s.y + j1, 0, c0, c1, oiio.FLOAT)
        if px is None:
            raise InputError(f"read failed at rows [{j0}, {j1}): {self._in.geterror()}",
                             where=self.path)
        px = np.asarray(px).reshape(j1 - j0, self.width, c1 - c0)
        return {n: np.ascontiguousarray(px[:, :, i - c0]) for n, i in zip(names, idx)}

    def stripes(self, names, rows: int):
        for j0 in range(0, self.height, rows):
            j1 = min(self.height, j0 + rows)
            yield j0, j1, self.read(j0, j1, names)

    def close(self) -> None:
        self._in.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def attribute(attrs: dict, key: str, path):
    """A list-valued attribute of a maps file (stored as JSON or Python text)."""
    import ast
    if key not in attrs:
        raise InputError(f"no attribute {key!r} (have {sorted(attrs)})", where=str(path))
    value = attrs[key]
    if not isinstance(value, str):
        return value
    try:
        return json.loads(value)
    except json.JSONDecodeError:
        try:
            return ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise InputError(f"attribute {key!r} is not a list", where=str(path),
                             value=value) from None


def geometry(attrs: dict, shape, path) -> dict:
    ny, nx = shape
    extent = [float(e) for e in attribute(attrs, "extent", path)]
    sides = [float(s) for s in attribute(attrs, "sides", path)]
    return {"extent": extent, "sides": sides, "shape": (ny, nx), "attributes": attrs,
            "pixel_area": (extent[1] - extent[0]) / nx * (extent[3] - extent[2]) / ny,
            "depth": sides[2]}


def read_raster_maps(path, scene, rows=None):
    """Read a raster stage's maps for a scene -> (mass_by_ptype, means_by_ptype, geometry).

    geometry: ``{"extent", "sides", "shape", "pixel_area", "depth", "attributes"}``."""
    maps, attrs = read_maps(path, channel_names(scene), rows=rows)
    ny, nx, _ = image_size(path)
    mass, means = split_channels(scene, maps)
    return mass, means, geometry(attrs, (ny, nx), path)


class RasterMaps:
    """A raster stage's maps file, read stripe by stripe (``MapReader``):
    ``.geometry`` as ``read_raster_maps`` gives it, ``.stripes(channels_per_row)`` yields
    (j0, j1, mass_by_ptype, means_by_ptype) for consecutive stripes of about 64 MB."""

    def __init__(self, path, scene):
        self.path, self.scene = str(path), scene
        self.reader = MapReader(path)
        self.names = channel_names(scene)
        self.geometry = geometry(self.reader.attributes, (self.reader.height, self.reader.width),
                                  path)

    def stripes(self, layers=None):
        """Stripes of the channels the given sph layers use (default: all of the scene's)."""
        names = self.names
        quantities = self.scene.raster_quantities()
        if layers is not None:
            want = set()
            for layer in layers:
                want.add(channel(layer.species))
                if layer.field in quantities.get(layer.species, ()):   # a mean (not density)
                    want.add(channel(layer.species, layer.field))
            names = [n for n in names if n in want]
        rows = self.reader.stripe_rows(self.reader.width * (4 + 8) * max(1, len(names)))
        for j0, j1, maps in self.reader.stripes(names, rows):
            mass = {p: maps.get(channel(p)) for p in quantities}
            means = {p: {f: maps[channel(p, f)] for f in fields
                         if channel(p, f) in maps} for p, fields in quantities.items()}
            yield j0, j1, mass, means

    def close(self) -> None:
        self.reader.close()
