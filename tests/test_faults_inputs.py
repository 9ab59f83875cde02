"""Fault suite, snapshots that change (issue 27, item 7; docs/reliability.md, "Snapshots that
change"): a real local Snakemake run of a user's snapshots (a glob of three `pipeline synth`
files, config ``snapshots: snaps/snap_*``) whose plan records its inputs (OUT/inputs/).

* A snapshot (a random one) vanishes at a random moment after the run's start recorded the
  inputs: only the jobs that read it fail (its frame's remap and header metadata), each with the
  reader's one line naming the file in its log; no other job fails, Snakemake says nothing of
  "filesystem latency"; the other frames finish (where the vanished one is not the limits'
  reference). Put back, the same command ends (rc 0) with final outputs byte for byte those of
  a clean run.
* A snapshot (a random one) gone before the run: the run says so before its jobs (and that the
  limits' reference frame moved, where it did), makes a Time Machine of the others, rc 0; put
  back, the run says it was added and ends with outputs byte for byte the clean run's.
"""
from __future__ import annotations

import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from faults_util import SEED, TRIES, final_outputs, moments, record
from test_workflow_util import SCENE, failed_jobs, snakemake, snakemake_command

pytestmark = [pytest.mark.faults, pytest.mark.slow]

NAMES = ["snap_000", "snap_001", "snap_002"]
REFERENCE = NAMES[-1]            # the demo scene takes its limits from the last snapshot


