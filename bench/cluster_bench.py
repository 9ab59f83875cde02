"""The multi-node cluster's figures, on the Slurm cluster of tests/cluster (two nodes on this
host, each slurmd in its own network, PID, IPC and mount namespaces; needs root, as the tests):

    .venv/bin/python bench/cluster_bench.py            # exchange rates + the workflow's resources
    .venv/bin/python bench/cluster_bench.py --no-workflow

1. huge mode's particle exchange (``pipeline.huge.decompose.exchange``: ``Alltoall`` of counts,
   ``Alltoallv`` of 48-byte records, global re-sort; bench/huge_bench.py's worker, 10^6
   records per rank, each sent to the 1-2 stripes its span touches) launched by ``srun
   --mpi=pmi2`` three ways in the same run: 2 ranks on one node (shared memory, the figure of
   docs/scaling.md so far), 2 ranks on two nodes (TCP between the namespaces), 4 ranks on two
   nodes (both); and the bare ``Alltoallv`` of bytes between ranks (the transport alone);
2. the small synthetic sequence through ``--profile profiles/slurm`` (as tests/test_cluster.py
   runs it): per rule, what the profile asked for (mem_mb from the plan, cpus, runtime) and
   what sacct measured (MaxRSS, TotalCPU / Elapsed, Elapsed);
3. prints both tables and writes bench/results/cluster.json, bench/results/cluster.md and
   docs/scaling.md between its ``cluster`` markers.

The nodes' TCP runs over veth pairs and a bridge inside this one host's kernel, not a wire:
it measures MPICH/UCX's TCP path (copies through the socket stack, one stream per pair), not a
network card; a real 10-100 Gb/s network adds its own limit (docs/scaling.md says how the
model charges it). The machine is shared (2 cores): each figure is the best of the repeats,
with the load average recorded beside it.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VENV = ROOT / ".venv" / "bin"
RESULTS = ROOT / "bench" / "results"
DOC = ROOT / "docs" / "scaling.md"
BEGIN, END = "<!-- begin cluster -->", "<!-- end cluster -->"
ALLTOALL_MB = 24       # bytes from every rank to every other in the bare Alltoallv

LAYOUTS = [   # (name, srun placement)
    ("shared memory: 2 ranks on one node", ["-N", "1", "-n", "2", "-w", "node1"]),
    ("TCP: 2 ranks on two nodes", ["-N", "2", "-n", "2", "--ntasks-per-node", "1"]),
    ("TCP + shared memory: 4 ranks on two nodes", ["-N", "2", "-n", "4", "--ntasks-per-node", "2"]),
]


def alltoall_worker(mb_per_pair: float, repeats: int, out: str) -> None:
    """Under srun: every rank sends ``mb_per_pair`` MB to every other rank in one Alltoallv of
    bytes (nothing to itself); the best time gives the bytes each rank moved per second."""
    import numpy as np
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    n = int(mb_per_pair * 1e6)
    counts = np.full(comm.size, n, dtype=np.int64)
    counts[comm.rank] = 0
    displ = np.concatenate([[0], np.cumsum(counts)[:-1]])
    send = np.full(int(counts.sum()), comm.rank, dtype=np.uint8)
    recv = np.empty_like(send)
    times = []
    for _ in range(repeats):
        comm.Barrier()
        t = time.perf_counter()
        comm.Alltoallv([send, (counts, displ), MPI.BYTE], [recv, (counts, displ), MPI.BYTE])
        comm.Barrier()
        times.append(time.perf_counter() - t)
    expect = np.repeat(np.arange(comm.size, dtype=np.uint8), counts)
    ok = comm.allreduce(int(np.array_equal(recv, expect)), op=MPI.MIN)
    hosts = comm.gather(MPI.Get_processor_name())
    if comm.rank == 0:
        best = min(times)
        Path(out).write_text(json.dumps({
            "ranks": comm.size, "hosts": hosts, "bytes_per_pair": n, "delivered": bool(ok),
            "seconds_best": best, "seconds_all": times,
            "bytes_per_second_per_rank": n * (comm.size - 1) / best}))


def exchange_rates(cluster, work: Path, records: int, repeats: int) -> list[dict]:
    rows = []
    for name, placement in LAYOUTS:
        row = {"layout": name, "load_before": os.getloadavg()[0]}
        ex, raw = work / f"exchange-{len(rows)}.json", work / f"alltoall-{len(rows)}.json"
        cluster.run("srun", "--mpi=pmi2", *placement, VENV / "python",
                    ROOT / "bench" / "huge_bench.py", "--exchange-worker", records, repeats, ex,
                    timeout=600)
        cluster.run("srun", "--mpi=pmi2", *placement, VENV / "python", __file__,
                    "--alltoall-worker", ALLTOALL_MB, repeats, raw, timeout=600)
        row["exchange"] = json.loads(ex.read_text())
        row["alltoallv"] = json.loads(raw.read_text())
        assert row["alltoallv"]["delivered"], row
        row["load_after"] = os.getloadavg()[0]
        rows.append(row)
        print(f"{name}: exchange {row['exchange']['seconds_per_record_per_rank'] * 1e9:.0f} ns "
              f"per record per rank ({row['exchange']['bytes_per_second_per_rank'] / 1e6:.0f} "
              f"MB/s); Alltoallv {row['alltoallv']['bytes_per_second_per_rank'] / 1e6:.0f} MB/s "
              f"per rank (hosts {row['alltoallv']['hosts']})", flush=True)
    return rows


def workflow_resources(cluster) -> dict:
    import test_cluster as tc
    cluster.wait_idle()
    t = time.perf_counter()
    work, _, proc = tc._profile_run(cluster, "bench_resources")
    text = tc._finish(work, proc)
    if proc.returncode:
        sys.exit(f"the profile run failed:\n{text[-4000:]}")
    table = tc.resource_table(cluster, text)
    return {"config": tc.CONFIG, "wall_seconds": round(time.perf_counter() - t, 1),
            "jobs": table, "markdown": tc.format_table(table)}


def markdown(result: dict) -> str:
    load = result["load_average"]
    lines = [f"Measured by `bench/cluster_bench.py` ({time.strftime('%Y-%m-%d', time.gmtime())}; "
             f"{result['machine']}; load average {load[0]:.1f} before, {load[1]:.1f} after), "
             "on the two-node cluster of tests/cluster. Exchange: bench/huge_bench.py's worker, "
             f"{result['records_per_rank']} records of 48 B per rank, each to the 1-2 stripes "
             "it touches, best of "
             f"{result['repeats']}; Alltoallv: {ALLTOALL_MB} MB from every rank to every other.", "",
             "| ranks and transport | exchange [ns per record per rank] | exchange [MB/s per rank] "
             "| bare Alltoallv [MB/s per rank] |", "|---|---|---|---|"]
    for row in result["exchange"]:
        ex, raw = row["exchange"], row["alltoallv"]
        lines.append(f"| {row['layout']} | {ex['seconds_per_record_per_rank'] * 1e9:.0f} | "
                     f"{ex['bytes_per_second_per_rank'] / 1e6:.0f} | "
                     f"{raw['bytes_per_second_per_rank'] / 1e6:.0f} |")
    if result.get("workflow"):
        wf = result["workflow"]
        lines += ["", f"The workflow's requests beside what sacct measured (the small sequence of "
                  f"tests/test_cluster.py: {wf['config']['snapshots']} frames "
                  f"{wf['config']['width']} px wide through `--profile profiles/slurm`, "
                  f"{len(wf['jobs'])} Slurm jobs, {wf['wall_seconds']:.0f} s):", "",
                  wf["markdown"]]
    return "\n".join(lines)


def write_doc(text: str) -> None:
    doc = DOC.read_text()
    if BEGIN not in doc:
        sys.exit(f"{DOC}: no '{BEGIN}' marker")
    head, rest = doc.split(BEGIN, 1)
    DOC.write_text(head + BEGIN + "\n" + text + "\n" + END + rest.split(END, 1)[1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=1_000_000, help="exchange records per rank")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-workflow", action="store_true", help="the exchange rates only")
    ap.add_argument("--out", default=str(RESULTS / "cluster.json"))
    ap.add_argument("--alltoall-worker", nargs=3, metavar=("MB", "REPEATS", "OUT"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.alltoall_worker:
        mb, repeats, out = args.alltoall_worker
        alltoall_worker(float(mb), int(repeats), out)
        return 0

    sys.path.insert(0, str(ROOT / "tests"))
    import test_cluster as tc

    def cannot(reason):
        sys.exit(f"cluster_bench: cannot run here: {reason}")

    load0 = os.getloadavg()
    with tc.cluster_up(skip=cannot) as cluster:
        work = cluster.work("bench_exchange")
        rows = exchange_rates(cluster, work, args.records, args.repeats)
        workflow = None if args.no_workflow else workflow_resources(cluster)
    result = {
        "what": "huge mode's exchange over TCP between Slurm nodes (network namespaces on one "
                "host) and in shared memory; the profile's requests against sacct",
        "machine": f"{os.cpu_count()} cores, "
                   f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB",
        "load_average": [load0[0], os.getloadavg()[0]],
        "records_per_rank": args.records, "repeats": args.repeats,
        "exchange": rows, "workflow": workflow,
    }
    if workflow is None and Path(args.out).exists():   # keep the last workflow table
        result["workflow"] = json.loads(Path(args.out).read_text()).get("workflow")
    text = markdown(result)
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    Path(args.out).with_suffix(".md").write_text(text + "\n")
    write_doc(text)
    print(f"wrote {args.out}, {Path(args.out).with_suffix('.md')} and {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
