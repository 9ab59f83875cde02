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


def _nbody(path, n, mass):
    rng = np.random.default_rng(4)
    parts = {1: {"Coordinates": rng.random((n, 3)) * 10, "Velocities": rng.normal(size=(n, 3)),
                 "ParticleIDs": np.arange(n)}}
    header = {"BoxSize": 10.0, "Time": 0.5, "Redshift": 1.0, "MassTable": [0.0, mass, 0, 0, 0, 0],
              "NumPart_Total": [0, n, 0, 0, 0, 0], "NumFilesPerSnapshot": 1}
    gadget.write_file(path, parts, header, "gadget1")
    return path


def test_nbody_files_render(tmp_path, capsys):
    """POS VEL ID only, through render: dark matter as points whatever its mass table; as an SPH
    map where the mass table gives the mass (the frame holds n × m); without masses an SPH
    layer is one line naming the missing field, not a guess."""
    from pipeline import render as render_mod, scene as scene_mod
    from pipeline.formats import image as images
    points = tmp_path / "points.yaml"
    points.write_text("name: p\nlayers:\n  - {name: dm, kind: points, species: dm, color: white}\n")
    sph = tmp_path / "sph.yaml"
    sph.write_text("name: s\nlayers:\n  - {name: dm, kind: sph, species: {type: 1}, field: density}\n")
    massless, table = _nbody(tmp_path / "massless", 2000, 0.0), _nbody(tmp_path / "table", 2000, 0.25)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for path in (massless, table):
            out = tmp_path / f"{path.name}.png"
            assert main(["render", str(path), "--scene", str(points), "--shape", "64x64", "--quiet",
                         "--out", str(out)]) == 0
            img = images.read_image(out).astype(int)       # 2000 white points over 4096 pixels
            assert (img.max(axis=2) > 0).mean() > 0.3 and (img[..., 0] == img[..., 2]).all()
        assert main(["render", str(table), "--scene", str(sph), "--shape", "64x64", "--quiet",
                     "--out", str(tmp_path / "sph.png")]) == 0
        _, maps, _ = render_mod._maps(table, scene_mod.load(str(sph)), (64, 64), None, "default", 1,
                                      lambda message: None)
        assert maps[1][0].sum() == pytest.approx(2000 * 0.25, rel=1e-9)
        capsys.readouterr()
        assert main(["render", str(massless), "--scene", str(sph), "--shape", "64x64", "--quiet",
                     "--out", str(tmp_path / "no.png")]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error")]
    assert len(err) == 1 and "massless" in err[0] and "no field 'Masses' for particle type 1" in err[0]
    assert not (tmp_path / "no.png").exists()


def test_file_cut_after_id_with_gas_is_still_refused(tmp_path):
    """The N-body rule does not hide truncation where gas makes U (and MASS) necessary."""
    n = 100
    parts = {0: {"Coordinates": RNG.random((n, 3)), "Velocities": RNG.normal(size=(n, 3)), "ParticleIDs": np.arange(n)}}
    header = {"BoxSize": 1.0, "Time": 1.0, "MassTable": [0.0] * 6, "NumPart_Total": [n, 0, 0, 0, 0, 0],
              "NumFilesPerSnapshot": 1}
    with pytest.raises(InputError, match="needs MASS"):
        gadget.write_file(tmp_path / "cut", parts, header, "gadget1")


# -- the user names the blocks in render, huge, remap and the workflow's config (issue 21.4) -------
G3_ORDER = ["POS", "VEL", "ID", "MASS", "U", "RHO", "NE", "NH", "HSML", "SFR"]   # GADGET-3 with cooling


def _g3_pair(tmp_path):
    """The same gas written in GADGET-2's order and in a GADGET-3 cooling run's, where NE and NH
    come before HSML: read by position in the default order, NE would be taken as h."""
    rng = np.random.default_rng(5)
    n = 2000
    parts = {0: {"Coordinates": rng.random((n, 3)) * 10, "Velocities": rng.normal(size=(n, 3)),
                 "ParticleIDs": np.arange(n), "Masses": np.ones(n), "InternalEnergy": np.full(n, 100.0),
                 "Density": np.ones(n), "SmoothingLength": rng.uniform(0.8, 1.6, n),
                 "ElectronAbundance": rng.uniform(0.0, 0.05, n), "NeutralHydrogenAbundance": rng.uniform(0, 1, n),
                 "StarFormationRate": np.zeros(n)}}
    head = {"BoxSize": 10.0, "Time": 1.0}
    plain = snapshot.write(tmp_path / "g2", parts, head, format="gadget1")[0]
    g3 = snapshot.write(tmp_path / "g3", parts, head, format="gadget1", format1_blocks=G3_ORDER)[0]
    later = snapshot.write(tmp_path / "g3_later", parts, dict(head, Time=2.0), format="gadget1",
                           format1_blocks=G3_ORDER)[0]
    return plain, g3, later


def test_render_names_format1_blocks(tmp_path, capsys):
    plain, g3, _ = _g3_pair(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert not np.array_equal(snapshot.open(g3).read(0, "SmoothingLength"),
                                  snapshot.open(plain).read(0, "SmoothingLength"))   # NE taken as h
    out = {}
    for name, path, extra in (("plain", plain, []), ("g3", g3, ["--format1-blocks", ",".join(G3_ORDER)]),
                              ("wrong", g3, [])):
        out[name] = tmp_path / f"{name}.png"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert main(["render", str(path), "--scene", "e5", "--shape", "48x48", "--quiet",
                         "--out", str(out[name]), *extra]) == 0
    from pipeline.formats.image import read_image
    assert np.array_equal(read_image(out["g3"]), read_image(out["plain"]))
    assert not np.array_equal(read_image(out["wrong"]), read_image(out["plain"]))
    assert main(["render", str(g3), "--scene", "e5", "--shape", "48x48", "--quiet", "--out",
                 str(tmp_path / "x.png"), "--format1-blocks", "POS,VEL,IDS"]) != 0
    assert "--format1-blocks: unknown block 'IDS'" in capsys.readouterr().err


def test_remap_and_interpolate_name_format1_blocks(tmp_path):
    plain, g3, later = _g3_pair(tmp_path)
    order = ",".join(G3_ORDER)
    for name, path, extra in (("plain", plain, []), ("g3", g3, ["--format1-blocks", order])):
        assert main(["remap", str(path), "--scene", "e5", "--matrix", "1,0,0;0,1,0;0,0,1", "--threads", "1",
                     "--out", str(tmp_path / f"{name}.particles"), *extra]) == 0
    files = sorted(p.name for p in (tmp_path / "plain.particles" / "PartType0").glob("*.npy"))
    assert "SmoothingLength.npy" in files
    for name in files:
        assert np.array_equal(np.load(tmp_path / "plain.particles" / "PartType0" / name),
                              np.load(tmp_path / "g3.particles" / "PartType0" / name)), name
    assert main(["interpolate", str(g3), str(later), "--fraction", "0.5", "--spacing", "a", "--scene", "e5",
                 "--format1-blocks", order, "--out", str(tmp_path / "mid.hdf5")]) == 0
    assert np.allclose(snapshot.open(tmp_path / "mid.hdf5").read(0, "SmoothingLength"),
                       snapshot.open(plain).read(0, "SmoothingLength"))


@pytest.mark.mpi
def test_huge_names_format1_blocks(tmp_path):
    import shutil
    import subprocess
    import sys
    from pathlib import Path
    venv = Path(sys.executable).parent / "mpiexec"
    mpiexec = str(venv) if venv.exists() else shutil.which("mpiexec")
    if mpiexec is None:
        pytest.skip("mpiexec is not installed (pip install mpich into the venv)")
    plain, g3, _ = _g3_pair(tmp_path)
    for name, path, extra in (("plain", plain, []), ("g3", g3, ["--format1-blocks", ",".join(G3_ORDER)])):
        res = subprocess.run([mpiexec, "-n", "1", sys.executable, "-m", "pipeline", "huge", str(path), "--scene", "e5",
                              "--shape", "48x48", "--frame-out", str(tmp_path / f"{name}.png"),
                              "--out", str(tmp_path / f"{name}.dzi"), *extra],
                             capture_output=True, text=True, timeout=240)
        assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "plain.png").read_bytes() == (tmp_path / "g3.png").read_bytes()


def test_workflow_config_names_format1_blocks(tmp_path):
    """config format1_blocks: the plan opens the files with it and every job that opens a
    snapshot is told (--format1-blocks); a block it does not know is one line naming the key."""
    import yaml
    from test_workflow_util import snakemake
    _, g3, _ = _g3_pair(tmp_path)
    config = {"output": "out", "snapshots": [str(g3)], "scene": "e5", "resolution": {"width": 48},
              "format1_blocks": G3_ORDER}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = snakemake(tmp_path, path, "-n", "-p")
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert f"pipeline remap {g3}" in proc.stdout and f"--format1-blocks {','.join(G3_ORDER)}" in proc.stdout
    config["format1_blocks"] = ["POS", "VEL", "IDS"]
    path.write_text(yaml.safe_dump(config))
    proc = snakemake(tmp_path, path, "-n")
    assert proc.returncode != 0
    assert "error: config: format1_blocks: unknown block 'IDS'" in proc.stdout and "Traceback" not in proc.stdout
