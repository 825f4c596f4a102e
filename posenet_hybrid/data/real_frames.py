"""Silhouettes of a user's own recording: binary masks, or raw images with background subtraction.

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`. Per camera
``<name>`` (the names of the calibration):

``silhouettes/<name>/*.png|bmp|jpg|jpeg|tif|tiff``
    binary masks, one per video frame, in any of these formats (:data:`MASK_FORMATS`;
    one format per camera folder: mixed extensions are an error naming the folder),
    sorted in natural order (``2.png`` before ``10.png``). Foreground where the grey
    value is ≥ 128 (of 255; 16-bit files are read as their top 8 bits, colour files as
    their grey value; JPEG is lossy, so its blurred edges are cut at the same 128) or,
    for floating-point TIFFs, ≥ 0.5 (values must lie in [0, 1]). An optional clean-up
    (``clean_masks``, :class:`MaskCleanup`) removes speckles and fills small holes;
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
from ..errors import ConfigError, FormatError
from ..observations.silhouettes import GaussianBackgroundModel, clean_mask
from .real_cameras import CameraCalibration, undistort_maps
from .sequence import ImageStack

__all__ = ["BackgroundSettings", "MaskCleanup", "list_frames", "frame_size", "read_masks",
           "image_stack", "subtract_background", "read_silhouettes", "write_masks", "clean_supplied_mask",
           "MASK_EXT", "MASK_FORMATS", "IMAGE_EXT"]

MASK_EXT = (".png",)
"""Extension of the masks :func:`write_masks` writes (lossless 8-bit PNG)."""
MASK_FORMATS = (".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff")
"""Extensions of the masks :func:`read_masks` reads (any case; ``.jpg``/``.jpeg`` and
``.tif``/``.tiff`` are one format each)."""
IMAGE_EXT = (".png", ".jpg", ".jpeg")
_SAME_FORMAT = {".jpeg": ".jpg", ".tiff": ".tif"}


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


@dataclass
class MaskCleanup:
    """The optional clean-up of supplied masks (``load_real_sequence(clean_masks=True)``,
    ``posenet-hybrid track --clean-masks``), per frame, before undistortion.

    Areas are fractions of the image area ``W·H`` so that one setting suits every
    resolution (the defaults: 15 pixels at 320×240, 61 at 640×480, 415 at 1920×1080).

    Attributes:
        speckle_area: 8-connected foreground components smaller than this are removed.
        hole_area: 4-connected background components that do not touch the image border
            and are smaller than this are filled (holes of the segmentation; larger ones,
            such as the gap between an arm and the torso, stay background).
    """

    speckle_area: float = 2e-4
    hole_area: float = 2e-4

    def __post_init__(self):
        for k in ("speckle_area", "hole_area"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
                raise ConfigError(f"MaskCleanup.{k} must be a fraction of the image area in "
                                  f"[0, 1), got {v!r}")

    def pixels(self, width: int, height: int) -> tuple[int, int]:
        """``(speckle, hole)`` areas in pixels for a ``width × height`` image."""
        return (int(round(self.speckle_area * width * height)),
                int(round(self.hole_area * width * height)))


def clean_supplied_mask(mask: np.ndarray, speckle_px: int, hole_px: int) -> np.ndarray:
    """Remove speckles and fill holes of one ``(H, W)`` bool mask (see :class:`MaskCleanup`).

    Args:
        mask: ``(H, W)`` bool (or 0/non-zero) foreground.
        speckle_px: foreground components (8-connected) of fewer pixels are dropped.
        hole_px: background components (4-connected, the complement's connectivity) of
            fewer pixels that touch no image border become foreground.

    Returns:
        ``(H, W)`` bool.
    """
    m = np.ascontiguousarray(np.asarray(mask) != 0, dtype=np.uint8)
    H, W = m.shape
    if speckle_px > 1:
        _, lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        keep = st[:, cv2.CC_STAT_AREA] >= speckle_px
        keep[0] = False
        m = keep[lab].astype(np.uint8)
    if hole_px > 0:
        _, lab, st, _ = cv2.connectedComponentsWithStats(1 - m, connectivity=4)
        x, y = st[:, cv2.CC_STAT_LEFT], st[:, cv2.CC_STAT_TOP]
        inner = (x > 0) & (y > 0) & (x + st[:, cv2.CC_STAT_WIDTH] < W) & \
            (y + st[:, cv2.CC_STAT_HEIGHT] < H)
        fill = inner & (st[:, cv2.CC_STAT_AREA] < hole_px)
        fill[0] = False  # label 0: the foreground of m
        m = m | fill[lab]
    return m.astype(bool)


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


def _read_mask(path: Path) -> np.ndarray:
    """``(H, W)`` bool foreground of a mask file (grey ≥ 128 of 255; float TIFF ≥ 0.5)."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is not None:
        return img >= 128
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)  # 32-bit float TIFFs
    if raw is None or not np.issubdtype(raw.dtype, np.floating):
        raise FormatError(path, "unreadable image file")
    grey = raw if raw.ndim == 2 else raw[..., :3].mean(-1)
    if not (np.isfinite(grey).all() and grey.min() >= 0 and grey.max() <= 1):
        raise FormatError(path, f"a floating-point mask must hold values in [0, 1], got "
                                f"[{np.nanmin(grey):.4g}, {np.nanmax(grey):.4g}]")
    return grey >= 0.5


