"""The ``pipeline`` command (also ``python -m pipeline``): one subcommand per stage or tool.

The commands are pipeline/stages/ (``COMMANDS``, ``run_command``); this module is the process
around them: a command started by a workflow job dies with its parent
(``jobserver.die_with_parent``) and with its run (``jobserver.watch_run``: no job outlives its
run) and, in a local run, hands itself to the warm job server (pipeline/jobserver.py); a server
lost after it took the command fails the job with one line, without running it again here. An ``InputError`` is printed as one line ``error: <where>: <message>``
with exit status 2.
"""
from __future__ import annotations

import os
import sys

from .stages import COMMANDS, run_command  # noqa: F401  (cli.COMMANDS: the table of commands)

# argparse, importlib and the stage modules only once this process runs a command itself (not
# when it hands the command to the job server: pipeline/jobserver.py).


def main(argv: list[str] | None = None) -> int:
    if argv is None:                       # the command itself (not a call from Python code)
        from .jobserver import die_with_parent, watch_run
        die_with_parent()
        watch_run(sys.argv[1:])
        if os.environ.get("GAEPSI_JOBSERVER"):
            # a local workflow job: run in the warm job server if one answers (pipeline/jobserver.py)
            from .jobserver import ServerLost, forward
            try:
                status = forward(sys.argv[1:])
            except ServerLost as err:
                print(f"error: pipeline {sys.argv[1] if len(sys.argv) > 1 else ''}: {err}",
                      file=sys.stderr)
                return 1
            if status is not None:
                return status
    return run_command(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
