"""The seven SWIFT 2026.04 outputs of ../shared/data (issue 21.8) through `render` and the
workflow with the README's scenes, massiveblack and e5 (their values against swiftsimio:
tests/test_reference_readers.py; their time model and temperatures: tests/test_snapshot_time.py).
massiveblack's sfr layer is optional and these files have no stars or black holes: the
frames show their gas."""
from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import yaml

from pipeline import snapshot
from pipeline.formats import image as images
from pipeline import render as render_mod
from pipeline import scene as scene_mod
from pipeline.cli import main as pipeline_main
from test_workflow_util import job_stats, snakemake

UNIFORM = ("swift_cosmo_uniform_0000.hdf5", "swift_cosmo_uniform_0060.hdf5", "swift_cosmo_uniform_0119.hdf5")
EVRARD = ("swift_evrard_0000.hdf5", "swift_evrard_0004.hdf5", "swift_evrard_0008.hdf5",
          "swift_evrard_wendlandC2_0008.hdf5")


def _lit(img):
    return img.max(axis=2) > 0


@pytest.mark.parametrize("scene", ["massiveblack", "e5"])
@pytest.mark.parametrize("name", UNIFORM + EVRARD)
def test_render(shared_data, tmp_path, name, scene, capsys):
    out = tmp_path / f"{name}.png"
    assert pipeline_main(["render", str(shared_data / name), "--scene", scene, "--shape", "48x48",
                          "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    if scene == "massiveblack":
        assert "optional layer 'sfr' skipped" in err
    img = images.read_image(out)
    assert img.shape == (48, 48, 3) and _lit(img).mean() > 0.5
    if name in EVRARD:    # an isolated sphere centred in the frame, the corners outside it dark
        lit = _lit(img)
        assert lit[20:28, 20:28].all() and not lit[[0, 0, -1, -1], [0, -1, 0, -1]].any()


@pytest.mark.parametrize("name", UNIFORM + EVRARD)
def test_frame_holds_the_gas_mass(shared_data, name):
    """The frame's mass map (what both scenes shade) holds every particle's mass; the uniform
    box's is flat to 0.3 % (its density is uniform to 1 %): the kernel spans γh, periodic images
    fill the faces. (Its colours are not flat: percentile and extremes limits stretch the 0.1 %
    ripple of a 16³ lattice over the whole colour map.)"""
    path = shared_data / name
    parts, maps, frame = render_mod._maps(path, scene_mod.load("e5"), (48, 48), None, "default", 1,
                                          lambda message: None)
    mass = maps[0][0]
    total = snapshot.open(path).read(0, "Masses").astype(np.float64).sum()
    assert mass.sum() == pytest.approx(total, rel=1e-9)
    if name in UNIFORM:
        assert frame.snap.periodic and mass.std() / mass.mean() < 3e-3
    else:
        assert not frame.snap.periodic and mass[22:26, 22:26].min() > 10 * mass[[0, 0, -1, -1], [0, -1, 0, -1]].max()


def test_render_uses_the_files_kernel(shared_data, tmp_path):
    """The Wendland C2 run renders with wendland2 and support 1.936492 h: its frame differs from
    the same file rendered with the cubic spline forced."""
    path = str(shared_data / "swift_evrard_wendlandC2_0008.hdf5")
    assert snapshot.open(path).kernel == "wendland2"
    own, cubic = tmp_path / "own.png", tmp_path / "cubic.png"
    for out, extra in ((own, []), (cubic, ["--kernel", "cubic"])):
        assert pipeline_main(["render", path, "--scene", "e5", "--shape", "48x48", "--quiet",
                              "--out", str(out), *extra]) == 0
    assert not np.array_equal(images.read_image(own), images.read_image(cubic))


def _workflow(tmp_path, shared_data, names, scene, **extra):
    config = {"output": "out", "snapshots": [str(shared_data / n) for n in names], "scene": scene,
              "resolution": {"width": 48}, "threads": 1,
              "timemachine": {"video_width": 48, "video_height": 48, "fps": 4, "encoders": 1}, **extra}
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = snakemake(tmp_path, path, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:]
    return proc, tmp_path / "out"


def _sfr_skipped_in_every_remap_log(out, n):
    logs = [p.read_text() for p in (out / "logs" / "remap").glob("*.log")]
    assert len(logs) == n and all("optional layer 'sfr' skipped" in text for text in logs)
    return logs


@pytest.mark.slow
@pytest.mark.parametrize("scene, label", [("e5", "redshift"), ("massiveblack", "time")])
def test_workflow_uniform_box(shared_data, tmp_path, scene, label):
    """The three redshifts of the uniform box to a Time Machine with either README scene: labels
    from Scale-factor and Redshift, or cosmic times integrated from the cosmology (never
    Header/Time: 6.52 Gyr at z = 0, not 20.9 Gyr at z = 4); e5's limits from the last frame,
    massiveblack's optional sfr layer skipped in every remap job."""
    tm_config = {"video_width": 48, "video_height": 48, "fps": 4, "encoders": 1, "label": label}
    proc, out = _workflow(tmp_path, shared_data, UNIFORM, scene, timemachine=tm_config)
    assert job_stats(proc.stdout)["raster"] == 3
    if scene == "e5":
        assert job_stats(proc.stdout)["limits"] == 1
    else:
        _sfr_skipped_in_every_remap_log(out, 3)
    tm = json.loads((out / "timemachine" / "tm.json").read_text())
    if label == "redshift":
        assert tm["capture-times"] == ["z = 100.00", "z = 8.98", "z = 0.00"]
    else:    # each snapshot's Snapshot.time, as inspect prints it
        times = [snapshot.open(shared_data / name).time for name in UNIFORM]
        assert tm["capture-times"] == [f"t = {t:.3f} Gyr" for t in times]
        assert tm["capture-times"][-1] == "t = 6.519 Gyr"
    assert tm["scale_factors"] == pytest.approx([0.00990099, 0.10023991, 1.0], rel=1e-6)
    assert tm["times_gyr"][-1] == pytest.approx(6.5186, rel=1e-4)       # 2/(3 H0), h = 1
    for name in UNIFORM:
        img = images.read_image(out / "frames" / name.replace(".hdf5", ".png"))
        assert img.shape == (48, 48, 3) and _lit(img).mean() > 0.5


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["massiveblack", "e5"])
def test_workflow_evrard(shared_data, tmp_path, scene):
    """The Evrard collapse, both kernels, through the workflow with either README scene: a frame
    per snapshot (massiveblack: the optional sfr layer skipped in every remap job's log; e5:
    limits from the last snapshot). The box is isolated (InitialConditions:periodic b'0'), so
    the config names the region: the sphere of radius 1 (M = R = 1) about the particles' centre."""
    proc, out = _workflow(tmp_path, shared_data, EVRARD, scene, region={"radius": 1.0})
    assert job_stats(proc.stdout)["raster"] == 4
    if scene == "e5":
        assert job_stats(proc.stdout)["limits"] == 1
    for name in EVRARD:
        stem = name.replace(".hdf5", "")
        lit = _lit(images.read_image(out / "frames" / f"{stem}.png"))
        assert lit[20:28, 20:28].all() and not lit[0, 0]
        meta = json.loads((out / "work" / f"{stem}.meta.json").read_text())
        assert meta["a"] == 1.0 and not meta["cosmological"]
        x0, x1, y0, y1 = meta["extent"]    # frame_meta frames it as remap does: radius 1
        assert (x1 - x0, y1 - y0) == pytest.approx((2.0, 2.0)) and abs((x0 + x1) / 2 - 50) < 0.5
    logs = [p.read_text() for p in (out / "logs" / "remap").glob("*.log")]
    assert len(logs) == 4 and all("in the frame 2 x 2 x 2 (not periodic)" in text for text in logs)
    if scene == "massiveblack":
        _sfr_skipped_in_every_remap_log(out, 4)


def test_bad_snapshot_through_the_workflow_is_one_line(shared_data, tmp_path):
    """A SWIFT file whose /Parameters value is no number: Snakemake stops before any job with
    the reader's one line (file, attribute, value), not a traceback through common.smk."""
    bad = tmp_path / "bad.hdf5"
    shutil.copyfile(shared_data / UNIFORM[0], bad)
    with h5py.File(bad, "r+") as f:
        f["Parameters"].attrs["InitialConditions:periodic"] = np.bytes_(b"yes")
    config = {"output": "out", "snapshots": [str(bad)], "scene": "e5", "resolution": {"width": 48}}
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    proc = snakemake(tmp_path, path, "-n")
    assert proc.returncode != 0
    errors = [line for line in proc.stdout.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, proc.stdout[-2000:]
    assert f"{bad}: /Parameters/InitialConditions:periodic" in errors[0] and "yes" in errors[0]
    assert "common.smk" not in proc.stdout and "Traceback" not in proc.stdout and 'File "' not in proc.stdout


# -- the data README's statements about each file, read through this package -----------------------
# Each value as ../shared/data/README.md writes it (a string: its digits are its precision). The
# README's "h" is SWIFT's stored h: the reader's support radius ÷ the file's Kernel gamma.
README_EVRARD = {
    "swift_evrard_0000.hdf5": {"Time": "0", "rho": ("0.046", "48.7"), "u": "0.05"},
    "swift_evrard_0004.hdf5": {"Time": "0.4", "rho": ("0.039", "16.8"), "h": ("0.022", "0.169"), "infall": "0.71"},
    "swift_evrard_0008.hdf5": {"Time": "0.8", "rho": ("0.024", "85.3"), "h": ("0.013", "0.199"), "infall": "1.25"},
    "swift_evrard_wendlandC2_0008.hdf5": {"Time": "0.8", "rho": ("0.025", "104.6"), "h": ("0.012", "0.197")},
}
README_UNIFORM = {   # Header/Time (internal units), a, z; the spread of the comoving density; max |v_i|
    "swift_cosmo_uniform_0000.hdf5": {"Time": "6.568e-6", "a": "0.00990099", "z": "100"},
    "swift_cosmo_uniform_0060.hdf5": {"Time": "2.116e-4", "a": "0.10024", "z": "8.976", "u": "1.2130e-4",
                                      "rho_spread": "0.001"},
    "swift_cosmo_uniform_0119.hdf5": {"Time": "6.6667e-3", "a": "1", "z": "0", "rho_spread": "0.01", "v": "3.9"},
}


def _half_unit(stated: str) -> float:
    """Half a unit of the last digit the README writes: '0.046' -> 5e-4, '6.568e-6' -> 5e-10."""
    mantissa, _, exponent = stated.partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (int(exponent or 0) - decimals) * (1 + 1e-9)


def as_stated(value, stated: str) -> bool:
    """``value`` written to the README's digits is the README's number."""
    return abs(float(value) - float(stated)) <= _half_unit(stated)


def at_most(value, stated: str) -> bool:
    """A bound the README states ("within ±1 %", "|v| ≤ 3.9") holds to its digits."""
    return float(value) <= float(stated) + _half_unit(stated)


@pytest.mark.parametrize("name", EVRARD)
def test_evrard_files_hold_what_the_readme_says(shared_data, name):
    """10000 gas of total mass 1 (at t = 0 within r = 1 of (50, 50, 50)), non-cosmological and isolated
    (a = 1, z = 0), Time the time; densities, stored h, u and the fastest infall (radial, about
    the centre) as the README gives them; the Wendland run: its kernel and the same particles."""
    said = README_EVRARD[name]
    snap = snapshot.open(shared_data / name)
    gamma = 1.936492 if "wendland" in name else 1.825742
    assert snap.counts[0] == 10000 and not any(snap.counts[1:])
    assert not snap.periodic and not snap.cosmological and (snap.scale_factor, snap.redshift) == (1.0, 0.0)
    assert snap.kernel == ("wendland2" if "wendland" in name else "cubic")
    assert as_stated(snap.header["Time"], said["Time"])
    x = snap.read(0, "Coordinates", physical=True)
    assert snap.read(0, "Masses", physical=True).sum() == pytest.approx(1.0, rel=1e-6)
    r = np.linalg.norm(x - 50.0, axis=1)
    if said["Time"] == "0":                                    # the ICs: the sphere of radius R = 1
        assert 0.999 < r.max() <= 1.0 + 1e-6
    rho = snap.read(0, "Density", physical=True)
    assert as_stated(rho.min(), said["rho"][0]) and as_stated(rho.max(), said["rho"][1])
    h = snap.read(0, "SmoothingLength", physical=True) / gamma
    if "h" in said:
        assert as_stated(h.min(), said["h"][0]) and as_stated(h.max(), said["h"][1])
    if "u" in said:
        u = snap.read(0, "InternalEnergy", physical=True)
        assert as_stated(u.min(), said["u"]) and as_stated(u.max(), said["u"])
    if "infall" in said:
        v = snap.read(0, "Velocities", physical=True)
        assert as_stated(-np.min(((x - 50.0) * v).sum(axis=1) / r), said["infall"])    # -max inward v_r
    if "wendland" in name:
        cubic = snapshot.open(shared_data / "swift_evrard_0008.hdf5")
        ids, cubic_ids = snap.read(0, "ParticleIDs"), cubic.read(0, "ParticleIDs")
        assert not np.array_equal(ids, cubic_ids) and np.array_equal(np.sort(ids), np.sort(cubic_ids))


@pytest.mark.parametrize("name", UNIFORM)
def test_uniform_box_files_hold_what_the_readme_says(shared_data, name):
    """4096 gas in a periodic cosmological 64 Mpc box (Ω_m = 1, h = 1); Header/Time (cosmic
    time in internal units), a and z; the stored comoving u; the comoving density uniform to the
    README's spread; the peculiar velocity components within its bound."""
    said = README_UNIFORM[name]
    snap = snapshot.open(shared_data / name)
    assert snap.counts[0] == 4096 and not any(snap.counts[1:]) and snap.periodic and snap.cosmological
    assert snap.header["BoxSize"] == 64.0 and snap.units["length_cm"] == pytest.approx(3.08567758e24, rel=1e-6)
    assert snap.units["mass_g"] == pytest.approx(1.98848e43, rel=1e-6)
    assert snap.units["velocity_cm_s"] == pytest.approx(1e5, rel=1e-6)
    assert as_stated(snap.header["Time"], said["Time"])
    assert as_stated(snap.scale_factor, said["a"]) and as_stated(snap.redshift, said["z"])
    if "u" in said:
        assert as_stated(np.median(snap.read(0, "InternalEnergy")), said["u"])     # stored (comoving)
    rho = snap.read(0, "Density").astype(np.float64)                                # comoving
    if "rho_spread" in said:
        assert at_most(np.abs(rho / rho.mean() - 1).max(), said["rho_spread"])
    if "v" in said:
        assert at_most(np.abs(snap.read(0, "Velocities", physical=True)).max(), said["v"])