def _one_format(folder: Path, files: list[Path]) -> None:
    """FormatError naming ``folder`` when its mask files have more than one format."""
    exts = {}
    for p in files:
        exts.setdefault(_SAME_FORMAT.get(p.suffix.lower(), p.suffix.lower()), p.name)
    if len(exts) > 1:
        ex = ", ".join(f"{e} ({n})" for e, n in sorted(exts.items()))
        raise FormatError(folder, f"holds masks of several formats: {ex}; keep one format per "
                                  f"camera folder (stray files would become frames)")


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


def _cleanup(clean: bool | MaskCleanup | None) -> MaskCleanup | None:
    if clean is None or clean is False:
        return None
    if clean is True:
        return MaskCleanup()
    if not isinstance(clean, MaskCleanup):
        raise ConfigError(f"clean_masks must be a bool or a MaskCleanup, got {clean!r}")
    return clean


def read_masks(root: Path, calib: CameraCalibration, clean: bool | MaskCleanup = False
               ) -> torch.Tensor:
    """``(T, C, H, W)`` bool silhouettes from ``root/<camera>/*`` (:data:`MASK_FORMATS`).

    Args:
        root: the ``silhouettes/`` folder.
        calib: the calibration (camera names, sizes, distortion).
        clean: apply :func:`clean_supplied_mask` (True: :class:`MaskCleanup` defaults).
    """
    W, H = _common_size(calib)
    files = _per_camera(root, calib, MASK_FORMATS)
    for n, f in zip(calib.names, files, strict=True):
        _one_format(root / n, f)
    cl = _cleanup(clean)
    speckle, hole = cl.pixels(W, H) if cl is not None else (0, 0)
    und = _Undistorter(calib)
    T, C = len(files[0]), len(files)
    out = np.zeros((T, C, H, W), dtype=bool)
    for c in range(C):
        for t, p in enumerate(files[c]):
            m = _read_mask(p)
            _check_size(p, m, W, H, "mask")
            if cl is not None:
                m = clean_supplied_mask(m, speckle, hole)
            out[t, c] = und(c, m.astype(np.uint8), nearest=True) > 0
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
                     background: BackgroundSettings | None = None,
                     clean: bool | MaskCleanup = False
                     ) -> tuple[torch.Tensor, ImageStack | None, str]:
    """Silhouettes ``(T, C, H, W)`` bool, the images (or None) and where the masks came from.

    ``silhouettes/`` if present, else ``images/`` + ``background/`` (see the module
    docstring); the third value is ``"masks"`` or ``"background subtraction"``. ``clean``
    (:class:`MaskCleanup`) applies to either source (after the background subtraction's
    own clean-up).
    """
    d = Path(directory)
    cl = _cleanup(clean)
    images = image_stack(d / "images", calib) if (d / "images").is_dir() else None
    if (d / "silhouettes").is_dir():
        sil = read_masks(d / "silhouettes", calib, cl or False)
        if images is not None and len(images) != sil.shape[0]:
            raise FormatError(d / "images", f"has {len(images)} frames per camera, silhouettes/ "
                                            f"has {sil.shape[0]}")
        return sil, images, "masks"
    if images is None:
        raise FormatError(d, "no silhouettes: expected silhouettes/<camera>/ masks (*.png, "
                             "*.bmp, *.jpg, *.tif) or "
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
            if cl is not None:
                fg = [clean_supplied_mask(m, *cl.pixels(W, H)) for m in fg]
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
