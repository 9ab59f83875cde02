"""``--center auto`` / ``region: {center: auto}`` / ``pipeline.project(..., center="auto")``:
where a snapshot's galaxy or main halo is, found in the snapshot itself.

Two rules (``find_center``), the first that applies:

* **potential minimum**: where the file stores ``Potential`` (GADGET with OUTPUTPOTENTIAL,
  SWIFT, AREPO), the position of the particle with the lowest potential over all types that have
  it: the bottom of the deepest well, what halo finders call a halo's centre;
* **shrinking spheres on the densest particles** (Power et al. 2003, MNRAS 338, 14, §2.4,
  started at the density peak rather than the centre of mass, which in a cosmological box is
  nowhere): start at the densest particle (the stored ``Density``, else m/h³ from the stored
  ``SmoothingLength``) with a sphere of radius ``R0`` (a quarter of the box; of an isolated run
  the particles' half extent), move it to the centre of mass of all particles inside, shrink it
  by ``SHRINK`` and repeat until it holds fewer than ``MIN_PARTICLES`` particles; the last centre
  of mass is the centre. Periodic boxes: every distance and centre of mass is taken with the
  nearest image of each particle (about the current centre).

Positions are in the snapshot's coordinates and length unit. The centre found is printed on
stderr by the callers (``resolve_center``), with the rule used.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np

from .errors import InputError

SHRINK = 0.9            # radius factor per step (Power et al. use 0.975; 0.9 converges in ~60 steps)
MIN_PARTICLES = 100     # stop when fewer remain inside (and keep the last centre of mass)
MAX_STEPS = 500


@dataclass(frozen=True)
class Center:
    """A centre found: ``position`` (3,) in the snapshot's coordinates, ``method``
    ("potential" or "shrinking spheres"), ``detail`` (a line saying from what)."""
    position: tuple
    method: str
    detail: str

    def __str__(self):
        x, y, z = self.position
        return f"centre ({x:.6g}, {y:.6g}, {z:.6g}) by {self.method}: {self.detail}"


def _types(snap) -> list[int]:
    return [t for t, n in enumerate(snap.counts) if n]


def find_center(snap, method: str = "auto") -> Center:
    """The centre of the snapshot's main object (see the module docstring). ``method``:
    "auto" (potential if stored, else shrinking spheres), "potential" or "shrinking"."""
    if method not in ("auto", "potential", "shrinking"):
        raise InputError("center method must be auto, potential or shrinking", where="center",
                         value=method)
    types = _types(snap)
    if not types:
        raise InputError("the snapshot holds no particles: no centre to find", where="center")
    with_potential = [t for t in types if "Potential" in snap.stored(t)]
    if method == "potential" and not with_potential:
        raise InputError("the snapshot stores no Potential for any particle type",
                         where=f"{snap.files[0]}: Potential")
    if with_potential and method != "shrinking":
        best = None
        for t in with_potential:
            phi = np.asarray(snap.read(t, "Potential"), np.float64)
            k = int(np.argmin(phi))
            if best is None or phi[k] < best[0]:
                best = (float(phi[k]), t, k)
        phi, t, k = best
        pos = np.asarray(snap.read(t, "Coordinates")[k], np.float64)
        return Center(tuple(float(v) for v in pos), "potential minimum",
                      f"PartType{t}[{k}], Potential {phi:.6g}")
    return _shrinking(snap, types)


def _densest(snap, types):
    """(position, what) of the densest particle: stored Density, else m/h³ of stored h."""
    best = None
    for field in ("Density", "SmoothingLength"):
        for t in types:
            if field not in snap.stored(t):
                continue
            if field == "Density":
                rho = np.asarray(snap.read(t, "Density"), np.float64)
            else:
                h = np.asarray(snap.read(t, "SmoothingLength"), np.float64)
                m = np.asarray(snap.read(t, "Masses"), np.float64)
                with np.errstate(divide="ignore", invalid="ignore"):
                    rho = np.where(h > 0, m / h ** 3, -np.inf)
            k = int(np.argmax(rho))
            if best is None or rho[k] > best[0]:
                best = (float(rho[k]), t, k, field)
        if best is not None:
            break
    if best is None:
        return None
    _, t, k, field = best
    what = "Density" if field == "Density" else "m/h³"
    return np.asarray(snap.read(t, "Coordinates")[k], np.float64), f"PartType{t}[{k}] ({what})"


def _shrinking(snap, types) -> Center:
    pos = np.concatenate([np.asarray(snap.read(t, "Coordinates"), np.float64) for t in types])
    mass = np.concatenate([np.asarray(snap.read(t, "Masses"), np.float64) for t in types])
    periodic = bool(getattr(snap, "periodic", False))
    box = float(snap.header["BoxSize"]) if periodic else 0.0
    start = _densest(snap, types)
    if start is None:
        c = np.average(pos, axis=0, weights=mass) if not periodic else pos[np.argmax(mass)]
        origin = "the centre of mass" if not periodic else "the most massive particle"
    else:
        c, origin = start
    if periodic:
        r = box / 4
    else:
        r = 0.5 * float(np.max(pos.max(axis=0) - pos.min(axis=0)))
    steps = 0
    kept = len(pos)
    while steps < MAX_STEPS:
        d = pos - c
        if periodic:
            d -= box * np.round(d / box)
        inside = np.einsum("ij,ij->i", d, d) < r * r
        n_in = int(np.count_nonzero(inside))
        if n_in < MIN_PARTICLES and steps:
            break
        w = mass[inside]
        if n_in == 0 or not w.sum() > 0:
            break
        c = c + np.average(d[inside], axis=0, weights=w)
        kept = n_in
        if periodic:
            c = np.mod(c, box)
        r *= SHRINK
        steps += 1
    return Center(tuple(float(v) for v in c), "shrinking spheres",
                  f"from {origin}, {steps} steps down to r = {r / SHRINK:.4g} "
                  f"({kept} particles)")


def resolve_center(snap, spec, where: str = "--center", progress=None) -> tuple:
    """A region's centre as given: three numbers (returned as they are) or "auto" (and
    "auto:potential", "auto:shrinking"), found in ``snap`` and printed on stderr."""
    if not isinstance(spec, str):
        return spec
    text = spec.strip().lower()
    if not text.startswith("auto"):
        return spec
    method = text.partition(":")[2] or "auto"
    if method not in ("auto", "potential", "shrinking"):
        raise InputError("give auto, auto:potential or auto:shrinking", where=where, value=spec)
    if snap is None:
        raise InputError("center auto needs the snapshot", where=where)
    found = find_center(snap, method)
    line = f"{where}: {found}"
    print(f"note: {line}", file=sys.stderr, flush=True)
    if progress:
        progress(line)
    return list(found.position)
