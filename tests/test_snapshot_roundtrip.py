"""Write snapshots in every format / byte order / precision / ID width / file count; read them back."""
from __future__ import annotations

import json
import pickle

import h5py
import numpy as np
import pytest

import pipeline.snapshot as snapshot
from pipeline.errors import InputError
from pipeline.snapshot.gadget import GadgetFile

BOX = 1000.0
HEADER = {"BoxSize": BOX, "Time": 0.5, "Omega0": 0.3, "OmegaLambda": 0.7, "HubbleParam": 0.7,
          "MassTable": [0.0, 3.0, 0.0, 0.0, 0.0, 0.0]}


def particles(seed=1, ngas=120, ndm=64, nstar=9, nbh=2):
    rng = np.random.default_rng(seed)
    ids = iter(range(1, 10**6))

    def base(n):
        return {"Coordinates": rng.random((n, 3)) * BOX, "Velocities": rng.normal(0, 100, (n, 3)),
                "ParticleIDs": np.array([next(ids) for _ in range(n)], np.uint64)}
    gas = base(ngas) | {"Masses": rng.uniform(1, 2, ngas), "InternalEnergy": rng.uniform(10, 1e4, ngas),
                        "Density": rng.random(ngas), "SmoothingLength": rng.uniform(5, 50, ngas),
                        "ElectronAbundance": rng.random(ngas), "NeutralHydrogenAbundance": rng.random(ngas),
                        "StarFormationRate": rng.random(ngas), "Metallicity": rng.random(ngas) * 0.02}
    stars = base(nstar) | {"Masses": rng.uniform(0.1, 1, nstar), "StellarFormationTime": rng.random(nstar),
                           "Metallicity": rng.random(nstar) * 0.02}
    bh = base(nbh) | {"Masses": rng.uniform(0.1, 1, nbh), "BH_Mass": rng.random(nbh)}
    return {0: gas, 1: base(ndm), 4: stars, 5: bh}


def check_equal(snap, parts, double):
    for t, fields in parts.items():
        for name, want in fields.items():
            got = snap.read(t, name)
            assert got.shape == np.shape(want), (t, name)
            if name == "ParticleIDs":
                assert np.array_equal(got, want), (t, name)
            else:
                assert got.dtype == (np.float64 if double else np.float32), (t, name)
                assert np.array_equal(got, np.asarray(want).astype(got.dtype)), (t, name)


@pytest.mark.parametrize("fmt", ["gadget1", "gadget2", "hdf5"])
@pytest.mark.parametrize("byteorder", ["<", ">"])
@pytest.mark.parametrize("double,ids64", [(False, False), (True, True), (False, True)])
@pytest.mark.parametrize("nfiles", [1, 3])
def test_round_trip(tmp_path, fmt, byteorder, double, ids64, nfiles):
    parts = particles()
    layout = "gadget4" if ids64 and not double else "gadget3"
    names = snapshot.write(tmp_path / "snap_005", parts, HEADER, format=fmt, nfiles=nfiles,
                           byteorder=byteorder, double=double, ids64=ids64, hdf5_layout=layout)
    assert all(p.is_file() for p in names) and len(names) == nfiles
    snap = snapshot.open(tmp_path / "snap_005")
    h = snap.header
    assert h["format"] == fmt and h["NumFilesPerSnapshot"] == nfiles and snap.files == names
    assert h["NumPart_Total"][:6] == [120, 64, 0, 0, 9, 2]
    assert h["BoxSize"] == BOX and h["Time"] == 0.5 and h["Redshift"] == pytest.approx(1.0)
    assert h["HubbleParam"] == 0.7 and h["Omega0"] == 0.3 and h["OmegaLambda"] == 0.7
    if fmt != "hdf5":
        assert h["byteorder"] == byteorder
    else:
        assert h["hdf5_layout"] == layout
    assert json.loads(json.dumps(h)) == h                                 # plain lists and scalars
    check_equal(pickle.loads(pickle.dumps(snap)), parts, double)          # workers can get a Snapshot
    assert np.array_equal(snap.read(1, "Masses"), np.full(64, 3.0))      # from the mass table
    ids = snap.read(1, "ParticleIDs")
    assert ids.dtype == (np.uint64 if ids64 else np.uint32)
    # each file is a unit of its own: the per-file pieces concatenate to the whole
    for t in (0, 1, 4):
        pieces = [snapshot.open(names[i]).read_file(i, t, "Coordinates") for i in range(nfiles)]
        assert np.array_equal(np.concatenate(pieces), snap.read(t, "Coordinates"))


