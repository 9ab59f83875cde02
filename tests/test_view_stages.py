"""Periodic images and regions through the commands: ``pipeline huge`` on 2 MPI ranks gives
render's frame byte for byte with a slab remap and a region; the remap → raster stages give
render's maps; a non-periodic snapshot is framed around its particles."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from pipeline import cli, snapshot
from pipeline.formats import image as images
from pipeline.formats import maps as map_files

MATRIX = "3,1,0;2,1,0;0,2,1"


def write_universe(path, box=1000.0, n=3000, nfiles=2, seed=3):
    """A clumpy gas box with kernels up to a slab thickness wide, and a few stars."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, box, (12, 3))
    pos = np.mod(centres[rng.integers(0, 12, n)] + rng.normal(0, 0.05 * box, (n, 3)), box)
    gas = {"Coordinates": pos.astype(np.float32),
           "Masses": rng.uniform(0.5, 1.5, n).astype(np.float32),
           "SmoothingLength": rng.uniform(0.01, 0.12, n).astype(np.float32) * box,
           "InternalEnergy": rng.uniform(10, 1e4, n).astype(np.float32)}
    stars = {"Coordinates": rng.uniform(0, box, (40, 3)).astype(np.float32),
             "Masses": np.full(40, 0.5, np.float32)}
    header = {"BoxSize": box, "Time": 0.5, "Omega0": 0.3, "OmegaLambda": 0.7, "HubbleParam": 0.7}
    return snapshot.write(path, {0: gas, 4: stars}, header, format="gadget2", nfiles=nfiles)


SCENE = """
name: gasstars
layers:
  - {name: gas, kind: sph, species: gas, field: density, colormap: inferno,
     limits: {method: extremes}}
  - {name: stars, kind: points, species: stars, color: white, size: 2.0}
"""


@pytest.fixture(scope="module")
def universe(tmp_path_factory):
    base = tmp_path_factory.mktemp("view")
    (base / "scene.yaml").write_text(SCENE)
    write_universe(base / "snap_000")
    return base


REGION = ("--center", "100,950,500", "--size", "2500,1500,40")


@pytest.mark.mpi
def test_huge_with_images_and_a_region_is_render_byte_for_byte(universe, tmp_path):
    from test_huge import huge
    snap, scene = universe / "snap_000", universe / "scene.yaml"
    ref = tmp_path / "render.png"
    assert cli.main(["render", str(snap), "--scene", str(scene), "--shape", "192x320",
                     "--matrix", MATRIX, *REGION, "--quiet", "--out", str(ref)]) == 0
    res = huge(2, snap, "--scene", scene, "--shape", "192x320", "--matrix", MATRIX, *REGION,
               "--out", tmp_path / "still.dzi", "--frame-out", tmp_path / "still.png",
               "--tile-size", "16", "--local-levels", 1, "--quiet")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "still.png").read_bytes() == ref.read_bytes()
    assert images.read_image(ref).max() > 50


@pytest.mark.parametrize("region", [(), REGION])
def test_stages_give_renders_maps(universe, tmp_path, region):
    from pipeline.frame import open_frame, raster_maps, read_particles
    from pipeline.scene import load
    from pipeline.view import Region
    snap, scene_path = universe / "snap_000", universe / "scene.yaml"
    parts, maps = tmp_path / "p.particles", tmp_path / "p.maps.exr"
    assert cli.main(["remap", str(snap), "--scene", str(scene_path), "--matrix", MATRIX,
                     *region, "--out", str(parts)]) == 0
    assert cli.main(["raster", str(parts), "--scene", str(scene_path), "--shape", "96x160",
                     "--out", str(maps)]) == 0
    stage = map_files.read_maps(maps, ["PartType0.mass"])[0]["PartType0.mass"]
    scene = load(scene_path)
    reg = Region.from_cli(*(region[1::2] if region else ()))
    fr = open_frame(snap, scene, (96, 160), MATRIX, region=reg)
    gas = read_particles(fr.snap, scene, fr.view, fr.empty)
    mem = raster_maps(scene, gas, (96, 160), fr.extent, view=fr.view)[0][0]
    assert np.allclose(stage, mem, rtol=1e-6, atol=1e-7 * mem.max())
    meta = json.loads((parts / "meta.json").read_text())
    assert meta["extent"] == pytest.approx(list(fr.extent))
    assert meta["sides"][2] == pytest.approx(fr.geometry["depth"])
    if not region:      # the whole slab: every gram of the box
        total = np.asarray(gas[0]["Masses"], np.float64).sum()
        assert mem.sum() == pytest.approx(total, rel=1e-6)


