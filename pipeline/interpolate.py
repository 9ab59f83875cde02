"""Frames between snapshots: particles moved along their orbits (docs/interpolation.md).

    from pipeline import interpolate, snapshot
    a, b = snapshot.open("snap_040.hdf5"), snapshot.open("snap_041.hdf5")
    target = interpolate.target(a, b, redshift=1.5)          # or scale_factor=, fraction=, time=
    particles, header = interpolate.between(a, b, target, needs={0: ["Density"], 1: []})
    interpolate.write("frame.hdf5", particles, header)       # HDF5, GADGET-4 layout, atomically

The rules, each in one function below:

- **Time** (``Epoch``, ``target``). A cosmological run is parametrised by the scale factor a, any
  other by its time t. The target is a scale factor, a redshift, a time, or a fraction of the
  way from A to B with a ``spacing`` (``log_a``: of ln a, the default; ``a``; ``time``: of cosmic
  time). It must lie in [A, B]; A must be earlier than B.
- **Matching** (``match``): particles are paired by ParticleIDs over all types, so a particle
  that changed type (gas → star) stays one particle. IDs that repeat within a snapshot (GADGET-3
  star spawning gives the star its parent's ID) are paired by (ID, type, order of appearance).
- **Positions**: cubic Hermite in comoving coordinates over a (or t), from both ends' positions
  and dx/da (core/interpolate.h). dx/da = v_pec / (a² H(a)) with the file's own cosmology;
  v_pec = √a · u for GADGET, AREPO and GIZMO files (their ``Velocities`` are u = v_pec/√a:
  GADGET-4's writer scales them by a^0.5, TNG's documentation gives km/s √a), v_pec = u for SWIFT
  (a dx/dt, a-scale exponent 0). In a periodic box the displacement is taken to its minimum image.
  The written velocity is the Hermite derivative, in GADGET's convention u = v_pec/√a.
- **Fields**: positive fields (h, ρ, u, T, abundances, ...) log-linear in ln a (in t for a
  non-cosmological run) where both ends are > 0, linear otherwise (zeros, signed fields such as
  the potential); equal values stay bit-exact. Integer fields come from the nearer snapshot.
- **Masses**: linear in the Hermite fraction s between A's and B's mass, a particle absent from
  one snapshot counting as mass 0 there. A particle whose mass did not change keeps it exactly
  (bit for bit); the total mass is exactly (1 − s) M_A + s M_B, so it is conserved whenever the
  run conserves it.
- **Particles in one snapshot only** (``Rule`` documents it; tests/test_interpolate.py tests it):
  a particle that changed type (gas → star, same ID) takes A's type before the midpoint (s < ½)
  and B's from it on, with that snapshot's other fields, its mass linear as above (conserved);
  a particle present in A only (an AREPO cell derefined, gas swallowed by a black hole, a merged
  black hole) drifts on from A with A's velocity while its mass fades to 0 at B; one present in
  B only (an AREPO cell refined, a SWIFT split particle) is drifted back from B with B's velocity
  while its mass grows from 0; its other fields are those of the one snapshot. A star new in B
  whose ``StellarFormationTime`` lies in (A, B] (a star spawned with an ID of its own) appears
  at that time, whole, drifted back from B: a points layer shows it when it forms (the total
  mass then exceeds the linear one by the part of its parent's loss not yet interpolated).
- **Output**: the fields the scene needs (or every field stored in both), with Coordinates,
  Velocities, ParticleIDs and Masses, in the GADGET convention: Time = a, comoving positions and
  h (support radius), comoving density, physical internal energy, u = v_pec/√a, the input's unit
  system, kernel and periodicity in /Parameters and /Config. Written atomically.

Bad input is an ``InputError`` naming the file and key: A and B of different runs (box, cosmology,
units, kernel or code differ), no common IDs, A not earlier than B, a target outside [A, B].

The time model is the snapshot's (``Snapshot.scale_factor``, ``.time``, ``.cosmology``: H(a)
and cosmic time from the file's own Ω_m, Ω_Λ, Ω_r, w, h; docs/formats.md); ``Epoch`` holds it
with the velocity scaling of the file (``snapshot.fields.physical_factor``).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace

import numpy as np

from . import _core
from .constants import GYR_S, MPC_CM
from .errors import InputError

SPACINGS = ("log_a", "a", "time")
#: fields interpolated linearly even where positive (they change sign or are not scale-like)
LINEAR = frozenset({"Potential", "Acceleration", "MagneticField", "Velocities", "Coordinates",
                    "StellarFormationTime", "DivergenceOfVelocity", "VelocityDivergence"})
#: what every output type carries, whatever the scene needs
ALWAYS = ("Coordinates", "Velocities", "ParticleIDs", "Masses")


# -- time -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Epoch:
    """One snapshot's place in time (from ``pipeline.snapshot``'s time model) and how its
    stored velocities become dx/dp (p = a for a comoving run, else the time t in Gyr).

    ``cosmology``: the file's ``pipeline.snapshot.cosmology.Cosmology``; ``t``: cosmic time in
    Gyr (the code's time in Gyr without cosmology); ``velocity_to_peculiar``: v_pec per stored
    velocity (√a for GADGET/AREPO/GIZMO, 1 for SWIFT; the snapshot's scaling of Velocities);
    ``dxdp``: comoving length units per unit p per stored velocity unit."""
    path: str
    code: str
    cosmological: bool
    a: float
    t: float
    cosmology: object
    length_cm: float      # one comoving length unit, cm (1/h folded in)
    velocity_cm_s: float
    box: float
    periodic: bool
    kernel: str
    velocity_to_peculiar: float
    dxdp: float

    @property
    def p(self) -> float:
        """The interpolation parameter: a (cosmological) or t."""
        return self.a if self.cosmological else self.t

    def hubble(self, a: float) -> float:
        """H(a) in 1/s, from the file's cosmology."""
        return self.cosmology.hubble(a) * 1e5 / MPC_CM

    def dxdp_at(self, a: float) -> float:
        """dx/dp (comoving length units) per unit peculiar velocity (velocity units) at ``a``:
        1/(a² H(a)) for p = a, one Gyr of travel for p = t."""
        if not self.cosmological:
            return self.velocity_cm_s * GYR_S / self.length_cm
        return self.velocity_cm_s / (a * a * self.hubble(a) * self.length_cm)

    def age_gyr(self, a: float) -> float:
        return self.cosmology.age_gyr(a)

    def scale_factor_at(self, t_gyr: float, lo: float, hi: float) -> float:
        """The scale factor in [lo, hi] at cosmic time ``t_gyr`` (the inverse of age_gyr)."""
        for _ in range(60):
            mid = math.sqrt(lo * hi)
            if self.age_gyr(mid) < t_gyr:
                lo = mid
            else:
                hi = mid
        return math.sqrt(lo * hi)


def epoch(snap) -> Epoch:
    """The ``Epoch`` of an open ``pipeline.snapshot.Snapshot``: its ``scale_factor``, ``time``,
    ``cosmology`` and the physical scaling of its Velocities (``snapshot.fields``)."""
    from .snapshot.fields import physical_factor
    where = str(snap.files[0])
    cosmo = snap.cosmology
    cosmological = bool(snap.cosmological)
    units = snap.units
    h = cosmo.h
    length = units["length_cm"] / (h if units.get("little_h") and h > 0 else 1.0)
    a = float(snap.scale_factor) if cosmological else 1.0
    if cosmological and not (a > 0 and math.isfinite(a)):
        raise InputError("a cosmological snapshot needs a scale factor > 0", where=f"{where}: scale factor", value=a)
    if cosmological and not cosmo.stated:
        raise InputError(f"dx/da = v/(a² H(a)) needs the run's cosmology, and the file states Ω_m = "
                         f"{cosmo.Omega_m:g}, h = {cosmo.h:g} ({cosmo.source})", where=f"{where}: cosmology")
    if snap.time is None:
        raise InputError(f"the snapshot's time is unknown ({snap.time_source})", where=f"{where}: time")
    vpec = 1.0
    for t in range(len(snap.counts)):
        if snap.counts[t] and "Velocities" in snap.fields(t):
            vpec = physical_factor(snap, t, "Velocities")
            break
    e = Epoch(path=where, code=snap.code, cosmological=cosmological, a=a, t=float(snap.time), cosmology=cosmo,
              length_cm=length, velocity_cm_s=units["velocity_cm_s"],
              box=float(snap.header["BoxSize"]) if snap.periodic else 0.0, periodic=bool(snap.periodic),
              kernel=snap.kernel, velocity_to_peculiar=float(vpec), dxdp=0.0)
    return replace(e, dxdp=e.velocity_to_peculiar * e.dxdp_at(a))


@dataclass(frozen=True)
class Target:
    """Where the interpolated frame sits: ``s`` the Hermite fraction (of a, or of t), ``w`` the
    fraction of ln a (of t) for log-linear fields, and the frame's own a, redshift and time."""
    a: float
    t: float
    s: float
    w: float
    cosmological: bool

    @property
    def redshift(self) -> float:
        return 1.0 / self.a - 1.0 if self.cosmological else 0.0

    @property
    def p(self) -> float:
        return self.a if self.cosmological else self.t


def check_pair(ea: Epoch, eb: Epoch) -> None:
    """A and B must be two moments of one run, A first: else an InputError naming B's key."""
    where = f"{eb.path}: header"
    if ea.cosmological != eb.cosmological:
        raise InputError(f"A ({ea.path}) is {'' if ea.cosmological else 'not '}cosmological, B is "
                         f"{'' if eb.cosmological else 'not '}: not one run", where=f"{where} Cosmological")
    ca, cb = ea.cosmology, eb.cosmology
    for key, x, y in (("BoxSize", ea.box, eb.box), ("Omega0", ca.Omega_m, cb.Omega_m),
                      ("OmegaLambda", ca.Omega_Lambda, cb.Omega_Lambda), ("HubbleParam", ca.h, cb.h),
                      ("OmegaBaryon", ca.Omega_b or 0.0, cb.Omega_b or 0.0), ("Omega_r", ca.Omega_r, cb.Omega_r),
                      ("w_0", ca.w_0, cb.w_0), ("w_a", ca.w_a, cb.w_a),
                      ("UnitLength_in_cm", ea.length_cm, eb.length_cm),
                      ("UnitVelocity_in_cm_per_s", ea.velocity_cm_s, eb.velocity_cm_s)):
        if key == "OmegaBaryon" and not (ca.Omega_b and cb.Omega_b):
            continue                      # stated by one file only (GADGET-4 writes it, ICs do not)
        if not math.isclose(x, y, rel_tol=1e-6, abs_tol=0.0):
            raise InputError(f"{key} = {y:.10g} differs from A's {x:.10g} ({ea.path}): A and B are not "
                             "from one run", where=f"{where} {key}")
    if ea.periodic != eb.periodic:
        raise InputError(f"periodic here but not in A ({ea.path}) or the reverse: not one run",
                         where=f"{where} BoxSize")
    if ea.code != eb.code:
        raise InputError(f"written by {eb.code}, A ({ea.path}) by {ea.code}: not one run", where=f"{where} Code")
    if ea.kernel != eb.kernel:
        raise InputError(f"kernel {eb.kernel}, A's ({ea.path}) {ea.kernel}: not one run", where=f"{eb.path}: kernel")
    if not eb.p > ea.p:
        key = "scale factor" if ea.cosmological else "time"
        raise InputError(f"{key} {eb.p:.10g} is not later than A's {ea.p:.10g} ({ea.path}): give A the "
                         "earlier snapshot", where=f"{where} Time ({key})")


def target(ea: Epoch, eb: Epoch, scale_factor=None, redshift=None, time=None, fraction=None,
           spacing: str = "log_a", where: str | None = None) -> Target:
    """The ``Target`` between A and B given by exactly one of ``scale_factor``, ``redshift``,
    ``time`` (cosmic time in Gyr, or the file's time for a non-cosmological run) and
    ``fraction`` (of ``spacing``: log_a, a or time). Outside [A, B]: an InputError naming the
    option (``where`` prefixes it, e.g. a config key)."""
    ea = ea if isinstance(ea, Epoch) else epoch(ea)
    eb = eb if isinstance(eb, Epoch) else epoch(eb)
    check_pair(ea, eb)
    given = {k: v for k, v in (("scale-factor", scale_factor), ("redshift", redshift), ("time", time),
                               ("fraction", fraction)) if v is not None}
    if len(given) != 1:
        raise InputError("give exactly one of --scale-factor, --redshift, --time, --fraction",
                         where=where or "target", value=sorted(given))
    (key, value), = given.items()
    name = where or f"--{key}"
    if not (isinstance(value, (int, float, np.number)) and math.isfinite(value)):
        raise InputError("must be a finite number", where=name, value=value)
    value = float(value)
    if spacing not in SPACINGS:
        raise InputError(f"spacing must be one of {SPACINGS}", where=where or "--spacing", value=spacing)
    cosmo = ea.cosmological
    if not cosmo and key in ("scale-factor", "redshift"):
        raise InputError("A and B are not cosmological: give --time or --fraction", where=name)
    if key == "fraction":
        if not 0.0 <= value <= 1.0:
            raise InputError("must lie in [0, 1]", where=name, value=value)
        if not cosmo or spacing == "time":
            t = (1 - value) * ea.t + value * eb.t
            a = ea.scale_factor_at(t, lo=ea.a * 0.999, hi=eb.a * 1.001) if cosmo else 1.0
            a = min(max(a, ea.a), eb.a) if cosmo else a
        elif spacing == "a":
            a = (1 - value) * ea.a + value * eb.a
        else:
            a = math.exp((1 - value) * math.log(ea.a) + value * math.log(eb.a))
        if value in (0.0, 1.0):
            a = ea.a if value == 0.0 else eb.a
    elif key == "time":
        if not (ea.t * (1 - 1e-12) <= value <= eb.t * (1 + 1e-12)):
            raise InputError(f"outside [{ea.t:.6g}, {eb.t:.6g}], the times of A and B", where=name, value=value)
        a = ea.scale_factor_at(value, lo=ea.a * 0.999, hi=eb.a * 1.001) if cosmo else 1.0
        a = min(max(a, ea.a), eb.a) if cosmo else a
        if not cosmo:
            t = value
    else:
        a = value if key == "scale-factor" else (1.0 / (1.0 + value) if value > -1 else float("nan"))
        lo, hi = (ea.a, eb.a) if key == "scale-factor" else (1 / ea.a - 1, 1 / eb.a - 1)
        if not (ea.a * (1 - 1e-12) <= a <= eb.a * (1 + 1e-12)):
            raise InputError(f"outside [{min(lo, hi):.6g}, {max(lo, hi):.6g}], the {key.replace('-', ' ')}s "
                             f"of A ({ea.path}) and B ({eb.path})", where=name, value=value)
        a = min(max(a, ea.a), eb.a)
    if cosmo:
        s = (a - ea.a) / (eb.a - ea.a)
        w = math.log(a / ea.a) / math.log(eb.a / ea.a)
        t = ea.age_gyr(a)
    else:
        s = w = (t - ea.t) / (eb.t - ea.t)
    return Target(a=a, t=t, s=min(max(s, 0.0), 1.0), w=min(max(w, 0.0), 1.0), cosmological=cosmo)


# -- matching -------------------------------------------------------------------------------
@dataclass
class Match:
    """Pairs and singles over the concatenation of all types (rows of ``ids_a``/``ids_b``):
    ``pa[k]`` of A is ``pb[k]`` of B; ``only_a``/``only_b`` rows have no partner."""
    pa: np.ndarray
    pb: np.ndarray
    only_a: np.ndarray
    only_b: np.ndarray
    method: str = ""
    repeated: int = 0      # IDs that repeat within A or B (paired by ID, type, order)


def _pair_sorted(keys_a: list, keys_b: list):
    """Pairs (ra, rb) of rows with equal key tuples (each key unique within its side), by one
    lexsort of both sides together."""
    na = len(keys_a[0])
    cols = [np.concatenate([ka, kb]) for ka, kb in zip(keys_a, keys_b)]
    side = np.concatenate([np.zeros(na, np.int8), np.ones(len(keys_b[0]), np.int8)])
    order = np.lexsort([side] + cols[::-1])
    same = np.ones(len(order) - 1, bool) if len(order) > 1 else np.zeros(0, bool)
    for c in cols:
        cs = c[order]
        same &= cs[1:] == cs[:-1]
    k = np.flatnonzero(same)
    ra, rb = order[k], order[k + 1] - na
    return ra, rb


def _occurrence(ids, types):
    """For each row, how many earlier rows share its (ID, type): 0, 1, ..."""
    order = np.lexsort((np.arange(len(ids)), types, ids))
    si, st = ids[order], types[order]
    new = np.ones(len(order), bool)
    new[1:] = (si[1:] != si[:-1]) | (st[1:] != st[:-1])
    start = np.maximum.accumulate(np.where(new, np.arange(len(order)), 0))
    occ = np.empty(len(order), np.int64)
    occ[order] = np.arange(len(order)) - start
    return occ


def match(ids_a, ids_b, types_a=None, types_b=None, where_a="A", where_b="B") -> Match:
    """Pair the particles of A and B by ParticleIDs (``Match``). ``types_*``: each row's type,
    used only where an ID repeats within a snapshot. No common ID at all is an InputError."""
    ids_a = np.asarray(ids_a).astype(np.uint64, copy=False).ravel()
    ids_b = np.asarray(ids_b).astype(np.uint64, copy=False).ravel()
    na, nb = len(ids_a), len(ids_b)
    if not na or not nb:
        raise InputError("no particles to match", where=where_a if not na else where_b)
    lo = min(int(ids_a.min()), int(ids_b.min()))
    span = max(int(ids_a.max()), int(ids_b.max())) - lo + 1
    repeated = 0
    if span <= 4 * (na + nb) + 4096:        # IDs nearly dense (1..N, as most codes give): tables
        lib = _core.lib()
        pb_of_a = np.empty(na, np.int64)
        paired = np.empty(nb, np.uint8)
        bad, side = _core.ffi.new("int64_t *"), _core.ffi.new("int32_t *")
        code = lib.gaepsi_interp_match_dense(na, _core.ptr(ids_a, "const uint64_t *"), nb,
                                             _core.ptr(ids_b, "const uint64_t *"), lo, span,
                                             _core.ptr(pb_of_a, "int64_t *"), _core.ptr(paired, "uint8_t *"),
                                             bad, side)
        if code == lib.GAEPSI_OK:
            has = pb_of_a >= 0
            if has.all():
                pa, pb, only_a = np.arange(na, dtype=np.int64), pb_of_a, np.zeros(0, np.int64)
            else:
                pa = np.flatnonzero(has)
                pb, only_a = pb_of_a[pa], np.flatnonzero(~has)
            only_b = np.zeros(0, np.int64) if paired.all() else np.flatnonzero(paired == 0)
            return _checked(Match(pa, pb, only_a, only_b, "dense table"), where_a, where_b)
        _core.check(code if code != lib.GAEPSI_EINPUT else lib.GAEPSI_OK, "gaepsi_interp_match_dense")
        # a repeated ID: the sorted path below pairs them by (ID, type, order)
    # sorted path: sparse IDs, or IDs that repeat within a snapshot
    sa, sb = np.sort(ids_a), np.sort(ids_b)
    dup_a = np.unique(sa[1:][sa[1:] == sa[:-1]])
    dup_b = np.unique(sb[1:][sb[1:] == sb[:-1]])
    dup = np.union1d(dup_a, dup_b)
    repeated = len(dup)
    if not repeated:
        pa, pb = _pair_sorted([ids_a], [ids_b])
        method = "sort"
    else:
        if types_a is None or types_b is None:
            raise InputError(f"{repeated} ParticleIDs repeat within a snapshot (e.g. {int(dup[0])}); "
                             "pairing them needs the particle types", where=where_a if len(dup_a) else where_b)
        types_a = np.asarray(types_a, np.int64)
        types_b = np.asarray(types_b, np.int64)
        in_a, in_b = np.isin(ids_a, dup), np.isin(ids_b, dup)
        ra, rb = np.flatnonzero(~in_a), np.flatnonzero(~in_b)
        pa1, pb1 = _pair_sorted([ids_a[ra]], [ids_b[rb]])
        da, db = np.flatnonzero(in_a), np.flatnonzero(in_b)
        occ_a, occ_b = _occurrence(ids_a[da], types_a[da]), _occurrence(ids_b[db], types_b[db])
        pa2, pb2 = _pair_sorted([ids_a[da], types_a[da], occ_a], [ids_b[db], types_b[db], occ_b])
        pa = np.concatenate([ra[pa1], da[pa2]])
        pb = np.concatenate([rb[pb1], db[pb2]])
        order = np.argsort(pa, kind="stable")
        pa, pb = pa[order], pb[order]
        method = "sort (repeated IDs by ID, type, order)"
    if not (pa[1:] >= pa[:-1]).all() if len(pa) > 1 else False:
        order = np.argsort(pa, kind="stable")
        pa, pb = pa[order], pb[order]
    has_a = np.zeros(na, bool)
    has_a[pa] = True
    has_b = np.zeros(nb, bool)
    has_b[pb] = True
    out = Match(pa, pb, np.flatnonzero(~has_a), np.flatnonzero(~has_b), method, repeated)
    return _checked(out, where_a, where_b)


def _checked(m: Match, where_a, where_b) -> Match:
    if not len(m.pa):
        raise InputError(f"no ParticleIDs in common with A ({where_a}): not two snapshots of one run",
                         where=f"{where_b}: ParticleIDs")
    return m


# -- the particles of one snapshot, all types together -------------------------------------------
@dataclass
class _Side:
    """One snapshot's particles concatenated over types: rows ordered by type, then file order."""
    epoch: Epoch
    counts: list
    start: np.ndarray           # first row of each type
    ids: np.ndarray
    types: np.ndarray
    x: np.ndarray               # (n, 3) float64 comoving
    u: np.ndarray               # (n, 3) float64 stored velocities
    mass: np.ndarray            # (n,) float64
    fields: dict = field(default_factory=dict)   # ptype -> {name: array} (the type's rows)
    double: bool = False
    born: np.ndarray | None = None   # (n,) formation scale factor/time where stored (stars), else nan


def _read_side(snap, needs: dict, types: list) -> _Side:
    """Positions, velocities, masses and IDs of ``types`` concatenated (positions and velocities
    in the stored float precision, float64 if any type stores it), the ``needs`` fields of each."""
    e = epoch(snap)
    counts = [int(c) if t in types else 0 for t, c in enumerate(snap.counts)]
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    n = int(start[-1])
    pos = {t: snap.read(t, "Coordinates") for t, c in enumerate(counts) if c}
    double = any(p.dtype == np.float64 for p in pos.values())
    ftype = np.float64 if double else np.float32
    if len(pos) == 1:                       # one type: no copy
        (t0, x), = pos.items()
        x = np.ascontiguousarray(x, ftype)
        u = np.ascontiguousarray(snap.read(t0, "Velocities"), ftype)
    else:
        x = np.empty((n, 3), ftype)
        u = np.empty((n, 3), ftype)
    mass = np.empty(n, np.float64)
    ids = np.empty(n, np.uint64)
    types = np.empty(n, np.int8)
    fields = {}
    born = np.full(n, np.nan)
    for t, c in enumerate(counts):
        if not c:
            continue
        sl = slice(start[t], start[t + 1])
        if len(pos) > 1:
            x[sl] = pos[t]
            u[sl] = snap.read(t, "Velocities")
        mass[sl] = snap.read(t, "Masses")
        ids[sl] = snap.read(t, "ParticleIDs")
        types[sl] = t
        fields[t] = {}
        if "StellarFormationTime" in snap.fields(t):
            born[sl] = snap.read(t, "StellarFormationTime")
        for name in needs.get(t, ()):
            fields[t][name] = _physical_field(snap, e, t, name)
    return _Side(e, counts, start, ids, types, x, u, mass, fields, double, born)


def _physical_field(snap, e: Epoch, ptype: int, name: str) -> np.ndarray:
    """A field in the GADGET convention written out: the internal energy physical (SWIFT stores
    it comoving: its a-scale exponent, ``snapshot.fields.physical_factor``), every other field as
    stored (comoving, as GADGET writes them)."""
    arr = snap.read(ptype, name)
    if name == "InternalEnergy" and e.cosmological:
        from .snapshot.fields import physical_factor
        factor = physical_factor(snap, ptype, name)
        if factor != 1.0:
            arr = (arr * factor).astype(arr.dtype, copy=False)
    return arr


def _fields_of(snap, ptype: int, wanted) -> list:
    """The fields of ``ptype`` to carry: ``wanted`` (None: every stored one) that the snapshot
    has (stored or derivable), minus ALWAYS; Temperature from InternalEnergy where not stored."""
    have = snap.fields(ptype)
    stored = [n for n, k in snap.describe().get(ptype, {}).items() if not k.startswith(("derived", "mass table"))]
    out = []
    for name in (stored if wanted is None else wanted):
        if name in ALWAYS or name in out:
            continue
        if name == "Temperature" and "Temperature" not in stored and "InternalEnergy" in have:
            out += [n for n in ("InternalEnergy", "ElectronAbundance") if n in stored and n not in out]
            continue
        if name in have:
            out.append(name)
        elif wanted is not None:
            raise InputError(f"PartType{ptype} has no {name} (the scene needs it)",
                             where=f"{snap.files[0]}: PartType{ptype}/{name}")
    return out


#: types a particle may change between (gas → star → black hole; GADGET/AREPO/SWIFT numbering)
BARYONS = (0, 4, 5)


def types_read(snap_a, snap_b, needs=None) -> list:
    """The types read: those written (``needs``' keys; None: all), plus the other baryonic
    types when one is written, so that a gas particle that became a star is matched, not lost."""
    ntypes = max(len(snap_a.counts), len(snap_b.counts))
    present = [t for t in range(ntypes) if any(t < len(s.counts) and s.counts[t] for s in (snap_a, snap_b))]
    if needs is None:
        return present
    want = {int(t) for t in needs}
    if want & set(BARYONS):
        want |= set(BARYONS)
    return [t for t in present if t in want]


def plan_fields(snap_a, snap_b, needs=None) -> dict:
    """ptype -> the fields written for it: those ``needs`` asks for (None: stored in both)
    present in each snapshot that has the type; only the types ``needs`` names are written."""
    out = {}
    for t in range(max(len(snap_a.counts), len(snap_b.counts))):
        have = [s for s in (snap_a, snap_b) if t < len(s.counts) and s.counts[t]]
        if not have or (needs is not None and t not in needs):
            continue
        wanted = None if needs is None else list(needs.get(t, []))
        lists = [_fields_of(s, t, wanted) for s in have]
        common = [n for n in lists[0] if all(n in other for other in lists[1:])]
        out[t] = common
    return out


# -- the interpolation ----------------------------------------------------------------------
@dataclass
class Report:
    """What ``between`` did: counts of pairs, type changes and singles, and the match method."""
    pairs: int = 0
    type_changed: int = 0
    only_a: int = 0
    only_b: int = 0
    written: dict = field(default_factory=dict)   # ptype -> particles written
    method: str = ""
    repeated_ids: int = 0
    born: int = 0          # of only_b: stars whose formation time lies in (A, B]
    read_cpu_s: float = 0.0          # CPU seconds reading both snapshots
    interpolate_cpu_s: float = 0.0   # CPU seconds of the rest: matching, Hermite, fields


def _threads(threads):
    return 0 if threads is None else int(threads)


def _call(name, *args):
    lib = _core.lib()
    bad = _core.ffi.new("int64_t *")
    code = getattr(lib, name)(*args, bad)
    if code != 0:     # the arrays are built here: a refusal is a bug, not bad input
        from .errors import CoreError
        raise CoreError(f"{name} returned {code} (first bad row {bad[0]})")


def _idx(a):
    return _core.ptr(a, "const int64_t *") if a is not None else _core.ffi.NULL


def _float(a):
    """(C-contiguous float32/float64 array, its core dtype code): other dtypes become float64."""
    a = np.asarray(a)
    if a.dtype not in (np.float32, np.float64):
        a = a.astype(np.float64)
    a = np.ascontiguousarray(a)
    return a, (1 if a.dtype == np.float64 else 0)


def _rows(idx):
    return None if idx is None else np.ascontiguousarray(idx, np.int64)


def _out_dtype(*arrays):
    return np.float64 if any(np.asarray(a).dtype == np.float64 for a in arrays) else np.float32


def hermite(x_a, u_a, x_b, u_b, ia, ib, ea: Epoch, eb: Epoch, tgt: Target, threads=None, dtype=None):
    """Positions (n, 3) and velocities (n, 3; GADGET convention u = v_pec/√a) of the pairs
    (rows ``ia`` of A, ``ib`` of B; float32 or float64 arrays, computed in double; the output
    float64 if any input is, or ``dtype``)."""
    (x_a, ta), (u_a, _), (x_b, tb), (u_b, _) = _float(x_a), _float(u_a), _float(x_b), _float(u_b)
    u_a, u_b = u_a.astype(x_a.dtype, copy=False), u_b.astype(x_b.dtype, copy=False)
    ia, ib = _rows(ia), _rows(ib)
    n = len(ia) if ia is not None else len(x_a)
    dtype = np.dtype(dtype or _out_dtype(x_a, x_b))
    xo = np.empty((n, 3), dtype)
    vo = np.empty((n, 3), dtype)
    _core.lib()                                  # declares the core's types first
    hm = _core.ffi.new("gaepsi_hermite_t *")
    hm.s, hm.delta = tgt.s, eb.p - ea.p
    hm.ca, hm.cb = ea.dxdp, eb.dxdp
    hm.cout = _velocity_out(ea, tgt)
    hm.box = ea.box
    _call("gaepsi_interp_hermite", hm, n, _core.ffi.from_buffer(x_a), _core.ffi.from_buffer(u_a), ta, _idx(ia),
          len(x_a), _core.ffi.from_buffer(x_b), _core.ffi.from_buffer(u_b), tb, _idx(ib), len(x_b),
          _core.ffi.from_buffer(xo), _core.ffi.from_buffer(vo), int(dtype == np.float64), _threads(threads))
    return xo, vo


def _velocity_out(e: Epoch, tgt: Target) -> float:
    """Written velocity (GADGET convention) per unit dx/dp at the target."""
    if not tgt.cosmological:
        return 1.0 / e.dxdp_at(1.0)
    return 1.0 / (e.dxdp_at(tgt.a) * math.sqrt(tgt.a))


def drift(x, u, rows, e: Epoch, tgt: Target, threads=None, dtype=None):
    """Particles of one snapshot only (``rows`` of it), drifted from it to the target with their
    own velocity: (positions, velocities in GADGET's convention)."""
    (x, t), (u, _) = _float(x), _float(u)
    u = u.astype(x.dtype, copy=False)
    rows = _rows(rows)
    n = len(rows) if rows is not None else len(x)
    dtype = np.dtype(dtype or x.dtype)
    xo = np.empty((n, 3), dtype)
    vo = np.empty((n, 3), dtype)
    c_dp = e.dxdp * (tgt.p - e.p)
    # stored velocity -> v_pec -> written u at the target
    vfac = e.velocity_to_peculiar / (math.sqrt(tgt.a) if tgt.cosmological else 1.0)
    _call("gaepsi_interp_drift", n, _core.ffi.from_buffer(x), _core.ffi.from_buffer(u), t, _idx(rows), len(x),
          c_dp, vfac, e.box, _core.ffi.from_buffer(xo), _core.ffi.from_buffer(vo), int(dtype == np.float64),
          _threads(threads))
    return xo, vo


def blend(fa, fb, ia, ib, w, log_ok=True, threads=None) -> np.ndarray:
    """One field for pairs (rows ``ia`` of ``fa``, ``ib`` of ``fb``): log-linear with weight
    ``w`` where both ends are > 0 and ``log_ok``, linear otherwise; equal ends stay exact. The
    result has the wider of the two float dtypes."""
    (fa, ta), (fb, tb) = _float(fa), _float(fb)
    comps = 1 if fa.ndim == 1 else int(np.prod(fa.shape[1:]))
    if (1 if fb.ndim == 1 else int(np.prod(fb.shape[1:]))) != comps:
        raise InputError(f"{comps} components in A, {fb.shape[1:]} in B", where="field")
    ia, ib = _rows(ia), _rows(ib)
    n = len(ia) if ia is not None else len(fa)
    dtype = np.dtype(_out_dtype(fa, fb))
    out = np.empty((n,) + fa.shape[1:], dtype)
    _call("gaepsi_interp_field", n, comps, _core.ffi.from_buffer(fa), ta, _idx(ia), len(fa),
          _core.ffi.from_buffer(fb), tb, _idx(ib), len(fb), float(w), int(bool(log_ok)),
          _core.ffi.from_buffer(out), int(dtype == np.float64), _threads(threads))
    return out


def between(snap_a, snap_b, tgt: Target | None = None, needs=None, threads=None, report: Report | None = None,
            **target_kw):
    """The particles at ``tgt`` (a ``Target``, or ``target``'s keywords) between open snapshots
    A and B: ``({ptype: {name: array}}, header)`` for ``write``. ``needs``: {ptype: [field, ...]}
    (a scene's ``needs()``; None: every field stored in both). ``report`` is filled in, with the
    CPU seconds of reading and of the interpolation itself."""
    clock = time.process_time()
    ea, eb = epoch(snap_a), epoch(snap_b)
    if tgt is None:
        tgt = target(ea, eb, **target_kw)
    else:
        check_pair(ea, eb)
    plan = plan_fields(snap_a, snap_b, needs)
    types = types_read(snap_a, snap_b, needs)
    A = _read_side(snap_a, plan, types)
    B = _read_side(snap_b, plan, types)
    rep = report if report is not None else Report()
    rep.read_cpu_s, clock = time.process_time() - clock, time.process_time()
    m = match(A.ids, B.ids, A.types, B.types, where_a=ea.path, where_b=eb.path)
    rep.pairs, rep.only_a, rep.only_b, rep.method, rep.repeated_ids = (
        len(m.pa), len(m.only_a), len(m.only_b), m.method, m.repeated)
    s = tgt.s
    dtype = np.float64 if A.double or B.double else np.float32
    # pa ascends without repeats: every row of A paired means pa is A's rows in order (no gather)
    x_pair, v_pair = hermite(A.x, A.u, B.x, B.u, None if len(m.pa) == len(A.ids) else m.pa, m.pb, ea, eb, tgt,
                             threads, dtype)
    ta, tb = A.types[m.pa], B.types[m.pb]
    changed = ta != tb
    rep.type_changed = int(np.count_nonzero(changed))
    singles = []
    if s < 1.0 and len(m.only_a):
        xs, vs = drift(A.x, A.u, m.only_a, ea, tgt, threads, dtype)
        singles.append(("A", m.only_a, A.types[m.only_a], xs, vs, (1.0 - s) * A.mass[m.only_a]))
    if s > 0.0 and len(m.only_b):
        # a star new in B with its formation time after A: there from that time on, whole;
        # any other new particle (refined, split): its mass grows from 0 (module doc)
        born = B.born[m.only_b]
        dated = (born > ea.p) & (born <= eb.p)
        keep = ~dated | (born <= tgt.p)
        rows = m.only_b[keep]
        grow = np.where(dated[keep], 1.0, s)
        rep.born = int(np.count_nonzero(dated))
        if len(rows):
            xs, vs = drift(B.x, B.u, rows, eb, tgt, threads, dtype)
            singles.append(("B", rows, B.types[rows], xs, vs, grow * B.mass[rows]))
    out_type = np.where(changed, np.where(s < 0.5, ta, tb), ta) if rep.type_changed else ta
    shown = set(np.unique(out_type).tolist()) | {int(v) for one in singles for v in np.unique(one[2])}
    particles = {}
    for t in sorted(shown & set(plan)):
        parts = {n: [] for n in ALWAYS + tuple(plan[t])}
        # 1. pairs of type t in both: a block of the pairs (pa ascends, A's rows go by type)
        lo, hi = np.searchsorted(m.pa, A.start[t:t + 2])
        block = slice(int(lo), int(hi))
        same = ~changed[block]
        sel = block if same.all() else np.flatnonzero(same) + lo
        pa, pb = m.pa[sel], m.pb[sel]
        if len(pa):
            # every row of A's type t, in order (pa ascends): no gather on A's side
            contiguous = len(pa) == A.counts[t] and pa[0] == A.start[t] and pa[-1] == A.start[t + 1] - 1
            ra = None if contiguous else pa - A.start[t]
            rb = pb - B.start[t] if B.start[t] else pb
            ids = A.ids[A.start[t]:A.start[t + 1]] if contiguous else A.ids[pa]
            _append(parts, x_pair[sel], v_pair[sel], ids, _pair_masses(A, B, t, ra, rb, s, threads))
            for n in plan[t]:
                parts[n].append(_blend_field(n, A.fields[t][n], B.fields[t][n], ra, rb, tgt, threads))
        # 2. pairs that changed type, shown as t now: the fields of the snapshot where they are t
        if rep.type_changed:
            for side, tt, rows in (("A", ta, m.pa), ("B", tb, m.pb)):
                sel = np.flatnonzero((out_type == t) & changed & (tt == t))
                if len(sel):
                    S = A if side == "A" else B
                    ma, mb = A.mass[m.pa[sel]], B.mass[m.pb[sel]]
                    _append(parts, x_pair[sel], v_pair[sel], A.ids[m.pa[sel]],
                            np.where(ma == mb, ma, (1.0 - s) * ma + s * mb))
                    for n in plan[t]:
                        parts[n].append(S.fields[t][n][rows[sel] - S.start[t]])
        # 3. particles of one snapshot only
        for side, rows, types, xs, vs, ms in singles:
            sel = np.flatnonzero(types == t)
            if len(sel):
                S = A if side == "A" else B
                _append(parts, xs[sel], vs[sel], S.ids[rows[sel]], ms[sel])
                for n in plan[t]:
                    parts[n].append(S.fields[t][n][rows[sel] - S.start[t]])
        arrays = {n: (v[0] if len(v) == 1 else np.concatenate(v)) for n, v in parts.items() if v}
        if len(arrays["Coordinates"]):
            particles[t] = arrays
            rep.written[t] = len(arrays["Coordinates"])
    rep.interpolate_cpu_s = time.process_time() - clock
    return particles, _header(ea, tgt, A.double or B.double, snap_a, snap_b)


def _pair_masses(A: _Side, B: _Side, t: int, ra, rb, s: float, threads) -> np.ndarray:
    """Masses of pairs of type t (rows ``ra`` of A's type t, None: all in order; ``rb`` of B's):
    (1 − s) m_A + s m_B in double, m_A bit for bit where unchanged (the core's linear blend)."""
    wa, wb = A.mass[A.start[t]:A.start[t + 1]], B.mass[B.start[t]:B.start[t + 1]]
    return blend(wa, wb, ra, rb, s, log_ok=False, threads=threads)


def _append(parts, x, v, ids, mass):
    parts["Coordinates"].append(x)
    parts["Velocities"].append(v)
    parts["ParticleIDs"].append(ids)
    parts["Masses"].append(mass)


def _blend_field(name, fa, fb, ra, rb, tgt: Target, threads):
    if fa.dtype.kind in "iub":          # integers: the nearer snapshot's (ra None: A's rows in order)
        return ((fa if ra is None else fa[ra]) if tgt.s < 0.5 else fb[rb])
    log_ok = name not in LINEAR
    out = blend(fa, fb, ra, rb, tgt.w if log_ok else tgt.s, log_ok, threads)
    return out.astype(np.result_type(fa.dtype, fb.dtype), copy=False)


def _header(e: Epoch, tgt: Target, double: bool, snap_a, snap_b) -> dict:
    """The written header (GADGET-4 layout): time, box, cosmology, units, kernel, provenance."""
    c = e.cosmology
    side = float(snap_a.header["BoxSize"])       # written whether periodic or not, as GADGET-4 does
    head = {"Time": tgt.a if tgt.cosmological else tgt.t * GYR_S / _time_unit_s(snap_a), "Redshift": tgt.redshift,
            "BoxSize": side, "Omega0": c.Omega_m, "OmegaLambda": c.Omega_Lambda, "HubbleParam": c.h}
    h = c.h if c.h > 0 else 1.0
    # the unit system as GADGET-4 records it (lengths and masses per h: the reader divides by h)
    length_h = snap_a.units["length_cm"] * (1.0 if snap_a.units.get("little_h") else h)
    mass_h = snap_a.units["mass_g"] * (1.0 if snap_a.units.get("little_h") else h)
    kernel = _GADGET4_KERNEL.get(e.kernel)
    if kernel is None:
        raise InputError(f"the {e.kernel} kernel has no GADGET-4 name to record in the output (GADGET-4 "
                         f"knows {sorted(_GADGET4_KERNEL)})", where=f"{e.path}: kernel")
    head["Parameters"] = {
        "UnitLength_in_cm": length_h, "UnitMass_in_g": mass_h,
        "UnitVelocity_in_cm_per_s": snap_a.units["velocity_cm_s"],
        "ComovingIntegrationOn": int(tgt.cosmological), "BoxSize": side,
        "Omega0": c.Omega_m, "OmegaLambda": c.Omega_Lambda, "HubbleParam": c.h,
        **({"OmegaBaryon": c.Omega_b} if c.Omega_b else {}),
        # what GADGET-4 does not write, for the time model (pipeline.snapshot reads them back)
        **({"Omega_Radiation": c.Omega_r} if c.Omega_r else {}),
        **({"Omega_k": c.Omega_k} if c.Omega_k is not None else {}),
        **({"w_0": c.w_0, "w_a": c.w_a} if (c.w_0, c.w_a) != (-1.0, 0.0) else {}),
        "InterpolatedFrom": f"{snap_a.files[0]} | {snap_b.files[0]}",
        "InterpolatedFraction": tgt.s, "InterpolatedRule": "pipeline interpolate (docs/interpolation.md)"}
    head["Config"] = {kernel: 1, **({"PERIODIC": 1} if e.periodic else {})}
    head["double"] = bool(double)
    return head


def _time_unit_s(snap) -> float:
    """The code's time unit in s (÷ h where its units carry 1/h), as the time model uses it."""
    from .snapshot.cosmology import reader_h
    return snap.units["time_s"] / reader_h(snap.readers[0], snap.units)


_GADGET4_KERNEL = {"cubic": "CUBIC_SPLINE_KERNEL", "wendland2": "WENDLAND_C2_KERNEL",
                   "wendland4": "WENDLAND_C4_KERNEL", "wendland6": "WENDLAND_C6_KERNEL"}


def write(path, particles: dict, header: dict) -> list:
    """Write the interpolated snapshot (HDF5, GADGET-4 layout, one file, atomically). Types whose
    particles all have one mass record it in the MassTable."""
    from . import snapshot
    path = os.fspath(path)
    if not path.endswith(".hdf5"):
        raise InputError("the output is an HDF5 snapshot: its name must end in .hdf5", where="--out", value=path)
    head = {k: v for k, v in header.items() if k != "double"}
    table = [0.0] * 6
    parts = {}
    for t, fields in particles.items():
        fields = dict(fields)
        m = np.asarray(fields["Masses"])
        if len(m) and np.all(m == m[0]):
            table[t] = float(m[0])
        parts[t] = fields
    head["MassTable"] = table
    ids64 = any(int(np.max(f["ParticleIDs"])) >= 2**32 for f in parts.values() if len(f["ParticleIDs"]))
    return snapshot.write(path, parts, head, format="hdf5", hdf5_layout="gadget4",
                          double=bool(header.get("double")), ids64=ids64)
