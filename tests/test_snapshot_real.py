"""The real GADGET files of ../shared/data (README there): byte orders, header quirks, formats."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import pipeline.snapshot as snapshot
from pipeline import kernel
from pipeline.cli import main
from pipeline.snapshot import derived

BOX = 50000.0   # lcdm_gas: the run's box (kpc/h), from its parameter file


@pytest.fixture(scope="module")
def lcdm(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return (snapshot.open(shared_data / "lcdm_gas_littleendian.dat"),
                snapshot.open(shared_data / "lcdm_gas_bigendian.dat"))


def test_lcdm_byte_orders_give_identical_arrays(lcdm):
    le, be = lcdm
    assert (le.header["byteorder"], be.header["byteorder"]) == ("<", ">")
    assert le.header["format"] == be.header["format"] == "gadget1"
    for key in ("NumPart_Total", "MassTable", "Time", "Redshift", "BoxSize"):
        assert le.header[key] == be.header[key]
    for t in (0, 1):
        assert le.fields(t) == be.fields(t)
        for name in ("Coordinates", "Velocities", "ParticleIDs", "Masses") + (("InternalEnergy",) if t == 0 else ()):
            a, b = le.read(t, name), be.read(t, name)
            assert a.dtype == b.dtype and a.dtype.byteorder in "=|" and np.array_equal(a, b), (t, name)


def test_lcdm_header_quirks(shared_data, lcdm):
    le, _ = lcdm
    h = le.header
    assert h["NumPart_Total"][:2] == [32768, 32768] and h["NumFilesPerSnapshot"] == 1   # num_files 0 -> 1
    assert h["Time"] == pytest.approx(1 / 11) and h["Redshift"] == pytest.approx(10)
    assert h["BoxSize"] == BOX and h["BoxSize_source"] == "inferred"           # header BoxSize 0
    with pytest.warns(UserWarning, match="BoxSize is 0"):
        snapshot.open(shared_data / "lcdm_gas_littleendian.dat")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        given = snapshot.open(shared_data / "lcdm_gas_littleendian.dat", box=BOX)
    assert given.header["BoxSize"] == BOX and given.header["BoxSize_source"] == "argument"
    # no MASS block: masses from the mass table; IDs 1..65536 once each; ICs stop after U
    assert "Masses" not in le.describe()[0] or le.describe()[0]["Masses"].startswith("mass table")
    assert np.all(le.read(1, "Masses") == h["MassTable"][1]) and h["MassTable"][0] > 0
    ids = np.concatenate([le.read(0, "ParticleIDs"), le.read(1, "ParticleIDs")])
    assert np.array_equal(np.sort(ids), np.arange(1, 65537))
    for t in (0, 1):
        x = le.read(t, "Coordinates")
        assert x.shape == (32768, 3) and x.min() >= 0 and x.max() < BOX
    assert le.fields(0)[:4] == ["Coordinates", "Velocities", "ParticleIDs", "InternalEnergy"]


def test_lcdm_smoothing_lengths_by_gadget_definition(lcdm):
    le, _ = lcdm
    h = le.read(0, "SmoothingLength")
    x, m = le.read(0, "Coordinates").astype(np.float64), le.read(0, "Masses")
    pick = np.arange(0, len(x), 1111)
    d = x[pick, None, :] - x[None, :, :]
    d -= BOX * np.round(d / BOX)                                 # periodic minimum image
    r = np.sqrt((d ** 2).sum(-1))
    rho = (m[None, :] * kernel.w(r / h[pick, None])).sum(1) / h[pick] ** 3
    assert np.allclose(4 * np.pi / 3 * h[pick] ** 3 * rho, derived.N_NGB * m[pick], rtol=1e-9)
    volume = np.sum(m / le.read(0, "Density"))                 # SPH volumes m/rho tile the box
    assert volume == pytest.approx(BOX ** 3, rel=0.03)


def test_gassphere_counts_from_npart_and_mass_block(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        snap = snapshot.open(shared_data / "gassphere_littleendian.dat")
    assert snap.header["NumPart_Total"][0] == 1472 == snap.counts[0]              # npartTotal 0
    assert snap.header["MassTable"][0] == 0 and snap.describe()[0]["Masses"] == "float32"
    assert snap.read(0, "Masses").sum() == pytest.approx(1.0, rel=1e-4)          # the unit-mass sphere
    assert snap.header["BoxSize"] == 0                                            # centred: not periodic
    assert 0.99 < np.linalg.norm(snap.read(0, "Coordinates"), axis=1).max() <= 1.0  # the unit sphere


def test_format2_file_density_consistent_with_its_smoothing_lengths(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        snap = snapshot.open(shared_data / "gadget2_format2_gas.dat")
    assert snap.header["format"] == "gadget2"
    assert snap.fields(0)[:6] == ["Coordinates", "Velocities", "ParticleIDs", "InternalEnergy",
                                  "Density", "SmoothingLength"]
    x, m = snap.read(0, "Coordinates"), snap.read(0, "Masses")
    h, rho = snap.read(0, "SmoothingLength"), snap.read(0, "Density")
    ours = derived.density(x, m, h)
    assert np.mean(np.isclose(ours, rho, rtol=1e-3)) > 0.9     # GADGET's own SPH sum, same kernel
    n_file = 4 * np.pi / 3 * h ** 3 * rho / m                  # GADGET keeps N within a tolerance
    mine = derived.smoothing_length(x, m, None, n_ngb=float(np.median(n_file)))
    assert np.mean(np.isclose(mine, h, rtol=0.01)) > 0.9


def test_inspect_prints_header_and_blocks(shared_data, capsys):
    assert main(["inspect", str(shared_data / "lcdm_gas_bigendian.dat"), "--box", "50000"]) == 0
    out = capsys.readouterr().out
    assert "gadget1 big-endian" in out and "BoxSize     50000 (argument)" in out
    assert "PartType1  32768 particles" in out and "mass table 27.528" in out
    assert "Temperature" in out and "float32[3]" in out


def test_inspect_json(shared_data, capsys):
    import json
    assert main(["inspect", str(shared_data / "gadget2_format2_gas.dat"), "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["header"]["format"] == "gadget2" and out["header"]["NumPart_Total"][0] == 9030
    assert out["fields"]["0"]["SmoothingLength"] == "float32" and "BoxSize is 0" in captured.err
