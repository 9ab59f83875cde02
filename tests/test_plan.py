"""The workflow's plan (pipeline.plan) without running Snakemake: snapshot discovery (globs,
multi-file and HDF5 snapshots), refusals naming the key, the frame geometry, the reference
snapshot, the output layout of both modes, and the frame metadata huge mode writes in place of
remap's."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.errors import InputError
from pipeline.plan import Plan, by_name, configured_snapshots, frame_meta, snapshot_name
from pipeline.geometry import parse_matrix
from pipeline.remap import Remap

ROOT = Path(__file__).resolve().parent.parent
SCENE = str(ROOT / "config" / "scenes" / "demo.yaml")
SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"
MATRIX = "3,1,0;2,1,0;0,2,1"


def _config(**keys) -> dict:
    """A config as the Snakefile sees it: validated, the schema's defaults filled in."""
    from snakemake.utils import validate
    config = {"scene": SCENE, "remap": {"matrix": MATRIX},
              "timemachine": {"video_width": 64, "video_height": 64}, **keys}
    validate(config, str(SCHEMA))
    return config


@pytest.fixture(scope="module")
def snaps(tmp_path_factory):
    """Two 2-file GADGET-2 snapshots and two HDF5 ones, written by `pipeline synth`."""
    base = tmp_path_factory.mktemp("plan")
    for kind, args in (("g2", ["--files", "2"]), ("h5", ["--format", "hdf5"])):
        subprocess.run([sys.executable, "-m", "pipeline", "synth", "--out", str(base / kind),
                        "--scene", SCENE, "--n", "8", "--snapshots", "2", *args],
                       check=True, capture_output=True, cwd=ROOT)
    return base


def test_a_glob_finds_each_multifile_snapshot_once_with_all_its_files(snaps):
    plan = Plan(_config(output=str(snaps / "out"), snapshots=str(snaps / "g2" / "snap_*"),
                        resolution={"width": 64}))
    assert plan.names == ["snap_000", "snap_001"]
    assert plan.snapshots["snap_001"] == str(snaps / "g2" / "snap_001")
    assert plan.snapshot_files["snap_001"] == [str(snaps / "g2" / "snap_001.0"),
                                               str(snaps / "g2" / "snap_001.1")]
    h5 = configured_snapshots(str(snaps / "h5" / "snap_*.hdf5"))
    assert [snapshot_name(p) for p in h5] == ["snap_000", "snap_001"]


def test_the_geometry_and_the_box_come_from_the_headers(snaps):
    plan = Plan(_config(output="out", snapshots=[str(snaps / "g2" / "snap_000"),
                                                 str(snaps / "g2" / "snap_001")],
                        resolution={"width": 384}))
    l1, l2, _ = Remap(parse_matrix(MATRIX), 1.0).sides
    assert (plan.height, plan.width) == (round(384 * l2 / l1), 384)
    assert plan.shape == f"{plan.height}x384" and plan.matrix_text == MATRIX
    assert plan.box == 25000.0                       # `pipeline synth`'s default box, from the header
    assert plan.reference == "snap_001"              # the demo scene normalises by the last frame
    # a job process reads only the first header, and plans the same
    job = Plan(_config(output="out", snapshots=[str(snaps / "g2" / "snap_000"),
                                                str(snaps / "g2" / "snap_001")],
                       resolution={"width": 384}), check_headers=False)
    assert (job.box, job.shape, job.names) == (plan.box, plan.shape, plan.names)


def test_planning_without_files_uses_the_given_header():
    plan = Plan(_config(output="out/", snapshots=[f"/nowhere/snap_{i:03d}" for i in range(5)],
                        plan={"without_files": True, "header": {"BoxSize": 10000.0}},
                        resolution={"pixel_size": 100.0}))
    l1, l2, _ = Remap(parse_matrix(MATRIX), 10000.0).sides   # pixels of 100 length units
    assert (plan.height, plan.width) == (math.ceil(l2 / 100.0), math.ceil(l1 / 100.0))
    assert plan.shape == f"{plan.height}x{plan.width}" and plan.box == 10000.0
    assert plan.out == "out" and plan.snapshot_files["snap_004"] == ["/nowhere/snap_004"]


