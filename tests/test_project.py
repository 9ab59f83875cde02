"""The package's face (issue 26 items 1-2): ``pipeline.open``/``snapshot``/``project``/``render``
after a bare ``import pipeline``, imported lazily; ``pipeline.project`` gives maps with units
made exactly as the stages make them (periodic images, regions), mass per pixel summing to the
mass in view; ``pipeline.render`` takes a scene name and gives the image and its maps."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import unyt

import pipeline
from pipeline import cli, snapshot
from pipeline.formats import maps as map_files

BOX = 1000.0


def write_box(path, n=4000, seed=7, hmax=0.15, extra=None):
    """Gas in a periodic box (kpc/h, 1e10 Msun/h, a = 0.5, h = 0.7), kernels up to 0.15 box
    wide, so many cross the box's faces."""
    rng = np.random.default_rng(seed)
    gas = {"Coordinates": rng.uniform(0, BOX, (n, 3)).astype(np.float32),
           "Masses": rng.uniform(0.5, 1.5, n).astype(np.float32),
           "SmoothingLength": (rng.uniform(hmax / 15, hmax, n) * BOX).astype(np.float32),
           "InternalEnergy": rng.uniform(10, 1e4, n).astype(np.float32)}
    gas.update(extra or {})
    header = {"BoxSize": BOX, "Time": 0.5, "Redshift": 1.0, "Omega0": 0.3, "OmegaLambda": 0.7,
              "HubbleParam": 0.7}
    return snapshot.write(path, {0: gas}, header, format="gadget2")[0]


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    return write_box(tmp_path_factory.mktemp("project") / "snap_000")


def code_mass(snap, masses):
    """Code-unit masses -> Msun (physical) as pipeline.project converts them."""
    u = unyt.unyt_quantity(snap.units["mass_g"], "g").to("Msun").value
    return np.asarray(masses, np.float64).sum() * float(u) / snap.cosmology.h


