"""Silhouettes of a user's own recording: binary masks, or raw images with background subtraction.

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`. Per camera
``<name>`` (the names of the calibration):

``silhouettes/<name>/*.png``
    binary masks, one per video frame (any PNG bit depth; foreground where the
    grey value is ≥ 128), sorted in natural order (``2.png`` before ``10.png``);
``images/<name>/*.png|*.jpg`` + ``background/<name>.png|.jpg`` (or ``background/<name>/``)
    raw colour frames and an empty-scene image (or several, in a folder). The
    silhouettes are computed by :class:`~posenet_hybrid.observations.silhouettes.
    GaussianBackgroundModel` (§2.4.1): several background frames give each pixel
    its own mean and variance, with the standard deviation floored at
    :attr:`BackgroundSettings.std`; a single background image gives every pixel the
    standard deviation ``std``, so the test is the plain colour distance
    ``‖I − B‖ > threshold_sigma · std`` (RGB in [0, 1]). Then
    :func:`~posenet_hybrid.observations.silhouettes.clean_mask` (opening, closing with
    an elliptic ``kernel_size`` element, components below ``min_area`` pixels dropped).

When both ``silhouettes/`` and ``images/`` are present the masks are used and the
images are kept for appearance terms. Frames of distorted cameras are undistorted
onto the pinhole camera (:func:`~.real_cameras.undistort_maps`): masks with
nearest-neighbour, images bilinearly. All cameras need the same image size and
number of frames; a frame of another size is a FormatError naming it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from .._paths import safe_join
from ..errors import FormatError
from ..observations.silhouettes import GaussianBackgroundModel, clean_mask
from .real_cameras import CameraCalibration, undistort_maps
from .sequence import ImageStack

__all__ = ["BackgroundSettings", "list_frames", "frame_size", "read_masks", "image_stack",
           "subtract_background", "read_silhouettes", "write_masks", "MASK_EXT", "IMAGE_EXT"]

MASK_EXT = (".png",)
IMAGE_EXT = (".png", ".jpg", ".jpeg")


@dataclass
class BackgroundSettings:
    """Background subtraction of raw images (see the module docstring).

    Attributes:
        threshold_sigma: foreground where the Mahalanobis colour distance exceeds this.
        std: per-pixel colour standard deviation in [0, 1] RGB units (floor with several
            background frames, the value with one).
        kernel_size: morphological opening/closing element (pixels; ≤ 1: none).
        min_area: smallest foreground component kept (pixels).
        suppress_shadows: drop pixels explained as darkened background (Horprasert).
    """

    threshold_sigma: float = 3.0
    std: float = 0.04
    kernel_size: int = 3
    min_area: int = 50
    suppress_shadows: bool = False


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def list_frames(folder: Path, exts: tuple[str, ...]) -> list[Path]:
    """Frame files of ``folder`` with one of ``exts``, in natural order; FormatError if none."""
    if not folder.is_dir():
        raise FormatError(folder, "missing frame folder")
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in exts and p.is_file()),
                   key=_natural_key)
    if not files:
        raise FormatError(folder, f"holds no frames ({', '.join('*' + e for e in exts)})")
    return files


def _read(path: Path, colour: bool) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FormatError(path, "unreadable image file")
    return np.ascontiguousarray(img[..., ::-1]) if colour else img  # OpenCV reads BGR


def frame_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of an image file (FormatError if unreadable)."""
    img = _read(path, False)
    return img.shape[1], img.shape[0]


def _check_size(path: Path, img: np.ndarray, W: int, H: int, what: str) -> None:
    if img.shape[:2] != (H, W):
        raise FormatError(path, f"{what} must be {W}x{H} pixels like its camera's calibration, got "
                                f"{img.shape[1]}x{img.shape[0]}")


