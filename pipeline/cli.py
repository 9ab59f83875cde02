"""The ``pipeline`` command (also ``python -m pipeline``): one subcommand per stage or tool.

Each subcommand lives in its own module, which defines::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int | None: ...

and is listed in ``COMMANDS`` below (module imported only when its command runs). An
``InputError`` is printed as one line ``error: <where>: <message>`` with exit status 2.
"""
from __future__ import annotations

import os
import sys

# argparse, importlib and the stage modules only once this process runs a command itself (not
# when it hands the command to the job server: pipeline/jobserver.py).

# command -> (module, one-line help). Order is the data flow.
COMMANDS = {
    "synth":       ("pipeline.synthetic",   "write a seeded synthetic LCDM-like snapshot sequence"),
    "inspect":     ("pipeline.snapshot",    "print a snapshot's header and blocks"),
    "interpolate": ("pipeline.stages.interpolate", "a snapshot between two others, particles moved along their orbits"),
    "remap":       ("pipeline.remap",       "remap a snapshot's particles into the cuboid (stage)"),
    "raster":      ("pipeline.raster",      "rasterise remapped particles into float maps (stage)"),
    "limits":      ("pipeline.colormap",    "normalisation limits from reference raster maps"),
    "colormap":    ("pipeline.colormap",    "colour-map raster maps into RGBA layers (stage)"),
    "composite":   ("pipeline.composite",   "stack layers and points into a frame (stage)"),
    "render":      ("pipeline.render",      "render one snapshot with one scene into one image"),
    "pyramid":     ("pipeline.pyramid",     "cut a frame into a Deep Zoom tile pyramid (stage)"),
    "video":       ("pipeline.video",       "encode per-tile Time Machine videos (stage)"),
    "timemachine": ("pipeline.timemachine", "assemble a Time Machine (tm.json, r.json, viewer)"),
    "serve":       ("pipeline.serve",       "serve an output folder on localhost"),
    "huge":        ("pipeline.huge",        "MPI striped rendering of frames larger than one node"),
}


def _module_for(command: str):
    import importlib

    module = importlib.import_module(COMMANDS[command][0])
    # A module serving several commands names them add_arguments_<cmd> / run_<cmd>.
    add = getattr(module, f"add_arguments_{command}", None) or module.add_arguments
    run = getattr(module, f"run_{command}", None) or module.run
    return add, run


PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel to SIGTERM this process when its parent dies (Linux PR_SET_PDEATHSIG).

    A workflow job is ``bash -c '... pipeline STAGE ...'`` under Snakemake (or under a Slurm job
    step); if that wrapper is killed, Snakemake records the job as failed, and the stage must not
    go on to write its output afterwards (docs/reliability.md, "Workflow"). Outputs are written
    atomically (pipeline/atomic.py), so a stage killed here leaves no output that looks done.
    A no-op where prctl does not exist."""
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return
    parent = os.getppid()
    if prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        return
    if os.getppid() != parent:             # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


def main(argv: list[str] | None = None) -> int:
    if argv is None:                       # the command itself (not a call from Python code)
        die_with_parent()
        if os.environ.get("GAEPSI_JOBSERVER"):
            # a local workflow job: run in the warm job server if one answers (pipeline/jobserver.py)
            from .jobserver import forward
            status = forward(sys.argv[1:])
            if status is not None:
                return status
    import argparse

    from .errors import InputError

    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="pipeline", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints help or the "invalid choice" error
        parser.print_help()
        return 2
    command = argv[0]
    add, run = _module_for(command)
    cmd_parser = argparse.ArgumentParser(prog=f"pipeline {command}", description=COMMANDS[command][1])
    add(cmd_parser)
    args = cmd_parser.parse_args(argv[1:])
    try:
        return int(run(args) or 0)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
