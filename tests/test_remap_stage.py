"""The remap stage: `pipeline remap SNAPSHOT ... --out {snap}.particles` (docs/stages.md)."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from pipeline import snapshot
from pipeline.cli import main
from pipeline.remap import Remap, matrix_for_shape

BOX = 50.0
MATRIX = "3,1,0;2,1,0;0,2,1"
NEEDS = "0:Coordinates,SmoothingLength,Masses;4:Coordinates"


def write_snapshot(path, box=BOX, n=2000, bad_index=None, fmt="gadget2", nfiles=1):
    rng = np.random.default_rng(4)
    gas = {"Coordinates": (rng.random((n, 3)) * box).astype(np.float32),
           "Masses": rng.uniform(0.5, 1.5, n).astype(np.float32),
           "InternalEnergy": rng.uniform(10, 1000, n).astype(np.float32),
           "SmoothingLength": rng.uniform(0.1, 2.0, n).astype(np.float32)}
    if bad_index is not None:
        gas["Coordinates"][bad_index, 1] = np.nan
    particles = {0: gas,
                 1: {"Coordinates": (rng.random((n, 3)) * box).astype(np.float32),
                     "Masses": np.ones(n, np.float32)},
                 4: {"Coordinates": (rng.random((30, 3)) * box).astype(np.float32),
                     "Masses": np.ones(30, np.float32)}}
    header = {"BoxSize": box, "Time": 0.25, "Redshift": 3.0, "Omega0": 0.3, "OmegaLambda": 0.7,
              "HubbleParam": 0.7}
    return snapshot.write(path, particles, header, format=fmt, nfiles=nfiles)[0], particles


@pytest.mark.parametrize("fmt", ["gadget2", "hdf5"])
def test_stage_writes_only_what_is_needed(tmp_path, fmt):
    snap, particles = write_snapshot(tmp_path / "snap_003", fmt=fmt)
    out = tmp_path / "snap_003.particles"
    assert main(["remap", str(snap), "--needs", NEEDS, "--matrix", MATRIX, "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    r = Remap([[3, 1, 0], [2, 1, 0], [0, 2, 1]], BOX)
    assert meta["box"] == BOX and meta["matrix"] == r.matrix.tolist()
    assert meta["sides"] == pytest.approx(r.sides) and meta["extent"] == pytest.approx(r.extent)
    assert meta["redshift"] == 3.0 and meta["a"] == 0.25 and meta["snapshot"] == str(snap)
    assert meta["header"]["BoxSize"] == BOX
    assert meta["counts"] == {"0": 2000, "4": 30}
    # Only the needed types and fields; nothing half-written beside the output.
    assert sorted(p.name for p in out.iterdir()) == [".complete.json", "PartType0", "PartType4", "meta.json"]  # + its completion marker
    assert sorted(p.name for p in (out / "PartType0").iterdir()) == \
        ["Coordinates.npy", "Masses.npy", "SmoothingLength.npy"]
    assert [p.name for p in (out / "PartType4").iterdir()] == ["Coordinates.npy"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([snap.name, out.name])
    coords = np.load(out / "PartType0" / "Coordinates.npy")
    assert coords.dtype == np.float64 and coords.shape == (2000, 3)
    assert np.array_equal(coords, r.apply(particles[0]["Coordinates"]))
    assert np.all((coords >= 0) & (coords < np.array(r.sides)))
    for name in ("Masses", "SmoothingLength"):
        assert np.array_equal(np.load(out / "PartType0" / f"{name}.npy"), particles[0][name])


def test_stage_with_a_scene_and_a_shape(tmp_path, root):
    snap, _ = write_snapshot(tmp_path / "snap_000")
    out = tmp_path / "snap_000.particles"
    scene = root / "config" / "scenes" / "e5.yaml"
    assert main(["remap", str(snap), "--scene", str(scene), "--shape-aspect", "16:9",
                 "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["matrix"] == matrix_for_shape("16:9").tolist()
    assert meta["sides"][0] / meta["sides"][1] == pytest.approx(16 / 9, rel=0.01)
    assert meta["counts"] == {"0": 2000}


def test_stage_refuses_bad_input_and_keeps_the_old_output(tmp_path, capsys):
    snap, _ = write_snapshot(tmp_path / "snap_001", bad_index=123)
    out = tmp_path / "snap_001.particles"
    out.mkdir()
    (out / "old").write_text("previous run")
    cases = [
        (["--matrix", "3,1,0;2,1,0;0,2,2"], "determinant"),
        (["--matrix", "3,1,0;2,1.5,0;0,2,1"], r"--matrix\[1\]\[1\]: matrix entries must be integers"),
        # the reader checks Coordinates as it reads them (docs/formats.md, "Validation")
        (["--matrix", MATRIX], r"snap_001: block POS\[123\]: Coordinates of PartType0 must be finite"),
    ]
    for extra, message in cases:
        code = main(["remap", str(snap), "--needs", NEEDS, *extra, "--out", str(out)])
        assert code == 2
        assert re.search(message, capsys.readouterr().err)
        assert [p.name for p in out.iterdir()] == ["old"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([snap.name, out.name])
    good, _ = write_snapshot(tmp_path / "snap_002")
    code = main(["remap", str(good), "--needs", "0:Coordinates,Metallicity", "--matrix", MATRIX,
                 "--out", str(out)])
    assert code == 2 and "PartType0" in capsys.readouterr().err


def test_stage_box_zero_needs_box(tmp_path, shared_data, capsys):
    ics = shared_data / "lcdm_gas_littleendian.dat"   # header BoxSize 0; the run's box is 50000
    out = tmp_path / "ics.particles"
    with pytest.warns(UserWarning):
        code = main(["remap", str(ics), "--needs", "0:Coordinates;1:Coordinates", "--matrix", MATRIX,
                     "--out", str(out)])
    assert code == 2 and "--box" in capsys.readouterr().err and not out.exists()
    assert main(["remap", str(ics), "--needs", "0:Coordinates;1:Coordinates", "--matrix", MATRIX,
                 "--box", "50000", "--out", str(out)]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["box"] == 50000.0 and meta["counts"] == {"0": 32768, "1": 32768}
    r = Remap([[3, 1, 0], [2, 1, 0], [0, 2, 1]], 50000.0)
    for t in ("0", "1"):
        x = np.load(out / f"PartType{t}" / "Coordinates.npy")
        assert np.all((x >= 0) & (x < np.array(r.sides)))
        raw = snapshot.open(ics, box=50000.0).read(int(t), "Coordinates")
        d = np.abs(r.inverse(x) - raw.astype(np.float64)) % 50000.0
        assert np.minimum(d, 50000.0 - d).max() < 1e-6


def test_stage_streams_a_multi_file_snapshot(tmp_path, capsys):
    snap, particles = write_snapshot(tmp_path / "snap_004", nfiles=3)
    out = tmp_path / "snap_004.particles"
    assert main(["remap", str(tmp_path / "snap_004"), "--needs", "0:Coordinates,Masses;1:Coordinates",
                 "--matrix", "5,6,2;3,-7,3;2,7,0", "--out", str(out)]) == 0
    r = Remap([[5, 6, 2], [3, -7, 3], [2, 7, 0]], BOX)
    for t in (0, 1):
        got = np.load(out / f"PartType{t}" / "Coordinates.npy")
        assert np.array_equal(got, r.apply(particles[t]["Coordinates"]))
    assert np.array_equal(np.load(out / "PartType0" / "Masses.npy"), particles[0]["Masses"])
    # A bad position in the third file (particles 1333..1999) is named by its file and its index.
    write_snapshot(tmp_path / "snap_005", nfiles=3, bad_index=1500)
    bad = tmp_path / "snap_005.particles"
    assert main(["remap", str(tmp_path / "snap_005"), "--needs", "0:Coordinates", "--matrix", MATRIX,
                 "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert re.search(r"snap_005\.2: block POS\[167\]: Coordinates of PartType0 must be finite", err), err
    assert not bad.exists()


def test_demo_snapshot_cut_just_after_mass_fails_the_frame_job(tmp_path, root, capsys):
    """Issue 16's workflow case: ``truncate -s`` of a demo snapshot right after its MASS block
    (a record boundary) used to rerun with rc 0 and a different frame. The remap job's command
    now refuses it, naming the file, and leaves no output that looks done."""
    from pipeline.snapshot.gadget import GadgetFile

    scene = str(root / "config" / "scenes" / "demo.yaml")
    assert main(["synth", "--out", str(tmp_path / "snaps"), "--scene", scene, "--n", "8",
                 "--snapshots", "1"]) == 0
    capsys.readouterr()
    snap = sorted((tmp_path / "snaps").glob("snap_*"))[0]
    mass = GadgetFile(snap).index()["MASS"]
    cut = mass.offset + mass.length + 4
    assert cut < snap.stat().st_size, "the demo snapshot has blocks after MASS"
    snap.write_bytes(snap.read_bytes()[:cut])
    out = tmp_path / "snap_000.particles"
    code = main(["remap", str(snap), "--scene", scene, "--shape-aspect", "16:9",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(snap) in err and "truncated" in err, err
    assert not out.exists()
