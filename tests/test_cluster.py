"""The workflow and huge mode on a real multi-node Slurm cluster, built by tests/cluster/start.sh:
a controller with accounting (slurmdbd + MariaDB) on this host and two compute nodes, each
slurmd in its own network, UTS, PID, IPC and mount namespaces with its own address on a veth
pair to a bridge, its own munged, /tmp and /dev/shm; the checkout and the cluster's STATE folder
are the shared filesystem (every test works in STATE/work).

Needs root and Slurm, slurmdbd, munge, MariaDB (tests/setup.sh installs them as root); elsewhere
every test here skips, saying why. Marked `slurm`: run `-m slurm` by one session at a time.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import subprocess
import sys
import threading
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

    def wait_idle(self, timeout=90, nodes=NODES):
        """Every node of ``nodes`` back (booted if killed) and idle."""
        for k, name in enumerate(NODES, start=1):
            if name in nodes and self.node("alive", k, check=False).returncode:
                self.node("boot", k)
        deadline = time.time() + timeout
        while time.time() < deadline:
            states = {n: s for n, s in self.node_states().items() if n in nodes}
            if all(s == "idle" for s in states.values()):
                return
            for name, s in states.items():
                if s.startswith(("down", "drain")):
                    self.run("scontrol", "update", f"NodeName={name}", "State=RESUME", check=False)
            time.sleep(1)
        raise AssertionError(f"nodes not idle: {self.node_states()}")


@contextlib.contextmanager
def cluster_up(skip=pytest.skip):
    """The cluster of tests/cluster/start.sh STATE 2, held (one user at a time: STATE's lock)
    and stopped afterwards unless it was already up (started by hand). ``skip(reason)`` is
    called where this machine cannot host it."""
    reason = _why_not()
    if reason:
        skip(reason)
    STATE.parent.mkdir(parents=True, exist_ok=True)
    with open(STATE.parent / f"{STATE.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        ours = False
        try:
            start = subprocess.run(["bash", str(CLUSTER / "start.sh"), str(STATE), str(len(NODES))],
                                   capture_output=True, text=True, timeout=300)
            if start.returncode == 3:  # this machine cannot host the cluster (it says why)
                skip(start.stderr.strip())
            assert start.returncode == 0, start.stdout + start.stderr
            ours = "already up" not in start.stdout   # one started by hand stays up
            yield Cluster(STATE)
        finally:
            if ours:
                subprocess.run(["bash", str(CLUSTER / "stop.sh"), str(STATE)],
                               capture_output=True, timeout=120)


@pytest.fixture(scope="module")
def cluster():
    with cluster_up() as up:
        yield up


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


# ------------------------------------------------------------------------ the workflow across nodes

CONFIG = {"snapshots": 2, "width": 256, "video": (256, 144)}
SUBMITTED = re.compile(r"^Job (\S+) has been submitted with SLURM jobid (\d+) \(log: (\S+?)\)\.?$", re.M)


from pipeline.atomic import TEMP_NAME as TEMP  # noqa: E402  (the atomic writers' temporary names)


def _outputs(out: Path) -> dict[str, bytes]:
    """Every output file's bytes, by path under out/ (not logs, benchmarks, the run lock, nor
    what a killed job left under a temporary name: see _temporaries)."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.relative_to(out).parts[0] not in ("logs", "benchmarks")
            and p.name != ".pipeline.lock"
            and not any(TEMP.match(part) for part in p.relative_to(out).parts)}


def _temporaries(out: Path) -> list[str]:
    """What killed jobs left under pipeline.atomic's temporary names (``.NAME.tmp-HOST-PID-*``,
    beside the output they were to become): never an output's own name."""
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if TEMP.match(p.name))


