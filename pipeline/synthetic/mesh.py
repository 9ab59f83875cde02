"""Gas density by cloud-in-cell on the n³ mesh (step 5 of ``pipeline.synthetic``).

The gas masses are deposited with CIC weights (numpy ``bincount``) on an ngrid³ periodic mesh
whose nodes sit at cell centres, x = (j + ½) box/ngrid, and interpolated back to the particles
with the same weights: ρ is comoving and resolution-limited at a mesh cell. Units: positions
and box comoving kpc/h, masses 1e10 Msun/h, densities mass per (kpc/h)³.
"""
from __future__ import annotations

import numpy as np


def _cic_corners(pos, ngrid, box):
    """Yield the 8 (flat mesh index, weight) pairs of cloud-in-cell on an ngrid³ periodic mesh
    whose nodes sit at cell centres (x = (j + ½) box/ngrid), one corner at a time (memory O(N))."""
    u = np.ascontiguousarray(pos.T) * (ngrid / box) - 0.5       # (3, N), one axis per row
    base = np.floor(u)
    frac = u - base
    lo = base.astype(np.int64) % ngrid
    hi = lo + 1
    hi[hi == ngrid] = 0
    axes = [((lo[d], 1.0 - frac[d]), (hi[d], frac[d])) for d in range(3)]
    for gx, wx in axes[0]:
        gx = gx * (ngrid * ngrid)
        for gy, wy in axes[1]:
            gxy, wxy = gx + gy * ngrid, wx * wy
            for gz, wz in axes[2]:
                yield gxy + gz, wxy * wz


def cic_mesh(pos, mass, ngrid, box):
    """Comoving density on the ngrid³ mesh (flat, mass per cell volume); mass-conserving."""
    grid = np.zeros(ngrid**3)
    for g, w in _cic_corners(pos, ngrid, box):
        grid += np.bincount(g, weights=w * mass, minlength=ngrid**3)
    return grid / (box / ngrid) ** 3


def cic_density(pos, mass, ngrid, box):
    """Density at the particles: the CIC mesh interpolated back with the same weights."""
    grid = cic_mesh(pos, mass, ngrid, box)
    out = np.zeros(len(pos))
    for g, w in _cic_corners(pos, ngrid, box):
        out += w * grid[g]
    return out