def test_face_after_import_pipeline_without_numpy():
    """``import pipeline`` imports no numpy; the face's names work from there (the README's
    ``pipeline.snapshot.open`` included) and ``pipeline cli`` start stays without numpy."""
    code = ("import sys, pipeline\n"
            "assert 'numpy' not in sys.modules, 'import pipeline imported numpy'\n"
            "import pipeline.cli\n"
            "assert 'numpy' not in sys.modules, 'pipeline.cli imported numpy'\n"
            "assert pipeline.open is pipeline.snapshot.open\n"
            "assert callable(pipeline.project) and callable(pipeline.render)\n"
            "assert callable(pipeline.render.render) and callable(pipeline.project.project)\n"
            "assert {'open', 'snapshot', 'project', 'render'} <= set(dir(pipeline))\n"
            "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    with pytest.raises(AttributeError):
        pipeline.no_such_name        # noqa: B018


def test_stages_import_keeps_the_face_callable(box):
    """Once the stages import pipeline.render / pipeline.project as modules, the package's
    attributes are still callable."""
    from pipeline.render import render  # noqa: F401
    import pipeline.project as project_module
    assert pipeline.project is project_module
    p = pipeline.project(box, field="mass", shape=(8, 8))
    assert p.map.shape == (8, 8)


def test_mass_per_pixel_sums_to_the_whole_box(box):
    """Identity remap, the whole box: kernels beyond the faces re-enter through the periodic
    images; the mass map sums to every particle's mass to 1e-9."""
    snap = pipeline.open(box)
    p = pipeline.project(snap, field="mass", shape=(128, 128), accuracy="fast")
    assert p.map.units == unyt.Unit("Msun")
    total = code_mass(snap, snap.read(0, "Masses"))
    assert float(p.map.sum().value) == pytest.approx(total, rel=1e-9)
    # physical extent: 1000 kpc/h comoving at a = 0.5, h = 0.7
    assert p.extent.units == unyt.Unit("kpc")
    assert np.allclose(p.extent.value, [0, BOX * 0.5 / 0.7, 0, BOX * 0.5 / 0.7])
    image, extent, view = p                     # unpacks as a notebook user expects
    assert view.periodic and view.column


def test_mass_in_a_slab_remap(box):
    """A slab remap (the cuboid is a different shape than the box): still every gram."""
    snap = pipeline.open(box)
    p = pipeline.project(snap, field="mass", shape=(60, 160), matrix="3,1,0;2,1,0;0,2,1",
                         accuracy="fast")
    assert not p.view.column
    total = code_mass(snap, snap.read(0, "Masses"))
    assert float(p.map.sum().value) == pytest.approx(total, rel=1e-9)


def test_mass_in_a_region_across_the_box_faces(tmp_path):
    """A region centred near a corner of the box holds particles from both sides of the faces
    (x near 0 and near BOX): the map sums to the mass of exactly the particles inside, to 1e-9.
    No kernel straddles the region's faces (so 'inside' is exact)."""
    rng = np.random.default_rng(3)
    n = 20000
    pos = rng.uniform(0, BOX, (n, 3))
    h = rng.uniform(2.0, 8.0, n)
    c, half = np.array([5.0, 990.0, 500.0]), np.array([100.0, 80.0, 60.0])
    d = pos - c
    d -= BOX * np.round(d / BOX)
    straddle = np.any(np.abs(np.abs(d) - half) < h[:, None] + 1e-3, axis=1)
    pos, h, d = pos[~straddle], h[~straddle], d[~straddle]
    m = rng.uniform(0.5, 1.5, len(pos))
    path = snapshot.write(tmp_path / "s", {0: {
        "Coordinates": pos.astype(np.float32), "Masses": m.astype(np.float32),
        "SmoothingLength": h.astype(np.float32),
        "InternalEnergy": np.full(len(pos), 100.0, np.float32)}},
        {"BoxSize": BOX, "Time": 0.5, "Redshift": 1.0, "Omega0": 0.3, "OmegaLambda": 0.7,
         "HubbleParam": 0.7}, format="gadget2")[0]
    snap = pipeline.open(path)
    m32 = snap.read(0, "Masses")
    p32 = snap.read(0, "Coordinates").astype(np.float64)
    d = p32 - c
    d -= BOX * np.round(d / BOX)
    inside = np.all(np.abs(d) < half, axis=1)
    beyond = inside & ((p32[:, 0] > BOX / 2) | (p32[:, 1] < BOX / 2))
    assert beyond.sum() > 10 and (inside & ~beyond).sum() > 10   # both sides of the faces
    p = pipeline.project(snap, field="mass", shape=(80, 100), center=list(c), size=list(2 * half),
                         accuracy="fast")
    assert float(p.map.sum().value) == pytest.approx(code_mass(snap, m32[inside]), rel=1e-9)
    # the extent is the region's, in the snapshot's axes, physical kpc
    expect = np.array([c[0] - half[0], c[0] + half[0], c[1] - half[1], c[1] + half[1]]) * 0.5 / 0.7
    assert np.allclose(p.extent.value, expect)
    # density x pixel volume gives the mass back; surface density x pixel area too
    dens = pipeline.project(snap, field="density", shape=(80, 100), center=list(c),
                            size=list(2 * half), accuracy="fast")
    sd = pipeline.project(snap, field="surface_density", shape=(80, 100), center=list(c),
                          size=list(2 * half), accuracy="fast")
    dx = (p.extent[1] - p.extent[0]) / 100
    dy = (p.extent[3] - p.extent[2]) / 80
    kpc = float(unyt.unyt_quantity(snap.units["length_cm"], "cm").to("kpc").value) * 0.5 / 0.7
    depth = unyt.unyt_quantity(2 * half[2] * kpc, "kpc")
    assert dens.map.units.dimensions == unyt.Unit("Msun/kpc**3").dimensions
    assert np.allclose((dens.map * dx * dy * depth).to("Msun").value, p.map.value, rtol=1e-9, atol=0)
    assert np.allclose((sd.map * dx * dy).to("Msun").value, p.map.value, rtol=1e-9, atol=0)


def test_project_is_the_stages_maps(box, tmp_path):
    """remap -> raster (the workflow's stages) give project's mass map, with a slab remap and a
    region (float32 maps file)."""
    parts, maps = tmp_path / "p.particles", tmp_path / "p.maps.exr"
    scene = tmp_path / "gas.yaml"
    scene.write_text("name: gas\nlayers:\n  - {name: gas, kind: sph, species: gas}\n")
    matrix, region = "3,1,0;2,1,0;0,2,1", ("--center", "100,950,500", "--size", "1500,900,50")
    assert cli.main(["remap", str(box), "--scene", str(scene), "--matrix", matrix, *region,
                     "--out", str(parts)]) == 0
    assert cli.main(["raster", str(parts), "--scene", str(scene), "--shape", "48x80",
                     "--accuracy", "fast", "--out", str(maps)]) == 0
    stage = map_files.read_maps(maps, ["PartType0.mass"])[0]["PartType0.mass"]
    snap = pipeline.open(box)
    p = pipeline.project(snap, field="mass", shape=(48, 80), matrix=matrix,
                         region={"center": [100, 950, 500], "size": [1500, 900, 50]},
                         accuracy="fast")
    unit = code_mass(snap, [1.0])
    assert np.allclose(p.map.value / unit, stage, rtol=1e-6, atol=1e-7 * stage.max())


def test_field_maps_carry_their_units(box):
    """A field's map is its mass-weighted mean in the field's unit: Temperature in K (within
    the particles' range), InternalEnergy in km²/s²; an unknown field name is refused."""
    snap = pipeline.open(box)
    t = pipeline.project(snap, field="Temperature", shape=(32, 32), accuracy="fast")
    assert t.map.units == unyt.Unit("K")
    temps = snap.read(0, "Temperature")
    assert np.nanmin(t.map.value) >= temps.min() * (1 - 1e-9)
    assert np.nanmax(t.map.value) <= temps.max() * (1 + 1e-9)
    u = pipeline.project(snap, field="InternalEnergy", shape=(32, 32), accuracy="fast")
    assert u.map.units.dimensions == unyt.Unit("km**2/s**2").dimensions
    with pytest.raises(pipeline.errors.InputError, match="Metallicity"):
        pipeline.project(snap, field="Metallicity", shape=(8, 8))
    with pytest.raises(pipeline.errors.InputError, match="no particles of type 4"):
        pipeline.project(snap, field="mass", species="stars", shape=(8, 8))


def test_empty_region_is_an_error(tmp_path, capsys):
    """A region with no particles: project refuses it; so does ``pipeline render`` (one line,
    exit 2), instead of an all-black image."""
    few = write_box(tmp_path / "few", n=3, hmax=0.001, seed=1)
    pos = pipeline.open(few).read(0, "Coordinates")
    assert np.all(np.abs(pos - 500.0).max(axis=1) > 10)       # nothing near the region
    with pytest.raises(pipeline.errors.InputError, match="no particles"):
        pipeline.project(few, field="mass", shape=(8, 8), center=[500, 500, 500], radius=1.0)
    out = tmp_path / "x.png"
    status = cli.main(["render", str(few), "--scene", "demo", "--shape", "16x16",
                       "--center", "500,500,500", "--radius", "1", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2 and "no particles in view" in err and not out.exists()
    assert len([line for line in err.splitlines() if line.startswith("error")]) == 1


def test_render_takes_a_scene_name_and_gives_the_maps(box):
    """``pipeline.render(path, scene=name, shape=...)``: the RGB of ``pipeline.render.render``
    with the loaded Scene, and each sph layer's map with units."""
    from pipeline.scene import load
    res = pipeline.render(box, scene="massiveblack", shape=(36, 64), accuracy="fast")
    rgb, maps = res
    ref = pipeline.render.render(box, load("massiveblack"), (36, 64), accuracy="fast")
    assert rgb.shape == (36, 64, 3) and np.array_equal(rgb, ref)
    assert rgb.max() > 0.1
    gas = maps["gas"]
    assert gas.map.units.dimensions == unyt.Unit("Msun/kpc**3").dimensions
    dens = pipeline.project(box, field="density", shape=(36, 64), accuracy="fast")
    assert np.allclose(gas.map.value, dens.map.value, rtol=1e-9, atol=0)
    assert set(res.limits) >= {"gas"}
    # a scene name also works for the stages' function
    assert np.array_equal(pipeline.render.render(box, "massiveblack", (36, 64),
                                                 accuracy="fast"), ref)
