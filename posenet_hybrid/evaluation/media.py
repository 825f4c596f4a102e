"""Reports people look at: an overlay video of a tracked body on the silhouettes, and HTML reports.

* :func:`overlay_frames` / :func:`write_overlay_video`: per frame, the observed
  silhouettes of up to four cameras tiled side by side (grey), the tracked body's
  silhouette rendered with the tracker's cameras on top (green where it agrees with
  the observation, red where the model covers background), with a title bar drawn into
  the frames (what was tracked, the frame number, each tile's camera). Written as H.264
  MP4 (``libx264``, ``yuv420p``, fast start: Chrome, Firefox, Safari and Edge play it)
  plus a VP9 WebM beside it (for browsers without H.264, e.g. some Linux builds) by the
  ffmpeg binary the ``imageio-ffmpeg`` wheel ships; without it, OpenCV's ``mp4v`` with a
  warning saying that browsers cannot play that file.
* :func:`video_html`: the ``<video controls>`` element (MP4 then WebM ``<source>``) and a
  caption with links to the files, for a report.
* :func:`markdown_to_html`: ``report.md`` → a ``report.html`` with every referenced PNG
  embedded (base64) and the videos as ``<video>`` elements that load the files next to it;
  its ``<title>`` is the report's first heading.
"""

from __future__ import annotations

import base64
import html as _html
import re
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np
import torch

from ..errors import PosenetWarning, ShapeError

GREY, AGREE, MODEL_ONLY = (90, 90, 90), (60, 200, 60), (40, 40, 220)   # BGR


