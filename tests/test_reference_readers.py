"""Every shared snapshot against its code's own reader (issue 21.7): swiftsimio for SWIFT,
pynbody for GADGET format 1/2 and AREPO. Positions, support radii, densities, masses,
velocities, temperatures and time, in the same units, to 1e-6 relative.

"The same units": each reader's statement of the file's unit system, converted to cgs with the
exact factors the file records. swiftsimio rounds its unyt units to 5 significant figures
(swiftsimio/metadata/unit/unit_types.py find_nearest_base_unit: U_t = 977.79 Gyr for
Mpc/(km/s), 1e10 Msun for 1.98848e43 g), so its arrays are compared in the file's internal
units (their ``.value``) times the raw factors of ``metadata.units.units``; pynbody's arrays
with ``in_units`` of the file's nominal units, which substitutes a and h.

Where a reference reader cannot be used the test says so:
- yt 4.4.3 opens none of these files (ParticleBitmap raises TypeError on file_hash for the
  GADGET binaries; SWIFT's 1-element header arrays; AREPO's missing siblings; a negative
  smoothing length read from the format-2 file), so pynbody is the reference for GADGET/AREPO.
- pynbody computes an AREPO file's age from header attributes that must be scalars; pNbody
  wrote 1-element arrays, so it reads a copy with those arrays made scalars (values unchanged).
- pynbody declares GADGET-HDF u in km² a s⁻² (physical u ∝ a); the writers store physical u
  (AREPO src/io/io_fields.c:547 a_scaling 0; GADGET-2 io.c:275 u from the physical density;
  docs/formats.md): u is compared as stored there, and ours physical equals stored.
- pynbody's ``temp`` iterates μ through its own ionisation model; the reference temperature
  is (γ - 1) μ m_p u / k_B from the reference reader's u (cgs) and its own m_p, k_B, γ, with
  the same stated μ.
"""
from __future__ import annotations

import shutil
import warnings

import h5py
import numpy as np
import pynbody
import pytest
import swiftsimio
import unyt

import pipeline.snapshot as snapshot
from pipeline.constants import GYR_S

from conftest import gadget4_output

RTOL = 1e-6
SWIFT = ("swift_cosmo_uniform_0000.hdf5", "swift_cosmo_uniform_0060.hdf5", "swift_cosmo_uniform_0119.hdf5",
         "swift_evrard_0000.hdf5", "swift_evrard_0004.hdf5", "swift_evrard_0008.hdf5",
         "swift_evrard_wendlandC2_0008.hdf5")
GADGET = ("lcdm_gas_littleendian.dat", "lcdm_gas_bigendian.dat", "gassphere_littleendian.dat",
          "gadget2_format2_gas.dat")


def close(ours, ref, what, rtol=RTOL):
    """Relative agreement to ``rtol`` of the largest value (float32 data: per element would
    compare rounding noise of values near 0, such as a coordinate at the box origin)."""
    ours, ref = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    assert ours.shape == ref.shape, what
    scale = np.abs(ref).max()
    err = np.abs(ours - ref).max() / scale if scale > 0 else np.abs(ours).max()
    assert err <= rtol, f"{what}: relative difference {err:.3g} > {rtol:g}"


