# The snapshots: the embedded demo writes them with `pipeline synth` (config: synthetic); a
# user's snapshots (config: snapshots) are inputs already on disk, checked in common.smk.

if PLAN.synthetic:

    rule synth:
        """The synthetic universe: a seeded LCDM-like sequence of real GADGET/HDF5 snapshots."""
        input:
            scene=PLAN.scene_path,
        output:
            [f for name in PLAN.names for f in PLAN.snapshot_files[name]],
        params:
            out=lambda wc, output: os.path.dirname(output[0]),
            syn=config["synthetic"],
        threads: PLAN.threads
        conda:
            ENV
        log:
            log("synth", "synth"),
        benchmark:
            bench("synth", "synth")
        resources:
            mem_mb=lambda wc: 500 + config["synthetic"]["n"] ** 3 // 2000,
        shell:
            "pipeline synth --out {params.out:q} --scene {input.scene:q} --n {params.syn[n]}"
            " --snapshots {params.syn[snapshots]} --format {params.syn[format]}"
            " --files {params.syn[files]} --seed {params.syn[seed]} --box {params.syn[box]}"
            " --z-start {params.syn[z_start]} --z-end {params.syn[z_end]} --workers {threads}"
            " > {log:q} 2>&1"


localrules:
    frame_meta,


rule frame_meta:
    """What the Time Machine reads of a frame (redshift, time, extent), from the header: its own
    small file, so the particles folder can be temp() (both modes)."""
    input:
        lambda wc: [] if PLAN.without_files else PLAN.snapshot_files[wc.snap],
    output:
        meta(),
    params:
        path=lambda wc: PLAN.snapshots[wc.snap],
    log:
        log("frame_meta"),
    benchmark:
        bench("frame_meta")
    run:
        from pipeline.plan import write_frame_meta

        write_frame_meta(params.path, PLAN.matrix, output[0], box=PLAN.box_override, region=PLAN.region)
        shell("echo {output} > {log:q}")
