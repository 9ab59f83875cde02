# colormap: float maps -> straight-alpha RGBA layers (uint16 planes), stripe by stripe. The
# cross-frame rule `limits` fixes the normalisation of the scene's reference-normalised layers
# from one snapshot's maps (the paper's E5 rule: the last snapshot), so that the animation does
# not flicker.

if PLAN.reference:

    rule limits:
        input:
            maps=work("maps.exr", PLAN.reference),
            scene=PLAN.scene_path,
        output:
            PLAN.limits,
        conda:
            ENV
        log:
            log("limits", "limits"),
        benchmark:
            bench("limits", "limits")
        priority: PLAN.priority("limits")
        resources:
            mem_mb=PLAN.budget.mem_mb("limits"),
            runtime=time_limit("limits", key=lambda wc: None),
        shell:
            "pipeline limits {input.maps:q} --scene {input.scene:q} --out {output:q} > {log:q} 2>&1"


rule colormap:
    input:
        maps=work("maps.exr"),
        scene=PLAN.scene_path,
        limits=[PLAN.limits] if PLAN.reference else [],
    output:
        intermediate(directory(work("layers")), "layers"),
    params:
        limits=f"--limits {q(PLAN.limits)}" if PLAN.reference else "",
    threads: PLAN.threads
    priority: lambda wc: PLAN.priority("colormap", wc.snap)
    conda:
        ENV
    log:
        log("colormap"),
    benchmark:
        bench("colormap")
    resources:
        mem_mb=PLAN.budget.mem_mb("colormap"),
        runtime=time_limit("colormap"),
    shell:
        "pipeline colormap {input.maps:q} --scene {input.scene:q} {params.limits}"
        " --threads {threads} --out {output:q} > {log:q} 2>&1"
