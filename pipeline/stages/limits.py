"""``pipeline limits MAPS... --scene SCENE --out limits.json``: each sph layer's normalisation
limits, by its own rule (``pipeline.limits.compute_limits``), on reference raster maps read
stripe by stripe; several maps give the envelope (min of minima, max of maxima)."""
from __future__ import annotations

from ..limits import stream_limits
from ..formats.maps import RasterMaps
from ..errors import InputError


def _envelope(all_limits: list[dict]) -> dict:
    """Several snapshots' limits -> one set covering all (min of minima, max of maxima)."""
    out = {}
    for name in dict.fromkeys(n for lim in all_limits for n in lim):  # optional layers may lack
        merged = {}
        for key, pick in (("vmin", min), ("vmax", max), ("mmin", min), ("mmax", max)):
            vals = [lim[name][key] for lim in all_limits
                    if name in lim and lim[name][key] is not None]
            merged[key] = pick(vals) if vals else None
        out[name] = merged
    return out


def add_arguments(parser) -> None:
    parser.add_argument("maps", nargs="+", help="raster maps of the reference snapshot(s) (.exr)")
    parser.add_argument("--scene", required=True, help="scene file or name")
    parser.add_argument("--out", required=True, help="limits file to write (.json)")


def run(args) -> int:
    """Each sph layer's limits, by its own rule, on the reference maps (several maps: the
    envelope, min of minima and max of maxima), read stripe by stripe."""
    from ..formats.limits import write_limits
    from ..scene import load, skipped_layers
    scene = load(args.scene)
    if not scene.sph_layers:
        raise InputError("the scene has no sph layer to take limits of", where=str(args.scene))
    per_file = []
    for path in args.maps:
        served = scene.without(skipped_layers(path))      # optional layers its snapshot lacks
        maps = RasterMaps(path, served)
        try:
            per_file.append(stream_limits(maps, served.sph_layers))
        finally:
            maps.close()
    write_limits(args.out, _envelope(per_file))
    return 0