def test_file_names_and_any_member_opens_the_set(tmp_path):
    parts = particles()
    g = snapshot.write(tmp_path / "a", parts, HEADER, format="gadget2", nfiles=2)
    h = snapshot.write(tmp_path / "b.hdf5", parts, HEADER, format="hdf5", nfiles=2)
    assert [p.name for p in g] == ["a.0", "a.1"] and [p.name for p in h] == ["b.0.hdf5", "b.1.hdf5"]
    for path in (tmp_path / "a", tmp_path / "a.1", tmp_path / "b", tmp_path / "b.hdf5", tmp_path / "b.1.hdf5"):
        assert len(snapshot.open(path).files) == 2
    single = snapshot.write(tmp_path / "c", parts, HEADER, format="hdf5")
    assert single[0].name == "c.hdf5" and snapshot.open(tmp_path / "c").counts[0] == 120


def test_gadget4_layout_keeps_cosmology_under_parameters(tmp_path):
    path = snapshot.write(tmp_path / "s", particles(), HEADER, format="hdf5", hdf5_layout="gadget4")[0]
    with h5py.File(path) as f:
        assert "NumPart_Total_HighWord" not in f["Header"].attrs
        assert f["Header"].attrs["NumPart_Total"].dtype == np.uint64
        assert "HubbleParam" not in f["Header"].attrs and f["Parameters"].attrs["HubbleParam"] == 0.7
    assert snapshot.open(path).header["HubbleParam"] == 0.7


def test_gadget4_hdf5_with_more_types(tmp_path):
    """GADGET-4 NTYPES may exceed 6: the header arrays are as long as the file says."""
    path = tmp_path / "g4.hdf5"
    with h5py.File(path, "w") as f:
        h = f.create_group("Header").attrs
        h["NumPart_ThisFile"] = np.array([0, 5, 0, 0, 0, 0, 0, 3], np.uint64)
        h["NumPart_Total"] = np.array([0, 5, 0, 0, 0, 0, 0, 3], np.uint64)
        h["MassTable"] = np.array([0, 1.5, 0, 0, 0, 0, 0, 2.0])
        h["Time"], h["Redshift"], h["BoxSize"], h["NumFilesPerSnapshot"] = 1.0, 0.0, 10.0, 1
        f.create_group("Parameters").attrs["Omega0"] = 0.31
        f.create_dataset("PartType1/Coordinates", data=np.ones((5, 3), ">f4"))
        f.create_dataset("PartType7/Coordinates", data=np.zeros((3, 3), "f8"))
    snap = snapshot.open(path)
    assert snap.counts == [0, 5, 0, 0, 0, 0, 0, 3] and snap.header["Omega0"] == 0.31
    assert snap.read(1, "Coordinates").dtype == np.dtype("=f4")
    assert np.array_equal(snap.read(7, "Masses"), [2.0, 2.0, 2.0])


def test_total_counts_beyond_32_bits_in_headers(tmp_path):
    """NumPart_Total > 2^32 travels through npartTotalHighWord (GADGET) / uint64 (GADGET-4)."""
    from pipeline.snapshot import gadget, hdf5
    big = 3 * 2**32 + 17
    head = snapshot._full_header(HEADER, [0, 4, 0, 0, 0, 0], 1, False)
    head["NumPart_Total"] = [0, big, 0, 0, 0, 0]
    rec = gadget.header_record(head, [0, 4, 0, 0, 0, 0], "<")
    raw = np.frombuffer(rec, gadget._HEADER)[0]
    assert raw["npartTotal"][1] == 17 and raw["npartTotalHighWord"][1] == 3
    fields = {1: {"Coordinates": np.zeros((4, 3))}}
    for layout in ("gadget3", "gadget4"):
        hdf5.write_file(tmp_path / f"{layout}.hdf5", fields, head, layout)
        assert hdf5.HDF5File(tmp_path / f"{layout}.hdf5").header["NumPart_Total"][1] == big


