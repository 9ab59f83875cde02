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
NAMES = PLAN.names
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
