# gaepsi-pipeline workflow: snapshots -> remap -> raster -> colormap -> composite -> pyramid
# (per frame), video (per level and video-tile row, across all frames), timemachine (once).
#
#   snakemake --profile profiles/default                 # local cores (the demo config)
#   snakemake --profile profiles/slurm                   # a Slurm cluster
#   snakemake --profile profiles/default --configfile my.yaml
#
# docs/workflow.md explains the config keys, the profiles and reruns of failed frames.

import os

from snakemake.utils import min_version, validate

min_version("9.0")


# The default config is the embedded demo. A --configfile of yours replaces it (it is not merged
# into the demo's keys); --config KEY=VALUE overrides single keys of either.
if not workflow.overwrite_configfiles:

    configfile: os.path.join(workflow.basedir, "config", "config.yaml")



from pipeline.configcheck import validate as check_config
from pipeline.errors import one_line_errors

# Bounded, finite numbers, string keys (what the schema cannot say), then the schema, an error as
# one line naming the key (and for a typo the nearest valid key); Snakemake's validate then fills
# in the schema's defaults.
with one_line_errors():
    check_config(config, os.path.join(workflow.basedir, "workflow/schemas/config.schema.yaml"))
validate(config, "workflow/schemas/config.schema.yaml")

# Jobs run the `pipeline` command of the Python that runs Snakemake (pipeline/runtime.py); PATH
# goes to jobs on other machines too.
envvars:
    "PATH",


from pipeline import runtime

runtime.python_first_on_path()


include: "workflow/rules/common.smk"

with one_line_errors():
    RUN = runtime.Run(workflow, PLAN)
    # The main process: the output lock (a second run on this output stops here, before its DAG
    # reads the first one's files; a killed run's stale Snakemake lock is removed once none of its
    # processes is alive), the disk and memory estimate, the scheduler's one pending timer.
    RUN.parsed()

# frames done / total with rate and ETA on the run's stderr (a frame is done with its pyramid),
# through Snakemake's logger, so that a line never lands inside one of Snakemake's own
from snakemake.logging import logger

from pipeline.progress import FrameWatch

FRAMES = FrameWatch({name: [pyramid(name)] for name in PLAN.names}, say=logger.info)


onstart:
    # One onstart per workflow (a second would replace this one). One run per output folder,
    # from any working directory (pipeline/lock.py); then the intermediates' disk watch and,
    # for local jobs, the job server that makes their start cheap (pipeline/runtime.py).
    with one_line_errors():
        RUN.start()
    FRAMES.start()


include: "workflow/rules/snapshots.smk"

# Each frame's still pyramid: by the per-frame stages, or in huge mode (config huge.enabled) by
# one MPI job per frame straight from the snapshot (docs/workflow.md).
if PLAN.huge:

    include: "workflow/rules/huge.smk"

else:

    include: "workflow/rules/remap.smk"
    include: "workflow/rules/raster.smk"
    include: "workflow/rules/colormap.smk"
    include: "workflow/rules/composite.smk"
    include: "workflow/rules/pyramid.smk"


include: "workflow/rules/video.smk"
include: "workflow/rules/timemachine.smk"


wildcard_constraints:
    snap=r"[^/]+",
    level=r"\d+",
    row=r"\d+",


rule all:
    """The Time Machine (its tm.json and viewer) and every frame's still pyramid, metadata and
    (but in huge mode) frame PNG: a frame output deleted is made again with its chain."""
    default_target: True
    input:
        rules.timemachine.output,
        [pyramid(name) for name in PLAN.names],
        [meta(name) for name in PLAN.names],
        [] if PLAN.huge else [frame_image(name) for name in PLAN.names],


onsuccess:
    FRAMES.stop()
    RUN.finish()


onerror:
    FRAMES.stop()
    RUN.finish()