def _folder(folder: Path, snaps: Path) -> Path:
    """``folder`` with a copy of the snapshots and the config naming them by a relative glob."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copytree(snaps, folder / "snaps")
    config = {"output": "out", "snapshots": "snaps/snap_*", "scene": SCENE,
              "remap": {"matrix": "3,1,0;2,1,0;0,2,1"}, "resolution": {"width": 128}, "threads": 1,
              "timemachine": {"video_width": 128, "video_height": 72, "fps": 4, "encoders": 1}}
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def _start(folder: Path, configfile: Path) -> tuple[subprocess.Popen, float]:
    """A run, and the seconds until its start had recorded the inputs (OUT/inputs/plan.json)."""
    proc = subprocess.Popen(snakemake_command(folder, configfile), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    t0 = time.monotonic()
    summary = folder / "out" / "inputs" / "plan.json"
    while not summary.exists() and proc.poll() is None and time.monotonic() - t0 < 300:
        time.sleep(0.01)
    return proc, time.monotonic() - t0


@pytest.fixture(scope="module")
def user_run(tmp_path_factory):
    """(the snapshots, the clean run's folder, its final outputs' sha256, seconds from the recorded
    inputs to the run's end)."""
    base = tmp_path_factory.mktemp("inputs")
    snaps = base / "snaps"
    subprocess.run([sys.executable, "-m", "pipeline", "synth", "--out", str(snaps), "--scene", SCENE,
                    "--n", "16", "--snapshots", str(len(NAMES)), "--seed", "3"],
                   check=True, capture_output=True)
    assert sorted(p.name for p in snaps.iterdir()) == NAMES
    folder = base / "clean"
    proc, _ = _start(folder, _folder(folder, snaps))
    t0 = time.monotonic()
    text, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, text[-3000:]
    took = time.monotonic() - t0
    return snaps, folder, final_outputs(folder / "out"), took


def _frames(out: Path) -> list[str]:
    """The frames of the Time Machine (its frame list: one pyramid per line)."""
    return [Path(line).stem for line in (out / "pyramids" / "frames.txt").read_text().split()]


def test_a_snapshot_vanishing_mid_run_fails_only_its_frame(tmp_path, user_run):
    snaps, _, sums, took = user_run
    case = "a snapshot vanishes mid-run, put back, rerun"
    for i, moment in enumerate(moments(case, 0.0, max(1.0, 0.8 * took))):
        victim = random.Random(f"{SEED}-{case}-{i}").choice(NAMES)
        folder = tmp_path / str(i)
        configfile = _folder(folder, snaps)
        where = f"try {i}: {victim} at {moment:.2f} s after the plan (seed {SEED})"
        proc, _ = _start(folder, configfile)
        time.sleep(moment)
        finished = proc.poll() is not None
        (folder / "away").mkdir()
        shutil.move(folder / "snaps" / victim, folder / "away" / victim)
        text, _ = proc.communicate(timeout=300)
        out = folder / "out"
        assert "latency" not in text and "Traceback" not in text, f"{where}:\n{text[-3000:]}"
        failed = failed_jobs(text)
        readers = {("remap", f"out/work/{victim}.particles"), ("frame_meta", f"out/work/{victim}.meta.json")}
        assert failed <= readers, f"jobs failed that do not read {victim}, {where}: {failed}\n{text[-3000:]}"
        assert (proc.returncode != 0) == bool(failed), f"{where}: rc {proc.returncode}, failed {failed}"
        for rule, _ in failed:
            log = (out / "logs" / rule / f"{victim}.log").read_text()
            errors = [line for line in log.splitlines() if line.startswith("error: ")]
            assert len(errors) == 1 and errors[0].startswith(f"error: snaps/{victim}: ") and \
                "Traceback" not in log, f"{where}: {rule} log {log}"
        if failed and victim != REFERENCE:
            for name in NAMES:
                if name != victim:
                    assert (out / "frames" / f"{name}.png").exists() and (out / "pyramids" / f"{name}.dzi").exists(), \
                        f"{name}'s frame did not finish when {victim} vanished, {where}"
        shutil.move(folder / "away" / victim, folder / "snaps" / victim)
        again = snakemake(folder, configfile)
        assert again.returncode == 0, f"{where}: the rerun failed\n{again.stdout[-3000:]}"
        assert final_outputs(out) == sums, f"outputs differ from a clean run, {where}"
        outcome = (f"its frame's {' and '.join(sorted(r for r, _ in failed))} failed (one line naming it), "
                   + ("the other frames finished" if victim != REFERENCE else "the other frames wait for its limits")
                   if failed else "read already: run rc 0") + "; put back, rerun rc 0, outputs identical"
        record(case, moment, ("finished before; " if finished else "") + outcome, victim=victim)


def test_a_snapshot_gone_before_the_run_is_said_and_its_return_too(tmp_path, user_run):
    _, clean, sums, _ = user_run
    case = "a snapshot gone before the run, put back"
    folder = tmp_path / "run"
    shutil.copytree(clean, folder, symlinks=True)
    configfile = folder / "config.yaml"
    out = folder / "out"
    (folder / "away").mkdir()
    for i in range(TRIES):
        victim = random.Random(f"{SEED}-{case}-{i}").choice(NAMES)
        where = f"try {i}: {victim} (seed {SEED})"
        shutil.move(folder / "snaps" / victim, folder / "away" / victim)
        gone = snakemake(folder, configfile)
        assert gone.returncode == 0, f"{where}\n{gone.stdout[-3000:]}"
        before, _, _ = gone.stdout.partition("Building DAG")             # said before the run
        assert f"snapshots: 1 of the last run's are gone ({victim}): the Time Machine has 2 frames now, " \
               "3 before" in before, f"{where}\n{gone.stdout[:2000]}"
        moved = f"the limits' reference frame is {NAMES[1]} now, {REFERENCE} before"
        assert (moved in before) == (victim == REFERENCE), f"{where}\n{before}"
        assert _frames(out) == [n for n in NAMES if n != victim], where
        shutil.move(folder / "away" / victim, folder / "snaps" / victim)
        back = snakemake(folder, configfile)
        assert back.returncode == 0, f"{where}\n{back.stdout[-3000:]}"
        assert f"snapshots: 1 added since the last run ({victim}): 3 frames now" in \
            back.stdout.partition("Building DAG")[0], f"{where}\n{back.stdout[:2000]}"
        assert _frames(out) == NAMES and final_outputs(out) == sums, f"outputs differ from a clean run, {where}"
        record(case, victim, "said before the run" + (" with the new limits' reference" if moved in before else "")
               + f", {len(NAMES) - 1} frames, rc 0; put back: said added, outputs identical")
