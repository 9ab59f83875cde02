# composite: RGBA layers stacked over black, point/circle layers drawn from the particles -> frame.


rule composite:
    input:
        layers=work("layers"),
        particles=work("particles"),
        scene=SCENE,
    output:
        frame(),
    threads: THREADS
    conda:
        ENV
    log:
        log("composite"),
    benchmark:
        bench("composite")
    resources:
        mem_mb=1000,  # stripes; the point layers' particles are memory-mapped
    shell:
        "pipeline composite {input.layers:q} --particles {input.particles:q}"
        " --scene {input.scene:q} --threads {threads} --out {output:q} > {log:q} 2>&1"
