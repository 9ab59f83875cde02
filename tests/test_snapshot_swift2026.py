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


@pytest.mark.slow
def test_workflow_uniform_box_with_e5(shared_data, tmp_path):
    """The three redshifts of the uniform box to a Time Machine: labels from Scale-factor and
    Redshift, times from the cosmology (never Header/Time), e5's limits from the last frame."""
    proc, out = _workflow(tmp_path, shared_data, UNIFORM, "e5")
    assert job_stats(proc.stdout)["raster"] == 3 and job_stats(proc.stdout)["limits"] == 1
    tm = json.loads((out / "timemachine" / "tm.json").read_text())
    assert tm["capture-times"] == ["z = 100.00", "z = 8.98", "z = 0.00"]
    assert tm["scale_factors"] == pytest.approx([0.00990099, 0.10023991, 1.0], rel=1e-6)
    assert tm["times_gyr"][-1] == pytest.approx(6.5186, rel=1e-4)       # 2/(3 H0), h = 1
    for name in UNIFORM:
        img = images.read_image(out / "frames" / name.replace(".hdf5", ".png"))
        assert img.shape == (48, 48, 3) and _lit(img).mean() > 0.5


@pytest.mark.slow
def test_workflow_evrard_with_massiveblack(shared_data, tmp_path):
    """The Evrard collapse, both kernels, through the workflow with the README's massiveblack
    scene: the optional sfr layer skipped in every remap job's log, a frame per snapshot. The
    box is isolated (InitialConditions:periodic b'0'), so the config names the region: the
    sphere of radius 1 (M = R = 1) about the particles' centre."""
    proc, out = _workflow(tmp_path, shared_data, EVRARD, "massiveblack", region={"radius": 1.0})
    assert job_stats(proc.stdout)["raster"] == 4
    for name in EVRARD:
        stem = name.replace(".hdf5", "")
        lit = _lit(images.read_image(out / "frames" / f"{stem}.png"))
        assert lit[20:28, 20:28].all() and not lit[0, 0]
        meta = json.loads((out / "work" / f"{stem}.meta.json").read_text())
        assert meta["a"] == 1.0 and not meta["cosmological"]
        x0, x1, y0, y1 = meta["extent"]    # frame_meta frames it as remap does: radius 1
        assert (x1 - x0, y1 - y0) == pytest.approx((2.0, 2.0)) and abs((x0 + x1) / 2 - 50) < 0.5
    logs = [p.read_text() for p in (out / "logs" / "remap").glob("*.log")]
    assert len(logs) == 4 and all("optional layer 'sfr' skipped" in text for text in logs)
    assert all("in the frame 2 x 2 x 2 (not periodic)" in text for text in logs)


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
