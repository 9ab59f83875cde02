"""The time model (docs/formats.md, "Time, cosmology and physical units"): scale factor,
redshift, cosmic time and comoving -> physical as each code's writer defines them, on files
written here in each code's layout and on the real SWIFT 2026.04 outputs of ../shared/data."""
from __future__ import annotations

import math
import warnings

import h5py
import numpy as np
import pytest

from pipeline import snapshot
from pipeline.cli import main
from pipeline.constants import BOLTZMANN_ERG_K, GYR_S, MPC_CM, PROTON_MASS_G
from pipeline.snapshot import codes, derived
from pipeline.snapshot.cosmology import Cosmology

HUBBLE_TIME = MPC_CM / 1e5 / 100.0 / GYR_S      # 1/H0 in Gyr for h = 1


@pytest.mark.parametrize("a", [1e-3, 0.1, 0.5, 1.0, 1.7])
def test_cosmic_time_against_closed_forms(a):
    """Flat ΛCDM: t = 2/(3 H0 sqrt(Ω_Λ)) asinh(sqrt(Ω_Λ/Ω_m) a^1.5); Einstein-de Sitter:
    2/(3 H0) a^1.5; open matter-only (Ω_k = 0.7): its parametric form."""
    lcdm = Cosmology(Omega_m=0.3, Omega_Lambda=0.7, h=0.7)
    exact = 2 / (3 * math.sqrt(0.7)) * HUBBLE_TIME / 0.7 * math.asinh(math.sqrt(0.7 / 0.3) * a ** 1.5)
    assert lcdm.age_gyr(a) == pytest.approx(exact, rel=1e-10)
    eds = Cosmology(Omega_m=1.0, h=1.0)
    assert eds.age_gyr(a) == pytest.approx(2 / 3 * HUBBLE_TIME * a ** 1.5, rel=1e-10)
    om = 0.3     # open: a = Ω/(2(1-Ω)) (cosh η - 1), H0 t = Ω/(2(1-Ω)^1.5) (sinh η - η)
    eta = math.acosh(1 + a * 2 * (1 - om) / om)
    t_open = om / (2 * (1 - om) ** 1.5) * (math.sinh(eta) - eta) * HUBBLE_TIME
    assert Cosmology(Omega_m=om, h=1.0).age_gyr(a) == pytest.approx(t_open, rel=1e-9)
    assert lcdm.age_gyr(1.0) == pytest.approx(13.47, abs=0.02)


def test_gadget_comoving_rule():
    """GADGET writes redshift = 1/Time - 1 in comoving runs and 0 otherwise (io.c)."""
    assert codes.gadget_comoving(0.25, 3.0, 0.0, 0.0)[0]
    assert codes.gadget_comoving(1 / 11, 10.0, 0.0, 0.0)[0]          # N-GenIC ICs without a cosmology
    assert not codes.gadget_comoving(0.25, 0.0, 0.3, 0.7)[0]           # t = 0.25 of an isolated run
    assert not codes.gadget_comoving(0.0, 0.0, 0.0, 0.0)[0]
    assert codes.gadget_comoving(1.0, 0.0, 0.3, 0.7)[0] and not codes.gadget_comoving(1.0, 0.0, 0.0, 0.0)[0]


