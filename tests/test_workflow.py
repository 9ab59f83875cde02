"""The Snakemake workflow (issue 5): lint, the DAG it plans, bad input refused before any job,
a real run to a Time Machine, and reruns of exactly the failed frames (a corrupt snapshot, a
killed raster job) checked from Snakemake's own job list and summary."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.geometry import parse_matrix
from pipeline.remap import Remap
from pipeline.video import Layout
from test_workflow_util import (ROOT, SCENE, cmdline, descendants, failed_jobs, job_stats, mtimes,
                                small_config, snakemake, snakemake_command, started_jobs, summary)

FRAME_RULES = ("remap", "raster", "colormap", "composite", "pyramid")


def _write(path: Path, config: dict) -> Path:
    path.write_text(yaml.safe_dump(config))
    return path


def _synth(out: Path, *args: str) -> None:
    subprocess.run([sys.executable, "-m", "pipeline", "synth", "--out", str(out), "--scene", SCENE,
                    "--n", "8", *args], check=True, capture_output=True)


def _refused(proc, *needles: str) -> None:
    """Snakemake stopped before any job with an error naming every needle."""
    assert proc.returncode != 0, proc.stdout[-2000:]
    for needle in needles:
        assert needle in proc.stdout, (needle, proc.stdout[-2000:])
    assert not started_jobs(proc.stdout), proc.stdout[-2000:]


# --- static checks ---------------------------------------------------------------------------

def test_lint_is_clean():
    proc = subprocess.run([sys.executable, "-m", "snakemake", "--lint"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Lints for" not in proc.stdout + proc.stderr
    assert "in a good condition" in proc.stdout + proc.stderr


def test_dry_run_plans_every_frame_and_video_row(tmp_path):
    configfile = small_config(tmp_path, snapshots=4, width=384, video=(192, 112))
    proc = snakemake(tmp_path, configfile, "-n")
    assert proc.returncode == 0, proc.stdout[-3000:]
    stats = job_stats(proc.stdout)
    l1, l2, _ = Remap(parse_matrix("3,1,0;2,1,0;0,2,1"), 1.0).sides
    height = round(384 * l2 / l1)
    lay = Layout(width=384, height=height, video_width=192, video_height=112)
    assert f"--shape {height}x384" in proc.stdout
    # the disk and memory the plan needs, printed before any job (pipeline/budget.py)
    assert f"plan: 4 frame(s) of 384 x {height} px" in proc.stdout
    assert "plan: disk per frame: particles" in proc.stdout and "memory per job" in proc.stdout
    rows = sum(info["rows"] for info in lay.level_info)
    assert rows > 1 and lay.nlevels == 2
    assert {rule: stats[rule] for rule in FRAME_RULES} == {rule: 4 for rule in FRAME_RULES}
    assert (stats["synth"], stats["limits"], stats["frame_list"], stats["video"],
            stats["timemachine"]) == (1, 1, 1, rows, 1)
    # The demo scene fixes its limits by the last snapshot: one limits job on that frame's maps.
    assert "out/work/snap_003.maps.exr" in proc.stdout.split("rule limits:", 1)[1].split("\n\n", 1)[0]
    # Every job has a log and a benchmark file.
    assert proc.stdout.count("    log: ") == stats["total"] - 1  # all but `all`
    assert proc.stdout.count("    benchmark: ") == stats["total"] - 1  # all but `all`


def test_dry_run_of_user_snapshots_multifile_and_hdf5(tmp_path):
    _synth(tmp_path / "g2", "--snapshots", "2", "--files", "2")
    _synth(tmp_path / "h5", "--snapshots", "2", "--format", "hdf5")
    for kind, pattern in (("g2", "snap_*"), ("h5", "snap_*.hdf5")):
        configfile = _write(tmp_path / f"{kind}.yaml", {
            "output": f"out_{kind}", "snapshots": str(tmp_path / kind / pattern), "scene": SCENE,
            "resolution": {"width": 64}, "timemachine": {"video_width": 64, "video_height": 64}})
        proc = snakemake(tmp_path, configfile, "-n", "--forceall")
        assert proc.returncode == 0, proc.stdout[-3000:]
        assert job_stats(proc.stdout)["remap"] == 2  # two snapshots, whatever the file count
        assert "synth" not in job_stats(proc.stdout)
        if kind == "g2":  # each multi-file snapshot is one job with all its files as input
            assert f"{tmp_path}/g2/snap_001.0, {tmp_path}/g2/snap_001.1" in proc.stdout


def test_dry_run_of_real_gadget_files(tmp_path, shared_data):
    """Real GADGET-2 ICs (both byte orders, header BoxSize 0): the box comes from config `box`."""
    paths = [str(shared_data / "lcdm_gas_littleendian.dat"), str(shared_data / "lcdm_gas_bigendian.dat")]
    config = {"output": "out", "snapshots": paths, "box": 50000.0, "scene": SCENE,
              "resolution": {"pixel_size": 500.0},
              "timemachine": {"video_width": 64, "video_height": 64}}
    proc = snakemake(tmp_path, _write(tmp_path / "c.yaml", config), "-n")
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert job_stats(proc.stdout)["remap"] == 2
    assert "--box 50000.0 --out out/work/lcdm_gas_bigendian.particles" in proc.stdout
    assert "--shape 100x100" in proc.stdout  # 50000 kpc/h at 500 kpc/h per pixel


def test_plan_without_files(tmp_path):
    config = {"output": "out", "snapshots": [f"/nowhere/snap_{i:03d}" for i in range(5)],
              "plan": {"without_files": True, "header": {"BoxSize": 10000.0}},
              "scene": SCENE, "resolution": {"pixel_size": 100.0},
              "timemachine": {"video_width": 64, "video_height": 64}}
    proc = snakemake(tmp_path, _write(tmp_path / "plan.yaml", config), "-n")
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert job_stats(proc.stdout)["raster"] == 5
    # 10000 kpc/h box remapped by the identity: 100 x 100 pixels of 100 kpc/h.
    assert "--shape 100x100" in proc.stdout
    config["snapshots"] = "/nowhere/snap_*"
    _refused(snakemake(tmp_path, _write(tmp_path / "plan.yaml", config), "-n"),
             "config: snapshots", "explicit list")


# --- bad input, refused before any job --------------------------------------------------------

SCHEMA = ROOT / "workflow" / "schemas" / "config.schema.yaml"


@pytest.mark.parametrize("change, needle", [
    ({"resolution": {"width": -5}}, "-5"),
    ({"resolution": {"width": 64, "pixel_size": 2.0}}, "resolution"),
    ({"threads": "two"}, "two"),
    ({"synthetic": {"n": 16, "format": "gadget3"}}, "gadget3"),
    ({"remap": {"matrix": "1,2;3,4"}}, "1,2;3,4"),
    ({"colour": "red"}, "colour"),
    ({"snapshots": ["a"], "synthetic": {"n": 8}}, "snapshots"),
])
def test_schema_refuses(tmp_path, change, needle):
    """Snakemake's validate against workflow/schemas/config.schema.yaml, as the Snakefile calls it."""
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    config = yaml.safe_load(small_config(tmp_path).read_text()) | change
    with pytest.raises(WorkflowError) as err:
        validate(config, str(SCHEMA))
    assert needle in str(err.value)


