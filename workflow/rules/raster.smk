# raster: remapped particles -> float maps (mass and mass-weighted means) of the full frame,
# rendered and written band by band.


rule raster:
    input:
        particles=work("particles"),
        scene=PLAN.scene_path,
    output:
        intermediate(work("maps.exr"), "maps"),
    params:
        shape=PLAN.shape,
        accuracy=PLAN.accuracy,
        kernel=PLAN.kernel_option,
    threads: PLAN.threads
    priority: lambda wc: PLAN.priority("raster", wc.snap)
    conda:
        ENV
    log:
        log("raster"),
    benchmark:
        bench("raster")
    resources:
        mem_mb=lambda wc: PLAN.budget.mem_mb("raster", input_mb([work("particles", wc.snap)])),
        runtime=time_limit("raster"),
    shell:
        "pipeline raster {input.particles:q} --scene {input.scene:q} --shape {params.shape}"
        " --accuracy {params.accuracy:q} {params.kernel} --threads {threads} --out {output:q}"
        " > {log:q} 2>&1"
