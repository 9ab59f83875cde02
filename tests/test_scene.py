"""Scene files: validation messages naming the key and the allowed values; needs() exactly
minimal (proved by recording what a real snapshot reader is asked for); check() refusals."""
from pathlib import Path

import numpy as np
import pytest

from pipeline import render, scene, snapshot
from pipeline.errors import InputError
from pipeline.remap import Remap

ROOT = Path(__file__).resolve().parent.parent


def sph(**kw):
    return dict({"name": "g", "kind": "sph", "species": "gas"}, **kw)


def bad(doc, match):
    with pytest.raises(InputError, match=match):
        scene.from_dict(doc, where="s.yaml")


@pytest.mark.parametrize("name", ["massiveblack", "e5", "demo"])
def test_shipped_scenes_load(name):
    s = scene.load(ROOT / "config" / "scenes" / f"{name}.yaml")
    assert s.name == name and s.layers
    assert scene.load(name) == s  # a bare name finds config/scenes/<name>.yaml


def test_massiveblack_needs():
    s = scene.load("massiveblack")
    assert s.needs() == {0: ["Coordinates", "SmoothingLength", "Masses", "StarFormationRate"],
                         4: ["Coordinates"], 5: ["Coordinates", "BH_Mass"]}
    assert s.raster_quantities() == {0: ["StarFormationRate"]}
    assert [layer.kind for layer in s.layers] == ["sph", "sph", "points", "circles"]
    assert scene.load("e5").reference_layers()[0].limits.reference == "last"


def test_needs_minimal_for_gas_density():
    s = scene.from_dict({"name": "t", "layers": [sph(), sph(name="t", field="Temperature"),
                                                 {"name": "c", "kind": "circles", "species": "bh",
                                                  "radius": {"by": "fixed", "scale": 4}}]})
    assert s.needs() == {0: ["Coordinates", "SmoothingLength", "Masses", "Temperature"],
                         5: ["Coordinates"]}
    assert s.raster_quantities() == {0: ["Temperature"]}


@pytest.mark.parametrize("doc,match", [
    ({"name": "t", "layers": [sph(colormap="foo")]},
     r"s.yaml: layers\[0\].colormap: unknown colour map 'foo'; choose a matplotlib name .*gaepsi_gas"),
    ({"name": "t", "layers": [sph(), sph(name="h", field="Temprature")]},
     r"layers\[1\].field: unknown value 'Temprature'; choose one of density, Temperature"),
    ({"name": "t", "layers": [sph(kind="pts")]}, r"layers\[0\].kind: unknown value 'pts'; choose one of sph, points, circles"),
    ({"name": "t", "layers": [sph(species="stellar")]}, r"layers\[0\].species: .*gas, dm, stars, bh"),
    ({"name": "t", "layers": [sph(mode="loud")]}, r"layers\[0\].mode: .*simple, intensity"),
    ({"name": "t", "layers": [sph(size=3)]}, r"layers\[0\]\.size: unknown key 'size'; allowed keys: colormap, field"),
    ({"name": "t", "layers": [sph(intensity={"a": 0.6, "b": 0.6})]}, r"layers\[0\].intensity: under-exposure a \(0.6\) must be < over-exposure b"),
    ({"name": "t", "layers": [sph(intensity={"gamma": -0.5})]}, r"layers\[0\].intensity.gamma: must be >= 0 \(got -0.5\)"),
    ({"name": "t", "layers": [sph(limits={"method": "fixed", "vmin": 1})]}, r"layers\[0\].limits: method fixed needs vmin and vmax"),
    ({"name": "t", "layers": [sph(limits={"method": "fixed", "vmin": 5, "vmax": 5})]}, r"vmin \(5\) must be < vmax"),
    ({"name": "t", "layers": [sph(limits={"method": "percentile", "percentiles": [90, 10]})]}, r"limits.percentiles: .*increasing"),
    ({"name": "t", "layers": [sph(limits={"method": "median"})]}, r"limits.method: unknown value 'median'; choose one of extremes, percentile, fixed"),
    ({"name": "t", "layers": [sph(), sph()]}, r"layers\[1\].name: layer name 'g' is used twice"),
    ({"name": "t", "layers": [{"name": "s", "kind": "points", "species": "stars", "color": "blurple"}]}, r"layers\[0\].color: unknown colour 'blurple'"),
    ({"name": "t", "layers": [{"name": "b", "kind": "circles", "species": "bh", "radius": {"by": "area"}}]}, r"layers\[0\].radius.by: .*log_mass, fixed"),
    ({"name": "t", "layers": []}, r"layers: "),
    ({"name": "t"}, r"'layers' is required"),
    ({"name": "t", "layers": [sph()], "colour": 1}, r": colour: unknown key 'colour'; allowed keys: description, layers, name"),
])
def test_schema_errors_name_key_and_allowed_values(doc, match):
    bad(doc, match)


