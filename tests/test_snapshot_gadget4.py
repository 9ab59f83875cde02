"""A real GADGET-4 run (../shared/data/gadget4_lcdm_gas_*.hdf5 where the shared folder has them,
else outputs 000, 013, 040, 080 of the run itself: conftest.gadget4_output): the shared
lcdm_gas ICs run by GADGET-4, read as its writer defines them (docs/formats.md, "GADGET-4
(HDF5)"), checked against what the run was set up to produce and through render and the
workflow. Against pynbody: tests/test_reference_readers.py."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml

from pipeline import render as render_mod
from pipeline import scene as scene_mod
from pipeline import snapshot
from pipeline.cli import main
from pipeline.snapshot import derived
from pipeline.snapshot.cosmology import Cosmology
from conftest import gadget4_output
from test_workflow_util import job_stats, snakemake

# z = 10, 6.45 (a first run of the same set-up: README), 2.32, 0
G4 = ("gadget4_lcdm_gas_000.hdf5", "gadget4_lcdm_gas_013.hdf5", "gadget4_lcdm_gas_040.hdf5", "gadget4_lcdm_gas_080.hdf5")
BOX = 50000.0                                # kpc/h, the run's BoxSize
# the run's parameter file (bench/gadget4/param.txt): cosmology and InitGasTemp
OMEGA_M, OMEGA_L, OMEGA_B, H = 0.3, 0.7, 0.04, 0.7
INIT_GAS_TEMP = 1000.0
# GADGET-4's constants (src/data/constants.h:112-124), with which it set u = k T / ((γ - 1) μ m_p)
G4_BOLTZMANN, G4_PROTONMASS, G4_XH = 1.38065e-16, 1.67262178e-24, 0.76


def g4_path(shared_data, name):
    """The output ``name`` (conftest.gadget4_output: the shared folder's copy, else the run's own)."""
    return gadget4_output(name)


@pytest.mark.parametrize("name", G4)
def test_gadget4_read_from_its_own_groups(shared_data, name):
    """GADGET-4 states its cosmology, units and comoving flag only in /Parameters and its
    periodicity only in /Config; Time is a; the mass table splits Ω_m as the ICs did."""
    snap = snapshot.open(g4_path(shared_data, name))
    h = snap.header
    assert h["hdf5_layout"] == "gadget4" and snap.code == "gadget"
    assert snap.cosmological and snap.cosmological_source == "/Parameters/ComovingIntegrationOn"
    assert snap.periodic and snap.periodic_source == "/Config/PERIODIC" and h["BoxSize"] == BOX
    c = snap.cosmology
    assert (c.Omega_m, c.Omega_Lambda, c.Omega_b, c.h) == (OMEGA_M, OMEGA_L, OMEGA_B, H)
    assert snap.units["length_cm"] == 3.085678e21 and snap.units["mass_g"] == 1.989e43
    assert snap.units["velocity_cm_s"] == 1e5 and snap.units["little_h"] and snap.units["source"] == "/Parameters"
    assert snap.scale_factor == h["Time"] and snap.redshift == pytest.approx(1 / h["Time"] - 1, rel=1e-12)
    assert snap.time == pytest.approx(Cosmology(OMEGA_M, OMEGA_L, H).age_gyr(h["Time"]), rel=1e-12)
    assert snap.counts == [32768, 32768, 0, 0, 0, 0] and snap.kernel == "cubic"
    m_gas, m_dm = h["MassTable"][:2]
    assert m_gas / m_dm == pytest.approx(OMEGA_B / (OMEGA_M - OMEGA_B), rel=1e-6)
    # total mass = Ω_m ρ_crit L³: ρ_crit = 3 H0² / 8πG in 10^10 Msun/h per (kpc/h)³, with the G
    # of the code that wrote the ICs (GADGET-2's GRAVITY 6.672e-8, allvars.h:61; CODATA's is 3e-4 larger)
    rho_crit = 3 * (100e5 / (1e3 * 3.085678e21)) ** 2 / (8 * np.pi * 6.672e-8) / 1.989e43 * 3.085678e21 ** 3
    assert 32768 * (m_gas + m_dm) == pytest.approx(OMEGA_M * rho_crit * BOX ** 3, rel=1e-5)


@pytest.mark.parametrize("name", G4)
def test_gadget4_physical_through_the_files_own_exponents(shared_data, name):
    """read(physical=True) is stored × a^a_scaling × h^h_scaling of each dataset's attributes;
    in cgs, × to_cgs: a coordinate of 1 is a/h kpc."""
    path = g4_path(shared_data, name)
    snap = snapshot.open(path)
    a = snap.scale_factor
    with h5py.File(path, "r") as f:
        for ptype in (0, 1):
            for name_, ds in f[f"PartType{ptype}"].items():
                if "a_scaling" not in ds.attrs:
                    continue
                alpha, eta = float(ds.attrs["a_scaling"]), float(ds.attrs["h_scaling"])
                expected = ds[...].astype(np.float64) * a ** alpha * H ** eta
                assert np.allclose(snap.read(ptype, name_, physical=True), expected, rtol=1e-12, atol=0), name_
                assert snap.field_units(ptype, name_)["to_cgs"] == ds.attrs["to_cgs"]
    x = snap.read(0, "Coordinates").astype(np.float64)
    assert np.allclose(snap.read(0, "Coordinates", physical=True) * snap.units["length_cm"],
                       x * a / H * 3.085678e21, rtol=1e-12)


def test_gadget4_temperature_is_its_init_gas_temp(shared_data, capsys):
    """The ICs' U block is 0, so GADGET-4 set u from InitGasTemp = 1000 K with its neutral
    μ = 4/(1 + 3 X_H) (src/main/init.cc:239-262): the first output's temperature, read with that μ,
    is 1000 K (its k and m_p: to float32's 1e-7; ours, CODATA 2018: 1000.0008 K)."""
    path = g4_path(shared_data, G4[0])
    snap = snapshot.open(path, ionisation="neutral")
    assert "neutral" in snap.temperature_source(0)
    u = snap.read(0, "InternalEnergy", physical=True)
    mu = 4 / (1 + 3 * G4_XH)
    t_g4 = (5 / 3 - 1) * mu * G4_PROTONMASS * u * 1e10 / G4_BOLTZMANN
    assert np.allclose(t_g4, INIT_GAS_TEMP, rtol=2e-7, atol=0)
    assert np.allclose(snap.read(0, "Temperature"), INIT_GAS_TEMP, rtol=1e-6, atol=0)
    assert main(["inspect", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["code"] == "gadget" and out["fields"]["0"]["Temperature"] == "derived"


@pytest.mark.parametrize("name", G4)
def test_gadget4_smoothing_length_is_the_support_radius(shared_data, name):
    """GADGET-4's SmoothingLength is the cubic spline's support radius: (4π/3) h³ ρ / m is
    DesNumNgb 64 ± MaxNumNgbDeviation 1, and our SPH sum with the stored h and our kernel gives
    its stored density: to float32 rounding at the first output, where every particle's density
    was just computed; later to 2e-5, the densities of particles not active at the output time
    being GADGET-4's prediction (drifted with dρ/dt), not a new sum."""
    snap = snapshot.open(g4_path(shared_data, name))
    x, m = snap.read(0, "Coordinates"), snap.read(0, "Masses")
    h, rho = snap.read(0, "SmoothingLength").astype(np.float64), snap.read(0, "Density").astype(np.float64)
    n_ngb = 4 * np.pi / 3 * h ** 3 * rho / m
    assert n_ngb.min() >= 63 - 1e-4 and n_ngb.max() <= 65 + 1e-4
    ours = derived.density(x, m, h, box=BOX)
    assert np.abs(ours / rho - 1).max() < (1e-6 if name == G4[0] else 2e-5)


@pytest.mark.parametrize("scene", ["e5", "massiveblack"])
@pytest.mark.parametrize("name", G4)
def test_gadget4_renders(shared_data, tmp_path, name, scene):
    """Both README scenes render; the frame's gas mass map holds all the gas (the box is
    periodic: every kernel lands)."""
    path = g4_path(shared_data, name)
    out = tmp_path / "g4.png"
    assert main(["render", str(path), "--scene", scene, "--shape", "48x48", "--quiet", "--out", str(out)]) == 0
    _, maps, _ = render_mod._maps(path, scene_mod.load(scene), (48, 48), None, "default", 1, lambda message: None)
    assert maps[0][0].sum() == pytest.approx(32768 * snapshot.open(path).header["MassTable"][0], rel=1e-9)


@pytest.mark.slow
def test_gadget4_workflow_labels_by_cosmic_time(shared_data, tmp_path):
    """The four outputs through the workflow (e5), labelled by the cosmic time of the file's own
    cosmology: t = 0.466, 0.835, 2.786, 13.467 Gyr (flat ΛCDM, Ω_m 0.3, h 0.7), never Header/Time (a)."""
    paths = [str(g4_path(shared_data, n)) for n in G4]
    config = {"output": "out", "snapshots": paths, "scene": "e5", "resolution": {"width": 48}, "threads": 1,
              "timemachine": {"video_width": 48, "video_height": 48, "fps": 4, "encoders": 1, "label": "time"}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
    proc = snakemake(tmp_path, tmp_path / "config.yaml", timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert job_stats(proc.stdout)["raster"] == 4
    tm = json.loads((tmp_path / "out" / "timemachine" / "tm.json").read_text())
    times = [snapshot.open(p).time for p in paths]
    assert tm["capture-times"] == [f"t = {t:.3f} Gyr" for t in times] == ["t = 0.466 Gyr", "t = 0.835 Gyr", "t = 2.786 Gyr",
                                                                         "t = 13.467 Gyr"]


# the data README's statements about each output, as it writes them (digits = precision)
README = {
    "gadget4_lcdm_gas_000.hdf5": {"a": "0.090909", "z": "10", "t": "0.4659"},
    "gadget4_lcdm_gas_013.hdf5": {"a": "0.134225", "z": "6.4502", "t": "0.8353", "T": ("391", "468", "12962"),
                                  "overdensity": "3.5"},
    "gadget4_lcdm_gas_040.hdf5": {"a": "0.301511", "z": "2.3166", "t": "2.7857", "T": ("49.9", "110.6", "1.67e7"),
                                  "T_ionised": "53.3", "overdensity": "89"},
    "gadget4_lcdm_gas_080.hdf5": {"a": "1", "z": "0", "t": "13.467", "T": ("2.3", "9.5e4", "6.3e7"),
                                  "T_ionised": "4.59e4", "overdensity": "27"},
}


@pytest.mark.parametrize("name", G4)
def test_gadget4_outputs_hold_what_the_readme_says(shared_data, name):
    from test_snapshot_swift2026 import as_stated
    said = README[name]
    path = shared_data / name
    if name.endswith("_013.hdf5") and not path.exists():
        pytest.skip(f"{path} is absent: the README's row is about that copy, output 13 of a first run "
                    "of the set-up (the run's own output 13 differs in the digits stated)")
    path = g4_path(shared_data, name)
    snap = snapshot.open(path, ionisation="neutral")
    assert as_stated(snap.scale_factor, said["a"]) and as_stated(snap.redshift, said["z"])
    assert as_stated(snap.time, said["t"])
    if "T" in said:
        t = snap.read(0, "Temperature")
        assert all(as_stated(v, s) for v, s in zip((t.min(), np.median(t), t.max()), said["T"]))
        if "T_ionised" in said:
            assert as_stated(np.median(snapshot.open(path).read(0, "Temperature")), said["T_ionised"])
        rho = snap.read(0, "Density")
        assert as_stated((rho / rho.mean()).max(), said["overdensity"])
