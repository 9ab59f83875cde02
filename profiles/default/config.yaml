# Local execution on this machine's cores: `snakemake --profile profiles/default [--cores N]`.
cores: all
printshellcmds: true
rerun-incomplete: true
keep-going: true
# Many small jobs (docs/workflow.md, "Job start"): the greedy scheduler (the ILP one solves a
# problem per scheduling round), and run: jobs (frame_meta, frame_list) in a thread of this
# process rather than each in a new Snakemake process that reads the whole workflow again.
scheduler: greedy
force-use-threads: true
