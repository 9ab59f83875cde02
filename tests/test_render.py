"""The stage commands limits → colormap → composite, the render command end to end on a
synthetic snapshot, OIIO output (PNG/TIFF, 8/16 bit, readable by oiiotool), bad input refused."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli, scene
from pipeline.formats import image as images
from pipeline.formats import layers as layer_files, maps as map_files
from test_scene import write_snapshot

ROOT = Path(__file__).resolve().parent.parent
OIIOTOOL = shutil.which("oiiotool") or str(Path(sys.executable).parent / "oiiotool")


def pipeline(*args):
    return cli.main([str(a) for a in args])


def fake_maps(path, ny=48, nx=64, seed=0):
    """Raster-stage maps as docs/stages.md says: PartType0.mass and means, NaN where M = 0."""
    rng = np.random.default_rng(seed)
    mass = rng.lognormal(-6, 1.5, (ny, nx))
    mass[:3] = 0
    sfr = np.where(rng.random((ny, nx)) < 0.2, rng.lognormal(-3, 1, (ny, nx)), 0.0)
    sfr[mass == 0] = np.nan
    map_files.write_maps(path, {"PartType0.mass": mass, "PartType0.StarFormationRate": sfr},
                      attributes={"extent": [0.0, 1000.0, 0.0, 750.0],
                                  "sides": [1000.0, 750.0, 1000.0], "redshift": 0.5, "time": 0.66})
    return mass, sfr


def oiio_info(path):
    out = subprocess.run([OIIOTOOL, "--info", "-v", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_stage_commands(tmp_path):
    maps = tmp_path / "snap_000.maps.exr"
    mass, sfr = fake_maps(maps)
    fake_maps(tmp_path / "snap_001.maps.exr", seed=1)
    # limits: every sph layer's limits by its rule; several maps give the envelope
    assert pipeline("limits", maps, tmp_path / "snap_001.maps.exr", "--scene", "massiveblack",
                    "--out", tmp_path / "limits.json") == 0
    limits = json.loads((tmp_path / "limits.json").read_text())
    assert set(limits) == {"gas", "sfr"} and limits["gas"]["vmin"] < limits["gas"]["vmax"]
    # colormap: uint16 RGBA planes per sph layer (never float RGBA)
    assert pipeline("colormap", maps, "--scene", "massiveblack", "--limits", tmp_path / "limits.json",
                    "--out", tmp_path / "snap_000.layers") == 0
    layers, meta = layer_files.read_layers(tmp_path / "snap_000.layers")
    assert sorted(layers) == ["gas", "sfr"]
    assert all(a.dtype == np.uint16 and a.shape == (48, 64, 4) for a in layers.values())
    layers = {name: plane[:] for name, plane in layers.items()}
    assert np.all(layers["gas"][:3, :, 3] == 0)                         # no mass: transparent
    assert np.all(layers["sfr"][np.nan_to_num(sfr) == 0][:, 3] == 0)    # no SFR: transparent
    assert "extent" in meta["attributes"] and set(meta["limits"]) == {"gas", "sfr"}
    # composite: needs the particles for the point layers
    parts = tmp_path / "snap_000.particles"
    (parts / "PartType4").mkdir(parents=True)
    (parts / "PartType5").mkdir()
    np.save(parts / "PartType4" / "Coordinates.npy", np.array([[507.8125, 382.8125, 1.0]]))
    np.save(parts / "PartType5" / "Coordinates.npy", np.array([[200.0, 200.0, 1.0]]))
    np.save(parts / "PartType5" / "BH_Mass.npy", np.array([1e-3]))
    (parts / "meta.json").write_text(json.dumps({"extent": [0, 1000, 0, 750],
                                                 "counts": {"0": 0, "4": 1, "5": 1}}))
    for out, bits in (("f.png", 8), ("f16.png", 16), ("f.tif", 16)):
        assert pipeline("composite", tmp_path / "snap_000.layers", "--particles", parts,
                        "--scene", "massiveblack", "--bits", bits, "--out", tmp_path / out) == 0
        info = " ".join(oiio_info(tmp_path / out).split())
        assert "64 x 48, 3 channel" in info and ("uint16" if bits == 16 else "uint8") in info
    frame = images.read_image(tmp_path / "f.png").astype(float) / 255
    assert np.all(frame[24, 32] >= 0.8 - 1 / 255)              # the white star, centred on pixel (32, 24), opacity 0.8
    green = frame[..., 1] - frame[..., 0]
    assert green.max() > 0.5                                        # the green black-hole ring
    assert np.all(frame[:3].sum(axis=2) <= np.max(frame[3:].sum(axis=2)))
    # composite refuses point layers without particles
    assert pipeline("composite", tmp_path / "snap_000.layers", "--scene", "massiveblack",
                    "--out", tmp_path / "x.png") == 2
    assert not (tmp_path / "x.png").exists()


def test_render_end_to_end(tmp_path, capsys):
    snap = write_snapshot(tmp_path / "snap_000")
    out = tmp_path / "render.png"
    assert pipeline("render", snap, "--scene", "massiveblack", "--shape", "60x80",
                    "--out", out) == 0
    err = capsys.readouterr().err
    assert "render: rasterised" in err and "render: wrote" in err
    assert "80 x 60, 3 channel" in " ".join(oiio_info(out).split())
    img = images.read_image(out)
    assert img.shape == (60, 80, 3) and img.max() > 0
    # the same render in 16-bit TIFF
    assert pipeline("render", snap, "--scene", "massiveblack", "--shape", "60x80", "--bits", "16",
                    "--quiet", "--out", tmp_path / "render.tif") == 0
    img16 = images.read_image(tmp_path / "render.tif")
    assert img16.dtype == np.uint16
    assert np.abs(img16.astype(float) / 65535 - img.astype(float) / 255).max() <= 1.5 / 255 + 1e-6  # 8 bits: dithered, within 1.5 steps


def test_render_refuses_bad_input_before_work(tmp_path, capsys):
    snap = write_snapshot(tmp_path / "snap_000", sfr=False)
    out = tmp_path / "x.png"
    required = tmp_path / "sfr.yaml"         # massiveblack's sfr layer is optional; this one is not
    required.write_text("name: sfr\nlayers:\n  - {name: sfr, kind: sph, species: gas, "
                        "field: StarFormationRate}\n")
    assert pipeline("render", snap, "--scene", required, "--shape", "60x80", "--out", out) == 2
    assert "no field 'StarFormationRate'" in capsys.readouterr().err
    assert pipeline("render", snap, "--scene", "e5", "--shape", "60by80", "--out", out) == 2
    assert "shape must be NYxNX" in capsys.readouterr().err
    assert pipeline("render", snap, "--scene", "e5", "--shape", "6x8", "--out", tmp_path / "x.jpg") == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: b\nlayers:\n  - {name: g, kind: sph, species: gas, colormap: nope}\n")
    assert pipeline("render", snap, "--scene", bad, "--shape", "6x8", "--out", out) == 2
    assert "layers[0].colormap: unknown colour map 'nope'" in capsys.readouterr().err
    assert not out.exists()


def test_reference_limits_fix_the_normalisation(tmp_path):
    """e5 takes its limits from a reference snapshot: with --limits-from itself the frame is the
    frame's own; the limits file of `pipeline limits` on the same maps gives the same bytes."""
    snap = write_snapshot(tmp_path / "snap_000")
    own, ref = tmp_path / "own.png", tmp_path / "ref.png"
    assert pipeline("render", snap, "--scene", "e5", "--shape", "40x40", "--quiet", "--out", own) == 0
    assert pipeline("render", snap, "--scene", "e5", "--shape", "40x40", "--quiet",
                    "--limits-from", snap, "--out", ref) == 0
    assert images.read_image(own).tobytes() == images.read_image(ref).tobytes()
    limits = tmp_path / "limits.json"
    from pipeline.render import reference_limits
    lim = reference_limits(snap, scene.load("e5"), (40, 40))
    lim["gas"]["vmax"] *= 100.0  # a reference with a larger range darkens this frame
    limits.write_text(json.dumps(lim))
    assert pipeline("render", snap, "--scene", "e5", "--shape", "40x40", "--quiet",
                    "--limits", limits, "--out", tmp_path / "dim.png") == 0
    assert images.read_image(tmp_path / "dim.png").sum() < images.read_image(own).sum()


