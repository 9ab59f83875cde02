"""Quantities a snapshot may lack, computed the way GADGET defines them.

- ``temperature``: T = (γ−1) u μ m_p / k_B, u in GADGET's internal energy unit (km/s)² per unit
  mass, γ = 5/3, hydrogen mass fraction X_H = 0.76, mean molecular weight
  μ = 4 / (1 + 3 X_H + 4 X_H x_e) with x_e = n_e/n_H (GADGET's ElectronAbundance). Without an
  ElectronAbundance, x_e is that of fully ionised H and He, x_e = 1 + (1−X_H)/(2 X_H) (μ ≈ 0.588),
  or 0 (neutral, μ ≈ 1.22) if asked.
- ``smoothing_length``: GADGET's definition (4π/3) h³ ρ_i = N_ngb m_i with the SPH density
  ρ_i = Σ_j m_j W(|r_ij|, h_i) (the particle itself included), i.e. the weighted neighbour
  number (4π/3) Σ_j (m_j/m_i) w(r_ij/h_i) equals N_ngb exactly (w = W h³; the particle's own
  weight is (4π/3) w(0) = 32/3). Solved per particle by a
  safeguarded Newton iteration over its nearest neighbours from a periodic k-d tree
  (scipy cKDTree with ``boxsize``).
- ``density``: the SPH sum ρ_i = Σ_j m_j W(r_ij, h_i) for given h; for the h solved here it is
  N_ngb m_i / ((4π/3) h_i³) exactly.

Neighbours are particles of the same type (gas for gas, dark matter for dark matter). The kernel
is the one of core/kernel.h (docs/conventions.md), evaluated by the C core through
``pipeline.kernel``: W(r, h) = w(r/h) / h³, h the support radius.
Lengths in the snapshot's unit, masses in its mass unit, densities in mass/length³.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..kernel import w as kernel_w
from ..kernel import w_dwdq as kernel_w_dwdq

from ..constants import BOLTZMANN_ERG_K, GAMMA, PROTON_MASS_G, UNIT_VELOCITY_CM_S, X_H  # noqa: F401
_UNIT_BALL = 4.0 * np.pi / 3.0   # volume of the sphere of radius h, in units of h³
N_NGB = 33                        # DesNumNgb of GADGET-2.0.7 lcdm_gas.param (the run of the lcdm_gas ICs)
_CHUNK = 4096                     # particles per vectorised chunk (memory ~ CHUNK × k × 8 B × few)


def electron_abundance_ionised(x_h: float = X_H) -> float:
    """n_e/n_H of fully ionised hydrogen and helium."""
    return 1.0 + (1.0 - x_h) / (2.0 * x_h)


def mean_molecular_weight(ne, x_h: float = X_H):
    return 4.0 / (1.0 + 3.0 * x_h + 4.0 * x_h * np.asarray(ne, dtype=np.float64))


def temperature(u, ne=None, ionisation: str = "ionised", x_h: float = X_H, gamma: float = GAMMA,
                unit_velocity: float = UNIT_VELOCITY_CM_S):
    """Temperature [K] of gas with specific internal energy ``u`` [unit_velocity², default
    (km/s)²] (float64 array)."""
    if ne is None:
        if ionisation not in ("ionised", "neutral"):
            raise InputError("ionisation must be 'ionised' or 'neutral'", where="ionisation", value=ionisation)
        ne = electron_abundance_ionised(x_h) if ionisation == "ionised" else 0.0
    mu = mean_molecular_weight(ne, x_h)
    u_cgs = np.asarray(u, dtype=np.float64) * unit_velocity ** 2
    return (gamma - 1.0) * u_cgs * mu * PROTON_MASS_G / BOLTZMANN_ERG_K


def _tree(pos, box):
    pos = np.asarray(pos, dtype=np.float64)
    if box:
        pos = np.mod(pos, box)
        pos[pos >= box] -= box   # np.mod may round up to exactly box
        return pos, cKDTree(pos, boxsize=box)
    return pos, cKDTree(pos)


def _masses(mass, n):
    mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))
    if n and not np.all(mass > 0):
        i = int(np.argmin(mass > 0))
        raise InputError("masses must be > 0 to define smoothing lengths", where=f"Masses[{i}]", value=mass[i])
    return mass


def _neighbour_rounds(tree, pos, k: int, settle) -> None:
    """Query every particle's ``k`` nearest neighbours in chunks; ``settle(idx, d, j, k)`` uses a
    chunk's distances ``d`` and indices ``j`` (rows sorted by distance) and returns the mask of
    the particles it settled; the others are queried again with twice as many neighbours."""
    n = len(pos)
    todo = np.arange(n)
    while todo.size:
        unsolved = []
        for start in range(0, todo.size, _CHUNK):
            idx = todo[start:start + _CHUNK]
            d, j = tree.query(pos[idx], k=k, workers=-1)
            d, j = d.reshape(len(idx), k), j.reshape(len(idx), k)
            unsolved.append(idx[~settle(idx, d, j, k)])
        todo = np.concatenate(unsolved)
        k = min(n, 2 * k)


def smoothing_length(pos, mass, box=None, n_ngb: float = N_NGB, rtol: float = 1e-7):
    """h [length unit] with (4π/3) h³ ρ = n_ngb m for every particle (periodic if ``box``)."""
    n = len(pos)
    if n == 0:
        return np.zeros(0)
    if not n_ngb > _UNIT_BALL * kernel_w(0.0)[0]:
        raise InputError("n_ngb must exceed 32/3 (the particle's own weight)", where="n_ngb", value=n_ngb)
    pos, tree = _tree(pos, box)
    mass = _masses(mass, n)
    h = np.full(n, np.nan)

    def settle(idx, d, j, k):
        ratio = mass[j] / mass[idx, None]
        hi = d[:, -1].copy()
        enough = _UNIT_BALL * np.sum(ratio * kernel_w(d / hi[:, None]), axis=1) >= n_ngb
        if k == n and not enough.all():
            raise InputError(f"only {n} particles: the weighted neighbour number cannot reach "
                             f"{n_ngb}", where="n_ngb", value=n_ngb)
        h[idx[enough]] = _solve(d[enough], ratio[enough], hi[enough], n_ngb, rtol)
        return enough

    # ~N_ngb lie inside h; the few short of it are re-queried with more neighbours
    _neighbour_rounds(tree, pos, min(n, int(1.5 * n_ngb) + 8), settle)
    return h


def _solve(d, ratio, hi, n_ngb, rtol):
    """Safeguarded Newton for f(h) = (4π/3) Σ ratio·w(d/h) − n_ngb = 0 (f increases with h),
    iterating only the rows not yet converged to ``rtol``."""
    lo = np.zeros_like(hi)
    kth = min(d.shape[1] - 1, int(n_ngb) // 2)
    h = np.clip(d[:, kth] * (n_ngb / max(kth, 1)) ** (1 / 3), 1e-300, hi)
    active = np.arange(len(h))
    for _ in range(200):
        if not active.size:
            break
        ha, q = h[active], d[active] / h[active, None]
        w, dw = kernel_w_dwdq(q)
        f = _UNIT_BALL * np.sum(ratio[active] * w, axis=1) - n_ngb
        df = _UNIT_BALL * np.sum(ratio[active] * dw * -q, axis=1) / ha
        lo[active] = np.where(f < 0, ha, lo[active])
        hi[active] = np.where(f >= 0, ha, hi[active])
        with np.errstate(divide="ignore", invalid="ignore"):
            step = ha - f / df
        bad = ~np.isfinite(step) | (step <= lo[active]) | (step >= hi[active])
        new = np.where(bad, 0.5 * (lo[active] + hi[active]), step)
        h[active] = new
        active = active[np.abs(new - ha) > rtol * ha]
    return h


def density(pos, mass, h, box=None):
    """SPH density ρ_i = Σ_j m_j W(r_ij, h_i) over same-type neighbours (periodic if ``box``)."""
    n = len(pos)
    if n == 0:
        return np.zeros(0)
    pos, tree = _tree(pos, box)
    mass = _masses(mass, n)
    h = np.asarray(h, dtype=np.float64)
    if not np.all(h > 0) or not np.all(np.isfinite(h)):
        i = int(np.argmin((h > 0) & np.isfinite(h)))
        raise InputError("smoothing lengths must be finite and > 0 to define densities",
                         where=f"SmoothingLength[{i}]", value=float(h[i]))
    rho = np.empty(n)

    def settle(idx, d, j, k):
        complete = (d[:, -1] >= h[idx]) | (k == n)   # every neighbour inside h was found
        hh = h[idx, None]
        rho_c = np.sum(mass[j] * kernel_w(d / hh), axis=1) / hh[:, 0] ** 3
        rho[idx[complete]] = rho_c[complete]
        return complete

    _neighbour_rounds(tree, pos, min(n, 2 * N_NGB + 1), settle)
    return rho


def density_from_h(mass, h, n_ngb: float = N_NGB):
    """ρ = n_ngb m / ((4π/3) h³), exact for h from ``smoothing_length``."""
    return n_ngb * np.asarray(mass, np.float64) / (4.0 / 3.0 * np.pi * np.asarray(h, np.float64) ** 3)