@pytest.mark.parametrize("fmt", ["gadget1", "gadget2", "hdf5"])
def test_gadget_time_and_physical_units(tmp_path, fmt):
    """A comoving GADGET run at a = 0.25 with h = 0.7: positions × a/h, velocities × sqrt(a),
    masses / h, densities × h²/a³; u and Temperature as stored; t from the header's cosmology."""
    rng = np.random.default_rng(3)
    n, h, a = 300, 0.7, 0.25
    gas = {"Coordinates": rng.random((n, 3)) * 10, "Velocities": rng.normal(size=(n, 3)),
           "ParticleIDs": np.arange(n), "Masses": np.full(n, 2.0), "InternalEnergy": np.full(n, 50.0),
           "Density": rng.uniform(1, 2, n), "SmoothingLength": rng.uniform(0.5, 1, n)}
    path = snapshot.write(tmp_path / "snap", {0: gas}, {"BoxSize": 10.0, "Time": a, "Omega0": 0.3,
                                                        "OmegaLambda": 0.7, "HubbleParam": h}, format=fmt)[0]
    snap = snapshot.open(path)
    assert snap.cosmological and snap.scale_factor == a and snap.redshift == pytest.approx(3.0)
    assert snap.time == pytest.approx(Cosmology(0.3, 0.7, h).age_gyr(a), rel=1e-12)
    assert snap.units["little_h"] and "sqrt(a)" in snap.velocity_convention
    stored = {k: snap.read(0, k).astype(np.float64) for k in ("Coordinates", "Velocities", "Masses", "Density")}
    assert np.allclose(snap.read(0, "Coordinates", physical=True), stored["Coordinates"] * a / h, rtol=1e-12)
    assert np.allclose(snap.peculiar_velocity(0), stored["Velocities"] * math.sqrt(a), rtol=1e-12)
    assert np.allclose(snap.read(0, "Masses", physical=True), stored["Masses"] / h, rtol=1e-12)
    assert np.allclose(snap.read(0, "Density", physical=True), stored["Density"] * h ** 2 / a ** 3, rtol=1e-12)
    assert np.array_equal(snap.read(0, "InternalEnergy", physical=True), snap.read(0, "InternalEnergy"))
    assert np.array_equal(snap.read(0, "ParticleIDs", physical=True), snap.read(0, "ParticleIDs"))
    assert np.allclose(snap.read(0, "Temperature"), derived.temperature(np.full(n, 50.0)), rtol=1e-6)
    assert snap.length_unit_cm() == pytest.approx(snap.units["length_cm"] * a / h)