def test_schema_fills_defaults(tmp_path):
    from snakemake.utils import validate

    config = {"synthetic": {}}
    validate(config, str(SCHEMA))
    assert config["synthetic"] == {"n": 32, "snapshots": 8, "format": "gadget2", "files": 1,
                                   "seed": 1, "box": 25000.0, "z_start": 3.0, "z_end": 0.0}
    assert config["timemachine"]["video_width"] == 1424 and config["huge"]["enabled"] is False
    assert config["output"] == "results/demo" and config["scene"] == "config/scenes/demo.yaml"


def test_config_failing_the_schema_stops_snakemake(tmp_path):
    configfile = small_config(tmp_path)
    config = yaml.safe_load(configfile.read_text()) | {"resolution": {"width": -5}}
    proc = snakemake(tmp_path, _write(configfile, config), "-n")
    # one line naming the key (pipeline.configcheck.validate), not Snakemake's schema dump
    _refused(proc, "error: config: resolution.width: must be >= 1 (got -5)")
    assert "Error validating config" not in proc.stdout and "$schema" not in proc.stdout


def test_matrix_not_unimodular(tmp_path):
    configfile = small_config(tmp_path, remap={"matrix": "2,0,0;0,1,0;0,0,1"})
    _refused(snakemake(tmp_path, configfile, "-n"), "config: remap.matrix")


