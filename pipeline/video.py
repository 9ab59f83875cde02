"""Per-tile Time Machine videos in CREATE Lab's timemachine-creator layout (docs/timemachine.md).

Geometry (``Layout``), for a W × H frame and videos of video_width × video_height (vw × vh):

* Levels: subsample s = 1, 2, 4, … until vw·s ≥ W and vh·s ≥ H; ``nlevels`` of them, level 0 the
  coarsest (largest s), level nlevels−1 full size; ``level_scale`` is 2. Level L shows the Deep
  Zoom level of the same size, ceil(W/s) × ceil(H/s) (pipeline.pyramid).
* Tiles: video (col, row) of a level covers level pixels [col·tw, col·tw + vw) × [row·th, row·th + vh);
  the stride tw × th = (vw / tileStride) × (vh / tileStride) is r.json's ``tile_width``/``tile_height``
  (CREATE Lab: tileStride 4, so neighbouring videos overlap by 3/4). Every tileStride-th video in
  each direction tiles the level without overlap — what tiled viewers (theirs and ours) draw:
  ``<L>/<tileStride·j>/<tileStride·i>.mp4``.
* Counts: ``level_info[L] = {"rows", "cols"}`` = 1 + tileStride·(ceil(level size / video size) − 1),
  which is creator's 1 + ceil((size − video)/stride) rounded up so that the non-overlapping subset
  covers the whole level. Pixels beyond the level are black.

One ``video`` job encodes one (level, row): it reads that band of every frame's pyramid once and
feeds the columns' H.264 encoders (ffmpeg of imageio-ffmpeg, raw RGB on stdin), ``--encoders`` at a
time (each batch reads only its columns' tiles).
"""
from __future__ import annotations

import concurrent.futures
import math
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .atomic import atomic_dir
from .errors import InputError
from .pyramid import DeepZoom

DEFAULTS = {"video_width": 1424, "video_height": 800, "tile_stride": 4, "fps": 10.0, "crf": 24,
            "gop": 10, "preset": "medium"}


