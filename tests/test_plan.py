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
