# video: the cross-frame rules of the Time Machine. `frame_list` waits for every frame's pyramid
# and lists them in time order; one `video` job per (level, video-tile row) then gathers that row
# of tiles from every listed frame and encodes one H.264 video per tile. Batched by row, not one
# job per tile, and with one list file rather than every pyramid as each job's input, so that the
# E5 plan (1367 frames) stays a few thousand jobs and a DAG of a few hundred thousand edges less.


localrules:
    frame_list,


rule frame_list:
    input:
        [pyramid(snap=name) for name in PLAN.names],
    output:
        PLAN.frame_list,
    log:
        log("frame_list", "frame_list"),
    benchmark:
        bench("frame_list", "frame_list")
    run:
        from pipeline.atomic import write_text

        write_text(output[0], "".join(f"{path}\n" for path in input))
        write_text(log[0], f"{len(input)} pyramids listed\n")


rule video:
    input:
        PLAN.frame_list,
    output:
        directory(tm_row()),
    params:
        video_size=PLAN.video_size,
        stride=PLAN.tm["tile_stride"],
        fps=PLAN.tm["fps"],
        crf=PLAN.tm["crf"],
        gop=PLAN.tm["gop"],
        preset=PLAN.tm["preset"],
    threads: PLAN.tm["encoders"]
    conda:
        ENV
    log:
        log("video", "L{level}_R{row}"),
    benchmark:
        bench("video", "L{level}_R{row}")
    resources:
        # the job step, `pipeline video` and its encoders (sacct MaxRSS 156-289 MiB at 2 frames,
        # docs/scaling.md "Across Slurm nodes"): pipeline/budget.py's BASE_MB, ~4 MB a frame
        mem_mb=BASE_MB + 4 * len(PLAN.names),
        runtime=time_limit("video", key=lambda wc: f"L{wc.level}_R{wc.row}"),
    shell:
        "pipeline video @{input:q} --level {wildcards.level} --row {wildcards.row}"
        " --out {output:q} --video-size {params.video_size} --tile-stride {params.stride}"
        " --fps {params.fps} --crf {params.crf} --gop {params.gop} --preset {params.preset}"
        " --encoders {threads}"
        " > {log:q} 2>&1"
