"""The simulation's own SPH kernel through the stages: remap records the snapshot's kernel in
meta.json, raster uses it (or --kernel), render/huge take --kernel, the config's ``kernel:`` key
reaches the workflow's commands; bad names are InputErrors naming where they came from."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli, kernel
from pipeline.formats import image as images
from pipeline.formats import maps as map_files
from pipeline.errors import InputError
from test_scene import write_snapshot

ROOT = Path(__file__).resolve().parent.parent


def pipeline(*args):
    return cli.main([str(a) for a in args])


def test_of_snapshot_prefers_the_override_then_the_file():
    class Snap:
        path = "snap.hdf5"
        kernel = "Wendland C4"

    assert kernel.of_snapshot(Snap()) == "wendland4"
    assert kernel.of_snapshot(Snap(), "quintic") == "quintic"
    assert kernel.of_snapshot(object()) == "cubic"            # a file that names no kernel
    Snap.kernel = "Gaussian"
    with pytest.raises(InputError, match="snap.hdf5: kernel"):
        kernel.of_snapshot(Snap())
    with pytest.raises(InputError, match="--kernel"):
        kernel.of_snapshot(Snap(), "gauss")


def test_raster_stage_takes_the_kernel_of_meta_json_or_the_flag(tmp_path, capsys):
    snap = write_snapshot(tmp_path / "snap_000")
    parts = tmp_path / "snap_000.particles"
    assert pipeline("remap", snap, "--scene", "massiveblack", "--matrix", "1,0,0;0,1,0;0,0,1",
                    "--out", parts) == 0
    meta = json.loads((parts / "meta.json").read_text())
    assert meta["kernel"] == "cubic"                  # GADGET files name none: the default

    def raster(name, *extra):
        out = tmp_path / f"{name}.maps.exr"
        assert pipeline("raster", parts, "--fields", "PartType0", "--shape", "24x24", *extra,
                        "--out", out) == 0
        maps, attrs = map_files.read_maps(out)
        return maps["PartType0.mass"], json.loads(attrs["kernel"])

    cubic, k0 = raster("cubic")
    c6, k1 = raster("c6", "--kernel", "wendland6")
    assert (k0, k1) == ("cubic", "wendland6")
    assert np.abs(c6 - cubic).sum() > 1e-3 * cubic.sum()
    meta["kernel"] = "Wendland C6"                             # as SWIFT names it
    (parts / "meta.json").write_text(json.dumps(meta))
    from_meta, k2 = raster("meta")
    assert k2 == "wendland6" and np.array_equal(from_meta, c6)
    meta["kernel"] = "spline"
    (parts / "meta.json").write_text(json.dumps(meta))
    assert pipeline("raster", parts, "--fields", "PartType0", "--shape", "24x24",
                    "--out", tmp_path / "bad.exr") != 0
    assert "meta.json: kernel" in capsys.readouterr().err


def test_render_kernel_flag(tmp_path, capsys):
    snap = write_snapshot(tmp_path / "snap_000")
    out = {}
    for name in ("cubic", "wendland2"):
        path = tmp_path / f"{name}.png"
        assert pipeline("render", snap, "--scene", "massiveblack", "--shape", "32x32", "--quiet",
                        "--kernel", name, "--out", path) == 0
        out[name] = images.read_image(path).astype(int)
    default = tmp_path / "default.png"
    assert pipeline("render", snap, "--scene", "massiveblack", "--shape", "32x32", "--quiet",
                    "--out", default) == 0
    assert np.array_equal(images.read_image(default).astype(int), out["cubic"])
    assert np.abs(out["wendland2"] - out["cubic"]).max() > 0
    assert pipeline("render", snap, "--scene", "massiveblack", "--shape", "32x32", "--quiet",
                    "--kernel", "gauss", "--out", tmp_path / "bad.png") != 0
    assert "--kernel" in capsys.readouterr().err


def test_config_kernel_key(tmp_path):
    import yaml
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    schema = str(ROOT / "workflow" / "schemas" / "config.schema.yaml")
    config = {"synthetic": {}}
    validate(config, schema)
    assert config["kernel"] is None                    # the snapshot's own
    for name in kernel.NAMES:
        validate({"synthetic": {}, "kernel": name}, schema)
    with pytest.raises(WorkflowError, match="gauss"):
        validate({"synthetic": {}, "kernel": "gauss"}, schema)
    shipped = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    assert "kernel" in shipped and shipped["kernel"] in (None, *kernel.NAMES)


def test_workflow_passes_the_config_kernel(tmp_path):
    """A dry run prints the raster commands with --kernel when the config sets one (null, the
    default, passes none: remap's meta.json then carries the snapshot's own)."""
    from test_workflow_util import small_config, snakemake

    configfile = small_config(tmp_path, snapshots=1, width=64, kernel="wendland4")
    proc = snakemake(tmp_path, configfile, "-n", "-p")
    assert proc.returncode == 0, proc.stdout[-3000:]
    raster = [line for line in proc.stdout.splitlines()
              if line.startswith("Shell command: pipeline raster")]
    assert raster and all("--kernel wendland4" in line for line in raster), proc.stdout[-3000:]