def isolated_galaxy(tmp_path, n, seed):
    """An HDF5 snapshot with BoxSize 0: n unit-mass gas particles, Gaussian (σ 5) around 0."""
    rng = np.random.default_rng(seed)
    gas = {"Coordinates": rng.normal(0, 5.0, (n, 3)).astype(np.float32),
           "Masses": np.ones(n, np.float32),
           "SmoothingLength": rng.uniform(0.3, 1.5, n).astype(np.float32),
           "InternalEnergy": np.full(n, 100.0, np.float32)}
    return snapshot.write(tmp_path / "iso", {0: gas}, {"BoxSize": 0.0, "Time": 1.0},
                          format="hdf5")[0]


def test_non_periodic_snapshot_is_framed_around_its_particles(tmp_path, capsys):
    """BoxSize 0 (an isolated galaxy): no remap, the frame encloses every kernel, the mass is
    whole; a given centre and size frame that region instead; a remap is refused."""
    n = 2000
    path = isolated_galaxy(tmp_path, n, seed=4)
    from pipeline.frame import open_frame, raster_maps, read_particles
    from pipeline.scene import from_dict
    from pipeline.view import Region
    scene = from_dict({"name": "g", "layers": [{"name": "g", "kind": "sph", "species": "gas"}]})
    with warnings.catch_warnings():        # the reader may warn about BoxSize 0
        warnings.simplefilter("ignore")
        fr = open_frame(path, scene, (90, 160), None)
    assert not fr.view.periodic
    g = read_particles(fr.snap, scene, fr.view, fr.empty)
    mm = raster_maps(scene, g, (90, 160), fr.extent, view=fr.view)[0][0]
    assert mm.sum() == pytest.approx(float(n), rel=1e-9)
    assert mm[40:50, 75:85].mean() > 20 * mm[:5, :5].mean()       # the galaxy is centred
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fr = open_frame(path, scene, (64, 64), None, region=Region(center=(5, 0, 0), size=(4, 4, 4)))
    assert fr.extent == (3.0, 7.0, -2.0, 2.0)
    assert cli.main(["render", str(path), "--scene", "demo", "--shape", "32x32",
                     "--matrix", MATRIX, "--out", str(tmp_path / "x.png")]) == 2
    assert "a remap needs a periodic box" in capsys.readouterr().err
    assert cli.main(["render", str(path), "--scene", "demo", "--shape", "32x32", "--quiet",
                     "--out", str(tmp_path / "iso.png")]) == 0


def test_workflow_region_reaches_remap_and_the_frame_shape(tmp_path):
    """config region: the remap jobs get --center/--size, the frame's aspect is the region's; a
    bad region is refused before any job, naming the key; a run makes the region's maps."""
    import yaml
    from test_workflow_util import small_config, snakemake, started_jobs
    config = yaml.safe_load(small_config(tmp_path, snapshots=1, width=200).read_text())
    config["region"] = {"center": [0.0, 0.0, 0.0], "size": [20000.0, 10000.0, 2000.0]}
    configfile = tmp_path / "region.yaml"
    configfile.write_text(yaml.safe_dump(config))
    proc = snakemake(tmp_path, configfile, "-n")
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "--center 0.0,0.0,0.0 --size 20000.0,10000.0,2000.0" in proc.stdout
    assert "--shape 100x200" in proc.stdout
    run = snakemake(tmp_path, configfile, "out/work/snap_000.maps.exr", "--notemp")  # keep the particles
    assert run.returncode == 0, run.stdout[-3000:]
    meta = json.loads((tmp_path / "out" / "work" / "snap_000.particles" / "meta.json").read_text())
    assert meta["sides"] == pytest.approx([20000.0, 10000.0, 2000.0])
    assert meta["view"]["region"]["center"] == [0.0, 0.0, 0.0]
    mass = map_files.read_maps(tmp_path / "out" / "work" / "snap_000.maps.exr",
                            ["PartType0.mass"])[0]["PartType0.mass"]
    assert mass.shape == (100, 200) and mass.min() > 0
    config["region"] = {"center": [0.0, 0.0, 0.0], "size": [1.0, -1.0, 1.0]}
    configfile.write_text(yaml.safe_dump(config))
    bad = snakemake(tmp_path, configfile, "-n")
    assert bad.returncode != 0 and "region" in bad.stdout and not started_jobs(bad.stdout)


