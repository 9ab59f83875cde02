"""``pipeline render SNAPSHOT --scene SCENE --shape NYxNX --out IMAGE``: one snapshot, one scene,
one image, in one process with no intermediate files (``pipeline.render.render``: remap →
raster → colormap → composite in memory). Progress goes to stderr, one line per step.

    pipeline render output/snap_007 --scene massiveblack --shape 1080x1920 \\
        --matrix "3,1,0;2,1,0;0,2,1" --out snap_007.png
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from ..errors import InputError
from ..budget import check_frame_memory
from ..geometry import parse_shape
from ..render import reference_limits, render
from .options import add_frame_arguments, format1_blocks_of, region_of

RENDER_INTERVAL = 2.0    # s between a long step's rate/ETA lines (GAEPSI_PROGRESS overrides)


class Progress:
    """One line per finished step on stderr: what was done and how long it took; within the
    long steps (the raster) a ``meter``: rate and ETA every few seconds (pipeline.progress)."""

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet, self.stream = quiet, stream or sys.stderr
        self.t0 = self.last = time.perf_counter()

    def meter(self, label: str, total: float, unit: str):
        """A ``pipeline.progress.Progress`` for one long step (None when quiet)."""
        if self.quiet:
            return None
        from ..progress import Progress as Meter
        return Meter(f"render: {label}", total, unit, stream=self.stream, announce=True,
                     interval=None if "GAEPSI_PROGRESS" in os.environ else RENDER_INTERVAL)

    def __call__(self, message: str) -> None:
        now = time.perf_counter()
        if not self.quiet:
            print(f"render: {message} ({now - self.last:.2f} s, total {now - self.t0:.2f} s)",
                  file=self.stream, flush=True)
        self.last = now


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
    from ..formats.limits import read_limits
    from ..formats.image import write_image
    from ..scene import load
    if Path(args.out).suffix.lower() not in (".png", ".tif", ".tiff"):
        raise InputError("the output must be .png, .tif or .tiff", where="--out", value=args.out)
    scene = load(args.scene)
    shape = parse_shape(args.shape)
    check_frame_memory(shape, scene)             # before anything is read
    progress = Progress(quiet=args.quiet)
    region = region_of(args)
    blocks = format1_blocks_of(args)
    limits = read_limits(args.limits) if args.limits else None
    if args.limits_from:
        limits = reference_limits(args.limits_from, scene, shape, matrix=args.matrix,
                                  accuracy=args.accuracy, threads=args.threads, progress=progress,
                                  box=args.box, region=region, kernel=args.kernel, format1_blocks=blocks)
        progress(f"took the limits of {args.limits_from}")
    rgb = render(args.snapshot, scene, shape, matrix=args.matrix, accuracy=args.accuracy,
                 limits=limits, threads=args.threads, progress=progress, box=args.box,
                 region=region, kernel=args.kernel, format1_blocks=blocks)
    write_image(args.out, rgb, bits=args.bits)
    progress(f"wrote {args.out} ({shape[1]}x{shape[0]}, {args.bits} bit)")
    return 0

