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

Degenerate input is refused in bounded time with an InputError naming the particle (docs/
reliability.md, "Derived fields"): non-finite coordinates or masses; a box or position span
outside ``_LENGTHS`` (squared distances would underflow or overflow); particles piled on one
point whose own weights reach N_ngb at any h > 0 (found by sorting a hash of the positions: the
k-d tree degrades to O(n) per query on such piles); fewer than N_ngb within half a periodic box;
and rows whose neighbour search would outgrow ``_EXTRA_ROUNDS`` first rounds of work. Densities
of piled particles are summed over one tree point per position (the same sum).

Neighbours are particles of the same type (gas for gas, dark matter for dark matter). The kernel
is the one of core/kernel.h (docs/conventions.md), evaluated by the C core through
``pipeline.kernel``: W(r, h) = w(r/h) / h³, h the support radius.
Lengths in the snapshot's unit, masses in its mass unit, densities in mass/length³.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..kernel import w as kernel_w
from ..kernel import w_dwdq as kernel_w_dwdq

from ..constants import BOLTZMANN_ERG_K, GAMMA, PROTON_MASS_G, UNIT_VELOCITY_CM_S, X_H  # noqa: F401
_UNIT_BALL = 4.0 * np.pi / 3.0   # volume of the sphere of radius h, in units of h³
N_NGB = 33                        # DesNumNgb of GADGET-2.0.7 lcdm_gas.param (the run of the lcdm_gas ICs)
_ENTRIES = 4096 * 64              # neighbour entries per vectorised chunk (memory ~ 8 B × few each)
_LENGTHS = (1e-100, 1e100)        # box sides and position spans whose squared distances stay normal
                                  # (and the largest mass ratio within a type)
_EXTRA_ROUNDS = 8                 # work allowed beyond the first round, in first rounds (+ _EXTRA_MIN)
_EXTRA_MIN = 1 << 22              # entries: degenerate rows (isolated particles, shells) up to this


def electron_abundance_ionised(x_h: float = X_H) -> float:
    """n_e/n_H of fully ionised hydrogen and helium."""
    return 1.0 + (1.0 - x_h) / (2.0 * x_h)


def mean_molecular_weight(ne, x_h: float = X_H):
    return 4.0 / (1.0 + 3.0 * x_h + 4.0 * x_h * np.asarray(ne, dtype=np.float64))


def temperature(u, ne=None, ionisation: str = "ionised", x_h: float = X_H, gamma: float = GAMMA,
                unit_velocity: float = UNIT_VELOCITY_CM_S, mu=None):
    """Temperature [K] of gas with physical specific internal energy ``u`` [unit_velocity²,
    default (km/s)²] (float64 array). μ from ``ne`` (n_e/n_H per particle) where given, else the
    stated ``mu``, else the ``ionisation`` state ("ionised": μ ≈ 0.588, "neutral": μ ≈ 1.22)."""
    if ne is None and mu is not None:
        if not (isinstance(mu, (int, float, np.floating)) and np.isfinite(mu) and mu > 0):
            raise InputError("the mean molecular weight mu must be a number > 0", where="mu", value=mu)
    elif ne is None:
        if ionisation not in ("ionised", "neutral"):
            raise InputError("ionisation must be 'ionised' or 'neutral'", where="ionisation", value=ionisation)
        ne = electron_abundance_ionised(x_h) if ionisation == "ionised" else 0.0
    mu = mean_molecular_weight(ne, x_h) if ne is not None else float(mu)
    u_cgs = np.asarray(u, dtype=np.float64) * unit_velocity ** 2
    return (gamma - 1.0) * u_cgs * mu * PROTON_MASS_G / BOLTZMANN_ERG_K