@pytest.mark.parametrize("keys, needle", [
    ({"snapshots": "/nowhere/snap_*"}, "the glob matches no file"),
    ({"snapshots": ["/nowhere/snap_000"]}, "config: snapshots[0]"),
    ({"snapshots": "/nowhere/*", "plan": {"without_files": True, "header": {}}},
     "needs an explicit list"),
    ({"remap": {"matrix": "2,0,0;0,1,0;0,0,1"}, "plan": {"without_files": True, "header": {}},
      "snapshots": ["/a/s"]}, "config: remap.matrix"),
    ({"resolution": {"pixel_size": 10.0}, "plan": {"without_files": True, "header": {}},
      "snapshots": ["/a/s"]}, "plan.header.BoxSize"),
])
def test_bad_plans_are_refused_naming_the_key(keys, needle):
    with pytest.raises(InputError) as err:
        Plan(_config(output="out", **{"resolution": {"width": 64}, **keys}))
    assert needle in str(err.value)


def test_two_snapshots_with_one_name_are_refused():
    with pytest.raises(InputError) as err:
        by_name(["a/snap_000.hdf5", "b/snap_000"])
    assert "both named 'snap_000'" in str(err.value) and "snapshots[1]" in str(err.value)


def test_the_output_layout_of_both_modes():
    keys = dict(output="out", snapshots=["/a/snap_000"], resolution={"width": 64},
                plan={"without_files": True, "header": {"BoxSize": 1.0}})
    staged = Plan(_config(**keys))
    huge = Plan(_config(huge={"enabled": True}, **keys))
    assert staged.work("maps.exr", "snap_000") == "out/work/snap_000.maps.exr"
    assert staged.pyramid() == "out/pyramids/{snap}.dzi" and staged.frame_image("s") == "out/frames/s.png"
    # frame_meta's own small file in both modes (remap's particles folder is temp())
    assert staged.meta("s") == staged.meta_input("s") == "out/work/s.meta.json"
    assert huge.meta("s") == huge.meta_input("s") == "out/work/s.meta.json"
    assert staged.tm_row(1, 2) == f"out/timemachine/{staged.dataset}/1/2"
    assert (staged.log("raster"), staged.bench("video", "L0_R1")) == \
        ("out/logs/raster/{snap}.log", "out/benchmarks/video/L0_R1.tsv")


def test_frame_meta_from_the_header_equals_what_remap_writes(snaps, tmp_path):
    path = str(snaps / "g2" / "snap_001")
    subprocess.run([sys.executable, "-m", "pipeline", "remap", path, "--scene", SCENE,
                    "--matrix", MATRIX, "--out", str(tmp_path / "p")], check=True,
                   capture_output=True, cwd=ROOT)
    remapped = json.loads((tmp_path / "p" / "meta.json").read_text())
    mine = json.loads(json.dumps(frame_meta(path, parse_matrix(MATRIX)), default=str))
    for key in ("snapshot", "box", "matrix", "sides", "extent", "redshift", "a", "time_gyr", "cosmological"):
        assert mine[key] == remapped[key], key


def test_scale_bar_unit_from_the_files_own_units(shared_data):
    """The Time Machine's widths are in comoving Mpc/h from the units the file records: GADGET's
    default kpc/h, SWIFT's own Units group (no 1/h: times h)."""
    from pipeline import snapshot
    from pipeline.plan import length_unit_mpc_h
    gadget = snapshot.open(shared_data / "gadget2_format2_gas.dat")
    assert length_unit_mpc_h(gadget) == pytest.approx(1e-3, rel=1e-5)
    swift = snapshot.open(shared_data / "swift_mw_galaxy.hdf5")
    expected = swift.units["length_cm"] / 3.085677581e24
    if not swift.units.get("little_h") and (swift.header.get("HubbleParam") or 0) > 0:
        expected *= swift.header["HubbleParam"]
    assert length_unit_mpc_h(swift) == pytest.approx(expected, rel=1e-12)
    assert length_unit_mpc_h(swift) == pytest.approx(1e-3, rel=1e-2)   # its Units group says kpc


def test_priorities_finish_a_frame_before_starting_one_reference_first():
    """Any later stage of any frame outranks any earlier one; within a stage the reference
    frame (the demo scene's: the last) first, then time order; limits above all."""
    names = [f"/nowhere/snap_{i:03d}" for i in range(5)]
    plan = Plan(_config(output="out", snapshots=names, resolution={"width": 64}, threads=2,
                        plan={"without_files": True, "header": {"BoxSize": 1.0}}))
    assert plan.reference == "snap_004"
    chain = ("remap", "pyramid", "raster", "colormap", "composite")
    prio = {(s, n): plan.priority(s, n) for s in chain for n in plan.names}
    for early, late in zip(chain, chain[1:]):
        assert max(prio[early, n] for n in plan.names) < min(prio[late, n] for n in plan.names)
    for stage in chain:
        order = sorted(plan.names, key=lambda n: -prio[stage, n])
        assert order == ["snap_004", "snap_000", "snap_001", "snap_002", "snap_003"]
    assert plan.priority("limits") > max(prio.values())
    # one frame in flight per job slot: --cores / threads here, --jobs on a cluster
    assert plan.frames_in_flight(cores=8) == 4 and plan.frames_in_flight(cores=1) == 1
    assert plan.frames_in_flight(cores=64, nodes=3) == 3
    assert plan.frames_in_flight(cores=64) == 5          # no more than the frames
    report = plan.budget.report(5, plan.frames_in_flight(cores=8))
    per_frame = plan.budget.peak_per_frame()
    import re
    m = re.search(r"scratch peak ([\d.]+) (k?B): at most 4 frame\(s\) in flight", report)
    assert m, report
    assert float(m[1]) * {"B": 1, "kB": 1e3}[m[2]] == pytest.approx(4 * per_frame, rel=5e-3)


