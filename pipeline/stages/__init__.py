"""The commands: one module per stage or tool, each defining::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int | None: ...

and listed in ``COMMANDS`` below (its module imported only when its command runs). A command
reads its inputs, calls the library modules of ``pipeline/`` (array and file functions, which
know nothing of the command line) and writes its outputs atomically (pipeline/atomic.py).
``run_command(argv)`` runs one; an ``InputError`` is printed as one line
``error: <where>: <message>`` with exit status 2, an ``OSError`` (a full disk, a read-only
folder, ...) as ``error: <file>: <cause>`` (``errors.os_error_line``), also exit status 2. ``pipeline`` (pipeline/cli.py) is the process
around it.
"""
from __future__ import annotations

import sys

# command -> (module, one-line help). Order is the data flow.
COMMANDS = {
    "synth":       ("pipeline.stages.synth",       "write a seeded synthetic LCDM-like snapshot sequence"),
    "inspect":     ("pipeline.stages.inspect",     "print a snapshot's header and blocks"),
    "interpolate": ("pipeline.stages.interpolate", "a snapshot between two others, particles moved along their orbits"),
    "remap":       ("pipeline.stages.remap",       "remap a snapshot's particles into the cuboid (stage)"),
    "raster":      ("pipeline.stages.raster",      "rasterise remapped particles into float maps (stage)"),
    "limits":      ("pipeline.stages.limits",      "normalisation limits from reference raster maps"),
    "colormap":    ("pipeline.stages.colormap",    "colour-map raster maps into RGBA layers (stage)"),
    "composite":   ("pipeline.stages.composite",   "stack layers and points into a frame (stage)"),
    "render":      ("pipeline.stages.render",      "render one snapshot with one scene into one image"),
    "pyramid":     ("pipeline.stages.pyramid",     "cut a frame into a Deep Zoom tile pyramid (stage)"),
    "video":       ("pipeline.stages.video",       "encode per-tile Time Machine videos (stage)"),
    "timemachine": ("pipeline.stages.timemachine", "assemble a Time Machine (tm.json, r.json, viewer)"),
    "verify":      ("pipeline.stages.verify",      "check every tile, frame and video of an output folder (decoded) against its manifests"),
    "serve":       ("pipeline.stages.serve",       "serve an output folder on localhost"),
    "huge":        ("pipeline.stages.huge",        "MPI striped rendering of frames larger than one node"),
}

DESCRIPTION = "The ``pipeline`` command (also ``python -m pipeline``): one subcommand per stage or tool."


def command_module(command: str):
    """The module of a command of ``COMMANDS`` (imported now)."""
    import importlib
    return importlib.import_module(COMMANDS[command][0])


def run_command(argv: list[str]) -> int:
    """Parse ``argv`` (``[COMMAND, ARG...]``) and run the command; its exit status."""
    import argparse

    from ..errors import InputError, os_error_line

    parser = argparse.ArgumentParser(prog="pipeline", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints help or the "invalid choice" error
        parser.print_help()
        return 2
    command = argv[0]
    module = command_module(command)
    cmd_parser = argparse.ArgumentParser(prog=f"pipeline {command}", description=COMMANDS[command][1])
    module.add_arguments(cmd_parser)
    args = cmd_parser.parse_args(argv[1:])
    try:
        return int(module.run(args) or 0)
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:            # a full disk, a read-only or foreign folder: one line too
        print(f"error: {os_error_line(err)}", file=sys.stderr)
        return 2
