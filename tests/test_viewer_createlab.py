"""Our Time Machine in CREATE Lab's own viewer (github.com/CMU-CREATE-Lab/timemachine-viewer), the
viewer served from one loopback origin and the Time Machine from another, in headless Chromium.

CREATE Lab's viewer ships in no package registry, so the test needs a checkout of it: a work tree
or a bare clone named by ``GAEPSI_CREATELAB_VIEWER``, else the one this project's tool library
fetches beside the checkout (``../.mirror/CMU-CREATE-Lab+timemachine-viewer/repo``). Its code is
never copied into this repository; the test copies the checkout into a temporary folder and adds
one page that embeds the viewer the way CREATE Lab's examples/*.html do."""
from __future__ import annotations

import io
import os
import shutil
import subprocess
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.pyramid import DeepZoom
from pipeline.serve import serve_in_thread
from test_viewer import NFRAMES, H, W, browser, psnr, site  # noqa: F401  (browser, site: fixtures)

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parent.parent
MIRROR = ROOT.parent / ".mirror" / "CMU-CREATE-Lab+timemachine-viewer" / "repo"
VIEW_W, VIEW_H = 800, 600            # the page; the 512 x 384 panorama fills it at scale 1.5625

# The scripts and styles of CREATE Lab's examples/modis.html, less the thumbnail and change
# detection tools (a git submodule: libs/change-detect) and Google Maps.
SCRIPTS = ["js/jquery/jquery.min.js", "js/jquery/jquery-ui.custom.min.js",
           "js/jquery/plugins/mouse/jquery.mousewheel.min.js", "js/org/gigapan/util.js",
           "js/org/gigapan/timelapse/videoset.js", "js/org/gigapan/timelapse/parabolicMotion.js",
           "js/org/gigapan/timelapse/timelapse.js", "js/Math.uuid.js", "js/org/gigapan/timelapse/snaplapse.js",
           "js/org/gigapan/timelapse/snaplapseViewer.js", "js/org/gigapan/timelapse/mercator.js",
           "js/org/gigapan/timelapse/scaleBar.js", "js/org/gigapan/timelapse/contextMap.js",
           "js/org/gigapan/timelapse/customUI.js", "js/org/gigapan/timelapse/defaultUI.js",
           "js/org/gigapan/timelapse/urlEncoder.js", "js/org/gigapan/postmessage.js",
           "js/org/gigapan/timelapse/crossdomain_api.js", "js/glutils/Glb.js",
           "js/org/gigapan/timelapse/TileIdx.js", "js/org/gigapan/timelapse/TileView.js",
           "js/org/gigapan/timelapse/WebglVideoTile.js", "js/org/gigapan/timelapse/WebglTimeMachineLayer.js",
           "template_includes.js"]
STYLES = ["css/snaplapse.css", "css/jquery-ui/smoothness/jquery-ui.custom.css", "css/defaultUI.css",
          "css/customUI.css"]
PAGE = """<!DOCTYPE html><html><head><meta charset="utf-8">{styles}{scripts}
<style>#timeMachine {{ position: absolute; width: 100%; height: 100%; }}</style>
<script>
  jQuery.support.cors = true;
  window.tmReady = false;
  $(function() {{
    window.timelapse = new org.gigapan.timelapse.Timelapse("timeMachine", {{
      url: new URLSearchParams(location.search).get("tm"),
      mediaType: ".mp4", playOnLoad: false, useThumbnailServer: false, showShareBtn: false,
      onTimeMachinePlayerReady: function() {{ window.tmReady = true; }}
    }});
  }});
</script></head><body><div id="timeMachine"></div></body></html>"""


def viewer_checkout() -> Path | None:
    given = os.environ.get("GAEPSI_CREATELAB_VIEWER")
    for cand in ([Path(given)] if given else []) + [MIRROR]:
        if (cand / "js" / "org" / "gigapan" / "timelapse" / "timelapse.js").is_file() or (cand / "HEAD").is_file():
            return cand
    return None


@pytest.fixture(scope="module")
def createlab(tmp_path_factory):
    """CREATE Lab's viewer with our embedding page, served on its own loopback origin."""
    src = viewer_checkout()
    if src is None:
        pytest.skip("CREATE Lab's timemachine-viewer is in no package registry: set GAEPSI_CREATELAB_VIEWER "
                    "to a checkout of github.com/CMU-CREATE-Lab/timemachine-viewer")
    dest = tmp_path_factory.mktemp("createlab") / "viewer"
    if (src / "HEAD").is_file() and not (src / "js").is_dir():          # a bare clone
        tar = subprocess.run(["git", f"--git-dir={src}", "archive", "HEAD"], check=True, capture_output=True).stdout
        with tarfile.open(fileobj=io.BytesIO(tar)) as t:
            t.extractall(dest, filter="data")
    else:
        shutil.copytree(src, dest, ignore=shutil.ignore_patterns(".git"))
    (dest / "gaepsi.html").write_text(PAGE.format(
        styles="".join(f'<link href="{s}" rel="stylesheet">' for s in STYLES),
        scripts="".join(f'<script src="{s}"></script>' for s in SCRIPTS)))
    server = serve_in_thread(dest)
    yield f"http://127.0.0.1:{server.server_port}"
    server.shutdown()
    server.server_close()