def test_render_real_gadget_ics(shared_data, tmp_path, capsys):
    """Real GADGET-2 ICs (format 1, BoxSize 0 in the header, no smoothing lengths): the demo
    scene renders its gas; stars and black holes, absent from ICs, give warnings and empty layers."""
    out = tmp_path / "ics.png"
    assert pipeline("render", shared_data / "lcdm_gas_littleendian.dat", "--scene", "demo",
                    "--shape", "48x48", "--box", "50000", "--out", out) == 0
    err = capsys.readouterr().err
    assert "layer 'stars' shows stars (type 4) but the snapshot has none" in err
    assert "layer 'bh' shows bh (type 5)" in err
    img = images.read_image(out)
    assert img.shape == (48, 48, 3) and img.max() > 100
    # massiveblack's sfr layer is optional: skipped with one line on files without SFR
    assert pipeline("render", shared_data / "lcdm_gas_littleendian.dat", "--scene", "massiveblack",
                    "--shape", "48x48", "--box", "50000", "--out", tmp_path / "x.png") == 0
    err = capsys.readouterr().err
    assert err.count("optional layer 'sfr' skipped: the snapshot has no 'StarFormationRate'") == 1
    # a field a required layer needs is refused before any heavy work
    required = tmp_path / "sfr.yaml"
    required.write_text("name: sfr\nlayers:\n  - {name: sfr, kind: sph, species: gas, "
                        "field: StarFormationRate}\n")
    assert pipeline("render", shared_data / "lcdm_gas_littleendian.dat", "--scene", required,
                    "--shape", "48x48", "--box", "50000", "--out", tmp_path / "y.png") == 2
    assert "no field 'StarFormationRate' for particle type 0" in capsys.readouterr().err


