"""The video stage on an E5-size row: CPU seconds per video pixel of one `pipeline video` job
(``pipeline.video.encode_row``: every frame's band read from its pyramid, PNG decoding, and the
row's tile videos encoded by ffmpeg/libx264) for a level 36570 px wide, the E5 frame's width,
at the Time Machine's defaults (1424 × 800 videos, tile stride 4, the default preset and CRF), or
``--tile-stride``, ``--preset``, ``--crf``, ``--encoders`` (ffmpeg processes per batch of columns;
each batch decodes its own band of every frame) given.

    .venv/bin/python bench/video_row_bench.py --frames '/tmp/gaepsi_x264_bench/frames/out/pyramids/*.dzi'

The frames' content is real render output: each of ``--count`` frames of the workflow's pyramids
(bench/x264_bench.py builds them; 2848 px wide) is read at full size and repeated side by side,
mirrored at every copy's edge, up to ``--width`` × ``--height``, then written as a Deep Zoom
pyramid (PNG tiles, as the pyramid stage writes them); the row's videos are then encoded with the
stage's own function on ``--encoders`` ffmpeg processes. CPU = this process (reading) + its
children (the encoders), so the rate is per core whatever the load. bench/huge_scaling.py charges
the E5 Time Machine's videos at this rate (bench/results/video_row.json).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import resource
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def cpu_self_children() -> tuple[float, float]:
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime


def wide_frame(src, width: int, height: int) -> np.ndarray:
    """``src``'s full-size level (DeepZoom) repeated side by side, every other copy mirrored
    (no seam), cut to height × width."""
    full = src.max_level
    w, h = src.level_size(full)
    img = src.read_region(full, 0, w, 0, min(h, height))
    if img.shape[0] < height:
        reps = -(-height // img.shape[0])
        img = np.concatenate([img if k % 2 == 0 else img[::-1] for k in range(reps)])[:height]
    reps = -(-width // w)
    return np.ascontiguousarray(np.concatenate(
        [img if k % 2 == 0 else img[:, ::-1] for k in range(reps)], axis=1)[:, :width])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", required=True, help="glob of the source pyramids (*.dzi)")
    ap.add_argument("--count", type=int, default=10, help="frames of the row's videos")
    ap.add_argument("--width", type=int, default=36570, help="the level's width (E5: 36570)")
    ap.add_argument("--height", type=int, default=800, help="rows of the frames (one video row)")
    ap.add_argument("--encoders", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--preset", default=None, help="x264 preset (default: the video stage's)")
    ap.add_argument("--crf", type=int, default=None, help="CRF (default: the video stage's)")
    ap.add_argument("--tile-stride", type=int, default=None,
                    help="videos per video size along each axis (default: the video stage's)")
    ap.add_argument("--work", default="/tmp/gaepsi_video_row_bench")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "video_row.json"))
    args = ap.parse_args(argv)
    from pipeline.pyramid import DeepZoom, DeepZoomWriter
    from pipeline.video import DEFAULTS, Layout, encode_row
    preset = args.preset or DEFAULTS["preset"]
    crf = DEFAULTS["crf"] if args.crf is None else args.crf
    stride = DEFAULTS["tile_stride"] if args.tile_stride is None else args.tile_stride
    sources = sorted(glob.glob(args.frames))[:args.count]
    if len(sources) < args.count:
        sys.exit(f"{args.frames}: {len(sources)} pyramids, --count {args.count}")
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    t = time.perf_counter()
    paths = []
    for k, src in enumerate(sources):
        img = wide_frame(DeepZoom(src), args.width, args.height)
        path = work / f"frame_{k:03d}.dzi"
        with DeepZoomWriter(path, args.width, args.height, format="png") as dz:
            for j in range(0, args.height, 256):
                dz.write_rows(img[j:j + 256])
        paths.append(str(path))
    t_frames = time.perf_counter() - t
    vw, vh = DEFAULTS["video_width"], DEFAULTS["video_height"]
    layout = Layout(args.width, args.height, vw, vh, stride)
    level = layout.nlevels - 1
    load0 = os.getloadavg()
    s0, c0 = cpu_self_children()
    t = time.perf_counter()
    info = encode_row(paths, level, 0, work / "tm" / str(level) / "0", vw, vh,
                      stride, DEFAULTS["fps"], crf, DEFAULTS["gop"], preset,
                      args.encoders)
    wall = time.perf_counter() - t
    s1, c1 = cpu_self_children()
    cpu = (s1 - s0) + (c1 - c0)
    out = {"what": "one `pipeline video` job (encode_row) on a row of an E5-width level",
           "level_width": args.width, "frame_height": args.height, "level": level,
           "frames": info["frames"], "videos": info["videos"], "video_size": [vw, vh],
           "tile_stride": stride, "preset": preset, "crf": crf,
           "gop": DEFAULTS["gop"], "encoders": args.encoders, "video_pixels": info["pixels"],
           "bytes": info["bytes"], "wall_s": round(wall, 2),
           "cpu_s": round(cpu, 2), "cpu_s_reading": round(s1 - s0, 2),
           "cpu_s_encoding": round(c1 - c0, 2),
           "seconds_per_video_pixel": cpu / info["pixels"],
           "video_pixels_per_cpu_s": info["pixels"] / cpu,
           "frames_prepared_s": round(t_frames, 1),
           "sources": sources, "load_average_before": load0, "load_average_after": os.getloadavg(),
           "cpus": os.cpu_count()}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(args.out).with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    tmp.replace(args.out)
    print(f"{info['videos']} videos x {info['frames']} frames of {vw}x{vh} ({preset}, CRF {crf}) "
          f"from a {args.width}-wide level: {cpu:.1f} CPU s ({s1 - s0:.1f} reading, "
          f"{c1 - c0:.1f} encoding), {wall:.1f} s wall, load {load0[0]:.1f}")
    print(f"{info['pixels'] / cpu / 1e6:.1f} Mpx of video per CPU second; wrote {args.out}")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
