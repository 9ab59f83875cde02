"""Assembling a Time Machine: tm.json / r.json fields, capture-time labels, completeness checks,
the viewer and the still; and the synthetic moving frames the video and browser tests share."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline import cli
from pipeline.errors import InputError
from pipeline.pyramid import DeepZoomWriter
from pipeline.snapshot.cosmology import Cosmology
from pipeline.timemachine import assemble
from pipeline.video import Layout, encode_row


def synthetic_frame(t: int, width: int, height: int) -> np.ndarray:
    """Frame t of a smooth moving scene (uint8 RGB, never black): a blob drifting right, diagonal stripes
    (period width/8) moving right by 1/3 rad per frame, a vertical gradient. Neighbouring frames differ
    everywhere, so a tile shown at the wrong time stands out."""
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy, sigma = width * (0.2 + 0.025 * t), height * (0.35 + 0.01 * t), 0.12 * width
    blob = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma ** 2))
    stripes = 0.5 + 0.5 * np.sin(2 * np.pi * (x + y) / (width / 8) - t / 3)
    img = np.stack([40 + 170 * blob + 30 * stripes,
                    30 + 100 * y / height + 60 * stripes,
                    60 + 120 * (1 - blob) * (0.3 + 0.7 * stripes)], axis=-1)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def write_frames(folder, n: int, width: int, height: int) -> list:
    """n synthetic frames as Deep Zoom pyramids, written in stripes as the stage does."""
    paths = []
    for t in range(n):
        img = synthetic_frame(t, width, height)
        path = folder / f"snap_{t:03d}.dzi"
        with DeepZoomWriter(path, width, height) as dz:
            for j in range(0, height, 100):
                dz.write_rows(img[j:j + 100])
        paths.append(path)
    return paths


LCDM = Cosmology(Omega_m=0.3, Omega_Lambda=0.7, h=0.7)


def write_metas(folder, n: int, box_kpc: float = 25000.0, ratio: float = 0.75) -> list:
    """remap-like meta.json files: redshift 9 -> 0, a box of box_kpc (kpc/h) across."""
    paths = []
    for t in range(n):
        a = 0.1 + 0.9 * t / max(1, n - 1)
        path = folder / f"snap_{t:03d}.meta.json"
        path.write_text(json.dumps({"redshift": 1 / a - 1, "a": a, "time_gyr": LCDM.age_gyr(a),
                                    "extent": [0, box_kpc, 0, box_kpc * ratio],
                                    "header": {"Omega0": 0.3, "OmegaLambda": 0.7, "HubbleParam": 0.7,
                                               "BoxSize": box_kpc}}))
        paths.append(path)
    return paths


def build_timemachine(folder, n=24, width=512, height=384, video=(128, 96), stride=4, crf=20):
    """Frames -> pyramids -> every (level, row) video job -> assemble. Returns (tm folder, result)."""
    frames = write_frames(folder / "frames", n, width, height)
    metas = write_metas(folder / "frames", n)
    lay = Layout(width, height, *video, stride)
    out = folder / "tm"
    for level in range(lay.nlevels):
        for row in range(lay.level_info[level]["rows"]):
            encode_row(frames, level, row, out / "ds" / str(level) / str(row), *video, stride, fps=10, crf=crf)
    return out, assemble(frames, metas, out, "ds", *video, stride, fps=10, crf=crf)


@pytest.fixture(scope="module")
def small_tm(tmp_path_factory):
    return build_timemachine(tmp_path_factory.mktemp("tm"), n=6, width=200, height=150, video=(64, 48), stride=2)


def test_tm_and_r_json_carry_what_viewers_read(small_tm):
    out, result = small_tm
    tm = json.loads((out / "tm.json").read_text())
    r = json.loads((out / "ds" / "r.json").read_text())
    assert tm == result["tm"] and r == result["r"]
    assert tm["datasets"] == [{"id": "ds", "name": "48p"}]
    assert r["width"] == 200 and r["height"] == 150 and r["frames"] == 6 and r["fps"] == 10
    assert (r["video_width"], r["video_height"], r["tile_width"], r["tile_height"], r["tileStride"]) == (64, 48, 32, 24, 2)
    assert r["nlevels"] == 3 and r["level_scale"] == 2 and r["leader"] == 0
    assert r["level_info"] == [{"rows": 1, "cols": 1}, {"rows": 3, "cols": 3}, {"rows": 7, "cols": 7}]
    # redshift labels from meta.json, z from 9 down to 0, and the comoving width in Mpc/h
    assert tm["capture-times"][0] == "z = 9.00" and tm["capture-times"][-1] == "z = 0.00"
    assert tm["redshifts"] == sorted(tm["redshifts"], reverse=True)
    assert tm["physical_width"] == pytest.approx(25.0) and tm["physical_height"] == pytest.approx(18.75)
    assert (out / "tm.js").read_text().startswith("org.cmucreatelab.loadTimeMachine(")
    assert (out / "ds" / "r.js").read_text().startswith("org.cmucreatelab.loadVideoset(")
    for name in ("index.html", "still.html", "viewer/timemachine.js", "viewer/still.js", "viewer/style.css",
                 "viewer/vendor/openseadragon/openseadragon.min.js", "viewer/vendor/openseadragon/LICENSE.txt",
                 "still.dzi", "still_files/8/0_0.png"):
        assert (out / name).is_file(), name


def test_time_labels_and_missing_pieces(small_tm, tmp_path):
    out, _ = small_tm
    frames = sorted((out.parent / "frames").glob("*.dzi"))
    metas = sorted((out.parent / "frames").glob("*.meta.json"))
    result = assemble(frames, metas, out, "ds", 64, 48, 2, fps=10, label="time")
    labels = result["tm"]["capture-times"]
    assert labels[-1] == f"t = {LCDM.age_gyr(1.0):.3f} Gyr" and labels[-1].startswith("t = 13.4")
    assert labels[0].startswith("t = 0.") and labels[0].endswith(" Gyr")       # a = 0.1: ~0.5 Gyr
    with pytest.raises(InputError, match="5 meta files for 6 frames"):
        assemble(frames, metas[:5], out, "ds", 64, 48, 2)
    # a layout the videos were not made for: the first missing video is named
    with pytest.raises(InputError, match=r"ds/1/0/3\.mp4: video missing"):
        assemble(frames, metas, out, "ds", 64, 48, 4)
    with pytest.raises(InputError, match="datasetX/0/0/0.mp4: video missing"):
        assemble(frames, metas, out, "datasetX", 64, 48, 2)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"redshift": 1.0}))
    with pytest.raises(InputError, match=r"--meta 0: .*bad.json: extent: extent"):
        assemble(frames[:1], [bad], tmp_path / "x", "ds", 64, 48, 2)


def test_cli_stages_end_to_end(tmp_path, capsys):
    from pipeline.formats.image import write_image
    n, width, height = 3, 90, 70
    dzis, metas = [], write_metas(tmp_path, n)
    for t in range(n):
        write_image(tmp_path / f"snap_{t:03d}.png", synthetic_frame(t, width, height))
        dzis.append(str(tmp_path / f"snap_{t:03d}.dzi"))
        assert cli.main(["pyramid", str(tmp_path / f"snap_{t:03d}.png"), "--out", dzis[-1]]) == 0
    opts = ["--video-size", "64x48", "--tile-stride", "4", "--fps", "5", "--crf", "26"]
    lay = Layout(width, height, 64, 48, 4)
    dataset = "crf26-5fps-64x48"
    for level in range(lay.nlevels):
        for row in range(lay.level_info[level]["rows"]):
            assert cli.main(["video", *dzis, "--level", str(level), "--row", str(row), "--out",
                             str(tmp_path / "tm" / dataset / str(level) / str(row)), *opts]) == 0
    assert cli.main(["timemachine", *dzis, "--meta", *map(str, metas), "--out", str(tmp_path / "tm"), *opts,
                     "--title", "test run"]) == 0
    tm = json.loads((tmp_path / "tm" / "tm.json").read_text())
    assert tm["datasets"][0]["id"] == dataset and tm["name"] == "test run"
    r = json.loads((tmp_path / "tm" / dataset / "r.json").read_text())
    assert r["fps"] == 5 and r["nlevels"] == 2 and r["frames"] == 3
    assert math.isclose(tm["physical_width"], 25.0)
    assert "3 frames, 2 levels" in capsys.readouterr().out
