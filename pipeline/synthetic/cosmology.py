"""ΛCDM background and linear theory (step 1 of the model, ``pipeline.synthetic``).

Flat or curved ΛCDM with E(a) = H/H0 = sqrt(Ωm a⁻³ + Ωk a⁻² + ΩΛ); linear growth
D(a) = (5Ωm/2) E(a) ∫₀ᵃ da'/(a'E)³ normalised to D(1) = 1, growth rate f = dlnD/dlna, cosmic
time t(a) = ∫ da/(aH). The linear power spectrum P(k) = A kⁿˢ T²(k) uses the Eisenstein & Hu
(1998) no-wiggle transfer function, A set so that σ8 (top-hat, 8 Mpc/h, linear, z = 0) has the
requested value. Units: k in h/Mpc, P in (Mpc/h)³, radii in Mpc/h, densities in GADGET's
1e10 Msun/h per (kpc/h)³, times in Gyr.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..constants import G_GADGET, H0_GADGET, MPC_KM_S_GYR


@dataclass(frozen=True)
class Cosmology:
    """ΛCDM background and linear theory (defaults: Planck 2015, TT,TE,EE+lowP+lensing+ext)."""
    Omega0: float = 0.3089
    OmegaLambda: float = 0.6911
    OmegaBaryon: float = 0.0486
    HubbleParam: float = 0.6774
    sigma8: float = 0.8159
    n_s: float = 0.9667
    T_cmb: float = 2.7255

    def E(self, a):
        """H(a)/H0 (dimensionless) at scale factor a."""
        a = np.asarray(a, dtype=np.float64)
        ok = 1.0 - self.Omega0 - self.OmegaLambda
        return np.sqrt(self.Omega0 / a**3 + ok / a**2 + self.OmegaLambda)

    def _growth_integral(self, a):
        """∫₀ᵃ da' / (a' E(a'))³ (Gauss–Legendre in a'; the integrand is smooth, ~ a'^{3/2})."""
        x, w = np.polynomial.legendre.leggauss(64)
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        s = 0.5 * (x + 1.0)[None, :] * a[:, None]
        return (0.5 * a[:, None] * w[None, :] / (s * self.E(s)) ** 3).sum(axis=1)

    def growth(self, a):
        """Linear growth factor D(a), normalised to D(1) = 1."""
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        d = self.E(a) * self._growth_integral(a)
        return d / (self.E(1.0) * self._growth_integral(1.0))

    def growth_rate(self, a):
        """f = dlnD/dlna = dlnE/dlna + 1 / (a² E³ ∫₀ᵃ da'/(a'E)³)."""
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        e = self.E(a)
        ok = 1.0 - self.Omega0 - self.OmegaLambda
        dlne = -(1.5 * self.Omega0 / a**3 + ok / a**2) / e**2
        return dlne + 1.0 / (a**2 * e**3 * self._growth_integral(a))

    def age_gyr(self, a):
        """Cosmic time t(a) = ∫₀ᵃ da'/(a' H) in Gyr."""
        x, w = np.polynomial.legendre.leggauss(64)
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        s = 0.5 * (x + 1.0)[None, :] * a[:, None]
        integral = (0.5 * a[:, None] * w[None, :] / (s * self.E(s))).sum(axis=1)
        hubble_time_gyr = MPC_KM_S_GYR / (100.0 * self.HubbleParam)   # 1/H0 in Gyr
        return integral * hubble_time_gyr

    def transfer(self, k):
        """Eisenstein & Hu (1998) no-wiggle transfer function, k in h/Mpc (eqs. 26, 28–31)."""
        k = np.asarray(k, dtype=np.float64)
        h, om = self.HubbleParam, self.Omega0
        omh2, obh2, fb = om * h * h, self.OmegaBaryon * h * h, self.OmegaBaryon / om
        theta = self.T_cmb / 2.7
        s = 44.5 * np.log(9.83 / omh2) / np.sqrt(1.0 + 10.0 * obh2**0.75)          # Mpc
        alpha = 1.0 - 0.328 * np.log(431.0 * omh2) * fb + 0.38 * np.log(22.3 * omh2) * fb * fb
        gamma_eff = om * h * (alpha + (1.0 - alpha) / (1.0 + (0.43 * k * h * s) ** 4))
        q = k * theta**2 / gamma_eff
        l0 = np.log(2.0 * math.e + 1.8 * q)
        c0 = 14.2 + 731.0 / (1.0 + 62.5 * q)
        return l0 / (l0 + c0 * q * q)

    def _power_shape(self, k):
        """kⁿˢ T²(k), the unnormalised linear spectrum (k in h/Mpc; 0 at k ≤ 0)."""
        return np.where(k > 0, np.abs(k) ** self.n_s * self.transfer(k) ** 2, 0.0)

    def _sigma2(self, radius_mpc, amplitude=1.0):
        """Top-hat variance at radius [Mpc/h] of ``amplitude`` · ``_power_shape``."""
        lnk = np.linspace(np.log(1e-5), np.log(1e3), 8001)
        k = np.exp(lnk)
        x = k * radius_mpc
        window = 3.0 * (np.sin(x) - x * np.cos(x)) / x**3
        integrand = k**3 * amplitude * self._power_shape(k) * window**2 / (2.0 * np.pi**2)
        return np.trapezoid(integrand, lnk)

    def power(self, k):
        """Linear P(k) at z = 0 in (Mpc/h)³, k in h/Mpc, normalised to ``sigma8``."""
        amplitude = self.sigma8**2 / self._sigma2(8.0)
        return amplitude * self._power_shape(np.asarray(k, dtype=np.float64))

    def sigma(self, radius_mpc):
        """Linear top-hat rms σ(R) at z = 0, R in Mpc/h."""
        return math.sqrt(self._sigma2(radius_mpc, self.sigma8**2 / self._sigma2(8.0)))

    def sigma_gauss(self, radius_mpc):
        """Linear rms of δ at z = 0 smoothed with a Gaussian exp(−k²R²/2), R in Mpc/h."""
        lnk = np.linspace(np.log(1e-5), np.log(1e3), 8001)
        k = np.exp(lnk)
        integrand = k**3 * self.power(k) * np.exp(-(k * radius_mpc) ** 2) / (2.0 * np.pi**2)
        return math.sqrt(np.trapezoid(integrand, lnk))

    def nonlinear_wavenumber(self, growth):
        """(k_nl [h/Mpc], dln k_nl/dln D): the linear variance of the modes below k_nl,
        D² ∫₀^k_nl 4πk²P dk/(2π)³, is 1; differentiating, dln k_nl/dln D = −2/(D² Δ²(k_nl)) with
        Δ² = k³P/2π²."""
        lnk = np.linspace(np.log(1e-5), np.log(1e3), 8001)
        k = np.exp(lnk)
        integrand = k**3 * self.power(k) / (2.0 * np.pi**2)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(lnk))])
        k_nl = float(np.exp(np.interp(1.0, growth**2 * cum, lnk)))
        dimless = k_nl**3 * float(self.power(k_nl)) / (2.0 * np.pi**2)
        return k_nl, -2.0 / (growth**2 * dimless)

    def rho_crit(self):
        """Critical density today in 1e10 Msun/h per (kpc/h)³."""
        return 3.0 * H0_GADGET**2 / (8.0 * math.pi * G_GADGET)


def invert_growth(cosmology: Cosmology, targets):
    """Scale factors where D(a) equals ``targets`` (np.inf where never before a = 1e3)."""
    grid = np.geomspace(1e-4, 1e3, 4000)
    dgrid = cosmology.growth(grid)
    out = np.full(np.shape(targets), np.inf)
    ok = (targets > dgrid[0]) & (targets < dgrid[-1])
    out[ok] = np.exp(np.interp(np.log(targets[ok]), np.log(dgrid), np.log(grid)))
    return out
