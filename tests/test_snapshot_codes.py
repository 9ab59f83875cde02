"""SWIFT, AREPO/IllustrisTNG and GIZMO HDF5 layouts beside GADGET's: detection, one field
vocabulary, units, the kernel, periodicity, chunks, and smoothing lengths by the project's
convention (h = the kernel's support radius) checked against each code's own definition."""
from __future__ import annotations

import warnings

import h5py
import numpy as np
import pytest

import pipeline.snapshot as snapshot
from pipeline.cli import main
from pipeline.errors import InputError
from pipeline.snapshot import codes, derived

RNG = np.random.default_rng(12)
ETA = 1.2348          # SWIFT's default resolution eta (h = eta (m/rho)^(1/3))


def write_swift(path, n=300, kernel="Cubic spline (M4)", h=None, periodic=1, cosmological=1, box=10.0,
                plural=True, lattice=False):
    """A SWIFT snapshot as SWIFT writes it: 7 types, plural names, 3-vector BoxSize, groups.
    ``lattice``: gas on a cubic lattice of n = k^3 points (a uniform density the SPH sum sees)."""
    if lattice:
        k = round(n ** (1 / 3))
        x = (np.stack(np.meshgrid(*[np.arange(k)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * box / k
    else:
        x = RNG.random((n, 3)) * box
    m = np.full(n, 2.0, np.float32)
    rho = np.full(n, n * 2.0 / box ** 3, np.float32)           # uniform: rho = M / V
    h = ETA * np.cbrt(m / rho) if h is None else h             # SWIFT's h (support gamma h)
    with h5py.File(path, "w") as f:
        hd = f.create_group("Header").attrs
        hd["BoxSize"] = np.array([box] * 3)
        hd["NumPart_ThisFile"] = np.array([n, 0, 0, 0, 0, 0, 5], "i8")
        hd["NumPart_Total"] = np.array([n, 0, 0, 0, 0, 0, 5], "u4")
        hd["NumPart_Total_HighWord"] = np.zeros(7, "u4")
        hd["MassTable"] = np.zeros(7)
        hd["Time"] = np.array([0.5])
        hd["Redshift"] = np.array([1.0])
        hd["Scale-factor"] = np.array([0.5])
        hd["NumFilesPerSnapshot"] = np.array([1])
        hd["Flag_Entropy_ICs"] = np.zeros(7, "i4")
        hd["Dimension"] = np.array([3])
        hd["Code"] = b"SWIFT"
        f.create_group("Code").attrs["Code"] = b"SWIFT"
        c = f.create_group("Cosmology").attrs
        c["Cosmological run"] = np.array([cosmological])
        c["Omega_m"], c["Omega_lambda"], c["h"] = np.array([0.3]), np.array([0.7]), np.array([0.68])
        u = f.create_group("Units").attrs
        u["Unit length in cgs (U_L)"] = np.array([3.08567758e24])
        u["Unit mass in cgs (U_M)"] = np.array([1.98841e43])
        u["Unit time in cgs (U_t)"] = np.array([3.08567758e19])
        u["Unit current in cgs (U_I)"], u["Unit temperature in cgs (U_T)"] = np.array([1.0]), np.array([1.0])
        if kernel is not None:
            f.create_group("HydroScheme").attrs["Kernel function"] = kernel.encode()
        f.create_group("Parameters").attrs["InitialConditions:periodic"] = np.array([periodic])
        g = f.create_group("PartType0")
        g["Coordinates"] = x
        g["Masses"] = m
        g["SmoothingLengths" if plural else "SmoothingLength"] = np.asarray(h, np.float32)
        g["Densities" if plural else "Density"] = rho
        g["InternalEnergies" if plural else "InternalEnergy"] = np.full(n, 100.0, np.float32)
        g["ParticleIDs"] = np.arange(n, dtype="u8")
        for name, a_exp in (("Coordinates", 1.0), ("InternalEnergies" if plural else "InternalEnergy", -2.0)):
            g[name].attrs["a-scale exponent"] = np.array([a_exp])
            g[name].attrs["Conversion factor to CGS (not including cosmological corrections)"] = np.array([1.0])
        nu = f.create_group("PartType6")
        nu["Coordinates"] = RNG.random((5, 3)) * box
        nu["Masses"] = np.ones(5, np.float32)
    return path, x, m, rho, np.asarray(h, np.float32)


def write_arepo_chunks(folder, nfiles=3, n=90):
    """An IllustrisTNG-style chunked snapshot: snapdir_099/snap_099.K.hdf5 with AREPO's /Config."""
    folder.mkdir()
    x, m = RNG.random((n, 3)) * 20.0, RNG.uniform(1, 2, n).astype(np.float32)
    rho = RNG.uniform(0.5, 2.0, n).astype(np.float32)
    cuts = np.linspace(0, n, nfiles + 1).astype(int)
    for k in range(nfiles):
        s = slice(cuts[k], cuts[k + 1])
        with h5py.File(folder / f"snap_099.{k}.hdf5", "w") as f:
            hd = f.create_group("Header").attrs
            hd["NumPart_ThisFile"] = np.array([cuts[k + 1] - cuts[k], 0, 0, 0, 0, 0], "i4")
            hd["NumPart_Total"] = np.array([n, 0, 0, 0, 0, 0], "u4")
            hd["NumPart_Total_HighWord"] = np.zeros(6, "u4")
            hd["MassTable"] = np.zeros(6)
            hd["Time"], hd["Redshift"], hd["BoxSize"] = 1.0, 0.0, 20.0
            hd["NumFilesPerSnapshot"] = np.int32(nfiles)
            hd["Omega0"], hd["OmegaLambda"], hd["HubbleParam"] = 0.31, 0.69, 0.68
            hd["UnitLength_in_cm"], hd["UnitMass_in_g"], hd["UnitVelocity_in_cm_per_s"] = 3.085678e21, 1.989e43, 1e5
            f.create_group("Config").attrs["VORONOI"] = np.int32(1)
            f.create_group("Parameters").attrs["CellShapingSpeed"] = 0.5
            g = f.create_group("PartType0")
            g["Coordinates"], g["Masses"], g["Density"] = x[s], m[s], rho[s]
            g["InternalEnergy"] = np.full(cuts[k + 1] - cuts[k], 50.0, np.float32)
            g["GFM_Metallicity"] = np.full(cuts[k + 1] - cuts[k], 0.01, np.float32)
    return x, m, rho


def test_swift_snapshot_layout_and_vocabulary(tmp_path):
    path, x, m, rho, h = write_swift(tmp_path / "swift.hdf5", kernel="Wendland C2")
    snap = snapshot.open(path)
    assert (snap.code, snap.kernel, snap.periodic) == ("swift", "wendland2", True)
    assert len(snap.counts) == 7 and snap.counts[6] == 5 and len(snap.header["MassTable"]) == 7
    assert snap.header["BoxSize"] == 10.0 and snap.header["Time"] == 0.5 and snap.header["Cosmological"]
    assert snap.header["Omega0"] == 0.3 and snap.header["HubbleParam"] == 0.68
    # one vocabulary: the stages ask for the GADGET names whatever SWIFT called them
    assert {"SmoothingLength", "Density", "InternalEnergy"} <= set(snap.fields(0))
    assert np.array_equal(snap.read(0, "Density"), rho)
    # SWIFT's h has support gamma h: gamma = 1.936492 for Wendland C2 (Dehnen & Aly 2012, Table 1)
    assert np.allclose(snap.read(0, "SmoothingLength"), h * np.float32(1.936492), rtol=1e-6)
    assert snap.read(6, "Coordinates").shape == (5, 3)
    assert snap.units["length_cm"] == 3.08567758e24 and snap.units["velocity_cm_s"] == pytest.approx(1e5)
    assert not snap.units["little_h"]
    assert snap.length_unit_cm() == pytest.approx(3.08567758e24 * 0.5)      # comoving -> physical
    assert snap.field_units(0, "InternalEnergy")["a-scale exponent"] == -2.0
    # SWIFT's u is comoving (a-scale exponent -2): T uses the physical u = a^-2 u
    t = snap.read(0, "Temperature")
    assert np.allclose(t, derived.temperature(np.full(len(x), 100.0) / 0.25), rtol=1e-6)


@pytest.mark.parametrize("kernel, gamma", [(None, 1.825742), ("Cubic spline (M4)", 1.825742),
                                           ("Quintic spline (M6)", 2.195775), ("Wendland C4", 2.207940),
                                           ("Wendland C6", 2.449490)])
def test_swift_smoothing_length_is_its_kernel_support(tmp_path, kernel, gamma):
    """SWIFT defines h = eta (m/rho)^(1/3), support H = gamma h, N_ngb = (4 pi/3) (gamma eta)^3. For a
    uniform gas the exact support radius of GADGET's definition (4 pi/3) H^3 rho = N_ngb m is the
    same H: the reader's h, and h derived here with that N_ngb, agree."""
    path, x, m, rho, h = write_swift(tmp_path / "s.hdf5", n=12 ** 3, kernel=kernel, lattice=True)
    snap = snapshot.open(path)
    support = snap.read(0, "SmoothingLength")
    assert snap.kernel == codes.SWIFT_KERNELS[(kernel or "cubic spline (m4)").lower()][0]
    assert np.allclose(support, gamma * ETA * np.cbrt(m / rho), rtol=1e-6)
    n_ngb = 4 * np.pi / 3 * (gamma * ETA) ** 3
    solved = derived.smoothing_length(x, m, 10.0, n_ngb)
    assert np.median(solved / support) == pytest.approx(1.0, abs=0.02)


def test_swift_unknown_kernel_names_the_attribute(tmp_path):
    path = write_swift(tmp_path / "s.hdf5", kernel="Gaussian")[0]
    with pytest.raises(InputError, match=r"s\.hdf5: /HydroScheme/Kernel function: unknown SWIFT kernel"):
        snapshot.open(path)


def test_swift_isolated_galaxy_ics(shared_data, capsys):
    """pNbody's SWIFT ICs: no Time, one-element BoxSize, integer MassTable, singular names, a
    Units group, zero cosmology: not cosmological, an isolated box."""
    snap = snapshot.open(shared_data / "swift_mw_galaxy.hdf5")
    h = snap.header
    assert snap.code == "swift" and h["Time"] == 0.0 and "absent" in h["Time_source"]
    assert not h["Cosmological"] and not snap.periodic and h["BoxSize"] == pytest.approx(1500.32945615)
    assert snap.counts == [391, 17969, 0, 0, 1875, 0]
    assert snap.units["length_cm"] == 3.085e21 and snap.units["mass_g"] == 1.98848e43
    assert snap.length_unit_cm() == 3.085e21          # not cosmological, no 1/h: 1 kpc
    with h5py.File(shared_data / "swift_mw_galaxy.hdf5", "r") as f:
        stored = f["PartType0/SmoothingLength"][:]
        u = f["PartType0/InternalEnergy"][:]
    assert snap.kernel == "cubic" and "default" in snap.kernel_source
    assert np.allclose(snap.read(0, "SmoothingLength"), stored * np.float32(1.825742))
    assert snap.fields(4)[-3:] == ["StellarFormationTime", "StellarParticleType", "Density"]
    # u in U_L^2/U_t^2 = (km/s)^2 here
    assert np.allclose(snap.read(0, "Temperature"), derived.temperature(u, unit_velocity=1e5))
    assert main(["inspect", str(shared_data / "swift_mw_galaxy.hdf5")]) == 0
    out = capsys.readouterr().out
    assert "SWIFT (/Code group)" in out and "length 3.085e+21 cm" in out and "periodic    no" in out


def test_arepo_shared_piece(shared_data, capsys):
    """One piece whose header says 8 files but holds every particle NumPart_Total counts: read
    alone (with a warning); gas cells get h = 2.5 (3 m / 4 pi rho)^(1/3), TNG's visualisation rule."""
    path = shared_data / "arepo_auriga_cosmo.hdf5"
    with pytest.warns(UserWarning, match="says 8 files.*read alone"):
        snap = snapshot.open(path)
    h = snap.header
    assert snap.code == "arepo" and h["Chunk"] == {"file": None, "of": 8, "complete": True}
    assert h["NumPart_Total_Snapshot"] == h["NumPart_Total"] == [5319, 4821, 608, 402, 479, 0]
    assert h["Redshift"] == pytest.approx(0.73263618) and snap.periodic and h["BoxSize"] == 67.77
    assert snap.units["length_cm"] == pytest.approx(3.08567758e24) and snap.units["little_h"]
    assert snap.length_unit_cm() == pytest.approx(3.08567758e24 * h["Time"] / 0.6777)
    m, rho = snap.read(0, "Masses").astype(float), snap.read(0, "Density").astype(float)
    cell_h = snap.read(0, "SmoothingLength")
    assert np.allclose(cell_h, 2.5 * (3 * m / (4 * np.pi * rho)) ** (1 / 3), rtol=1e-6)
    assert np.array_equal(snap.read(4, "Metallicity"), snap.read(4, "GFM_Metallicity"))   # either name
    assert snap.read(4, "StellarFormationTime").shape == (479,)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "AREPO" in out and "2.5 × cell radius" in out and "of 8" in out


def test_tng_chunked_snapdir_and_one_chunk(tmp_path, capsys):
    x, m, rho = write_arepo_chunks(tmp_path / "snapdir_099")
    for name in ("snapdir_099", "snapdir_099/snap_099", "snapdir_099/snap_099.2.hdf5"):
        snap = snapshot.open(tmp_path / name)
        assert snap.code == "arepo" and snap.code_evidence == "/Config/VORONOI" and len(snap.files) == 3
        assert np.array_equal(snap.read(0, "Coordinates"), x) and snap.units["source"] == "/Header"
    one = snapshot.open(tmp_path / "snapdir_099/snap_099.1.hdf5", chunk=True)
    assert one.header["Chunk"] == {"file": 1, "of": 3, "complete": False}
    assert one.header["NumPart_Total_Snapshot"][0] == 90 and one.counts[0] == 30
    assert np.array_equal(one.read(0, "Coordinates"), x[30:60])
    assert np.allclose(one.read(0, "SmoothingLength"), codes.cell_smoothing_length(m[30:60], rho[30:60]))
    assert main(["inspect", "--chunk", str(tmp_path / "snapdir_099/snap_099.1.hdf5")]) == 0
    out = capsys.readouterr().out
    assert "file 1 of 3" in out and "[90, 0, 0, 0, 0, 0]" in out and "NumPart     [30, 0, 0, 0, 0, 0]" in out
    (tmp_path / "snapdir_099/snap_099.2.hdf5").unlink()     # a missing member is still an error
    with pytest.raises(InputError, match="snapshot file missing"):
        snapshot.open(tmp_path / "snapdir_099/snap_099.0.hdf5")


@pytest.mark.parametrize("mark", ["version", "metals"])
def test_gizmo_layout(tmp_path, mark):
    """GIZMO: GADGET's layout, SmoothingLength = the kernel's radius of compact support as GIZMO
    defines it (users guide, snapshot fields): read unchanged; 11-column Metallicity."""
    n = 50
    h = RNG.uniform(0.1, 1.0, n).astype(np.float32)
    with h5py.File(tmp_path / "snapshot_010.hdf5", "w") as f:
        hd = f.create_group("Header").attrs
        hd["NumPart_ThisFile"] = hd["NumPart_Total"] = np.array([n, 0, 0, 0, 0, 0], "u4")
        hd["NumPart_Total_HighWord"] = np.zeros(6, "u4")
        hd["MassTable"], hd["Time"], hd["Redshift"], hd["BoxSize"] = np.zeros(6), 0.9, 0.111, 5.0
        hd["HubbleParam"], hd["Omega_Matter"], hd["Omega_Lambda"], hd["ComovingIntegrationOn"] = 0.7, 0.3, 0.7, 1
        if mark == "version":
            hd["GIZMO_version"] = 2022
        g = f.create_group("PartType0")
        g["Coordinates"], g["Masses"] = RNG.random((n, 3)) * 5, np.ones(n, np.float32)
        g["SmoothingLength"], g["Density"] = h, np.ones(n, np.float32)
        g["Metallicity"] = np.full((n, 11), 0.02, np.float32)
    snap = snapshot.open(tmp_path / "snapshot_010.hdf5")
    assert snap.code == "gizmo" and snap.kernel == "cubic" and snap.header["Omega0"] == 0.3
    assert np.array_equal(snap.read(0, "SmoothingLength"), h) and snap.read(0, "Metallicity").shape == (n, 11)


def test_gadget_files_report_their_defaults(shared_data):
    snap = snapshot.open(shared_data / "gadget2_format2_gas.dat", box=1.0)
    assert snap.code == "gadget" and snap.kernel == "cubic" and snap.periodic
    assert snap.units["source"].startswith("GADGET default") and snap.units["length_cm"] == 3.085678e21


# -- validation at the reader ---------------------------------------------------------------------
@pytest.mark.parametrize("field, value, index", [("Coordinates", np.nan, 17), ("SmoothingLengths", -1.0, 3),
                                                 ("Densities", np.inf, 0), ("InternalEnergies", -5.0, 299),
                                                 ("Masses", np.nan, 100)])
def test_bad_values_are_named_by_file_dataset_and_index(tmp_path, field, value, index):
    path = write_swift(tmp_path / "s.hdf5")[0]
    with h5py.File(path, "r+") as f:
        data = f[f"PartType0/{field}"][:]
        data[index] = value
        f[f"PartType0/{field}"][...] = data
    snap = snapshot.open(path)
    name = codes.ALIASES.get(field, field)
    with pytest.raises(InputError, match=rf"s\.hdf5: /PartType0/{field}\[{index}\]: {name} of PartType0 must be"):
        snap.read(0, name)
    if field == "InternalEnergies":   # a negative u never becomes a negative temperature
        with pytest.raises(InputError, match=rf"/PartType0/InternalEnergies\[{index}\]"):
            snap.read(0, "Temperature")


@pytest.mark.parametrize("key, value, match", [
    ("Time", np.inf, "/Header/Time: must be finite"), ("MassTable", np.array([0, np.inf, 0, 0, 0, 0, 0]),
                                                      "/Header/MassTable: must be finite"),
    ("BoxSize", b"big", "/Header/BoxSize: expected a number"), ("BoxSize", np.array([1.0, 2.0, 3.0]),
                                                              "unequal sides"),
    ("NumPart_ThisFile", np.array([[1, 2]]), "/Header/NumPart_ThisFile: expected a number"),
    ("NumFilesPerSnapshot", np.array([10 ** 9]), "NumFilesPerSnapshot: must be 0..")])
def test_bad_header_attributes_are_input_errors(tmp_path, key, value, match):
    path = write_swift(tmp_path / "s.hdf5")[0]
    with h5py.File(path, "r+") as f:
        f["Header"].attrs[key] = value
    with pytest.raises(InputError, match=match):
        snapshot.open(path)


def test_structural_damage_is_an_input_error(tmp_path):
    path = write_swift(tmp_path / "s.hdf5")[0]
    with h5py.File(path, "r+") as f:            # a dataset where a group belongs
        del f["Units"]
        f["Units"] = np.zeros(3)
    with pytest.raises(InputError, match=r"s\.hdf5: /Units: a dataset where a group belongs"):
        snapshot.open(path)
    path = write_swift(tmp_path / "t.hdf5")[0]
    raw = bytearray(path.read_bytes())
    for offset in range(0, len(raw), 97):          # corrupt object headers and B-trees all over
        raw[offset] ^= 0x5A
    path.write_bytes(bytes(raw))
    with pytest.raises(InputError, match=r"t\.hdf5"):
        snapshot.open(path).read(0, "Coordinates")


def test_a_box_far_smaller_than_its_particles_is_refused_fast(tmp_path):
    """BoxSize 1e-300 in a header (a damaged file) is refused when the coordinates are read,
    before any neighbour search could stall on it."""
    path = write_swift(tmp_path / "s.hdf5")[0]
    with h5py.File(path, "r+") as f:
        f["Header"].attrs["BoxSize"] = np.array([1e-300] * 3)
    snap = snapshot.open(path)
    with pytest.raises(InputError, match=r"/PartType6/Coordinates\[0\]: .*far outside the periodic box"):
        snap.read(6, "SmoothingLength")     # derived: the coordinates are read (and checked) first
