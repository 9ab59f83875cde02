"""Fault suite, snapshots that change (issue 27, item 7; docs/reliability.md, "Snapshots that
change"): a real local Snakemake run of a user's snapshots (a glob of three `pipeline synth`
files, config ``snapshots: snaps/snap_*``) whose plan records its inputs (OUT/inputs/).

* A snapshot vanishes at a random moment of the run (in its progress: after k of its jobs, plus
  up to 0.5 s; one that no job has read yet, chosen at random, where there is one): only the jobs that read it fail (its frame's remap and header
  metadata), each with the reader's one line naming the file in its log; no other job fails,
  Snakemake says nothing of "filesystem latency"; the other frames finish (where the vanished
  one is not the limits' reference).
* Then the same command with it still gone: the run says so before its jobs (and that the
  limits' reference frame moved, where it did), makes a Time Machine of the others, rc 0; put
  back, the run says it was added and ends with final outputs byte for byte a clean run's.

The tries run side by side, each in its own folder with its own copy of the snapshots.
"""
from __future__ import annotations

import random
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from faults_util import SEED, TRIES, Progress, final_outputs, record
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


@pytest.fixture(scope="module")
def user_run(tmp_path_factory):
    """(the snapshots, the final outputs' sha256 of a clean run of them)."""
    base = tmp_path_factory.mktemp("inputs")
    snaps = base / "snaps"
    subprocess.run([sys.executable, "-m", "pipeline", "synth", "--out", str(snaps), "--scene", SCENE,
                    "--n", "16", "--snapshots", str(len(NAMES)), "--seed", "3"],
                   check=True, capture_output=True)
    assert sorted(p.name for p in snaps.iterdir()) == NAMES
    folder = base / "clean"
    run = snakemake(folder, _folder(folder, snaps))
    assert run.returncode == 0, run.stdout[-3000:]
    return snaps, final_outputs(folder / "out")


def _frames(out: Path) -> list[str]:
    """The frames of the Time Machine (its frame list: one pyramid per line)."""
    return [Path(line).stem for line in (out / "pyramids" / "frames.txt").read_text().split()]


def _try(i: int, folder: Path, snaps: Path, sums: dict) -> list[tuple]:
    """One try: a snapshot vanishes at a random moment of a run (in its progress: after k of its
    jobs, plus up to 0.5 s); the same command with it still gone; then with it put back.
    Returns (case, moment, outcome) of both cases."""
    rng = random.Random(f"{SEED}-inputs-{i}")
    configfile = _folder(folder, snaps)
    out = folder / "out"
    case = "a snapshot vanishes mid-run"
    run = Progress(snakemake_command(folder, configfile))
    moment = run.strike(rng, early=False)
    # one that no job has read yet, where there is one (else: one read already)
    unread = [n for n in NAMES if not (out / "logs" / "remap" / f"{n}.log").exists()
              and not (out / "work" / f"{n}.meta.json").exists()]
    victim = rng.choice(unread or NAMES)
    (folder / "away").mkdir()
    shutil.move(folder / "snaps" / victim, folder / "away" / victim)
    text = run.finish()
    where = f"try {i}: {victim} vanished {moment or 'after the run'} (seed {SEED})"
    assert "latency" not in text and "Traceback" not in text, f"{where}:\n{text[-3000:]}"
    failed = failed_jobs(text)
    readers = {("remap", f"out/work/{victim}.particles"), ("frame_meta", f"out/work/{victim}.meta.json")}
    assert failed <= readers, f"jobs failed that do not read {victim}, {where}: {failed}\n{text[-3000:]}"
    assert (run.proc.returncode != 0) == bool(failed), f"{where}: rc {run.proc.returncode}, failed {failed}"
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
    outcomes = [(case, moment or "after the run", (
        f"its frame's {' and '.join(sorted(r for r, _ in failed))} failed (one line naming it), "
        + ("the other frames finished" if victim != REFERENCE else "the others wait for its limits")
        if failed else "read already: rc 0"), victim)]

    # the same command, the snapshot still gone: said before the run, a shorter Time Machine
    case = "a snapshot gone before the run, put back"
    gone = snakemake(folder, configfile)
    assert gone.returncode == 0, f"{where}\n{gone.stdout[-3000:]}"
    before = gone.stdout.partition("Building DAG")[0]
    assert f"snapshots: 1 of the last run's are gone ({victim}): the Time Machine has 2 frames now, " \
           "3 before" in before, f"{where}\n{gone.stdout[:2000]}"
    moved = f"the limits' reference frame is {NAMES[1]} now, {REFERENCE} before"
    assert (moved in before) == (victim == REFERENCE), f"{where}\n{before}"
    assert _frames(out) == [n for n in NAMES if n != victim], where
    # put back: said as added, and the run is the clean one again
    shutil.move(folder / "away" / victim, folder / "snaps" / victim)
    back = snakemake(folder, configfile)
    assert back.returncode == 0, f"{where}\n{back.stdout[-3000:]}"
    assert f"snapshots: 1 added since the last run ({victim}): 3 frames now" in \
        back.stdout.partition("Building DAG")[0], f"{where}\n{back.stdout[:2000]}"
    assert _frames(out) == NAMES and final_outputs(out) == sums, f"outputs differ from a clean run, {where}"
    outcomes[0] = (*outcomes[0][:2], outcomes[0][2] + "; the same command: rc 0 without it, then put back: "
                   "outputs identical", victim)
    outcomes.append((case, victim, "said before the run" + (", with the new limits' reference" if moved in before
                                                           else "") + ", 2 frames, rc 0; put back: said added, "
                     "outputs identical", victim))
    return outcomes


def test_snapshots_that_vanish_or_return(tmp_path, user_run):
    """The tries run side by side, each in its own folder with its own copy of the snapshots."""
    snaps, sums = user_run
    with ThreadPoolExecutor(TRIES) as pool:
        tries = [pool.submit(_try, i, tmp_path / str(i), snaps, sums) for i in range(TRIES)]
        results = [t.result() for t in tries]
    for outcomes in results:
        for case, moment, outcome, victim in outcomes:
            record(case, moment, outcome, victim=victim)
