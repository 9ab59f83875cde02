"""pipeline.interpolate and `pipeline interpolate`: frames between snapshots (issue 22).

Trajectories that are cubic in a are reproduced exactly by the Hermite step, in each code's
velocity convention; the periodic minimum image, the field and mass rules, particles present in
one snapshot only, and every bad input are tested on small files written here; the real
GADGET-4 run (/work/sim, GAEPSI_SIM_RUN) and the shared SWIFT files where they exist."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline import interpolate, snapshot
from pipeline.errors import InputError

from conftest import sim_output

RNG = np.random.default_rng(22)
BOX = 1000.0                       # kpc/h
OM, OL, HP = 0.3, 0.7, 0.7


def e_of_a(a):
    """E(a) = H/H0, written out here independently of the module."""
    return math.sqrt(OM / a**3 + (1 - OM - OL) / a**2 + OL)


class Cubic:
    """Trajectories x(a) = x0 + c1 d + c2 d² + c3 d³ (d = a − a0), wrapped into the box."""

    def __init__(self, n, a0=0.25, scale=30.0, box=BOX):
        self.n, self.a0, self.box = n, a0, box
        self.x0 = RNG.random((n, 3)) * box
        self.c = [RNG.normal(0, scale, (n, 3)) * k for k in (1.0, 4.0, 8.0)]

    def x(self, a):
        d = a - self.a0
        return (self.x0 + self.c[0] * d + self.c[1] * d**2 + self.c[2] * d**3) % self.box

    def dxda(self, a):
        d = a - self.a0
        return self.c[0] + 2 * self.c[1] * d + 3 * self.c[2] * d**2

    def v_pec(self, a):
        """km/s: v = a² H dx/da with H0 = 0.1 km/s per kpc/h (GADGET's units)."""
        return a * a * 0.1 * e_of_a(a) * self.dxda(a)


def gadget_file(path, a, particles, box=BOX, om=OM, ol=OL, hp=HP, double=True):
    """A GADGET HDF5 snapshot (u = v_pec/√a) of ``particles`` {ptype: {name: array}}."""
    header = {"BoxSize": box, "Time": a, "Redshift": 1 / a - 1, "Omega0": om, "OmegaLambda": ol,
              "HubbleParam": hp, "MassTable": [0.0] * 6}
    return snapshot.write(path, particles, header, format="hdf5", double=double, ids64=True)[0]


def gas(traj, a, ids=None, mass=None, **fields):
    n = traj.n
    out = {"Coordinates": traj.x(a), "Velocities": traj.v_pec(a) / math.sqrt(a),
           "ParticleIDs": np.arange(1, n + 1, dtype=np.uint64) if ids is None else ids,
           "Masses": np.full(n, 0.5) if mass is None else mass}
    out.update(fields)
    return out


def swift_file(path, a, x, v_pec, ids, mass, box=BOX / 1e3 / HP, cosmology=None):
    """A SWIFT snapshot (Mpc without h, peculiar velocities, cosmic time in Time) of gas;
    ``cosmology``: more /Cosmology attributes (Omega_r, w_0, ...)."""
    n = len(x)
    with h5py.File(path, "w") as f:
        hd = f.create_group("Header").attrs
        hd["BoxSize"] = np.array([box] * 3)
        hd["NumPart_ThisFile"] = np.array([n, 0, 0, 0, 0, 0, 0], "i8")
        hd["NumPart_Total"] = np.array([n, 0, 0, 0, 0, 0, 0], "u4")
        hd["NumPart_Total_HighWord"] = np.zeros(7, "u4")
        hd["MassTable"] = np.zeros(7)
        hd["Time"] = np.array([0.01 * a])            # cosmic time in internal units: not a
        hd["Redshift"] = np.array([1 / a - 1])
        hd["Scale-factor"] = np.array([a])
        hd["NumFilesPerSnapshot"] = np.array([1])
        hd["Dimension"] = np.array([3])
        f.create_group("Code").attrs["Code"] = b"SWIFT"
        c = f.create_group("Cosmology").attrs
        c["Cosmological run"] = np.array([1])
        c["Omega_m"], c["Omega_lambda"], c["h"] = np.array([OM]), np.array([OL]), np.array([HP])
        for key, value in (cosmology or {}).items():
            c[key] = np.array([value])
        u = f.create_group("Units").attrs
        u["Unit length in cgs (U_L)"] = np.array([3.08567758e24])
        u["Unit mass in cgs (U_M)"] = np.array([1.98841e43])
        u["Unit time in cgs (U_t)"] = np.array([3.08567758e19])
        u["Unit current in cgs (U_I)"], u["Unit temperature in cgs (U_T)"] = np.array([1.0]), np.array([1.0])
        f.create_group("HydroScheme").attrs["Kernel function"] = b"Cubic spline (M4)"
        f.create_group("Parameters").attrs["InitialConditions:periodic"] = np.array([1])
        g = f.create_group("PartType0")
        g["Coordinates"] = x
        g["Velocities"] = v_pec
        g["Masses"] = mass
        g["ParticleIDs"] = ids
        g["Coordinates"].attrs["a-scale exponent"] = np.array([1.0])
        g["Velocities"].attrs["a-scale exponent"] = np.array([0.0])
    return path


def by_id(snap, ptype, name):
    ids = snap.read(ptype, "ParticleIDs")
    return snap.read(ptype, name)[np.argsort(ids)]


def by_id_of(fields, name):
    return fields[name][np.argsort(fields["ParticleIDs"])]


def periodic_error(x, y, box=BOX):
    return np.abs((x - y + box / 2) % box - box / 2)


# -- the Hermite step ---------------------------------------------------------------------------
@pytest.mark.parametrize("a_target", [0.25, 0.27, 0.3, 0.33, 0.35])
def test_cubic_trajectories_are_reproduced_in_gadget_convention(tmp_path, a_target):
    traj = Cubic(500)
    A = gadget_file(tmp_path / "a.hdf5", 0.25, {0: gas(traj, 0.25)})
    B = gadget_file(tmp_path / "b.hdf5", 0.35, {0: gas(traj, 0.35)})
    sa, sb = snapshot.open(A), snapshot.open(B)
    parts, head = interpolate.between(sa, sb, scale_factor=a_target)
    assert head["Time"] == pytest.approx(a_target, rel=1e-14)
    x, v = parts[0]["Coordinates"], parts[0]["Velocities"]
    assert periodic_error(x, traj.x(a_target)).max() < 1e-8 * BOX
    # the written velocity is the Hermite derivative, in GADGET's u = v/√a
    # (1e-6: H0 in kpc/h units is 0.1 km/s to 1e-7, GADGET's kpc being 3.085678e21 cm)
    assert np.abs(v - traj.v_pec(a_target) / math.sqrt(a_target)).max() < 1e-6 * np.abs(v).max()
    assert ((x >= 0) & (x < BOX)).all()


def test_the_wrong_velocity_convention_would_show(tmp_path):
    """Velocities written as peculiar v in a GADGET file (a forgotten 1/√a) miss the cubic by far:
    the exactness above depends on the convention."""
    traj = Cubic(200)
    good = {0: gas(traj, 0.25)}
    bad_a = dict(good[0], Velocities=traj.v_pec(0.25))
    bad_b = dict(gas(traj, 0.35), Velocities=traj.v_pec(0.35))
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.25, {0: bad_a}))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.35, {0: bad_b}))
    parts, _ = interpolate.between(sa, sb, scale_factor=0.3)
    assert periodic_error(parts[0]["Coordinates"], traj.x(0.3)).max() > 1e-3


