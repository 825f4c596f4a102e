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
    markdown_to_html,
    overlay_frames,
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