def test_workflow_non_periodic_snapshot_needs_a_region_size_at_plan_time(tmp_path):
    """An isolated galaxy (BoxSize 0, coordinates around 0) in the real workflow: without a
    region size the frame's shape is unknown before the remap reads the particles, so the config
    is refused before any job, naming `region` and what to add; a remap matrix is refused too;
    with `region: {size}` the shape is the region's and a run frames the galaxy, every gram in."""
    import yaml
    from test_workflow_util import SCENE, snakemake, started_jobs
    n = 1500
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        path = isolated_galaxy(tmp_path, n, seed=7)
    base = {"output": "out", "snapshots": [str(path)], "scene": SCENE,
            "resolution": {"width": 120}, "threads": 1,
            "timemachine": {"video_width": 64, "video_height": 64, "fps": 4, "encoders": 1}}

    def run(name, config, *args):
        configfile = tmp_path / f"{name}.yaml"
        configfile.write_text(yaml.safe_dump(config))
        return snakemake(tmp_path, configfile, *args)

    for name, extra, needles in (
            ("bare", {}, ("config: region", "not periodic", "region: {size: [lx, ly, lz]}")),
            ("centre", {"region": {"center": [0.0, 0.0, 0.0]}}, ("config: region", "size")),
            ("remapped", {"remap": {"matrix": MATRIX}, "region": {"radius": 20.0}},
             ("config: remap", "not periodic"))):
        proc = run(name, {**base, **extra}, "-n")
        assert proc.returncode != 0, proc.stdout[-2000:]
        for needle in needles:
            assert needle in proc.stdout, (needle, proc.stdout[-2000:])
        assert not started_jobs(proc.stdout)
        assert "Traceback" not in proc.stdout
    config = {**base, "region": {"size": [60.0, 30.0, 60.0]}}
    proc = run("sized", config, "-n")
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "--shape 60x120" in proc.stdout and "--size 60.0,30.0,60.0" in proc.stdout
    proc = run("sized", config, "out/work/iso.maps.exr", "--notemp")  # keep the particles
    assert proc.returncode == 0, proc.stdout[-3000:]
    meta = json.loads((tmp_path / "out/work/iso.particles/meta.json").read_text())
    assert not meta["view"]["periodic"]
    assert meta["sides"] == pytest.approx([60.0, 30.0, 60.0])
    mass = map_files.read_maps(tmp_path / "out/work/iso.maps.exr",
                            ["PartType0.mass"])[0]["PartType0.mass"].astype(np.float64)
    assert mass.shape == (60, 120)
    # the few kernels beyond |y| = 15 (3 sigma) are clipped; the rest is in, centred
    assert 0.97 * n < mass.sum() <= n * (1 + 1e-6)
    assert mass[25:35, 55:65].mean() > 20 * mass[:5, :5].mean()


def test_banded_raster_makes_the_periodic_images_once(universe, tmp_path, monkeypatch):
    """The raster stage in several bands: the particles' periodic images are made once per job
    (not once per band), and its maps are the whole-frame raster's, bit for bit."""
    from pipeline.stages import raster
    from pipeline.view import View
    snap, scene_path = universe / "snap_000", universe / "scene.yaml"
    parts = tmp_path / "p.particles"
    assert cli.main(["remap", str(snap), "--scene", str(scene_path), "--matrix", MATRIX,
                     "--out", str(parts)]) == 0
    calls = []
    deposits = View.deposits
    monkeypatch.setattr(View, "deposits", lambda self, *a, **k: calls.append(1) or
                        deposits(self, *a, **k))
    shape = (300, 160)
    from pipeline.scene import load
    quantities = load(scene_path).raster_quantities()
    nch = sum(1 + len(f) for f in quantities.values())
    whole, _ = raster.raster_particles_dir(parts, quantities, shape)
    assert len(calls) == 1
    monkeypatch.setattr(raster, "BAND_BYTES", 64 * 160 * 12 * nch)    # 64-row bands: 5 of them
    calls.clear()
    assert cli.main(["raster", str(parts), "--scene", str(scene_path),
                     "--shape", "300x160", "--out", str(tmp_path / "b.exr")]) == 0
    assert len(calls) == 1
    banded = map_files.read_maps(tmp_path / "b.exr")[0]
    assert whole["PartType0.mass"].max() > 0
    for name, plane in whole.items():
        np.testing.assert_array_equal(banded[name], plane.astype(np.float32))