def test_swift_peculiar_velocities_and_units(tmp_path):
    """SWIFT: Mpc (no h), peculiar velocities, cosmic time in /Header/Time: the same cubic
    trajectories through SWIFT's conventions are reproduced exactly too."""
    traj = Cubic(300)
    mpc = 1e-3 / HP                                   # kpc/h -> Mpc
    ids = np.arange(10, 310, dtype=np.uint64)
    m = np.full(300, 0.5 / HP)
    A = swift_file(tmp_path / "a.hdf5", 0.25, traj.x(0.25) * mpc, traj.v_pec(0.25), ids, m)
    B = swift_file(tmp_path / "b.hdf5", 0.35, traj.x(0.35) * mpc, traj.v_pec(0.35), ids, m)
    sa, sb = snapshot.open(A), snapshot.open(B)
    ea = interpolate.epoch(sa)
    assert ea.a == pytest.approx(0.25) and ea.velocity_to_peculiar == 1.0
    parts, head = interpolate.between(sa, sb, redshift=1 / 0.3 - 1)
    x = parts[0]["Coordinates"]
    assert periodic_error(x, traj.x(0.3) * mpc, BOX * mpc).max() < 1e-8 * BOX * mpc
    # written in GADGET's convention u = v_pec/√a, read back with the file's own units
    out = interpolate.write(tmp_path / "mid.hdf5", parts, head)[0]
    back = snapshot.open(out)
    assert back.code == "gadget" and back.periodic
    assert back.length_unit_cm(physical=False) / (1.0 if not back.units["little_h"] else HP) == \
        pytest.approx(3.08567758e24, rel=1e-9)
    v = by_id(back, 0, "Velocities")
    assert np.abs(v - traj.v_pec(0.3) / math.sqrt(0.3)).max() < 1e-5 * np.abs(v).max()


