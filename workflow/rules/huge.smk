# huge (config huge.enabled): one MPI job per frame renders it straight from the snapshot into
# its Deep Zoom pyramid, each rank a horizontal stripe (pipeline huge; docs/scaling.md), in place
# of remap ... pyramid (the Snakefile includes this file instead of theirs). Launched by
# resources.mpi: mpiexec here, srun on Slurm (profiles/slurm), which also asks sbatch for `tasks`
# ranks of `cpus_per_task` threads each. The reference frame's job (huge_reference) also writes
# the normalisation limits every other frame's job then uses.

HUGE_OPTIONS = " ".join([
    f"--shape {PLAN.shape}", f"--matrix {q(PLAN.matrix_text)}", PLAN.region_args,
    f"--accuracy {q(PLAN.accuracy)}",
    f"--tile-size {PLAN.pyramid_config['tile_size']}", f"--overlap {PLAN.pyramid_config['overlap']}",
    f"--format {PLAN.pyramid_config['format']}",
    f"--threads {PLAN.threads}", f"--balance {PLAN.huge_config['balance']}", PLAN.kernel_option])


rule huge:
    input:
        snapshot=lambda wc: PLAN.snapshot_input(wc.snap),   # its input record (pipeline/plan.py)
        scene=PLAN.scene_path,
        limits=[PLAN.limits] if PLAN.reference else [],
    output:
        dzi=pyramid(),
        tiles=directory(pyramid_tiles()),
        report=huge_report(),
    params:
        path=lambda wc: PLAN.snapshots[wc.snap],
        options=HUGE_OPTIONS,
        opens=PLAN.open_options,
        limits=f"--limits {q(PLAN.limits)}" if PLAN.reference else "",
    threads: PLAN.huge_config["ranks"] * PLAN.threads
    conda:
        ENV
    log:
        log("huge"),
    benchmark:
        bench("huge")
    resources:
        mpi="mpiexec",
        tasks=PLAN.huge_config["ranks"],
        cpus_per_task=PLAN.threads,
        mem_mb_per_cpu=PLAN.huge_config["mem_mb_per_rank"],
        # huge_reference (the same rule for the reference frame) has no wildcard
        runtime=time_limit("huge", key=lambda wc: getattr(wc, "snap", PLAN.reference)),
    shell:
        "{resources.mpi} -n {resources.tasks} pipeline huge {params.path:q}"
        " --scene {input.scene:q} {params.options} {params.opens} {params.limits}"
        " --report {output.report:q} --out {output.dzi:q} > {log:q} 2>&1"


if PLAN.reference:

    ruleorder: huge_reference > huge

    use rule huge as huge_reference with:
        input:
            snapshot=PLAN.snapshot_input(PLAN.reference),
            scene=PLAN.scene_path,
        output:
            dzi=pyramid(PLAN.reference),
            tiles=directory(pyramid_tiles(PLAN.reference)),
            report=huge_report(PLAN.reference),
            limits=PLAN.limits,
        params:
            path=PLAN.snapshots[PLAN.reference],
            limits=f"--limits-out {q(PLAN.limits)}",
        log:
            log("huge", PLAN.reference),
        benchmark:
            bench("huge", PLAN.reference)
