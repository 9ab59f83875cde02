"""The driver of ``pipeline huge`` (the package's docstring says what each stage does; the
command line is pipeline/stages/huge.py): the set-up every rank does, the stages in order, and the collective error check
that ends each stage (``Stages``).

``Stages`` times each stage per rank and ends every stage with a *collective check*: all ranks
allgather ``(ok, message)``, and if any rank failed, every rank raises that rank's error. A stage
therefore holds only rank-local work; collectives run between stages, when every rank is known to
be healthy, so a failing rank can never leave the others waiting in a collective.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError


class RankFailed(InputError):
    """Raised on every rank when some rank failed a stage; carries that rank's message."""

    def __init__(self, stage: str, rank: int, message: str, origin: bool):
        self.stage, self.rank, self.origin = stage, rank, origin
        super().__init__(message, where=f"rank {rank}, stage {stage}")


class Stages:
    """Per-rank stage timer with a collective error check at the end of each stage.

    ``with stages("read"): ...`` runs rank-local work; on leaving, all ranks exchange whether it
    succeeded. Any rank's exception (an ``InputError`` or any other) becomes a ``RankFailed`` on
    every rank, naming the first failing rank and its message, so all ranks stop together.
    Seconds accumulate per stage name (a stage may be entered many times, e.g. per chunk).
    """

    def __init__(self, comm):
        self.comm = comm
        self.seconds: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str, check: bool = True):
        t0, c0 = time.perf_counter(), time.process_time()
        message = None
        try:
            yield
        except Exception as err:  # noqa: BLE001 -- every failure must reach the other ranks
            message = str(err) if isinstance(err, InputError) else \
                f"{type(err).__name__}: {err}\n{traceback.format_exc()}"
        finally:
            self.add(name, time.perf_counter() - t0, time.process_time() - c0)
        if check:
            self.check(name, message)
        elif message is not None:
            raise RuntimeError(message)

    def check(self, name: str, message: str | None) -> None:
        """Collective: raise ``RankFailed`` on every rank if any rank's ``message`` is not None."""
        messages = self.comm.allgather(message)
        for rank, msg in enumerate(messages):
            if msg is not None:
                raise RankFailed(name, rank, msg, origin=rank == self.comm.rank)

    def add(self, name: str, seconds: float, cpu: float = 0.0) -> None:
        """Charge ``seconds`` of wall time and ``cpu`` CPU seconds (this process) to a stage."""
        self.seconds[name] = self.seconds.get(name, 0.0) + seconds
        self.cpu[name] = self.cpu.get(name, 0.0) + cpu


class Scratch:
    """The temporary tile folder every rank writes into; removed (by rank 0) on failure."""

    def __init__(self):
        self.path = None

    def make(self, comm, stages, out) -> Path:
        """Collective: rank 0 makes the folder beside ``out``'s ``NAME_files``, all get it."""
        from .coarse import make_tiles_dir
        with stages("setup"):
            made = make_tiles_dir(out) if comm.rank == 0 else None
        self.path = Path(comm.bcast(made))
        return self.path

    def remove(self) -> None:
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)


class Log:
    """Rank 0's progress lines on stderr, with the seconds since the start."""

    def __init__(self, rank: int, quiet: bool):
        self.rank, self.quiet, self.t0 = rank, quiet, time.perf_counter()

    def __call__(self, message: str) -> None:
        if self.rank == 0 and not self.quiet:
            print(f"huge: {message} ({self.elapsed():.1f} s)", file=sys.stderr, flush=True)

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


@dataclass(frozen=True)
class Job:
    """What every rank knows after the set-up: the scene, the frame (``pipeline.frame.Frame``),
    the tiles, which limits come from where, what to read of which files and how far each
    species reaches."""
    scene: object
    frame: object
    layout: object
    limit_plan: object
    needs: dict
    reach: dict
    files: list


def _check_arguments(args) -> None:
    if Path(args.out).suffix != ".dzi":
        raise InputError("the output must be a Deep Zoom descriptor NAME.dzi", where="--out",
                         value=args.out)
    if args.frame_out and Path(args.frame_out).suffix.lower() not in (".png", ".tif", ".tiff"):
        raise InputError("the frame must be .png, .tif or .tiff", where="--frame-out",
                         value=args.frame_out)
    for name in ("tile_size", "threads"):
        if getattr(args, name) < 1:
            raise InputError("must be >= 1", where=f"--{name.replace('_', '-')}",
                             value=getattr(args, name))
    if not 0 <= args.overlap < args.tile_size:
        raise InputError("overlap must be in [0, tile size)", where="--overlap", value=args.overlap)


