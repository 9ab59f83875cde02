"""``pipeline timemachine FRAME.dzi... --meta META.json... --out TM``: the timemachine stage,
tm.json, r.json and the viewer around the video rows (``pipeline.timemachine.assemble``)."""
from __future__ import annotations

from ..video import parse_size
from ..timemachine import assemble
from .video import add_shared_arguments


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