def overlay_frames(silhouettes: torch.Tensor, model: torch.Tensor, max_cameras: int = 4,
                   columns: int | None = None) -> np.ndarray:
    """Tiled overlay images ``(T, rows·H, columns·W, 3)`` uint8 BGR of observed vs model silhouettes.

    Args:
        silhouettes: ``(T, C, H, W)`` observed masks (bool).
        model: ``(T, C, H, W)`` masks of the tracked body rendered in the same cameras.
        max_cameras: cameras shown (the first ``C' = min(C, max_cameras)``).
        columns: tiles per row (default ``C'``: one row); rows fill left to right, top to bottom
            (unused tiles black). A white line separates the tiles.
    """
    if silhouettes.shape != model.shape or silhouettes.dim() != 4:
        raise ShapeError(f"silhouettes and model must both be (T, C, H, W), got {tuple(silhouettes.shape)} "
                         f"and {tuple(model.shape)}")
    C = min(silhouettes.shape[1], max_cameras)
    cols = C if columns is None else max(1, min(int(columns), C))
    rows = -(-C // cols)
    obs = silhouettes[:, :C].bool().numpy()
    mod = model[:, :C].bool().numpy()
    T, _, H, W = obs.shape
    img = np.zeros((T, rows * cols, H, W, 3), np.uint8)
    tiles = img[:, :C]
    tiles[obs] = GREY
    tiles[mod & obs] = AGREE
    tiles[mod & ~obs] = MODEL_ONLY
    img[:, :C] = tiles
    img[:, :, :, -1] = 255                       # a white line between the cameras
    if rows > 1:
        img[:, :, -1, :] = 255
    img = img.reshape(T, rows, cols, H, W, 3).transpose(0, 1, 3, 2, 4, 5)
    return img.reshape(T, rows * H, cols * W, 3)


def ffmpeg_exe() -> str | None:
    """The ffmpeg binary of the ``imageio-ffmpeg`` wheel (or ``IMAGEIO_FFMPEG_EXE``), else
    an ``ffmpeg`` on the PATH, else None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


_FONT = 0  # cv2.FONT_HERSHEY_SIMPLEX


def _font_scale(width: int) -> float:
    """OpenCV font scale for a video ``width`` pixels wide: text about 13 px high when the video
    is shown about 1000 px wide (a report page), never smaller than scale 0.5."""
    return max(0.5, 0.6 * width / 1000)


def bar_height(width: int) -> int:
    """Height (pixels) of the title bar :func:`label_frames` adds above frames ``width`` wide."""
    return int(round(28 * _font_scale(width) / 0.5))


def _ascii(text: str) -> str:
    """OpenCV's Hershey fonts draw ASCII only: common symbols spelt out, the rest dropped."""
    for a, b in (("·", "-"), ("—", "-"), ("–", "-"), ("°", " deg"), ("×", "x"), ("τ", "tau")):
        text = text.replace(a, b)
    return text.encode("ascii", "ignore").decode()


def label_frames(frames: np.ndarray, title: str = "", tile_labels=(), fps: float | None = None,
                 grid: tuple[int, int] | None = None) -> np.ndarray:
    """``frames (T, H, W, 3)`` uint8 BGR with a title bar (:func:`bar_height`) above them:
    ``title`` and ``frame t/T`` (with its time at ``fps``, the sequence's rate); each tile's
    label (``tile_labels``, e.g. camera names; tiles in a ``grid`` of ``(rows, columns)``,
    default one row) in its top-left corner on a dark box. The font grows with the width, so
    the text stays readable where the video is shown at page width. Text is drawn in ASCII
    (``·`` as ``-``, ``°`` as ``deg``)."""
    import cv2

    T, H, W, _ = frames.shape
    fs = _font_scale(W)
    bar, th = bar_height(W), max(1, int(round(fs * 2)))
    out = np.zeros((T, H + bar, W, 3), np.uint8)
    out[:, :bar] = (45, 45, 45)
    out[:, bar:] = frames
    n = len(tile_labels)
    rows, cols = grid or (1, max(n, 1))
    base = int(round(bar * 0.68))
    for t in range(T):
        img = out[t]
        clock = f"frame {t + 1}/{T}" + (f"  {t / fps:5.2f} s" if fps else "")
        (cw, _), _ = cv2.getTextSize(clock, _FONT, fs, th)
        cv2.putText(img, _ascii(title), (8, base), _FONT, fs, (255, 255, 255), th, cv2.LINE_AA)
        cv2.putText(img, clock, (max(W - cw - 8, 0), base), _FONT, fs, (255, 255, 255), th,
                    cv2.LINE_AA)
        for k, name in enumerate(tile_labels):
            r, c = divmod(k, cols)
            text = _ascii(str(name))
            (tw, tht), _ = cv2.getTextSize(text, _FONT, 0.85 * fs, th)
            x, y = c * W // cols + 6, bar + r * H // rows + 6
            cv2.rectangle(img, (x - 3, y - 3), (x + tw + 3, y + tht + 6), (30, 30, 30), -1)
            cv2.putText(img, text, (x, y + tht + 1), _FONT, 0.85 * fs, (230, 230, 230), th,
                        cv2.LINE_AA)
    return out


def write_overlay_video(path: str | Path, frames: np.ndarray, fps: float, scale: int = 2,
                        title: str = "", tile_labels=(), webm: bool = True,
                        grid: tuple[int, int] | None = None, clock_fps: float | None = None) -> Path:
    """Write ``frames (T, H, W, 3)`` uint8 BGR as a video at ``fps`` frames per second, each
    pixel ``scale``×``scale``.

    With a ``title`` or ``tile_labels`` a title bar and the tiles' labels are drawn into the
    frames (:func:`label_frames`, after scaling, so the text is sharp; ``grid`` the tiles'
    ``(rows, columns)``; the clock at ``clock_fps``, the sequence's rate, default ``fps``).
    The MP4 is H.264 (baseline profile, ``yuv420p``, ``+faststart``) and, with ``webm``,
    ``path`` with ``.webm`` is written too (VP9), both by one ffmpeg process
    (:func:`ffmpeg_exe`). Without ffmpeg the MP4 is OpenCV's ``mp4v`` (MPEG-4 part 2, which
    web browsers do not play) and a :class:`~posenet_hybrid.errors.PosenetWarning` says so;
    no WebM then.

    Returns:
        the MP4's path.

    Raises:
        ShapeError: bad frame array. OSError: neither ffmpeg nor OpenCV could write it.
    """
    import cv2

    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ShapeError(f"frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    H, W = frames.shape[1] * scale, frames.shape[2] * scale
    big = np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_NEAREST) for f in frames]) \
        if scale != 1 else frames
    if title or len(tile_labels):
        big = label_frames(big, title, tile_labels, clock_fps or fps, grid)
    # yuv420p needs even sizes: pad a black row/column where odd
    pad_h, pad_w = big.shape[1] % 2, big.shape[2] % 2
    if pad_h or pad_w:
        big = np.pad(big, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)))
    exe = ffmpeg_exe()
    webm_path = path.with_suffix(".webm")
    if exe is not None:
        cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "bgr24",
               "-s", f"{big.shape[2]}x{big.shape[1]}", "-r", f"{float(fps):g}", "-i", "-", "-an",
               "-c:v", "libx264", "-profile:v", "baseline", "-preset", "medium", "-crf", "20",
               "-pix_fmt", "yuv420p", "-movflags", "+faststart", str(path)]
        if webm:
            cmd += ["-an", "-c:v", "libvpx-vp9", "-b:v", "0", "-crf", "34", "-deadline", "good",
                    "-cpu-used", "4", "-row-mt", "1", "-pix_fmt", "yuv420p", str(webm_path)]
        r = subprocess.run(cmd, input=np.ascontiguousarray(big).tobytes(), capture_output=True,
                           check=False)
        if r.returncode == 0:
            return path
        warnings.warn(f"ffmpeg ({exe}) could not write {path}: "
                      f"{r.stderr.decode(errors='replace').strip()[-400:]}; falling back to "
                      "OpenCV's mp4v, which web browsers do not play", PosenetWarning, stacklevel=2)
    else:
        warnings.warn(f"no ffmpeg found (pip install imageio-ffmpeg, a dependency of "
                      f"posenet-hybrid): {path} is written with OpenCV's mp4v codec, which web "
                      "browsers do not play; open it with a desktop player (VLC, mpv)",
                      PosenetWarning, stacklevel=2)
    webm_path.unlink(missing_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                             (big.shape[2], big.shape[1]))
    if not writer.isOpened():
        raise OSError(f"OpenCV could not open an mp4v writer for {path}")
    try:
        for f in big:
            writer.write(f)
    finally:
        writer.release()
    return path