def test_written_cosmology_keeps_the_time_model(tmp_path):
    """A SWIFT run with radiation and w0waCDM dark energy: the frame written in GADGET's
    layout states the same cosmology (Ω_r, Ω_k, w_0, w_a in /Parameters), so its cosmic time, the
    Time Machine's label, is the one of the run's own snapshots at that a."""
    traj = Cubic(50)
    mpc = 1e-3 / HP
    ids = np.arange(1, 51, dtype=np.uint64)
    m = np.full(50, 0.5 / HP)
    extra = {"Omega_r": 8e-5, "Omega_k": 0.0, "w_0": -0.9, "w_a": 0.2}
    A, B = (swift_file(tmp_path / f"{k}.hdf5", a, traj.x(a) * mpc, traj.v_pec(a), ids, m, cosmology=extra)
            for k, a in (("a", 0.25), ("b", 0.35)))
    sa, sb = snapshot.open(A), snapshot.open(B)
    assert sa.cosmology.w_0 == -0.9 and sa.cosmology.Omega_r == 8e-5
    out = snapshot.open(interpolate.write(tmp_path / "mid.hdf5", *interpolate.between(sa, sb, scale_factor=0.3))[0])
    assert out.code == "gadget"
    for key in ("Omega_m", "Omega_Lambda", "h", "Omega_r", "Omega_k", "w_0", "w_a"):
        assert getattr(out.cosmology, key) == pytest.approx(getattr(sa.cosmology, key), rel=1e-12), key
    assert out.time == pytest.approx(sa.cosmology.age_gyr(0.3), rel=1e-12)
    # without w_0, w_a the label would be off by more than its rounding (0.001 Gyr)
    from dataclasses import replace
    assert abs(replace(sa.cosmology, w_0=-1.0, w_a=0.0).age_gyr(0.3) - out.time) > 2e-3
    # B from a run with other dark energy is not the same run
    C = swift_file(tmp_path / "c.hdf5", 0.35, traj.x(0.35) * mpc, traj.v_pec(0.35), ids, m,
                   cosmology={**extra, "w_0": -1.0})
    with pytest.raises(InputError, match="w_0"):
        interpolate.between(sa, snapshot.open(C), scale_factor=0.3)


def test_minimum_image_across_the_box_face(tmp_path):
    """A particle moving from just below L to just above 0 goes through the face, not back
    across the box."""
    def one(a, x):    # dx/da = 200 kpc/h: 4 kpc/h over Δa = 0.02, as the positions say
        u = 200.0 * a * a * 0.1 * e_of_a(a) / math.sqrt(a)
        return {"Coordinates": np.array([[x, 500.0, 500.0]]), "Velocities": np.array([[u, 0, 0]]),
                "ParticleIDs": np.array([1], np.uint64), "Masses": np.array([1.0])}
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.5, {1: one(0.5, BOX - 2.0)}))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.52, {1: one(0.52, 2.0)}))
    for f in np.linspace(0, 1, 11):
        parts, _ = interpolate.between(sa, sb, fraction=float(f), spacing="a")
        x = parts[1]["Coordinates"][0, 0]
        assert 0 <= x < BOX
        assert min(x, BOX - x) <= 2.0 + 1e-9, (f, x)
        assert (x if x < BOX / 2 else x - BOX) == pytest.approx(-2.0 + 4.0 * f, abs=1e-6)


