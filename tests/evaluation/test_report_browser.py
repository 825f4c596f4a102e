"""The demo report in headless Chromium: its videos play (H.264 MP4, VP9 WebM) and its images load.

Needs Debian's ``chromium`` and the ``playwright`` package, like tests/annotate/test_browser.py
(``executable_path``; ``playwright install`` is never run); skips with the reason without them.
Debian's chromium decodes H.264 (``canPlayType('video/mp4; codecs="avc1.42E01E"')`` is
"probably" and a frame decodes); where a Chromium cannot, the H.264 check says so and the
WebM source, which every Chromium decodes, is checked instead.
"""

from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--autoplay-policy=no-user-gesture-required"]
H264 = 'video/mp4; codecs="avc1.42E01E"'


@pytest.fixture
def page(launch_chromium):
    with launch_chromium(ARGS) as ctx:
        pg = ctx.new_page()
        errors = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        yield pg
    assert not errors


DECODED = """async (src) => {
  const v = document.createElement("video");
  v.muted = true; v.preload = "auto"; v.src = src;
  document.body.appendChild(v);
  await new Promise((ok) => {
    if (v.readyState >= 2) return ok();
    v.addEventListener("loadeddata", ok, { once: true });
    v.addEventListener("error", ok, { once: true });
    setTimeout(ok, 15000);
  });
  const out = { readyState: v.readyState, width: v.videoWidth, error: v.error && v.error.code };
  v.remove();
  return out;
}"""


def check_report(page, html: Path) -> dict:
    """Open ``html``; every image loaded, every video decodes a frame from its MP4 (H.264)
    and from its WebM (VP9) source; returns what the browser said."""
    page.goto(html.as_uri())
    page.wait_for_load_state("load")
    title = page.title()
    assert title and title != "report"
    images = page.evaluate("[...document.images].map(i => [i.alt, i.complete, i.naturalWidth])")
    assert images and all(ok and w > 0 for _, ok, w in images), images
    can = page.evaluate(f"document.createElement('video').canPlayType({H264!r})")
    videos = page.evaluate("[...document.querySelectorAll('video')].map(v => "
                           "[...v.querySelectorAll('source')].map(s => [s.src, s.type]))")
    assert videos, "no <video> in the report"
    played = []
    for sources in videos:
        kinds = {t: src for src, t in sources}
        assert set(kinds) == {"video/mp4", "video/webm"}, sources
        webm = page.evaluate(DECODED, kinds["video/webm"])
        assert webm["readyState"] >= 2 and webm["width"] > 0, webm
        if can:  # H.264 decodable here (Debian's chromium: "probably")
            mp4 = page.evaluate(DECODED, kinds["video/mp4"])
            assert mp4["readyState"] >= 2 and mp4["width"] > 0, mp4
        played.append(sources)
    # the <video> elements themselves pick a source and show a frame
    page.wait_for_function("[...document.querySelectorAll('video')].every(v => v.readyState >= 2 "
                           "&& v.videoWidth > 0)", timeout=30000)
    return {"title": title, "h264": can, "videos": played, "images": images}


def test_small_report_plays(page, tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg (a dependency) is not installed")
    import cv2

    from posenet_hybrid.evaluation.media import video_html, write_html_report, write_overlay_video

    frames = np.zeros((20, 40, 60, 3), np.uint8)
    for t in range(20):
        frames[t, 10:30, 2 * t:2 * t + 12] = (60, 200, 60)
    write_overlay_video(tmp_path / "v.mp4", frames, fps=10, title="indoor - lht",
                        tile_labels=["cam00"])
    cv2.imwrite(str(tmp_path / "fig.png"), np.full((20, 30, 3), 200, np.uint8))
    (tmp_path / "report.md").write_text("# A small report\n\n![a figure](fig.png)\n\n"
                                        + video_html(tmp_path / "v.mp4", "overlay") + "\n")
    seen = check_report(page, write_html_report(tmp_path / "report.md"))
    assert seen["title"] == "A small report"
    assert seen["h264"] == "probably"  # Debian's chromium plays H.264


def test_demo_report_plays(page, tmp_path):
    """The quick demo's report.html: real title, both overlay videos play, every image loads."""
    from posenet_hybrid.cli import main

    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    seen = check_report(page, out / "report.html")
    assert seen["title"].startswith("posenet_hybrid demo")
    assert len(seen["videos"]) == 2
    names = {Path(src).name for v in seen["videos"] for src, _ in v}
    assert names == {"tracked_indoor_lht.mp4", "tracked_indoor_lht.webm",
                     "tracked_outdoor_ikst.mp4", "tracked_outdoor_ikst.webm"}
