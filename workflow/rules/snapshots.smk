# The snapshots: the embedded demo writes them with `pipeline synth` (config: synthetic); a
# user's snapshots (config: snapshots) are inputs already on disk, checked in common.smk. Frames
# between them (config: frames) each get a temp snapshot from `pipeline interpolate`.

if SYNTHETIC:

    rule synth:
        """The synthetic universe: a seeded LCDM-like sequence of real GADGET/HDF5 snapshots."""
        input:
            scene=SCENE,
        output:
            [f for name in SNAPSHOT_NAMES for f in SNAPSHOT_FILES[name]],
        params:
            out=lambda wc, output: os.path.dirname(output[0]),
            syn=config["synthetic"],
            velocities=" --velocities" if INTERPOLATED else "",   # pipeline interpolate needs them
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
            "{params.velocities} > {log:q} 2>&1"


if INTERPOLATED:

    rule interpolate:
        """A frame between two snapshots (config frames): its particles moved along their orbits
        to the frame's time, only the fields the scene needs (docs/interpolation.md)."""
        input:
            snapshots=lambda wc: PLAN.interpolate_input(wc.snap),
            scene=SCENE,
        output:
            intermediate(work("snapshot.hdf5"), "snapshots"),
        wildcard_constraints:
            snap="|".join(re.escape(name) for name in INTERPOLATED),
        params:
            a=lambda wc: SNAPSHOTS[INTERPOLATED[wc.snap].pair[0]],
            b=lambda wc: SNAPSHOTS[INTERPOLATED[wc.snap].pair[1]],
            fraction=lambda wc: repr(INTERPOLATED[wc.snap].fraction),
            spacing=lambda wc: INTERPOLATED[wc.snap].spacing,
            box=f"--box {BOX_OVERRIDE}" if BOX_OVERRIDE else "",
        threads: 1  # memory-bound, ~1e7 particles per CPU second: a second thread saves little
        conda:
            ENV
        log:
            log("interpolate"),
        benchmark:
            bench("interpolate")
        resources:
            mem_mb=lambda wc: BUDGET.mem_mb("interpolate", input_mb(PLAN.interpolate_input(wc.snap))),
        shell:
            "pipeline interpolate {params.a:q} {params.b:q} --fraction {params.fraction}"
            " --spacing {params.spacing} --scene {input.scene:q} {params.box} --threads {threads}"
            " --out {output:q} > {log:q} 2>&1"


localrules:
    frame_meta,


rule frame_meta:
    """What the Time Machine reads of a frame (redshift, time, extent), from the header: its own
    small file, so the particles folder can be temp() (both modes)."""
    input:
        lambda wc: snapshot_input(wc.snap),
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
