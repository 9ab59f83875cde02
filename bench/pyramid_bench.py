"""Pyramid and Time Machine figures: megapixels/s building Deep Zoom pyramids (ours from stripes,
and libvips dzsave on the same image in the same run where pyvips is installed), megapixels/s
encoding per-tile H.264 videos, bytes per frame per video tile.

    .venv/bin/python bench/pyramid_bench.py [--width 8192 --height 4096] [--frames 12]

Prints the figures and writes bench/results/pyramid.json. The content is a log-normal random field
shown through a colour map — cosmic-web-like texture, so PNG and H.264 sizes mean something.
Timings on a shared machine are noisy: compare the ratios measured within one run.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.formats.image import write_image  # noqa: E402
from pipeline.pyramid import DeepZoomWriter, build  # noqa: E402
from pipeline.video import Layout, encode_row  # noqa: E402


def cosmic_field(width: int, height: int, seed: int = 1) -> np.ndarray:
    """A (height, width, 3) uint8 image of a log-normal field with a P(k) ∝ k^-3.5 spectrum (smooth on the pixel scale, as SPH renders are)."""
    import matplotlib
    rng = np.random.default_rng(seed)
    ky = np.fft.fftfreq(height)[:, None]
    kx = np.fft.rfftfreq(width)[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = 1.0
    noise = rng.standard_normal((height, width // 2 + 1)) + 1j * rng.standard_normal((height, width // 2 + 1))
    field = np.fft.irfft2(noise * k ** -1.75, s=(height, width)).astype(np.float32)
    field = (field - field.mean()) / field.std()
    density = np.log10(np.exp(1.5 * field))
    lo, hi = np.percentile(density[::7, ::7], [1, 99.7])
    rgba = matplotlib.colormaps["inferno"](np.clip((density - lo) / (hi - lo), 0, 1), bytes=True)
    return np.ascontiguousarray(rgba[..., :3])


def time_it(fn):
    """(wall seconds, CPU seconds of this process's threads and finished children, result)."""
    import resource
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    c0, t0 = time.process_time() + children.ru_utime + children.ru_stime, time.perf_counter()
    out = fn()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter() - t0, time.process_time() + children.ru_utime + children.ru_stime - c0, out


def dir_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def bench_pyramid(img: np.ndarray, work: Path, stripe: int, repeats: int) -> dict:
    """Each method ``repeats`` times, interleaved (the load of a shared machine hits all alike);
    the best wall time and CPU time of each."""
    h, w = img.shape[:2]
    mp = w * h / 1e6
    res = {"width": w, "height": h, "megapixels": mp, "stripe": stripe, "repeats": repeats}
    png = work / "frame.png"
    write_image(png, img)

    def ours(name, threads):
        with DeepZoomWriter(work / f"{name}.dzi", w, h, threads=threads) as dz:
            for j in range(0, h, stripe):
                dz.write_rows(img[j:j + stripe])
    methods = {"ours_1_thread": lambda: ours("ours_1_thread", 1),
               f"ours_{os.cpu_count()}_threads": lambda: ours(f"ours_{os.cpu_count()}_threads", None),
               "ours_from_png_file": lambda: build(png, work / "ours_from_png_file.dzi", stripe=stripe)}
    try:
        import pyvips
        res["libvips_version"] = f"{pyvips.version(0)}.{pyvips.version(1)}.{pyvips.version(2)}"
        vimg = pyvips.Image.new_from_memory(img.tobytes(), w, h, 3, "uchar")
        methods["libvips_dzsave"] = lambda: vimg.dzsave(str(work / "libvips_dzsave"), tile_size=254, overlap=1,
                                                        suffix=".png", depth="onepixel")
        methods["libvips_dzsave_from_png_file"] = lambda: pyvips.Image.new_from_file(
            str(png), access="sequential").dzsave(str(work / "libvips_dzsave_from_png_file"), tile_size=254,
                                                  overlap=1, suffix=".png", depth="onepixel")
    except (ImportError, OSError) as err:
        res["libvips"] = f"not available: {err}"
    runs = {name: [] for name in methods}
    for _ in range(repeats):
        for name, fn in methods.items():
            shutil.rmtree(work / f"{name}_files", ignore_errors=True)
            wall, cpu, _ = time_it(fn)
            runs[name].append((wall, cpu))
    for name, times in runs.items():
        wall, cpu = min(t[0] for t in times), min(t[1] for t in times)
        res[name] = {"seconds": wall, "mpix_per_s": mp / wall, "cpu_seconds": cpu, "mpix_per_cpu_s": mp / cpu,
                     "all_walls": [round(t[0], 3) for t in times], "bytes": dir_bytes(work / f"{name}_files")}
    if "libvips_dzsave" in res:
        ours_tiles = sorted(q.relative_to(work / "ours_1_thread_files") for q in (work / "ours_1_thread_files").rglob("*.png"))
        vips_tiles = sorted(q.relative_to(work / "libvips_dzsave_files") for q in (work / "libvips_dzsave_files").rglob("*.png"))
        res["same_tile_names_as_libvips"] = ours_tiles == vips_tiles
    return res


def pyramid_of(img: np.ndarray, path: Path) -> None:
    with DeepZoomWriter(path, img.shape[1], img.shape[0]) as dz:
        dz.write_rows(img)


def bench_video(frames: int, width: int, height: int, work: Path, video=(1424, 800), stride=4) -> dict:
    base = cosmic_field(width + 4 * frames, height, seed=2)
    paths, t_pyr = [], 0.0
    for t in range(frames):                        # the web drifts 4 px per frame
        img = np.ascontiguousarray(base[:, 4 * t:4 * t + width])
        path = work / "frames" / f"snap_{t:03d}.dzi"
        seconds, _, _ = time_it(lambda: pyramid_of(img, path))
        paths.append(path)
        t_pyr += seconds
    lay = Layout(width, height, *video, stride)
    infos = []

    def encode_all():
        for level in range(lay.nlevels):
            for row in range(lay.level_info[level]["rows"]):
                infos.append(encode_row(paths, level, row, work / "tm" / str(level) / str(row), *video, stride))
    seconds, cpu, _ = time_it(encode_all)
    total_bytes, encoded_px = sum(i["bytes"] for i in infos), sum(i["pixels"] for i in infos)
    videos = sum(i["videos"] for i in infos)
    return {"frames": frames, "pyramid_mpix_per_s": frames * width * height / 1e6 / t_pyr, "frame_size": [width, height], "video_size": list(video), "tileStride": stride,
            "nlevels": lay.nlevels, "videos": videos, "seconds": seconds,
            "encoded_mpix_per_s": encoded_px / 1e6 / seconds, "cpu_seconds": cpu,
            "encoded_mpix_per_cpu_s": encoded_px / 1e6 / cpu,
            "frame_mpix_per_s": frames * width * height / 1e6 / seconds,
            "bytes_per_frame_per_video": total_bytes / (videos * frames),
            "bits_per_encoded_pixel": 8 * total_bytes / encoded_px}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=8192)
    ap.add_argument("--height", type=int, default=4096)
    ap.add_argument("--stripe", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=3, help="runs of each pyramid method (best kept)")
    ap.add_argument("--video-frame", default="2848x1600", help="frame size of the video benchmark")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "pyramid.json"))
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="pyramid-bench-"))
    try:
        img = cosmic_field(args.width, args.height)
        pyramid = bench_pyramid(img, work, args.stripe, args.repeats)
        vw, vh = (int(v) for v in args.video_frame.split("x"))
        video = bench_video(args.frames, vw, vh, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                          "note": "shared by other jobs while measured: compare ratios within this run"},
              "pyramid": pyramid, "video": video}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    p = pyramid
    print(f"pyramid {p['width']}x{p['height']} ({p['megapixels']:.1f} MP), stripes of {p['stripe']} rows:")
    for key in [k for k in p if k.startswith(("ours", "libvips_dz"))]:
        q = p[key]
        print(f"  {key:30s} {q['mpix_per_s']:6.1f} MP/s wall ({q['seconds']:.2f} s), "
              f"{q['mpix_per_cpu_s']:6.1f} MP per CPU-s, {q['bytes'] / 1e6:6.1f} MB of tiles")
    if "libvips_dzsave" in p:
        ours, vips = p[f"ours_{os.cpu_count()}_threads"], p["libvips_dzsave"]
        print(f"  ours / libvips dzsave (array in memory): wall {ours['mpix_per_s'] / vips['mpix_per_s']:.2f}, "
              f"CPU {ours['mpix_per_cpu_s'] / vips['mpix_per_cpu_s']:.2f}, bytes {ours['bytes'] / vips['bytes']:.2f}; "
              f"same tile names: {p['same_tile_names_as_libvips']}")
    v = video
    print(f"video: {v['frames']} frames of {v['frame_size'][0]}x{v['frame_size'][1]}, {v['videos']} videos of "
          f"{v['video_size'][0]}x{v['video_size'][1]} (tileStride {v['tileStride']}, {v['nlevels']} levels)")
    print(f"  encoding {v['encoded_mpix_per_s']:.1f} MP/s of video pixels ({v['encoded_mpix_per_cpu_s']:.1f} per CPU-s), "
          f"{v['frame_mpix_per_s']:.1f} MP/s of frame pixels; pyramids {v['pyramid_mpix_per_s']:.1f} MP/s")
    print(f"  {v['bytes_per_frame_per_video']:.0f} bytes per frame per video ({v['bits_per_encoded_pixel']:.3f} bit/px)")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
