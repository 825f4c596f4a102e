"""Camera calibration of a user's own recording: ``cameras.json`` or a folder of OpenCV files.

Part of the real-recording layout of :mod:`posenet_hybrid.data.real`. Two ways to give
the calibration (world→camera, OpenCV conventions as in
:mod:`posenet_hybrid.geometry.camera`: ``p_c = R p_w + t``, x right, y down, z forward):

``cameras.json``
    a list with one object per camera::

        {"name": "cam00",            # optional (default camNN); names the frame folders
         "K": [[fx, s, cx], [0, fy, cy], [0, 0, 1]],   # pixels
         "R": 3x3 rotation, "t": [tx, ty, tz],        # metres (see "units")
         "width": 320, "height": 240,                 # pixels
         "dist": [k1, k2, p1, p2, k3]}                # optional, OpenCV distortion
                                                      # (4, 5, 8, 12 or 14 numbers)

    or an object ``{"units": "mm", "cameras": [...]}`` holding that list: ``units``
    (``"m"`` default, ``"cm"``, ``"mm"``) is the unit of every ``t`` (converted to metres).

``calibration/<name>.yml`` (or ``.yaml``, ``.xml``)
    one :class:`cv2.FileStorage` file per camera, named after it, with the matrices
    ``camera_matrix`` (3×3), ``distortion_coefficients`` (optional, 1×N or N×1), ``R``
    (3×3 rotation, or a 3×1 Rodrigues vector; also ``rvec``), ``T`` (3×1; also ``tvec``)
    and optionally the integers ``image_width`` / ``image_height`` (else the size of the
    camera's frames) and the string ``units`` (``m`` default, ``cm``, ``mm``: the unit of
    ``T``, as OpenCV calibrations use the unit of the board's square size).

``calibration/<name>.m`` (or ``Calib_Results_<name>.m``)
    a file of the Caltech/Bouguet camera calibration toolbox for Matlab (``fc``, ``cc``,
    ``alpha_c``, ``kc``, ``Rc_ext``, ``Tc_ext``, optional ``nx``/``ny``; see
    :mod:`.real_bouguet`), ``Tc_ext`` in **millimetres** unless the file says
    ``units = 'm';`` (the toolbox's grids are usually measured in mm).

OpenCV and toolbox files may be mixed in one folder (one file per camera). A file
``calibration/units.txt`` holding one word (``m``, ``cm`` or ``mm``) gives the unit of
every file there without its own ``units`` field (a file whose field disagrees with it is
an error).

:class:`~posenet_hybrid.geometry.camera.PinholeCamera` has no lens distortion: cameras
with non-zero ``dist`` get their masks and images undistorted onto the same ``K``
(:func:`undistort_maps`, ``cv2.initUndistortRectifyMap`` with the skew ``K[0, 1]`` that
OpenCV ignores added back), after which the pinhole model holds. Every reader raises
:class:`~posenet_hybrid.errors.FormatError` naming the file, the camera and the field with the
expected shape and unit.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import FormatError, ShapeError
from ..geometry.camera import CameraRig, PinholeCamera
from .real_bouguet import bouguet_camera_name, read_bouguet_file
from .sequence import read_json

__all__ = ["CameraCalibration", "read_cameras_json", "read_opencv_calibration",
           "read_calibration", "write_cameras_json", "write_opencv_calibration", "undistort_maps",
           "DIST_LENGTHS", "CALIBRATION_DIR", "UNITS_FILE"]

DIST_LENGTHS = (4, 5, 8, 12, 14)
"""Numbers of OpenCV distortion coefficients OpenCV accepts (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [τx τy]]]])."""
CALIBRATION_DIR = "calibration"
"""Folder name of the OpenCV calibration files, one per camera."""
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_OPENCV_SUFFIXES = (".yml", ".yaml", ".xml")
_BOUGUET_SUFFIX = ".m"
UNITS_FILE = "units.txt"
"""File of ``calibration/`` with the unit of the files there that do not give their own."""


@dataclass
class CameraCalibration:
    """The calibration of a recording.

    Attributes:
        names: ``C`` camera names (the frame folder of each camera).
        rig: the :class:`CameraRig` (float32, like the synthetic loader's).
        dist: ``C`` float64 arrays of OpenCV distortion coefficients, or None where the
            camera has none (or all zeros).
        source: the file or folder read.
    """

    names: tuple[str, ...]
    rig: CameraRig
    dist: tuple[np.ndarray | None, ...]
    source: Path

    @property
    def distorted(self) -> bool:
        """Whether some camera has lens distortion (its frames get undistorted)."""
        return any(d is not None for d in self.dist)


def _matrix(path: Path, where: str, name: str, value, shapes: tuple[tuple[int, ...], ...],
            what: str) -> np.ndarray:
    """``value`` as a finite float64 array of one of ``shapes``; FormatError otherwise."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FormatError(path, f"{where} field {name!r} must be {what}, got {value!r}") from None
    if a.shape not in shapes:
        got = "x".join(map(str, a.shape)) or "a scalar"
        raise FormatError(path, f"{where} field {name!r} must be {what}, got {got}")
    if not np.isfinite(a).all():
        raise FormatError(path, f"{where} field {name!r} has NaN or infinite values")
    return a


def _dist(path: Path, where: str, value) -> np.ndarray | None:
    if value is None:
        return None
    a = _matrix(path, where, "dist", value, tuple((n,) for n in DIST_LENGTHS)
                + tuple((1, n) for n in DIST_LENGTHS) + tuple((n, 1) for n in DIST_LENGTHS),
                f"a list of {', '.join(map(str, DIST_LENGTHS))} OpenCV distortion coefficients")
    a = a.reshape(-1)
    return None if not a.any() else a


def _camera(path: Path, where: str, K, R, t, width, height) -> PinholeCamera:
    K = _matrix(path, where, "K", K, ((3, 3),), "3x3 (pixels)")
    R = _matrix(path, where, "R", R, ((3, 3),), "a 3x3 rotation")
    t = _matrix(path, where, "t", t, ((3,), (3, 1), (1, 3)), "3 numbers (metres)").reshape(3)
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer)) or v <= 0 or \
                float(v) != int(v):
            raise FormatError(path, f"{where} field {name!r} must be a positive integer (pixels), "
                                    f"got {v!r}")
    try:
        return PinholeCamera(torch.as_tensor(K, dtype=torch.float32),
                             torch.as_tensor(R, dtype=torch.float32),
                             torch.as_tensor(t, dtype=torch.float32), int(width), int(height))
    except ShapeError as e:
        raise FormatError(path, f"{where}: {e}") from None


