# pyramid: one frame -> its static Deep Zoom pyramid (built from stripes of the frame; the
# `.dzi` descriptor is written last, so it marks a finished pyramid).

import math


rule pyramid:
    input:
        frame_image(),
    output:
        dzi=pyramid(),
        tiles=directory(pyramid_tiles()),
    params:
        tile_size=PLAN.pyramid_config["tile_size"],
        overlap=PLAN.pyramid_config["overlap"],
        format=PLAN.pyramid_config["format"],
    threads: PLAN.threads
    priority: lambda wc: PLAN.priority("pyramid", wc.snap)
    conda:
        ENV
    log:
        log("pyramid"),
    benchmark:
        bench("pyramid")
    resources:
        mem_mb=PLAN.budget.mem_mb("pyramid"),
        runtime=time_limit("pyramid"),
    shell:
        "pipeline pyramid {input:q} --out {output.dzi:q} --tile-size {params.tile_size}"
        " --overlap {params.overlap} --format {params.format} --threads {threads}"
        " > {log:q} 2>&1"
