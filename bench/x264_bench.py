"""The Time Machine's H.264 settings by measurement: libx264 presets × CRF against the quality of
the decoded video (PSNR against the pyramid it was made from) and the encoder's CPU time, for
1424 × 800 video tiles (CREATE Lab's size) made exactly as the `video` stage makes them.

    .venv/bin/python bench/x264_bench.py                    # builds the frames, then the grid
    .venv/bin/python bench/x264_bench.py --frames 'DIR/pyramids/*.dzi'   # frames already made

1. The frames: a synthetic universe sequence (``--snapshots``, ``--n``) through the real workflow
   (profiles/default) up to every frame's Deep Zoom pyramid, ``--width`` px wide, so that its
   finest Time Machine level holds several 1424 × 800 videos.
2. Every video tile of one row of that level is cut from the pyramids (``DeepZoom.read_region``,
   as ``pipeline.video`` reads them) and encoded with ``video.ffmpeg_command`` (the stage's own
   options: yuv420p, a keyframe every ``gop`` frames, no B-frames) on one thread, for every
   preset × CRF: the encoder's CPU seconds (user + system of the ffmpeg process), the bytes.
3. Each video is decoded again (ffmpeg, rgb24) and compared with its source pixels: PSNR over
   all frames and channels (RGB, 8 bits), and the worst frame's PSNR.

Prints a table and writes bench/results/x264.json and bench/results/x264.md (the table that
docs/timemachine.md shows). Figures are this run's, on a shared machine (load beside them).
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow")
CRFS = (18, 21, 24, 27, 30)


def build_frames(work: Path, snapshots: int, n: int, width: int) -> list[str]:
    """The sequence's pyramids, made by the workflow (frames and pyramids only)."""
    config = {"output": "out", "synthetic": {"n": n, "snapshots": snapshots, "seed": 1},
              "scene": str(ROOT / "config" / "scenes" / "demo.yaml"),
              "remap": {"matrix": "3,1,0;2,1,0;0,2,1"}, "resolution": {"width": width},
              "threads": os.cpu_count()}
    work.mkdir(parents=True, exist_ok=True)
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(ROOT / "Snakefile"),
           "--directory", str(work), "--configfile", str(work / "config.yaml"),
           "--profile", str(ROOT / "profiles" / "default"), "--cores", str(os.cpu_count()),
           "out/pyramids/frames.txt"]
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if res.returncode:
        sys.exit(f"the workflow failed:\n{res.stdout[-3000:]}")
    return [str(work / line) if not os.path.isabs(line) else line
            for line in (work / "out" / "pyramids" / "frames.txt").read_text().split()]


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def encode(path: Path, clips: np.ndarray, fps: float, crf: int, gop: int, preset: str) -> float:
    """Encode (frames, vh, vw, 3) uint8 with the video stage's command, one thread; CPU s."""
    from pipeline.video import ffmpeg_command
    f, vh, vw, _ = clips.shape
    before = children_cpu()
    proc = subprocess.Popen(ffmpeg_command(path, vw, vh, fps, crf, gop, preset, 1),
                            stdin=subprocess.PIPE)
    proc.stdin.write(np.ascontiguousarray(clips).data)
    proc.stdin.close()
    if proc.wait():
        sys.exit(f"ffmpeg failed for {path}")
    return children_cpu() - before


