"""Reports people look at: an overlay video of a tracked body on the silhouettes, and HTML reports.

* :func:`overlay_frames` / :func:`write_overlay_video`: per frame, the observed
  silhouettes of up to four cameras tiled side by side (grey), the tracked body's
  silhouette rendered with the tracker's cameras on top (green where it agrees with
  the observation, red where the model covers background), written as an MP4 with
  OpenCV (``mp4v``).
* :func:`markdown_to_html`: ``report.md`` → a standalone ``report.html`` with every
  referenced PNG embedded (base64), so the file can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import torch

from ..errors import ShapeError

GREY, AGREE, MODEL_ONLY = (90, 90, 90), (60, 200, 60), (40, 40, 220)   # BGR


def overlay_frames(silhouettes: torch.Tensor, model: torch.Tensor, max_cameras: int = 4) -> np.ndarray:
    """Tiled overlay images ``(T, H, W·C', 3)`` uint8 BGR of observed vs model silhouettes.

    Args:
        silhouettes: ``(T, C, H, W)`` observed masks (bool).
        model: ``(T, C, H, W)`` masks of the tracked body rendered in the same cameras.
        max_cameras: cameras shown (the first ``C' = min(C, max_cameras)``).
    """
    if silhouettes.shape != model.shape or silhouettes.dim() != 4:
        raise ShapeError(f"silhouettes and model must both be (T, C, H, W), got {tuple(silhouettes.shape)} "
                         f"and {tuple(model.shape)}")
    C = min(silhouettes.shape[1], max_cameras)
    obs = silhouettes[:, :C].bool().numpy()
    mod = model[:, :C].bool().numpy()
    T, _, H, W = obs.shape
    img = np.zeros((T, C, H, W, 3), np.uint8)
    img[obs] = GREY
    img[mod & obs] = AGREE
    img[mod & ~obs] = MODEL_ONLY
    img[:, :, :, -1] = 255                       # a white line between the cameras
    return img.transpose(0, 2, 1, 3, 4).reshape(T, H, C * W, 3)


def write_overlay_video(path: str | Path, frames: np.ndarray, fps: float, scale: int = 2) -> Path:
    """Write ``frames (T, H, W, 3)`` uint8 BGR as an MP4 (``mp4v``), each pixel ``scale``×``scale``.

    Raises:
        ShapeError: bad frame array. OSError: OpenCV could not open the writer.
    """
    import cv2

    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ShapeError(f"frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    H, W = frames.shape[1] * scale, frames.shape[2] * scale
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (W, H))
    if not writer.isOpened():
        raise OSError(f"OpenCV could not open an mp4v writer for {path}")
    try:
        for f in frames:
            writer.write(cv2.resize(f, (W, H), interpolation=cv2.INTER_NEAREST))
    finally:
        writer.release()
    return path


def render_tracked(sequence, poses: torch.Tensor, skinning: bool = True) -> torch.Tensor:
    """Silhouettes ``(T, C, H, W)`` of ``poses (T, D)`` in the tracker's cameras ``sequence.cameras``."""
    from ..body.mesh import BodyMesh
    from ..data.render import render_silhouettes
    from ..data.synth import _posed_vertices

    mesh = BodyMesh(sequence.skeleton)
    verts = _posed_vertices(mesh, poses.to(mesh.vertices.dtype), skinning)
    return render_silhouettes(verts, mesh.faces, sequence.cameras)


_IMG = re.compile(r'(<img[^>]*?src=")([^"]+\.png)(")')


def markdown_to_html(markdown_text: str, base: str | Path, title: str = "report") -> str:
    """A standalone HTML page of ``markdown_text`` (tables, code), PNGs under ``base`` embedded."""
    import markdown

    body = markdown.markdown(markdown_text, extensions=["tables", "fenced_code"])
    base = Path(base)

    def embed(m: re.Match) -> str:
        p = base / m.group(2)
        if not p.is_file():
            return m.group(0)
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        return f"{m.group(1)}data:image/png;base64,{data}{m.group(3)}"

    body = _IMG.sub(embed, body)
    style = ("body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;"
             "color:#222}table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
             "padding:3px 8px;text-align:right}th{background:#f3f3f3}td:first-child,th:first-child"
             "{text-align:left}img{max-width:100%}code{background:#f3f3f3;padding:1px 3px}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title>"
            f"<style>{style}</style></head><body>{body}</body></html>")


def write_html_report(report_md: str | Path) -> Path:
    """Write ``report.html`` next to ``report_md`` (figures inline); returns its path."""
    report_md = Path(report_md)
    html = markdown_to_html(report_md.read_text(), report_md.parent, report_md.stem)
    out = report_md.with_suffix(".html")
    out.write_text(html)
    return out