def _check_names(path: Path, names: list[str]) -> None:
    for i, n in enumerate(names):
        if not isinstance(n, str) or not n or n != n.strip() or any(c in n for c in "/\\\x00") or \
                n in (".", ".."):
            raise FormatError(path, f"camera {i} field 'name' must be a plain folder name, got {n!r}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FormatError(path, f"camera names must be unique, repeated: {dup}")


def read_cameras_json(path: str | Path) -> CameraCalibration:
    """Read ``cameras.json`` (see the module docstring); FormatError naming camera and field."""
    path = Path(path)
    data = read_json(path)
    scale = 1.0
    if isinstance(data, dict) and ("cameras" in data or "units" in data):
        unknown = sorted(set(data) - {"units", "cameras"})
        if unknown or "cameras" not in data:
            raise FormatError(path, 'a top-level object must be {"units": "m" | "mm", '
                                    '"cameras": [...]}' + (f"; unknown field(s) {unknown}"
                                                           if unknown else
                                                           "; missing field 'cameras'"))
        unit = data.get("units", "m")
        if not isinstance(unit, str) or unit not in _UNITS:
            raise FormatError(path, f"field 'units' must be one of "
                                    f"{', '.join(repr(k) for k in _UNITS)} (the unit of every "
                                    f"camera's 't'), got {unit!r}")
        scale, data = _UNITS[unit], data["cameras"]
    if not isinstance(data, list) or not data:
        raise FormatError(path, "must hold a non-empty JSON list of camera objects "
                                "{K, R, t, width, height[, dist, name]} (or an object "
                                '{"units": ..., "cameras": [...]})')
    cams, dists, names = [], [], []
    for i, e in enumerate(data):
        where = f"camera {i}"
        if not isinstance(e, dict):
            raise FormatError(path, f"{where} must be an object, got {type(e).__name__}")
        missing = [k for k in ("K", "R", "t", "width", "height") if k not in e]
        if missing:
            raise FormatError(path, f"{where} is missing field(s) {', '.join(map(repr, missing))}")
        unknown = sorted(set(e) - {"K", "R", "t", "width", "height", "dist", "name"})
        if unknown:
            raise FormatError(path, f"{where} has unknown field(s) {unknown}; known: K, R, t, "
                                    f"width, height, dist, name")
        t = e["t"]
        if scale != 1.0:
            t = _matrix(path, where, "t", t, ((3,), (3, 1), (1, 3)), "3 numbers") * scale
        cams.append(_camera(path, where, e["K"], e["R"], t, e["width"], e["height"]))
        dists.append(_dist(path, where, e.get("dist")))
        names.append(e.get("name", f"cam{i:02d}"))
    _check_names(path, names)
    return CameraCalibration(tuple(names), CameraRig.from_cameras(cams), tuple(dists), path)


def _node_matrix(fs, path: Path, name: str, aliases: tuple[str, ...] = ()) -> np.ndarray | None:
    for key in (name, *aliases):
        node = fs.getNode(key)
        if node is not None and not node.empty() and not node.isNone():
            if not node.isMap() and not node.isSeq():
                raise FormatError(path, f"field {key!r} must be an OpenCV matrix (!!opencv-matrix)")
            m = node.mat()
            if m is None:
                raise FormatError(path, f"field {key!r} must be an OpenCV matrix (!!opencv-matrix)")
            return np.asarray(m, dtype=np.float64)
    return None


def _node_int(fs, path: Path, name: str) -> int | None:
    node = fs.getNode(name)
    if node is None or node.empty() or node.isNone():
        return None
    if not (node.isInt() or node.isReal()):
        raise FormatError(path, f"field {name!r} must be an integer (pixels)")
    v = node.real()
    if v <= 0 or v != int(v):
        raise FormatError(path, f"field {name!r} must be a positive integer (pixels), got {v}")
    return int(v)


def _folder_unit(folder: Path) -> str | None:
    """The unit in ``calibration/units.txt`` (None without that file)."""
    f = folder / UNITS_FILE
    if not f.is_file():
        return None
    try:
        words = f.read_text(encoding="utf-8").split()
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(f, f"cannot read: {e}") from None
    if len(words) != 1 or words[0] not in _UNITS:
        raise FormatError(f, f"must hold one word, the unit of the calibration files' "
                             f"translations ({', '.join(_UNITS)}), got {' '.join(words)!r}")
    return words[0]


def _check_unit(path: Path, own: str | None, folder: str | None) -> None:
    if own is not None and folder is not None and own != folder:
        raise FormatError(path, f"field 'units' is {own!r} but {UNITS_FILE} says {folder!r}; "
                                f"make them agree")


def _read_bouguet(path: Path, size: tuple[int, int] | None, folder_unit: str | None):
    K, R, t, kc, own_size, own_unit = read_bouguet_file(path, _UNITS, folder_unit or "mm")
    _check_unit(path, own_unit, folder_unit)
    where = f"camera {bouguet_camera_name(path)!r}"
    w, h = own_size or size or (None, None)
    if w is None:
        raise FormatError(path, f"{where}: missing fields 'nx'/'ny' (image size) and no frames "
                                f"to take the size from")
    return _camera(path, where, K, R, t, w, h), _dist(path, where, kc)


def _read_opencv_file(path: Path, size: tuple[int, int] | None, folder_unit: str | None = None):
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:  # a parse error surfaces as SystemError in cv2 4.x
        raise FormatError(path, f"not a readable OpenCV FileStorage file: {e}") from None
    if not fs.isOpened():
        raise FormatError(path, "not a readable OpenCV FileStorage file")
    try:
        K = _node_matrix(fs, path, "camera_matrix", ("K", "cameraMatrix"))
        if K is None:
            raise FormatError(path, "missing field 'camera_matrix' (3x3, pixels)")
        dist = _node_matrix(fs, path, "distortion_coefficients", ("dist_coeffs", "distCoeffs", "D"))
        R = _node_matrix(fs, path, "R", ("rvec",))
        if R is None:
            raise FormatError(path, "missing field 'R' (3x3 rotation or 3x1 Rodrigues vector)")
        T = _node_matrix(fs, path, "T", ("tvec", "t"))
        if T is None:
            raise FormatError(path, "missing field 'T' (3x1 translation)")
        units = fs.getNode("units")
        own = None if units is None or units.empty() or units.isNone() else units.string()
        unit = own or folder_unit or "m"
        if unit not in _UNITS:
            raise FormatError(path, f"field 'units' must be one of {sorted(_UNITS)}, got {unit!r}")
        _check_unit(path, own, folder_unit)
        w, h = _node_int(fs, path, "image_width"), _node_int(fs, path, "image_height")
    finally:
        fs.release()
    if R.shape in ((3, 1), (1, 3), (3,)):
        R = _matrix(path, "calibration", "R", R, ((3, 1), (1, 3), (3,)), "3x3 or 3x1")
        R = cv2.Rodrigues(R.reshape(3, 1))[0]
    T = _matrix(path, "calibration", "T", T, ((3, 1), (1, 3), (3,)), "3x1 (translation)")
    if (w is None) != (h is None):
        raise FormatError(path, "give both 'image_width' and 'image_height' or neither")
    if w is None:
        if size is None:
            raise FormatError(path, "missing fields 'image_width'/'image_height' and no frames "
                                    "to take the size from")
        w, h = size
    cam = _camera(path, "calibration", K, R, T.reshape(3) * _UNITS[unit], w, h)
    return cam, None if dist is None else _dist(path, "calibration", dist)


def _calibration_name(p: Path) -> str:
    return bouguet_camera_name(p) if p.suffix.lower() == _BOUGUET_SUFFIX else p.stem


def read_opencv_calibration(folder: str | Path, sizes: dict[str, tuple[int, int]] | None = None
                            ) -> CameraCalibration:
    """Read ``calibration/``: one file per camera, sorted by camera name — OpenCV
    ``<name>.yml|.yaml|.xml`` or calibration toolbox ``<name>.m`` / ``Calib_Results_<name>.m``.

    Args:
        folder: the calibration folder.
        sizes: ``{name: (width, height)}`` for files without an image size.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FormatError(folder, "missing calibration folder")
    files = sorted((p for p in folder.iterdir()
                    if p.suffix.lower() in (*_OPENCV_SUFFIXES, _BOUGUET_SUFFIX)),
                   key=lambda p: (_calibration_name(p), p.name))
    if not files:
        raise FormatError(folder, "holds no OpenCV calibration file (*.yml, *.yaml, *.xml) "
                                  "nor calibration toolbox file (*.m)")
    names = [_calibration_name(p) for p in files]
    _check_names(folder, names)
    unit = _folder_unit(folder)
    cams, dists = [], []
    for p, n in zip(files, names, strict=True):
        read = _read_bouguet if p.suffix.lower() == _BOUGUET_SUFFIX else _read_opencv_file
        c, d = read(p, (sizes or {}).get(n), unit)
        cams.append(c)
        dists.append(d)
    return CameraCalibration(tuple(names), CameraRig.from_cameras(cams), tuple(dists), folder)


def read_calibration(directory: str | Path, sizes: dict[str, tuple[int, int]] | None = None
                     ) -> CameraCalibration:
    """The calibration of a recording folder: ``cameras.json`` if present, else ``calibration/``."""
    d = Path(directory)
    if (d / "cameras.json").is_file():
        return read_cameras_json(d / "cameras.json")
    if (d / CALIBRATION_DIR).is_dir():
        return read_opencv_calibration(d / CALIBRATION_DIR, sizes)
    raise FormatError(d, f"no camera calibration: expected cameras.json or a {CALIBRATION_DIR}/ "
                         f"folder of OpenCV files")


def write_cameras_json(path: str | Path, rig: CameraRig, names=None, dist=None,
                       units: str | None = None) -> Path:
    """Write ``cameras.json`` for ``rig`` (names default ``camNN``; ``dist``: C lists or None).

    ``units`` (``"m"``, ``"cm"``, ``"mm"``) writes the object form ``{"units", "cameras"}``
    with every ``t`` in that unit; None (default) the plain list in metres.
    """
    path = Path(path)
    if units is not None and units not in _UNITS:
        raise ValueError(f"units must be one of {sorted(_UNITS)}, got {units!r}")
    names = names or [f"cam{i:02d}" for i in range(len(rig))]
    out = []
    for i, cam in enumerate(rig.to_list()):
        e = {"name": names[i], **cam}
        if units is not None:
            e["t"] = [float(v) / _UNITS[units] for v in np.asarray(e["t"], np.float64).reshape(-1)]
        if dist is not None and dist[i] is not None:
            e["dist"] = [float(v) for v in np.asarray(dist[i]).reshape(-1)]
        out.append(e)
    doc = out if units is None else {"units": units, "cameras": out}
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def write_opencv_calibration(folder: str | Path, rig: CameraRig, names=None, dist=None) -> Path:
    """Write one ``<name>.yml`` (cv2.FileStorage) per camera of ``rig`` into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [f"cam{i:02d}" for i in range(len(rig))]
    for i in range(len(rig)):
        fs = cv2.FileStorage(str(folder / f"{names[i]}.yml"), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", int(rig.widths[i]))
        fs.write("image_height", int(rig.heights[i]))
        fs.write("camera_matrix", rig.K[i].detach().double().cpu().numpy())
        d = np.zeros(5) if dist is None or dist[i] is None else np.asarray(dist[i], np.float64)
        fs.write("distortion_coefficients", d.reshape(1, -1))
        fs.write("R", rig.R[i].detach().double().cpu().numpy())
        fs.write("T", rig.t[i].detach().double().cpu().numpy().reshape(3, 1))
        fs.write("units", "m")
        fs.release()
    return folder


def undistort_maps(K: np.ndarray, dist: np.ndarray, size: tuple[int, int]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps ``(H, W)`` float32 that undistort a ``(width, height)`` frame onto ``K``.

    The undistorted frame is the pinhole image of the same camera ``K[R|t]``: pixel
    ``(u, v)`` of it samples the raw frame where OpenCV's distortion model puts that
    ray (``cv2.initUndistortRectifyMap`` with ``newCameraMatrix = K``). OpenCV drops the
    skew ``s = K[0, 1]`` of the distorting camera (as ``cv2.projectPoints`` does); it is
    added back, so the raw pixel is ``u = fx x_d + s y_d + cx, v = fy y_d + cy`` (the
    calibration toolbox's ``alpha_c`` model, ``s = alpha_c fx``).
    """
    K = np.asarray(K, np.float64)
    m1, m2 = cv2.initUndistortRectifyMap(K, np.asarray(dist, np.float64), None, K,
                                         tuple(int(s) for s in size), cv2.CV_32FC1)
    if K[0, 1] != 0:  # y_d = (v_raw - cy) / fy
        m1 = (m1 + K[0, 1] * (m2.astype(np.float64) - K[1, 2]) / K[1, 1]).astype(np.float32)
    return m1, m2
