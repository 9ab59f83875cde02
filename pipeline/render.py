"""One snapshot, one scene, one image in memory — remap → raster → colormap → composite in one
process, no intermediate files (a user tries a scene without the workflow): ``render`` and
``reference_limits``. The ``pipeline render`` command is pipeline/stages/render.py.

Only what the scene needs is read (``Scene.needs()``); the scene is checked against the
snapshot before any heavy work (``Scene.check``).
"""
from __future__ import annotations

import sys

import numpy as np

from .frame import colour_rows, open_frame, raster_maps, read_particles, split_maps


def _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress, box=None,
          region=None, kernel=None, format1_blocks=None):
    """Everything up to the raster maps: (particles, maps, frame)."""
    fr = open_frame(snapshot_path, scene, shape, matrix, box, region=region, kernel=kernel,
                    format1_blocks=format1_blocks)
    scene = fr.scene                      # without the optional layers this snapshot cannot show
    L1, L2, L3 = fr.sides
    ny, nx = shape
    if abs((L1 / nx) / (L2 / ny) - 1) > 0.01:
        print(f"note: pixels are not square: the frame's image plane is {L1:.6g} x {L2:.6g} "
              f"(aspect {L1 / L2:.4g}), the image {nx}x{ny} (aspect {nx / ny:.4g})", file=sys.stderr)
    progress(f"opened {snapshot_path}; {fr.view}")
    particles = read_particles(fr.snap, scene, fr.view, fr.empty, threads=threads,
                               progress=progress)
    maps = raster_maps(scene, particles, shape, fr.extent, accuracy, threads, progress=progress,
                       view=fr.view, kernel=fr.kernel)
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

    ``matrix``: the remap matrix (text or 3×3; default identity: the whole box, projected along z);
    ``limits``: a limits file's dict for layers whose limits come from a reference snapshot;
    ``box``: the periodic box side where the header's BoxSize is 0 or wrong; ``region``: a
    ``pipeline.view.Region`` (docs/remap.md, Regions) or None (the whole cuboid); ``kernel``: the
    SPH kernel (default: the snapshot's own, pipeline.kernel.of_snapshot); ``format1_blocks``: the
    block order of a GADGET format-1 file (``pipeline.snapshot.open``)."""
    from .limits import frame_limits

    progress = progress or (lambda message: None)
    particles, maps, fr = _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress,
                                box, region, kernel, format1_blocks)
    scene = fr.scene
    mass, means = split_maps(maps)
    lims = frame_limits(scene, mass, means, fr.geometry, limits, where="--limits")
    del mass, means
    rgb = colour_rows(scene, maps, lims, fr.geometry, particles, fr.extent, shape,
                      threads=threads)
    if scene.sph_layers:
        progress(f"colour-mapped {len(scene.sph_layers)} layer(s): "
                 f"{', '.join(layer.name for layer in scene.sph_layers)}")
    progress(f"composited {len(scene.layers)} layer(s)")
    return rgb

