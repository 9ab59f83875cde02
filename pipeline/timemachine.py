"""``pipeline timemachine``: assemble a Time Machine from the video rows (docs/timemachine.md).

Checks that every video of the layout is there, then writes CREATE Lab's ``tm.json`` (datasets,
capture-times) and ``DATASET/r.json`` (geometry, frames, fps) — with their JSONP twins ``tm.js``
and ``r.js`` — plus our additions (redshifts, times, the physical width in Mpc/h for the scale
bar), installs our viewer (``index.html``, ``still.html``, ``viewer/``) and hard-links one frame's
Deep Zoom pyramid as ``still.dzi`` for the still viewer. ``tm.json`` is written last.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from .atomic import write_text
from .constants import KPC_CM, MPC_CM
from .errors import InputError
from .pyramid import files_dir
from .video import Layout, add_shared_arguments, dataset_id, open_frames, parse_size

VIEWER = Path(__file__).resolve().parent / "viewer"


def read_meta(paths, nframes: int) -> list[dict]:
    """Redshift, scale factor, cosmic time and physical width of each frame from remap's meta.json."""
    if len(paths) != nframes:
        raise InputError(f"{len(paths)} meta files for {nframes} frames", where="--meta")
    out = []
    for index, path in enumerate(paths):
        where = f"--meta {index}: {path}"
        try:
            meta = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise InputError("meta.json missing", where=where) from None
        except json.JSONDecodeError as err:
            raise InputError(f"not JSON ({err})", where=where) from None
        header = meta.get("header") or {}
        a, z = meta.get("a"), meta.get("redshift")   # the snapshot's time model (Snapshot.time_meta)
        if z is None and a is not None:
            z = 1.0 / a - 1.0
        if a is None and z is not None:
            a = 1.0 / (1.0 + z)
        if z is None:
            raise InputError("neither scale factor a nor redshift (meta.json is written by the remap stage "
                             "or the frame_meta rule from Snapshot.time_meta)", where=where)
        extent = meta.get("extent")
        if not (isinstance(extent, list) and len(extent) == 4):
            raise InputError("extent [x0, x1, y0, y1] missing", where=f"{where}: extent")
        unit_mpc = meta.get("length_unit_mpc_h")      # from the file's units (plan.length_unit_mpc_h)
        if unit_mpc is None:
            unit_mpc = float(header.get("UnitLength_in_cm", KPC_CM)) / MPC_CM   # default kpc/h
        unit_mpc = float(unit_mpc)
        t = meta.get("time_gyr")      # cosmic time of the snapshot's own cosmology (Snapshot.time)
        out.append({"redshift": float(z), "a": float(a), "time_gyr": None if t is None else float(t),
                    "width_mpc_h": (extent[1] - extent[0]) * unit_mpc,
                    "height_mpc_h": (extent[3] - extent[2]) * unit_mpc})
    return out


def capture_times(meta: list[dict], label: str) -> list[str]:
    if label == "time":
        if any(m["time_gyr"] is None for m in meta):
            raise InputError("time labels need each snapshot's cosmic time, which a snapshot whose file "
                             "states no cosmology (Ω_m, h) or no time lacks (`pipeline inspect` says why)",
                             where="--label", value=label)
        return [f"t = {m['time_gyr']:.3f} Gyr" for m in meta]
    return [f"z = {m['redshift']:.2f}" for m in meta]


def check_videos(layout: Layout, dataset_dir: Path) -> None:
    """Every ``<L>/<R>/<C>.mp4`` of the layout exists and is not empty (else InputError)."""
    for level, row, col in layout.videos():
        path = dataset_dir / str(level) / str(row) / f"{col}.mp4"
        if not path.is_file() or path.stat().st_size == 0:
            raise InputError("video missing (run `pipeline video` for this level and row with the same "
                             "--video-size/--tile-stride)", where=str(path))


