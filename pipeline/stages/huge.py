"""``pipeline huge SNAPSHOT --scene SCENE --shape NYxNX --out NAME.dzi`` (under mpiexec or srun):
one still rendered by many MPI ranks, each owning a horizontal stripe (pipeline/huge/: the
package's docstring says what each rank does; ``driver`` runs the stages)."""
from __future__ import annotations

import sys
import traceback

from ..huge.driver import RankFailed, Scratch, _run
from .options import add_frame_arguments


def add_arguments(parser) -> None:
    add_frame_arguments(parser, example_shape="60000x100000")
    parser.add_argument("--limits", default=None, help="limits file (pipeline limits) for layers "
                        "with a reference snapshot")
    parser.add_argument("--limits-out", default=None, help="write the limits used (JSON)")
    parser.add_argument("--out", required=True, help="Deep Zoom descriptor NAME.dzi")
    parser.add_argument("--frame-out", default=None, help="also write the whole frame (.png/.tif; "
                        "gathered on rank 0, so only for frames that fit its memory)")
    parser.add_argument("--tile-size", type=int, default=254)
    parser.add_argument("--overlap", type=int, default=1)
    parser.add_argument("--format", choices=("png", "jpg"), default="png")
    parser.add_argument("--quality", type=int, default=90, help="JPEG quality")
    parser.add_argument("--balance", choices=("particles", "equal"), default="particles",
                        help="stripe heights: balanced by particle counts, or equal")
    parser.add_argument("--local-levels", type=int, default=None,
                        help="pyramid levels each rank writes itself (default: from the size)")
    parser.add_argument("--chunk-mb", type=float, default=2048.0,
                        help="memory of one chunk being rendered, per rank: rows x columns, as "
                        "square as the tiles allow, so tall chunks amortise each particle's "
                        "per-window raster set-up whatever the frame's width")
    parser.add_argument("--cache-mb", type=float, default=1024.0,
                        help="keep a rank's raster maps between the limits pass and the render "
                        "when they fit this (else rasterise twice)")
    parser.add_argument("--threads", type=int, default=1, help="threads per rank")
    parser.add_argument("--report", default=None, help="timing report (default NAME.huge.json)")
    parser.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    scratch = Scratch()
    try:
        return _run(args, comm, scratch)
    except RankFailed as err:
        if comm.rank == 0:
            scratch.remove()
            print(f"error: {err}", file=sys.stderr, flush=True)
        return 2
    except BaseException:  # a bug outside a checked stage: never leave the other ranks waiting
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(3)
        raise

