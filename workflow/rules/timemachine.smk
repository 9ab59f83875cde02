# timemachine: every video row plus the frames' metadata -> tm.json, r.json and the viewer.


rule timemachine:
    input:
        videos=[tm_row(level, row) for level, row in VIDEO_ROWS],
        frames=FRAME_LIST,
        # the frames' meta.json (in remap's particles folders, or frame_meta's in huge mode)
        meta=[meta_input(name) for name in NAMES],
    output:
        tm=f"{TM_DIR}/tm.json",
        viewer=f"{TM_DIR}/index.html",
    params:
        video_size=VIDEO_SIZE,
        stride=TM["tile_stride"],
        fps=TM["fps"],
        crf=TM["crf"],
        label=TM["label"],
        title=TM["title"],
        dataset=DATASET,
        out=lambda wc, output: os.path.dirname(output.tm),
        still=pyramid(snap=NAMES[-1]),
        meta=[meta(name) for name in NAMES],
    conda:
        ENV
    log:
        log("timemachine", "timemachine"),
    benchmark:
        bench("timemachine", "timemachine")
    shell:
        "pipeline timemachine @{input.frames:q} --meta {params.meta:q} --out {params.out:q}"
        " --dataset {params.dataset:q} --video-size {params.video_size} --tile-stride {params.stride}"
        " --fps {params.fps} --crf {params.crf} --label {params.label} --title {params.title:q}"
        " --still {params.still:q} > {log:q} 2>&1"
