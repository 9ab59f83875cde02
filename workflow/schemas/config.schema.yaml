# Schema of the workflow's config (config/config.yaml; docs/workflow.md explains every key).
# Checked by Snakemake's `validate` in the Snakefile before any job is planned; defaults below
# are filled in by `validate` too, so the rules can rely on every key being present.
$schema: "https://json-schema.org/draft/2020-12/schema"
description: gaepsi-pipeline workflow configuration
type: object
additionalProperties: false
properties:
  output:
    type: string
    minLength: 1
    default: results/demo
    description: output folder; everything the workflow writes goes under it
  snapshots:
    description: >-
      the snapshots, one frame each, in time order: a list of paths, or one glob pattern (sorted
      by name). A path is a file or the prefix of a multi-file snapshot (snap_007 for
      snap_007.0 ... snap_007.N); the format (GADGET 1/2, HDF5) is detected by the reader.
    oneOf:
      - type: string
        minLength: 1
      - type: array
        minItems: 1
        items: {type: string, minLength: 1}
  synthetic:
    description: the embedded demo universe, written by `pipeline synth` (used when `snapshots` is absent)
    type: object
    additionalProperties: false
    properties:
      n: {type: integer, minimum: 4, default: 32, description: particles per side (n^3 gas particles)}
      snapshots: {type: integer, minimum: 1, default: 8, description: number of snapshots (frames)}
      format: {type: string, enum: [gadget1, gadget2, hdf5], default: gadget2}
      files: {type: integer, minimum: 1, default: 1, description: files per snapshot}
      seed: {type: integer, default: 1}
      box: {type: number, exclusiveMinimum: 0, default: 25000.0, description: box side (kpc/h)}
      z_start: {type: number, minimum: 0, default: 3.0, description: redshift of the first snapshot}
      z_end: {type: number, minimum: 0, default: 0.0, description: redshift of the last snapshot}
  box:
    type: number
    exclusiveMinimum: 0
    description: >-
      the periodic box side (length unit) where the snapshot headers lack it (GADGET ICs with
      BoxSize 0); otherwise every header's BoxSize is used and must agree
  format1_blocks:
    type: array
    minItems: 1
    items: {type: string, minLength: 1}
    description: >-
      the block order of GADGET format-1 snapshots, which name no blocks (e.g. [POS, VEL, ID, MASS,
      U, RHO, HSML, NE, NH, SFR]); every block taken as positional. Default: GADGET-2's order, the
      optional blocks NE NH SFR AGE Z BHMA only where their values fit (docs/formats.md)
  scene:
    type: string
    minLength: 1
    default: config/scenes/demo.yaml
    description: the scene (a file, or a name of config/scenes/*.yaml such as massiveblack, as render takes it) that says what a frame shows
  remap:
    description: the domain remap of the periodic box into a cuboid (docs/stages.md, remap)
    type: object
    additionalProperties: false
    properties:
      matrix:
        description: 'unimodular integer matrix, "a,b,c;d,e,f;g,h,i" or a 3x3 list'
        oneOf:
          - type: string
            pattern: '^\s*-?\d+\s*(,\s*-?\d+\s*){2}(;\s*-?\d+\s*(,\s*-?\d+\s*){2}){2}$'
          - type: array
            minItems: 3
            maxItems: 3
            items:
              type: array
              minItems: 3
              maxItems: 3
              items: {type: integer}
      shape:
        description: a requested cuboid; the best matrix is searched for (pipeline.remap.find_matrices)
        type: object
        additionalProperties: false
        properties:
          kind: {type: string, enum: [slab, bar], default: slab, description: a wide thin slab (images) or a long bar}
          aspect:
            description: image aspect L1/L2, "16:9" or a number
            oneOf: [{type: string}, {type: number, exclusiveMinimum: 0}]
          thickness: {type: number, exclusiveMinimum: 0, description: L3 / box}
          nmax: {type: integer, minimum: 1, description: largest matrix entry searched}
    oneOf:
      - required: [matrix]
      - required: [shape]
    default: {matrix: "1,0,0;0,1,0;0,0,1"}
  region:
    description: >-
      render a region instead of the whole cuboid (docs/remap.md, Regions): a centre in the
      snapshot's coordinates and the sides along the frame's axes (x columns, y rows, z line of
      sight; at most the cuboid's), or a radius (a cube of side 2r). With only a centre the whole
      cuboid is recentred there (a zoom run centred on 0: center [0, 0, 0]).
    type: object
    additionalProperties: false
    properties:
      center:
        description: three numbers [x, y, z], or auto (auto:potential, auto:shrinking) to find it in each snapshot
        oneOf:
          - type: array
            minItems: 3
            maxItems: 3
            items: {type: number}
          - enum: [auto, "auto:potential", "auto:shrinking"]
      size:
        type: array
        minItems: 3
        maxItems: 3
        items: {type: number, exclusiveMinimum: 0}
      radius: {type: number, exclusiveMinimum: 0}
    not: {required: [size, radius]}
  resolution:
    description: >-
      the frame size: width in pixels (height from the cuboid's aspect L2/L1), an explicit
      [height, width], or a pixel size in the snapshot's length unit (kpc/h)
    type: object
    additionalProperties: false
    properties:
      width: {type: integer, minimum: 1}
      shape:
        type: array
        minItems: 2
        maxItems: 2
        items: {type: integer, minimum: 1}
      pixel_size: {type: number, exclusiveMinimum: 0, description: length unit per pixel (kpc/h)}
    oneOf:
      - required: [width]
      - required: [shape]
      - required: [pixel_size]
    default: {width: 512}
  accuracy:
    type: string
    enum: [fast, default, fine, exact]
    default: default
    description: raster accuracy preset (docs/accuracy.md)
  kernel:
    type: [string, "null"]
    enum: [null, cubic, quartic, quintic, wendland2, wendland4, wendland6]
    default: null
    description: >-
      SPH kernel of the raster (core/kernel.h; pipeline.kernel.NAMES); null takes the snapshot's
      own (its metadata, e.g. SWIFT's HydroScheme "Kernel function"), else the cubic spline
  threads:
    type: integer
    minimum: 1
    default: 1
    description: threads of each raster/colormap/composite job (OpenMP)
  pyramid:
    type: object
    additionalProperties: false
    default: {}
    properties:
      tile_size: {type: integer, minimum: 16, default: 254}
      overlap: {type: integer, minimum: 0, default: 1}
      format: {type: string, enum: [png, jpg], default: png}
  timemachine:
    description: the Time Machine's video tiles (docs/timemachine.md)
    type: object
    additionalProperties: false
    default: {}
    properties:
      video_width: {type: integer, minimum: 16, default: 1424, description: pixels of each tile video (even)}
      video_height: {type: integer, minimum: 16, default: 800}
      tile_stride: {type: integer, minimum: 1, default: 4, description: the video size must be divisible by it}
      fps: {type: number, exclusiveMinimum: 0, default: 10}
      crf: {type: integer, minimum: 0, maximum: 51, default: 24, description: H.264 quality (lower is better)}
      gop: {type: integer, minimum: 1, default: 10, description: frames between keyframes (seek cost)}
      encoders: {type: integer, minimum: 1, default: 2, description: parallel encoders (threads) of a video job}
      label: {type: string, enum: [redshift, time], default: redshift, description: capture-time labels}
      title: {type: string, default: gaepsi Time Machine}
  frames:
    description: >-
      frames between the snapshots, their particles moved along their orbits (pipeline
      interpolate; docs/interpolation.md): `between: N` puts N frames between each pair of
      consecutive snapshots, evenly in `spacing`; `count: K` asks for K frames in all, evenly in
      `spacing` from the first snapshot to the last (a frame on a snapshot's time is that
      snapshot). spacing: log_a (default), a, or time (cosmic time; the only one of a
      non-cosmological run)
    type: object
    additionalProperties: false
    properties:
      between: {type: integer, minimum: 0, maximum: 100000}
      count: {type: integer, minimum: 2, maximum: 10000000}
      spacing: {type: string, enum: [log_a, a, time], default: log_a}
    oneOf:
      - required: [between]
      - required: [count]
  keep:
    description: >-
      intermediates to keep after the run (they are temp() otherwise, deleted once their
      consumers are done): maps (re-colour a frame without re-rasterising), layers, particles,
      snapshots (the interpolated frames' snapshot files, config frames)
    type: array
    uniqueItems: true
    items: {type: string, enum: [particles, maps, layers, snapshots]}
    default: []
  plan:
    description: >-
      plan the workflow without the snapshot files (e.g. the E5 dry run): headers are not read
      but taken from `header`
    type: object
    additionalProperties: false
    default: {}
    properties:
      without_files: {type: boolean, default: false}
      header:
        type: object
        default: {}
        properties:
          BoxSize: {type: number, exclusiveMinimum: 0}
  huge:
    description: >-
      huge mode (docs/scaling.md): one MPI job per frame renders it in horizontal stripes straight
      into its tile pyramid (`pipeline huge`), replacing remap...pyramid; mpiexec locally, srun on Slurm
    type: object
    additionalProperties: false
    default: {}
    properties:
      enabled: {type: boolean, default: false}
      ranks: {type: integer, minimum: 2, default: 2, description: MPI ranks (stripes) per frame}
      balance: {type: string, enum: [particles, equal], default: particles, description: stripe heights}
      mem_mb_per_rank: {type: integer, minimum: 100, default: 4000, description: memory asked per rank (Slurm)}
allOf:
  - oneOf:
      - required: [snapshots]
      - required: [synthetic]
