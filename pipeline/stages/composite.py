"""``pipeline composite {snap}.layers --particles {snap}.particles --scene SCENE --out
{snap}.png``: the composite stage.

Stripe by stripe: the layers' rows (read straight from their files) over black, the point
layers drawn into the same rows (``pipeline.composite.stack``), quantised (8 bits: dithered by
global row) and appended to the frame file (pipeline.formats.image.FrameWriter), so memory is one
stripe whatever the frame.
"""
from __future__ import annotations

import numpy as np

from ..composite import stack
from ..errors import InputError
from ..progress import Progress


def add_arguments(parser) -> None:
    parser.add_argument("layers", help="RGBA layers of one snapshot ({snap}.layers)")
    parser.add_argument("--particles", help="remapped particles ({snap}.particles), for point layers")
    parser.add_argument("--scene", required=True, help="scene file or name")
    parser.add_argument("--bits", type=int, choices=(8, 16), default=8)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", required=True, help="frame to write (.png or .tif)")


STRIPE_BYTES = 64 << 20   # a stripe's float frame plus its layers' rows (bounded memory)


def run(args) -> int:
    """Stripe by stripe: the layers' rows (memory-mapped) over black, the point layers drawn
    into the same rows, quantised (8 bits: dithered) and appended to the frame file."""
    from ..formats.maps import attribute
    from ..formats.layers import read_layers
    from ..formats.particles import read_points
    from ..formats.image import FrameWriter
    from .._core import passive_openmp
    passive_openmp()
    from ..scene import load, skipped_layers
    scene = load(args.scene).without(skipped_layers(args.layers))   # optional layers it lacks
    if not scene.sph_layers:
        raise InputError("the scene has no sph layer; a frame takes its size from one",
                         where=str(args.scene))
    point_layers = [layer for layer in scene.layers if layer.kind != "sph"]
    if point_layers and not args.particles:
        raise InputError(f"layers {[layer.name for layer in point_layers]} draw particles: "
                         "give --particles {snap}.particles", where=str(args.scene))
    particles, _ = read_points(args.particles, scene) if point_layers else ({}, {})
    planes, meta = read_layers(args.layers)
    for layer in scene.sph_layers:
        if layer.name not in planes:
            raise InputError(f"no layer {layer.name!r} (have {sorted(planes)})",
                             where=str(args.layers))
    ny, nx = meta["shape"]
    extent = [float(e) for e in attribute(meta["attributes"], "extent", args.layers)]
    rows = max(1, STRIPE_BYTES // (nx * (12 + 8 * len(scene.sph_layers) + 4)))
    out = FrameWriter(args.out, ny, nx, 3, bits=args.bits, threads=args.threads)
    progress = Progress(f"composite {args.out}", ny * nx, "px")
    # one set of stripe buffers, reused: fresh pages for every stripe would cost their zeroing
    rgb = np.empty((min(rows, ny), nx, 3), np.float32)
    sph_buf = {layer.name: np.empty((min(rows, ny), nx, 4), planes[layer.name].dtype)
               for layer in scene.sph_layers}
    try:
        for j0 in range(0, ny, rows):
            j1 = min(ny, j0 + rows)
            progress.update((j1 - j0) * nx)
            sph = {name: planes[name].read_into(j0, buf[:j1 - j0])
                   for name, buf in sph_buf.items()}
            out.write_rows(stack(scene, sph, particles, extent, (ny, nx), rows=(j0, j1),
                                 threads=args.threads, out=rgb[:j1 - j0]))
    except BaseException:
        out.abort()
        raise
    out.close()
    progress.done()
    return 0

