"""One snapshot, one scene, one image in memory — remap → raster → colormap → composite in one
process, no intermediate files (a user tries a scene without the workflow): ``render`` and
``reference_limits``. The ``pipeline render`` command is pipeline/stages/render.py.

Only what the scene needs is read (``Scene.needs()``); the scene is checked against the
snapshot before any heavy work (``Scene.check``).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .frame import (check_pixels, colour_rows, open_frame, raster_maps, raster_pixels,
                    read_particles, split_maps)


def _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress, box=None,
          region=None, kernel=None, format1_blocks=None):
    """Everything up to the raster maps: (particles, maps, frame)."""
    fr = open_frame(snapshot_path, scene, shape, matrix, box, region=region, kernel=kernel,
                    format1_blocks=format1_blocks)
    scene = fr.scene                      # without the optional layers this snapshot cannot show
    check_pixels(fr, shape)
    L1, L2, L3 = fr.sides
    ny, nx = shape
    if abs((L1 / nx) / (L2 / ny) - 1) > 0.01:
        print(f"note: pixels are not square: the frame's image plane is {L1:.6g} x {L2:.6g} "
              f"(aspect {L1 / L2:.4g}), the image {nx}x{ny} (aspect {nx / ny:.4g})", file=sys.stderr)
    progress(f"opened {snapshot_path}; {fr.view}")
    particles = read_particles(fr.snap, scene, fr.view, fr.empty, threads=threads,
                               progress=progress)
    # rate and ETA within the raster, band by band, where the caller keeps a meter
    # (pipeline/stages/render.py's Progress.meter: a pipeline.progress.Progress)
    make = getattr(progress, "meter", None)
    meter = make("raster", raster_pixels(scene, shape), "px") if make else None
    maps = raster_maps(scene, particles, shape, fr.extent, accuracy, threads, progress=progress,
                       view=fr.view, kernel=fr.kernel, meter=meter)
    if meter is not None:
        meter.done()
    return particles, maps, fr


def reference_limits(snapshot_path, scene, shape, matrix=None, accuracy="default", threads=None,
                     progress=None, box=None, region=None, kernel=None, format1_blocks=None) -> dict:
    """Layer name -> limits of every sph layer on this (reference) snapshot, by each layer's rule:
    what ``pipeline raster`` + ``pipeline limits`` give, in memory."""
    from .limits import compute_limits
    progress = progress or (lambda message: None)
    _, maps, fr = _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress, box,
                        region, kernel, format1_blocks)
    scene = fr.scene
    mass, means = split_maps(maps)
    geometry = fr.geometry
    return {layer.name: compute_limits(layer, mass[layer.species], means[layer.species],
                                       geometry["pixel_area"], geometry["depth"])
            for layer in scene.sph_layers}


def render(snapshot_path, scene, shape, matrix=None, accuracy="default", limits=None,
           threads=None, progress=None, box=None, region=None, kernel=None,
           format1_blocks=None) -> np.ndarray:
    """The frame (ny, nx, 3) float32 in [0, 1] of one snapshot with one scene.

    ``scene``: a ``Scene``, a scene file or a scene name (config/scenes/);
    ``matrix``: the remap matrix (text or 3×3; default identity: the whole box, projected along z);
    ``limits``: a limits file's dict for layers whose limits come from a reference snapshot;
    ``box``: the periodic box side where the header's BoxSize is 0 or wrong; ``region``: a
    ``pipeline.view.Region`` (docs/remap.md, Regions) or None (the whole cuboid); ``kernel``: the
    SPH kernel (default: the snapshot's own, pipeline.kernel.of_snapshot); ``format1_blocks``: the
    block order of a GADGET format-1 file (``pipeline.snapshot.open``). ``image`` (also
    ``pipeline.render(...)``) gives the maps with it."""
    return _render(snapshot_path, scene, shape, matrix, accuracy, limits, threads, progress, box,
                   region, kernel, format1_blocks)[0]


def _scene(scene):
    from .scene import Scene, load
    return scene if isinstance(scene, Scene) else load(scene)


def _render(snapshot_path, scene, shape, matrix=None, accuracy="default", limits=None,
            threads=None, progress=None, box=None, region=None, kernel=None, format1_blocks=None):
    """(rgb, maps, frame, limits) of ``render``."""
    from .limits import frame_limits

    progress = progress or (lambda message: None)
    particles, maps, fr = _maps(snapshot_path, _scene(scene), shape, matrix, accuracy, threads,
                                progress, box, region, kernel, format1_blocks)
    scene = fr.scene
    _refuse_empty(fr, particles, maps)
    mass, means = split_maps(maps)
    lims = frame_limits(scene, mass, means, fr.geometry, limits, where="--limits")
    del mass, means
    rgb = colour_rows(scene, maps, lims, fr.geometry, particles, fr.extent, shape,
                      threads=threads)
    if scene.sph_layers:
        progress(f"colour-mapped {len(scene.sph_layers)} layer(s): "
                 f"{', '.join(layer.name for layer in scene.sph_layers)}")
    progress(f"composited {len(scene.layers)} layer(s)")
    return rgb, maps, fr, lims


def _refuse_empty(fr, particles, maps) -> None:
    """A frame with nothing in view (no mass on any sph layer's map, no point inside) is an
    error, not an all-black image: most often a region placed where the particles are not."""
    if any(np.any(m > 0) for m, _ in maps.values()):
        return
    if any(len(f.get("Coordinates", ())) for p, f in particles.items() if p not in maps):
        return
    region = fr.view.region
    raise InputError("no particles in view: the frame would be black"
                     + (f" (region centre {list(region.center) if region.center else 'the box centre'}, "
                        f"sides {[round(b - a, 6) for a, b in fr.view.frame_box]})" if region else ""),
                     where="--center/--size/--radius" if region else str(fr.snap.files[0]))


@dataclass
class Rendered:
    """``pipeline.render(...)``'s result: ``rgb`` (ny, nx, 3) float32 in [0, 1]; ``maps``: layer
    name -> ``pipeline.project.Projection`` of every sph layer (what it shows, with units:
    density in Msun/kpc³ or the field's mass-weighted mean); ``limits``: layer name -> the
    limits its colour map used; ``view`` and ``extent`` (physical kpc) as a Projection's.
    ``rgb, maps = pipeline.render(...)`` unpacks the first two."""
    rgb: np.ndarray
    maps: dict
    limits: dict
    view: object
    extent: object

    def __iter__(self):
        return iter((self.rgb, self.maps))


def image(snapshot, scene="massiveblack", shape=(1080, 1920), matrix=None, region=None,
          accuracy="default", limits=None, threads=None, box=None, kernel=None, center=None,
          size=None, radius=None, progress: bool = False) -> Rendered:
    """One snapshot (a path or an opened Snapshot), one scene (a name of config/scenes/, a
    file or a ``Scene``), one image and its maps: ``pipeline.render(...)``. ``shape``: (ny, nx)
    or "NYxNX"; ``region`` / ``center``, ``size``, ``radius``: as ``pipeline.project``'s
    (``center="auto"`` finds the densest place); the rest as ``render``'s."""
    import unyt

    from .project import Projection, _region, _shape, field_unit, physical_units, snapshot_extent
    from .scene import DENSITY
    from .snapshot import open as open_snapshot

    shape = _shape(shape)
    scene = _scene(scene)
    say = (lambda message: print(f"render: {message}", file=sys.stderr, flush=True)) \
        if progress else None
    snap = snapshot if hasattr(snapshot, "read") else open_snapshot(snapshot, box=box)
    reg = _region(region, center, size, radius, snap, 0, say)
    rgb, maps, fr, lims = _render(snap, scene, shape, matrix, accuracy, limits, threads, say,
                                  box, reg, kernel)
    length, _ = physical_units(snap, 0)
    kpc = float(length.value)
    extent = unyt.unyt_array(snapshot_extent(fr.view) * kpc, "kpc")
    out = {}
    for layer in fr.scene.sph_layers:
        mass_map, means = maps[layer.species]
        _, mass_unit = physical_units(snap, layer.species) if layer.species not in fr.empty \
            else (None, unyt.unyt_quantity(1.0, "Msun"))
        mass = unyt.unyt_array(mass_map * float(mass_unit.value), "Msun")
        if layer.field == DENSITY:
            value = mass / unyt.unyt_quantity(fr.dx * fr.dy * fr.view.depth * kpc ** 3, "kpc**3")
        else:
            factor, unit = field_unit(snap, layer.species, layer.field)
            value = unyt.unyt_array(means[layer.field] * factor, unit)
        out[layer.name] = Projection(map=value, extent=extent, view=fr.view, field=layer.field,
                                     species=layer.species, mass=mass)
    return Rendered(rgb=rgb, maps=out, limits=lims, view=fr.view, extent=extent)


class _CallableModule(type(sys)):
    """``pipeline.render(...)`` calls ``image(...)``; ``pipeline.render.render`` (the stages'
    function, RGB only) is unchanged."""

    def __call__(self, *args, **kwargs):
        return image(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
