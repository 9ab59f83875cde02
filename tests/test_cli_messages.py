"""The command line as a shell user meets it (issue 26 item 5): negative numbers without '=',
sizes refused before anything is read, empty and out-of-box regions, one-line errors (no
traceback, no usage dump), warnings without their source line, ``inspect --json | head``, a
config typo as one line with the nearest key, the workflow's InputError without Snakemake's
frames, scene paths found from any working directory."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline import cli, snapshot
from pipeline.stages import join_negative_values

ROOT = Path(__file__).resolve().parent.parent
PIPELINE = [sys.executable, "-m", "pipeline"]
BOX = 1000.0


@pytest.fixture(scope="module")
def snap(tmp_path_factory):
    rng = np.random.default_rng(2)
    n = 2000
    gas = {"Coordinates": rng.uniform(0, BOX, (n, 3)).astype(np.float32),
           "Masses": np.ones(n, np.float32),
           "SmoothingLength": rng.uniform(20, 60, n).astype(np.float32),
           "InternalEnergy": np.full(n, 100.0, np.float32)}
    header = {"BoxSize": BOX, "Time": 1.0, "Redshift": 0.0, "HubbleParam": 0.7,
              "Omega0": 0.3, "OmegaLambda": 0.7}
    return snapshot.write(tmp_path_factory.mktemp("cli") / "snap_000", {0: gas}, header,
                          format="gadget2")[0]


def run(*args, cwd=None, timeout=120):
    return subprocess.run([*PIPELINE, *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def one_error_line(stderr: str) -> str:
    lines = [line for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error:")]
    assert len(errors) == 1, stderr
    assert "Traceback" not in stderr and "usage:" not in stderr, stderr
    return errors[0]


def test_negative_numbers_without_equals(snap, tmp_path, capsys):
    """--center and --matrix take values that start with '-' as they are written; a centre
    outside the periodic box is wrapped with a note saying where to."""
    words = ["--center", "-3145,4641,-1698", "--matrix", "-1,0,0;0,-1,0;0,0,1", "--quiet",
             "--shape", "-4x4"]
    takes = {"--center", "--matrix", "--shape"}
    assert join_negative_values(words, takes) == [
        "--center=-3145,4641,-1698", "--matrix=-1,0,0;0,-1,0;0,0,1", "--quiet", "--shape=-4x4"]
    assert join_negative_values(["--center", "-x.hdf5"], takes) == ["--center", "-x.hdf5"]
    out = tmp_path / "neg.png"
    assert cli.main(["render", str(snap), "--scene", "demo", "--shape", "32x32", "--center",
                     "-200,300,-100", "--radius", "150", "--matrix", "-1,0,0;0,-1,0;0,0,1",
                     "--quiet", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert out.exists()
    assert "region centre (-200, 300, -100) lies outside the periodic box [0, 1000); " \
           "wrapped to (800, 300, 900)" in err


@pytest.mark.parametrize("args, expect", [
    (["--shape", "-90x160"], "error: --shape: shape must be NYxNX"),
    (["--shape", "0x10"], "error: --shape: shape must be at least 1x1"),
    (["--shape"], "error: pipeline render: argument --shape: expected one argument"),
    (["--shape", "9x9", "--bits", "12"], "error: pipeline render: argument --bits: invalid choice"),
])
def test_every_error_is_one_line(snap, tmp_path, args, expect):
    res = run("render", snap, "--scene", "demo", "--out", tmp_path / "x.png", *args)
    assert res.returncode == 2
    assert one_error_line(res.stderr).startswith(expect), res.stderr


def test_unknown_command_and_missing_file_are_one_line(tmp_path):
    res = run("rendr")
    assert res.returncode == 2 and "did you mean 'render'" in one_error_line(res.stderr)
    res = run("inspect", tmp_path / "nothing_here")
    assert res.returncode == 2 and "nothing_here" in one_error_line(res.stderr)


def test_sizes_are_refused_before_anything_is_read(snap, tmp_path):
    """A frame larger than the memory available is refused before the snapshot is even
    opened (a missing snapshot: the memory is what is named); pixels 1e6 times taller than
    wide are refused after the header, before any particle is read, with a shape that fits."""
    res = run("render", tmp_path / "no_such_snapshot", "--scene", "demo",
              "--shape", "1000000x1000000", "--out", tmp_path / "x.png")
    line = one_error_line(res.stderr)
    assert res.returncode == 2 and "GiB available" in line and "--shape" in line
    res = run("render", snap, "--scene", "demo", "--shape", "10x10000000", "--out",
              tmp_path / "x.png", timeout=60)
    line = one_error_line(res.stderr)
    assert res.returncode == 2 and "times taller than wide" in line and "10x10" in line
    assert not (tmp_path / "x.png").exists()


def test_inspect_json_into_head_ends_quietly(snap):
    res = subprocess.run(f"{sys.executable} -m pipeline inspect --json {snap} | head -1",
                         shell=True, capture_output=True, text=True, timeout=60)
    assert res.stdout.strip() == "{"
    assert res.stderr == "", res.stderr


def test_warnings_print_without_their_source_line(tmp_path):
    """A snapshot with BoxSize 0 warns (the reader); the warning is one line 'warning: ...'."""
    rng = np.random.default_rng(1)
    gas = {"Coordinates": rng.normal(0, 5.0, (300, 3)).astype(np.float32),
           "Masses": np.ones(300, np.float32),
           "SmoothingLength": np.full(300, 1.0, np.float32),
           "InternalEnergy": np.full(300, 100.0, np.float32)}
    path = snapshot.write(tmp_path / "iso", {0: gas}, {"BoxSize": 0.0, "Time": 1.0},
                          format="hdf5")[0]
    res = run("render", path, "--scene", "demo", "--shape", "16x16", "--quiet", "--out",
              tmp_path / "iso.png")
    assert res.returncode == 0, res.stderr
    warned = [line for line in res.stderr.splitlines() if "BoxSize is 0" in line]
    assert warned and all(line.startswith("warning: ") for line in warned), res.stderr
    assert "UserWarning" not in res.stderr and "warnings.warn" not in res.stderr


def snakemake(cwd, *args, timeout=300):
    return subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"),
                           "-n", "--cores", "1", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


def demo_config(tmp_path, **changes) -> Path:
    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    config.update(changes)
    path = tmp_path / "my.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def test_config_typo_is_one_line_with_the_nearest_key(tmp_path):
    config = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    config["resolutoin"] = config.pop("resolution")
    path = tmp_path / "typo.yaml"
    path.write_text(yaml.safe_dump(config))
    res = snakemake(tmp_path, "--configfile", path)
    assert res.returncode != 0
    line = one_error_line(res.stderr)
    assert "resolutoin" in line and "did you mean 'resolution'?" in line
    assert len(res.stderr.splitlines()) <= 3, res.stderr      # not ~400 lines of schema


def test_workflow_input_error_without_snakemakes_frames(tmp_path):
    path = demo_config(tmp_path, scene="config/scenes/no_such_scene.yaml")
    res = snakemake(tmp_path, "--configfile", path)
    assert res.returncode != 0
    line = one_error_line(res.stderr)
    assert "config: scene: no such scene file" in line
    assert "common.smk" not in res.stderr and 'File "' not in res.stderr


def test_snakefile_from_another_directory_finds_the_scenes(tmp_path):
    """``snakemake -s /path/to/Snakefile`` from elsewhere: the default config and a config's
    relative ``config/scenes/e5.yaml`` are found in the checkout (and beside the config file)."""
    res = snakemake(tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    path = demo_config(tmp_path, scene="config/scenes/e5.yaml")
    res = snakemake(tmp_path, "--configfile", path)
    assert res.returncode == 0, res.stderr[-2000:]
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "mine.yaml").write_text(
        (ROOT / "config" / "scenes" / "demo.yaml").read_text())
    sub = tmp_path / "elsewhere"
    sub.mkdir()
    path = demo_config(tmp_path, scene="scenes/mine.yaml")
    res = snakemake(sub, "--configfile", path)          # beside the config file, not the cwd
    assert res.returncode == 0, res.stderr[-2000:]


def test_workflow_output_folder_error_is_one_line(tmp_path):
    """An output folder that cannot be made: the lock (onstart, pipeline/lock.py) raises an
    InputError, printed as one line naming the folder, without the Snakefile's stack frames."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    path = demo_config(tmp_path, output=str(blocker / "out"))
    res = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"),
                          "--cores", "1", "--configfile", str(path)], capture_output=True,
                         text=True, cwd=tmp_path, timeout=300)
    assert res.returncode != 0
    line = one_error_line(res.stderr)
    assert str(blocker / "out") in line, line
    assert 'File "' not in res.stderr and "Traceback" not in res.stderr, res.stderr[-2000:]


def test_stages_refuse_a_region_with_no_particles(shared_data, tmp_path):
    """The workflow's stages as ``pipeline render`` does: a region placed where the particles
    are not (the real, non-periodic SWIFT Evrard sphere sits at (50, 50, 50)) is one line from
    the raster stage, exit 2, no black maps file; the same region on the sphere rasterises."""
    path = shared_data / "swift_evrard_0008.hdf5"
    for center, ok in (("500,500,500", False), ("50,50,50", True)):
        parts, maps = tmp_path / f"{ok}.particles", tmp_path / f"{ok}.maps.exr"
        res = run("remap", path, "--scene", "e5", "--matrix", "1,0,0;0,1,0;0,0,1", "--center",
                  center, "--size", "1", "--out", parts)
        assert res.returncode == 0, res.stderr
        res = run("raster", parts, "--scene", "e5", "--shape", "32x32", "--out", maps)
        if ok:
            assert res.returncode == 0 and maps.exists(), res.stderr
            continue
        assert res.returncode == 2 and not maps.exists()
        line = one_error_line(res.stderr)
        assert "no particles in view" in line and str(parts) in line and "500.0" in line, line