def test_glob_matching_nothing(tmp_path):
    config = {"output": "out", "snapshots": str(tmp_path / "nothing_*"), "scene": SCENE}
    _refused(snakemake(tmp_path, _write(tmp_path / "c.yaml", config), "-n"),
             "config: snapshots: the glob matches no file", "nothing_*")


def test_missing_snapshot_path(tmp_path):
    config = {"output": "out", "snapshots": [str(tmp_path / "snap_404")], "scene": SCENE}
    _refused(snakemake(tmp_path, _write(tmp_path / "c.yaml", config), "-n"),
             "config: snapshots[0]", "snap_404")


def test_unreadable_snapshot(tmp_path):
    _synth(tmp_path / "s", "--snapshots", "2")
    bad = tmp_path / "s" / "snap_001"
    bad.write_bytes(b"this is not a GADGET file" * 10)
    config = {"output": "out", "snapshots": str(tmp_path / "s" / "snap_*"), "scene": SCENE}
    _refused(snakemake(tmp_path, _write(tmp_path / "c.yaml", config), "-n"), str(bad))


def test_mixed_box_sizes(tmp_path):
    _synth(tmp_path / "a", "--snapshots", "1", "--box", "25000")
    _synth(tmp_path / "b", "--snapshots", "1", "--box", "20000", "--seed", "2")
    shutil.move(tmp_path / "b" / "snap_000", tmp_path / "b" / "snap_001")
    paths = [str(tmp_path / "a" / "snap_000"), str(tmp_path / "b" / "snap_001")]
    config = {"output": "out", "snapshots": paths, "scene": SCENE}
    _refused(snakemake(tmp_path, _write(tmp_path / "c.yaml", config), "-n"),
             f"{paths[1]}: BoxSize", "20000", "25000")


# --- real runs ---------------------------------------------------------------------------------

def _frame_outputs(out: Path, snap: str) -> list[Path]:
    """What a finished frame leaves: its PNG and pyramid (the intermediates are temp())."""
    return [out / "frames" / f"{snap}.png", out / "pyramids" / f"{snap}.dzi"]


def _intermediates(out: Path, snap: str) -> list[Path]:
    return [out / "work" / f"{snap}.particles", out / "work" / f"{snap}.maps.exr",
            out / "work" / f"{snap}.layers"]


