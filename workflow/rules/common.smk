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


# --- time limits (resources.runtime, minutes: pipeline/budget.py; docs/scaling.md "Time limits")
def time_limit(stage, key=lambda wc: wc.snap):
    """A rule's runtime resource: the plan's estimate for its job (Plan.runtime), times the
    attempt. Where the profile groups a stretch of a frame's chain into one Slurm job
    (Snakemake sums its rules' runtimes), that job's whole estimate is on the stretch's last
    rule, the one every such group job holds (a rerun of an earlier rule reruns the later
    ones), and the earlier rules ask for 0 minutes: Slurm limits are whole minutes, so one
    minute per rule would ask a small frame's group for several minutes it never uses."""
    def minutes(wildcards, attempt):
        stages = grouped_stretch(stage)
        if stages[-1] != stage:
            return 0
        return PLAN.runtime(stages, key(wildcards), attempt)
    return minutes


def grouped_stretch(stage):
    """The stages of the frame chain (Plan.FRAME_CHAIN) next to ``stage`` in its Snakemake
    group, ``stage`` included, in order; just ``stage`` when it is in no group."""
    chain = PLAN.FRAME_CHAIN
    groups = {r.name: r.group for r in workflow.rules}
    group = groups.get(stage)
    if group is None or stage not in chain:
        return [stage]
    i = j = chain.index(stage)
    while i > 0 and groups.get(chain[i - 1]) == group:
        i -= 1
    while j + 1 < len(chain) and groups.get(chain[j + 1]) == group:
        j += 1
    return list(chain[i:j + 1])


def intermediate(path, kind):
    """A per-frame intermediate output: kept if config keep names its kind, else temp()."""
    return path if kind in PLAN.keep else temp(path)
