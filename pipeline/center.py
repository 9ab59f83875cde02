"""``--center auto`` / ``region: {center: auto}`` / ``pipeline.project(..., center="auto")``:
where a snapshot's galaxy or main halo is, found in the snapshot itself.

Two rules (``find_center``), the first that applies:

* **potential minimum**: where the file stores ``Potential`` (GADGET with OUTPUTPOTENTIAL,
  SWIFT, AREPO), the position of the particle with the lowest potential over all types that have
  it: the bottom of the deepest well, what halo finders call a halo's centre;
* **shrinking spheres on the densest particles** (Power et al. 2003, MNRAS 338, 14, §2.4,
  started at density peaks rather than at the centre of mass, which in a cosmological box is
  nowhere): the densest particles (the stored ``Density``, else m/h³ from the stored
  ``SmoothingLength``; the densest ``PEAK_FRACTION`` of them) give up to ``PEAKS`` distinct peaks,
  at least ``d`` apart (``d`` = ``SEPARATION`` × the box side, of an isolated run × the
  particles' extent); from each, a sphere of radius ``d`` moves to the centre of mass of all
  particles inside and shrinks by ``SHRINK`` until it holds fewer than ``MIN_PARTICLES``; the
  last centre of mass is that peak's centre, and the centre is the peak's with the most mass
  within ``d`` of it (the main halo, not the densest small clump). Where the particles carry no
  density (equal h everywhere, as in initial conditions) the one sphere starts at the centre of
  mass with the particles' half extent (an isolated run) or a quarter box. Periodic boxes: every
  distance and centre of mass is taken with each particle's nearest image.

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
PEAKS = 8               # density peaks tried
PEAK_FRACTION = 0.1     # of the particles: the densest, from which the peaks are picked
SEPARATION = 0.02       # peaks at least this fraction of the box (or extent) apart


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


def _density(snap, types):
    """(types, per-type density proxy arrays, what) for the densest-particle start: the stored
    Density, else m/h³ of the stored SmoothingLength; None where no type has a varying one."""
    for field in ("Density", "SmoothingLength"):
        out = {}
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
            finite = rho[np.isfinite(rho)]
            if len(finite) and finite.min() < finite.max():   # not all alike (ICs of equal h)
                out[t] = rho
        if out:
            return out, "Density" if field == "Density" else "m/h³"
    return None


class _Particles:
    """Every particle's position and mass (all types), with nearest-image offsets."""

    def __init__(self, snap, types):
        self.pos = np.concatenate([np.asarray(snap.read(t, "Coordinates"), np.float64) for t in types])
        self.mass = np.concatenate([np.asarray(snap.read(t, "Masses"), np.float64) for t in types])
        self.periodic = bool(getattr(snap, "periodic", False))
        self.box = float(snap.header["BoxSize"]) if self.periodic else 0.0

    def offsets(self, c, pos=None):
        d = (self.pos if pos is None else pos) - c
        if self.periodic:
            d -= self.box * np.round(d / self.box)
        return d

    def shrink(self, c, r):
        """(centre, steps, particles in the last sphere, its radius) from a sphere (c, r)."""
        steps, kept = 0, len(self.pos)
        while steps < MAX_STEPS:
            d = self.offsets(c)
            inside = np.einsum("ij,ij->i", d, d) < r * r
            n_in = int(np.count_nonzero(inside))
            w = self.mass[inside]
            if (n_in < MIN_PARTICLES and steps) or n_in == 0 or not w.sum() > 0:
                break
            c = c + np.average(d[inside], axis=0, weights=w)
            if self.periodic:
                c = np.mod(c, self.box)
            kept = n_in
            r *= SHRINK
            steps += 1
        return c, steps, kept, r / SHRINK

    def mass_within(self, c, r) -> float:
        d = self.offsets(c)
        return float(self.mass[np.einsum("ij,ij->i", d, d) < r * r].sum())


def _peaks(snap, density, d):
    """Up to PEAKS positions of distinct density peaks (at least ``d`` apart), densest first,
    each with its label: the densest remaining candidate, then every candidate within ``d`` of
    it dropped, and again."""
    rho, pos, label = [], [], []
    for t, r in density.items():
        k = max(1, int(len(r) * PEAK_FRACTION))
        top = np.argpartition(-np.where(np.isfinite(r), r, -np.inf), k - 1)[:k]
        rho.append(r[top])
        pos.append(np.asarray(snap.read(t, "Coordinates"), np.float64)[top])
        label += [f"PartType{t}[{int(i)}]" for i in top]
    rho, pos = np.concatenate(rho), np.concatenate(pos)
    periodic = bool(getattr(snap, "periodic", False))
    box = float(snap.header["BoxSize"]) if periodic else 0.0
    alive = np.ones(len(rho), bool)
    peaks = []
    while alive.any() and len(peaks) < PEAKS:
        i = int(np.flatnonzero(alive)[np.argmax(rho[alive])])
        peaks.append((pos[i], label[i]))
        dd = pos - pos[i]
        if periodic:
            dd -= box * np.round(dd / box)
        alive &= np.einsum("ij,ij->i", dd, dd) >= d * d
    return peaks


def _shrinking(snap, types) -> Center:
    parts = _Particles(snap, types)
    extent = parts.box if parts.periodic else float(np.max(parts.pos.max(axis=0) - parts.pos.min(axis=0)))
    density = _density(snap, types)
    if density is None:
        c0 = np.average(parts.pos, axis=0, weights=parts.mass) if not parts.periodic \
            else parts.pos[int(np.argmax(parts.mass))]
        r0 = parts.box / 4 if parts.periodic else 0.5 * extent
        c, steps, kept, r = parts.shrink(c0, r0)
        origin = "the most massive particle" if parts.periodic else "the centre of mass"
        return Center(tuple(float(v) for v in c), "shrinking spheres",
                      f"from {origin}, {steps} steps down to r = {r:.4g} ({kept} particles)")
    density, what = density
    d = SEPARATION * extent
    best = None
    peaks = _peaks(snap, density, d)
    for p, label in peaks:
        c, steps, kept, r = parts.shrink(p, d)
        score = parts.mass_within(c, d)
        if best is None or score > best[0]:
            best = (score, c, label, steps, kept, r)
    score, c, label, steps, kept, r = best
    return Center(tuple(float(v) for v in c), "shrinking spheres",
                  f"from the density peak ({what}) at {label}, the most massive of "
                  f"{len(peaks)} peak(s) ({score:.4g} within {d:.4g}); {steps} steps down to "
                  f"r = {r:.4g} ({kept} particles)")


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
