"""Overlay video and HTML report: colours per pixel class, the MP4 reads back, images are embedded."""

import base64

import cv2
import numpy as np
import pytest
import torch

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.evaluation.media import (
    AGREE,
    GREY,
    MODEL_ONLY,
    bar_height,
    markdown_to_html,
    overlay_frames,
    video_html,
    write_html_report,
    write_overlay_video,
)


def test_overlay_colours_every_pixel_class():
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(3, 2, 20, 30, generator=g) > 0.5
    mod = torch.rand(3, 2, 20, 30, generator=g) > 0.5
    img = overlay_frames(obs, mod)
    assert img.shape == (3, 20, 60, 3) and img.dtype == np.uint8
    for t in range(3):
        for c in range(2):
            tile = img[t, :, 30 * c:30 * (c + 1) - 1]     # the last column is the separator
            o, m = obs[t, c, :, :-1].numpy(), mod[t, c, :, :-1].numpy()
            assert (tile[o & m] == AGREE).all() and (tile[o & ~m] == GREY).all()
            assert (tile[~o & m] == MODEL_ONLY).all() and (tile[~o & ~m] == 0).all()
    with pytest.raises(ShapeError):
        overlay_frames(obs, mod[:, :1])
    # a grid of 2 columns: 3 cameras in 2 rows, the fourth tile black
    obs3, mod3 = obs[:, :1].repeat(1, 3, 1, 1), mod[:, :1].repeat(1, 3, 1, 1)
    grid = overlay_frames(obs3, mod3, columns=2)
    assert grid.shape == (3, 40, 60, 3)
    assert (grid[:, 20:39, 30:59] == 0).all()
    np.testing.assert_array_equal(grid[:, 20:39, :29], overlay_frames(obs3, mod3)[:, :19, :29])


def test_mp4_reads_back(tmp_path):
    frames = np.zeros((7, 24, 32, 3), np.uint8)
    frames[:, 4:12, 8:20] = AGREE
    path = write_overlay_video(tmp_path / "o.mp4", frames, fps=10, scale=2)
    cap = cv2.VideoCapture(str(path))
    n, first = 0, None
    while True:
        ok, f = cap.read()
        if not ok:
            break
        first = f if first is None else first
        n += 1
    assert n == 7 and first.shape == (48, 64, 3)
    # lossy codec: the green box is still green in the middle
    assert abs(int(first[16, 28, 1]) - AGREE[1]) < 40 and int(first[40, 60].max()) < 40
    with pytest.raises(ShapeError):
        write_overlay_video(tmp_path / "bad.mp4", frames.astype(np.float32), fps=10)


def test_html_embeds_figures_and_tables(tmp_path):
    png = tmp_path / "fig.png"
    cv2.imwrite(str(png), np.full((5, 5, 3), 128, np.uint8))
    md = tmp_path / "report.md"
    md.write_text("# Title\n\n| a | b |\n|---|---:|\n| x | 1.5 |\n\n"
                  "![fig](fig.png)\n\n![gone](missing.png)\n")
    html = write_html_report(md).read_text()
    assert "<table>" in html and "<td>x</td>" in html and "<h1>Title</h1>" in html
    b64 = base64.b64encode(png.read_bytes()).decode()
    assert f"data:image/png;base64,{b64}" in html
    assert 'src="missing.png"' in html            # left as a link when the file is absent
    assert markdown_to_html("plain", tmp_path).count("<p>plain</p>") == 1


def _codec(path):
    """The video codec ffmpeg reads in ``path`` (e.g. 'h264', 'vp9', 'mpeg4')."""
    import re
    import subprocess

    from posenet_hybrid.evaluation.media import ffmpeg_exe

    r = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    return re.search(r"Video: (\w+)", r.stderr).group(1)


def test_video_is_h264_with_a_vp9_webm_and_labels(tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg (a dependency) is not installed")
    frames = np.zeros((5, 24, 64, 3), np.uint8)
    frames[:, 4:12, 8:20] = AGREE
    path = write_overlay_video(tmp_path / "o.mp4", frames, fps=10, scale=3, title="indoor · lht",
                               tile_labels=["cam00", "cam01"])
    assert _codec(path) == "h264" and _codec(path.with_suffix(".webm")) == "vp9"
    cap = cv2.VideoCapture(str(path))
    ok, first = cap.read()
    BAR = bar_height(192)
    assert ok and first.shape == (72 + BAR, 192, 3)            # a title bar above the frames
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    bar = first[:BAR]
    assert (bar.max(-1) > 150).sum() > 50                      # text drawn into the bar
    assert abs(int(first[BAR + 30, 50, 1]) - AGREE[1]) < 40    # the picture below it
    assert bar_height(1280) > bar_height(640) >= BAR           # text grows with the width


def test_without_ffmpeg_mp4v_and_a_clear_warning(tmp_path, monkeypatch):
    from posenet_hybrid.errors import PosenetWarning
    from posenet_hybrid.evaluation import media

    monkeypatch.setattr(media, "ffmpeg_exe", lambda: None)
    frames = np.zeros((3, 8, 10, 3), np.uint8)
    (tmp_path / "o.webm").write_bytes(b"stale")
    with pytest.warns(PosenetWarning, match="imageio-ffmpeg.*mp4v.*browsers do not play"):
        path = media.write_overlay_video(tmp_path / "o.mp4", frames, fps=10)
    cap = cv2.VideoCapture(str(path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3
    assert not (tmp_path / "o.webm").exists()                 # no stale WebM beside it


def test_video_html_and_title(tmp_path):
    (tmp_path / "v.mp4").write_bytes(b"x")
    (tmp_path / "v.webm").write_bytes(b"x")
    snippet = video_html(tmp_path / "v.mp4", "indoor <lht>", tmp_path)
    assert snippet.startswith('<figure class="video"><video controls')
    assert snippet.index('src="v.mp4" type="video/mp4"') < snippet.index('src="v.webm" type="video/webm"')
    assert '<a href="v.mp4">v.mp4</a>' in snippet and "indoor &lt;lht&gt;" in snippet
    md = tmp_path / "report.md"
    md.write_text("# posenet_hybrid demo\n\ntext\n\n" + snippet + "\n")
    html = write_html_report(md).read_text()
    assert "<title>posenet_hybrid demo</title>" in html and "<video controls" in html
