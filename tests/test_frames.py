"""Config ``frames`` (issue 22): frames between snapshots planned as their own chains from a temp
interpolated snapshot, labelled with their own redshift and time, the reference frame and the
colour limits unchanged; the plan's refusals name the key."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pipeline.errors import InputError
from pipeline.plan import Plan, interpolated_name, plan_frames
from test_workflow_util import ROOT, SCENE, small_config, snakemake, started_jobs

SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"


def _config(**keys) -> dict:
    from snakemake.utils import validate
    config = {"scene": SCENE, "remap": {"matrix": "1,0,0;0,1,0;0,0,1"}, "resolution": {"width": 64},
              "timemachine": {"video_width": 64, "video_height": 64}, **keys}
    validate(config, str(SCHEMA))
    return config


@pytest.fixture(scope="module")
def snaps(tmp_path_factory):
    """Four HDF5 snapshots uniform in a from z = 3 to 0 (a = 0.25, 0.5, 0.75, 1)."""
    base = tmp_path_factory.mktemp("frames")
    subprocess.run([sys.executable, "-m", "pipeline", "synth", "--out", str(base), "--scene", SCENE,
                    "--n", "8", "--snapshots", "4", "--format", "hdf5", "--velocities"],
                   check=True, capture_output=True, cwd=ROOT)
    return sorted(str(p) for p in base.glob("snap_*.hdf5"))


def test_between_plans_n_frames_per_pair_as_their_own_chains(snaps, tmp_path):
    plan = Plan(_config(output=str(tmp_path), snapshots=snaps, frames={"between": 2}))
    assert plan.names == ["snap_000", "snap_000_i001", "snap_000_i002", "snap_001", "snap_001_i001",
                          "snap_001_i002", "snap_002", "snap_002_i001", "snap_002_i002", "snap_003"]
    assert plan.snapshot_names == ["snap_000", "snap_001", "snap_002", "snap_003"]
    f = plan.frames["snap_001_i002"]
    assert f.pair == ("snap_001", "snap_002") and f.fraction == pytest.approx(2 / 3) and f.spacing == "log_a"
    assert plan.snapshots["snap_001_i002"] == f"{tmp_path}/work/snap_001_i002.snapshot.hdf5"
    assert plan.snapshot_input("snap_001_i002") == [plan.snapshots["snap_001_i002"]]
    assert plan.interpolate_input("snap_001_i002") == plan.snapshot_files["snap_001"] + plan.snapshot_files["snap_002"]
    assert plan.reference == "snap_003"             # the scene's `last`: the last snapshot, as before


def test_count_spaces_frames_in_log_a_a_or_time(snaps, tmp_path):
    a = np.array([0.25, 0.5, 0.75, 1.0])
    for spacing, coordinate in (("log_a", np.log(a)), ("a", a)):
        plan = Plan(_config(output=str(tmp_path), snapshots=snaps, frames={"count": 7, "spacing": spacing}))
        assert len(plan.names) == 7 and plan.names[0] == "snap_000" and plan.names[-1] == "snap_003"
        for q, name in enumerate(plan.names):
            target = coordinate[0] + (coordinate[-1] - coordinate[0]) * q / 6
            f = plan.frames[name]
            if f.pair is None:
                assert coordinate[plan.snapshot_names.index(name)] == pytest.approx(target)
                continue
            i = plan.snapshot_names.index(f.pair[0])
            assert coordinate[i] + f.fraction * (coordinate[i + 1] - coordinate[i]) == pytest.approx(target)
    # spacing a with 7 frames over a = 0.25 ... 1 in steps of 0.125: every snapshot is a frame
    plan = Plan(_config(output=str(tmp_path), snapshots=snaps, frames={"count": 7, "spacing": "a"}))
    assert [n for n in plan.names if not plan.frames[n].pair] == plan.snapshot_names
    plan = Plan(_config(output=str(tmp_path), snapshots=snaps, frames={"count": 4, "spacing": "a"}))
    assert plan.names == plan.snapshot_names and not plan.interpolated
    plan = Plan(_config(output=str(tmp_path), snapshots=snaps, frames={"count": 5, "spacing": "time"}))
    assert len(plan.names) == 5 and all(0 < plan.frames[n].fraction < 1 for n in plan.interpolated)


def test_plan_frames_names_do_not_clash():
    with pytest.raises(InputError, match="name of a snapshot"):
        plan_frames({"between": 1}, ["snap", interpolated_name("snap", 1), "x"])


@pytest.mark.parametrize("frames, where", [
    ({"count": 5}, "config: frames.count"),
])
def test_count_needs_the_headers(tmp_path, frames, where):
    config = _config(output=str(tmp_path), snapshots=["a", "b"], frames=frames,
                     plan={"without_files": True, "header": {"BoxSize": 100.0}})
    with pytest.raises(InputError, match=where):
        Plan(config)
    plan = Plan(dict(config, frames={"between": 3}))          # between plans without the files
    assert len(plan.names) == 5 and plan.snapshot_input("a_i001") == [plan.snapshots["a_i001"]]
    assert plan.interpolate_input("a_i001") == []


def test_snapshots_out_of_time_order_are_refused(snaps, tmp_path):
    with pytest.raises(InputError, match=r"config: snapshots\[1\]") as err:
        Plan(_config(output=str(tmp_path), snapshots=[snaps[1], snaps[0]], frames={"between": 1}))
    assert "time order" in str(err.value)


@pytest.mark.parametrize("frames", [{}, {"between": -1}, {"count": 1}, {"between": 1, "count": 3},
                                    {"count": 3, "spacing": "redshift"}, {"between": 1, "every": 2}])
def test_schema_refuses_bad_frames(frames):
    from snakemake.exceptions import WorkflowError
    with pytest.raises(WorkflowError):
        _config(output="out", snapshots=["a", "b"], frames=frames)


def test_non_cosmological_runs_space_in_time(shared_data, tmp_path):
    files = [str(shared_data / f"swift_evrard_000{k}.hdf5") for k in (0, 4, 8)]
    with pytest.raises(InputError, match="spacing: time"):
        Plan(_config(output=str(tmp_path), snapshots=files, frames={"count": 5}, region={"size": [2, 2, 2]}))


@pytest.mark.slow
def test_workflow_with_frames_between_keeps_reference_and_limits(tmp_path):
    """One run without frames and one with `frames: {between: 1}`: the snapshots' own frames and
    the limits are byte-identical; the interpolated frames have their own chains, their temp
    snapshots are gone, their labels lie between their neighbours', in time order."""
    plain = tmp_path / "plain"
    plain.mkdir()
    cfg = small_config(plain, snapshots=3, width=256, video=(128, 72))
    assert (run := snakemake(plain, cfg, timeout=1200)).returncode == 0, run.stdout[-4000:]
    framed = tmp_path / "framed"
    framed.mkdir()
    cfg = small_config(framed, snapshots=3, width=256, video=(128, 72), frames={"between": 1})
    run = snakemake(framed, cfg, timeout=1200)
    assert run.returncode == 0, run.stdout[-4000:]
    jobs = started_jobs(run.stdout)
    assert sorted(j for j in jobs if j[0] == "interpolate") == [("interpolate", "snap=snap_000_i001"),
                                                                ("interpolate", "snap=snap_001_i001")]
    a, b = plain / "out", framed / "out"
    assert (a / "limits.json").read_bytes() == (b / "limits.json").read_bytes()
    for snap in ("snap_000", "snap_001", "snap_002"):
        assert (a / "frames" / f"{snap}.png").read_bytes() == (b / "frames" / f"{snap}.png").read_bytes()
    names = ["snap_000", "snap_000_i001", "snap_001", "snap_001_i001", "snap_002"]
    assert (b / "pyramids" / "frames.txt").read_text().split() == [f"out/pyramids/{n}.dzi" for n in names]
    z = [json.loads((b / "work" / f"{n}.meta.json").read_text())["redshift"] for n in names]
    assert all(z[k] > z[k + 1] for k in range(4)), z
    # the midpoint in ln a: a_i = sqrt(a_k a_k+1)
    a_k = [1 / (1 + z[k]) for k in range(5)]
    assert a_k[1] == pytest.approx(math.sqrt(a_k[0] * a_k[2]), rel=1e-9)
    assert not list((b / "work").glob("*.snapshot.hdf5"))        # temp: deleted once read
    tm = json.loads((b / "timemachine" / "tm.json").read_text())
    # each interpolated frame labelled with its own redshift, between its neighbours'
    assert tm["capture-times"] == [f"z = {zk:.2f}" for zk in z]
    assert len(set(tm["capture-times"])) == 5
    img = np.asarray(Image.open(b / "frames" / "snap_000_i001.png"))
    assert img.shape[:2] == np.asarray(Image.open(b / "frames" / "snap_000.png")).shape[:2] and img.std() > 0