# -- SWIFT: swiftsimio ------------------------------------------------------------------------
@pytest.mark.parametrize("name", SWIFT)
def test_swift_against_swiftsimio(shared_data, name):
    path = shared_data / name
    ref = swiftsimio.load(str(path))
    meta, gas = ref.metadata, ref.gas
    raw = {k: float(v.value) for k, v in meta.units.units.items()}        # the file's exact cgs factors
    U_L, U_M, U_t = raw["Unit length in cgs (U_L)"], raw["Unit mass in cgs (U_M)"], raw["Unit time in cgs (U_t)"]
    snap = snapshot.open(path, mu=1.0)
    assert snap.units["length_cm"] == U_L and snap.units["mass_g"] == U_M and snap.units["time_s"] == U_t
    # time model
    assert snap.scale_factor == meta.scale_factor and snap.redshift == pytest.approx(meta.redshift, abs=1e-12)
    assert snap.cosmological == bool(int(meta.cosmology_raw["Cosmological run"][0]))
    assert snap.time * GYR_S == pytest.approx(float(meta.t.value) * U_t, rel=RTOL, abs=1e-30)
    phys = lambda arr: np.asarray(arr.to_physical().value, np.float64)     # noqa: E731 - swiftsimio's a^α
    ids = np.asarray(gas.particle_ids.value)
    assert np.array_equal(snap.read(0, "ParticleIDs"), ids)
    close(snap.read(0, "Coordinates", physical=True) * U_L, phys(gas.coordinates) * U_L, "Coordinates")
    close(snap.read(0, "Velocities", physical=True) * U_L / U_t, phys(gas.velocities) * U_L / U_t, "Velocities")
    close(snap.read(0, "Masses", physical=True) * U_M, phys(gas.masses) * U_M, "Masses")
    close(snap.read(0, "Density", physical=True) * U_M / U_L ** 3, phys(gas.densities) * U_M / U_L ** 3, "Density")
    # support radius: SWIFT's h times the file's own Kernel gamma (1.825742 cubic, 1.936492 Wendland C2)
    gamma_kernel = float(meta.hydro_scheme["Kernel gamma"][0])
    close(snap.read(0, "SmoothingLength", physical=True) * U_L,
          phys(gas.smoothing_lengths) * gamma_kernel * U_L, "support radius")
    u_cgs = phys(gas.internal_energies) * (U_L / U_t) ** 2
    close(snap.read(0, "InternalEnergy", physical=True) * snap.units["velocity_cm_s"] ** 2, u_cgs, "u")
    gamma_gas = float(meta.gas_gamma[0])
    t_ref = (gamma_gas - 1.0) * 1.0 * float(unyt.mp.to("g").value) * u_cgs / float(unyt.kb.to("erg/K").value)
    close(snap.read(0, "Temperature"), t_ref, "Temperature (μ = 1)")


def test_swift_kernel_gamma_from_the_file(shared_data):
    """Evrard with Wendland C2: the support radius is 1.936492 h, not the cubic's 1.825742 h."""
    cubic = snapshot.open(shared_data / "swift_evrard_0008.hdf5")
    wendland = snapshot.open(shared_data / "swift_evrard_wendlandC2_0008.hdf5")
    assert (cubic.kernel, wendland.kernel) == ("cubic", "wendland2")
    for snap in (cubic, wendland):
        with h5py.File(snap.files[0], "r") as f:
            gamma = float(f["HydroScheme"].attrs["Kernel gamma"][0])
            h = f["PartType0/SmoothingLengths"][:].astype(np.float64)
        close(snap.read(0, "SmoothingLength"), gamma * h, f"{snap.files[0].name} support")
    assert gamma == pytest.approx(1.936492, rel=1e-6)
    # the same ICs, matched by ParticleIDs (the runs store them in different orders)
    ids_c, ids_w = cubic.read(0, "ParticleIDs"), wendland.read(0, "ParticleIDs")
    assert not np.array_equal(ids_c, ids_w) and np.array_equal(np.sort(ids_c), np.sort(ids_w))


# -- GADGET format 1 / 2: pynbody ---------------------------------------------------------------
@pytest.mark.parametrize("name", GADGET)
def test_gadget_binary_against_pynbody(shared_data, name):
    """The stored arrays pynbody reads, and time. pynbody finds no cosmology in these files
    (no Ω_m), so there is no a, h for it to apply: compared as stored, in the file's units."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = pynbody.load(str(shared_data / name))
        snap = snapshot.open(shared_data / name)
    # the header's time in code units (pynbody's default length unit is Mpc, ours GADGET-2's kpc:
    # neither is in the file, so the code unit is each one's length / velocity unit)
    code_time = float(ref.properties["time"].in_units(ref["pos"].units / ref["vel"].units))
    assert code_time == pytest.approx(snap.header["Time"], rel=RTOL, abs=0)
    families = {0: ref.gas, 1: ref.dm}
    for ptype, fam in families.items():
        if not snap.counts[ptype]:
            assert len(fam) == 0
            continue
        keys = set(fam.loadable_keys())
        assert np.array_equal(snap.read(ptype, "ParticleIDs"), np.asarray(fam["iord"]))
        close(snap.read(ptype, "Coordinates"), fam["pos"], f"type {ptype} pos")
        close(snap.read(ptype, "Velocities"), fam["vel"], f"type {ptype} vel")
        close(snap.read(ptype, "Masses"), fam["mass"], f"type {ptype} mass")
        if ptype == 0:
            close(snap.read(0, "InternalEnergy"), fam["u"], "u")
            mu = 0.6
            u_cgs = np.asarray(fam["u"].in_units("cm**2 s**-2"), np.float64)
            m_p, k_b = float(pynbody.units.m_p.in_units("g")), float(pynbody.units.k.in_units("erg K**-1"))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")   # the header's BoxSize 0, warned above
                stated = snapshot.open(shared_data / name, mu=mu)
            close(stated.read(0, "Temperature"), (5 / 3 - 1) * mu * m_p * u_cgs / k_b, "Temperature (μ = 0.6)")
            if "rho" in keys:
                close(snap.read(0, "Density"), fam["rho"], "rho")
            if "smooth" in keys:   # GADGET's HSML is the support radius
                close(snap.read(0, "SmoothingLength"), fam["smooth"], "HSML")


# -- AREPO: pynbody ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def auriga(shared_data, tmp_path_factory):
    """The AREPO piece and pynbody's view of a copy whose 1-element header arrays are scalars."""
    copy = tmp_path_factory.mktemp("auriga") / "auriga_cosmo.hdf5"
    shutil.copyfile(shared_data / "arepo_auriga_cosmo.hdf5", copy)
    with h5py.File(copy, "r+") as f:
        for key, value in list(f["Header"].attrs.items()):
            if np.shape(value) == (1,):
                f["Header"].attrs[key] = np.asarray(value)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return snapshot.open(shared_data / "arepo_auriga_cosmo.hdf5"), snapshot.open(copy), pynbody.load(str(copy))


