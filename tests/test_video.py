"""Per-tile H.264 videos: CREATE Lab geometry, what one (level, row) job encodes, bad input."""
from __future__ import annotations

import math
import re
import subprocess

import imageio_ffmpeg
import numpy as np
import pytest

from pipeline import video
from pipeline.errors import InputError
from pipeline.pyramid import DeepZoom, DeepZoomWriter
from pipeline.video import Layout, encode_row
from test_timemachine import synthetic_frame, write_frames


def test_layout_of_the_e5_plan_follows_timemachine_creator():
    lay = Layout(36570, 20480, 1424, 800, 4)
    assert (lay.tile_width, lay.tile_height) == (356, 200)          # the stride, not the video size
    # subsample doubles until one video covers the frame: 1424·32 ≥ 36570, 800·32 ≥ 20480
    assert lay.nlevels == 6 and lay.subsample(0) == 32 and lay.subsample(5) == 1
    for level, info in enumerate(lay.level_info):
        s = lay.subsample(level)
        creator_rows = max(1, 1 + math.ceil((20480 - 800 * s) / (200 * s)))
        creator_cols = max(1, 1 + math.ceil((36570 - 1424 * s) / (356 * s)))
        assert info["rows"] >= creator_rows and info["cols"] >= creator_cols
        # the every-4th subset tiles the whole level without overlap
        lw, lh = lay.level_size(level)
        assert ((info["cols"] - 1) // 4 + 1) * 1424 >= lw and ((info["rows"] - 1) // 4 + 1) * 800 >= lh
        assert ((info["cols"] - 1) // 4) * 1424 < lw and ((info["rows"] - 1) // 4) * 800 < lh
    assert lay.level_info[0] == {"rows": 1, "cols": 1}
    assert lay.level_info[5] == {"rows": 101, "cols": 101}
    r = lay.r_json(1367, 10.0)
    assert {"width", "height", "tile_width", "tile_height", "video_width", "video_height", "nlevels",
            "level_scale", "level_info", "frames", "fps", "leader", "tileStride"} <= set(r)
    assert video.dataset_id(1424, 800, 10.0, 24) == "crf24-10fps-1424x800"


@pytest.mark.parametrize("size,stride,match", [((1423, 800), 4, "even"), ((1424, 802), 4, "divisible"),
                                               ((0, 800), 4, "positive"), ((128, 96), 0, "positive")])
def test_bad_video_sizes_are_input_errors(size, stride, match):
    with pytest.raises(InputError, match=match):
        Layout(1000, 1000, *size, stride)


def probe(path):
    """(codec line, [frame types]) of an MP4, from ffmpeg's own decoder."""
    run = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path), "-vf", "showinfo",
                          "-f", "null", "-"], capture_output=True, text=True)
    stream = next(line for line in run.stderr.splitlines() if "Video:" in line)
    return stream, re.findall(r"type:([IPB])", run.stderr)


def decode(path, width, height):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert tuple(meta["size"]) == (width, height)
    return np.stack([np.frombuffer(f, np.uint8).reshape(height, width, 3) for f in reader])


def psnr(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return 10 * np.log10(255 ** 2 / max(mse, 1e-9))


def test_one_row_job_encodes_every_column(tmp_path):
    nframes, width, height = 12, 200, 130
    frames = write_frames(tmp_path / "frames", nframes, width, height)
    lay = Layout(width, height, 64, 48, 4)
    assert lay.nlevels == 3 and lay.level_info[2] == {"rows": 9, "cols": 13}
    row = 5
    info = encode_row(frames, 2, row, tmp_path / "tm" / "ds" / "2" / str(row), 64, 48, 4, fps=10, crf=18, gop=4)
    out = tmp_path / "tm" / "ds" / "2" / str(row)
    # each video and the row's checksum manifest (pipeline verify)
    assert sorted(p.name for p in out.iterdir()) == sorted([f"{c}.mp4" for c in range(13)] + [".complete.json"])
    assert info["videos"] == 13 and info["frames"] == nframes and info["bytes"] > 0
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]      # no temporary left
    for col in (0, 6, 12):
        path = out / f"{col}.mp4"
        data = path.read_bytes()
        assert data.index(b"moov") < data.index(b"mdat")                          # +faststart
        stream, types = probe(path)
        assert "h264" in stream and "yuv420p" in stream and "64x48" in stream
        assert len(types) == nframes and [i for i, t in enumerate(types) if t == "I"] == [0, 4, 8]
        got = decode(path, 64, 48)
        x0, y0 = col * 16, row * 12                                                # the stride
        for t in (0, 7, nframes - 1):
            src = synthetic_frame(t, width, height)[y0:y0 + 48, x0:x0 + 64]
            assert psnr(got[t, :src.shape[0], :src.shape[1]], src) > 32, (col, t)
            assert got[t, src.shape[0]:].max(initial=0) < 24 and got[t, :, src.shape[1]:].max(initial=0) < 24
    # a coarser level shows the Deep Zoom level of its size
    encode_row(frames, 0, 0, tmp_path / "tm" / "ds" / "0" / "0", 64, 48, 4, fps=10, crf=18)
    got = decode(tmp_path / "tm" / "ds" / "0" / "0" / "0.mp4", 64, 48)
    pyr = DeepZoom(frames[3])
    level = pyr.read_region(pyr.max_level - 2, 0, 64, 0, 48)
    assert psnr(got[3], level) > 32


def test_bad_frames_are_refused_before_encoding(tmp_path, monkeypatch):
    frames = write_frames(tmp_path / "frames", 3, 100, 80)
    other = tmp_path / "other.dzi"
    with DeepZoomWriter(other, 100, 81) as dz:
        dz.write_rows(np.zeros((81, 100, 3), np.uint8))

    def no_encoding(*a, **k):
        raise AssertionError("ffmpeg started before the input was checked")
    monkeypatch.setattr(subprocess, "Popen", no_encoding)
    out = tmp_path / "row"
    with pytest.raises(InputError, match=r"frame 3: .*other.dzi: frame size 100x81 differs from frame 0's 100x80"):
        encode_row(frames + [other], 0, 0, out, 64, 48)
    with pytest.raises(InputError, match=r"frame 1: .*missing"):
        encode_row([frames[0], tmp_path / "gone.dzi", frames[2]], 0, 0, out, 64, 48)
    with pytest.raises(InputError, match="even"):
        encode_row(frames, 0, 0, out, 63, 48)
    with pytest.raises(InputError, match="--row"):
        encode_row(frames, 0, 7, out, 64, 48)
    with pytest.raises(InputError, match="--level"):
        encode_row(frames, 3, 0, out, 64, 48)
    assert not out.exists()


def test_cli_video_reads_a_frame_list_file(tmp_path, capsys):
    from pipeline import cli
    frames = write_frames(tmp_path / "frames", 4, 60, 40)
    (tmp_path / "list.txt").write_text("\n".join(str(f) for f in frames) + "\n")
    out = tmp_path / "tm" / "ds" / "0" / "0"
    assert cli.main(["video", f"@{tmp_path / 'list.txt'}", "--level", "0", "--row", "0", "--out", str(out),
                     "--video-size", "64x48", "--tile-stride", "2"]) == 0
    assert (out / "0.mp4").is_file() and "1 videos x 4 frames" in capsys.readouterr().out
    assert cli.main(["video", *map(str, frames), "--level", "0", "--row", "0", "--out", str(out),
                     "--video-size", "64x47"]) == 2
    assert "even" in capsys.readouterr().err