def test_fields_log_linear_zeros_linear_equal_exact(tmp_path):
    traj = Cubic(4)
    rho_a, rho_b = np.array([1.0, 4.0, 0.0, 3.0]), np.array([4.0, 1.0, 2.0, 3.0])
    pot_a, pot_b = np.array([-1.0, 2.0, -3.0, 0.5]), np.array([1.0, 2.0, -1.0, -0.5])
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.25, {0: gas(traj, 0.25, Density=rho_a, Potential=pot_a)}))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.35, {0: gas(traj, 0.35, Density=rho_b, Potential=pot_b)}))
    a = math.sqrt(0.25 * 0.35)                       # the midpoint in ln a: w = 1/2
    parts, _ = interpolate.between(sa, sb, scale_factor=a)
    rho, pot = parts[0]["Density"], parts[0]["Potential"]
    assert rho[0] == pytest.approx(2.0, rel=1e-12) and rho[1] == pytest.approx(2.0, rel=1e-12)
    s = (a - 0.25) / 0.1
    assert rho[2] == pytest.approx(0.5 * 2.0, rel=1e-12)    # a zero end: linear (in ln a's weight)
    assert rho[3] == 3.0                                   # equal ends: exact
    assert pot == pytest.approx((1 - s) * pot_a + s * pot_b, rel=1e-12)   # signed: linear in a
    assert parts[0]["Masses"].tolist() == [0.5] * 4        # unchanged masses bit-exact


def test_masses_exact_and_totals_linear(tmp_path):
    traj = Cubic(100)
    m_a = RNG.random(100) + 0.5
    m_b = m_a.copy()
    m_b[:30] *= 0.8                                       # 30 lose mass (e.g. to star formation)
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.25, {0: gas(traj, 0.25, mass=m_a)}))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.35, {0: gas(traj, 0.35, mass=m_b)}))
    parts, _ = interpolate.between(sa, sb, scale_factor=0.28)
    m = parts[0]["Masses"][np.argsort(parts[0]["ParticleIDs"])]
    s = 0.3
    assert np.array_equal(m[30:], m_a[30:])               # bit for bit
    assert m.sum() == pytest.approx((1 - s) * m_a.sum() + s * m_b.sum(), rel=1e-13)


# -- particles in one snapshot only ---------------------------------------------------------------
def _two_with_types(tmp_path):
    """ID 1..50 gas in A; in B IDs 1..10 are stars (same IDs), 11..20 are gone (derefined),
    51..55 are new gas (refined / split)."""
    traj = Cubic(55)
    a_parts = gas(traj, 0.25)
    b_parts = gas(traj, 0.35)
    A = {0: {k: v[:50] for k, v in a_parts.items()}}
    B = {0: {k: v[20:55] for k, v in b_parts.items()},
         4: {k: v[:10] for k, v in b_parts.items()}}
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.25, A))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.35, B))
    return traj, sa, sb