def test_yaml_errors(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("name: t\nlayers: [\n")
    with pytest.raises(InputError, match="s.yaml: not valid YAML"):
        scene.load(path)
    with pytest.raises(InputError, match="no such scene file"):
        scene.load(tmp_path / "nope.yaml")
    path.write_text("name: t\nlayers:\n - {name: g, kind: sph, species: gas, mode: intensity,\n"
                    "    limits: {method: fixed, vmin: 1e-3, vmax: 1e3},\n"
                    "    intensity: {mmin: 1e-8, mmax: 1e-2}}\n")
    assert scene.load(path).layers[0].limits.vmin == 1e-3  # 1e-3 is a number, not a string


# --- a real snapshot, and a recording wrapper around it --------------------------------------

def write_snapshot(path, stars=True, bh=True, sfr=True):
    rng = np.random.default_rng(1)
    n, box = 400, 1000.0
    gas = {"Coordinates": rng.uniform(0, box, (n, 3)).astype(np.float32),
           "Masses": np.full(n, 1e-3, np.float32),
           "SmoothingLength": np.full(n, 80.0, np.float32),
           "InternalEnergy": rng.uniform(10, 1e4, n).astype(np.float32)}
    if sfr:
        gas["StarFormationRate"] = np.where(rng.random(n) < 0.2, rng.random(n), 0).astype(np.float32)
    particles = {0: gas}
    if stars:
        particles[4] = {"Coordinates": rng.uniform(0, box, (50, 3)).astype(np.float32),
                        "Masses": np.full(50, 5e-4, np.float32)}
    if bh:
        particles[5] = {"Coordinates": rng.uniform(0, box, (3, 3)).astype(np.float32),
                        "Masses": np.full(3, 1e-3, np.float32),
                        "BH_Mass": np.array([1e-4, 1e-3, 1e-2], np.float32)}
    header = {"BoxSize": box, "Time": 0.5, "Omega0": 0.3, "OmegaLambda": 0.7, "HubbleParam": 0.7}
    return snapshot.write(path, particles, header, format="hdf5")[0]


class Recorder:
    """A real snapshot object that records every field it is asked for."""

    def __init__(self, snap):
        self._snap, self.reads = snap, []

    def __getattr__(self, name):
        return getattr(self._snap, name)

    def read(self, ptype, name):
        self.reads.append((ptype, name))
        return self._snap.read(ptype, name)


def test_reader_is_asked_for_exactly_needs(tmp_path):
    path = write_snapshot(tmp_path / "snap_000")
    for s in (scene.from_dict({"name": "t", "layers": [sph()]}), scene.load("massiveblack")):
        rec = Recorder(snapshot.open(path))
        empty = s.check(rec)
        particles = render.read_particles(rec, s, Remap(np.eye(3, dtype=int), 1000.0), empty)
        want = {(p, f) for p, fields in s.needs().items() for f in fields}
        assert set(rec.reads) == want and len(rec.reads) == len(want)
        assert set(particles) == set(s.needs())
    # the gas-density scene reads no star, black-hole or star-formation data
    gas_only = scene.from_dict({"name": "t", "layers": [sph()]})
    assert gas_only.needs() == {0: ["Coordinates", "SmoothingLength", "Masses"]}


def test_check_refuses_missing_field_and_warns_on_absent_type(tmp_path, capsys):
    snap = snapshot.open(write_snapshot(tmp_path / "snap_000", stars=False, sfr=False))
    with pytest.raises(InputError, match=r"layers\[1\]: .*no field 'StarFormationRate' for "
                                         r"particle type 0 \(needed by layer 'sfr'\)"):
        scene.load("massiveblack").check(snap)
    s = scene.load("demo")
    assert s.check(snap, where="snap_000") == [4]
    assert "layer 'stars' shows stars (type 4) but the snapshot has none" in capsys.readouterr().err


def test_optional_layers_are_skipped_with_one_line(tmp_path, capsys):
    """``optional: true``: a layer whose field the snapshot lacks is dropped (one line on stderr
    naming layer and field); a required layer keeps check()'s refusal; the stages pass the
    skipped layers on (remap's meta.json, the maps' and layers' attributes)."""
    path = write_snapshot(tmp_path / "snap_000", stars=False, sfr=False)
    snap = snapshot.open(path)
    mb = scene.load("massiveblack")
    assert [l.name for l in mb.layers if l.optional] == ["sfr"]
    served = mb.served(snap, where="snap_000")
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["note: snap_000: optional layer 'sfr' skipped: the snapshot has no "
                   "'StarFormationRate' for gas (type 0)"]
    assert [l.name for l in served.layers] == ["gas", "stars", "bh"]
    assert 0 not in served.raster_quantities() or served.raster_quantities()[0] == []
    assert served.check(snap, where="snap_000") == [4]
    capsys.readouterr()
    full = snapshot.open(write_snapshot(tmp_path / "full" / "snap_000"))
    assert mb.served(full) is mb and capsys.readouterr().err == ""
    bad({"name": "t", "layers": [sph(optional="yes")]}, r"layers\[0\]\.optional")
    # through the stages: remap records the skipped layer, raster/colormap/composite honour it
    from pipeline import cli
    from pipeline.formats import image as images
    parts, maps = tmp_path / "p.particles", tmp_path / "p.maps.exr"
    args = ["--scene", "massiveblack"]
    assert cli.main(["remap", str(path), *args, "--matrix", "1,0,0;0,1,0;0,0,1", "--out", str(parts)]) == 0
    assert scene.skipped_layers(parts) == ["sfr"]
    assert cli.main(["raster", str(parts), *args, "--shape", "16x16", "--out", str(maps)]) == 0
    assert scene.skipped_layers(maps) == ["sfr"]
    layers = tmp_path / "p.layers.exr"
    assert cli.main(["colormap", str(maps), *args, "--out", str(layers)]) == 0
    assert scene.skipped_layers(layers) == ["sfr"]
    png = tmp_path / "p.png"
    assert cli.main(["composite", str(layers), "--particles", str(parts), *args,
                     "--out", str(png)]) == 0
    assert images.read_image(png).max() > 0
