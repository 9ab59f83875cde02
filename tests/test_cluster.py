"""The workflow and huge mode on a real multi-node Slurm cluster, built by tests/cluster/start.sh:
a controller with accounting (slurmdbd + MariaDB) on this host and two compute nodes, each
slurmd in its own network, UTS, PID, IPC and mount namespaces with its own address on a veth
pair to a bridge, its own munged, /tmp and /dev/shm; the checkout and the cluster's STATE folder
are the shared filesystem (every test works in STATE/work).

Needs root and Slurm, slurmdbd, munge, MariaDB (tests/setup.sh installs them as root); elsewhere
every test here skips, saying why. Marked `slurm`: run `-m slurm` by one session at a time.
"""
from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CLUSTER = ROOT / "tests" / "cluster"
VENV = ROOT / ".venv" / "bin"
STATE = Path(os.environ.get("GAEPSI_CLUSTER_TEST_STATE", "/tmp/gaepsi-cluster-test"))
NODES = ("node1", "node2")

pytestmark = [pytest.mark.slurm, pytest.mark.mpi]


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "the multi-node Slurm cluster needs root (network namespaces, slurmd)"
    for binary in ("slurmctld", "slurmd", "slurmdbd", "munged", "mariadbd", "ip", "nsenter"):
        if shutil.which(binary) is None:
            return (f"{binary} is not installed (tests/setup.sh installs slurm-wlm, slurmdbd, munge, "
                    "mariadb-server and iproute2 as root)")
    if not (VENV / "pipeline").exists():
        return f"{VENV / 'pipeline'} is missing (make venv): the nodes run the checkout's venv"
    return None


class Cluster:
    """The running cluster: its environment (STATE/env), commands on the head and on nodes."""

    def __init__(self, state: Path):
        self.state = state
        self.env = dict(os.environ)
        for line in (state / "env").read_text().splitlines():
            m = re.match(r"export (\w+)=(.*)$", line)
            if m:
                self.env[m[1]] = m[2].strip('"')
        self.env["PATH"] = f"{VENV}:{self.env['PATH']}"

    def run(self, *cmd, timeout=120, check=True, env=None, **kw) -> subprocess.CompletedProcess:
        """A command on the head node (the login node's view), stdout+stderr in .stdout."""
        proc = subprocess.run([str(c) for c in cmd], env=env or self.env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, timeout=timeout, **kw)
        if check:
            assert proc.returncode == 0, f"{' '.join(map(str, cmd))}: {proc.stdout[-4000:]}"
        return proc

    def node(self, action: str, k: int, *cmd, check=True, timeout=60):
        """tests/cluster/node.sh: kill | boot | exec | alive node k."""
        return self.run("bash", CLUSTER / "node.sh", self.state, action, k, *cmd, check=check,
                        timeout=timeout)

    def work(self, name: str) -> Path:
        """A fresh folder on the shared filesystem."""
        path = self.state / "work" / name
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        return path

    def sacct(self, jobs, fields=("JobID", "JobName", "State", "NodeList")) -> list[dict]:
        """sacct's rows (every step) for job ids ``jobs``, from the accounting database."""
        out = self.run("sacct", "-P", "-n", "-j", ",".join(map(str, jobs)), "-o",
                       ",".join(fields)).stdout
        return [dict(zip(fields, line.split("|"))) for line in out.splitlines() if line]

    def node_states(self) -> dict[str, str]:
        out = self.run("sinfo", "-h", "-N", "-o", "%N %T").stdout
        return dict(line.split() for line in out.splitlines())

    def wait_idle(self, timeout=90):
        """Every node back (booted if killed) and idle."""
        for k in range(1, len(NODES) + 1):
            if self.node("alive", k, check=False).returncode:
                self.node("boot", k)
        deadline = time.time() + timeout
        while time.time() < deadline:
            states = self.node_states()
            if all(s == "idle" for s in states.values()):
                return
            for name, s in states.items():
                if s.startswith(("down", "drain")):
                    self.run("scontrol", "update", f"NodeName={name}", "State=RESUME", check=False)
            time.sleep(1)
        raise AssertionError(f"nodes not idle: {self.node_states()}")


@pytest.fixture(scope="module")
def cluster():
    reason = _why_not()
    if reason:
        pytest.skip(reason)
    STATE.parent.mkdir(parents=True, exist_ok=True)
    with open(STATE.parent / f"{STATE.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            start = subprocess.run(["bash", str(CLUSTER / "start.sh"), str(STATE), str(len(NODES))],
                                   capture_output=True, text=True, timeout=300)
            if start.returncode == 3:  # this machine cannot host the cluster (it says why)
                pytest.skip(start.stderr.strip())
            assert start.returncode == 0, start.stdout + start.stderr
            yield Cluster(STATE)
        finally:
            subprocess.run(["bash", str(CLUSTER / "stop.sh"), str(STATE)], capture_output=True,
                           timeout=120)


