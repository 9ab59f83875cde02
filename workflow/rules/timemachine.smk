# timemachine: every video row plus the frames' metadata -> tm.json, r.json and the viewer.


rule timemachine:
    input:
        videos=[tm_row(level, row) for level, row in PLAN.video_rows],
        frames=PLAN.frame_list,
        # the frames' meta.json (in remap's particles folders, or frame_meta's in huge mode)
        meta=[meta_input(name) for name in PLAN.names],
    output:
        tm=f"{PLAN.tm_dir}/tm.json",
        viewer=f"{PLAN.tm_dir}/index.html",
    params:
        video_size=PLAN.video_size,
        stride=PLAN.tm["tile_stride"],
        fps=PLAN.tm["fps"],
        crf=PLAN.tm["crf"],
        label=PLAN.tm["label"],
        title=PLAN.tm["title"],
        dataset=PLAN.dataset,
        out=lambda wc, output: os.path.dirname(output.tm),
        still=pyramid(snap=PLAN.names[-1]),
        meta=[meta(name) for name in PLAN.names],
    conda:
        ENV
    log:
        log("timemachine", "timemachine"),
    benchmark:
        bench("timemachine", "timemachine")
    resources:
        runtime=time_limit("timemachine", key=lambda wc: None),
    shell:
        "pipeline timemachine @{input.frames:q} --meta {params.meta:q} --out {params.out:q}"
        " --dataset {params.dataset:q} --video-size {params.video_size} --tile-stride {params.stride}"
        " --fps {params.fps} --crf {params.crf} --label {params.label} --title {params.title:q}"
        " --still {params.still:q} > {log:q} 2>&1"
