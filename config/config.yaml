# The embedded demo (make demo): the synthetic universe, rendered into a small Time Machine.
# Every key is described in docs/workflow.md and checked against workflow/schemas/config.schema.yaml.
output: results/demo
synthetic:
  n: 48            # 48^3 gas particles (+ stars and black holes at late times)
  snapshots: 12
  format: gadget2
  seed: 1
scene: config/scenes/demo.yaml
remap:
  matrix: "3,1,0;2,1,0;0,2,1"   # the paper's Table 1 slab: sides 3.61 : 2.02 : 0.137 of the box
resolution:
  width: 2048
# frames: {between: 2}   # 2 frames between each pair of snapshots, particles moved along their
#                        # orbits (or {count: 60, spacing: log_a}); docs/interpolation.md
accuracy: default
kernel: null          # SPH kernel (cubic, quartic, quintic, wendland2|4|6); null: the snapshot's own
threads: 2
pyramid:
  tile_size: 254
  overlap: 1
  format: png
timemachine:
  video_width: 1424
  video_height: 800
  fps: 6
  label: redshift
  title: gaepsi demo — synthetic LCDM universe