def test_the_plan_records_its_inputs_and_says_what_changed_before_the_run(snaps, tmp_path):
    """docs/reliability.md, "Snapshots that change": a real run's plan records each snapshot's
    files (OUT/inputs/NAME.json, rewritten only when they change) and the set (plan.json); the
    next plan says, one line each, which are gone, added or changed and whether the limits'
    reference frame moved; a dry run records nothing and takes a changed snapshot itself as input."""
    import io
    import os
    import shutil

    folder = tmp_path / "g2"
    shutil.copytree(snaps / "g2", folder)
    out = tmp_path / "out"

    def plan(write=True):
        p = Plan(_config(output=str(out), snapshots=str(folder / "snap_*"), resolution={"width": 64}))
        err = io.StringIO()
        assert p.record_inputs(err, write=write) == err.getvalue().splitlines()
        return p, err.getvalue()

    first, said = plan()
    assert said == ""                                            # nothing to compare with yet
    record = Path(first.input_record("snap_001"))
    assert first.snapshot_input("snap_001") == [str(record)]     # the record stands for the files
    kept = json.loads(record.read_text())
    assert [f[0] for f in kept["files"]] == first.snapshot_files["snap_001"]
    assert [f[1] for f in kept["files"]] == [os.path.getsize(f) for f in first.snapshot_files["snap_001"]]
    stamp = record.stat().st_mtime_ns
    again, said = plan()
    assert said == "" and record.stat().st_mtime_ns == stamp     # unchanged: not rewritten

    # one file of snap_001 rewritten: said; a dry run lists its files, not the record
    member = Path(first.snapshot_files["snap_001"][1])
    os.utime(member, ns=(member.stat().st_atime_ns, member.stat().st_mtime_ns + 10**9))
    dry, said = plan(write=False)
    assert said == "snapshots: 1 changed since the last run (snap_001): their frames are made again\n"
    assert dry.snapshot_input("snap_001") == dry.snapshot_files["snap_001"]
    assert dry.snapshot_input("snap_000") == [dry.input_record("snap_000")]
    assert record.stat().st_mtime_ns == stamp                    # a dry run writes nothing
    _, said = plan()
    assert "1 changed" in said and record.stat().st_mtime_ns != stamp

    # the last snapshot (the demo scene's reference) gone before planning: a shorter Time Machine,
    # with another reference frame, said before the run; back again: said as added
    moved = tmp_path / "away"
    moved.mkdir()
    for f in first.snapshot_files["snap_001"]:
        shutil.move(f, moved)
    shorter, said = plan()
    assert shorter.names == ["snap_000"]
    assert said.splitlines() == [
        "snapshots: 1 of the last run's are gone (snap_001): the Time Machine has 1 frames now, 2 before",
        "snapshots: the limits' reference frame is snap_000 now, snap_001 before: every frame's "
        "colours are made again"]
    for f in moved.iterdir():
        shutil.move(f, folder)
    back, said = plan()
    assert back.names == ["snap_000", "snap_001"]
    assert said.splitlines()[0] == "snapshots: 1 added since the last run (snap_001): 2 frames now"
    assert "reference frame is snap_001 now, snap_000 before" in said


def test_a_job_process_plans_without_a_snapshot_gone_since_the_start(snaps, tmp_path):
    """A Slurm job re-reads the Snakefile: a listed snapshot gone since the run's start must not
    fail that parse (so every other frame's job), only its own frame's job, by the reader."""
    import shutil

    shutil.copytree(snaps / "h5", tmp_path / "h5")
    paths = [str(tmp_path / "h5" / "snap_000.hdf5"), str(tmp_path / "h5" / "snap_001.hdf5")]
    keys = dict(output=str(tmp_path / "out"), snapshots=paths, resolution={"width": 64})
    main = Plan(_config(**keys))
    Path(paths[0]).unlink()
    with pytest.raises(InputError, match=r"config: snapshots\[0\]"):
        Plan(_config(**keys))                                    # the main process refuses it
    job = Plan(_config(**keys), check_headers=False)             # a job process plans on
    assert (job.names, job.box, job.shape) == (main.names, main.box, main.shape)