def _positions(pos, box):
    """Positions as float64, wrapped into [0, box) if periodic, refused where degenerate: a
    non-finite coordinate, a box or span outside ``_LENGTHS`` (squared distances would underflow
    or overflow)."""
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3) + 0.0      # + 0.0: no -0.0
    finite = np.isfinite(pos).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise InputError("coordinates must be finite", where=f"Coordinates[{i}]", value=pos[i].tolist())
    if box:
        if not (np.isfinite(box) and _LENGTHS[0] <= box <= _LENGTHS[1]):
            raise InputError(f"the periodic box must be within {_LENGTHS} length units", where="BoxSize",
                             value=box)
        pos = np.mod(pos, box)
        pos[pos >= box] -= box   # np.mod may round up to exactly box
    elif len(pos) > 1:
        span = float(np.max(np.ptp(pos, axis=0)))
        if span > _LENGTHS[1] or 0 < span < _LENGTHS[0]:
            raise InputError(f"the positions span {span:g} length units, outside {_LENGTHS}: squared "
                             "distances would overflow or underflow", where="Coordinates", value=span)
    return pos


def _tree(pos, box):
    from scipy.spatial import cKDTree  # here: scipy.spatial costs ~1 s of a job's start

    return cKDTree(pos, boxsize=box) if box else cKDTree(pos)


def _masses(mass, n):
    mass = np.broadcast_to(np.asarray(mass, dtype=np.float64), (n,))
    good = (mass > 0) & np.isfinite(mass)
    if n and not np.all(good):
        i = int(np.argmin(good))
        raise InputError("masses must be finite and > 0 to define smoothing lengths", where=f"Masses[{i}]",
                         value=mass[i])
    if n and mass.max() > _LENGTHS[1] * mass.min():     # their ratios would overflow the sums
        i = int(np.argmax(mass))
        raise InputError(f"masses of one type span more than a factor {_LENGTHS[1]:g}", where=f"Masses[{i}]",
                         value=mass[i])
    return mass


def _coincident(pos):
    """(indices, group) of the particles that share their exact position with another, group[k]
    numbering the positions: a hash of each row sorted (O(n log n), not the k-d tree, whose
    queries degrade to O(n) each on a pile of equal points), then exact rows among the few
    whose hashes collide."""
    bits = pos.view(np.uint64)
    with np.errstate(over="ignore"):
        key = bits[:, 0] * np.uint64(0x9E3779B97F4A7C15)
        for col, mul in ((1, 0xBF58476D1CE4E5B9), (2, 0x94D049BB133111EB)):
            key = (key ^ (key >> np.uint64(31)) ^ bits[:, col]) * np.uint64(mul)
    order = np.argsort(key, kind="stable")
    sk = key[order]
    dup = np.zeros(len(pos), bool)
    dup[1:] = sk[1:] == sk[:-1]
    dup[:-1] |= dup[1:]
    cand = order[dup]
    if not cand.size:
        return cand, cand
    _, group, counts = np.unique(pos[cand], axis=0, return_inverse=True, return_counts=True)
    group = group.ravel()
    shared = counts[group] > 1
    return cand[shared], group[shared]