def test_stages_agree_with_render(tmp_path):
    """remap → raster → limits → colormap → composite through files gives the frame that
    render gives in memory (up to the float32 of the EXR maps)."""
    snap = write_snapshot(tmp_path / "snap_000")
    args = ("--scene", "massiveblack")
    parts, maps = tmp_path / "snap_000.particles", tmp_path / "snap_000.maps.exr"
    assert pipeline("remap", snap, *args, "--matrix", "1,0,0;0,1,0;0,0,1", "--out", parts) == 0
    assert pipeline("raster", parts, *args, "--shape", "36x40", "--out", maps) == 0
    assert pipeline("limits", maps, *args, "--out", tmp_path / "limits.json") == 0
    assert pipeline("colormap", maps, *args, "--limits", tmp_path / "limits.json",
                    "--out", tmp_path / "layers") == 0
    assert pipeline("composite", tmp_path / "layers", "--particles", parts, *args,
                    "--out", tmp_path / "stages.png") == 0
    assert pipeline("render", snap, *args, "--shape", "36x40", "--quiet",
                    "--out", tmp_path / "render.png") == 0
    a = images.read_image(tmp_path / "stages.png").astype(int)
    b = images.read_image(tmp_path / "render.png").astype(int)
    assert a.shape == b.shape == (36, 40, 3) and b.max() > 0
    assert np.abs(a - b).max() <= 2


def test_render_synthetic_universe_reads_only_needs(tmp_path, monkeypatch, capsys):
    """On the synthetic universe: the render command asks the reader for exactly the scene's
    needs — a gas-density scene no star, black-hole or SFR data — and an early snapshot with
    no stars or black holes yet renders with those layers empty."""
    from pipeline import snapshot, synthetic
    from test_scene import Recorder
    mb = scene.load("massiveblack")
    first, last = synthetic.universe(tmp_path / "u", mb.needs(), n=16, snapshots=2, workers=1)
    recorders = []
    real_open = snapshot.open

    def recording_open(path, **kw):
        recorders.append(Recorder(real_open(path, **kw)))
        return recorders[-1]

    monkeypatch.setattr(snapshot, "open", recording_open)
    assert pipeline("render", last, "--scene", "e5", "--shape", "32x32", "--quiet",
                    "--out", tmp_path / "e5.png") == 0
    assert sorted(recorders[-1].reads) == sorted((0, f) for f in ["Coordinates", "SmoothingLength", "Masses"])
    assert pipeline("render", last, "--scene", "massiveblack", "--shape", "32x32", "--quiet",
                    "--out", tmp_path / "mb.png") == 0
    assert sorted(recorders[-1].reads) == sorted((p, f) for p, fs in mb.needs().items() for f in fs)
    capsys.readouterr()
    assert pipeline("render", first, "--scene", "massiveblack", "--shape", "32x32", "--quiet",
                    "--out", tmp_path / "early.png") == 0
    assert "layer 'stars' shows stars (type 4) but the snapshot has none" in capsys.readouterr().err
    assert {p for p, _ in recorders[-1].reads} == {0}
    for name in ("e5", "mb", "early"):
        assert images.read_image(tmp_path / f"{name}.png").max() > 0
