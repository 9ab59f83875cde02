# raster: remapped particles -> float maps (mass and mass-weighted means) of the full frame.


rule raster:
    input:
        particles=work("particles"),
        scene=SCENE,
    output:
        work("maps.exr"),
    params:
        shape=SHAPE,
        accuracy=config["accuracy"],
        kernel=KERNEL_OPTION,
    threads: THREADS
    conda:
        ENV
    log:
        log("raster"),
    benchmark:
        bench("raster")
    resources:
        mem_mb=lambda wc, input: 500 + 2 * input.size_mb + FRAME_MB * MAP_CHANNELS,
    shell:
        "pipeline raster {input.particles:q} --scene {input.scene:q} --shape {params.shape}"
        " --accuracy {params.accuracy:q} {params.kernel} --threads {threads} --out {output:q}"
        " > {log:q} 2>&1"


# huge (config huge.enabled): one MPI job per frame renders it straight from the snapshot into
# its Deep Zoom pyramid, each rank a horizontal stripe (pipeline huge; docs/scaling.md), in place
# of remap ... pyramid. Launched by resources.mpi: mpiexec here, srun on Slurm (profiles/slurm),
# which also asks sbatch for `tasks` ranks of `cpus_per_task` threads each. The reference frame's
# job also writes the normalisation limits every other frame's job then uses.

if HUGE:

    ruleorder: huge_reference > huge

    rule huge_reference:
        input:
            snapshot=SNAPSHOT_FILES.get(REFERENCE, []),
            scene=SCENE,
        output:
            dzi=pyramid(REFERENCE),
            tiles=directory(pyramid_tiles(REFERENCE)),
            report=huge_report(REFERENCE),
            limits=LIMITS,
        params:
            path=lambda wc: SNAPSHOTS[REFERENCE],
            options=HUGE_OPTIONS,
            box=f"--box {BOX_OVERRIDE}" if BOX_OVERRIDE else "",
        threads: HUGE_RANKS * THREADS
        conda:
            ENV
        log:
            log("huge", REFERENCE),
        benchmark:
            bench("huge", REFERENCE)
        resources:
            mpi="mpiexec",
            tasks=HUGE_RANKS,
            cpus_per_task=THREADS,
            mem_mb_per_cpu=HUGE_MEM_PER_RANK,
        shell:
            "{resources.mpi} -n {resources.tasks} pipeline huge {params.path:q}"
            " --scene {input.scene:q} {params.options} {params.box} --limits-out {output.limits:q}"
            " --report {output.report:q} --out {output.dzi:q} > {log:q} 2>&1"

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
        threads: HUGE_RANKS * THREADS
        conda:
            ENV
        log:
            log("huge"),
        benchmark:
            bench("huge")
        resources:
            mpi="mpiexec",
            tasks=HUGE_RANKS,
            cpus_per_task=THREADS,
            mem_mb_per_cpu=HUGE_MEM_PER_RANK,
        shell:
            "{resources.mpi} -n {resources.tasks} pipeline huge {params.path:q}"
            " --scene {input.scene:q} {params.options} {params.box} {params.limits}"
            " --report {output.report:q} --out {output.dzi:q} > {log:q} 2>&1"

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
            frame_meta_json(params.path, output[0])
            shell("echo {output} > {log:q}")