def decode(path: Path, vw: int, vh: int) -> np.ndarray:
    import imageio_ffmpeg
    raw = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-loglevel", "error",
                          "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"],
                         stdout=subprocess.PIPE, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, vh, vw, 3)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(255.0 ** 2 / mse)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default=None, help="glob of existing frame pyramids (*.dzi)")
    ap.add_argument("--max-frames", type=int, default=40, help="the first frames of --frames")
    ap.add_argument("--snapshots", type=int, default=40)
    ap.add_argument("--n", type=int, default=48)
    ap.add_argument("--width", type=int, default=2848)
    ap.add_argument("--videos", type=int, default=2, help="video tiles of the first row encoded "
                    "(side by side, not overlapping)")
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--crfs", default=",".join(map(str, CRFS)))
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--gop", type=int, default=10)
    ap.add_argument("--work", default="/tmp/gaepsi_x264_bench")
    ap.add_argument("--docs", action="store_true", help="write the table into docs/timemachine.md")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "x264.json"))
    args = ap.parse_args(argv)
    from pipeline.video import DEFAULTS, Layout, open_frames
    work = Path(args.work)
    load0 = os.getloadavg()
    paths = sorted(glob.glob(args.frames))[:args.max_frames] if args.frames else \
        build_frames(work / "frames", args.snapshots, args.n, args.width)
    frames = open_frames(paths)
    vw, vh = DEFAULTS["video_width"], DEFAULTS["video_height"]
    layout = Layout(frames[0].width, frames[0].height, vw, vh)
    level = layout.nlevels - 1                       # the full-size level
    dzi = layout.dzi_level(level)
    stride = layout.tile_width * layout.tile_stride  # non-overlapping neighbours (= vw)
    cols = min(args.videos, -(-layout.level_size(level)[0] // stride))
    clips = [np.stack([f.read_region(dzi, c * stride, c * stride + vw, 0, vh) for f in frames])
             for c in range(cols)]
    pixels = sum(c.shape[0] * vw * vh for c in clips)
    print(f"{len(frames)} frames of {frames[0].width} x {frames[0].height}; {cols} video(s) of "
          f"{vw} x {vh} from level {level}; load {load0[0]:.1f}", flush=True)
    vids = work / "videos"
    shutil.rmtree(vids, ignore_errors=True)
    vids.mkdir(parents=True)
    rows = []
    for preset in args.presets.split(","):
        for crf in map(int, args.crfs.split(",")):
            cpu, size, scores, worst = 0.0, 0, [], math.inf
            for c, clip in enumerate(clips):
                path = vids / f"{preset}_{crf}_{c}.mp4"
                cpu += encode(path, clip, args.fps, crf, args.gop, preset)
                size += path.stat().st_size
                back = decode(path, vw, vh)
                if back.shape != clip.shape:
                    sys.exit(f"{path}: decoded {back.shape}, expected {clip.shape}")
                scores.append(psnr(back, clip))
                worst = min(worst, min(psnr(b, a) for a, b in zip(clip, back)))
                path.unlink()
            mse = np.mean([10 ** (-s / 10) for s in scores])   # PSNR of all videos together
            row = {"preset": preset, "crf": crf, "cpu_seconds": round(cpu, 3),
                   "px_per_cpu_second": pixels / cpu, "frames_per_cpu_second": pixels / vw / vh / cpu,
                   "bytes_per_frame": size / (pixels / vw / vh),
                   "bits_per_pixel": 8 * size / pixels,
                   "psnr_db": round(-10 * math.log10(mse), 2), "worst_frame_psnr_db": round(worst, 2)}
            rows.append(row)
            print(f"{preset:>10} crf {crf:>2}: {row['px_per_cpu_second'] / 1e6:7.1f} Mpx/CPU s, "
                  f"{row['bits_per_pixel']:.4f} bit/px, PSNR {row['psnr_db']:.2f} dB "
                  f"(worst frame {worst:.2f})", flush=True)
    result = {"what": "libx264 presets x CRF at 1424x800: encoder CPU time and PSNR of the "
                      "decoded videos against the pyramids (bench/x264_bench.py)",
              "frames": len(frames), "frame_size": [frames[0].width, frames[0].height],
              "videos": cols, "video_size": [vw, vh], "fps": args.fps, "gop": args.gop,
              "threads": 1, "load_average_before": load0, "load_average_after": os.getloadavg(),
              "cpus": os.cpu_count(), "rows": rows}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    Path(args.out).with_suffix(".md").write_text(table(result) + "\n")
    print(table(result))
    print(f"wrote {args.out}")
    if args.docs:
        sys.path.insert(0, str(ROOT / "bench"))
        from raster_common import write_doc_section
        write_doc_section(ROOT / "docs" / "timemachine.md", "x264", table(result))
    return 0


def table(result: dict) -> str:
    """The markdown table: one row per preset, PSNR / Mpx per CPU s / bits per pixel per CRF."""
    crfs = sorted({r["crf"] for r in result["rows"]})
    by = {(r["preset"], r["crf"]): r for r in result["rows"]}
    presets = [p for p in PRESETS if any(k[0] == p for k in by)]
    head = "| preset | " + " | ".join(f"CRF {c}" for c in crfs) + " |"
    lines = [f"{result['frames']} frames, {result['videos']} video(s) of "
             f"{result['video_size'][0]} × {result['video_size'][1]}, one thread; each cell: "
             "PSNR of the decoded video against the pyramid (dB) / encoder Mpx per CPU second "
             f"/ bits per pixel. Load average {result['load_average_before'][0]:.1f} at the "
             "start.", "", head, "|---|" + "---|" * len(crfs)]
    for p in presets:
        cells = []
        for c in crfs:
            r = by.get((p, c))
            cells.append("" if r is None else f"{r['psnr_db']:.1f} / "
                         f"{r['px_per_cpu_second'] / 1e6:.0f} / {r['bits_per_pixel']:.3f}")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