class Layout:
    """Levels and video tiles of a Time Machine of a W × H frame (see the module docstring)."""

    def __init__(self, width: int, height: int, video_width: int = DEFAULTS["video_width"],
                 video_height: int = DEFAULTS["video_height"], tile_stride: int = DEFAULTS["tile_stride"]):
        for where, value in (("frame width", width), ("frame height", height), ("--video-size", video_width),
                             ("--video-size", video_height), ("--tile-stride", tile_stride)):
            if int(value) != value or value < 1:
                raise InputError("must be a positive integer", where=where, value=value)
        if video_width % 2 or video_height % 2:
            raise InputError("H.264 yuv420p videos need an even width and height", where="--video-size",
                             value=f"{video_width}x{video_height}")
        if video_width % tile_stride or video_height % tile_stride:
            raise InputError(f"the video size must be divisible by the tile stride {tile_stride}",
                             where="--video-size", value=f"{video_width}x{video_height}")
        self.width, self.height = int(width), int(height)
        self.video_width, self.video_height = int(video_width), int(video_height)
        self.tile_stride = int(tile_stride)
        self.tile_width, self.tile_height = self.video_width // self.tile_stride, self.video_height // self.tile_stride
        s = 1
        while self.video_width * s < self.width or self.video_height * s < self.height:
            s *= 2
        self.nlevels = int(math.log2(s)) + 1
        self.level_info = []
        for level in range(self.nlevels):
            lw, lh = self.level_size(level)
            self.level_info.append({"rows": 1 + self.tile_stride * (-(-lh // self.video_height) - 1),
                                    "cols": 1 + self.tile_stride * (-(-lw // self.video_width) - 1)})

    def subsample(self, level: int) -> int:
        return 1 << (self.nlevels - 1 - level)

    def level_size(self, level: int) -> tuple[int, int]:
        s = self.subsample(level)
        return -(-self.width // s), -(-self.height // s)

    def dzi_level(self, level: int) -> int:
        """The Deep Zoom level (pipeline.pyramid) holding Time Machine level ``level``."""
        from .pyramid import max_level
        return max_level(self.width, self.height) - (self.nlevels - 1 - level)

    def videos(self):
        """Every (level, row, col)."""
        for level, info in enumerate(self.level_info):
            for row in range(info["rows"]):
                for col in range(info["cols"]):
                    yield level, row, col

    def r_json(self, frames: int, fps: float) -> dict:
        """The fields of CREATE Lab's r.json that viewers read."""
        return {"width": self.width, "height": self.height, "tile_width": self.tile_width,
                "tile_height": self.tile_height, "video_width": self.video_width,
                "video_height": self.video_height, "nlevels": self.nlevels, "level_scale": 2,
                "level_info": self.level_info, "frames": frames, "fps": fps, "leader": 0,
                "tileStride": self.tile_stride}


def dataset_id(video_width: int, video_height: int, fps: float, crf: int) -> str:
    """CREATE Lab's dataset folder name, e.g. ``crf24-10fps-1424x800``."""
    return f"crf{crf}-{round(fps)}fps-{video_width}x{video_height}"


def parse_size(text: str) -> tuple[int, int]:
    """``"1424x800"`` -> (1424, 800)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InputError("a size is WIDTHxHEIGHT", where="--video-size", value=text) from None
    return w, h


def open_frames(paths) -> list[DeepZoom]:
    """Every frame's pyramid, all checked to exist and to have one size (before any encoding)."""
    if not paths:
        raise InputError("no frames given", where="frames")
    frames = []
    for index, path in enumerate(paths):
        if not Path(path).is_file():
            raise InputError("frame pyramid missing", where=f"frame {index}: {path}")
        frames.append(DeepZoom(path))
        if (frames[-1].width, frames[-1].height) != (frames[0].width, frames[0].height):
            raise InputError(f"frame size {frames[-1].width}x{frames[-1].height} differs from frame 0's "
                             f"{frames[0].width}x{frames[0].height}", where=f"frame {index}: {path}")
    return frames


def ffmpeg_command(path, width: int, height: int, fps: float, crf: int, gop: int, preset: str,
                   threads: int) -> list[str]:
    """ffmpeg reading raw RGB frames on stdin, writing H.264 yuv420p MP4 with the moov atom first."""
    import imageio_ffmpeg
    return [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-loglevel", "error", "-y",
            "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}", "-framerate", f"{fps:g}",
            "-i", "pipe:0", "-c:v", "libx264", "-preset", preset, "-crf", str(crf),
            "-g", str(gop), "-keyint_min", str(gop), "-sc_threshold", "0", "-bf", "0",
            "-threads", str(threads), "-pix_fmt", "yuv420p", "-movflags", "+faststart",
            "-f", "mp4", str(path)]


def encode_row(frame_paths, level: int, row: int, out_dir, video_width: int = DEFAULTS["video_width"],
               video_height: int = DEFAULTS["video_height"], tile_stride: int = DEFAULTS["tile_stride"],
               fps: float = DEFAULTS["fps"], crf: int = DEFAULTS["crf"], gop: int = DEFAULTS["gop"],
               preset: str = DEFAULTS["preset"], encoders: int = 8) -> dict:
    """Encode every video of (level, row) into ``out_dir/<col>.mp4``; returns figures of the work."""
    frames = open_frames(frame_paths)
    layout = Layout(frames[0].width, frames[0].height, video_width, video_height, tile_stride)
    if not 0 <= level < layout.nlevels:
        raise InputError(f"level must be in [0, {layout.nlevels})", where="--level", value=level)
    rows = layout.level_info[level]["rows"]
    if not 0 <= row < rows:
        raise InputError(f"level {level} has rows [0, {rows})", where="--row", value=row)
    for name, value, low in (("--fps", fps, 1e-9), ("--crf", crf, 0), ("--gop", gop, 1), ("--encoders", encoders, 1)):
        if value < low:
            raise InputError(f"must be >= {low}", where=name, value=value)
    vw, vh, tw, th = layout.video_width, layout.video_height, layout.tile_width, layout.tile_height
    dzi_level = layout.dzi_level(level)
    cols = layout.level_info[level]["cols"]
    y0 = row * th
    threads = max(1, len(os.sched_getaffinity(0)) // min(encoders, cols))   # the CPUs this job may use
    with atomic_dir(out_dir, checksums=True) as tmp, tempfile.TemporaryFile() as log:
        for c0 in range(0, cols, encoders):
            batch = range(c0, min(cols, c0 + encoders))
            procs = [subprocess.Popen(ffmpeg_command(Path(tmp) / f"{c}.mp4", vw, vh, fps, crf, gop, preset,
                                                     threads), stdin=subprocess.PIPE, stderr=log)
                     for c in batch]
            x0, x1 = batch[0] * tw, batch[-1] * tw + vw
            try:
                # read frame k+1's band (PNG decoding) while the encoders take frame k
                with concurrent.futures.ThreadPoolExecutor(1) as reader:
                    ahead = reader.submit(frames[0].read_region, dzi_level, x0, x1, y0, y0 + vh)
                    for k in range(len(frames)):
                        band = ahead.result()
                        if k + 1 < len(frames):
                            ahead = reader.submit(frames[k + 1].read_region, dzi_level, x0, x1, y0, y0 + vh)
                        for proc, c in zip(procs, batch):
                            proc.stdin.write(np.ascontiguousarray(band[:, c * tw - x0:c * tw - x0 + vw]).data)
            except BrokenPipeError:
                pass                     # an encoder died: its exit status and log are reported below
            finally:
                for proc in procs:
                    try:
                        proc.stdin.close()
                    except BrokenPipeError:
                        pass
                codes = [proc.wait() for proc in procs]
            if any(codes):
                log.seek(0)
                raise RuntimeError(f"ffmpeg failed for level {level} row {row}: {log.read().decode(errors='replace')[-2000:]}")
        nbytes = sum(f.stat().st_size for f in Path(tmp).glob("*.mp4"))
    return {"videos": cols, "frames": len(frames), "bytes": nbytes, "pixels": cols * len(frames) * vw * vh}