@pytest.mark.parametrize("a_target", [0.26, 0.29, 0.2999, 0.3001, 0.34])
def test_type_change_at_the_midpoint_and_mass_conserved(tmp_path, a_target):
    traj, sa, sb = _two_with_types(tmp_path)
    rep = interpolate.Report()
    parts, _ = interpolate.between(sa, sb, scale_factor=a_target, report=rep)
    assert (rep.pairs, rep.type_changed, rep.only_a, rep.only_b) == (40, 10, 10, 5)
    s = (a_target - 0.25) / 0.1
    gas_ids = set(parts[0]["ParticleIDs"].tolist())
    star_ids = set(parts.get(4, {"ParticleIDs": np.array([])})["ParticleIDs"].tolist())
    switched = set(range(1, 11))
    assert (switched <= gas_ids) == (s < 0.5) and (switched <= star_ids) == (s >= 0.5)
    assert not (gas_ids & star_ids)
    total = sum(p["Masses"].sum() for p in parts.values())
    assert total == pytest.approx((1 - s) * 50 * 0.5 + s * 45 * 0.5, rel=1e-12)
    # one-snapshot particles: drifted along their own velocity, mass fading or growing
    ids, m = parts[0]["ParticleIDs"], parts[0]["Masses"]
    gone = np.isin(ids, np.arange(11, 21))
    new = np.isin(ids, np.arange(51, 56))
    assert np.allclose(m[gone], (1 - s) * 0.5) and np.allclose(m[new], s * 0.5)
    x = parts[0]["Coordinates"][gone]
    xa = traj.x(0.25)[np.sort(ids[gone]).astype(int) - 1]
    expect = (xa + traj.dxda(0.25)[np.sort(ids[gone]).astype(int) - 1] * (a_target - 0.25)) % BOX
    assert periodic_error(x[np.argsort(ids[gone])], expect).max() < 1e-8 * BOX
    rows = ids[new].astype(int) - 1                      # new in B: drifted back from B
    back = (traj.x(0.35)[rows] + traj.dxda(0.35)[rows] * (a_target - 0.35)) % BOX
    assert periodic_error(parts[0]["Coordinates"][new], back).max() < 1e-8 * BOX
    # the switched particles follow the Hermite path whatever their type
    xs = (parts[0] if s < 0.5 else parts[4])
    sel = np.isin(xs["ParticleIDs"], list(switched))
    order = np.argsort(xs["ParticleIDs"][sel])
    assert periodic_error(xs["Coordinates"][sel][order], traj.x(a_target)[:10]).max() < 1e-8 * BOX


def test_stars_new_in_b_appear_when_they_form(tmp_path):
    """A star spawned between A and B with an ID of its own appears at its formation time,
    whole (a points layer shows it then), drifted back from B."""
    traj = Cubic(8)
    A = {0: gas(traj, 0.25)}
    A[0] = {k: v[:4] for k, v in A[0].items()}
    b = gas(traj, 0.35)
    B = {0: {k: v[:4] for k, v in b.items()},
         4: dict({k: v[4:] for k, v in b.items()}, StellarFormationTime=np.array([0.26, 0.3, 0.34, 0.2]))}
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.25, A))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.35, B))
    for a_t, shown in ((0.255, [8]), (0.27, [5, 8]), (0.31, [5, 6, 8]), (0.345, [5, 6, 7, 8])):
        rep = interpolate.Report()
        parts, _ = interpolate.between(sa, sb, scale_factor=a_t, report=rep)
        stars = parts[4]
        assert sorted(stars["ParticleIDs"].tolist()) == shown and rep.born == 3
        s = (a_t - 0.25) / 0.1
        m = dict(zip(stars["ParticleIDs"].tolist(), stars["Masses"].tolist()))
        assert m[8] == pytest.approx(s * 0.5)                 # formed before A: not dated, grows
        assert all(m[i] == 0.5 for i in shown if i != 8)      # dated: whole from its birth
        x = stars["Coordinates"][np.argsort(stars["ParticleIDs"])]
        ids = np.sort(stars["ParticleIDs"]).astype(int) - 1
        back = (traj.x(0.35)[ids] + traj.dxda(0.35)[ids] * (a_t - 0.35)) % BOX
        assert periodic_error(x, back).max() < 1e-8 * BOX


def test_ends_are_the_snapshots_themselves(tmp_path):
    traj, sa, sb = _two_with_types(tmp_path)
    parts, _ = interpolate.between(sa, sb, fraction=0.0)
    assert sorted(parts) == [0] and len(parts[0]["ParticleIDs"]) == 50
    assert np.array_equal(by_id_of(parts[0], "Coordinates"), by_id(sa, 0, "Coordinates"))
    assert np.allclose(by_id_of(parts[0], "Velocities"), by_id(sa, 0, "Velocities"), rtol=1e-12, atol=0)
    parts, _ = interpolate.between(sa, sb, fraction=1.0)
    assert len(parts[0]["ParticleIDs"]) == 35 and len(parts[4]["ParticleIDs"]) == 10
    assert sum(p["Masses"].sum() for p in parts.values()) == pytest.approx(45 * 0.5)


