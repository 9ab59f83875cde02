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