class _Undistorter:
    def __init__(self, calib: CameraCalibration):
        self.maps = []
        for i, d in enumerate(calib.dist):
            if d is None:
                self.maps.append(None)
            else:
                K = calib.rig.K[i].detach().double().cpu().numpy()
                self.maps.append(undistort_maps(K, d, (calib.rig.widths[i], calib.rig.heights[i])))

    def __call__(self, c: int, img: np.ndarray, nearest: bool) -> np.ndarray:
        if self.maps[c] is None:
            return img
        m1, m2 = self.maps[c]
        return cv2.remap(np.ascontiguousarray(img), m1, m2,
                         cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _per_camera(root: Path, calib: CameraCalibration, exts) -> list[list[Path]]:
    """Frame files of every camera (``root/<name>/``), all cameras with the same count."""
    files = [list_frames(safe_join(root, n, source=calib.source, field="camera name"), exts)
             for n in calib.names]
    counts = {len(f) for f in files}
    if len(counts) > 1:
        detail = ", ".join(f"{n}: {len(f)}" for n, f in zip(calib.names, files, strict=True))
        raise FormatError(root, f"cameras have different numbers of frames ({detail}); every "
                                f"camera needs one frame per video frame")
    return files


def _common_size(calib: CameraCalibration) -> tuple[int, int]:
    sizes = set(zip(calib.rig.widths, calib.rig.heights, strict=True))
    if len(sizes) > 1:
        raise FormatError(calib.source, f"all cameras must have the same image size, got "
                                        f"{sorted(sizes)}")
    return sizes.pop()


def read_masks(root: Path, calib: CameraCalibration) -> torch.Tensor:
    """``(T, C, H, W)`` bool silhouettes from ``root/<camera>/*.png`` (foreground ≥ 128)."""
    W, H = _common_size(calib)
    files = _per_camera(root, calib, MASK_EXT)
    und = _Undistorter(calib)
    T, C = len(files[0]), len(files)
    out = np.zeros((T, C, H, W), dtype=bool)
    for c in range(C):
        for t, p in enumerate(files[c]):
            m = _read(p, False)
            _check_size(p, m, W, H, "mask")
            out[t, c] = und(c, (m >= 128).astype(np.uint8), nearest=True) > 0
    return torch.from_numpy(out)


def image_stack(root: Path, calib: CameraCalibration) -> ImageStack:
    """Lazy :class:`ImageStack` of ``root/<camera>/*.png|jpg`` (undistorted when needed).

    The folders and frame counts are checked now; a missing or mis-sized file raises
    :class:`FormatError` naming it when its frame is read.
    """
    W, H = _common_size(calib)
    files = _per_camera(root, calib, IMAGE_EXT)
    und = _Undistorter(calib)
    C = len(files)

    def frame(t: int) -> np.ndarray:
        out = np.empty((C, H, W, 3), dtype=np.uint8)
        for c in range(C):
            img = _read(files[c][t], True)
            _check_size(files[c][t], img, W, H, "image")
            out[c] = und(c, img, nearest=False)
        return out

    return ImageStack(frame, (len(files[0]), C, H, W), root)


def _background(root: Path, name: str, source: Path, W: int, H: int) -> np.ndarray:
    """``(N, H, W, 3)`` uint8 background frames of one camera (N ≥ 1, raw: not undistorted)."""
    folder = safe_join(root, name, source=source, field="camera name")
    if folder.is_dir():
        files = list_frames(folder, IMAGE_EXT)
    else:
        files = [p for p in (root / f"{name}{e}" for e in IMAGE_EXT) if p.is_file()]
        if not files:
            raise FormatError(root / f"{name}.png", "missing background image of camera "
                                                    f"{name!r} (background/{name}.png|.jpg or a "
                                                    f"background/{name}/ folder)")
        files = files[:1]
    imgs = []
    for p in files:
        img = _read(p, True)
        _check_size(p, img, W, H, "background image")
        imgs.append(img)
    return np.stack(imgs)


def subtract_background(frames: np.ndarray, background: np.ndarray,
                        settings: BackgroundSettings | None = None) -> torch.Tensor:
    """Foreground masks ``(T, H, W)`` bool of ``frames (T, H, W, 3)`` against ``background``.

    Args:
        frames: uint8 RGB frames of one camera.
        background: ``(N, H, W, 3)`` uint8 empty-scene frames (N = 1: plain colour distance).
        settings: thresholds and clean-up (see :class:`BackgroundSettings`).
    """
    s = settings or BackgroundSettings()
    model = GaussianBackgroundModel(min_std=s.std, kernel_size=s.kernel_size, min_area=s.min_area)
    bg = background if len(background) > 1 else np.concatenate([background, background])
    model.fit(bg)
    if len(background) == 1:
        model.var = torch.full_like(model.var, s.std ** 2)
    fg = model.mahalanobis(frames) > s.threshold_sigma
    if s.suppress_shadows:
        fg &= ~model.shadow(frames)
    return clean_mask(fg, s.kernel_size, s.min_area)


def read_silhouettes(directory: Path, calib: CameraCalibration,
                     background: BackgroundSettings | None = None
                     ) -> tuple[torch.Tensor, ImageStack | None, str]:
    """Silhouettes ``(T, C, H, W)`` bool, the images (or None) and where the masks came from.

    ``silhouettes/`` if present, else ``images/`` + ``background/`` (see the module
    docstring); the third value is ``"masks"`` or ``"background subtraction"``.
    """
    d = Path(directory)
    images = image_stack(d / "images", calib) if (d / "images").is_dir() else None
    if (d / "silhouettes").is_dir():
        sil = read_masks(d / "silhouettes", calib)
        if images is not None and len(images) != sil.shape[0]:
            raise FormatError(d / "images", f"has {len(images)} frames per camera, silhouettes/ "
                                            f"has {sil.shape[0]}")
        return sil, images, "masks"
    if images is None:
        raise FormatError(d, "no silhouettes: expected silhouettes/<camera>/*.png masks or "
                             "images/<camera>/ frames with background/<camera>.png")
    if not (d / "background").is_dir():
        raise FormatError(d / "background", "missing folder: background subtraction of images/ "
                                            "needs background/<camera>.png per camera")
    W, H = _common_size(calib)
    T, C = images.shape[:2]
    und = _Undistorter(calib)
    bgs = [_background(d / "background", n, calib.source, W, H) for n in calib.names]
    files = _per_camera(d / "images", calib, IMAGE_EXT)
    sil = torch.zeros(T, C, H, W, dtype=torch.bool)
    for c in range(C):
        for s in range(0, T, 64):  # raw frames: subtraction before undistortion
            raw = []
            for p in files[c][s:s + 64]:
                img = _read(p, True)
                _check_size(p, img, W, H, "image")
                raw.append(img)
            fg = subtract_background(np.stack(raw), bgs[c], background).numpy()
            for k, m in enumerate(fg):
                sil[s + k, c] = torch.from_numpy(und(c, m.astype(np.uint8), nearest=True) > 0)
    return sil, images, "background subtraction"


def write_masks(root: Path, masks: torch.Tensor, names) -> None:
    """Write ``(T, C, H, W)`` bool masks as ``root/<name>/NNNNNN.png`` (0 / 255, 8 bit)."""
    m = masks.detach().cpu().numpy().astype(bool)
    for c, n in enumerate(names):
        (root / n).mkdir(parents=True, exist_ok=True)
        for t in range(m.shape[0]):
            p = root / n / f"{t:06d}.png"
            if not cv2.imwrite(str(p), m[t, c].astype(np.uint8) * 255):
                raise OSError(f"cannot write {p}")