def test_arepo_against_pynbody(auriga):
    snap, copy, ref = auriga
    for t in range(len(snap.counts)):      # the copy reads as the original
        for name in snap.fields(t):
            if name != "Temperature":
                assert np.array_equal(snap.read(t, name), copy.read(t, name)), (t, name)
    a, h = snap.scale_factor, snap.cosmology.h
    assert (a, h) == (float(ref.properties["a"]), float(ref.properties["h"]))
    assert snap.cosmological and snap.units["little_h"]
    assert snap.time == pytest.approx(float(ref.properties["time"].in_units("Gyr")), rel=RTOL)
    # pynbody's arrays carry a and h (Mpc a h^-1, km a^1/2 s^-1, 1e10 Msol h^-1,
    # 1e10 Msol h^2 a^-3 Mpc^-3): in_units of the file's nominal units applies them
    assert snap.units["length_cm"] == pytest.approx(float(pynbody.units.Unit("Mpc").in_units("cm")), rel=RTOL)
    # pynbody's dm family is types 1, 2, 3 in order: the zoom's three resolutions, each compared
    n1, n2, n3 = snap.counts[1:4]
    fams = [(0, ref.gas[:]), (1, ref.dm[:n1]), (2, ref.dm[n1:n1 + n2]), (3, ref.dm[n1 + n2:n1 + n2 + n3]),
            (4, ref.star[:])]
    assert len(ref.dm) == n1 + n2 + n3 and min(n2, n3) > 0
    for ptype, fam in fams:
        assert np.array_equal(snap.read(ptype, "ParticleIDs"), np.asarray(fam["iord"])), ptype
        close(snap.read(ptype, "Coordinates", physical=True), fam["pos"].in_units("Mpc"), f"type {ptype} pos")
        close(snap.read(ptype, "Velocities", physical=True), fam["vel"].in_units("km s**-1"), f"type {ptype} vel")
        close(snap.read(ptype, "Masses", physical=True), fam["mass"].in_units("1e10 Msol"), f"type {ptype} mass")
    close(snap.read(0, "Density", physical=True), ref.gas["rho"].in_units("1e10 Msol Mpc**-3"), "density")
    # u: stored physical by the writer; pynbody's km^2 a s^-2 is not applied (module doc)
    close(snap.read(0, "InternalEnergy"), ref.gas["u"], "u as stored")
    assert np.array_equal(snap.read(0, "InternalEnergy", physical=True), snap.read(0, "InternalEnergy").astype(float))
    mu = 0.6
    u_cgs = np.asarray(ref.gas["u"], np.float64) * float(pynbody.units.Unit("km**2 s**-2").in_units("cm**2 s**-2"))
    m_p, k_b = float(pynbody.units.m_p.in_units("g")), float(pynbody.units.k.in_units("erg K**-1"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # the 8 files its header names, warned in the fixture
        stated = snapshot.open(snap.files[0], mu=mu)
    close(stated.read(0, "Temperature"), (5 / 3 - 1) * mu * m_p * u_cgs / k_b, "Temperature (μ = 0.6)")


# -- GADGET-4 HDF5 of a real run: pynbody -------------------------------------------------------
@pytest.mark.parametrize("name", ("gadget4_lcdm_gas_000.hdf5", "gadget4_lcdm_gas_013.hdf5", "gadget4_lcdm_gas_040.hdf5",
                                  "gadget4_lcdm_gas_080.hdf5"))
def test_gadget4_against_pynbody(shared_data, name):
    """A real GADGET-4 run's outputs: pynbody takes a and h from the file and declares the
    physical units (kpc a h^-1, km a^1/2 s^-1, 1e10 Msol h^-1, h^2 a^-3 density, support radius
    kpc a h^-1); in_units of the file's nominal units applies them."""
    path = gadget4_output(name)     # the shared folder's copy, else the run's own output
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = pynbody.load(str(path))
    snap = snapshot.open(path)
    assert (snap.scale_factor, snap.cosmology.h) == (float(ref.properties["a"]), float(ref.properties["h"]))
    assert snap.time == pytest.approx(float(ref.properties["time"].in_units("Gyr")), rel=RTOL)
    kpc, msun10 = "3.085678e21 cm", "1.989e43 g"
    for ptype, fam in ((0, ref.gas), (1, ref.dm)):
        assert np.array_equal(snap.read(ptype, "ParticleIDs"), np.asarray(fam["iord"])), ptype
        close(snap.read(ptype, "Coordinates", physical=True), fam["pos"].in_units(kpc), f"type {ptype} pos")
        close(snap.read(ptype, "Velocities", physical=True), fam["vel"].in_units("km s**-1"), f"type {ptype} vel")
        close(snap.read(ptype, "Masses", physical=True), fam["mass"].in_units(msun10), f"type {ptype} mass")
    close(snap.read(0, "Density", physical=True), ref.gas["rho"].in_units(f"{1.989e43 / 3.085678e21 ** 3!r} g cm**-3"),
          "density")
    close(snap.read(0, "SmoothingLength", physical=True), ref.gas["smooth"].in_units(kpc), "support radius")
    # u: a_scaling 0 in the file (physical); pynbody's km^2 a s^-2 is its GADGET-HDF default (module doc)
    close(snap.read(0, "InternalEnergy"), ref.gas["u"], "u as stored")
    mu = 4 / (1 + 3 * 0.76)
    u_cgs = np.asarray(ref.gas["u"], np.float64) * 1e10
    m_p, k_b = float(pynbody.units.m_p.in_units("g")), float(pynbody.units.k.in_units("erg K**-1"))
    close(snapshot.open(path, mu=mu).read(0, "Temperature"), (5 / 3 - 1) * mu * m_p * u_cgs / k_b,
          "Temperature (neutral μ)")


# -- SWIFT-layout initial conditions written by pNbody: pynbody ------------------------------------
def test_swift_layout_ics_against_pynbody(shared_data):
    """swiftsimio cannot read these ICs (no Header/Time); pynbody reads them as GADGET-HDF. Its
    units are not the file's (it takes Mpc a/h for the file's kpc and no h), so the stored
    arrays are compared; our support radius is the stored SWIFT h × SWIFT's default cubic γ (the
    file records no kernel: ``codes.SWIFT_DEFAULT_KERNEL``)."""
    from pipeline.snapshot import codes
    path = shared_data / "swift_mw_galaxy.hdf5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = pynbody.load(str(path))
    snap = snapshot.open(path)
    assert snap.units["length_cm"] == pytest.approx(3.085e21) and not snap.cosmological
    for ptype, fam in ((0, ref.gas), (1, ref.dm), (4, ref.star)):
        assert snap.counts[ptype] == len(fam) > 0
        for ours, theirs in (("Coordinates", "pos"), ("Velocities", "vel"), ("Masses", "mass"), ("ParticleIDs", "iord")):
            close(snap.read(ptype, ours), fam[theirs], f"type {ptype} {ours}")
    close(snap.read(0, "InternalEnergy"), ref.gas["u"], "u")
    gamma = codes.SWIFT_KERNELS[codes.SWIFT_DEFAULT_KERNEL][1]
    close(snap.read(0, "SmoothingLength"), np.asarray(ref.gas["smooth"], np.float64) * gamma, "support radius")
