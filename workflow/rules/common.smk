# Shared by every file in workflow/rules: the plan (pipeline/plan.py — the snapshots, the
# frame geometry, the Time Machine layout and the path of every file between stages), bound to
# the short names the rules use. The plan is built once, when Snakemake reads the workflow, and
# refuses bad input (pipeline.errors.InputError naming the key or file) before any job starts.
# Nothing here runs in a job.
#
# `workflow.is_main_process` is the one branch: the process that builds the DAG checks every
# snapshot's header; a job process (the Slurm executor re-reads the Snakefile inside every job)
# reads the first header only, to know the geometry the main process has checked already.

import os
import re
import shlex
import sys

from pipeline.plan import Plan

# Jobs run the `pipeline` command of the Python that runs Snakemake (the project's .venv),
# whether or not that environment is activated: its bin/ goes first on the jobs' PATH (Slurm
# jobs inherit it too: sbatch exports the environment). --sdm conda puts ENV's first instead.
envvars:
    "PATH",


os.environ["PATH"] = os.pathsep.join([os.path.dirname(sys.executable), os.environ.get("PATH", "")])
ENV = "../envs/pipeline.yaml"


def q(value):
    """Shell-quote a value for a rule's shell command."""
    return shlex.quote(str(value))


PLAN = Plan(config, check_headers=workflow.is_main_process)

# config kernel: the raster's SPH kernel where it overrides the snapshot's own (raster, huge).
KERNEL_OPTION = f"--kernel {q(config['kernel'])}" if config.get("kernel") else ""

OUT = PLAN.out
SCENE = PLAN.scene_path
SCENE_SPEC = PLAN.scene
PLAN_ONLY = PLAN.without_files
BOX_OVERRIDE = PLAN.box_override
HUGE = PLAN.huge
THREADS = PLAN.threads
PYR = PLAN.pyramid_config
TM = PLAN.tm
SYNTHETIC = PLAN.synthetic
SNAPSHOTS = PLAN.snapshots  # name -> snapshot path (as `pipeline.snapshot.open` takes it)
SNAPSHOT_FILES = PLAN.snapshot_files
NAMES = PLAN.names  # the frames, in time order (config frames adds interpolated ones)
SNAPSHOT_NAMES = PLAN.snapshot_names  # the snapshots, in time order
INTERPOLATED = PLAN.interpolated  # name -> pipeline.plan.Frame of each interpolated frame
snapshot_input = PLAN.snapshot_input
BOX = PLAN.box
MATRIX = PLAN.matrix
MATRIX_TEXT = PLAN.matrix_text
REGION, REGION_ARGS = PLAN.region, PLAN.region_args  # config region (docs/remap.md)
HEIGHT, WIDTH = PLAN.height, PLAN.width
SHAPE = PLAN.shape
REFERENCE = PLAN.reference  # the snapshot the reference-normalised layers' limits come from
LIMITS = PLAN.limits
FRAME_MB = PLAN.frame_mb
MAP_CHANNELS = PLAN.map_channels
LAYERS = PLAN.layers
VIDEO_ROWS, DATASET = PLAN.video_rows, PLAN.dataset
VIDEO_SIZE = PLAN.video_size
VIDEO_THREADS = TM["encoders"]
TM_DIR = PLAN.tm_dir
FRAME_LIST = PLAN.frame_list

# the paths of the files between stages (docs/stages.md)
work = PLAN.work
frame = PLAN.frame
log = PLAN.log
bench = PLAN.bench
pyramid = PLAN.pyramid
pyramid_tiles = PLAN.pyramid_tiles
meta = PLAN.meta
meta_input = PLAN.meta_input
huge_report = PLAN.huge_report
tm_row = PLAN.tm_row

# --- disk and memory (pipeline/budget.py; docs/workflow.md, "Disk and memory") ----------------
# Intermediates are temp() unless config `keep` names them: Snakemake deletes each once every
# job that reads it is done. The estimate is printed when the DAG is built (also by -n).
KEEP = PLAN.keep
BUDGET = PLAN.budget


