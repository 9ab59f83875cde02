# The snapshots: the embedded demo writes them with `pipeline synth` (config: synthetic); a
# user's snapshots (config: snapshots) are inputs already on disk, checked in common.smk. Frames
# between them (config: frames) each get a temp snapshot from `pipeline interpolate`.

if PLAN.synthetic:

    rule synth:
        """The synthetic universe: a seeded LCDM-like sequence of real GADGET/HDF5 snapshots."""
        input:
            scene=PLAN.scene_path,
        output:
            [f for name in PLAN.snapshot_names for f in PLAN.snapshot_files[name]],
        params:
            out=lambda wc, output: os.path.dirname(output[0]),
            syn=config["synthetic"],
            velocities=" --velocities" if PLAN.interpolated else "",   # pipeline interpolate needs them
        threads: PLAN.threads
        conda:
            ENV
        log:
            log("synth", "synth"),
        benchmark:
            bench("synth", "synth")
        resources:
            mem_mb=lambda wc: BASE_MB + config["synthetic"]["n"] ** 3 // 2000,
            runtime=time_limit("synth", key=lambda wc: None),
        shell:
            "pipeline synth --out {params.out:q} --scene {input.scene:q} --n {params.syn[n]}"
            " --snapshots {params.syn[snapshots]} --format {params.syn[format]}"
            " --files {params.syn[files]} --seed {params.syn[seed]} --box {params.syn[box]}"
            " --z-start {params.syn[z_start]} --z-end {params.syn[z_end]} --workers {threads}"
            "{params.velocities} > {log:q} 2>&1"


if PLAN.interpolated:

    rule interpolate:
        """A frame between two snapshots (config frames): its particles moved along their orbits
        to the frame's time, only the fields the scene needs (docs/interpolation.md)."""
        input:
            snapshots=lambda wc: PLAN.interpolate_input(wc.snap),
            scene=PLAN.scene_path,
        output:
            intermediate(work("snapshot.hdf5"), "snapshots"),
        wildcard_constraints:
            snap="|".join(re.escape(name) for name in PLAN.interpolated),
        params:
            a=lambda wc: PLAN.snapshots[PLAN.interpolated[wc.snap].pair[0]],
            b=lambda wc: PLAN.snapshots[PLAN.interpolated[wc.snap].pair[1]],
            fraction=lambda wc: repr(PLAN.interpolated[wc.snap].fraction),
            spacing=lambda wc: PLAN.interpolated[wc.snap].spacing,
            opens=PLAN.open_options,
        threads: 1  # memory-bound, ~1e7 particles per CPU second: a second thread saves little
        conda:
            ENV
        log:
            log("interpolate"),
        benchmark:
            bench("interpolate")
        resources:
            mem_mb=lambda wc: PLAN.budget.mem_mb("interpolate", input_mb(PLAN.interpolate_input(wc.snap))),
            runtime=time_limit("interpolate"),
        shell:
            "pipeline interpolate {params.a:q} {params.b:q} --fraction {params.fraction}"
            " --spacing {params.spacing} --scene {input.scene:q} {params.opens} --threads {threads}"
            " --out {output:q} > {log:q} 2>&1"


localrules:
    frame_meta,


rule frame_meta:
    """What the Time Machine reads of a frame (redshift, time, extent), from the header: its own
    small file, so the particles folder can be temp() (both modes)."""
    input:
        lambda wc: PLAN.snapshot_input(wc.snap),
    output:
        meta(),
    params:
        path=lambda wc: PLAN.snapshots[wc.snap],
    log:
        log("frame_meta"),
    benchmark:
        bench("frame_meta")
    run:
        from pipeline.plan import frame_meta_job

        frame_meta_job(PLAN, wildcards.snap, output[0], log[0])  # a snapshot gone: one line, this frame fails
