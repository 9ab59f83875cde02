"""Broken snapshots (crafted from good ones) are refused with an InputError naming the file,
the block and the byte offset; never a silent partial read."""
from __future__ import annotations

import re

import h5py
import numpy as np
import pytest

import pipeline.snapshot as snapshot
from pipeline.errors import InputError
from pipeline.snapshot.gadget import GadgetFile

HEADER = {"BoxSize": 100.0, "Time": 1.0, "MassTable": [0.0, 2.0, 0.0, 0.0, 0.0, 0.0]}


def parts(n=40, ndm=30):
    rng = np.random.default_rng(3)
    return {0: {"Coordinates": rng.random((n, 3)) * 100, "Velocities": rng.random((n, 3)),
                "ParticleIDs": np.arange(n), "Masses": np.ones(n), "InternalEnergy": rng.random(n)},
            1: {"Coordinates": rng.random((ndm, 3)) * 100, "Velocities": rng.random((ndm, 3)),
                "ParticleIDs": np.arange(n, n + ndm)}}


def good(tmp_path, fmt="gadget1", byteorder="<", nfiles=1):
    return snapshot.write(tmp_path / "s", parts(), HEADER, format=fmt, byteorder=byteorder, nfiles=nfiles)


def patch(path, offset, data: bytes):
    raw = bytearray(path.read_bytes())
    raw[offset:offset + len(data)] = data
    path.write_bytes(bytes(raw))


def read_all(path, **kw):
    snap = snapshot.open(path, **kw)
    for t in (0, 1):
        for name in snap.fields(t):
            if name not in ("SmoothingLength", "Density", "Temperature"):
                snap.read(t, name)


@pytest.mark.parametrize("fmt", ["gadget1", "gadget2"])
def test_truncated_inside_a_block(tmp_path, fmt):
    path = good(tmp_path, fmt)[0]
    u = GadgetFile(path).index()["U"]
    path.write_bytes(path.read_bytes()[:u.offset + 10])
    with pytest.raises(InputError, match=rf"{re.escape(str(path))}: block U at byte {u.offset - 4}: file truncated"):
        read_all(path)


def test_truncated_header(tmp_path):
    path = good(tmp_path)[0]
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(InputError, match=r"block HEAD at byte 0: file truncated"):
        snapshot.open(path)


@pytest.mark.parametrize("fmt", ["gadget1", "gadget2"])
def test_cut_at_a_record_boundary_is_refused_unless_the_format_allows_it(tmp_path, fmt):
    """Initial conditions end after POS VEL ID [MASS] U; a file cut exactly at an earlier record
    boundary (format 2: right after its header too) is an error, never a shorter snapshot."""
    path = good(tmp_path, fmt)[0]
    index = GadgetFile(path).index()
    whole = path.read_bytes()
    ends = {"HEAD": GadgetFile(path).data_start, **{tag: e.offset + e.length + 4 for tag, e in index.items()}}
    for tag, end in ends.items():
        path.write_bytes(whole[:end])
        if tag == "U":
            read_all(path)    # the whole file: every block of initial conditions
            continue
        if fmt == "gadget2" and tag not in ("HEAD", "POS"):
            continue          # format 2 names its blocks: a file without VEL or ID is a file without them
        with pytest.raises(InputError, match=r"the file ends after block \w+ at byte \d+.*truncated"):
            read_all(path)


@pytest.mark.parametrize("fmt", ["gadget1", "gadget2"])
def test_a_written_file_cut_where_its_format_allows_an_end_is_still_refused(tmp_path, fmt):
    """The writer stamps each file's size into the header's unused fill: ``truncate -s`` of a
    written snapshot just after MASS (format 2 could end there: HSML would then be derived) is
    refused, naming what the writer recorded."""
    p = parts()
    p[0]["Density"], p[0]["SmoothingLength"] = np.ones(40), np.ones(40)
    path = snapshot.write(tmp_path / "s", p, HEADER, format=fmt)[0]
    assert path.stat().st_size == int.from_bytes(path.read_bytes()[GadgetFile(path).data_start - 4 - 48:][:8],
                                                 "little")
    index = GadgetFile(path).index()
    cut = index["HSML"].offset - 4 - (16 if fmt == "gadget2" else 0)     # just before HSML
    path.write_bytes(path.read_bytes()[:cut])
    message = (r"block HSML: the file ends after block RHO.*RHO without HSML" if fmt == "gadget1" else
               rf"header fill: the file ends after block RHO at byte {cut}, but its writer .* recorded")
    with pytest.raises(InputError, match=message):
        snapshot.open(path).read(0, "SmoothingLength")


def test_rho_without_hsml_is_a_truncated_format1_snapshot(tmp_path):
    """``head -c`` just before HSML: the stored HSML went missing, so none is derived in its place."""
    p = parts()
    p[0]["Density"], p[0]["SmoothingLength"] = np.ones(40), np.ones(40)
    path = snapshot.write(tmp_path / "s", p, HEADER, format="gadget1")[0]
    rho = GadgetFile(path).index()["RHO"]
    path.write_bytes(path.read_bytes()[:rho.offset + rho.length + 4])
    with pytest.raises(InputError, match=r"block HSML: the file ends after block RHO.*RHO without HSML"):
        snapshot.open(path).read(0, "SmoothingLength")


@pytest.mark.parametrize("byteorder", ["<", ">"])
def test_record_markers_disagree(tmp_path, byteorder):
    path = good(tmp_path, byteorder=byteorder)[0]
    vel = GadgetFile(path).index()["VEL"]
    patch(path, vel.offset + vel.length, np.array([vel.length + 4], byteorder + "u4").tobytes())
    with pytest.raises(InputError, match=rf"block VEL at byte {vel.offset - 4}: record markers disagree"):
        read_all(path)