def test_repeated_ids_pair_by_id_type_and_order(tmp_path):
    """GADGET-3 gives a spawned star its parent gas particle's ID: repeated IDs are paired by
    (ID, type, order), the rest by ID."""
    traj = Cubic(6)
    g = gas(traj, 0.25)
    A = {0: {k: v[:4] for k, v in g.items()}, 4: {k: v[4:6] for k, v in g.items()}}
    A[4]["ParticleIDs"] = np.array([1, 1], np.uint64)          # two stars spawned by gas 1
    gb = gas(traj, 0.35)
    B = {0: {k: v[:4] for k, v in gb.items()}, 4: {k: v[4:6] for k, v in gb.items()}}
    B[4]["ParticleIDs"] = np.array([1, 1], np.uint64)
    sa = snapshot.open(gadget_file(tmp_path / "a.hdf5", 0.25, A))
    sb = snapshot.open(gadget_file(tmp_path / "b.hdf5", 0.35, B))
    rep = interpolate.Report()
    parts, _ = interpolate.between(sa, sb, scale_factor=0.3, report=rep)
    assert rep.repeated_ids == 1 and rep.pairs == 6 and rep.type_changed == 0
    assert periodic_error(parts[4]["Coordinates"], traj.x(0.3)[4:6]).max() < 1e-8 * BOX


def test_sparse_ids_match_like_dense_ones(tmp_path):
    ids_a = RNG.choice(2**60, 2000, replace=False).astype(np.uint64)
    perm = RNG.permutation(2000)
    ids_b = ids_a[perm]
    m = interpolate.match(ids_a, ids_b)
    assert m.method == "sort" and len(m.pa) == 2000
    assert np.array_equal(ids_a[m.pa], ids_b[m.pb])
    dense = interpolate.match(np.arange(2000), np.arange(2000)[perm])
    assert dense.method == "dense table" and np.array_equal(np.arange(2000)[perm][dense.pb], dense.pa)


def test_core_refuses_rows_outside_its_arrays():
    """The core checks every gather index before reading (run under ASan by `make test-asan`)."""
    from pipeline.errors import CoreError
    fa, fb = np.ones(3), np.ones(4)
    assert interpolate.blend(fa, fb, [0, 2], [3, 0], 0.5).tolist() == [1.0, 1.0]
    for ia, ib in (([0, 3], [0, 0]), ([0, 0], [0, 4]), ([-1], [0])):
        with pytest.raises(CoreError, match="first bad row"):
            interpolate.blend(fa, fb, ia, ib, 0.5)
    x = np.zeros((2, 3))
    with pytest.raises(CoreError, match="first bad row 1"):
        e = interpolate.Epoch(path="p", code="gadget", cosmological=False, a=1.0, t=0.0, cosmology=None,
                              length_cm=1.0, velocity_cm_s=1.0, box=0.0, periodic=False, kernel="cubic",
                              velocity_to_peculiar=1.0, dxdp=1.0)
        interpolate.drift(x, x, [0, 2], e, interpolate.Target(1.0, 1.0, 0.5, 0.5, False))


# -- bad input ---------------------------------------------------------------------------------------
def _pair(tmp_path, b_kw=None, b_ids=None, a_b=(0.25, 0.35)):
    traj = Cubic(20)
    A = gadget_file(tmp_path / "a.hdf5", a_b[0], {0: gas(traj, a_b[0])})
    b_parts = gas(traj, a_b[1], ids=b_ids)
    B = gadget_file(tmp_path / "b.hdf5", a_b[1], {0: b_parts}, **(b_kw or {}))
    return A, B


@pytest.mark.parametrize("b_kw, key", [({"box": 2000.0}, "BoxSize"), ({"om": 0.25}, "Omega0"),
                                       ({"hp": 0.68}, "HubbleParam"), ({"ol": 0.75}, "OmegaLambda")])
def test_different_runs_are_refused_naming_the_key(tmp_path, b_kw, key):
    A, B = _pair(tmp_path, b_kw)
    with pytest.raises(InputError, match=key) as err:
        interpolate.between(snapshot.open(A), snapshot.open(B), fraction=0.5)
    assert str(B) in str(err.value) and "one run" in str(err.value)


