"""Our viewers in a real browser: headless Debian Chromium through Playwright opens a Time Machine
built here from synthetic moving frames, and a still (OpenSeadragon on a Deep Zoom pyramid)."""
from __future__ import annotations

import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.pyramid import DeepZoom
from pipeline.serve import serve_in_thread
from test_timemachine import build_timemachine, synthetic_frame

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]
W, H, VW, VH, STRIDE, NFRAMES = 512, 384, 128, 96, 4, 24


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (tests/setup.sh installs Debian's chromium as root)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (python) is not installed")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A 3-level Time Machine (24 frames of 512 x 384, 128 x 96 videos, CREATE Lab stride 4), served."""
    out, result = build_timemachine(tmp_path_factory.mktemp("viewer"), NFRAMES, W, H, (VW, VH), STRIDE, crf=16)
    server = serve_in_thread(out)
    yield {"dir": out, "url": f"http://127.0.0.1:{server.server_port}", "tm": result["tm"], "r": result["r"]}
    server.shutdown()


def expected_tiles(state, r):
    """The videos the documented rule says a view needs (docs/timemachine.md), computed here
    independently of the viewer: the level from the scale, the grid cells overlapping the view."""
    nlevels = r["nlevels"]
    view, (vpw, vph) = state["view"], state["viewport"]
    level = min(nlevels - 1, max(0, round(math.log2(view["scale"]) + nlevels - 1)))
    s = 2 ** (nlevels - 1 - level)
    x0, x1 = max(0, view["cx"] - vpw / 2 / view["scale"]), min(r["width"], view["cx"] + vpw / 2 / view["scale"])
    y0, y1 = max(0, view["cy"] - vph / 2 / view["scale"]), min(r["height"], view["cy"] + vph / 2 / view["scale"])
    cw, ch = r["video_width"] * s, r["video_height"] * s
    return level, {f"{level}/{j * r['tileStride']}/{i * r['tileStride']}"
                   for j in range(int(y0 // ch), math.ceil(y1 / ch)) for i in range(int(x0 // cw), math.ceil(x1 / cw))}


def canvas_pixels(page, selector):
    data = page.evaluate(f"""(() => {{ const c = document.querySelector({json.dumps(selector)});
        return [c.width, c.height, Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data)]; }})()""")
    w, h, flat = data
    return np.array(flat, np.uint8).reshape(h, w, 4)[..., :3]


def psnr(a, b):
    return 10 * np.log10(255 ** 2 / max(1e-9, np.mean((a.astype(float) - b.astype(float)) ** 2)))


def seam_ratio(img, axis, k):
    """Mean |difference| of neighbours across index k|k+1 along ``axis``, over the largest such
    mean at any other position (the two neighbours of the boundary excluded)."""
    d = np.abs(np.diff(img.astype(int), axis=axis)).mean(axis=(1 - axis, 2))
    return d[k] / np.delete(d, [k - 1, k, k + 1]).max()


def wait_settled(page, timeout=15000):
    """Every visible tile of the current level has the shown frame in its buffer."""
    page.wait_for_function("""(() => { const s = timeMachine.state();
        return s.ready && s.visible.length > 0 && s.visible.every(k => s.tiles.some(t => t.key === k && t.frame === s.shown)); })()""",
                           timeout=timeout)
    return page.evaluate("timeMachine.state()")


def test_time_machine_plays_zooms_and_stays_in_sync(browser, site):
    r, tm = site["r"], site["tm"]
    page = browser.new_page(viewport={"width": 256, "height": 192})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    videos = []
    page.on("request", lambda req: videos.append(req.url.split("/ds/")[1][:-4]) if req.url.endswith(".mp4") else None)
    page.goto(site["url"] + "/")
    page.wait_for_function("window.timeMachine && (timeMachine.ready || timeMachine.error)", timeout=10000)
    state = wait_settled(page)
    assert state["error"] is None and not errors

    # the whole image at half size: level 1 of 3, exactly its four visible videos requested
    level, want = expected_tiles(state, r)
    assert (level, state["level"]) == (1, 1)
    assert set(videos) == want == set(state["visible"]) == {"1/0/0", "1/0/4", "1/4/0", "1/4/4"}
    img = canvas_pixels(page, ".tm-canvas")
    assert img.mean() > 40 and (img.max(axis=2) > 25).mean() > 0.99            # not black anywhere
    pyr = DeepZoom(site["dir"].parent / "frames" / f"snap_{state['shown']:03d}.dzi")
    half = pyr.read_region(pyr.max_level - 1, 0, 256, 0, 192)
    assert psnr(img, half) > 28

    # play: the displayed frame advances
    page.evaluate("timeMachine.play()")
    first = page.evaluate("timeMachine.state().shown")
    page.wait_for_function(f"timeMachine.state().shown >= {first + 3}", timeout=10000)

    # zoom in one level about the centre while playing: only that level's visible videos are fetched
    before = len(videos)
    page.evaluate("timeMachine.zoomBy(2, 128, 96, true)")
    state = wait_settled(page)
    level, want = expected_tiles(state, r)
    assert (level, state["level"]) == (2, 2) and state["view"]["scale"] == 1
    after = set(videos[before:])
    assert {v for v in after if v.startswith("2/")} == want == {"2/4/4", "2/4/8", "2/8/4", "2/8/8"}
    assert {v for v in after if not v.startswith("2/")} <= set(videos[:before])   # (re-reads of old tiles only)
    t0 = page.evaluate("timeMachine.state().shown")
    page.wait_for_function(f"timeMachine.state().shown !== {t0}", timeout=10000)   # still advancing

    # pause and compare the pixels with the source frame the viewer says it shows
    page.evaluate("timeMachine.pause()")
    page.wait_for_function("timeMachine.state().pending === null", timeout=10000)
    state = wait_settled(page)
    shown_tiles = [t for t in state["tiles"] if t["key"] in state["visible"]]
    frames_on_screen = {t["frame"] for t in shown_tiles}
    assert max(frames_on_screen) - min(frames_on_screen) <= 1 and len(shown_tiles) == 4
    img = canvas_pixels(page, ".tm-canvas").astype(int)
    src = synthetic_frame(state["shown"], W, H)[96:288, 128:384]
    assert psnr(img, src) > 30
    wrong = synthetic_frame((state["shown"] + 2) % NFRAMES, W, H)[96:288, 128:384]
    assert psnr(img, src) > psnr(img, wrong) + 3                                  # the right frame
    # no seams: across the tile boundaries (x = 128, y = 96 on screen) neighbouring pixels differ
    # no more than neighbouring columns/rows inside the tiles (the diagonal stripes make that
    # difference the same everywhere in the source; 25 % allows the codec's own 8-px block edges,
    # which reach the same height inside a video). Tiles one frame apart give 4x (control below).
    assert seam_ratio(img, 1, 127) <= 1.25 and seam_ratio(img, 0, 95) <= 1.25
    control = src.astype(int).copy()
    control[:, 128:] = synthetic_frame(state["shown"] + 1, W, H)[96:288, 256:384]
    assert seam_ratio(control, 1, 127) > 2
    # visible tiles agree in time in their pixels too: each quadrant matches the same source frame
    for ys, xs in ((slice(0, 96), slice(0, 128)), (slice(0, 96), slice(128, 256)),
                   (slice(96, 192), slice(0, 128)), (slice(96, 192), slice(128, 256))):
        assert psnr(img[ys, xs], src[ys, xs]) > 30

    # scrub with the time slider: the frame and its redshift label follow
    page.evaluate("""(() => { const s = document.querySelector('.tm-slider'); s.value = '5';
                              s.dispatchEvent(new Event('input')); })()""")
    page.wait_for_function("timeMachine.state().shown === 5 && timeMachine.state().pending === null", timeout=10000)
    assert page.inner_text(".tm-time") == tm["capture-times"][5] == f"z = {tm['redshifts'][5]:.2f}"
    img = canvas_pixels(page, ".tm-canvas")
    assert psnr(img, synthetic_frame(5, W, H)[96:288, 128:384]) > 30

    # the scale bar: Mpc/h, its length in pixels agrees with the physical width
    bar = page.evaluate("timeMachine.state().scaleBar")
    assert page.inner_text(".tm-scalebar-label").endswith("Mpc/h")
    assert bar["px"] == pytest.approx(bar["mpc"] * 1.0 * W / tm["physical_width"])
    assert not errors
    page.close()


def test_still_opens_in_openseadragon(browser, site):
    page = browser.new_page(viewport={"width": 400, "height": 300})
    errors, tiles = [], []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda req: tiles.append(req.url) if req.url.endswith(".png") and "_files/" in req.url else None)
    page.goto(site["url"] + "/still.html?dzi=still.dzi")
    page.wait_for_function("window.stillViewer && stillViewer.world.getItemCount() === 1 && "
                           "stillViewer.world.getItemAt(0).getFullyLoaded()", timeout=15000)
    time.sleep(0.3)
    size = page.evaluate("(() => { const s = stillViewer.world.getItemAt(0).getContentSize(); return [s.x, s.y]; })()")
    assert size == [W, H]
    assert tiles and all((site["dir"] / u.split("/", 3)[3]).is_file() for u in tiles)
    img = canvas_pixels(page, "#still .openseadragon-canvas canvas")
    inside = img[20:-20, 20:-20]
    assert inside.mean() > 40 and (inside.max(axis=2) > 25).mean() > 0.5
    assert page.inner_text(".tm-scalebar-label").endswith("Mpc/h")
    assert not errors
    page.close()


def test_time_machine_pans_and_zooms_smoothly(browser, site):
    page = browser.new_page(viewport={"width": 256, "height": 192})
    page.goto(site["url"] + "/")
    page.wait_for_function("window.timeMachine && timeMachine.ready", timeout=10000)
    start = wait_settled(page)["view"]
    # drag by (-40, -30) CSS px pans by that much / scale, at once
    page.mouse.move(128, 96)
    page.mouse.down()
    page.mouse.move(88, 66, steps=4)
    page.mouse.up()
    view = page.evaluate("timeMachine.state().view")
    assert view["cx"] == pytest.approx(start["cx"] + 40 / start["scale"])
    assert view["cy"] == pytest.approx(start["cy"] + 30 / start["scale"])
    # the wheel zooms about the cursor, animated over several frames (not a jump)
    page.mouse.move(128, 96)
    page.mouse.wheel(0, -350)                     # factor exp(0.7) ~ 2
    scales = [page.evaluate("timeMachine.state().view.scale") for _ in range(6)]
    page.wait_for_function("Math.abs(timeMachine.state().view.scale / timeMachine.target.scale - 1) < 1e-9",
                           timeout=5000)
    final = page.evaluate("timeMachine.state()")
    assert final["view"]["scale"] == pytest.approx(start["scale"] * math.exp(0.7), rel=1e-6)
    assert any(start["scale"] < s < final["view"]["scale"] for s in scales)      # passed through between
    assert final["view"]["cx"] == pytest.approx(view["cx"]) and final["level"] == 2
    state = wait_settled(page)
    assert set(state["visible"]) == expected_tiles(state, site["r"])[1]
    page.close()


def test_time_machine_from_another_origin(browser, site, tmp_path):
    """The viewer served from one loopback port opens the Time Machine served from another
    (cross-origin: tm.json, r.json and the videos over CORS), plays it and draws the right pixels
    into an untainted canvas; without CORS headers the same page cannot open it."""
    viewer_dir = tmp_path / "viewer_site"
    viewer_dir.mkdir()
    shutil.copy(site["dir"] / "index.html", viewer_dir / "index.html")
    shutil.copytree(site["dir"] / "viewer", viewer_dir / "viewer")
    viewer = serve_in_thread(viewer_dir)
    no_cors = serve_in_thread(site["dir"], cors=False)
    try:
        page = browser.new_page(viewport={"width": 256, "height": 192})
        errors, answers = [], []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("response", answers.append)
        page.goto(f"http://127.0.0.1:{viewer.server_port}/index.html?tm={site['url']}")
        page.wait_for_function("window.timeMachine && (timeMachine.ready || timeMachine.error)", timeout=10000)
        state = wait_settled(page)
        assert state["error"] is None and not errors
        cross = [(r.url, r.request.all_headers().get("origin"), r.all_headers().get("access-control-allow-origin"))
                 for r in answers if r.url.startswith(site["url"])]
        names = {u.rsplit("/", 1)[1] for u, _, _ in cross}
        assert {"tm.json", "r.json"} <= names and any(n.endswith(".mp4") for n in names)
        bad = [(u, o, a) for u, o, a in cross
               if o != f"http://127.0.0.1:{viewer.server_port}" or a != "*"]
        assert not bad, bad[:5]
        page.evaluate("timeMachine.play()")
        first = page.evaluate("timeMachine.state().shown")
        page.wait_for_function(f"timeMachine.state().shown >= {first + 3}", timeout=10000)
        page.evaluate("timeMachine.pause()")
        page.wait_for_function("timeMachine.state().pending === null", timeout=10000)
        state = wait_settled(page)
        img = canvas_pixels(page, ".tm-canvas")                    # throws if the canvas were tainted
        pyr = DeepZoom(site["dir"].parent / "frames" / f"snap_{state['shown']:03d}.dzi")
        assert psnr(img, pyr.read_region(pyr.max_level - 1, 0, 256, 0, 192)) > 28
        page.close()

        page = browser.new_page(viewport={"width": 256, "height": 192})
        page.goto(f"http://127.0.0.1:{viewer.server_port}/index.html?tm=http://127.0.0.1:{no_cors.server_port}")
        page.wait_for_function("window.timeMachine && (timeMachine.ready || timeMachine.error)", timeout=10000)
        assert page.evaluate("timeMachine.error") and page.is_visible(".tm-error")
        page.close()
    finally:
        for srv in (viewer, no_cors):
            srv.shutdown()
            srv.server_close()