def test_time_limits_come_from_the_plan_and_grow_with_its_sizes(tmp_path):
    """docs/scaling.md, "Time limits": each job's Slurm limit (resources.runtime, minutes) is
    the plan's estimate of its commands (pipeline/budget.py, the rates bench/runtime_bench.py
    measured), so that a big frame asks for what it needs: 100x the pixels, 100x the per-pixel
    stages' time beyond their start; 64x the particles, 64x remap's; the limit 1.5x the
    estimate plus the job's start, in whole minutes, at least one, times the attempt."""
    from pipeline.budget import RUNTIME_MARGIN, rates

    def plan(name, width, n):
        return Plan(_config(output=str(tmp_path / name), resolution={"width": width},
                            synthetic={"n": n, "snapshots": 2}))

    small, wide, dense = plan("small", 512, 16), plan("wide", 5120, 16), plan("dense", 512, 64)
    assert wide.height * wide.width == pytest.approx(100 * small.height * small.width, rel=0.01)
    table = rates()
    start = {s: table["stages"][s]["start_s"] for s in table["stages"]}
    frame = small.names[0]
    for stage in ("limits", "colormap", "pyramid"):
        extra = small.stage_seconds(stage, frame) - start[stage]
        assert extra > 0, (stage, table["stages"][stage])      # a cost per pixel was measured
        assert wide.stage_seconds(stage, frame) - start[stage] == pytest.approx(
            100 * extra, rel=0.02), stage
    for stage in ("raster", "composite"):                      # per map or layer pixel
        assert wide.stage_seconds(stage, frame) > small.stage_seconds(stage, frame)
    assert dense.stage_seconds("raster", frame) > small.stage_seconds("raster", frame)
    assert dense.snapshot_mb(frame) == pytest.approx(64 * small.snapshot_mb(frame))
    assert dense.stage_seconds("remap", frame) - start["remap"] == pytest.approx(
        64 * (small.stage_seconds("remap", frame) - start["remap"]), rel=0.01)
    # the limit: RUNTIME_MARGIN x (job start + the commands' estimate), whole minutes, x attempt
    chain = ("colormap", "composite", "pyramid")                # one group job of the profile
    for p in (small, wide, plan("e5", 36570, 16)):
        total = sum(p.stage_seconds(s, frame) for s in chain)
        minutes = p.runtime(chain, frame)
        assert minutes == max(1, math.ceil(RUNTIME_MARGIN * (table["job_start_s"] + total) / 60))
        assert p.runtime(chain, frame, attempt=3) == 3 * minutes
    assert small.runtime(chain, frame) == 1
    # the E5 frame (20480 x 36570 px): each per-pixel stage's limit covers the CPU seconds that
    # bench/e5_frame_bench.py measured for it at that size (bench/results/e5_frame.json)
    e5 = Plan(_config(output=str(tmp_path / "e5"), scene=str(ROOT / "config" / "scenes" / "e5.yaml"),
                      resolution={"width": 36570}, synthetic={"n": 16, "snapshots": 2}))
    measured = json.loads((ROOT / "bench" / "results" / "e5_frame.json").read_text())
    assert (e5.height, e5.width) == tuple(measured["shape"])
    for stage, got in measured["stages"].items():
        assert RUNTIME_MARGIN * e5.stage_seconds(stage, frame) >= got["cpu_s"], (stage, got)
    # a video job: per pixel encoded (frames x videos in its row x the video's pixels)
    level = len(wide.video_cols) - 1
    row = [r for lv, r in wide.video_rows if lv == level][0]
    assert wide.stage_seconds("video", f"L{level}_R{row}") > wide.stage_seconds("video", "L0_R0")
    # ... whose limit covers the wall time bench/video_row_bench.py measured for one row of
    # E5-width videos (101 videos of 1424 x 800 px, 10 frames; bench/results/video_row.json)
    from pipeline.budget import seconds
    row = json.loads((ROOT / "bench" / "results" / "video_row.json").read_text())
    assert row["video_pixels"] == row["frames"] * row["videos"] * math.prod(row["video_size"])
    assert RUNTIME_MARGIN * seconds("video", {"video_px": row["video_pixels"]}) >= row["wall_s"]
