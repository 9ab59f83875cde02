"""The time model of a snapshot (docs/formats.md, "Time, cosmology and physical units").

``Cosmology``: the parameters a file states (Ω_m, Ω_Λ, Ω_b, h and, where the code writes them,
Ω_r, Ω_k, w_0, w_a), the expansion rate H(a) and cosmic time t(a) = ∫_0^a da' / (a' H(a'))
integrated from them. ``clock``: a snapshot's scale factor, redshift and cosmic time in Gyr from
what its reader found (``reader.clock``, ``reader.cosmology``): cosmic time integrated from the
file's cosmology in comoving runs, the code's own time × its time unit otherwise.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from ..constants import GYR_S, MPC_CM


@dataclass(frozen=True)
class Cosmology:
    """Parameters as the file states them; ``Omega_k`` None: 1 - Ω_m - Ω_Λ - Ω_r (GADGET's
    curvature term), ``Omega_b`` None: not stated. ``source``: where they were read."""
    Omega_m: float = 0.0
    Omega_Lambda: float = 0.0
    h: float = 0.0
    Omega_b: float | None = None
    Omega_r: float = 0.0
    Omega_k: float | None = None
    w_0: float = -1.0
    w_a: float = 0.0
    source: str = ""

    @property
    def curvature(self) -> float:
        return 1.0 - self.Omega_m - self.Omega_Lambda - self.Omega_r if self.Omega_k is None else self.Omega_k

    @property
    def stated(self) -> bool:
        """Whether the file states enough to integrate: Ω_m > 0 and h > 0."""
        return self.Omega_m > 0 and self.h > 0

    def E(self, a: float) -> float:
        """H(a) / H0 (dimensionless): matter, radiation, curvature and dark energy with
        w(a) = w_0 + w_a (1 - a) (SWIFT's parametrisation; w = -1: a cosmological constant)."""
        de = a ** (-3.0 * (1.0 + self.w_0 + self.w_a)) * math.exp(3.0 * self.w_a * (a - 1.0))
        return math.sqrt(self.Omega_m / a ** 3 + self.Omega_r / a ** 4 + self.curvature / a ** 2
                         + self.Omega_Lambda * de)

    def hubble(self, a: float) -> float:
        """H(a) in km/s/Mpc."""
        return 100.0 * self.h * self.E(a)

    @property
    def hubble_time_gyr(self) -> float:
        """1/H0 in Gyr."""
        return MPC_CM / 1e5 / (100.0 * self.h) / GYR_S

    def age_gyr(self, a: float) -> float:
        """Cosmic time at scale factor ``a`` in Gyr: ∫_0^a da' / (a' H(a')), by quadrature in
        s = a'^(1/2) (smooth from the radiation and matter eras on: da'/(a' E) = 2 s ds/(s² E))."""
        from scipy.integrate import quad  # here: scipy.integrate costs a job's start otherwise

        def integrand(s):
            x = s * s
            return 2.0 / (s * self.E(x)) if s > 0 else 0.0
        value, _ = quad(integrand, 0.0, math.sqrt(a), epsabs=0.0, epsrel=1e-12, limit=200)
        return value * self.hubble_time_gyr

    def as_dict(self) -> dict:
        return asdict(self)


def clock(reader, units: dict) -> dict:
    """``{"scale_factor", "redshift", "time", "cosmological", "time_source"}`` of the snapshot
    whose first file ``reader`` is: ``time`` in Gyr (None where it cannot be known, the reason in
    ``time_source``). ``units``: the snapshot's (``time_s``: the code's time unit in s; ``little_h``)."""
    c = reader.clock
    cosmo = reader.cosmology
    out = {"scale_factor": c["a"], "redshift": c["z"], "cosmological": c["cosmological"]}
    if c["cosmological"]:
        if cosmo.stated:
            out["time"] = cosmo.age_gyr(c["a"])
            out["time_source"] = (f"integrated from the file's cosmology ({cosmo.source}): Ω_m = {cosmo.Omega_m:g}, "
                                  f"Ω_Λ = {cosmo.Omega_Lambda:g}, h = {cosmo.h:g}")
        else:
            out["time"] = None
            out["time_source"] = (f"unknown: the file states no cosmology to integrate (Ω_m = {cosmo.Omega_m:g}, "
                                  f"h = {cosmo.h:g}; {cosmo.source})")
    elif c["time"] is None:
        out["time"], out["time_source"] = None, "unknown: the file records no time"
    else:
        unit = units["time_s"] / (reader_h(reader, units))
        out["time"] = c["time"] * unit / GYR_S
        out["time_source"] = f"{c['time_source']} × the time unit {unit:.6g} s"
    return out


def reader_h(reader, units) -> float:
    """h where the unit system carries 1/h (time in s/h), else 1."""
    h = reader.cosmology.h
    return h if units.get("little_h") and h > 0 else 1.0
