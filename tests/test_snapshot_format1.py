"""GADGET format 1 names no blocks (docs/formats.md, "GADGET format 1 and 2"): GADGET-2's order
for the positional blocks, the optional ones named only when their size and values fit, the
user's own order taken as given; N-body files of POS VEL ID only."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline import snapshot
from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.snapshot import derived, gadget

RNG = np.random.default_rng(11)
N = 300


def gas(extra: dict) -> dict:
    return {"Coordinates": RNG.random((N, 3)) * 10, "Velocities": RNG.normal(size=(N, 3)),
            "ParticleIDs": np.arange(N), "Masses": np.ones(N), "InternalEnergy": np.full(N, 100.0),
            "Density": np.ones(N), "SmoothingLength": np.ones(N), **extra}


def opened(path, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        snap = snapshot.open(path, **kw)
        fields = snap.describe()
    return snap, fields, [str(w.message) for w in caught]


def test_optional_block_named_only_when_its_values_fit(tmp_path):
    """A cooling run's 4th gas block with values to 1.6e6 is no ElectronAbundance: left unnamed,
    with a warning naming the record and the value; Temperature then says it uses a stated μ."""
    bad = RNG.uniform(0, 1.6e6, N)
    path = snapshot.write(tmp_path / "cool", {0: gas({"ElectronAbundance": bad})}, {"BoxSize": 10.0, "Time": 1.0},
                          format="gadget1")[0]
    snap, fields, said = opened(path)
    assert "ElectronAbundance" not in fields[0]
    assert any("not named NE (ElectronAbundance)" in w and f"{bad[0]:g}" in w and "--format1-blocks" in w
               for w in said), said
    assert snap.unidentified() == [(path, "#8", N * 4)]
    assert "no ionisation state" in snap.temperature_source(0)
    assert np.allclose(snap.read(0, "Temperature"), derived.temperature(np.full(N, 100.0)), rtol=1e-6)
    # named by the user, the block is read as what the user says it is
    snap = snapshot.open(path, format1_blocks="POS VEL ID MASS U RHO HSML SFR".split())
    assert np.array_equal(snap.read(0, "StarFormationRate"), bad.astype(np.float32))


def test_optional_blocks_that_fit_are_named(tmp_path):
    ne, nh = RNG.uniform(0, 1.16, N), RNG.uniform(0, 1, N)
    path = snapshot.write(tmp_path / "ok", {0: gas({"ElectronAbundance": ne, "NeutralHydrogenAbundance": nh})},
                          {"BoxSize": 10.0, "Time": 1.0}, format="gadget1")[0]
    snap, fields, said = opened(path)
    assert not said and {"ElectronAbundance", "NeutralHydrogenAbundance"} <= set(fields[0])
    assert "ElectronAbundance" in snap.temperature_source(0)
    assert np.allclose(snap.read(0, "Temperature"), derived.temperature(np.full(N, 100.0), ne.astype(np.float32)))


def test_optional_block_of_another_size_stays_unnamed(tmp_path):
    """GADGET-2 with OUTPUTPOTENTIAL writes POT (every type) after HSML: not the size of NE."""
    dm = {"Coordinates": RNG.random((50, 3)) * 10, "Velocities": RNG.normal(size=(50, 3)),
          "ParticleIDs": np.arange(N, N + 50), "Masses": np.ones(50)}
    parts = {0: gas({"Potential": -RNG.random(N)}), 1: dict(dm, Potential=-RNG.random(50))}
    path = snapshot.write(tmp_path / "pot", parts, {"BoxSize": 10.0, "Time": 1.0}, format="gadget1",
                          format1_blocks="POS VEL ID MASS U RHO HSML POT".split())[0]
    snap, fields, said = opened(path)
    assert "Potential" not in fields[0] and "ElectronAbundance" not in fields[0]
    assert any("not the size of NE" in w for w in said), said
    named = snapshot.open(path, format1_blocks="POS VEL ID MASS U RHO HSML POT".split())
    assert named.read(1, "Potential").shape == (50,)


def test_positional_block_of_the_wrong_size_is_an_error(tmp_path):
    """Positional blocks are never guessed: a record that is not the size the order says is an
    InputError naming file, block and byte (the user's order here swaps MASS and U)."""
    dm = {"Coordinates": RNG.random((50, 3)) * 10, "Velocities": RNG.normal(size=(50, 3)),
          "ParticleIDs": np.arange(N, N + 50), "Masses": np.ones(50)}
    path = snapshot.write(tmp_path / "g", {0: gas({}), 1: dm}, {"BoxSize": 10.0, "Time": 1.0}, format="gadget1")[0]
    with pytest.raises(InputError, match=r"g: block U at byte \d+: block size 1400 bytes does not match"):
        snapshot.open(path, format1_blocks="POS VEL ID U MASS RHO HSML".split()).read(0, "Density")


@pytest.mark.parametrize("fmt", ["gadget1", "gadget2"])
def test_nbody_file_of_pos_vel_id_opens(tmp_path, fmt, capsys):
    """Dark matter only, mass table 0, no MASS block: opens (a warning says the masses are
    unknown), points layers can draw it, h comes from the neighbour count of equal masses."""
    n = 400
    parts = {1: {"Coordinates": RNG.random((n, 3)) * 10, "Velocities": RNG.normal(size=(n, 3)),
                 "ParticleIDs": np.arange(n)}}
    header = {"BoxSize": 10.0, "Time": 0.5, "Redshift": 1.0, "MassTable": [0.0] * 6,
              "NumPart_Total": [0, n, 0, 0, 0, 0], "NumFilesPerSnapshot": 1}
    gadget.write_file(tmp_path / "nbody", parts, header, fmt)
    snap, fields, said = opened(tmp_path / "nbody")
    assert set(fields[1]) == {"Coordinates", "Velocities", "ParticleIDs", "SmoothingLength"}
    assert any("N-body file of POS VEL ID" in w for w in said)
    h = snap.read(1, "SmoothingLength")
    assert np.allclose(h, derived.smoothing_length(snap.read(1, "Coordinates"), np.ones(n), 10.0, derived.N_NGB))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["inspect", str(tmp_path / "nbody")]) == 0
    assert "PartType1  400 particles" in capsys.readouterr().out


def test_file_cut_after_id_with_gas_is_still_refused(tmp_path):
    """The N-body rule does not hide truncation where gas makes U (and MASS) necessary."""
    n = 100
    parts = {0: {"Coordinates": RNG.random((n, 3)), "Velocities": RNG.normal(size=(n, 3)), "ParticleIDs": np.arange(n)}}
    header = {"BoxSize": 1.0, "Time": 1.0, "MassTable": [0.0] * 6, "NumPart_Total": [n, 0, 0, 0, 0, 0],
              "NumFilesPerSnapshot": 1}
    with pytest.raises(InputError, match="needs MASS"):
        gadget.write_file(tmp_path / "cut", parts, header, "gadget1")
