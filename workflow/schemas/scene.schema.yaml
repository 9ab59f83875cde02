# JSON Schema (draft 2020-12) of a scene file (config/scenes/*.yaml); see docs/scenes.md.
# pipeline/scene.py validates every scene against it, then checks what a schema cannot
# (colour map names, a < b, layer names unique).
$schema: https://json-schema.org/draft/2020-12/schema
title: scene
type: object
additionalProperties: false
required: [name, layers]
properties:
  name:
    type: string
    pattern: "^[A-Za-z0-9_.-]+$"
  description:
    type: string
  layers:
    type: array
    minItems: 1
    items:
      type: object
      required: [name, kind, species]
      properties:
        name:
          type: string
          pattern: "^[A-Za-z0-9_-]+$"
        kind:
          enum: [sph, points, circles]
        species:
          description: >-
            gas, dm, stars, bh; a code's own type name (halo, disk, bulge, bndry of GADGET;
            DMBackground, Sink, Neutrino of SWIFT; any case); or {type: N}, N the particle type
          anyOf:
            - type: string
              pattern: "^[A-Za-z]+$"
            - type: object
              required: [type]
              additionalProperties: false
              properties:
                type: {type: integer, minimum: 0, maximum: 63}
        opacity:
          type: number
          minimum: 0
          maximum: 1
        optional:
          description: >-
            skip the layer (one line on stderr) where the snapshot lacks a field it needs,
            instead of refusing the snapshot
          type: boolean
      allOf:
        - if: {properties: {kind: {const: sph}}}
          then:
            additionalProperties: false
            properties:
              name: true
              kind: true
              species: true
              opacity: true
              optional: true
              field:
                enum: [density, Temperature, NeutralHydrogenAbundance, ElectronAbundance,
                       StarFormationRate, Metallicity, InternalEnergy, Density,
                       SmoothingLength, StellarFormationTime, Masses]
              colormap:
                $ref: "#/$defs/colormap"
              mode:
                enum: [simple, intensity]
              limits:
                $ref: "#/$defs/limits"
              intensity:
                type: object
                additionalProperties: false
                properties:
                  a: {type: number}
                  b: {type: number}
                  gamma: {type: number, minimum: 0}
                  mmin: {type: number, exclusiveMinimum: 0}
                  mmax: {type: number, exclusiveMinimum: 0}
        - if: {properties: {kind: {const: points}}}
          then:
            additionalProperties: false
            properties:
              name: true
              kind: true
              species: true
              opacity: true
              optional: true
              color:
                $ref: "#/$defs/color"
              size:
                type: number
                exclusiveMinimum: 0
                maximum: 64
        - if: {properties: {kind: {const: circles}}}
          then:
            additionalProperties: false
            properties:
              name: true
              kind: true
              species: true
              opacity: true
              optional: true
              color:
                $ref: "#/$defs/color"
              width:
                type: number
                exclusiveMinimum: 0
                maximum: 64
              radius:
                type: object
                additionalProperties: false
                properties:
                  by:
                    enum: [log_mass, fixed]
                  scale: {type: number, exclusiveMinimum: 0}
                  mass_unit: {type: number, exclusiveMinimum: 0}
                  min: {type: number, minimum: 0}
                  max: {type: number, exclusiveMinimum: 0, maximum: 4096}
$defs:
  color:
    description: a matplotlib colour (name, '#rrggbb[aa]') or [r, g, b(, a)] in 0..1
    oneOf:
      - type: string
      - type: array
        minItems: 3
        maxItems: 4
        items: {type: number, minimum: 0, maximum: 1}
  colormap:
    description: a matplotlib colour map name, gaepsi_gas, or a list of colours (equally spaced stops)
    oneOf:
      - type: string
      - type: array
        minItems: 1
        items: {$ref: "#/$defs/color"}
  limits:
    type: object
    additionalProperties: false
    properties:
      method:
        enum: [extremes, percentile, fixed]
      percentiles:
        type: array
        minItems: 2
        maxItems: 2
        items: {type: number, minimum: 0, maximum: 100}
      vmin: {type: number, exclusiveMinimum: 0}
      vmax: {type: number, exclusiveMinimum: 0}
      reference:
        description: take the limits once, from this snapshot of the sequence (first, last or a name)
        type: string