def test_no_common_ids(tmp_path):
    A, B = _pair(tmp_path, b_ids=np.arange(1000, 1020, dtype=np.uint64))
    with pytest.raises(InputError, match="no ParticleIDs in common") as err:
        interpolate.between(snapshot.open(A), snapshot.open(B), fraction=0.5)
    assert f"{B}: ParticleIDs" in str(err.value)


def test_times_out_of_order(tmp_path):
    A, B = _pair(tmp_path)
    with pytest.raises(InputError, match="not later than A") as err:
        interpolate.between(snapshot.open(B), snapshot.open(A), fraction=0.5)
    assert str(A) in str(err.value)


@pytest.mark.parametrize("kw, where", [({"scale_factor": 0.4}, "--scale-factor"), ({"redshift": 5.0}, "--redshift"),
                                       ({"fraction": 1.5}, "--fraction"), ({"time": 0.1}, "--time")])
def test_target_outside_the_pair(tmp_path, kw, where):
    A, B = _pair(tmp_path)
    with pytest.raises(InputError, match=where):
        interpolate.between(snapshot.open(A), snapshot.open(B), **kw)


def test_command_line_one_line_errors_and_output(tmp_path):
    A, B = _pair(tmp_path)
    out = tmp_path / "mid.hdf5"
    run = lambda *args: subprocess.run([sys.executable, "-m", "pipeline", "interpolate", *map(str, args)],  # noqa: E731
                                       capture_output=True, text=True)
    ok = run(A, B, "--redshift", 1 / 0.3 - 1, "--out", out)
    assert ok.returncode == 0, ok.stderr
    assert "20 paired" in ok.stdout and out.exists()
    assert snapshot.open(out).header["Time"] == pytest.approx(0.3)
    for args, where in (((B, A, "--fraction", 0.5), "Time"), ((A, B, "--scale-factor", 0.9), "--scale-factor"),
                        ((A, B, "--fraction", 0.5, "--out", tmp_path / "x.h5"), "--out")):
        bad = run(*args, *(() if "--out" in map(str, args) else ("--out", tmp_path / "bad.hdf5")))
        assert bad.returncode == 2
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and where in lines[0], bad.stderr
    assert not (tmp_path / "bad.hdf5").exists()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


