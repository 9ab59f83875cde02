"""What a workflow run does around its jobs, in Snakemake's main process: the Snakefile's parse,
``onstart``, ``onsuccess`` and ``onerror`` hooks call ``Run`` (workflow/rules/common.smk keeps
only the plan and the rules' input functions). Nothing here runs in a job.

* ``DiskWatch``: the intermediates' peak size under ``OUT/work``, sampled every 2 s, printed at
  the end per frame pixel (docs/workflow.md, "Disk and memory").
* ``JobServer``: the warm fork server of local runs (pipeline/jobserver.py; docs/workflow.md,
  "Job start"), started in onstart and stopped at the end with its counts. Local jobs get this
  process's pid in GAEPSI_RUN and stop when it ends (``jobserver.watch_run``: no orphans).
* ``one_pending_reevaluation``: Snakemake 9's scheduler keeps one pending re-evaluation timer
  instead of one more chain per finished job (snakemake/snakemake#3804).
* ``Run``: the three bound to one workflow and its ``pipeline.plan.Plan``.
"""
from __future__ import annotations

import inspect
import os
import sys
import threading


def python_first_on_path(python: str = sys.executable) -> None:
    """Jobs run the ``pipeline`` command of the Python that runs Snakemake (the project's .venv),
    whether or not that environment is activated: its bin/ goes first on the jobs' PATH (Slurm
    jobs inherit it too: sbatch exports the environment). ``--sdm conda`` puts its own first."""
    os.environ["PATH"] = os.pathsep.join([os.path.dirname(python), os.environ.get("PATH", "")])


# --- disk ------------------------------------------------------------------------------------

def tree_bytes(folder) -> int:
    """Bytes of the files under ``folder`` now (files vanishing meanwhile: skipped; none: 0)."""
    total = 0
    for root, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.stat(os.path.join(root, name)).st_size
            except FileNotFoundError:
                pass
    return total


