"""Fault suite, damaged and incomplete outputs (issue 27; docs/reliability.md, "Repair"): a clean
small demo run (particles and layers kept), copied; in the copy one output damaged at a random
place -- a tile truncated, a video truncated, a frame's descriptor garbled, a particles folder
half deleted with a newer time (Snakemake killed while it removed it) -- then the same command:
the run says what it removes, makes it again, and ends (rc 0) with final outputs byte for byte
those of the clean run. ``pipeline verify`` lists the damage first (and a dry run says it)."""
from __future__ import annotations

import os
import random
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from faults_util import SEED, TRIES, clean_run, final_outputs, record  # noqa: F401
from test_workflow_util import snakemake

pytestmark = [pytest.mark.faults, pytest.mark.slow]

PIPELINE = str(Path(sys.executable).with_name("pipeline"))


def _truncate(path: Path, rng) -> str:
    size = path.stat().st_size
    keep = rng.randrange(0, size)
    with open(path, "r+b") as fh:
        fh.truncate(keep)
    return f"{path.name} cut to {keep} of {size} bytes"


def damage_tile(out: Path, rng) -> tuple[str, str]:
    tiles = sorted(p for p in (out / "pyramids").rglob("*.png"))
    tile = rng.choice(tiles)
    return _truncate(tile, rng), str(tile.relative_to(out))


def damage_video(out: Path, rng) -> tuple[str, str]:
    video = rng.choice(sorted((out / "timemachine").rglob("*.mp4")))
    return _truncate(video, rng), str(video.relative_to(out))


def damage_descriptor(out: Path, rng) -> tuple[str, str]:
    dzi = rng.choice(sorted((out / "pyramids").glob("*.dzi")))
    text = dzi.read_bytes()
    cut = rng.randrange(1, len(text) - 1)
    dzi.write_bytes(text[:cut] + b"\x00garbage")
    return f"{dzi.name} garbled at byte {cut}", str(dzi.relative_to(out))


def damage_particles(out: Path, rng) -> tuple[str, str]:
    folder = rng.choice(sorted((out / "work").glob("*.particles")))
    entries = sorted(folder.iterdir())
    gone = rng.sample(entries, rng.randrange(1, len(entries)))     # a part of it, marker or not
    for path in gone:
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    now = time.time()
    os.utime(folder, (now, now))                                    # newer than what was made from it
    return f"{folder.name} without {', '.join(p.name for p in gone)}", str(folder.relative_to(out))


CASES = {"truncated tile": damage_tile, "truncated video": damage_video,
         "garbled descriptor": damage_descriptor, "half-deleted particles folder": damage_particles}


def _try(i: int, clean: Path, folder: Path, sums: dict) -> list[tuple]:
    """One try: one output of every kind damaged at once (random places), verify, the same
    command. Returns (case, where, damage, verify's list used) per case."""
    rng = random.Random(f"{SEED}-{i}")
    shutil.copytree(clean, folder, symlinks=True)
    out = folder / "out"
    done = {case: damage(out, rng) for case, damage in CASES.items()}
    context = f"try {i} (seed {SEED}): " + "; ".join(what for what, _ in done.values())
    # verify lists each final output (decoding them), and nothing else
    verify = subprocess.run([PIPELINE, "verify", str(out)], capture_output=True, text=True, timeout=300)
    assert verify.returncode == 1 and "Traceback" not in verify.stderr, context + verify.stderr
    listed = [line.split(": ")[1] for line in verify.stdout.splitlines() if line.startswith("damaged: ")]
    for case, (what, where) in done.items():
        target = str(out / where)
        assert any(target == p or target.startswith(p + "/") or
                   (p.endswith(".dzi") and target.startswith(p[:-4] + "_files/")) for p in listed), \
            f"{case} not listed by verify: {context}\n{verify.stdout}"
    assert len(listed) <= len(done), verify.stdout
    if i % 2:
        (out / "verify.json").unlink()        # without verify's list: the run's own check finds them
    if i == 0:
        dry = snakemake(folder, folder / "config.yaml", "-n")
        assert dry.stdout.count("damaged (a run makes it again): ") >= len(done) - 1, context + dry.stdout[-2000:]
    again = snakemake(folder, folder / "config.yaml")
    assert again.returncode == 0, context + "\n" + again.stdout[-3000:]
    assert again.stdout.count("removed, to be made again") >= len(done) - 1, context + again.stdout[-2000:]
    assert final_outputs(out) == sums, f"outputs differ from the clean run: {context}"
    check = subprocess.run([PIPELINE, "verify", str(out)], capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, context + check.stdout + check.stderr
    return [(case, where, what, i % 2 == 0) for case, (what, where) in done.items()]


def test_the_same_command_remakes_what_is_damaged(tmp_path, clean_run):
    """Each try damages one output of every kind at once (random places), so that each case is
    tried TRIES times at the cost of TRIES reruns; the tries run side by side (own copies)."""
    clean, sums, _ = clean_run
    with ThreadPoolExecutor(TRIES) as pool:
        tries = [pool.submit(_try, i, clean, tmp_path / str(i), sums) for i in range(TRIES)]
        results = [t.result() for t in tries]
    for entries in results:
        for case, where, what, listed in entries:
            record(case, where, "listed by verify, said, removed, remade; outputs identical", damage=what,
                   verify_list=listed)


def test_a_particles_folder_without_only_snakemakes_timestamp_is_remade(tmp_path, clean_run):
    """The one part of a half-deleted folder a random try rarely draws alone: Snakemake's own
    .snakemake_timestamp (its files all there, its time newer): listed by verify, remade."""
    clean, sums, _ = clean_run
    folder = tmp_path / "copy"
    shutil.copytree(clean, folder, symlinks=True)
    out = folder / "out"
    particles = sorted((out / "work").glob("*.particles"))[0]
    (particles / ".snakemake_timestamp").unlink()
    now = time.time()
    os.utime(particles, (now, now))
    verify = subprocess.run([PIPELINE, "verify", str(out)], capture_output=True, text=True, timeout=300)
    assert verify.returncode == 1, verify.stdout + verify.stderr
    assert f"damaged: {particles}: incomplete intermediate" in verify.stdout, verify.stdout
    again = snakemake(folder, folder / "config.yaml")
    assert again.returncode == 0, again.stdout[-3000:]
    assert final_outputs(out) == sums
