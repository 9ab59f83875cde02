"""``pipeline pyramid {snap}.png --out {snap}.dzi``: the pyramid stage, a frame cut into a Deep
Zoom tile pyramid read in stripes (``pipeline.pyramid.build``)."""
from __future__ import annotations

from ..pyramid import FORMATS, build


def add_arguments(parser) -> None:
    parser.add_argument("frame", help="the frame (PNG/TIFF, 8 or 16 bit), e.g. {snap}.png")
    parser.add_argument("--out", required=True, help="the descriptor NAME.dzi (tiles go to NAME_files/)")
    parser.add_argument("--tile-size", type=int, default=254)
    parser.add_argument("--overlap", type=int, default=1)
    parser.add_argument("--format", choices=FORMATS, default="png")
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality")
    parser.add_argument("--stripe", type=int, default=256, help="rows read from the frame at a "
                        "time (small enough for the allocator to reuse their memory)")
    parser.add_argument("--threads", type=int, default=None, help="tile encoding threads")


def run(args) -> int:
    from .._core import passive_openmp
    passive_openmp()
    dz = build(args.frame, args.out, args.tile_size, args.overlap, args.format, args.quality,
               args.stripe, args.threads)
    print(f"{args.out}: {dz.width}x{dz.height}, {dz.max_level + 1} levels, {dz.tiles_written} tiles")
    return 0

