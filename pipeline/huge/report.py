"""Huge mode's timing report: each stage's seconds per rank, the load imbalance η, tiles and
peak memory and host per rank — printed by rank 0 as a table and written to ``NAME.huge.json``."""
from __future__ import annotations

import json
import resource
import socket
import sys
from pathlib import Path

from .decompose import imbalance

STAGES = ("setup", "read", "remap", "exchange", "limits", "select", "raster", "colour", "points",
          "8-bit", "tiles", "coarse", "publish")


def report(comm, args, stages, wall: float, shape, layout, dec, received: dict, tiles: int,
           files: list) -> None:
    """Collective: gather every rank's figures; rank 0 writes the report (``--report``, default
    NAME.huge.json) and, unless ``--quiet``, prints the table. ``received``: ptype -> records
    this rank rendered; ``tiles``: tiles it wrote; ``files``: the snapshot files it read."""
    from ..atomic import write_text
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # KiB -> MiB
    mine = {"seconds": stages.seconds, "cpu": stages.cpu, "particles": int(sum(received.values())),
            "particles_by_type": {str(p): int(n) for p, n in received.items()},
            "tiles": tiles, "peak_rss_mib": rss, "files": [str(f) for f in files],
            "host": socket.gethostname()}
    everyone = comm.gather(mine)
    if comm.rank != 0:
        return
    per_stripe = [m["particles"] for m in everyone]
    seconds = {s: [round(m["seconds"].get(s, 0.0), 4) for m in everyone] for s in STAGES}
    cpu = {s: [round(m["cpu"].get(s, 0.0), 4) for m in everyone] for s in STAGES}
    doc = {"snapshot": str(args.snapshot), "scene": str(args.scene),
           "shape": list(shape), "ranks": comm.size, "balance": args.balance,
           "tile_size": layout.tile_size, "local_levels": layout.local_levels,
           "stripe_alignment": layout.align,
           "stripes": [[a, b] for a, b in zip(dec.stripes, dec.stripes[1:])],
           "particles_per_stripe": per_stripe, "eta": imbalance(per_stripe),
           "particles_by_type_per_rank": [m["particles_by_type"] for m in everyone],
           "eta_equal_stripes": dec.eta_equal,
           "seconds_per_rank": seconds,
           "seconds_max": {s: max(v) for s, v in seconds.items()},
           "cpu_seconds_per_rank": cpu,
           "cpu_seconds_total": {s: round(sum(v), 4) for s, v in cpu.items()},
           "tiles_per_rank": [m["tiles"] for m in everyone],
           "peak_rss_mib_per_rank": [round(m["peak_rss_mib"], 1) for m in everyone],
           "files_per_rank": [m["files"] for m in everyone],
           "hosts_per_rank": [m["host"] for m in everyone],
           "wall_seconds": round(wall, 3)}
    path = Path(args.report) if args.report else Path(args.out).with_suffix(".huge.json")
    write_text(path, json.dumps(doc, indent=2) + "\n")
    if not args.quiet:
        print(table(doc), file=sys.stderr, flush=True)


def table(doc: dict) -> str:
    """The report as text: one row per rank, a column per stage."""
    stages = [s for s in STAGES if max(doc["seconds_per_rank"][s]) > 0]
    head = f"{'rank':>4} {'rows':>15} {'particles':>10} " + " ".join(f"{s:>8}" for s in stages) \
        + f" {'RSS MiB':>8}"
    lines = [head]
    for r in range(doc["ranks"]):
        a, b = doc["stripes"][r]
        lines.append(f"{r:>4} {f'{a}-{b}':>15} {doc['particles_per_stripe'][r]:>10} "
                     + " ".join(f"{doc['seconds_per_rank'][s][r]:>8.2f}" for s in stages)
                     + f" {doc['peak_rss_mib_per_rank'][r]:>8.0f}")
    lines.append(f"eta = max/mean particles per stripe = {doc['eta']:.3f} "
                 f"(equal stripes: {doc['eta_equal_stripes']:.3f}); wall {doc['wall_seconds']:.1f} s")
    return "\n".join(lines)
