"""Fault suite, I/O errors (issue 27; docs/reliability.md, "I/O errors"): every stage writing its
output into a folder where it cannot -- a full file system (a small tmpfs filled to a random
level, so that the space runs out at a random point of the write), a read-only one, a folder this
user may not write (the command run as nobody), a file where a folder should be -- ends with one
line ``error: <file>: <cause>`` (exit status 2), no traceback, and leaves no temporary name.
Mounting needs root (CI runs as root); elsewhere those cases skip, saying so."""
from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from faults_util import SEED, TRIES, record, temp_leftovers
from test_workflow_util import SCENE

pytestmark = [pytest.mark.faults, pytest.mark.slow]

PIPELINE = str(Path(sys.executable).with_name("pipeline"))
CAUSES = {"full": "no space left on device", "read-only": "read-only file system",
          "not writable": "permission denied", "a file above": "not a directory"}


def _run(argv, prefix=(), **kwargs):
    return subprocess.run([*prefix, PIPELINE, *map(str, argv)], capture_output=True, text=True, timeout=300,
                          **kwargs)


# root, without the capabilities that pass over permissions: a folder of another user's stays closed
AS_ANOTHER = ["setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner", "--"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """One frame's inputs of every stage, made in an ordinary folder."""
    base = tmp_path_factory.mktemp("io")
    steps = [["synth", "--out", base / "snaps", "--n", "16", "--snapshots", "1", "--seed", "3"],
             ["remap", base / "snaps" / "snap_000", "--scene", SCENE, "--matrix", "3,1,0;2,1,0;0,2,1",
              "--out", base / "s.particles"],
             ["raster", base / "s.particles", "--scene", SCENE, "--shape", "360x640", "--out", base / "s.maps.exr"],
             ["colormap", base / "s.maps.exr", "--scene", SCENE, "--out", base / "s.layers"],
             ["composite", base / "s.layers", "--particles", base / "s.particles", "--scene", SCENE,
              "--out", base / "s.png"]]
    for argv in steps:
        proc = _run(argv)
        assert proc.returncode == 0, proc.stderr
    return base


def stages(base: Path, out: Path) -> dict[str, list]:
    """Each stage's command with its output in ``out``."""
    return {
        "remap": ["remap", base / "snaps" / "snap_000", "--scene", SCENE, "--matrix", "3,1,0;2,1,0;0,2,1",
                  "--out", out / "s.particles"],
        "raster": ["raster", base / "s.particles", "--scene", SCENE, "--shape", "360x640",
                   "--out", out / "s.maps.exr"],
        "colormap": ["colormap", base / "s.maps.exr", "--scene", SCENE, "--out", out / "s.layers"],
        "composite": ["composite", base / "s.layers", "--particles", base / "s.particles", "--scene", SCENE,
                      "--out", out / "s.png"],
        "pyramid": ["pyramid", base / "s.png", "--out", out / "s.dzi"],
    }


@pytest.fixture
def mount(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root (CI runs as root)")
    mounted = []

    def make(name, options):
        point = tmp_path / name
        point.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(point)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
        mounted.append(point)
        return point

    yield make
    for point in mounted:
        subprocess.run(["umount", "-l", str(point)])


def _check(case, stage, proc, folder, expect, where):
    err = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, f"{case} {stage} {where}: rc {proc.returncode}\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr, f"{case} {stage} {where}:\n{proc.stderr[-3000:]}"
    last = err[-1]
    assert last.startswith(f"error: {folder}") and expect in last, f"{case} {stage} {where}: {last}"
    return last


def test_a_full_disk_is_one_line_naming_the_file(inputs, mount):
    rng = random.Random(f"{SEED}-full")
    outcomes = []
    for i in range(TRIES):
        for stage in stages(inputs, Path("/")):
            folder = mount(f"full{i}{stage}", "size=512k")
            (folder / "filler").write_bytes(b"\0" * rng.randrange(256 << 10, 500 << 10))   # a random level
            argv = stages(inputs, folder)[stage]
            proc = _run(argv)
            if proc.returncode == 0:             # it fitted: nothing to say (rare: outputs are > 50 kB)
                outcomes.append("fitted")
                continue
            line = _check("full", stage, proc, folder, CAUSES["full"], f"try {i} seed {SEED}")
            assert not temp_leftovers(folder), temp_leftovers(folder)
            record(f"disk full: {stage}", "random fill", line.split(": ", 2)[-1][:40] + "; one line, no temp left")
            outcomes.append(line)
    assert sum(o != "fitted" for o in outcomes) >= TRIES * 4


def test_read_only_not_writable_and_a_file_above(inputs, mount, tmp_path):
    rng = random.Random(f"{SEED}-ro")
    ro = mount("ro", "ro,size=64k")
    closed = tmp_path / "closed"
    closed.mkdir(mode=0o755)
    os.chown(closed, 65534, 65534)               # nobody's, 0755: not writable by the command
    afile = tmp_path / "afile"
    afile.write_text("a file where the output folder should be")
    for i in range(TRIES):
        for case, folder, kwargs in (("read-only", ro, {}),
                                     ("not writable", closed, {"prefix": AS_ANOTHER}),
                                     ("a file above", afile / "sub", {})):
            stage = rng.choice(sorted(stages(inputs, folder)))
            if case == "not writable" and not shutil.which("setpriv"):
                pytest.skip("no setpriv here to drop the capabilities that pass over permissions")
            proc = _run(stages(inputs, folder)[stage], **kwargs)
            line = _check(case, stage, proc, folder, CAUSES[case], f"try {i} seed {SEED}")
            record(f"{case}: {stage}", "at the first write", line.split(": ", 2)[-1][:40] + "; one line")
    assert not temp_leftovers(closed)
