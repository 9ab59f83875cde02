# The snapshots: the embedded demo writes them with `pipeline synth` (config: synthetic); a
# user's snapshots (config: snapshots) are inputs already on disk, checked in common.smk.

if SYNTHETIC:

    rule synth:
        """The synthetic universe: a seeded LCDM-like sequence of real GADGET/HDF5 snapshots."""
        input:
            scene=SCENE,
        output:
            [f for name in NAMES for f in SNAPSHOT_FILES[name]],
        params:
            out=lambda wc, output: os.path.dirname(output[0]),
            syn=config["synthetic"],
        threads: THREADS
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
        lambda wc: [] if PLAN_ONLY else SNAPSHOT_FILES[wc.snap],
    output:
        meta(),
    params:
        path=lambda wc: SNAPSHOTS[wc.snap],
    log:
        log("frame_meta"),
    benchmark:
        bench("frame_meta")
    run:
        from pipeline.plan import write_frame_meta

        write_frame_meta(params.path, MATRIX, output[0], box=BOX_OVERRIDE, region=REGION)
        shell("echo {output} > {log:q}")