def _profile_run(cluster, name: str, *args, start_from: Path | None = None,
                 drop: tuple[str, ...] = ()) -> tuple[Path, list[str], subprocess.Popen]:
    """Start `snakemake --profile profiles/slurm` on the small sequence from the head node; in a
    copy of the finished run ``start_from`` (files' times kept) less its paths ``drop``, where
    given: Snakemake then runs only the jobs of what is missing."""
    from test_workflow_util import small_config, snakemake_command
    work = cluster.work(name)
    if start_from is not None:
        shutil.copytree(start_from, work, symlinks=True, dirs_exist_ok=True)
        for rel in drop:
            shutil.rmtree(work / rel)
    cmd = snakemake_command(work, small_config(work, **CONFIG), "--jobs", "8",
                            "--slurm-init-seconds-before-status-checks", "2", *args,
                            profile="slurm")
    log = open(work / "snakemake.log", "w")
    proc = subprocess.Popen(cmd, env=cluster.env, stdout=log, stderr=subprocess.STDOUT, text=True)
    return work, cmd, proc


def _finish(work: Path, proc: subprocess.Popen, timeout=900) -> str:
    proc.wait(timeout=timeout)
    return (work / "snakemake.log").read_text()


def _jobs(text: str) -> dict[int, tuple[str, str]]:
    """{Slurm job id: (Snakemake's job id, the job's Slurm log)} of every job Snakemake
    submitted (a retry keeps Snakemake's id, and gets a new Slurm job)."""
    return {int(j): (job, log) for job, j, log in SUBMITTED.findall(text)}


