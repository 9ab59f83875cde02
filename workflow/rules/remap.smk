# remap: one snapshot -> its particles in the cuboid, only the types and fields the scene needs.


rule remap:
    input:
        # planning without the files (plan.without_files) only names them
        snapshot=lambda wc: snapshot_input(wc.snap),
        scene=SCENE,
    output:
        intermediate(directory(work("particles")), "particles"),
    params:
        path=lambda wc: SNAPSHOTS[wc.snap],
        matrix=MATRIX_TEXT,
        box=f"--box {BOX_OVERRIDE}" if BOX_OVERRIDE else "",
        region=f" {REGION_ARGS}" if REGION_ARGS else "",
    conda:
        ENV
    log:
        log("remap"),
    benchmark:
        bench("remap")
    resources:
        mem_mb=lambda wc: BUDGET.mem_mb("remap", input_mb(SNAPSHOT_FILES[wc.snap])),
    shell:
        "pipeline remap {params.path:q} --scene {input.scene:q} --matrix {params.matrix:q}"
        " {params.box}{params.region} --out {output:q} > {log:q} 2>&1"
