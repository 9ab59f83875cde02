"""Command-line options more than one command shares: what one frame is made of (``render``,
``huge``) and the region they give (``--center``/``--size``/``--radius``)."""
from __future__ import annotations


def add_frame_arguments(parser, example_shape: str = "1080x1920") -> None:
    """What a frame is made of: snapshot, scene, shape, remap and accuracy (render and huge)."""
    parser.add_argument("snapshot", help="snapshot file, or the prefix of a multi-file snapshot")
    parser.add_argument("--scene", required=True, help="scene file or name (config/scenes/)")
    parser.add_argument("--shape", required=True, help=f"image size NYxNX, e.g. {example_shape}")
    parser.add_argument("--matrix", default=None,
                        help='remap matrix "a,b,c;d,e,f;g,h,i" (default: identity, the whole box)')
    parser.add_argument("--box", type=float, default=None,
                        help="periodic box side (default: the header's BoxSize)")
    parser.add_argument("--accuracy", default="default", help="raster accuracy (docs/accuracy.md)")
    parser.add_argument("--center", default=None, metavar="X,Y,Z|auto",
                        help="a region's centre in the snapshot's coordinates, or auto: the potential "
                             "minimum, else shrinking spheres (docs/remap.md, Regions)")
    parser.add_argument("--size", default=None, metavar="LX,LY,LZ",
                        help="the region's sides along the frame's axes (one length: a cube)")
    parser.add_argument("--radius", default=None, metavar="R",
                        help="instead of --size: a cube of side 2R")
    parser.add_argument("--kernel", default=None,
                        help="SPH kernel (pipeline.kernel.NAMES; default: the snapshot's, else cubic)")
    add_format1_argument(parser)


def add_format1_argument(parser) -> None:
    """``--format1-blocks``: the block order of GADGET format-1 files (they name no blocks)."""
    parser.add_argument("--format1-blocks", default=None, metavar="POS,VEL,ID,...",
                        help="block order of GADGET format-1 files, comma separated, every block taken as "
                             "positional (default: GADGET-2's POS,VEL,ID,MASS,U,RHO,HSML, then NE,NH,SFR,"
                             "AGE,Z,BHMA only where their values fit; docs/formats.md)")


def format1_blocks_of(args):
    """The ``--format1-blocks`` list (``pipeline.snapshot.open``'s ``format1_blocks``), or None."""
    from ..snapshot.blocks import parse_order
    return parse_order(getattr(args, "format1_blocks", None), where="--format1-blocks")


def region_of(args):
    """The ``pipeline.view.Region`` of the command line's --center/--size/--radius, or None."""
    from ..view import Region
    return Region.from_cli(getattr(args, "center", None), getattr(args, "size", None),
                           getattr(args, "radius", None))

