# pyramid: one frame -> its static Deep Zoom pyramid (built from stripes of the frame; the
# `.dzi` descriptor is written last, so it marks a finished pyramid).

import math


rule pyramid:
    input:
        frame(),
    output:
        dzi=pyramid(),
        tiles=directory(pyramid_tiles()),
    params:
        tile_size=PYR["tile_size"],
        overlap=PYR["overlap"],
        format=PYR["format"],
    threads: THREADS
    priority: lambda wc: PLAN.priority("pyramid", wc.snap)
    conda:
        ENV
    log:
        log("pyramid"),
    benchmark:
        bench("pyramid")
    resources:
        mem_mb=BUDGET.mem_mb("pyramid"),
    shell:
        "pipeline pyramid {input:q} --out {output.dzi:q} --tile-size {params.tile_size}"
        " --overlap {params.overlap} --format {params.format} --threads {threads}"
        " > {log:q} 2>&1"