# -- real files ---------------------------------------------------------------------------------------
def test_command_line_writes_the_scenes_fields_only(tmp_path):
    """`--scene demo` (gas Σ from SmoothingLength and Masses, stars and black holes as points):
    the frame has the scene's types and fields (with Coordinates, Velocities, ParticleIDs and
    Masses), not the dark matter nor the gas's other fields; without a scene, every field."""
    traj, dm = Cubic(20), Cubic(30)
    extra = lambda a: {"SmoothingLength": np.full(20, 5.0 * a), "Density": np.full(20, 1e-3 / a**3),  # noqa: E731
                       "InternalEnergy": np.full(20, 100.0 / a), "Potential": np.full(20, -1.0)}
    dm_parts = lambda a: {**gas(dm, a, ids=np.arange(101, 131, dtype=np.uint64))}  # noqa: E731
    A, B = (gadget_file(tmp_path / f"{k}.hdf5", a, {0: gas(traj, a, **extra(a)), 1: dm_parts(a)})
            for k, a in (("a", 0.25), ("b", 0.35)))
    for scene, types, gas_fields in (("demo", [0], {"SmoothingLength"}),
                                     (None, [0, 1], {"SmoothingLength", "Density", "InternalEnergy", "Potential"})):
        out = tmp_path / f"mid_{scene}.hdf5"
        args = ["--scene", scene] if scene else []
        run = subprocess.run([sys.executable, "-m", "pipeline", "interpolate", str(A), str(B), "--fraction", "0.5",
                              *args, "--out", str(out)], capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        with h5py.File(out) as f:
            assert sorted(int(g[8:]) for g in f if g.startswith("PartType")) == types
            # equal masses go to the header's mass table, as GADGET writes them
            assert set(f["PartType0"]) - {"Masses"} == gas_fields | set(interpolate.ALWAYS) - {"Masses"}
        back = snapshot.open(out)
        assert (back.read(0, "Masses") == 0.5).all()
        assert np.allclose(by_id(back, 0, "SmoothingLength"), 5.0 * math.sqrt(0.25 * 0.35), rtol=1e-6)


def test_real_swift_evrard_sphere_non_cosmological(shared_data, tmp_path):
    """SWIFT's non-cosmological Evrard collapse (t = 0, 0.4, 0.8): time is the parameter, and
    the interpolated midpoint is closer to the real t = 0.4 snapshot than straight lines are."""
    sa, sb = snapshot.open(shared_data / "swift_evrard_0000.hdf5"), snapshot.open(shared_data / "swift_evrard_0008.hdf5")
    real = snapshot.open(shared_data / "swift_evrard_0004.hdf5")
    parts, head = interpolate.between(sa, sb, time=real.time)      # the time model's Gyr
    assert head["Time"] == pytest.approx(0.4) and not sa.periodic
    out = interpolate.write(tmp_path / "t04.hdf5", parts, head)[0]
    back = snapshot.open(out)
    assert back.time == pytest.approx(real.time, rel=1e-9) and not back.periodic and not back.cosmological
    x = parts[0]["Coordinates"][np.argsort(parts[0]["ParticleIDs"])]
    xr, xa, xb = by_id(real, 0, "Coordinates"), by_id(sa, 0, "Coordinates"), by_id(sb, 0, "Coordinates")
    err = np.linalg.norm(x - xr, axis=1).mean()
    line = np.linalg.norm(0.5 * (xa + xb) - xr, axis=1).mean()
    assert err < 0.5 * line, (err, line)


def test_real_swift_cosmological_internal_energy_and_temperature(shared_data, tmp_path):
    """SWIFT's uniform cosmological box (z = 100, 8.98, 0): its comoving internal energy is made
    physical before the log step, so the adiabatic T ∝ a⁻² comes out exact at the middle file's a,
    and the written GADGET-layout file derives the same Temperature as the real middle file."""
    sa, sm, sb = (snapshot.open(shared_data / f"swift_cosmo_uniform_{k}.hdf5") for k in ("0000", "0060", "0119"))
    ea = interpolate.epoch(sa)
    assert ea.velocity_to_peculiar == 1.0 and ea.cosmological
    parts, head = interpolate.between(sa, sb, scale_factor=sm.scale_factor, needs={0: ["Temperature"]})
    out = snapshot.open(interpolate.write(tmp_path / "mid.hdf5", parts, head)[0])
    assert out.scale_factor == pytest.approx(sm.scale_factor, rel=1e-12)
    t_mid, t_real = by_id(out, 0, "Temperature"), by_id(sm, 0, "Temperature")
    # within 0.5 % (the run's own departures from adiabatic between z = 100 and 0); a comoving u
    # taken as physical would be ~100x off
    assert np.allclose(t_mid, t_real, rtol=5e-3), (t_mid[:3], t_real[:3])
    box = sm.header["BoxSize"]
    x, xr = by_id(out, 0, "Coordinates"), by_id(sm, 0, "Coordinates")
    assert periodic_error(x, xr, box).max() < 1e-3 * box / 16


@pytest.mark.parametrize("k, d", [(20, 1), (40, 4)])
def test_real_gadget4_run_midpoint(k, d):
    """The GADGET-4 run of the shared ICs: snapshots k−d and k+d interpolated to snapshot k's
    a land far closer to it than the straight line between them."""
    sa, sr, sb = (snapshot.open(sim_output(j)) for j in (k - d, k, k + d))
    parts, _ = interpolate.between(sa, sb, scale_factor=interpolate.epoch(sr).a, needs={1: []})
    x = parts[1]["Coordinates"][np.argsort(parts[1]["ParticleIDs"])]
    box = sr.header["BoxSize"]
    xr, xa, xb = (by_id(s, 1, "Coordinates").astype(np.float64) for s in (sr, sa, sb))
    err = periodic_error(x, xr, box).mean()
    line = periodic_error(xa + 0.5 * ((xb - xa + box / 2) % box - box / 2), xr, box).mean()
    assert err < 0.2 * line, (err, line)
