# composite: RGBA layers stacked over black, point/circle layers drawn from the particles ->
# frame, stripe by stripe (8 bits dithered).


rule composite:
    input:
        layers=work("layers"),
        particles=work("particles"),
        scene=PLAN.scene_path,
    output:
        frame_image(),
    threads: PLAN.threads
    priority: lambda wc: PLAN.priority("composite", wc.snap)
    conda:
        ENV
    log:
        log("composite"),
    benchmark:
        bench("composite")
    resources:
        mem_mb=PLAN.budget.mem_mb("composite"),
        runtime=time_limit("composite"),
    shell:
        "pipeline composite {input.layers:q} --particles {input.particles:q}"
        " --scene {input.scene:q} --threads {threads} --out {output:q} > {log:q} 2>&1"
