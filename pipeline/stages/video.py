"""``pipeline video FRAME.dzi... --level L --row R --out TM/DATASET/L/R``: the video stage, one
row of a Time Machine level's tile videos (``pipeline.video.encode_row``, ffmpeg/x264)."""
from __future__ import annotations

from ..video import DEFAULTS, encode_row, parse_size


def add_shared_arguments(parser) -> None:
    """The encoding options ``video`` and ``timemachine`` must agree on."""
    parser.add_argument("--video-size", default=f"{DEFAULTS['video_width']}x{DEFAULTS['video_height']}",
                        help="video tile size WxH (even; divisible by --tile-stride)")
    parser.add_argument("--tile-stride", type=int, default=DEFAULTS["tile_stride"],
                        help="video size / stride between neighbouring videos (CREATE Lab: 4)")
    parser.add_argument("--fps", type=float, default=DEFAULTS["fps"])
    parser.add_argument("--crf", type=int, default=DEFAULTS["crf"], help="x264 constant rate factor")


def add_arguments(parser) -> None:
    parser.fromfile_prefix_chars = "@"
    parser.add_argument("frames", nargs="+", help="every frame's pyramid {snap}.dzi in time order (or @list.txt)")
    parser.add_argument("--level", type=int, required=True)
    parser.add_argument("--row", type=int, required=True)
    parser.add_argument("--out", required=True, help="the row folder TM/DATASET/<level>/<row>")
    add_shared_arguments(parser)
    parser.add_argument("--gop", type=int, default=DEFAULTS["gop"], help="frames between keyframes")
    parser.add_argument("--preset", default=DEFAULTS["preset"], help="x264 preset")
    parser.add_argument("--encoders", type=int, default=8, help="ffmpeg processes at a time")


def run(args) -> int:
    vw, vh = parse_size(args.video_size)
    info = encode_row(args.frames, args.level, args.row, args.out, vw, vh, args.tile_stride, args.fps,
                      args.crf, args.gop, args.preset, args.encoders)
    print(f"{args.out}: {info['videos']} videos x {info['frames']} frames, {info['bytes']} bytes")
    return 0