def test_format1_only_blocks_asked_are_read(tmp_path):
    """Damaging the bytes inside an unread block does not matter: reads go by offset."""
    path = snapshot.write(tmp_path / "s", particles(), HEADER, format="gadget1")[0]
    entry = GadgetFile(path).index()["VEL"]
    raw = bytearray(path.read_bytes())
    raw[entry.offset:entry.offset + entry.length] = b"\xff" * entry.length
    path.write_bytes(bytes(raw))
    snap = snapshot.open(path)
    assert np.array_equal(snap.read(4, "Coordinates"), particles()[4]["Coordinates"].astype(np.float32))
    with pytest.raises(InputError, match=r"block VEL\[0\]: Velocities of PartType0 must be finite"):
        snap.read(0, "Velocities")   # the damaged block itself is refused when read, naming the particle


def test_record_longer_than_4_gib(tmp_path):
    """GADGET writes a record's length mod 2^32: the reader takes the length from the counts.
    A sparse file (no disk used) with a 4.3 GB POS block for 360e6 dark-matter particles."""
    n_dm, n_star = 360_000_000, 5
    path = tmp_path / "huge"
    from pipeline.snapshot import gadget
    head = {"NumPart_Total": [0, n_dm, 0, 0, n_star, 0], "MassTable": [0, 1.0, 0, 0, 2.0, 0],
            "Time": 1.0, "BoxSize": 100.0, "NumFilesPerSnapshot": 1}
    counts = [0, n_dm, 0, 0, n_star, 0]
    stars = np.arange(15, dtype="<f4").reshape(5, 3)
    with open(path, "wb") as f:
        body = gadget.header_record(head, counts, "<")
        f.write(np.uint32(256).tobytes() + body + np.uint32(256).tobytes())
        for comps in (3, 3):                   # POS, VEL: 12 bytes per particle > 2^32 in all
            length = 12 * (n_dm + n_star)
            marker = np.uint32(length % 2**32).tobytes()
            f.write(marker)
            f.seek(12 * n_dm, 1)                # dark matter: a hole
            f.write(stars.tobytes())
            f.write(marker)
    snap = snapshot.open(path)
    assert snap.counts[1] == n_dm
    entry = GadgetFile(path).index()["VEL"]
    assert entry.length == 12 * (n_dm + n_star) > 2**32
    assert np.array_equal(snap.read(4, "Coordinates"), stars)
    assert np.array_equal(snap.read(4, "Velocities"), stars)


def test_format1_cannot_skip_a_block_in_its_order(tmp_path):
    parts = particles()
    del parts[0]["Density"]
    with pytest.raises(InputError, match="cannot skip block RHO"):
        snapshot.write(tmp_path / "s", parts, HEADER, format="gadget1")
    order = ["POS", "VEL", "ID", "MASS", "U", "HSML", "NE", "NH", "SFR", "AGE", "Z", "BHMASS"]
    path = snapshot.write(tmp_path / "s", parts, HEADER, format="gadget1", format1_blocks=order)[0]
    snap = snapshot.open(path, format1_blocks=order)
    assert np.array_equal(snap.read(0, "SmoothingLength"), parts[0]["SmoothingLength"].astype(np.float32))
    assert np.array_equal(snap.read(5, "BH_Mass"), parts[5]["BH_Mass"].astype(np.float32))


def test_writer_refuses_bad_particles(tmp_path):
    parts = particles()
    bad = {0: dict(parts[0], Masses=parts[0]["Masses"][:-1])}
    with pytest.raises(InputError, match=r"particles\[0\]\['Masses'\]"):
        snapshot.write(tmp_path / "s", bad, HEADER)
    with pytest.raises(InputError, match="Masses are needed"):
        snapshot.write(tmp_path / "s", {4: {"Coordinates": np.zeros((2, 3))}}, HEADER)
    with pytest.raises(InputError, match="differ from the MassTable"):
        snapshot.write(tmp_path / "s", {1: dict(parts[1], Masses=np.ones(64))}, HEADER)
    with pytest.raises(InputError, match="do not fit uint32"):
        snapshot.write(tmp_path / "s", {1: dict(parts[1], ParticleIDs=np.full(64, 2**40))}, HEADER)
    with pytest.raises(InputError, match="no GADGET block"):
        snapshot.write(tmp_path / "s", {1: dict(parts[1], InternalEnergy=np.ones(64))}, HEADER)
    with pytest.raises(InputError, match="format must be"):
        snapshot.write(tmp_path / "s", parts, HEADER, format="gadget5")
    assert not list(tmp_path.iterdir())        # nothing half-written


