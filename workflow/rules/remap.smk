# remap: one snapshot -> its particles in the cuboid, only the types and fields the scene needs.


rule remap:
    input:
        # planning without the files (plan.without_files) only names them
        snapshot=lambda wc: PLAN.snapshot_input(wc.snap),
        scene=PLAN.scene_path,
        # no frame but the reference starts before the limits exist (its colormap would wait
        # for them, its intermediates on disk): an order only (ancient: its time is not looked at)
        gate=lambda wc: [ancient(PLAN.limits)] if PLAN.reference and wc.snap != PLAN.reference else [],
    output:
        intermediate(directory(work("particles")), "particles"),
    params:
        path=lambda wc: PLAN.snapshots[wc.snap],
        matrix=PLAN.matrix_text,
        opens=PLAN.open_options,
        region=f" {PLAN.region_args}" if PLAN.region_args else "",
    conda:
        ENV
    log:
        log("remap"),
    benchmark:
        bench("remap")
    threads: PLAN.threads
    priority: lambda wc: PLAN.priority("remap", wc.snap)
    resources:
        mem_mb=lambda wc: PLAN.budget.mem_mb("remap", input_mb(PLAN.snapshot_files[wc.snap])),
        runtime=time_limit("remap"),
    shell:
        "pipeline remap {params.path:q} --scene {input.scene:q} --matrix {params.matrix:q}"
        " --threads {threads} {params.opens}{params.region} --out {output:q} > {log:q} 2>&1"
