# Shared by every file in workflow/rules: the plan (pipeline/plan.py — the snapshots, the
# frame geometry, the Time Machine layout and the path of every file between stages) and the
# rules' input functions. The plan is built once, when Snakemake reads the workflow, and refuses
# bad input (pipeline.errors.InputError naming the key or file) before any job starts. The rules
# read every setting through PLAN (PLAN.threads, PLAN.accuracy, ...), never config directly. What
# a run does around its jobs (the output lock, disk watch, job server) is pipeline/runtime.py's.
# Nothing here runs in a job.
#
# `workflow.is_main_process` is the one branch: the process that builds the DAG checks every
# snapshot's header; a job process (the Slurm executor re-reads the Snakefile inside every job)
# reads the first header only, to know the geometry the main process has checked already.

import os
import re
import shlex

from pipeline.budget import BASE_MB   # a job's own memory, for the rules outside the plan's budget
from pipeline.errors import one_line_errors
from pipeline.plan import Plan

ENV = "../envs/pipeline.yaml"


def q(value):
    """Shell-quote a value for a rule's shell command."""
    return shlex.quote(str(value))


# Relative paths in a config (its scene) are found from the working directory, then the config
# file's folder, then the checkout (pipeline.scene.find).
CONFIG_DIRS = [os.path.dirname(os.path.abspath(f)) for f in workflow.configfiles]

with one_line_errors():  # an InputError: one line "error: <where>: <message>", exit 1
    PLAN = Plan(config, check_headers=workflow.is_main_process, bases=CONFIG_DIRS)

# the paths of the files between stages (docs/stages.md)
work = PLAN.work
frame_image = PLAN.frame_image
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
    return path if kind in PLAN.keep else temp(path)