def _neighbour_rounds(tree, pos, k: int, settle, refuse, label=None) -> None:
    """Query every particle's ``k`` nearest neighbours in chunks; ``settle(idx, d, j, k)`` uses a
    chunk's distances ``d`` and indices ``j`` (rows sorted by distance) and returns the mask of
    the particles it settled; the others are queried again with twice as many neighbours, while
    the work stays bounded (``_EXTRA_ROUNDS`` first rounds + ``_EXTRA_MIN`` entries after the
    first): beyond, ``refuse(i, k)`` raises for the first unsettled particle i. ``label``: a
    progress line (rate, ETA: pipeline.progress, ``brief``) every few seconds of a long search."""
    from ..progress import Progress
    meter = Progress(label, len(pos), "particles", brief=True) if label else None
    n = tree.n
    todo = np.arange(len(pos))
    budget = _EXTRA_ROUNDS * len(pos) * k + _EXTRA_MIN
    first = True
    while todo.size:
        if not first:
            budget -= todo.size * k
            if budget < 0:
                refuse(int(todo[0]), k)
        unsolved = []
        rows = max(1, _ENTRIES // k)
        for start in range(0, todo.size, rows):
            idx = todo[start:start + rows]
            d, j = tree.query(pos[idx], k=k, workers=-1)
            d, j = d.reshape(len(idx), k), j.reshape(len(idx), k)
            settled = settle(idx, d, j, k)
            unsolved.append(idx[~settled])
            if meter is not None:
                meter.update(int(np.count_nonzero(settled)))
        todo = np.concatenate(unsolved)
        k, first = min(n, 2 * k), False


def smoothing_length(pos, mass, box=None, n_ngb: float = N_NGB, rtol: float = 1e-7, label=None):
    """h [length unit] with (4π/3) h³ ρ = n_ngb m for every particle (periodic if ``box``).

    Refused (InputError naming the particle) where no h > 0 solves the definition in bounded
    time: particles piled on one point (their own weights reach n_ngb at any h), too few
    particles (in a periodic box: within half the box, the reach of the minimum image), positions
    so degenerate that the neighbour search would grow past its bounded work. ``label``: progress
    lines of a long search (``_neighbour_rounds``)."""
    n = len(pos)
    if n == 0:
        return np.zeros(0)
    own = _UNIT_BALL * kernel_w([0.0])[0]                 # a particle's own weight, 32/3
    if not (n_ngb > own and np.isfinite(n_ngb)):
        raise InputError("n_ngb must be finite and exceed 32/3 (the particle's own weight)", where="n_ngb",
                         value=n_ngb)
    pos = _positions(pos, box)
    mass = _masses(mass, n)
    idx, group = _coincident(pos)
    if idx.size:   # a particle's weights at h -> 0: its own and those of the particles on it
        pile = own * np.bincount(group, weights=mass[idx])[group] / mass[idx]
        if pile.max() >= n_ngb:
            first = np.argmin(np.where(pile >= n_ngb, idx, n))     # the lowest index refused
            i = int(idx[first])
            raise InputError(f"{int(np.sum(group == group[first]))} particles share this position: "
                             f"their own weights reach n_ngb = {n_ngb:g} at any h > 0, so no smoothing "
                             "length solves (4π/3) h³ ρ = n_ngb m", where=f"Coordinates[{i}]",
                             value=pos[i].tolist())
    tree = _tree(pos, box)
    reach = 0.5 * box if box else np.inf                  # the minimum image holds for h <= box/2
    h = np.full(n, np.nan)

    def weights(d, ratio, hh):
        with np.errstate(invalid="ignore", divide="ignore"):
            return _UNIT_BALL * np.sum(ratio * kernel_w(d / hh[:, None]), axis=1)

    def settle(idx, d, j, k):
        ratio = mass[j] / mass[idx, None]
        pile = own * np.sum(ratio * (d == 0), axis=1)      # equal to rounding: d underflows to 0
        if pile.max() >= n_ngb:
            i = int(idx[np.argmax(pile)])
            raise InputError(f"particles coincide with this one to rounding: their own weights reach "
                             f"n_ngb = {n_ngb:g} at any h > 0", where=f"Coordinates[{i}]", value=pos[i].tolist())
        every = k == n or d[:, -1] >= reach                # every neighbour within reach was found
        hi = np.minimum(d[:, -1], reach)
        enough = weights(d, ratio, hi) >= n_ngb
        if not box and k == n:                             # beyond the farthest: h grows to the root
            total = own * ratio.sum(axis=1)
            grow = ~enough & (total > n_ngb) & (hi > 0)
            for _ in range(64):
                if not grow.any():
                    break
                hi[grow] *= 2.0
                enough = weights(d, ratio, hi) >= n_ngb
                grow &= ~enough
        if (every & ~enough).any():
            raise InputError(f"only {n} particles" + (" within half the box" if box else "") +
                             f": the weighted neighbour number cannot reach {n_ngb:g}", where="n_ngb",
                             value=n_ngb)
        h[idx[enough]] = _solve(d[enough], ratio[enough], hi[enough], n_ngb, rtol)
        return enough

    def refuse(i, k):
        raise InputError(f"more than {k} neighbours do not reach n_ngb = {n_ngb:g}: degenerate positions "
                         "(an isolated particle, a shell); refused rather than an O(n²) search",
                         where=f"Coordinates[{i}]", value=pos[i].tolist())

    # ~N_ngb lie inside h; the few short of it are re-queried with more neighbours
    _neighbour_rounds(tree, pos, min(n, int(1.5 * n_ngb) + 8), settle, refuse, label)
    return _finite(h, "no positive, finite smoothing length solves the definition here", "Coordinates", pos)


def _solve(d, ratio, hi, n_ngb, rtol):
    """Safeguarded Newton for f(h) = (4π/3) Σ ratio·w(d/h) − n_ngb = 0 (f increases with h),
    iterating only the rows not yet converged to ``rtol`` (at most 200 steps, each halving the
    bracket [lo, hi] at worst)."""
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


def density(pos, mass, h, box=None, label=None):
    """SPH density ρ_i = Σ_j m_j W(r_ij, h_i) over same-type neighbours (periodic if ``box``).

    Particles piled on one position count as one neighbour of their summed mass (the same sum;
    the k-d tree degrades on piles). Refused: h outside (0, box/2] (beyond half a periodic box the
    minimum image misses neighbours), and an h that holds so many neighbours that the sum would
    outgrow its bounded work."""
    n = len(pos)
    if n == 0:
        return np.zeros(0)
    pos = _positions(pos, box)
    mass = _masses(mass, n)
    h = np.asarray(h, dtype=np.float64)
    reach = 0.5 * box if box else np.inf
    good = (h >= _LENGTHS[0]) & (h <= reach) & np.isfinite(h)
    if not np.all(good):
        i = int(np.argmin(good))
        raise InputError(f"smoothing lengths must be finite, at least {_LENGTHS[0]:g} and at most half the "
                         "periodic box to define densities", where=f"SmoothingLength[{i}]", value=float(h[i]))
    idx, group = _coincident(pos)
    points, weight = pos, mass
    if idx.size:   # one tree point per position, carrying the mass of all the particles on it
        alone = np.ones(n, bool)
        alone[idx] = False
        first = idx[np.unique(group, return_index=True)[1]]
        points = np.concatenate([pos[alone], pos[first]])
        weight = np.concatenate([mass[alone], np.bincount(group, weights=mass[idx])])
    tree = _tree(points, box)
    m = len(points)
    rho = np.empty(n)

    def settle(idx, d, j, k):
        complete = (d[:, -1] >= h[idx]) | (k == m)   # every neighbour inside h was found
        hh = h[idx, None]
        rho_c = np.sum(weight[j] * kernel_w(d / hh), axis=1) / hh[:, 0] ** 3
        rho[idx[complete]] = rho_c[complete]
        return complete

    def refuse(i, k):
        raise InputError(f"h holds more than {k} neighbours (n_ngb is {N_NGB}): refused rather than an "
                         "O(n²) sum", where=f"SmoothingLength[{i}]", value=float(h[i]))

    with np.errstate(over="ignore"):
        _neighbour_rounds(tree, pos, min(m, 2 * N_NGB + 1), settle, refuse, label)
    return _finite(rho, "the density overflows (h too small for the mass)", "SmoothingLength", h)


def _finite(value, message, name, source):
    """``value`` if every entry is finite and > 0, else an InputError naming the first other."""
    good = np.isfinite(value) & (value > 0)
    if not good.all():
        i = int(np.argmin(good))
        raise InputError(message, where=f"{name}[{i}]", value=float(source[i]) if source.ndim == 1
                         else source[i].tolist())
    return value


def density_from_h(mass, h, n_ngb: float = N_NGB):
    """ρ = n_ngb m / ((4π/3) h³), exact for h from ``smoothing_length``."""
    return n_ngb * np.asarray(mass, np.float64) / (4.0 / 3.0 * np.pi * np.asarray(h, np.float64) ** 3)