def test_non_comoving_gadget_run_has_time_not_a(tmp_path):
    """An isolated run at t = 0.5: a = 1, z = 0, t = 0.5 × (kpc / km/s) (no h outside comoving runs)."""
    gas = {"Coordinates": np.random.default_rng(0).random((64, 3)), "Masses": np.ones(64)}
    path = snapshot.write(tmp_path / "iso", {0: gas}, {"BoxSize": 0.0, "Time": 0.5, "Redshift": 0.0,
                                                       "HubbleParam": 0.7, "Omega0": 0.3}, format="gadget2")[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        snap = snapshot.open(path)
    assert not snap.cosmological and snap.scale_factor == 1.0 and snap.redshift == 0.0
    assert snap.time == pytest.approx(0.5 * 3.085678e21 / 1e5 / GYR_S, rel=1e-12)
    assert not snap.units["little_h"]
    assert np.array_equal(snap.read(0, "Coordinates", physical=True), snap.read(0, "Coordinates").astype(float))


def test_gizmo_units_spelling_and_comoving_flag(tmp_path, capsys):
    """GIZMO writes UnitLength_In_CGS & co., ComovingIntegrationOn, Omega_Matter/Omega_Lambda
    (io.c write_header_attributes_in_hdf5); its units carry 1/h in every run (its guide, §9)."""
    path = tmp_path / "gizmo.hdf5"
    with h5py.File(path, "w") as f:
        hd = f.create_group("Header").attrs
        hd["GIZMO_version"] = np.int32(2022)
        hd["NumPart_ThisFile"] = hd["NumPart_Total"] = np.array([10, 0, 0, 0, 0, 0], "i4")
        hd["NumPart_Total_HighWord"] = np.zeros(6, "u4")
        hd["MassTable"] = np.zeros(6)
        hd["Time"], hd["Redshift"], hd["BoxSize"], hd["NumFilesPerSnapshot"] = 0.5, 1.0, 1.0, np.int32(1)
        hd["ComovingIntegrationOn"] = np.int32(1)
        hd["Omega_Matter"], hd["Omega_Lambda"], hd["Omega_Baryon"], hd["HubbleParam"] = 0.31, 0.69, 0.048, 0.68
        hd["UnitLength_In_CGS"], hd["UnitMass_In_CGS"], hd["UnitVelocity_In_CGS"] = 3.085678e24, 1.989e43, 1e5
        g = f.create_group("PartType0")
        g["Coordinates"] = np.random.default_rng(1).random((10, 3))
        g["Masses"] = np.ones(10, np.float32)
    snap = snapshot.open(path)
    assert snap.code == "gizmo" and snap.cosmological and snap.cosmological_source == "/Header/ComovingIntegrationOn"
    # GIZMO's UnitLength_In_CGS is UnitLength_in_cm / h (allvars.h UNIT_LENGTH_IN_CGS): the unit
    # without h is 1 Mpc here, and h enters once, through little_h
    assert snap.units["length_cm"] == pytest.approx(3.085678e24 * 0.68, rel=1e-15)
    assert snap.units["mass_g"] == pytest.approx(1.989e43 * 0.68, rel=1e-15) and snap.units["velocity_cm_s"] == 1e5
    assert snap.units["source"] == "/Header" and snap.units["little_h"]
    x = snap.read(0, "Coordinates")
    assert np.allclose(snap.read(0, "Coordinates", physical=True) * snap.units["length_cm"],
                       x * 0.5 * 3.085678e24, rtol=1e-12)   # physical cm: code length × UnitLength_In_CGS × a
    c = snap.cosmology
    assert (c.Omega_m, c.Omega_Lambda, c.Omega_b, c.h) == (0.31, 0.69, 0.048, 0.68)
    assert snap.time == pytest.approx(Cosmology(0.31, 0.69, 0.68).age_gyr(0.5), rel=1e-12)
    assert main(["inspect", str(path)]) == 0       # the units the file records, not GADGET's defaults
    units = [line for line in capsys.readouterr().out.splitlines() if line.startswith("units")]
    assert units == ["units       length 2.09826e+24 cm, mass 1.35252e+43 g, velocity 100000 cm/s (× 1/h) (/Header)"]


@pytest.fixture(scope="module")
def uniform(shared_data):
    names = ("swift_cosmo_uniform_0000.hdf5", "swift_cosmo_uniform_0060.hdf5", "swift_cosmo_uniform_0119.hdf5")
    return [shared_data / n for n in names]


def test_swift_2026_time_model(uniform):
    """SWIFT writes every /Parameters value as a string, Header/Time as cosmic time in internal
    units, the scale factor in Header/Scale-factor: a, z from there; t integrated from /Cosmology
    equals SWIFT's own Time × U_t."""
    for path in uniform:
        snap = snapshot.open(path)
        with h5py.File(path, "r") as f:
            head, units = dict(f["Header"].attrs), dict(f["Units"].attrs)
        assert snap.periodic and snap.periodic_source == "/Parameters/InitialConditions:periodic"
        assert snap.cosmological and snap.scale_factor == head["Scale-factor"][0]
        assert snap.redshift == head["Redshift"][0]
        swift_time = head["Time"][0] * units["Unit time in cgs (U_t)"][0] / GYR_S
        assert snap.time == pytest.approx(swift_time, rel=1e-8)
        assert (snap.cosmology.Omega_m, snap.cosmology.Omega_Lambda, snap.cosmology.h) == (1.0, 0.0, 1.0)
    assert snapshot.open(uniform[-1]).time == pytest.approx(6.52, abs=0.005)    # 2/(3 H0), h = 1


def test_swift_2026_temperature_is_exactly_adiabatic(uniform):
    """u stored comoving (a-scale exponent -2), unchanged over the run: T_phys ∝ a^-2, and the
    data README's values: 100 K at z = 100 for μ = 1, 122 K neutral; 0.98 K, 0.0098 K after."""
    temps = {}
    for path in uniform:
        snap = snapshot.open(path, mu=1.0)
        temps[snap.scale_factor] = np.median(snap.read(0, "Temperature"))
        assert "stated μ = 1" in snap.temperature_source(0)
        neutral = snapshot.open(path, ionisation="neutral")
        assert np.median(neutral.read(0, "Temperature")) / temps[snap.scale_factor] == pytest.approx(
            float(derived.mean_molecular_weight(0.0)), rel=1e-6)
    (a0, t0), (a1, t1), (a2, t2) = sorted(temps.items())
    # the README's values as it rounds them (its μ = 1 is m_H = 1.0008 m_p; ours m_p)
    assert t0 == pytest.approx(100.0, rel=2e-3) and t1 == pytest.approx(0.98, abs=0.006)
    assert t2 == pytest.approx(0.0098, abs=6e-5)
    # the stored comoving u drifts by 1e-5 (z = 9) and 6e-4 (z = 0, median) over the run
    assert t1 / t0 == pytest.approx((a0 / a1) ** 2, rel=1e-4) and t2 / t0 == pytest.approx((a0 / a2) ** 2, rel=1e-3)
    for path in uniform:   # per particle: T = (γ-1) μ m_p a^-2 u U_V² / k_B exactly
        snap = snapshot.open(path, mu=1.0)
        with h5py.File(path, "r") as f:
            u = f["PartType0/InternalEnergies"][:].astype(np.float64)
        expected = (5 / 3 - 1) * PROTON_MASS_G * u * 1e10 / snap.scale_factor ** 2 / BOLTZMANN_ERG_K
        assert np.allclose(snap.read(0, "Temperature"), expected, rtol=1e-12, atol=0)
    assert np.median(snapshot.open(uniform[0], ionisation="neutral").read(0, "Temperature")) == pytest.approx(122, rel=3e-3)


def test_swift_evrard_non_periodic_string_parameter(shared_data):
    """InitialConditions:periodic = b'0' is the only statement of an isolated box; Time is t."""
    snap = snapshot.open(shared_data / "swift_evrard_0004.hdf5")
    assert not snap.periodic and not snap.cosmological and snap.scale_factor == 1.0
    assert snap.time == pytest.approx(0.4 / GYR_S, rel=1e-12)        # cgs units all 1: t = 0.4 s


def test_inspect_prints_the_time_model(uniform, capsys):
    assert main(["inspect", str(uniform[1])]) == 0
    out = capsys.readouterr().out
    assert "a           0.10024" in out and "z           8.97607" in out
    assert "t           0.206879 Gyr (integrated from the file's cosmology (/Cosmology)" in out
    assert "temperature no ionisation state in the file: μ = 0.5882" in out
    assert "velocities  peculiar" in out and "comoving    yes (/Cosmology/Cosmological run)" in out


def test_swift_without_unit_attributes_is_still_comoving(uniform, tmp_path):
    """A SWIFT file whose datasets carry no unit attributes (older outputs, tools that strip
    them): u is still comoving (SWIFT's writer convention, codes.SCALING, a^-3(γ-1)), not read
    as physical — the temperatures equal those of the file with its attributes."""
    import shutil
    path = tmp_path / "bare.hdf5"
    shutil.copyfile(uniform[1], path)
    with h5py.File(path, "r+") as f:
        for ds in f["PartType0"].values():
            for key in list(ds.attrs):
                del ds.attrs[key]
    bare, full = snapshot.open(path, mu=1.0), snapshot.open(uniform[1], mu=1.0)
    assert bare.field_units(0, "InternalEnergy") == {} and full.field_units(0, "InternalEnergy")
    assert np.array_equal(bare.read(0, "Temperature"), full.read(0, "Temperature"))
    for name in ("Coordinates", "Density", "SmoothingLength", "Velocities", "Masses"):
        assert np.allclose(bare.read(0, name, physical=True), full.read(0, name, physical=True), rtol=1e-12), name