@pytest.mark.slow
def test_corrupt_snapshot_fails_its_frame_only_and_rerun_redoes_just_it(tmp_path):
    configfile = small_config(tmp_path, snapshots=3)
    out = tmp_path / "out"
    assert snakemake(tmp_path, configfile, "out/snapshots/snap_000").returncode == 0  # synth
    victim = out / "snapshots" / "snap_001"
    original = victim.read_bytes()
    victim.write_bytes(original[: len(original) // 2])  # truncated mid-block

    first = snakemake(tmp_path, configfile)  # the profile has --keep-going
    assert first.returncode != 0
    assert failed_jobs(first.stdout) == {("remap", "out/work/snap_001.particles")}, first.stdout[-4000:]
    log = (out / "logs" / "remap" / "snap_001.log").read_text()
    assert "snap_001" in log and "error:" in log
    for snap in ("snap_000", "snap_002"):  # the other frames finished
        assert all(p.exists() for p in _frame_outputs(out, snap)), snap
    assert not any(p.exists() for p in _frame_outputs(out, "snap_001"))
    assert not (out / "timemachine" / "tm.json").exists()

    victim.write_bytes(original)
    before = mtimes(out / "work") | mtimes(out / "pyramids")
    planned = snakemake(tmp_path, configfile, "-n")
    second = snakemake(tmp_path, configfile)
    assert second.returncode == 0, second.stdout[-4000:]
    videos = job_stats(second.stdout)["video"]
    # the frame's chain: its header metadata (frame_meta reads the snapshot too) and its stages
    expected = {(rule, "snap=snap_001") for rule in ("frame_meta", *FRAME_RULES)}
    expected |= {("frame_list", ""), ("timemachine", ""), ("all", "")}
    ran = started_jobs(second.stdout)
    assert {j for j in ran if j[0] != "video"} == expected
    assert started_jobs(planned.stdout) == ran
    assert videos == len([j for j in ran if j[0] == "video"]) >= 1
    assert "synth" not in job_stats(second.stdout) and "limits" not in job_stats(second.stdout)
    # Nothing of the other frames was touched; Snakemake's summary says all is up to date.
    after = mtimes(out / "work") | mtimes(out / "pyramids")
    untouched = [k for k in before if "snap_001" not in k and k != "frames.txt"]
    assert untouched and all(before[k] == after[k] for k in untouched)
    table = summary(tmp_path, configfile)
    assert table and all(row["plan"] == "no update" for row in table.values()), table
    tm = json.loads((out / "timemachine" / "tm.json").read_text())
    assert len(tm["capture-times"]) == 3


CHAIN = {  # a per-frame output deleted -> the frame's jobs that make it again
    "pyramids/{snap}.dzi": {"pyramid"},
    "frames/{snap}.png": {"remap", "raster", "colormap", "composite", "pyramid"},
    "work/{snap}.meta.json": {"frame_meta"},
}


@pytest.mark.slow
def test_intermediates_are_temp_and_each_deleted_output_reruns_exactly_its_chain(tmp_path):
    """After a run only the frames' PNGs, pyramids and metadata stay (no intermediate: 0 of the
    4 B per frame pixel allowed); deleting one kind of a frame's outputs plans exactly that
    frame's chain (the intermediates it needs were temp: made again from the snapshot) and
    what reads it, nothing of the other frames; a rerun restores it."""
    configfile = small_config(tmp_path, snapshots=2, width=256, video=(128, 72))
    out = tmp_path / "out"
    first = snakemake(tmp_path, configfile, timeout=1200)
    assert first.returncode == 0, first.stdout[-4000:]
    assert "plan: disk per frame:" in first.stdout and "intermediates under out/work: peak" in first.stdout
    assert sorted(p.name for p in (out / "work").iterdir()) == ["snap_000.meta.json",
                                                                 "snap_001.meta.json"]
    assert all(p.exists() for snap in ("snap_000", "snap_001") for p in _frame_outputs(out, snap))
    for path, chain in CHAIN.items():
        victim = out / path.format(snap="snap_000")
        victim.unlink()
        planned = {j for j in started_jobs(snakemake(tmp_path, configfile, "-n").stdout)
                   if j[0] != "video"}
        frame_jobs = {j for j in planned if j[1].startswith("snap=")}
        assert frame_jobs == {(rule, "snap=snap_000") for rule in chain}, (path, planned)
        assert planned - frame_jobs <= {("frame_list", ""), ("timemachine", ""), ("all", "")}
        if path.startswith("frames/"):     # the longest chain: run it, then nothing is left
            again = snakemake(tmp_path, configfile, timeout=1200)
            assert again.returncode == 0, again.stdout[-4000:]
            assert {j for j in started_jobs(again.stdout) if j[0] != "video"} == planned
            assert victim.exists()
            assert snakemake(tmp_path, configfile, "-n").stdout.count("Nothing to be done") == 1
        else:
            assert snakemake(tmp_path, configfile, timeout=1200).returncode == 0 and victim.exists()
    keep = small_config(tmp_path, snapshots=2, width=256, video=(128, 72), keep=["maps"])
    (out / "frames" / "snap_001.png").unlink()
    assert snakemake(tmp_path, keep, timeout=1200).returncode == 0
    assert (out / "work" / "snap_001.maps.exr").exists()        # keep: [maps] keeps the maps


@pytest.mark.slow
def test_killed_raster_job_is_redone_and_nothing_else(tmp_path):
    """Also the whole contract of a finished run: two Time Machine levels, every video, a log
    and a benchmark per job, and a third run with nothing to do."""
    configfile = small_config(tmp_path, snapshots=3, width=384, video=(192, 112))
    out = tmp_path / "out"
    proc = subprocess.Popen(snakemake_command(tmp_path, configfile), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    killed, deadline = None, time.monotonic() + 240
    try:
        while killed is None and time.monotonic() < deadline and proc.poll() is None:
            for pid in descendants(proc.pid):
                argv = cmdline(pid).split()
                if (argv and os.path.basename(argv[0]).startswith("python") and "raster" in argv
                        and any("snap_001" in a for a in argv)):
                    os.kill(pid, signal.SIGKILL)  # the stage's own process, not Snakemake
                    killed = " ".join(argv)
                    break
            time.sleep(0.005)
        text, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed, "the raster job of snap_001 was never seen running"
    assert proc.returncode != 0
    assert failed_jobs(text) == {("raster", "out/work/snap_001.maps.exr")}, text[-4000:]
    maps = out / "work" / "snap_001.maps.exr"
    assert not maps.exists()  # a killed job leaves no output that looks done
    assert (out / "work" / "snap_001.particles").exists()  # temp, but its raster did not finish
    for snap in ("snap_000", "snap_002"):
        assert all(p.exists() for p in _frame_outputs(out, snap)), snap

    second = snakemake(tmp_path, configfile)
    assert second.returncode == 0, second.stdout[-4000:]
    ran = {j for j in started_jobs(second.stdout) if j[0] != "video"}
    expected = {(rule, "snap=snap_001") for rule in FRAME_RULES if rule != "remap"}
    assert ran == expected | {("frame_list", ""), ("timemachine", ""), ("all", "")}
    assert not maps.exists() and (out / "frames" / "snap_001.png").exists()   # temp: consumed
    assert not any(p.exists() for snap in ("snap_000", "snap_001", "snap_002")
                   for p in _intermediates(out, snap))

    tm = out / "timemachine"
    r = json.loads(next(tm.glob("*/r.json")).read_text())
    assert (r["frames"], r["nlevels"], r["width"], r["height"]) == (3, 2, 384, 215)
    videos = sorted(tm.glob("*/*/*/*.mp4"))
    assert len(videos) == sum(info["rows"] * info["cols"] for info in r["level_info"])
    assert all(v.stat().st_size > 0 for v in videos) and (tm / "index.html").exists()
    jobs = {rule: 3 for rule in FRAME_RULES + ("frame_meta",)} | {"synth": 1, "limits": 1,
                                                                   "frame_list": 1,
                                                "video": sum(i["rows"] for i in r["level_info"]),
                                                "timemachine": 1}
    for rule, count in jobs.items():  # a log and a benchmark file per job
        assert len(list((out / "logs" / rule).glob("*.log"))) == count, rule
        assert len(list((out / "benchmarks" / rule).glob("*.tsv"))) == count, rule
    again = snakemake(tmp_path, configfile)
    assert again.returncode == 0 and "Nothing to be done" in again.stdout


def _tiles(folder: Path) -> dict[str, np.ndarray]:
    from pipeline.formats.image import read_image

    return {str(p.relative_to(folder)): np.asarray(read_image(p), dtype=int)
            for p in sorted(folder.rglob("*.png"))}


@pytest.mark.slow
@pytest.mark.mpi
def test_huge_mode_under_mpiexec_gives_the_staged_frames(tmp_path):
    """huge.enabled: one `mpiexec -n 2 pipeline huge` job per frame straight into its pyramid,
    the reference frame's job writing the limits; the frames agree with the staged chain."""
    staged = small_config(tmp_path, snapshots=2, width=256, video=(256, 144))
    config = yaml.safe_load(staged.read_text()) | {"output": "out_huge",
                                                   "huge": {"enabled": True, "ranks": 2}}
    huge = _write(tmp_path / "huge.yaml", config)
    run = snakemake(tmp_path, huge)
    assert run.returncode == 0, run.stdout[-4000:]
    stats = job_stats(run.stdout)
    assert (stats["huge_reference"], stats["huge"], stats["frame_meta"]) == (1, 1, 2)
    assert not {"remap", "raster", "limits", "pyramid"} & set(stats)
    assert "mpiexec -n 2 pipeline huge" in run.stdout
    report = json.loads((tmp_path / "out_huge" / "pyramids" / "snap_000.huge.json").read_text())
    assert report["ranks"] == 2 and len(report["stripes"]) == 2
    assert (tmp_path / "out_huge" / "timemachine" / "tm.json").exists()

    # The staged chain, up to the pyramids only (its Time Machine is tested above).
    assert snakemake(tmp_path, staged, "out/pyramids/snap_000.dzi",
                     "out/pyramids/snap_001.dzi").returncode == 0
    for snap in ("snap_000", "snap_001"):
        a = _tiles(tmp_path / "out" / "pyramids" / f"{snap}_files")
        b = _tiles(tmp_path / "out_huge" / "pyramids" / f"{snap}_files")
        assert a.keys() == b.keys() and a
        # Within one 8-bit level: the staged limits come from the float32 maps on disk,
        # huge mode's from its in-memory maps (see docs/workflow.md).
        assert max(np.abs(a[k] - b[k]).max() for k in a) <= 1, snap


def _run_watching_work(tmp_path, config, targets, every: float, timeout: float):
    """Run the workflow on 2 cores, sampling out/work every ``every`` s: (the process, its output,
    the number of frames with intermediates there at each sample, the first frames seen)."""
    import threading
    proc = subprocess.Popen(snakemake_command(tmp_path, config, "--cores", "2", *targets),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen, first = [], []

    def watch():
        work = tmp_path / "out" / "work"
        while proc.poll() is None:
            names = {e.split(".")[0] for e in (os.listdir(work) if work.exists() else [])
                     if e.endswith((".particles", ".maps.exr", ".layers"))}
            if names and not first:
                first.append(sorted(names))
            seen.append(len(names))
            time.sleep(every)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    out = proc.communicate(timeout=timeout)[0]
    thread.join()
    return proc, out, seen, first


def test_frames_in_flight_stay_bounded_small_run(tmp_path):
    """The fast suite's check of the bound (issue 24 item 8): 5 frames of 128 px to their
    pyramids on 2 cores, 1 thread per job: the real scheduler never has more frames'
    intermediates on disk than the plan's printed bound (2), and starts with the reference."""
    config = small_config(tmp_path, snapshots=5, width=128, video=(128, 72))
    proc, out, seen, first = _run_watching_work(tmp_path, config, ("out/pyramids/frames.txt",), 0.02, 600)
    assert proc.returncode == 0, out[-3000:]
    assert "at most 2 frame(s) in flight" in out
    assert 1 <= max(seen) <= 2
    assert first[0] == ["snap_004"]                  # the demo scene's reference: the last
    assert len(list((tmp_path / "out" / "pyramids").glob("snap_*.dzi"))) == 5


@pytest.mark.slow
def test_frames_in_flight_stay_within_the_plans_bound(tmp_path):
    """A run of many frames on 2 cores with 1 thread per job: the plan prints at most 2 frames
    in flight, and sampling out/work during the run never sees more frames' intermediates (a
    particles folder, maps or layers) than that; the first frame to start is the reference."""
    config = small_config(tmp_path, snapshots=10, width=256, video=(256, 144))
    proc, out, seen, first = _run_watching_work(tmp_path, config, (), 0.05, 900)
    assert proc.returncode == 0, out[-3000:]
    assert "at most 2 frame(s) in flight" in out
    assert max(seen) <= 2 and max(seen) >= 1
    assert first[0] == ["snap_009"]                  # the demo scene's reference: the last
