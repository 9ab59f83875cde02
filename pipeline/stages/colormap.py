"""``pipeline colormap {snap}.maps.exr --scene SCENE [--limits L] --out {snap}.layers``: the
colormap stage.

Limits first (a pass over the maps, only for the layers that compute their own), then each
stripe of the maps shaded (``pipeline.colormap.shade``) into the uint16 straight-alpha RGBA
layers (``pipeline.formats.layers.LayerWriter``): memory is a few stripes, whatever the frame.
"""
from __future__ import annotations

import numpy as np

from ..colormap import shade
from ..limits import split_limits, stream_limits
from ..formats.layers import LAYER_DTYPE, LayerWriter
from ..formats.maps import RasterMaps
from ..formats.limits import read_limits
from ..errors import InputError
from ..progress import Progress


PASSED_ATTRIBUTES = ("extent", "sides", "redshift", "time", "snapshot", "skipped_layers")  # maps -> layers file


def add_arguments(parser) -> None:
    parser.add_argument("maps", help="raster maps of one snapshot ({snap}.maps.exr)")
    parser.add_argument("--scene", required=True, help="scene file or name")
    parser.add_argument("--limits", help="limits file (pipeline limits) for reference layers")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", required=True, help="RGBA layers to write ({snap}.layers)")


def run(args) -> int:
    """Limits (a first pass over the maps, only for layers that compute their own), then each
    stripe of the maps shaded into the uint16 layers: memory is a few stripes, whatever the
    frame's size."""
    from .._core import passive_openmp
    passive_openmp()
    from ..scene import load, skipped_layers
    scene = load(args.scene).without(skipped_layers(args.maps))   # optional layers it lacks
    if not scene.sph_layers:
        raise InputError("the scene has no sph layer to colour-map", where=str(args.scene))
    reference = read_limits(args.limits) if args.limits else None
    maps = RasterMaps(args.maps, scene)
    try:
        geometry = maps.geometry
        limits, own = split_limits(scene, reference, where=str(args.limits))
        limits.update(stream_limits(maps, own))
        limits = {layer.name: limits[layer.name] for layer in scene.sph_layers}
        attrs = {k: v for k, v in geometry["attributes"].items() if k in PASSED_ATTRIBUTES}
        writer = LayerWriter(args.out, [layer.name for layer in scene.sph_layers],
                             geometry["shape"], attrs, limits)
        ny, nx = geometry["shape"]
        progress = Progress(f"colormap {args.out}", ny * nx, "px")
        buf = None      # one stripe of layer colours, reused (fresh pages would be zeroed first)
        try:
            for j0, j1, mass, means in maps.stripes():
                progress.update((j1 - j0) * nx)
                if buf is None or len(buf) < j1 - j0:
                    buf = np.empty((j1 - j0, nx, 4), LAYER_DTYPE)
                for layer in scene.sph_layers:
                    writer.write(layer.name, j0, shade(
                        layer, mass[layer.species], means[layer.species], limits[layer.name],
                        geometry["pixel_area"], geometry["depth"], threads=args.threads,
                        dtype=LAYER_DTYPE, out=buf[:j1 - j0]))
        except BaseException:
            writer.abort()
            raise
        writer.close()
        progress.done()
    finally:
        maps.close()
    return 0

