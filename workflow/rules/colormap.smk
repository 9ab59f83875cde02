# colormap: float maps -> straight-alpha RGBA layers (uint16 planes, stripe by stripe). The cross-frame rule `limits` fixes the
# normalisation of the scene's reference-normalised layers from one snapshot's maps (the paper's
# E5 rule: the last snapshot), so that the animation does not flicker.

if REFERENCE:

    rule limits:
        input:
            maps=work("maps.exr", REFERENCE),
            scene=SCENE,
        output:
            LIMITS,
        conda:
            ENV
        log:
            log("limits", "limits"),
        benchmark:
            bench("limits", "limits")
        resources:
            mem_mb=500 + FRAME_MB * MAP_CHANNELS,
        shell:
            "pipeline limits {input.maps:q} --scene {input.scene:q} --out {output:q} > {log:q} 2>&1"


rule colormap:
    input:
        maps=work("maps.exr"),
        scene=SCENE,
        limits=[LIMITS] if REFERENCE else [],
    output:
        directory(work("layers")),
    params:
        limits=f"--limits {q(LIMITS)}" if REFERENCE else "",
    threads: THREADS
    conda:
        ENV
    log:
        log("colormap"),
    benchmark:
        bench("colormap")
    resources:
        mem_mb=1000,  # stripes (docs/stages.md, colormap); percentile limits: + 16 B per pixel
    shell:
        "pipeline colormap {input.maps:q} --scene {input.scene:q} {params.limits}"
        " --threads {threads} --out {output:q} > {log:q} 2>&1"
