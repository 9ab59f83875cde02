# A Slurm cluster through snakemake-executor-plugin-slurm 2.x:
#   snakemake --profile profiles/slurm
# Each job is one sbatch job (its cpus-per-task = the rule's threads, --mem = its mem_mb);
# the huge (MPI) rule asks for `tasks` and launches `pipeline huge` with srun.
executor: slurm
jobs: 100
printshellcmds: true
rerun-incomplete: true
keep-going: true
latency-wait: 30
# A job lost with its node (NODE_FAIL), or killed at its time limit: Snakemake deletes what it
# may have left and submits it again, up to twice (attempt 2, 3), on the nodes Slurm still has
# (the plugin also excludes the failed node). Slurm must not requeue the job itself as well:
# both copies would run at once and write the same outputs.
retries: 2
slurm-no-requeue: true
# Job states: the plugin asks sacct where the cluster keeps accounting (slurmdbd), as most do.
# On a cluster without it (tests/slurm), add `slurm-status-command: squeue` and raise MinJobAge
# above 3x the status-check interval. Jobs go to the user's default account.
slurm-no-account: true
slurm-keep-successful-logs: true
# Fewer, longer sbatch jobs: per frame, remap+raster run as one job and colormap+composite+
# pyramid as another (Snakemake group jobs; the limits rule sits between the two groups).
groups:
  remap: frame_maps
  raster: frame_maps
  colormap: frame_image
  composite: frame_image
  pyramid: frame_image
# Time limits (runtime, minutes) and memory (mem_mb) come from the plan, per job: the rules'
# resources (pipeline/budget.py; docs/scaling.md "Time limits"): 1.5 x the estimate of the
# job's commands from the frame's pixels, particles and videos, in whole minutes, times the
# attempt (a job killed at its limit, TIMEOUT, is retried with twice, then three times the
# time). A group job's estimate is its stretch of the chain, on the stretch's last rule.
# Set one here to override it: `set-resources: {raster: {runtime: 600}}`.
default-resources:
  mem_mb: 300   # rules without their own (timemachine): pipeline/budget.py BASE_MB
set-resources:
  # MPI: srun starts the ranks inside the job's allocation (--ntasks = huge.ranks); MPICH
  # (the mpich wheel) talks PMI-2 to Slurm. A rank lost (killed, out of memory, its node gone)
  # ends the whole step at once (--kill-on-bad-exit): the job fails and is retried, no rank
  # is left waiting for it.
  huge:
    mpi: "srun --mpi=pmi2 --kill-on-bad-exit=1"
  huge_reference:
    mpi: "srun --mpi=pmi2 --kill-on-bad-exit=1"