def video_html(mp4: str | Path, caption: str = "", base: str | Path | None = None) -> str:
    """A ``<figure>`` with ``<video controls>`` of ``mp4`` (and of the ``.webm`` beside it, where
    there is one, as a second ``<source>``), a caption and links to the files; ``src`` relative
    to ``base`` (the report's folder). One line of HTML, for a markdown report."""
    mp4 = Path(mp4)
    base = Path(base) if base is not None else mp4.parent
    rel = lambda p: _html.escape(p.relative_to(base).as_posix() if p.is_relative_to(base)
                                 else p.as_posix(), quote=True)
    webm = mp4.with_suffix(".webm")
    sources = [f'<source src="{rel(mp4)}" type="video/mp4">']
    links = [f'<a href="{rel(mp4)}">{_html.escape(mp4.name)}</a> (H.264)']
    if webm.is_file():
        sources.append(f'<source src="{rel(webm)}" type="video/webm">')
        links.append(f'<a href="{rel(webm)}">{_html.escape(webm.name)}</a> (VP9)')
    cap = (_html.escape(caption) + " " if caption else "") + "Files: " + ", ".join(links) + "."
    return (f'<figure class="video"><video controls loop muted playsinline preload="auto">'
            f'{"".join(sources)}Your browser does not play these videos: '
            f'{", ".join(links)}.</video><figcaption>{cap}</figcaption></figure>')


def render_tracked(sequence, poses: torch.Tensor, skinning: bool = True) -> torch.Tensor:
    """Silhouettes ``(T, C, H, W)`` of ``poses (T, D)`` in the tracker's cameras ``sequence.cameras``."""
    from ..body.mesh import BodyMesh
    from ..data.render import render_silhouettes
    from ..data.synth import _posed_vertices

    mesh = BodyMesh(sequence.skeleton)
    verts = _posed_vertices(mesh, poses.to(mesh.vertices.dtype), skinning)
    return render_silhouettes(verts, mesh.faces, sequence.cameras)


_IMG = re.compile(r'(<img[^>]*?src=")([^"]+\.png)(")')


def markdown_to_html(markdown_text: str, base: str | Path, title: str | None = None) -> str:
    """An HTML page of ``markdown_text`` (tables, code, raw HTML such as :func:`video_html`),
    PNGs under ``base`` embedded; ``title`` defaults to the first ``# `` heading."""
    import markdown

    if title is None:
        first = next((ln[2:].strip() for ln in markdown_text.splitlines() if ln.startswith("# ")),
                     None)
        title = first or "report"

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
             "{text-align:left}img{max-width:100%}code{background:#f3f3f3;padding:1px 3px}"
             "figure.video{margin:1em 0}figure.video video{background:#000;width:100%;max-width:900px}"
             "figcaption{font-size:.9em;color:#444}")
    return (f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
            f"<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>{_html.escape(title)}</title><style>{style}</style></head><body>{body}</body></html>")


def write_html_report(report_md: str | Path) -> Path:
    """Write ``report.html`` next to ``report_md`` (figures inline, videos beside it); returns
    its path. The page's title is the report's first heading."""
    report_md = Path(report_md)
    html = markdown_to_html(report_md.read_text(), report_md.parent)
    out = report_md.with_suffix(".html")
    out.write_text(html)
    return out