def test_block_size_does_not_match_counts(tmp_path):
    path = good(tmp_path)[0]
    patch(path, 4, np.array([39], "<i4").tobytes())          # npart[0]: 40 -> 39
    patch(path, 4 + 96, np.array([39], "<u4").tobytes())     # npartTotal[0] too
    with pytest.raises(InputError, match=r"block POS at byte 264: block size 840 bytes does not match"):
        read_all(path)


def test_unknown_format(tmp_path):
    path = tmp_path / "junk"
    path.write_bytes(b"SIMPLE  =  T" + bytes(500))
    with pytest.raises(InputError, match=r"junk: byte 0: unknown snapshot format"):
        snapshot.open(path)
    empty = tmp_path / "empty"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="unknown snapshot format"):
        snapshot.open(empty)
    with pytest.raises(InputError, match="no snapshot file"):
        snapshot.open(tmp_path / "absent")


def test_format2_broken_name_record(tmp_path):
    path = good(tmp_path, "gadget2")[0]
    vel = GadgetFile(path).index()["VEL"]
    name_at = vel.offset - 4 - 16
    patch(path, name_at, np.array([9], "<u4").tobytes())
    with pytest.raises(InputError, match=rf"block name at byte {name_at}: format 2: expected an 8-byte"):
        read_all(path)


@pytest.mark.parametrize("key,offset,value", [
    ("Time", 72, np.float64(0.9).tobytes()),
    ("NumPart_Total", 96 + 4, np.uint32(31).tobytes()),
    ("MassTable", 24 + 8, np.float64(2.5).tobytes()),
])
def test_header_disagrees_between_files(tmp_path, key, offset, value):
    names = good(tmp_path, nfiles=3)
    patch(names[2], 4 + offset, value)
    with pytest.raises(InputError, match=rf"s\.2: header {key}"):
        snapshot.open(tmp_path / "s")


def test_file_counts_do_not_sum_to_total(tmp_path):
    names = snapshot.write(tmp_path / "s", parts(), HEADER, format="gadget2", nfiles=2)
    for name in names:   # claim 50 gas particles in total; the files hold 20 + 20
        patch(name, 16 + 4 + 96, np.uint32(50).tobytes())
    with pytest.raises(InputError, match=r"s\.0: header NumPart_Total: NumPart_ThisFile summed"):
        snapshot.open(tmp_path / "s")


def test_missing_member_file(tmp_path):
    names = good(tmp_path, nfiles=3)
    names[1].unlink()
    with pytest.raises(InputError, match=r"s\.1: snapshot file missing"):
        snapshot.open(tmp_path / "s")


def test_hdf5_problems(tmp_path):
    path = good(tmp_path, "hdf5")[0]
    with h5py.File(path, "r+") as f:
        del f["PartType0/InternalEnergy"]
        f["PartType0/InternalEnergy"] = np.ones(39)
    with pytest.raises(InputError, match=r"s\.hdf5: /PartType0/InternalEnergy: dataset has"):
        snapshot.open(path)
    bare = tmp_path / "bare.hdf5"
    h5py.File(bare, "w").close()
    with pytest.raises(InputError, match=r"bare\.hdf5: /Header"):
        snapshot.open(bare)


def test_unavailable_field_and_type(tmp_path):
    snap = snapshot.open(good(tmp_path)[0])
    with pytest.raises(InputError, match="PartType1 has no InternalEnergy"):
        snap.read(1, "InternalEnergy")
    with pytest.raises(InputError, match="ptype"):
        snap.read(9, "Coordinates")
    assert snap.read(4, "Coordinates").shape == (0, 3) and snap.fields(4) == []   # no particles: empty
    with pytest.raises(InputError, match="format1_blocks"):
        snapshot.open(snap.files[0], format1_blocks=["POS", "VELOCITY"])


def test_field_stored_in_some_files_only(tmp_path):
    names = good(tmp_path, "hdf5", nfiles=3)
    with h5py.File(names[1], "r+") as f:
        del f["PartType0/InternalEnergy"]
    snap = snapshot.open(tmp_path / "s")
    with pytest.raises(InputError, match=r"s\.1\.hdf5: PartType0/InternalEnergy: .* some files"):
        snap.read(0, "InternalEnergy")
    assert snap.read_file(0, 0, "InternalEnergy").shape == (13,)   # file 0 on its own is fine


def test_files_are_independent_units(tmp_path):
    """Once open, reading file 0 touches no other file: damage to file 2 does not matter to it."""
    names = good(tmp_path, "gadget2", nfiles=3)
    snap = snapshot.open(tmp_path / "s")
    names[2].write_bytes(names[2].read_bytes()[:400])
    want = parts()[0]["Coordinates"][:13].astype(np.float32)
    assert np.array_equal(snap.read_file(0, 0, "Coordinates"), want)
    with pytest.raises(InputError, match=r"s\.2: block .* truncated"):
        snap.read(0, "Coordinates")


def test_format1_empty_records_are_skipped(tmp_path):
    """Some IC writers put an empty record where a block has no particles (an empty MASS)."""
    path = good(tmp_path)[0]
    ids = GadgetFile(path).index()["ID"]
    end = ids.offset + ids.length + 4
    raw = path.read_bytes()
    raw = raw[:204] + bytes(56) + raw[260:]     # another writer's file: no size stamp in the fill
    path.write_bytes(raw[:end] + bytes(8) + raw[end:])
    snap = snapshot.open(path)
    assert np.array_equal(snap.read(0, "InternalEnergy"), parts()[0]["InternalEnergy"].astype(np.float32))
    with pytest.raises(InputError, match="listed twice"):
        snapshot.open(path, format1_blocks=["POS", "VEL", "POS"])