def input_mb(paths):
    """MiB of the files at ``paths`` (a folder: the files in it; a missing one: 0), for a job's
    mem_mb. A stat per file: Snakemake re-evaluates the resources of every ready job in every
    scheduling round, where ``input.size_mb`` costs milliseconds a job (bench/many_frames_bench.py)."""
    total = 0
    for path in paths:
        try:
            if os.path.isdir(path):
                with os.scandir(path) as entries:
                    total += sum(e.stat().st_size for e in entries if e.is_file())
            else:
                total += os.stat(path).st_size
        except FileNotFoundError:
            pass
    return total / 2**20


def intermediate(path, kind):
    """A per-frame intermediate output: kept if config keep names its kind, else temp()."""
    return path if kind in KEEP else temp(path)


if workflow.is_main_process:
    print(BUDGET.report(len(NAMES)), file=sys.stderr)


_DISK = {"peak": 0, "stop": None}


def _work_bytes():
    """Bytes under OUT/work (the intermediates) now."""
    total = 0
    for root, _, files in os.walk(f"{OUT}/work"):
        for name in files:
            try:
                total += os.stat(os.path.join(root, name)).st_size
            except FileNotFoundError:
                pass
    return total


def _sample_disk():
    while not _DISK["stop"].wait(2.0):
        _DISK["peak"] = max(_DISK["peak"], _work_bytes())


def disk_watch_start():
    """onstart: sample the intermediates' size every 2 s for the peak (a daemon thread)."""
    import threading

    _DISK["stop"] = threading.Event()
    _DISK["peak"] = _work_bytes()
    threading.Thread(target=_sample_disk, daemon=True).start()


def disk_watch_report():
    """onsuccess/onerror: the intermediates' peak during the run and what is left, per pixel."""
    if _DISK["stop"] is None:
        return
    _DISK["stop"].set()
    now = _work_bytes()
    peak = max(_DISK["peak"], now)
    px = HEIGHT * WIDTH
    print(f"intermediates under {OUT}/work: peak {peak / 1e6:.1f} MB during the run "
          f"({peak / px:.2f} B per frame pixel), {now / 1e6:.1f} MB left at the end "
          f"({now / px / max(1, len(NAMES)):.2f} B per frame pixel per frame)", file=sys.stderr)


# --- job start (pipeline/jobserver.py; docs/workflow.md, "Job start") ------------------------
# Local jobs hand their command to one warm process with the stages imported, which forks it:
# each job is still its rule's shell command, log and exit status, without ~1 s of imports.
# Not for jobs on other machines (Slurm), nor with GAEPSI_JOBSERVER=off.
_JOBS = {"server": None}


def job_server_start():
    """onstart: start the job server when this process runs the jobs itself."""
    if not workflow.local_exec or os.environ.get("GAEPSI_JOBSERVER") == "off":
        return
    from pipeline.jobserver import start

    _JOBS["server"] = start()


def job_server_stop():
    """onsuccess/onerror: stop it (a job still running is sent SIGTERM)."""
    if _JOBS["server"] is not None:
        stats = _JOBS["server"].stop(bench("jobserver", "jobserver").replace(".tsv", ".json"))
        _JOBS["server"] = None
        print(f"job server: {sum(s['commands'] for s in stats.values())} job(s) started warm, "
              f"{sum(s['cpu_seconds'] for s in stats.values()):.1f} CPU s in them", file=sys.stderr)


# --- one pending re-evaluation timer (snakemake/snakemake#3804) ------------------------------
# Snakemake 9's scheduler ends every round that leaves ready jobs waiting with a new 1 s
# threading.Timer (the job rate limiter's re-evaluation), and each timer's round starts another:
# the timers never stop while jobs wait for cores, one more chain per finished job, so with
# hundreds of waiting frames the main process runs thousands of rounds a second (its threads
# and CPU grow with the jobs done; bench/many_frames_bench.py). One pending timer gives the same
# re-evaluation. Only where the private method is as expected; otherwise Snakemake is unchanged.
def _one_pending_reevaluation():
    import inspect
    import threading

    try:
        from snakemake.scheduling.job_scheduler import JobScheduler
    except ImportError:
        return
    original = getattr(JobScheduler, "_schedule_reevalutation", None)
    if original is None or list(inspect.signature(original).parameters) != ["self", "delay"]:
        return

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

    JobScheduler._schedule_reevalutation = schedule_reevaluation


if workflow.is_main_process:
    _one_pending_reevaluation()
