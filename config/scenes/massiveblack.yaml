# The MassiveBlack still of Feng et al. (2011): gas density in intensity mode (the fiducial
# black -> dark red -> yellow -> blue map, brightness from the gas mass), star formation in dark
# blue over it, stars as white points and black holes as green circles, radius ∝ log10(mass).
name: massiveblack
description: gas density (intensity mode) + SFR overlay + white stars + green black holes
layers:
  - name: gas
    kind: sph
    species: gas
    field: density
    colormap: gaepsi_gas
    mode: intensity
    limits: {method: percentile, percentiles: [0.1, 99.9]}
    intensity: {a: 0.05, b: 0.95, gamma: 1.0}
  - name: sfr
    kind: sph
    species: gas
    field: StarFormationRate
    optional: true         # skipped, with a note, on files without star formation rates
    # transparent where no star forms, opaque dark blue where it forms fastest
    colormap: [[0.0, 0.0, 0.30, 0.0], [0.0, 0.0, 0.35, 0.1], [0.0, 0.05, 0.55, 0.75]]
    limits: {method: percentile, percentiles: [10, 99.9]}
  - name: stars
    kind: points
    species: stars
    color: white
    size: 1.0
    opacity: 0.8
  - name: bh
    kind: circles
    species: bh
    color: [0.1, 1.0, 0.1]
    width: 1.5
    radius: {by: log_mass, scale: 1.0, mass_unit: 1.0e10, min: 3, max: 64}