def install_viewer(out: Path) -> None:
    """Copy the static viewer (index.html, still.html, viewer/) into ``out``."""
    for name in ("index.html", "still.html"):
        shutil.copyfile(VIEWER / name, out / name)
    target = out / "viewer"
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(VIEWER, target, ignore=shutil.ignore_patterns("*.html", "__pycache__"))


def link_still(dzi: Path, out: Path) -> None:
    """Hard-link (copy across file systems) a pyramid as ``out/still.dzi`` + ``out/still_files``."""
    target = files_dir(out / "still.dzi")
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(files_dir(dzi), target, copy_function=_link_or_copy)
    shutil.copyfile(dzi, out / "still.dzi")


def _link_or_copy(src, dst):
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def assemble(frame_paths, meta_paths, out, dataset: str | None = None, video_width: int = 1424,
             video_height: int = 800, tile_stride: int = 4, fps: float = 10.0, crf: int = 24,
             label: str = "redshift", title: str | None = None, still=None) -> dict:
    frames = open_frames(frame_paths)
    meta = read_meta(meta_paths, len(frames))
    layout = Layout(frames[0].width, frames[0].height, video_width, video_height, tile_stride)
    out = Path(out)
    dataset = dataset or dataset_id(video_width, video_height, fps, crf)
    check_videos(layout, out / dataset)
    still = Path(still) if still else frames[-1].path
    if not still.is_file():
        raise InputError("no such pyramid", where=f"--still {still}")
    r = layout.r_json(len(frames), fps)
    tm = {"name": title or out.name, "datasets": [{"id": dataset, "name": f"{video_height}p"}],
          "sizes": [f"{video_height}p"], "capture-times": capture_times(meta, label),
          "redshifts": [m["redshift"] for m in meta], "scale_factors": [m["a"] for m in meta],
          "times_gyr": [m["time_gyr"] for m in meta], "physical_width": meta[0]["width_mpc_h"],
          "physical_height": meta[0]["height_mpc_h"], "length_unit": "Mpc/h (comoving)",
          "still": "still.dzi"}
    write_text(out / dataset / "r.json", json.dumps(r, indent=1))
    write_text(out / dataset / "r.js", f"org.cmucreatelab.loadVideoset({json.dumps(r, indent=1)})\n")
    install_viewer(out)
    link_still(still, out)
    write_text(out / "tm.js", f"org.cmucreatelab.loadTimeMachine({json.dumps(tm, indent=1)})\n")
    write_text(out / "tm.json", json.dumps(tm, indent=1))
    return {"tm": tm, "r": r}


def add_arguments(parser) -> None:
    parser.fromfile_prefix_chars = "@"
    parser.add_argument("frames", nargs="+", help="the frames' pyramids {snap}.dzi in time order (or @list.txt)")
    parser.add_argument("--meta", nargs="+", required=True,
                        help="one {snap}.particles/meta.json per frame, same order")
    parser.add_argument("--out", required=True, help="the Time Machine folder TM")
    parser.add_argument("--dataset", default=None, help="dataset folder name (default crf<crf>-<fps>fps-<W>x<H>)")
    add_shared_arguments(parser)
    parser.add_argument("--label", choices=("redshift", "time"), default="redshift",
                        help="capture-time labels: redshift z or cosmic time in Gyr")
    parser.add_argument("--title", default=None)
    parser.add_argument("--still", default=None, help="pyramid shown by still.html (default: the last frame)")


def run(args) -> int:
    vw, vh = parse_size(args.video_size)
    result = assemble(args.frames, args.meta, args.out, args.dataset, vw, vh, args.tile_stride, args.fps,
                      args.crf, args.label, args.title, args.still)
    r = result["r"]
    print(f"{args.out}/tm.json: {r['frames']} frames, {r['nlevels']} levels, "
          f"{sum(i['rows'] * i['cols'] for i in r['level_info'])} videos")
    return 0