# ------------------------------------------------------------------------------- the cluster

def test_each_node_is_its_own_machine(cluster):
    """srun on both nodes: each task sees its node's hostname, its own address, PID namespace,
    /tmp and /dev/shm, and the shared checkout."""
    probe = ("echo $(hostname) $(ip -4 -o addr show dev eth0 | awk '{print $4}') "
             "$(readlink /proc/self/ns/pid) $(test -x %s && echo shared)"
             % (VENV / "python"))
    out = cluster.run("srun", "-N", "2", "--ntasks-per-node=1", "sh", "-c", probe).stdout
    rows = sorted(line.split() for line in out.splitlines() if line.startswith("node"))
    assert [r[0] for r in rows] == list(NODES), out
    assert [r[1] for r in rows] == ["10.231.0.11/24", "10.231.0.12/24"], out
    assert rows[0][2] != rows[1][2] != os.readlink("/proc/self/ns/pid"), out
    assert all(r[3] == "shared" for r in rows), out
    # a file in node1's /tmp is not in node2's, nor here
    marker = f"/tmp/gaepsi-cluster-probe-{os.getpid()}"
    cluster.node("exec", 1, "touch", marker)
    assert cluster.node("exec", 2, "test", "-e", marker, check=False).returncode == 1
    assert not Path(marker).exists()
    # each node runs its own munged and slurmd, as PID-namespace children of its init
    for k in (1, 2):
        ps = cluster.node("exec", k, "ps", "-eo", "pid,comm").stdout.split()
        assert "slurmd" in ps and "munged" in ps, ps
        assert ps[ps.index("PID") + 2] == "1", ps  # the node's init is its PID 1
    assert cluster.node_states() == {n: "idle" for n in NODES}


# ------------------------------------------------------------------------ huge mode across nodes

HUGE_SHAPE, HUGE_MATRIX, HUGE_TILE = "520x400", "1,1,0;0,1,0;0,0,1", "16"


def _tiles(dzi: Path) -> dict:
    root = dzi.with_name(dzi.stem + "_files")
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.png"))}


@pytest.fixture(scope="module")
def universe(cluster):
    """A 4-file synthetic snapshot on the shared filesystem, and its still made here on the head
    node by the single-process `pipeline render` + `pipeline pyramid`."""
    from pipeline import scene, synthetic
    base = cluster.work("universe")
    snap = synthetic.universe(base / "u", scene.load("demo").needs(), n=20, snapshots=1,
                              nfiles=4, workers=1)[0]
    cluster.run(VENV / "pipeline", "render", snap, "--scene", "demo", "--shape", HUGE_SHAPE,
                "--matrix", HUGE_MATRIX, "--out", base / "ref.png", "--quiet")
    cluster.run(VENV / "pipeline", "pyramid", base / "ref.png", "--out", base / "ref.dzi",
                "--tile-size", HUGE_TILE)
    return snap, base / "ref.png", base / "ref.dzi"


def _huge_cmd(snap, out: Path, *extra):
    return [VENV / "pipeline", "huge", snap, "--scene", "demo", "--shape", HUGE_SHAPE,
            "--matrix", HUGE_MATRIX, "--out", out, "--frame-out", out.with_suffix(".png"),
            "--tile-size", HUGE_TILE, "--local-levels", "2", "--chunk-mb", "0.6", *extra]


def test_huge_mode_across_two_nodes_over_tcp(cluster, universe):
    """`srun -N 2 -n 4 pipeline huge`: MPICH (the mpich wheel, PMI-2 from Slurm's mpi/pmi2)
    exchanges particles over TCP between the nodes' namespaces; the tiles, descriptor and frame
    are byte for byte those of render + pyramid."""
    snap, ref_png, ref_dzi = universe
    out = cluster.work("huge_tcp") / "still.dzi"
    env = dict(cluster.env, UCX_LOG_LEVEL="info")   # UCX names the transport of each lane
    proc = cluster.run("srun", "-N", "2", "-n", "4", "--mpi=pmi2", *_huge_cmd(snap, out),
                       timeout=300, env=env)
    # ranks on different nodes reach each other through TCP on eth0 (no shared memory: each
    # node has its own IPC namespace and /dev/shm)
    assert re.search(r"\[node\d:\d+\s*:\d+\].*inter-node cfg#\d+ tag\(tcp/eth0\)", proc.stdout), \
        proc.stdout[-3000:]
    report = json.loads(out.with_suffix(".huge.json").read_text())
    assert report["ranks"] == 4 and set(report["hosts_per_rank"]) == set(NODES), report
    assert out.with_suffix(".png").read_bytes() == ref_png.read_bytes()
    got, want = _tiles(out), _tiles(ref_dzi)
    assert len(want) > 100 and set(got) == set(want)
    assert [k for k in want if got[k] != want[k]] == []
    assert out.read_text() == ref_dzi.read_text()