def shown(page) -> np.ndarray:
    """The viewer's WebGL view as (VIEW_H, VIEW_W, 3) uint8, from a screenshot of the page."""
    from PIL import Image          # matplotlib's dependency
    png = page.screenshot(clip={"x": 0, "y": 0, "width": VIEW_W, "height": VIEW_H})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def test_our_time_machine_plays_in_createlab_viewer_from_another_origin(createlab, browser, site):  # noqa: F811
    """CREATE Lab's viewer on one origin loads tm.json, r.json and the tile videos from ours over
    CORS, knows the frames and the panorama's size, plays, and a paused frame shows our frame's
    pixels; from a server without CORS headers it cannot even read tm.json."""
    page = browser.new_page(viewport={"width": VIEW_W, "height": VIEW_H})
    errors, answers = [], []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("response", answers.append)
    page.goto(f"{createlab}/gaepsi.html?tm={site['url']}/")
    page.wait_for_function("window.tmReady", timeout=30000)
    assert not errors, errors[:3]
    assert page.evaluate("timelapse.getNumFrames()") == NFRAMES
    assert page.evaluate("[timelapse.getPanoWidth(), timelapse.getPanoHeight()]") == [W, H]

    page.evaluate("timelapse.play()")
    page.wait_for_function("timelapse.getCurrentTime() > 0.3", timeout=15000)
    page.evaluate("timelapse.pause()")
    cross = [(r.url, r.request.all_headers().get("origin"), r.all_headers().get("access-control-allow-origin"),
              r.status) for r in answers if r.url.startswith(site["url"])]
    names = {u.rsplit("/", 1)[1] for u, *_ in cross}
    assert {"tm.json", "r.json"} <= names and any(n.endswith(".mp4") for n in names), names
    bad = [c for c in cross if c[1] != createlab or c[2] != "*" or c[3] not in (200, 206)]
    assert not bad, bad[:5]

    # A paused frame: every visible tile seeks to it; then the view is our frame, scaled.
    frame = NFRAMES // 2
    page.evaluate(f"timelapse.seekToFrame({frame})")
    page.wait_for_function(f"timelapse.getCurrentFrameNumber() === {frame}", timeout=10000)
    pyr = DeepZoom(site["dir"].parent / "frames" / f"snap_{frame:03d}.dzi")
    ours = pyr.read_region(pyr.max_level, 0, W, 0, H)
    iy = np.minimum((np.arange(VIEW_H) + 0.5) * H / VIEW_H, H - 1).astype(int)
    ix = np.minimum((np.arange(VIEW_W) + 0.5) * W / VIEW_W, W - 1).astype(int)
    expect = ours[iy][:, ix]
    inner = (slice(120, 480), slice(80, 720))          # clear of the zoom buttons and the time slider
    best, deadline = 0.0, time.time() + 15
    while time.time() < deadline:
        best = max(best, psnr(shown(page)[inner], expect[inner]))
        if best > 30:
            break
        time.sleep(0.5)
    assert best > 30, best
    # ... and a frame six steps earlier does not look like it (the frames move)
    other = DeepZoom(site["dir"].parent / "frames" / f"snap_{frame - 6:03d}.dzi")
    far = other.read_region(other.max_level, 0, W, 0, H)[iy][:, ix]
    assert psnr(shown(page)[inner], far[inner]) < 25
    page.close()

    no_cors = serve_in_thread(site["dir"], cors=False)
    try:
        page = browser.new_page(viewport={"width": VIEW_W, "height": VIEW_H})
        failed = []
        page.on("requestfailed", lambda r: failed.append(r.url))
        page.goto(f"{createlab}/gaepsi.html?tm=http://127.0.0.1:{no_cors.server_port}/")
        page.wait_for_timeout(3000)
        assert page.evaluate("window.tmReady") is False
        assert any(u.startswith(f"http://127.0.0.1:{no_cors.server_port}/tm.json") for u in failed), failed
        page.close()
    finally:
        no_cors.shutdown()
        no_cors.server_close()
