"""pipeline/runtime.py: what the Snakefile's hooks run in Snakemake's main process (the disk
watch, the job server, the scheduler patch, the Run that binds them), without Snakemake."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from types import SimpleNamespace

from pipeline import jobserver, runtime
from pipeline.lock import LOCK_NAME, check_free, release


def test_tree_bytes(tmp_path):
    assert runtime.tree_bytes(tmp_path / "missing") == 0
    (tmp_path / "a").write_bytes(b"x" * 100)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b").write_bytes(b"y" * 23)
    assert runtime.tree_bytes(tmp_path) == 123


def test_disk_watch_keeps_the_peak(tmp_path):
    watch = runtime.DiskWatch(tmp_path, interval=0.02)
    assert watch.stop() is None                          # never started
    watch.start()
    assert watch.running
    big = tmp_path / "big"
    big.write_bytes(b"z" * 5000)
    deadline = time.monotonic() + 10
    while watch.peak < 5000 and time.monotonic() < deadline:
        time.sleep(0.01)
    big.unlink()
    (tmp_path / "small").write_bytes(b"s" * 10)
    peak, now = watch.stop()
    assert (peak, now) == (5000, 10)
    assert not watch.running and watch.stop() is None
    assert not [t for t in threading.enumerate() if t.name == "gaepsi-disk-watch"]


def test_disk_report_per_pixel():
    line = runtime.disk_report("out/work", 2_000_000, 1_000_000, pixels=1000, frames=4)
    assert line == ("intermediates under out/work: peak 2.0 MB during the run (2000.00 B per frame "
                    "pixel), 1.0 MB left at the end (250.00 B per frame pixel per frame)")


def test_job_server_only_for_local_runs(monkeypatch):
    monkeypatch.delenv("GAEPSI_JOBSERVER", raising=False)
    assert runtime.JobServer.wanted(True) and not runtime.JobServer.wanted(False)
    assert not runtime.JobServer.wanted(True, {"GAEPSI_JOBSERVER": "off"})
    jobs = runtime.JobServer()
    jobs.start(local_exec=False)
    assert jobs.server is None and jobs.stop() is None


def test_job_server_start_and_stop(tmp_path, monkeypatch):
    monkeypatch.delenv(jobserver.ENV, raising=False)
    jobs = runtime.JobServer()
    jobs.start(local_exec=True)
    try:
        path = os.environ[jobserver.ENV]
        proc = subprocess.run([sys.executable, "-m", "pipeline", "inspect", "no_such_file"],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "no_such_file" in proc.stderr
        assert "job server: inspect took" in proc.stderr        # it ran in the server
    finally:
        line = jobs.stop(str(tmp_path / "bench" / "jobserver.json"))
    assert line.startswith("job server: 1 job(s) started warm, ")
    assert json.loads((tmp_path / "bench" / "jobserver.json").read_text())["inspect"]["commands"] == 1
    assert jobserver.ENV not in os.environ and not os.path.exists(path)
    assert jobs.stop() is None


class _Scheduler:
    """The shape of Snakemake 9's JobScheduler that the patch relies on."""

    def __init__(self):
        self._open_jobs = threading.Semaphore(0)
        self.calls = 0

    def _schedule_reevalutation(self, delay):
        self.calls += 1


def test_one_pending_reevaluation():
    class Scheduler(_Scheduler):
        pass

    assert runtime.one_pending_reevaluation(Scheduler)
    assert not runtime.one_pending_reevaluation(Scheduler)     # once only
    sched = Scheduler()
    for _ in range(50):                                         # one timer, not fifty
        sched._schedule_reevalutation(0.05)
    assert sched.calls == 0
    assert sched._open_jobs.acquire(timeout=5)
    assert not sched._open_jobs.acquire(timeout=0.2)            # released once
    sched._schedule_reevalutation(0.01)                         # fired: the next one schedules
    assert sched._open_jobs.acquire(timeout=5)


def test_one_pending_reevaluation_leaves_an_unexpected_scheduler():
    class Other:
        def _schedule_reevalutation(self, delay, extra):
            pass

    original = Other._schedule_reevalutation
    assert not runtime.one_pending_reevaluation(Other)
    assert Other._schedule_reevalutation is original
    assert not runtime.one_pending_reevaluation(type("NoMethod", (), {}))


def test_one_pending_reevaluation_fits_the_installed_snakemake():
    """The private method is as the patch expects in the Snakemake the project installs."""
    code = ("from pipeline import runtime; from snakemake.scheduling.job_scheduler import JobScheduler as J; "
            "print(runtime.one_pending_reevaluation(), J._schedule_reevalutation._gaepsi_one_pending)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.split() == ["True", "True"], out.stderr


class _Plan:
    def __init__(self, out):
        self.out = str(out)
        self.names = ["a", "b"]
        self.height, self.width = 10, 20
        self.huge = False
        self.budget = SimpleNamespace(report=lambda n, in_flight=None: f"plan: {n} frames")

    def bench(self, rule, key):
        return f"{self.out}/benchmarks/{rule}/{key}.tsv"


def test_run_hooks(tmp_path, monkeypatch):
    monkeypatch.setenv("GAEPSI_JOBSERVER", "off")
    # the start's sweep of dead job servers' folders looks in a temporary directory of its own:
    # on a shared machine /tmp holds other runs' leftovers (whose removal is tested in the fault suite)
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    out = tmp_path / "out"
    err = io.StringIO()
    workflow = SimpleNamespace(is_main_process=True, local_exec=True, dryrun=False)
    run = runtime.Run(workflow, _Plan(out), err=err)
    run.parsed()
    assert err.getvalue() == "plan: 2 frames\n"
    run.start()
    try:
        assert (out / LOCK_NAME).exists()
        holder = subprocess.run([sys.executable, "-c", f"from pipeline.lock import check_free; check_free({str(out)!r})"],
                                capture_output=True, text=True, timeout=60)
        assert holder.returncode != 0 and "in use by another run" in holder.stderr
        (out / "work").mkdir()
        (out / "work" / "x").write_bytes(b"x" * 400)
        run.finish()
    finally:
        release(out)
    assert err.getvalue().splitlines()[-1].startswith(f"intermediates under {out}/work: peak 0.0 MB")
    assert "(2.00 B per frame pixel)" in err.getvalue()
    check_free(out)


def test_run_hooks_do_nothing_in_a_job_process(tmp_path):
    err = io.StringIO()
    workflow = SimpleNamespace(is_main_process=False, local_exec=False, dryrun=False)
    run = runtime.Run(workflow, _Plan(tmp_path / "out"), err=err)
    run.parsed()
    assert err.getvalue() == ""                          # no estimate, no patch
    run.start()
    assert not (tmp_path / "out" / LOCK_NAME).exists()   # the main process holds the lock
    assert run.jobs.server is None                       # nor a job server: not local
    run.finish()
