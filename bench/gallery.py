"""Regenerate docs/gallery.png: the shipped scenes rendered from the synthetic universe.

    .venv/bin/python bench/gallery.py [--n 64] [--size 320] [--out docs/gallery.png]

Panels, left to right: the E5 look at z = 3 and at z = 0 (gas density in intensity mode, the
limits of both fixed by the last snapshot, z = 0 — the paper's rule against flicker); the
MassiveBlack look at z = 0 (gas density + dark-blue SFR overlay + white stars + green black
holes); a temperature map (mass-weighted mean T, inferno, intensity mode). The whole box is
projected (identity remap). Seeded: the same PNG every time on the same libraries.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline import scene, synthetic  # noqa: E402
from pipeline.formats import image as images
from pipeline.render import reference_limits, render  # noqa: E402

TEMPERATURE = {"name": "temperature", "layers": [
    {"name": "T", "kind": "sph", "species": "gas", "field": "Temperature", "colormap": "inferno",
     "mode": "intensity", "limits": {"method": "percentile", "percentiles": [1, 99.5]},
     "intensity": {"a": 0.05, "b": 0.9, "gamma": 0.8}}]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=64, help="particles per side of the universe")
    parser.add_argument("--size", type=int, default=320, help="panel side, pixels")
    parser.add_argument("--out", default=str(ROOT / "docs" / "gallery.png"))
    args = parser.parse_args(argv)

    e5, mb = scene.load("e5"), scene.load("massiveblack")
    temp = scene.from_dict(TEMPERATURE, where="gallery temperature scene")
    needs = {}
    for s in (e5, mb, temp):
        for ptype, fields in s.needs().items():
            needs.setdefault(ptype, [])
            needs[ptype] += [f for f in fields if f not in needs[ptype]]
    shape = (args.size, args.size)
    with tempfile.TemporaryDirectory() as tmp:
        first, last = synthetic.universe(tmp, needs, n=args.n, snapshots=2, format="hdf5",
                                         progress=print)
        limits = reference_limits(last, e5, shape)
        panels = [render(first, e5, shape, limits=limits), render(last, e5, shape, limits=limits),
                  render(last, mb, shape), render(last, temp, shape)]
    gap = 4
    out = np.zeros((args.size, len(panels) * (args.size + gap) - gap, 3), np.float32)
    for k, panel in enumerate(panels):
        out[:, k * (args.size + gap):k * (args.size + gap) + args.size] = panel
    images.write_image(args.out, out, bits=8)
    print(f"wrote {args.out} ({out.shape[1]}x{out.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
