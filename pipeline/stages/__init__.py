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


def join_negative_values(argv: list[str], takes_value) -> list[str]:
    """``--center -3145,4641,-1698`` -> ``--center=-3145,4641,-1698``: argparse takes a value
    that starts with '-' for an option unless it is a plain negative number, so a list of
    numbers (``--matrix -1,0,0;...``, a negative ``--shape``) needs the '='; this adds it for
    the options in ``takes_value`` (those that take a value) when the next word is made of
    numbers only."""
    import re
    numbers = re.compile(r"^-[0-9.][0-9.,;:xXeE+\- ]*$")
    out, i = [], 0
    while i < len(argv):
        word = argv[i]
        if word == "--":
            out.extend(argv[i:])
            break
        if (word in takes_value and i + 1 < len(argv) and numbers.match(argv[i + 1])):
            out.append(f"{word}={argv[i + 1]}")
            i += 2
            continue
        out.append(word)
        i += 1
    return out


class UsageError(Exception):
    """A command line argparse refuses: printed as one line, exit status 2."""


def _parser(prog: str, description: str):
    import argparse

    class Parser(argparse.ArgumentParser):
        def error(self, message):          # one line, no usage dump
            raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")

    return Parser(prog=prog, description=description)


def _one_line_warning(message, category, filename, lineno, line=None):
    """A warning as the command prints it: ``warning: <message>`` (no source line)."""
    return f"warning: {message}\n"


def run_command(argv: list[str]) -> int:
    """Parse ``argv`` (``[COMMAND, ARG...]``) and run the command; its exit status. Every error
    a user can cause is one line on stderr (``error: ...``): bad input (``InputError``), a
    command line argparse refuses, a file the system refuses (``OSError``); a closed stdout
    (``pipeline inspect --json | head``) ends quietly; warnings print without their source."""
    import warnings

    formatwarning, warnings.formatwarning = warnings.formatwarning, _one_line_warning
    try:
        return _run(argv)
    finally:
        warnings.formatwarning = formatwarning


def _run(argv: list[str]) -> int:
    from ..errors import InputError, os_error_line

    parser = _parser("pipeline", DESCRIPTION)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    try:
        if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
            if argv and argv[0] not in ("-h", "--help"):
                import difflib
                near = difflib.get_close_matches(argv[0], list(COMMANDS), n=1)
                hint = f"; did you mean {near[0]!r}?" if near else ""
                raise UsageError(f"pipeline: unknown command {argv[0]!r}{hint} "
                                 f"(commands: {', '.join(COMMANDS)})")
            parser.print_help()
            return 0 if argv else 2
        command = argv[0]
        module = command_module(command)
        cmd_parser = _parser(f"pipeline {command}", COMMANDS[command][1])
        module.add_arguments(cmd_parser)
        takes_value = {s for a in cmd_parser._actions for s in a.option_strings if a.nargs != 0}
        args = cmd_parser.parse_args(join_negative_values(argv[1:], takes_value))
        return int(module.run(args) or 0)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except InputError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader of stdout has gone (``| head``): nothing more to say, and nothing to flush
        import os
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 1
    except MemoryError:
        print("error: out of memory (a smaller --shape, a region or fewer --threads needs less)",
              file=sys.stderr)
        return 1
    except OSError as err:            # a full disk, a read-only or foreign folder: one line too
        print(f"error: {os_error_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