def test_inspect_multi_file_and_unknown_blocks(tmp_path, capsys):
    from pipeline.cli import main
    names = snapshot.write(tmp_path / "s", particles(), HEADER, format="gadget2", nfiles=2)
    with open(names[1], "ab") as f:       # a block this package does not know (e.g. a code's extra)
        f.write(np.array([8], "<u4").tobytes() + b"XTRA" + np.array([24], "<u4").tobytes()
                + np.array([8, 16], "<u4").tobytes() + bytes(16) + np.array([16], "<u4").tobytes())
    raw = names[1].read_bytes()                 # as another writer would: no size stamp in the fill
    names[1].write_bytes(raw[:220] + bytes(56) + raw[276:])
    assert main(["inspect", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    assert "(+1 files)" in out and "gadget2 little-endian" in out and "NumFiles    2" in out
    assert "PartType4  9 particles" in out and "StellarFormationTime      float32" in out
    assert f"unidentified block XTRA (16 bytes) in {names[1]}" in out
    assert main(["inspect", str(tmp_path / "nothing")]) == 2
    assert "no snapshot file" in capsys.readouterr().err


def test_snapdir_and_hdf5_unit_system(tmp_path):
    """A GADGET snapdir names its snapshot; a file's UnitVelocity_in_cm_per_s sets u's unit."""
    names = snapshot.write(tmp_path / "snapdir_007" / "snapshot_007", particles(), HEADER,
                           format="hdf5", nfiles=2, hdf5_layout="gadget4")
    snap = snapshot.open(tmp_path / "snapdir_007")
    assert snap.files == names
    t_kms = snap.read(0, "Temperature")
    for name in names:
        with h5py.File(name, "r+") as f:
            f["Parameters"].attrs["UnitVelocity_in_cm_per_s"] = 1e7          # 100 km/s
    snap = snapshot.open(tmp_path / "snapdir_007")
    assert snap.header["UnitVelocity_in_cm_per_s"] == 1e7
    assert np.allclose(snap.read(0, "Temperature"), 1e4 * t_kms, rtol=1e-12)
    (tmp_path / "two").mkdir()
    for stem in ("a", "b"):
        snapshot.write(tmp_path / "two" / stem, particles(), HEADER, nfiles=2)
    with pytest.raises(InputError, match="exactly one multi-file snapshot"):
        snapshot.open(tmp_path / "two")


def test_format2_mass_block_for_every_type(tmp_path):
    """Some writers store MASS for all types although the mass table has an entry: accepted
    in format 2 (the block's size tells), and the stored masses are returned."""
    parts = particles()
    parts[1]["Masses"] = np.full(64, 3.0)
    header = dict(HEADER, MassTable=[0.0] * 6)
    path = snapshot.write(tmp_path / "s", parts, header, format="gadget2")[0]
    raw = bytearray(path.read_bytes())
    raw[16 + 4 + 24 + 8:16 + 4 + 24 + 16] = np.float64(3.0).tobytes()   # mass table entry of type 1
    path.write_bytes(bytes(raw))
    snap = snapshot.open(path)
    assert snap.header["MassTable"][1] == 3.0
    assert GadgetFile(path).index()["MASS"].types == (0, 1, 4, 5)
    assert np.array_equal(snap.read(4, "Masses"), parts[4]["Masses"].astype(np.float32))
    assert snap.read(1, "Masses").dtype == np.float32


def test_gadget_block_tags_name_fields(tmp_path):
    snap = snapshot.open(snapshot.write(tmp_path / "s", particles(), HEADER, format="gadget1")[0])
    assert np.array_equal(snap.read(0, "HSML"), snap.read(0, "SmoothingLength"))
    assert np.array_equal(snap.read_file(0, 5, "BHMASS"), snap.read(5, "BH_Mass"))
