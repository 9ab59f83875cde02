"""``--center auto`` / ``region: {center: auto}`` (issue 26 item 4): shrinking spheres from the
densest particle find a synthetic halo's known centre, across the faces of a periodic box and
beside a second, smaller halo; the potential minimum where the file stores Potential; the real
SWIFT galaxy's centre; the centre found is printed; the config and the command line take it."""
from __future__ import annotations

import numpy as np
import pytest

import pipeline
from pipeline import cli, snapshot
from pipeline.errors import InputError
from pipeline.view import Region

BOX = 1000.0


def halo(rng, c, n, scale):
    """A Plummer sphere of n particles around c (scale radius ``scale``), positions mod BOX."""
    u = rng.uniform(0, 1, n)
    r = scale / np.sqrt(u ** (-2.0 / 3.0) - 1.0)
    r = np.minimum(r, 20 * scale)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    return np.mod(c + d * r[:, None], BOX), r


def write_halos(path, c_main, c_small, potential=None, fmt="gadget2", seed=5):
    rng = np.random.default_rng(seed)
    p1, r1 = halo(rng, np.array(c_main), 6000, 10.0)
    p2, r2 = halo(rng, np.array(c_small), 1500, 5.0)
    bg = rng.uniform(0, BOX, (3000, 3))
    pos = np.concatenate([p1, p2, bg])
    # a density the code would have written: Plummer profiles, plus the background's
    rho = np.concatenate([(1 + (r1 / 10.0) ** 2) ** -2.5 * 6000 / 10.0 ** 3,
                          (1 + (r2 / 5.0) ** 2) ** -2.5 * 1500 / 5.0 ** 3,
                          np.full(3000, 3000 / BOX ** 3)])
    n = len(pos)
    gas = {"Coordinates": pos.astype(np.float32), "Masses": np.ones(n, np.float32),
           "SmoothingLength": (np.cbrt(40 / rho)).astype(np.float32),
           "InternalEnergy": np.full(n, 100.0, np.float32)}
    if potential is not None:
        d = pos - np.array(potential)
        d -= BOX * np.round(d / BOX)
        gas["Potential"] = (-1.0 / np.sqrt((d ** 2).sum(axis=1) + 4.0)).astype(np.float32)
    header = {"BoxSize": BOX, "Time": 1.0, "Redshift": 0.0, "HubbleParam": 0.7,
              "Omega0": 0.3, "OmegaLambda": 0.7}
    return snapshot.write(path, {0: gas}, header, format=fmt)[0]


def periodic_distance(a, b):
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    d -= BOX * np.round(d / BOX)
    return float(np.linalg.norm(d))


def test_shrinking_spheres_find_the_main_halo_across_the_box_faces(tmp_path):
    """The main halo sits on a corner of the box (its particles on both sides of three faces);
    a smaller one elsewhere. Shrinking spheres find the main one's centre to a fraction of its
    scale radius (10)."""
    c_main, c_small = (995.0, 3.0, 998.0), (300.0, 600.0, 400.0)
    snap = pipeline.open(write_halos(tmp_path / "h", c_main, c_small))
    found = pipeline.find_center(snap)
    assert found.method == "shrinking spheres"
    assert periodic_distance(found.position, c_main) < 1.0, found
    assert all(0 <= v < BOX for v in found.position)
    # the smaller halo's peak alone, were it the densest, is found too
    snap2 = pipeline.open(write_halos(tmp_path / "h2", c_small, c_main, seed=6))
    assert periodic_distance(pipeline.find_center(snap2).position, c_small) < 1.0


def test_potential_minimum_where_the_file_has_potential(tmp_path):
    """With a Potential field the centre is the position of its lowest value (here a well put
    away from the density peak, so the rule used shows)."""
    well = (100.0, 200.0, 300.0)
    path = write_halos(tmp_path / "p", (500.0, 500.0, 500.0), (800, 800, 800), potential=well,
                       fmt="hdf5")
    snap = pipeline.open(path)
    assert "Potential" in snap.stored(0)
    found = pipeline.find_center(snap)
    k = int(np.argmin(snap.read(0, "Potential")))
    assert found.method == "potential minimum"
    assert np.array_equal(found.position, snap.read(0, "Coordinates")[k].astype(np.float64))
    pos = snap.read(0, "Coordinates")
    nearest = min(periodic_distance(q, well) for q in pos)
    assert periodic_distance(found.position, well) == pytest.approx(nearest)   # the well's bottom
    # shrinking spheres may still be asked for
    assert periodic_distance(pipeline.find_center(snap, "shrinking").position,
                             (500, 500, 500)) < 1.0
    with pytest.raises(InputError, match="Potential"):
        pipeline.find_center(pipeline.open(write_halos(tmp_path / "q", (1, 2, 3), (4, 5, 6))),
                             "potential")


def test_the_real_swift_galaxy(shared_data):
    """swift_mw_galaxy.hdf5 (equal h for all gas: no density peak to start from, so the
    centre of mass): the centre is within 0.3 kpc of the centre of mass of the stars inside
    5 kpc of it (the disc's own centre)."""
    snap = pipeline.open(shared_data / "swift_mw_galaxy.hdf5")
    found = pipeline.find_center(snap)
    c = np.asarray(found.position)
    stars = snap.read(4, "Coordinates").astype(np.float64)
    near = np.linalg.norm(stars - c, axis=1) < 5.0
    assert near.sum() > 500
    com = np.average(stars[near], axis=0, weights=snap.read(4, "Masses")[near])
    assert np.linalg.norm(com - c) < 0.3, (c, com)


def test_command_line_and_config_take_auto(tmp_path, capsys):
    """``pipeline render --center auto`` prints the centre found and frames the halo (its
    mass on the map's middle); the config's region: {center: auto} parses and reaches the
    remap jobs as --center auto; a misspelt auto is one line naming the key."""
    c_main = (995.0, 3.0, 998.0)
    path = write_halos(tmp_path / "h", c_main, (300.0, 600.0, 400.0))
    out = tmp_path / "auto.png"
    assert cli.main(["render", str(path), "--scene", "demo", "--shape", "64x64", "--center",
                     "auto", "--radius", "40", "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "centre (" in err and "by shrinking spheres" in err
    p = pipeline.project(path, field="mass", shape=(64, 64), center="auto", radius=40)
    m = p.map.value
    assert m[24:40, 24:40].sum() > 0.5 * m.sum()            # the halo is in the middle
    from pipeline.plan import region_of
    region, opts = region_of({"region": {"center": "auto", "radius": 40}})
    assert region.auto and opts == "--center auto --size 80.0,80.0,80.0"
    with pytest.raises(InputError, match="region.center"):
        Region.parse({"center": "atuo"})
    from pipeline.configcheck import validate
    from pipeline.scene import ROOT
    import yaml
    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    config["region"] = {"center": "auto", "radius": 40}
    validate(config, ROOT / "workflow" / "schemas" / "config.schema.yaml")
