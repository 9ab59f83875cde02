"""``pipeline verify OUT``: check an output folder's final outputs -- every frame's pyramid
(descriptor, each tile against the frame's checksum manifest, each tile decoded), every Time
Machine video row (each video against the row's manifest, decoded by ffmpeg) and every frame
image (decoded) -- and list what is damaged, one line each (pipeline/repair.py). What it lists is
written to ``OUT/verify.json``; the workflow's next run removes those outputs at its start, so
Snakemake makes them again. Exit status 1 when something is damaged, 0 when nothing is."""
from __future__ import annotations

import sys
from pathlib import Path


def add_arguments(parser) -> None:
    parser.add_argument("out", help="the workflow's output folder (config output)")
    parser.add_argument("--quick", action="store_true", help="sizes and descriptors only, as the "
                        "workflow's start checks them: no checksums, no decoding")


def run(args) -> int:
    from .. import repair
    from ..errors import InputError

    out = Path(args.out)
    if not out.is_dir():
        raise InputError("no such output folder", where=str(out))
    counts: dict = {}
    damaged = repair.incomplete_intermediates(out) + repair.damaged_outputs(out, deep=not args.quick,
                                                                            counts=counts)
    for d in damaged:
        print(f"damaged: {d.line()}")
    flags = repair.write_verify(out, damaged, counts)
    checked = ", ".join(f"{n} {what}" for what, n in counts.items()) or "no final outputs"
    print(f"verify {out}: {checked} checked{'' if not args.quick else ' (quick)'}; "
          f"{len(damaged)} damaged" + (f" (listed in {flags}: the workflow's next run makes them again)"
                                        if damaged else ""), file=sys.stderr if damaged else sys.stdout)
    return 1 if damaged else 0
