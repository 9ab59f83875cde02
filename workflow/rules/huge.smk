# huge (config huge.enabled): one MPI job per frame renders it straight from the snapshot into
# its Deep Zoom pyramid, each rank a horizontal stripe (pipeline huge; docs/scaling.md), in place
# of remap ... pyramid (the Snakefile includes this file instead of theirs). Launched by
# resources.mpi: mpiexec here, srun on Slurm (profiles/slurm), which also asks sbatch for `tasks`
# ranks of `cpus_per_task` threads each. The reference frame's job (huge_reference) also writes
# the normalisation limits every other frame's job then uses.

HUGE_OPTIONS = " ".join([
    f"--shape {SHAPE}", f"--matrix {q(MATRIX_TEXT)}", REGION_ARGS,
    f"--accuracy {q(config['accuracy'])}",
    f"--tile-size {PYR['tile_size']}", f"--overlap {PYR['overlap']}", f"--format {PYR['format']}",
    f"--threads {THREADS}", f"--balance {config['huge']['balance']}", KERNEL_OPTION])


rule huge:
    input:
        snapshot=lambda wc: SNAPSHOT_FILES[wc.snap],
        scene=SCENE,
        limits=[LIMITS] if REFERENCE else [],
    output:
        dzi=pyramid(),
        tiles=directory(pyramid_tiles()),
        report=huge_report(),
    params:
        path=lambda wc: SNAPSHOTS[wc.snap],
        options=HUGE_OPTIONS,
        box=f"--box {BOX_OVERRIDE}" if BOX_OVERRIDE else "",
        limits=f"--limits {q(LIMITS)}" if REFERENCE else "",
    threads: config["huge"]["ranks"] * THREADS
    conda:
        ENV
    log:
        log("huge"),
    benchmark:
        bench("huge")
    resources:
        mpi="mpiexec",
        tasks=config["huge"]["ranks"],
        cpus_per_task=THREADS,
        mem_mb_per_cpu=config["huge"]["mem_mb_per_rank"],
    shell:
        "{resources.mpi} -n {resources.tasks} pipeline huge {params.path:q}"
        " --scene {input.scene:q} {params.options} {params.box} {params.limits}"
        " --report {output.report:q} --out {output.dzi:q} > {log:q} 2>&1"


if REFERENCE:

    ruleorder: huge_reference > huge

    use rule huge as huge_reference with:
        input:
            snapshot=SNAPSHOT_FILES[REFERENCE],
            scene=SCENE,
        output:
            dzi=pyramid(REFERENCE),
            tiles=directory(pyramid_tiles(REFERENCE)),
            report=huge_report(REFERENCE),
            limits=LIMITS,
        params:
            path=SNAPSHOTS[REFERENCE],
            limits=f"--limits-out {q(LIMITS)}",
        log:
            log("huge", REFERENCE),
        benchmark:
            bench("huge", REFERENCE)


localrules:
    frame_meta,


rule frame_meta:
    """What remap's meta.json tells the Time Machine (redshift, time, extent), from the header."""
    input:
        lambda wc: SNAPSHOT_FILES[wc.snap],
    output:
        meta(),
    params:
        path=lambda wc: SNAPSHOTS[wc.snap],
    log:
        log("frame_meta"),
    benchmark:
        bench("frame_meta")
    run:
        from pipeline.plan import write_frame_meta

        write_frame_meta(params.path, MATRIX, output[0], box=BOX_OVERRIDE, region=REGION)
        shell("echo {output} > {log:q}")