@pytest.fixture(scope="module")
def runs(cluster):
    """The small sequence through `--profile profiles/slurm` on the cluster and, meanwhile (the
    Slurm run mostly waits on the scheduler and its status checks), locally (profiles/default)
    on the head node: the reference. (the profile run's folder and log, the reference's outputs)"""
    from test_workflow_util import small_config, snakemake
    cluster.wait_idle()
    work, _, proc = _profile_run(cluster, "profile_run")
    try:
        local = cluster.work("reference")
        ref = snakemake(local, small_config(local, **CONFIG), "--cores", "2", timeout=600,
                        env=cluster.env)
        text = _finish(work, proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert ref.returncode == 0, ref.stdout[-4000:]
    assert proc.returncode == 0, text[-5000:]
    outputs = _outputs(local / "out")
    assert any(name.endswith(".mp4") for name in outputs) and len(outputs) > 50
    return (work, text), outputs


@pytest.fixture(scope="module")
def reference(runs):
    """Every output of the local run, by path."""
    return runs[1]


@pytest.fixture(scope="module")
def profile_run(runs):
    """The profile run's folder and Snakemake's log."""
    return runs[0]


def test_workflow_runs_on_every_node_byte_identical(cluster, reference, profile_run):
    """Jobs on both nodes, each job's Slurm log naming the host it ran on (as sacct says), and
    every output byte for byte that of the local run."""
    work, text = profile_run
    jobs = _jobs(text)
    assert len(jobs) >= 8, text[-3000:]
    rows = {int(r["JobID"]): r for r in cluster.sacct(jobs) if r["JobID"].isdigit()}
    assert {rows[j]["State"] for j in jobs} == {"COMPLETED"}, rows
    assert {rows[j]["NodeList"] for j in jobs} == set(NODES), rows
    for job, (_, log) in jobs.items():
        host = re.search(r"^\s*Host: (\S+)$", Path(log).read_text(), re.M)
        assert host and host[1] == rows[job]["NodeList"], (job, log)
    got = _outputs(work / "out")
    assert sorted(got) == sorted(reference)
    assert [name for name in reference if got[name] != reference[name]] == []


def _video_row(work: Path) -> str:
    """The first row of videos of the finest level of a finished run's Time Machine (the most
    frames' tiles to encode), relative to ``work``: out/timemachine/DATASET/LEVEL/ROW."""
    dataset = next(p for p in (work / "out" / "timemachine").iterdir() if (p / "r.json").exists())
    levels = [p for p in dataset.iterdir() if p.name.isdigit()]
    finest = max(levels, key=lambda p: int(p.name))
    return min(finest.iterdir(), key=lambda p: int(p.name)).relative_to(work).as_posix()


def _wait(predicate, timeout: float, what: str, every=0.5):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def test_a_lost_node_fails_its_jobs_and_the_retries_finish_elsewhere(cluster, reference,
                                                                     profile_run, time_limit_run):
    """node2 powered off while its job's command runs: Slurm marks node2 down and the job
    NODE_FAIL; Snakemake (retries: 2, the profile) deletes what the job left and submits it
    again, on node1; the run completes with every output byte for byte the reference's. (The
    run is the profile run's less one row of its Time Machine's videos, and asks for that row
    alone: its one job is that row's video job, asked onto node2 for its first attempt
    (`-w node2`); the time-limit test's run goes on meanwhile on node1.)"""
    row = _video_row(profile_run[0])
    work, _, proc = _profile_run(cluster, "node_lost", row, "--set-resources",
                                 "video:slurm_extra='-w node2' if attempt == 1 else ''",
                                 start_from=profile_run[0], drop=(row,))
    try:
        def running_on_node2():   # a job step of the workflow's command (N.0) running on node2
            out = cluster.run("squeue", "-s", "-h", "-w", "node2", "-o", "%i", check=False).stdout
            return [s.split(".")[0] for s in out.split() if s.endswith(".0")]
        victim = int(_wait(running_on_node2, 600, "a job step on node2")[0])
        time.sleep(1.0)   # inside the stage command
        cluster.node("kill", 2)
        killed_at = time.time()
        _wait(lambda: cluster.node_states().get("node2", "").startswith("down"), 90,
              "Slurm to mark node2 down")
        down_after = time.time() - killed_at
        text = _finish(work, proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        cluster.wait_idle(nodes=("node2",))   # node1 may still run the time-limit test's job
    assert proc.returncode == 0, text[-5000:]
    jobs = _jobs(text)
    rows = {int(r["JobID"]): r for r in cluster.sacct(jobs) if r["JobID"].isdigit()}
    assert rows[victim]["State"] == "NODE_FAIL" and rows[victim]["NodeList"] == "node2", rows[victim]
    # the lost job ran again (Snakemake's same job, a new Slurm job) on node1, and completed
    again = [j for j, (job, _) in jobs.items() if j != victim and job == jobs[victim][0]]
    assert len(again) == 1 and again[0] > victim, (victim, jobs)
    assert rows[again[0]]["State"] == "COMPLETED" and rows[again[0]]["NodeList"] == "node1"
    assert f"Trying to restart job {jobs[victim][0]}" in text
    assert all(rows[j]["NodeList"] == "node1" for j in jobs if j > victim), rows
    # nothing the lost job half-wrote is kept as an output: the outputs are the reference's
    got = _outputs(work / "out")
    print(f"node2 down {down_after:.0f} s after the kill; job {victim} ({jobs[victim][1]}) rerun as "
          f"{again}; left under temporary names: {_temporaries(work / 'out')}")
    assert sorted(got) == sorted(reference), set(got) ^ set(reference)
    assert [name for name in reference if got[name] != reference[name]] == []


# ------------------------------------------------------------------------------- time limits

def _stage_process(cluster, command: str, nodes=range(1, len(NODES) + 1), cwd=None
                   ) -> tuple[int, int, int, list[str]] | None:
    """(node k, pid there, Slurm job id, argv) of the newest `pipeline COMMAND` process running
    on any of ``nodes`` (numbers), in the folder ``cwd`` where given, or None."""
    for k in nodes:
        found = cluster.node("exec", k, "pgrep", "-n", "-f", f"bin/pipeline {command} ",
                             check=False).stdout.split()
        if not found:
            continue
        pid = int(found[0])
        env = cluster.node("exec", k, "cat", f"/proc/{pid}/environ", check=False).stdout
        argv = cluster.node("exec", k, "cat", f"/proc/{pid}/cmdline", check=False).stdout
        job = re.search(r"(?:^|\0)SLURM_JOB_ID=(\d+)", env)
        if cwd is not None and cluster.node("exec", k, "readlink", f"/proc/{pid}/cwd",
                                            check=False).stdout.strip() != str(cwd):
            continue
        if job:
            return k, pid, int(job[1]), argv.split("\0")
    return None


@pytest.fixture(scope="module")
def time_limit_run(cluster, profile_run):
    """The time-limit test's run, started before the node-lost test so that the two run at once
    (each mostly waits: for Slurm's limit and its checks every 30 s, for a node to be marked
    down, for the plugin's status checks). The profile run less one row of videos, asking for
    that row: one video job, on node1 (`-w node1`), 1 minute on its first attempt (runtimes are
    `minutes * attempt`; set here by hand). A thread hangs its encoder (SIGSTOP, as on a stuck
    filesystem) and waits for Slurm to end it and for the run to finish; the test reads what it
    saw. (that record, the thread)"""
    cluster.wait_idle()
    row = _video_row(profile_run[0])
    work, _, proc = _profile_run(cluster, "time_limit", row, "--set-resources",
                                 "video:runtime=1 if attempt == 1 else 10",
                                 "video:slurm_extra='-w node1'",
                                 start_from=profile_run[0], drop=(row,))
    seen = {"work": work, "proc": proc}

    def hang_and_wait():
        try:
            k, pid, victim, argv = _wait(
                lambda: _stage_process(cluster, "video", nodes=(1,), cwd=work), 600,
                "a video job running on node1", every=0.1)
            cluster.node("exec", k, "kill", "-STOP", str(pid))
            stopped_at = time.time()
            target = work / argv[argv.index("--out") + 1]
            state = lambda: cluster.sacct([victim], ("JobID", "State", "Timelimit", "Elapsed"))[0]
            ended = _wait(lambda: (r := state())["State"] == "TIMEOUT" and r, 180,
                          f"job {victim} to reach its time limit")
            seen.update(node=k, victim=victim, ended_after=time.time() - stopped_at,
                        timelimit=ended["Timelimit"], target=target,
                        target_existed=target.exists())
            seen["text"] = _finish(work, proc)
        except BaseException as err:   # re-raised by the test
            seen["error"] = err

    thread = threading.Thread(target=hang_and_wait, daemon=True)
    thread.start()
    yield seen, thread
    if proc.poll() is None:
        proc.kill()


def test_a_job_at_its_time_limit_leaves_nothing_done_and_its_retry_completes(cluster, reference,
                                                                             time_limit_run):
    """A `video` job given 1 minute on its first attempt whose encoder hangs (the run of
    ``time_limit_run``): Slurm ends it at the limit (SIGTERM, then SIGKILL after KillWait),
    sacct says TIMEOUT; at that moment its output does not exist (the stage renames its folder
    into place only when complete); Snakemake submits it again with a longer limit and the
    run's outputs are the reference's."""
    seen, thread = time_limit_run
    try:
        thread.join(timeout=900)
        assert not thread.is_alive(), "the time-limit run did not finish in 900 s"
        if "error" in seen:
            raise seen["error"]
    finally:
        if seen["proc"].poll() is None:
            seen["proc"].kill()
        cluster.wait_idle()
    work, text, victim = seen["work"], seen["text"], seen["victim"]
    assert seen["timelimit"] == "00:01:00", seen
    assert not seen["target_existed"], f"{seen['target']} looked done after the job was killed"
    assert seen["proc"].returncode == 0, text[-5000:]
    jobs = _jobs(text)
    rows = {int(r["JobID"]): r for r in cluster.sacct(jobs, ("JobID", "State", "Timelimit"))
            if r["JobID"].isdigit()}
    again = [j for j, (job, _) in jobs.items() if j > victim and job == jobs[victim][0]]
    assert len(again) == 1, (victim, jobs)
    assert rows[again[0]]["State"] == "COMPLETED" and rows[again[0]]["Timelimit"] == "00:10:00"
    got = _outputs(work / "out")
    print(f"job {victim} (node{seen['node']}) ended {seen['ended_after']:.0f} s after its encoder "
          f"hung, at its 1-minute limit; rerun as {again[0]}; left under temporary names: "
          f"{_temporaries(work / 'out')}")
    assert sorted(got) == sorted(reference), set(got) ^ set(reference)
    assert [name for name in reference if got[name] != reference[name]] == []


# ------------------------------------------------------------------------------- resources

def _mb(text: str) -> float:
    """sacct's memory (ReqMem 1000M, MaxRSS 183456K) in MiB; '' is 0."""
    m = re.match(r"^([\d.]+)([KMGT]?)", text)
    if not m:
        return 0.0
    return float(m[1]) * {"": 1 / 2**20, "K": 1 / 1024, "M": 1, "G": 1024, "T": 2**20}[m[2]]


def _seconds(text: str) -> float:
    """sacct's [D-][HH:]MM:SS[.sss] in seconds."""
    days, _, rest = text.rpartition("-")
    parts = [float(x) for x in rest.split(":")]
    while len(parts) < 3:
        parts.insert(0, 0.0)
    return (int(days) if days else 0) * 86400 + parts[0] * 3600 + parts[1] * 60 + parts[2]


def _rule(log: str) -> str:
    """The rule (or group: remap+raster, colormap+composite+pyramid) of a Slurm log path
    (.snakemake/slurm_logs/rule_NAME/... or group_NAME_RULES/...)."""
    parts = Path(log).parts
    kind, _, name = parts[parts.index("slurm_logs") + 1].partition("_")
    if kind == "group":
        rules = {"frame_maps": ["remap", "raster"], "frame_image": ["colormap", "composite", "pyramid"]}
        for group, members in rules.items():
            if name.startswith(group):
                return "+".join(members)
    return name


FIELDS = ("JobID", "State", "ReqMem", "MaxRSS", "ReqCPUS", "TotalCPU", "Timelimit", "Elapsed")


def resource_table(cluster, text: str) -> list[dict]:
    """Per Slurm job of a profile run: its rule (or group), what the profile asked for (mem_mb,
    cpus, runtime) and what sacct measured (the largest MaxRSS of its steps, TotalCPU / Elapsed,
    Elapsed)."""
    jobs = _jobs(text)
    rows = cluster.sacct(jobs, FIELDS)
    table = []
    for job, (_, log) in sorted(jobs.items()):
        mine = [r for r in rows if r["JobID"].split(".")[0] == str(job)]
        top = next(r for r in mine if r["JobID"] == str(job))
        elapsed = _seconds(top["Elapsed"])
        table.append({
            "job": job, "rule": _rule(log),
            "state": top["State"],
            "mem_mb": _mb(top["ReqMem"]), "max_rss_mb": max(_mb(r["MaxRSS"]) for r in mine),
            "cpus": int(top["ReqCPUS"]),
            "cpus_used": _seconds(top["TotalCPU"]) / max(elapsed, 1e-9),
            "runtime_s": _seconds(top["Timelimit"]), "elapsed_s": elapsed})
    return table


def format_table(table: list[dict]) -> str:
    lines = ["| rule | jobs | mem_mb asked | MaxRSS [MiB] | asked / used | cpus | cpus used "
             "| runtime asked [s] | elapsed [s] |", "|---|---|---|---|---|---|---|---|---|"]
    for rule in sorted({r["rule"] for r in table}):
        rs = [r for r in table if r["rule"] == rule]
        rss = max(r["max_rss_mb"] for r in rs)
        lines.append(
            f"| {rule} | {len(rs)} | {max(r['mem_mb'] for r in rs):.0f} | {rss:.0f} | "
            f"{min(r['mem_mb'] / max(r['max_rss_mb'], 1) for r in rs):.1f}–"
            f"{max(r['mem_mb'] / max(r['max_rss_mb'], 1) for r in rs):.1f} | "
            f"{max(r['cpus'] for r in rs)} | {max(r['cpus_used'] for r in rs):.2f} | "
            f"{max(r['runtime_s'] for r in rs):.0f} | {max(r['elapsed_s'] for r in rs):.0f} |")
    return "\n".join(lines)


def test_requests_match_what_the_jobs_used(cluster, profile_run):
    """sacct's measurements of every job of the profile run beside what the profile asked for:
    memory (mem_mb from the plan's budget) at least what the job's largest step held and within
    2x of it; the CPUs used (TotalCPU / Elapsed) no more than those asked for; the time limit
    (runtime from the plan's estimate, pipeline/budget.py) at least the job's elapsed time and
    within 2x of it wherever Slurm can say so: its limits are whole minutes, so a job of under
    30 s asks for the least there is, 1 minute (docs/scaling.md, "Time limits")."""
    work, text = profile_run
    table = resource_table(cluster, text)
    print("\n" + format_table(table))
    assert {r["state"] for r in table} == {"COMPLETED"}
    for r in table:
        assert r["max_rss_mb"] > 0, r      # jobacct_gather measured the job
        assert r["max_rss_mb"] <= r["mem_mb"] <= 2 * r["max_rss_mb"], r
        assert r["cpus_used"] <= r["cpus"] * 1.05, r
        assert r["elapsed_s"] <= r["runtime_s"] <= max(60, 2 * r["elapsed_s"]), r


# ---------------------------------------------------------------------- huge mode: a lost rank

def test_huge_mode_a_lost_rank_fails_the_job_cleanly_and_the_rerun_completes(cluster, universe):
    """One rank of `srun -N 2 -n 4 pipeline huge` (the profile's launcher) killed outright on
    node2 mid-run: the step ends non-zero within seconds, no rank left waiting; nothing under
    the output's names (descriptor, tiles, report), only temporaries; the same command again
    makes tiles byte for byte those of render + pyramid."""
    import yaml
    launcher = yaml.safe_load((ROOT / "profiles" / "slurm" / "config.yaml").read_text())[
        "set-resources"]["huge"]["mpi"].split()
    snap, ref_png, ref_dzi = universe
    out = cluster.work("huge_lost_rank") / "still.dzi"
    cmd = [*launcher, "-N", "2", "-n", "4", "--ntasks-per-node", "2",
           *_huge_cmd(snap, out)]
    log = open(out.with_suffix(".log"), "w")
    proc = subprocess.Popen([str(c) for c in cmd], env=cluster.env, stdout=log,
                            stderr=subprocess.STDOUT)
    try:
        ranks = lambda: cluster.node("exec", 2, "pgrep", "-f", "bin/pipeline huge ",
                                     check=False).stdout.split()
        victim = _wait(ranks, 120, "ranks on node2", every=0.1)[0]
        # past MPI's start-up and the read: into the exchange, limits and render
        _wait(lambda: "read and remapped" in out.with_suffix(".log").read_text(), 120,
              "the ranks to read their particles", every=0.05)
        assert proc.poll() is None, out.with_suffix(".log").read_text()[-3000:]
        cluster.node("exec", 2, "kill", "-KILL", victim)
        killed_at = time.time()
        rc = proc.wait(timeout=60)
        ended_after = time.time() - killed_at
    finally:
        if proc.poll() is None:
            proc.kill()
    text = out.with_suffix(".log").read_text()
    assert rc != 0, text[-3000:]
    # no rank left waiting on either node, and the allocation gone (it passes COMPLETING first)
    for k in (1, 2):
        assert cluster.node("exec", k, "pgrep", "-f", "bin/pipeline huge ",
                            check=False).stdout.split() == [], f"a rank is left on node{k}"
    _wait(lambda: cluster.run("squeue", "-h", "-o", "%i").stdout.strip() == "", 30,
          "the job to leave squeue")
    left = sorted(p.name for p in out.parent.iterdir())
    print(f"rank (pid {victim} on node2) killed: srun ended {ended_after:.1f} s later, rc {rc}; "
          f"left: {left}")
    assert not out.exists() and not out.with_suffix(".huge.json").exists(), left
    assert not (out.parent / "still_files").exists(), left
    # the rerun (as Snakemake's retry runs it: same command, same place)
    proc = cluster.run(*cmd, timeout=300)
    got, want = _tiles(out), _tiles(ref_dzi)
    assert set(got) == set(want) and [k for k in want if got[k] != want[k]] == []
    assert out.read_text() == ref_dzi.read_text()