def _layout(args, shape, ranks: int):
    from .stripe import TileLayout, auto_local_levels
    ny = shape[0]
    k = auto_local_levels(ny, args.tile_size, ranks) if args.local_levels is None \
        else args.local_levels
    if not 0 <= k <= 16:
        raise InputError("must be in 0..16", where="--local-levels", value=k)
    layout = TileLayout(args.tile_size, args.overlap, args.format, args.quality, k)
    if k and -(-ny // layout.align) < ranks:
        raise InputError(f"{ny} rows make fewer than {ranks} stripes of {layout.align} rows "
                         "(tile size × 2^local levels); lower --local-levels",
                         where="--local-levels", value=k)
    return layout


def setup(args, rank: int, ranks: int) -> Job:
    """Every rank: check the arguments, load the scene, open the snapshot (``frame.open_frame``)
    and plan the tiles and the limits — all before any heavy work."""
    from ..formats.limits import read_limits
    from ..frame import open_frame
    from ..snapshot.blocks import parse_order
    from ..geometry import parse_shape
    from ..view import Region
    from ..scene import load
    from . import decompose, limits, read
    _check_arguments(args)
    scene = load(args.scene)
    if not scene.layers:
        raise InputError("the scene has no layer", where=str(args.scene))
    shape = parse_shape(args.shape)
    reference = read_limits(args.limits) if args.limits else None
    # the scene's warnings once, from rank 0
    frame = open_frame(args.snapshot, scene, shape, args.matrix, args.box, quiet=rank != 0,
                       region=Region.from_cli(args.center, args.size, args.radius),
                       kernel=args.kernel,
                       format1_blocks=parse_order(getattr(args, "format1_blocks", None), where="--format1-blocks"))
    scene = frame.scene                   # without the optional layers this snapshot cannot show
    layout = _layout(args, shape, ranks)
    limit_plan = limits.plan(scene, reference, shape, str(args.limits), str(args.scene),
                             note=rank == 0)
    needs = {p: n for p, n in scene.needs().items() if p not in frame.empty}
    return Job(scene, frame, layout, limit_plan, needs, decompose.reach(scene, args.accuracy),
               read.my_files(frame.snap, rank, ranks))


def _run(args, comm, scratch: Scratch) -> int:
    from . import coarse, decompose, limits, read, report
    from .stripe import Stripe
    log, stages = Log(comm.rank, args.quiet), Stages(comm)
    with stages("setup"):
        job = setup(args, comm.rank, comm.size)
    fr, layout = job.frame, job.layout
    with stages("read"):
        data = read.read(fr.snap, job.needs, job.files)
    with stages("remap"):
        parts = read.remap(data, fr.snap, job.needs, fr.view, threads=args.threads,
                           sph=set(job.scene.raster_quantities()), kernel=fr.kernel)
    del data
    records = read.unify(comm, parts, job.needs)
    del parts
    total = int(comm.allreduce(sum(len(r) for r in records.values())))
    log(f"{comm.size} rank(s) read and remapped {total} particles")
    with stages("remap"):     # nothing in view: an error (as render's), not a black frame
        if total == 0 and any(fr.snap.counts[p] for p in job.needs):
            region = fr.view.region
            raise InputError("no particles in view: the frame would be black"
                             + (f" (region centre {list(region.center) if region.center else 'the box centre'}, "
                                f"sides {[round(b - a, 6) for a, b in fr.view.frame_box]})" if region else ""),
                             where="--center/--size/--radius" if region else str(fr.snap.files[0]))
    dec = decompose.decompose(comm, stages, records, job.reach, fr, layout.align, layout.halo,
                              args.balance)
    log(f"stripes {dec.stripes} (balance {args.balance}, {layout.local_levels} local level(s))")
    t, c = time.perf_counter(), time.process_time()
    particles = decompose.exchange_records(comm, records, dec)
    stages.add("exchange", time.perf_counter() - t, time.process_time() - c)
    del records
    tiles_dir = scratch.make(comm, stages, args.out)
    stripe = Stripe(job.scene, fr, dec.rows(comm.rank), particles, job.reach, args.accuracy,
                    args.threads, args.chunk_mb, layout)
    lims, cache = limits.global_limits(comm, stages, job.limit_plan, stripe, args.cache_mb)
    log(f"limits {json.dumps(lims)}")
    with stages("render", check=True):
        pyr, own_rows = stripe.render(stages, lims, cache, tiles_dir, layout,
                                      keep_rows=bool(args.frame_out))
    log("stripes rendered")
    coarse_tiles = coarse.coarse_levels(comm, stages, tiles_dir, fr.shape, layout, dec.stripes,
                                        pyr, args.threads)
    _publish(args, comm, stages, tiles_dir, fr.shape, layout, lims, own_rows)
    received = {p: len(r) for p, r in particles.items()}
    tiles = (pyr.tiles_written if pyr else 0) + coarse_tiles
    report.report(comm, args, stages, log.elapsed(), fr.shape, layout, dec, received, tiles,
                  [fr.snap.files[i] for i in job.files])
    return 0


def _publish(args, comm, stages, tiles_dir, shape, layout, lims: dict, own_rows) -> None:
    """Collective: the frame (``--frame-out``, gathered on rank 0), the limits used
    (``--limits-out``) and the pyramid (``coarse.publish``, the descriptor last)."""
    import numpy as np
    from ..atomic import write_text
    from ..formats.image import write_image
    from .coarse import publish
    ny, nx = shape
    frame_parts = comm.gather(np.concatenate(own_rows) if own_rows else None) \
        if args.frame_out else None
    with stages("publish"):
        if comm.rank == 0:
            if args.frame_out:
                full = np.concatenate([p for p in frame_parts if p is not None])
                write_image(args.frame_out, full, bits=8)
            if args.limits_out:
                write_text(args.limits_out, json.dumps(lims, indent=2) + "\n")
            publish(tiles_dir, args.out, nx, ny, layout.tile_size, layout.overlap, layout.format)
