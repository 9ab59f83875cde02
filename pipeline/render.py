"""``pipeline render``: one snapshot, one scene, one image — remap → raster → colormap →
composite in one process, no intermediate files (a user tries a scene without the workflow).

    pipeline render output/snap_007 --scene massiveblack --shape 1080x1920 \\
        --matrix "3,1,0;2,1,0;0,2,1" --out snap_007.png

Only what the scene needs is read (``Scene.needs()``); the scene is checked against the
snapshot before any heavy work (``Scene.check``). Progress goes to stderr, one line per step.
"""
from __future__ import annotations

import sys
from pathlib import Path
import time

import numpy as np

from .errors import InputError
from .frame import (add_frame_arguments, colour_rows, open_frame, parse_shape, raster_maps,
                    read_particles, region_of, split_maps)


class Progress:
    """One line per finished step on stderr: what was done and how long it took."""

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet, self.stream = quiet, stream or sys.stderr
        self.t0 = self.last = time.perf_counter()

    def __call__(self, message: str) -> None:
        now = time.perf_counter()
        if not self.quiet:
            print(f"render: {message} ({now - self.last:.2f} s, total {now - self.t0:.2f} s)",
                  file=self.stream, flush=True)
        self.last = now


def _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress, box=None,
          region=None, kernel=None):
    """Everything up to the raster maps: (particles, maps, frame)."""
    fr = open_frame(snapshot_path, scene, shape, matrix, box, region=region, kernel=kernel)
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
                     progress=None, box=None, region=None, kernel=None) -> dict:
    """Layer name -> limits of every sph layer on this (reference) snapshot, by each layer's rule:
    what ``pipeline raster`` + ``pipeline limits`` give, in memory."""
    from .colormap import compute_limits
    progress = progress or (lambda message: None)
    _, maps, fr = _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress, box,
                        region, kernel)
    scene = fr.scene
    mass, means = split_maps(maps)
    geometry = fr.geometry
    return {layer.name: compute_limits(layer, mass[layer.species], means[layer.species],
                                       geometry["pixel_area"], geometry["depth"])
            for layer in scene.sph_layers}


def render(snapshot_path, scene, shape, matrix=None, accuracy="default", limits=None,
           threads=None, progress=None, box=None, region=None, kernel=None) -> np.ndarray:
    """The frame (ny, nx, 3) float32 in [0, 1] of one snapshot with one scene.

    ``matrix``: the remap matrix (text or 3×3; default identity: the whole box, projected along z);
    ``limits``: a limits file's dict for layers whose limits come from a reference snapshot;
    ``box``: the periodic box side where the header's BoxSize is 0 or wrong; ``region``: a
    ``pipeline.view.Region`` (docs/remap.md, Regions) or None (the whole cuboid); ``kernel``: the
    SPH kernel (default: the snapshot's own, pipeline.kernel.of_snapshot)."""
    from .colormap import frame_limits

    progress = progress or (lambda message: None)
    particles, maps, fr = _maps(snapshot_path, scene, shape, matrix, accuracy, threads, progress,
                                box, region, kernel)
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


def add_arguments(parser) -> None:
    add_frame_arguments(parser)
    ref = parser.add_mutually_exclusive_group()
    ref.add_argument("--limits", default=None,
                     help="limits file (pipeline limits) for layers with a reference snapshot")
    ref.add_argument("--limits-from", default=None, metavar="SNAPSHOT",
                     help="take those layers' limits from this snapshot (rendered first)")
    parser.add_argument("--bits", type=int, choices=(8, 16), default=8)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--out", required=True, help="image to write (.png, .tif)")


def run(args) -> int:
    from .colormap import read_limits
    from .images import write_image
    from .scene import load
    if Path(args.out).suffix.lower() not in (".png", ".tif", ".tiff"):
        raise InputError("the output must be .png, .tif or .tiff", where="--out", value=args.out)
    scene = load(args.scene)
    shape = parse_shape(args.shape)
    progress = Progress(quiet=args.quiet)
    region = region_of(args)
    limits = read_limits(args.limits) if args.limits else None
    if args.limits_from:
        limits = reference_limits(args.limits_from, scene, shape, matrix=args.matrix,
                                  accuracy=args.accuracy, threads=args.threads, progress=progress,
                                  box=args.box, region=region, kernel=args.kernel)
        progress(f"took the limits of {args.limits_from}")
    rgb = render(args.snapshot, scene, shape, matrix=args.matrix, accuracy=args.accuracy,
                 limits=limits, threads=args.threads, progress=progress, box=args.box,
                 region=region, kernel=args.kernel)
    write_image(args.out, rgb, bits=args.bits)
    progress(f"wrote {args.out} ({shape[1]}x{shape[0]}, {args.bits} bit)")
    return 0