class DiskWatch:
    """The peak size of ``folder`` while a run goes: ``start()`` samples it every ``interval``
    seconds in a daemon thread; ``stop()`` ends that and returns (peak, now) in bytes."""

    def __init__(self, folder, interval: float = 2.0):
        self.folder = str(folder)
        self.interval = interval
        self.peak = 0
        self._stop: threading.Event | None = None
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._stop is not None

    def start(self) -> None:
        self._stop = threading.Event()
        self.peak = tree_bytes(self.folder)
        self._thread = threading.Thread(target=self._sample, name="gaepsi-disk-watch", daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        stop = self._stop
        while not stop.wait(self.interval):
            self.peak = max(self.peak, tree_bytes(self.folder))

    def stop(self) -> tuple[int, int] | None:
        """(peak, now) bytes; None if it was never started (or is stopped already)."""
        if self._stop is None:
            return None
        self._stop.set()
        self._thread.join()
        self._stop = self._thread = None
        now = tree_bytes(self.folder)
        self.peak = max(self.peak, now)
        return self.peak, now


def disk_report(folder, peak: int, now: int, pixels: int, frames: int) -> str:
    """The line printed at the end of a run: the intermediates' peak and what is left."""
    return (f"intermediates under {folder}: peak {peak / 1e6:.1f} MB during the run "
            f"({peak / pixels:.2f} B per frame pixel), {now / 1e6:.1f} MB left at the end "
            f"({now / pixels / max(1, frames):.2f} B per frame pixel per frame)")


# --- job start -------------------------------------------------------------------------------

class JobServer:
    """The job server of a local run: ``start()`` unless the jobs run elsewhere or
    GAEPSI_JOBSERVER=off; ``stop(stats_out)`` returns the one-line count (None if none ran)."""

    def __init__(self):
        self.server = None

    @staticmethod
    def wanted(local_exec: bool, environ=os.environ) -> bool:
        """Local jobs only (not Slurm's, which run on other machines), and not when switched off."""
        return bool(local_exec) and environ.get("GAEPSI_JOBSERVER") != "off"

    def start(self, local_exec: bool) -> None:
        if self.server is None and self.wanted(local_exec):
            from .jobserver import start

            self.server = start()

    def stop(self, stats_out: str | None = None) -> str | None:
        """Stop the server (a command still running is sent SIGTERM); its counts as one line."""
        if self.server is None:
            return None
        stats = self.server.stop(stats_out)
        self.server = None
        return (f"job server: {sum(s['commands'] for s in stats.values())} job(s) started warm, "
                f"{sum(s['cpu_seconds'] for s in stats.values()):.1f} CPU s in them")


# --- one pending re-evaluation timer (snakemake/snakemake#3804) ------------------------------

def one_pending_reevaluation(scheduler_class=None) -> bool:
    """Patch Snakemake 9's ``JobScheduler._schedule_reevalutation`` to keep one pending timer.

    Snakemake 9's scheduler ends every round that leaves ready jobs waiting with a new 1 s
    ``threading.Timer`` (the job rate limiter's re-evaluation), and each timer's round starts
    another: the timers never stop while jobs wait for cores, one more chain per finished job, so
    with hundreds of waiting frames the main process runs thousands of rounds a second (its
    threads and CPU grow with the jobs done; bench/many_frames_bench.py). One pending timer gives
    the same re-evaluation. Only where the private method has the expected signature ``(self,
    delay)``; otherwise Snakemake is left unchanged. Returns whether it patched."""
    if scheduler_class is None:
        try:
            from snakemake.scheduling.job_scheduler import JobScheduler as scheduler_class
        except ImportError:
            return False
    original = getattr(scheduler_class, "_schedule_reevalutation", None)
    if original is None or getattr(original, "_gaepsi_one_pending", False):
        return False
    if list(inspect.signature(original).parameters) != ["self", "delay"]:
        return False

    def schedule_reevaluation(self, delay):
        lock = self.__dict__.setdefault("_gaepsi_timer_lock", threading.Lock())
        with lock:
            if self.__dict__.get("_gaepsi_timer_pending"):
                return
            self._gaepsi_timer_pending = True

        def fire():
            with lock:
                self._gaepsi_timer_pending = False
            self._open_jobs.release()

        timer = threading.Timer(delay, fire)
        timer.daemon = True
        timer.start()

    schedule_reevaluation._gaepsi_one_pending = True
    scheduler_class._schedule_reevalutation = schedule_reevaluation
    return True


# --- the run ---------------------------------------------------------------------------------

class Run:
    """One workflow run's hooks, bound to Snakemake's ``workflow`` object and the ``Plan``.

    ``parsed()`` when the Snakefile is read (the main process of a real run takes the output
    lock and removes a killed run's stale Snakemake lock: pipeline/lock.py; it prints the disk
    and memory estimate and patches the scheduler), ``start()`` in onstart (the output lock
    again, the disk watch, the job server), ``finish()`` in onsuccess and onerror."""

    def __init__(self, workflow, plan, err=sys.stderr):
        self.workflow = workflow
        self.plan = plan
        self.err = err
        self.disk = DiskWatch(f"{plan.out}/work")
        self.jobs = JobServer()

    @property
    def main_process(self) -> bool:
        return getattr(self.workflow, "is_main_process", True)

    def parsed(self) -> None:
        from .lock import hold_for_workflow

        hold_for_workflow(self.workflow, self.plan.out, err=self.err)
        if self.main_process:
            # incomplete intermediates, damaged final outputs, what `pipeline verify` flagged:
            # removed (said in a dry run), so that Snakemake makes them again (pipeline/repair.py)
            from . import repair
            from .lock import real_run

            repair.at_start(self.plan.out, dry_run=not real_run(self.workflow), err=self.err)
            # the job slots: --cores / threads here, --jobs on a cluster (profiles/slurm)
            wf = self.workflow
            local = getattr(wf, "local_exec", True)
            cores = getattr(wf, "cores", None)
            in_flight = None if self.plan.huge or not cores else self.plan.frames_in_flight(
                cores=cores, nodes=None if local else getattr(wf, "nodes", None))
            print(self.plan.budget.report(len(self.plan.names), in_flight), file=self.err)
            one_pending_reevaluation()

    def start(self) -> None:
        from .jobserver import RUN_ENV
        from .lock import hold_for_workflow

        hold_for_workflow(self.workflow, self.plan.out)
        local = getattr(self.workflow, "local_exec", False)
        if local and self.main_process:
            # no orphans: every local job (and the job server) stops when this process ends
            os.environ[RUN_ENV] = str(os.getpid())
        self.disk.start()
        self.jobs.start(local)

    def finish(self) -> None:
        from .jobserver import RUN_ENV

        if os.environ.get(RUN_ENV) == str(os.getpid()):
            del os.environ[RUN_ENV]
        line = self.jobs.stop(self.plan.bench("jobserver", "jobserver").replace(".tsv", ".json"))
        if line:
            print(line, file=self.err)
        sizes = self.disk.stop()
        if sizes is not None:
            print(disk_report(self.disk.folder, *sizes, self.plan.height * self.plan.width,
                              len(self.plan.names)), file=self.err)
