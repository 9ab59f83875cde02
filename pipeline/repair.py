"""What a run finds damaged or incomplete in an output folder, and what it removes so that
Snakemake makes it again (docs/reliability.md, "Repair"). Used by the workflow's start
(pipeline/runtime.py, with the output lock held) and by ``pipeline verify OUT``.

* **Intermediates** (``OUT/work/*.particles``, ``*.layers``): a folder whose completion marker
  (pipeline/atomic.py) is missing or lists a file that is gone, or whose ``.snakemake_timestamp``
  is gone -- a job killed before its rename never leaves one, but Snakemake killed while it
  deleted a temp() folder does. Removed at the
  start: Snakemake makes it again where a later stage still needs it, never trusts it.
* **Final outputs**: every frame's pyramid (``pyramids/NAME.dzi`` + ``NAME_files/``, whose
  ``.complete.json`` is the frame's checksum manifest: each tile's size and sha256), every
  video row (``timemachine/<dataset>/<level>/<row>/``, its manifest likewise) and every frame
  image (``frames/NAME.png``). ``check(deep=False)`` -- the workflow's start -- reads each
  descriptor and compares each file's size with its manifest and each PNG's end chunk;
  ``check(deep=True)`` -- ``pipeline verify`` -- also compares each sha256 and decodes every
  tile, frame and video (PIL; ffmpeg). ``pipeline verify`` writes what it found damaged to
  ``OUT/verify.json``; the next run's start removes those outputs as well.
* **Removing** a damaged pyramid removes its descriptor (Snakemake then reruns the pyramid job,
  and what reads it: the frame list, the videos), a damaged video row its folder and the Time
  Machine's tm.json (so that the timemachine job asks for the row again), a damaged frame its
  file (its chain is made again from the snapshot).
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from .atomic import MARKER, incomplete

VERIFY_NAME = "verify.json"
INTERMEDIATE_FOLDERS = (".particles", ".layers")
SNAKEMAKE_TIMESTAMP = ".snakemake_timestamp"   # what Snakemake writes in a finished directory() output


@dataclass
class Damage:
    path: str          # what is removed to have it made again
    reason: str

    def line(self) -> str:
        return f"{self.path}: {self.reason}"


# --- intermediates -----------------------------------------------------------------------------

def incomplete_intermediates(out) -> list[Damage]:
    work = Path(out) / "work"
    found = []
    try:
        entries = sorted(os.scandir(work), key=lambda e: e.name)
    except OSError:
        return found
    for entry in entries:
        if entry.name.startswith(".") or not entry.name.endswith(INTERMEDIATE_FOLDERS):
            continue
        if not entry.is_dir(follow_symlinks=False):
            found.append(Damage(entry.path, "not a folder"))
            continue
        reason = incomplete(entry.path, sizes=False)
        if reason is None and not os.path.exists(os.path.join(entry.path, SNAKEMAKE_TIMESTAMP)):
            # Snakemake touches it in a directory() output once the job is done: gone, the folder
            # was being deleted (its files may still all be there; its mtime is not the job's)
            reason = f"Snakemake's {SNAKEMAKE_TIMESTAMP} is gone: it was partly deleted"
        if reason is not None:
            found.append(Damage(entry.path, f"incomplete intermediate: {reason}"))
    return found


# --- final outputs -----------------------------------------------------------------------------

def _png_end_ok(path: Path) -> bool:
    """A PNG ends in its IEND chunk (12 bytes): a truncated one does not."""
    try:
        with open(path, "rb") as fh:
            fh.seek(-12, os.SEEK_END)
            return fh.read(12) == b"\0\0\0\0IEND\xaeB`\x82"
    except OSError:
        return False


def _decode_image(path: Path) -> str | None:
    from PIL import Image

    try:
        with Image.open(path) as image:
            image.load()
    except Exception as err:  # noqa: BLE001 -- any decoder error is damage
        return f"does not decode ({type(err).__name__}: {err})"
    return None


def _decode_video(path: Path) -> str | None:
    import imageio_ffmpeg              # the ffmpeg the video stage encodes with

    try:
        proc = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-v", "error", "-xerror", "-i", str(path),
                               "-f", "null", "-"], capture_output=True, text=True, timeout=600)
    except subprocess.TimeoutExpired:
        return "ffmpeg did not finish decoding it in 600 s"
    if proc.returncode != 0 or proc.stderr.strip():
        return f"does not decode (ffmpeg: {proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else proc.returncode})"
    return None


def _check_folder(folder: Path, deep: bool, decode) -> str | None:
    """A final output folder against its manifest; one made before outputs had manifests (no
    marker at all) is decoded only (``deep``)."""
    if (folder / MARKER).exists():
        reason = incomplete(folder, sizes=True, checksums=deep)
        if reason is not None:
            return reason
        files = sorted(json.loads((folder / MARKER).read_text())["files"])
    else:
        files = sorted(str(p.relative_to(folder)) for p in folder.rglob("*")   # (not Snakemake's
                       if p.is_file() and not p.name.startswith("."))          # .snakemake_timestamp)
    if deep:
        for rel in files:
            bad = decode(folder / rel)
            if bad:
                return f"{rel} {bad}"
    return None


def check_pyramid(dzi: Path, deep: bool) -> str | None:
    from .errors import InputError
    from .pyramid import DeepZoom

    try:
        pyramid = DeepZoom(dzi)
    except InputError as err:
        return f"damaged descriptor: {err.message}"
    if not pyramid.files.is_dir():
        return f"no tile folder {pyramid.files.name}"
    levels = {p.name for p in pyramid.files.iterdir() if p.is_dir()}
    if levels != {str(k) for k in range(pyramid.max_level + 1)}:
        return f"its tile folder has levels {sorted(levels, key=int)}, not 0..{pyramid.max_level}"
    return _check_folder(pyramid.files, deep, _decode_image)


def video_rows(out) -> list[Path]:
    """``timemachine/<dataset>/<level>/<row>/`` folders."""
    tm = Path(out) / "timemachine"
    rows = []
    for dataset in sorted(tm.glob("*/")) if tm.is_dir() else []:
        if dataset.name in ("viewer",) or dataset.name.endswith("_files"):
            continue
        for level in sorted(dataset.iterdir()):
            if level.is_dir() and level.name.isdigit():
                rows += sorted(r for r in level.iterdir() if r.is_dir() and r.name.isdigit())
    return rows


def damaged_outputs(out, deep: bool = False, counts: dict | None = None) -> list[Damage]:
    """The final outputs under ``out`` that are damaged (see the module's docstring)."""
    out = Path(out)
    counts = {} if counts is None else counts
    found = []
    for dzi in sorted((out / "pyramids").glob("*.dzi")):
        counts["pyramids"] = counts.get("pyramids", 0) + 1
        reason = check_pyramid(dzi, deep)
        if reason:
            found.append(Damage(str(dzi), reason))
    for row in video_rows(out):
        counts["video rows"] = counts.get("video rows", 0) + 1
        reason = _check_folder(row, deep, _decode_video)
        if reason:
            found.append(Damage(str(row), f"video row: {reason}"))
    for png in sorted((out / "frames").glob("*.png")):
        counts["frames"] = counts.get("frames", 0) + 1
        reason = None if _png_end_ok(png) else "truncated (no IEND chunk at its end)"
        if reason is None and deep:
            reason = _decode_image(png)
        if reason:
            found.append(Damage(str(png), f"frame: {reason}"))
    return found


def flagged(out) -> list[Damage]:
    """What ``pipeline verify`` flagged in ``OUT/verify.json`` and is still as it found it."""
    path = Path(out) / VERIFY_NAME
    try:
        doc = json.loads(path.read_text())
        when = float(doc["time"])
        entries = [Damage(d["path"], d["reason"]) for d in doc["damaged"]]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    still = []
    for d in entries:
        try:
            if os.stat(d.path).st_mtime <= when:          # not made again since
                still.append(Damage(d.path, f"flagged by pipeline verify: {d.reason}"))
        except OSError:
            pass
    return still


def write_verify(out, damaged: list[Damage], counts: dict) -> Path:
    from .atomic import write_text

    path = Path(out) / VERIFY_NAME
    write_text(path, json.dumps({"time": time.time(), "counts": counts,
                                 "damaged": [d.__dict__ for d in damaged]}, indent=1) + "\n")
    return path


def remove(damage: Damage, out=None) -> None:
    """Remove a damaged output; for a video row also the Time Machine's ``tm.json`` (written
    last): Snakemake does not make a missing input again for a job whose outputs are there, and
    the video rows are the timemachine job's inputs only."""
    path = Path(damage.path)
    if out is not None and damage.reason.startswith(("video row", "flagged by pipeline verify: video row")):
        try:
            (Path(out) / "timemachine" / "tm.json").unlink()
        except FileNotFoundError:
            pass
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except FileNotFoundError:
            pass


def at_start(out, dry_run: bool, err) -> list[Damage]:
    """The workflow's start: find incomplete intermediates, damaged final outputs (quick check)
    and what ``pipeline verify`` flagged; remove them (not in a dry run), one line each."""
    found = incomplete_intermediates(out) + damaged_outputs(out)
    seen = {d.path for d in found}
    found += [d for d in flagged(out) if d.path not in seen]
    for d in found:
        if not dry_run:
            remove(d, out)
        print(f"{'damaged' if not dry_run else 'damaged (a run makes it again)'}: {d.line()}"
              f"{'; removed, to be made again' if not dry_run else ''}", file=err)
    if not dry_run:
        try:
            (Path(out) / VERIFY_NAME).unlink()
        except FileNotFoundError:
            pass
    return found
