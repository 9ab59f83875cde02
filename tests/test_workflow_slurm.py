"""The workflow on a real Slurm: a single-node cluster on this machine (tests/slurm/start.sh:
munged, slurmctld, slurmd on localhost, no accounting database) runs the small demo through
`snakemake --profile profiles/slurm`; every job is an sbatch job that Slurm ran."""
from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from test_workflow_util import ROOT, job_stats, small_config

STATE = Path(os.environ.get("GAEPSI_SLURM_STATE", "/tmp/gaepsi-slurm-test"))
# This cluster keeps no accounting (no slurmdbd): the plugin asks squeue for job states
# (MinJobAge=600 in tests/slurm/start.sh keeps finished jobs there).
NO_ACCOUNTING = ("--slurm-status-command", "squeue")


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "the single-node Slurm cluster needs root (slurmd runs jobs as their users)"
    for binary in ("slurmctld", "slurmd", "munged", "sbatch", "squeue"):
        if shutil.which(binary) is None:
            return f"{binary} is not installed (tests/setup.sh installs slurm-wlm and munge as root)"
    return None


@pytest.fixture(scope="module")
def slurm_cluster():
    """SLURM_CONF of a running single-node cluster; started here and stopped afterwards (one
    test session at a time holds it, by a lock file)."""
    reason = _why_not()
    if reason:
        pytest.skip(reason)
    STATE.mkdir(parents=True, exist_ok=True)
    with open(STATE.parent / f"{STATE.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            # 4 CPUs for Slurm (on this host's cores): both workflows of this file run at once
            start = subprocess.run(["bash", str(ROOT / "tests" / "slurm" / "start.sh"), str(STATE)],
                                   capture_output=True, text=True, timeout=120,
                                   env=dict(os.environ, SLURM_TEST_CPUS="4"))
            if start.returncode == 3:  # this machine cannot host the test cluster (says why)
                pytest.skip(start.stderr.strip())
            assert start.returncode == 0, start.stdout + start.stderr
            yield STATE / "slurm.conf"
        finally:
            subprocess.run(["bash", str(ROOT / "tests" / "slurm" / "stop.sh"), str(STATE)],
                           capture_output=True, timeout=60)


def _squeue(env) -> list[dict]:
    """Every job the controller knows (finished ones too, for MinJobAge): id, state, cpus, comment."""
    proc = subprocess.run(["squeue", "-h", "-t", "all", "-o", "%i|%T|%C|%k"], env=env,
                          capture_output=True, text=True, check=True)
    return [dict(zip(("id", "state", "cpus", "comment"), line.split("|", 3)))
            for line in proc.stdout.splitlines() if line.strip()]


def _submitted(text: str) -> set[str]:
    """The Slurm job ids a Snakemake run submitted (from its log)."""
    return set(re.findall(r"has been submitted with SLURM jobid (\d+)", text))


@pytest.fixture(scope="module")
def runs(slurm_cluster, tmp_path_factory):
    """Both workflows of this file through the profile, at once (each mostly waits on Slurm's
    scheduling and the plugin's status checks): the demo sequence, and the huge-mode frame.
    {name: (folder, Snakemake's log)}."""
    from test_workflow_util import snakemake_command
    env = dict(os.environ, SLURM_CONF=str(slurm_cluster))
    info = subprocess.run(["sinfo", "-h", "-o", "%T %c"], env=env, capture_output=True, text=True)
    assert info.stdout.split()[0] == "idle", info.stdout + info.stderr
    demo, huge = tmp_path_factory.mktemp("demo"), tmp_path_factory.mktemp("huge")
    common = ("--slurm-init-seconds-before-status-checks", "2", *NO_ACCOUNTING)
    commands = {
        "demo": (demo, snakemake_command(
            demo, small_config(demo, snapshots=2, width=256, video=(256, 144)), *common,
            "--slurm-logdir", str(demo / "slurm_logs"), "--jobs", "4", profile="slurm")),
        # The frame's pyramid only: huge mode's Time Machine is tested locally (test_workflow.py).
        "huge": (huge, snakemake_command(
            huge, small_config(huge, snapshots=1, width=256, video=(256, 144),
                               huge={"enabled": True, "ranks": 2, "mem_mb_per_rank": 500}),
            "out/pyramids/snap_000.dzi", *common, "--slurm-logdir", str(huge / "slurm_logs"),
            "--jobs", "2", profile="slurm")),
    }
    procs = {name: subprocess.Popen(cmd, env=env, stdout=open(work / "snakemake.log", "w"),
                                    stderr=subprocess.STDOUT, text=True)
             for name, (work, cmd) in commands.items()}
    try:
        for proc in procs.values():
            proc.wait(timeout=600)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    out = {}
    for name, (work, _) in commands.items():
        text = (work / "snakemake.log").read_text()
        assert procs[name].returncode == 0, f"{name}: {text[-5000:]}"
        out[name] = (work, text)
    return out


@pytest.mark.slurm
@pytest.mark.slow
def test_demo_through_the_slurm_profile(slurm_cluster, runs):
    env = dict(os.environ, SLURM_CONF=str(slurm_cluster))
    tmp_path, text = runs["demo"]
    assert "Falling back to 'sacct'" not in text  # squeue: MinJobAge is high enough

    tm = json.loads((tmp_path / "out" / "timemachine" / "tm.json").read_text())
    assert len(tm["capture-times"]) == 2
    # Every job but the local ones (frame_list, all) ran in an sbatch job that completed; per
    # frame, remap+raster and colormap+composite+pyramid are one group job each (the profile).
    submitted = _submitted(text)
    ours = [job for job in _squeue(env) if job["id"] in submitted]
    assert len(ours) == len(submitted) == 1 + 2 + 1 + 2 + job_stats(text)["video"] + 1, ours
    assert all(job["state"] == "COMPLETED" for job in ours), ours
    comments = sorted(job["comment"] for job in ours)
    assert sum(c == "rule_frame_maps_raster_remap" for c in comments) == 2, comments
    assert sum(c == "rule_frame_image_colormap_composite_pyramid" for c in comments) == 2, comments
    assert {"rule_synth", "rule_limits", "rule_timemachine"} <= set(comments), comments
    # The profile keeps every job's Slurm log (--slurm-keep-successful-logs).
    assert list((tmp_path / "slurm_logs").rglob("*.log"))


@pytest.mark.slurm
@pytest.mark.slow
@pytest.mark.mpi
def test_huge_mode_launches_its_ranks_with_srun(slurm_cluster, runs):
    """The huge (MPI) rule: one sbatch job with --ntasks = huge.ranks, ranks started by srun."""
    env = dict(os.environ, SLURM_CONF=str(slurm_cluster))
    tmp_path, text = runs["huge"]
    # the profile's launcher (a lost rank ends the step: --kill-on-bad-exit)
    assert "srun --mpi=pmi2 --kill-on-bad-exit=1 -n 2 pipeline huge" in text
    report = json.loads((tmp_path / "out" / "pyramids" / "snap_000.huge.json").read_text())
    assert report["ranks"] == 2 and len(report["stripes"]) == 2
    submitted = _submitted(text)
    ours = [job for job in _squeue(env) if job["id"] in submitted]
    huge = [job for job in ours if job["comment"].startswith("rule_huge")]
    assert len(huge) == 1 and huge[0]["state"] == "COMPLETED", ours
    assert huge[0]["cpus"] == "2", huge  # two tasks of one cpu each
    assert (tmp_path / "out" / "pyramids" / "snap_000_files").is_dir()
