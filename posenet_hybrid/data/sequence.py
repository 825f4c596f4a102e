"""On-disk format of a synthetic benchmark sequence and its loader (``../shared/BENCHMARK.md``).

One directory per sequence::

    meta.json             fps, frames, suite, source file, seed, rigs, benchmark_version = 1,
                          image size, camera–IMU offset (frames), noise settings, ...
    cameras.json          the calibration GIVEN TO THE TRACKER: a list of {K, R, t, width,
                          height} (CameraRig.to_list; perturbed outdoors)
    cameras_true.json     the cameras the images were rendered with
    silhouettes.npz       "packed": np.packbits of the bool (T, C, H, W) masks along W,
                          "shape": (T, C, H, W); compressed
    imu.npz               tracking sensors (IMUData.save): quats (T, S, 4) (w, x, y, z),
                          accel (T, S, 3) m/s², names (S,), fps
    validation_imu.npz    validation sensors, same layout (outdoor suite only)
    ground_truth.npz      poses (T, D), joints (T, J, 3), bone_rotations (T, n_bones, 3, 3),
                          sensor_quats (T, S_all, 4) noise-free R_TS of all sensors (tracking
                          then validation) on the video clock, sensor_names (S_all,),
                          R_BS (S_all, 3, 3) true mountings, rest_positions (J, 3),
                          joint_names (J,)
    images/camXX/NNNNNN.png   RGB colour frames, only when generated with images

Frames are on the video clock: ``ground_truth.poses[t]`` is the body in every
camera's frame ``t``. The IMU streams may be shifted: ``imu.quats[t]`` was
measured at video frame ``t − meta["camera_imu_offset_frames"]`` (BENCHMARK.md:
0 indoors, 1 outdoors), on top of the sensors' own latency. Units: metres,
radians, m/s²; quaternions (w, x, y, z); rotations act on column vectors.

Every reader validates and raises :class:`~posenet_hybrid.errors.FormatError`
naming the file and the field on a missing file or field, a wrong shape or
dtype, or NaN/inf where none is allowed (IMU dropouts — whole NaN samples — are
allowed in the IMU streams only).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from .._npz import load_npz
from ..body.presets import thesis31
from ..errors import ConfigError, FormatError, PosenetError, ShapeError
from ..geometry.camera import CameraRig
from ..sensors.imu import IMUData, IMURig
from .types import Sequence

__all__ = ["BENCHMARK_VERSION", "GroundTruth", "ImageStack", "SyntheticSequence",
           "read_npz", "read_json", "without_truth"]

BENCHMARK_VERSION = 2
"""Newest version of the benchmark protocol (BENCHMARK.md); versions 1 and 2 are written and read."""
BENCHMARK_VERSIONS = (1, 2)
SUITES = ("indoor", "outdoor")
_META_FIELDS = {"benchmark_version": int, "suite": str, "fps": (int, float), "frames": int,
                "seed": int, "source": str, "image_size": list, "n_cameras": int,
                "camera_imu_offset_frames": int, "rig": dict, "images": bool}


# --------------------------------------------------------------------------- file helpers
def read_json(path: Path):
    """Parse a JSON file; FormatError naming it when it is missing or invalid."""
    if not path.is_file():
        raise FormatError(path, "missing file")
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FormatError(path, f"not valid JSON: {e}") from None


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` (no pickles); FormatError naming it when missing or unreadable."""
    return load_npz(path)


def _field(path: Path, data: dict, name: str, shape: tuple, kind: str, finite: bool = True
           ) -> np.ndarray:
    """``data[name]`` checked: present, dtype kind (``"f"`` float, ``"u"`` uint8, ``"U"`` str),
    shape (``None`` = any size), finite values."""
    if name not in data:
        raise FormatError(path, f"missing field {name!r} (have {sorted(data)})")
    a = data[name]
    if kind == "f" and not np.issubdtype(a.dtype, np.floating):
        raise FormatError(path, f"field {name!r} must be floating point, got {a.dtype}")
    if kind == "u" and a.dtype != np.uint8:
        raise FormatError(path, f"field {name!r} must be uint8, got {a.dtype}")
    if kind == "i" and not np.issubdtype(a.dtype, np.integer):
        raise FormatError(path, f"field {name!r} must be integer, got {a.dtype}")
    if kind == "U" and a.dtype.kind != "U":
        raise FormatError(path, f"field {name!r} must be strings, got {a.dtype}")
    if len(a.shape) != len(shape) or any(s is not None and s != d for s, d in
                                         zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise FormatError(path, f"field {name!r} must have shape {want}, got {a.shape}")
    if finite and kind == "f" and not np.isfinite(a).all():
        raise FormatError(path, f"field {name!r} has NaN or infinite values")
    return a


# --------------------------------------------------------------------------- parts
@dataclass
class GroundTruth:
    """Noise-free truth of a sequence, on the video clock (float64).

    Attributes:
        poses: ``(T, D)`` pose vectors (root twist, joint angles; Eq. 2.54).
        joints: ``(T, J, 3)`` joint positions (metres), ``skeleton.joint_names`` order.
        bone_rotations: ``(T, n_bones, 3, 3)`` world bone rotations ``R_TB``.
        sensor_quats: ``(T, S, 4)`` (w, x, y, z) true sensor orientations
            ``R_TS = R_TB R_BS`` (Eq. 4.9) of all sensors, tracking then validation.
        sensor_names: ``S`` names, same order.
        R_BS: ``(S, 3, 3)`` true sensor-to-bone mountings.
        rest_positions: ``(J, 3)`` the subject's rest joint positions (metres).
        radius_scale: ``(n_bones,)`` factors of the subject's part radii on top of the template
            primitives (:class:`~posenet_hybrid.body.mesh.BodyMesh`'s ``shape``; 1 in version 1).
    """

    poses: torch.Tensor
    joints: torch.Tensor
    bone_rotations: torch.Tensor
    sensor_quats: torch.Tensor
    sensor_names: tuple[str, ...]
    R_BS: torch.Tensor
    rest_positions: torch.Tensor
    radius_scale: torch.Tensor | None = None

    def __post_init__(self):
        if self.radius_scale is None:
            self.radius_scale = torch.ones(thesis31().n_bones, dtype=torch.float64)

    def save(self, path: Path) -> None:
        """Write ``ground_truth.npz`` (compressed)."""
        base = thesis31()
        arrays = {k: getattr(self, k).detach().cpu().double().numpy()
                  for k in ("poses", "joints", "bone_rotations", "sensor_quats", "R_BS",
                            "rest_positions", "radius_scale")}
        with open(path, "wb") as f:
            np.savez_compressed(f, **arrays, sensor_names=np.array(self.sensor_names, dtype=str),
                                joint_names=np.array(base.joint_names, dtype=str))

    @classmethod
    def load(cls, path: Path, frames: int | None = None) -> GroundTruth:
        """Read and validate ``ground_truth.npz`` (shapes against thesis31, finite values)."""
        d = read_npz(path)
        base = thesis31()
        J, nb, D = base.n_joints, base.n_bones, base.pose_dim
        names = _field(path, d, "joint_names", (J,), "U")
        if tuple(names.tolist()) != base.joint_names:
            raise FormatError(path, "field 'joint_names' does not list the thesis31 joints")
        poses = _field(path, d, "poses", (frames, D), "f")
        T = poses.shape[0]
        sn = _field(path, d, "sensor_names", (None,), "U")
        S = sn.shape[0]
        arrays = {"poses": poses,
                  "joints": _field(path, d, "joints", (T, J, 3), "f"),
                  "bone_rotations": _field(path, d, "bone_rotations", (T, nb, 3, 3), "f"),
                  "sensor_quats": _field(path, d, "sensor_quats", (T, S, 4), "f"),
                  "R_BS": _field(path, d, "R_BS", (S, 3, 3), "f"),
                  "rest_positions": _field(path, d, "rest_positions", (J, 3), "f")}
        if "radius_scale" in d:  # written since benchmark version 2; older files: all 1
            arrays["radius_scale"] = _field(path, d, "radius_scale", (nb,), "f")
            if not (arrays["radius_scale"] > 0).all():
                raise FormatError(path, "field 'radius_scale' must be positive")
        norm = np.linalg.norm(arrays["sensor_quats"], axis=-1)
        if S and np.abs(norm - 1).max() > 1e-6:
            raise FormatError(path, "field 'sensor_quats' holds non-unit quaternions")
        return cls(**{k: torch.from_numpy(v.astype(np.float64)) for k, v in arrays.items()},
                   sensor_names=tuple(str(n) for n in sn))


class ImageStack:
    """Colour frames of a sequence: ``stack[t] -> (C, H, W, 3)`` uint8 RGB numpy array.

    Frames come from a function ``frame_fn(t)``: an array in memory
    (:meth:`from_array`), PNG files read lazily from ``images/camXX/NNNNNN.png``
    (:meth:`from_dir`; a missing or mis-sized PNG raises :class:`FormatError`
    naming it when that frame is read), or a renderer (the generator renders
    each frame when it is asked for, so long sequences need no memory for images).

    Args:
        frame_fn: ``t -> (C, H, W, 3)`` uint8 for ``0 <= t < T``.
        shape: ``(T, C, H, W)``.
        root: the folder the frames are read from, if any.
    """

    def __init__(self, frame_fn, shape: tuple[int, int, int, int], root: Path | None = None):
        self._frame = frame_fn
        self.shape = tuple(int(s) for s in shape)
        if len(self.shape) != 4 or min(self.shape) < 1:
            raise ShapeError(f"ImageStack shape must be (T, C, H, W), got {shape}")
        self.root = None if root is None else Path(root)

    @classmethod
    def from_array(cls, array) -> ImageStack:
        """Frames held in memory, ``(T, C, H, W, 3)`` uint8."""
        a = np.asarray(array)
        if a.ndim != 5 or a.shape[-1] != 3 or a.dtype != np.uint8:
            raise ShapeError(f"images must be uint8 (T, C, H, W, 3), got {a.dtype} {a.shape}")
        return cls(lambda t: a[t], a.shape[:4])

    @classmethod
    def from_dir(cls, root: Path, shape: tuple[int, int, int, int]) -> ImageStack:
        """Lazy frames under ``root/camXX``; checks the folders and the PNG count now."""
        T, C, H, W = shape
        root = Path(root)
        for c in range(C):
            d = root / f"cam{c:02d}"
            if not d.is_dir():
                raise FormatError(d, "missing image folder")
            n = len(list(d.glob("*.png")))
            if n != T:
                raise FormatError(d, f"expected {T} PNG frames, found {n}")

        def read(t: int) -> np.ndarray:
            out = np.empty((C, H, W, 3), dtype=np.uint8)
            for c in range(C):
                p = root / f"cam{c:02d}" / f"{t:06d}.png"
                img = cv2.imread(str(p), cv2.IMREAD_COLOR) if p.is_file() else None
                if img is None:
                    raise FormatError(p, "missing or unreadable PNG frame")
                if img.shape != (H, W, 3):
                    raise FormatError(p, f"frame must be {W}x{H} RGB, got shape {img.shape}")
                out[c] = img[..., ::-1]
            return out

        return cls(read, shape, root)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, t: int) -> np.ndarray:
        T, C, H, W = self.shape
        t = int(t)
        if not -T <= t < T:
            raise IndexError(f"frame {t} out of range for {T} frames")
        out = np.asarray(self._frame(t % T))
        if out.shape != (C, H, W, 3) or out.dtype != np.uint8:
            raise ShapeError(f"frame {t % T} must be uint8 ({C}, {H}, {W}, 3), got {out.dtype} "
                             f"{out.shape}")
        return out

    def array(self) -> np.ndarray:
        """All frames, ``(T, C, H, W, 3)`` uint8."""
        return np.stack([self[t] for t in range(len(self))])

    def write(self, root: Path) -> None:
        """Write ``root/camXX/NNNNNN.png`` (lossless RGB)."""
        T, C = self.shape[:2]
        for c in range(C):
            (root / f"cam{c:02d}").mkdir(parents=True, exist_ok=True)
        for t in range(T):
            frame = self[t]
            for c in range(C):
                p = root / f"cam{c:02d}" / f"{t:06d}.png"
                if not cv2.imwrite(str(p), np.ascontiguousarray(frame[c][..., ::-1])):
                    raise OSError(f"cannot write {p}")


# --------------------------------------------------------------------------- the sequence
@dataclass(kw_only=True)
class SyntheticSequence(Sequence):
    """One sequence of the synthetic indoor/outdoor benchmark (BENCHMARK.md): a :class:`Sequence`
    plus what only a synthetic scene has.

    Attributes (besides those of :class:`Sequence`):
        cameras: the calibration given to the tracker (perturbed outdoors).
        cameras_true: the cameras used to render.
        silhouettes: ``(T, C, H, W)`` bool tensor (noisy outdoors).
        imu: tracking sensors (:class:`IMUData`, measured quaternions (w, x, y, z),
            accelerations; no truth).
        validation_imu: validation sensors (outdoor) or None.
        ground_truth: :class:`GroundTruth`, for the evaluation only (trackers get
            :meth:`Sequence.observed`).
        start_pose: what the tracker is given for frame 0: in benchmark version 1 the
            truth of frame 0 (BENCHMARK.md), the default when it is not given.
        meta: the ``meta.json`` content.
        skeleton: thesis31 with the subject's rest positions.
        rig: the :class:`IMURig` (tracking and validation sensors).
    """

    cameras_true: CameraRig
    ground_truth: GroundTruth

    def __post_init__(self):
        if self.start_pose is None and int(self.meta.get("benchmark_version", 1)) == 1:
            self.start_pose = self.ground_truth.poses[0]
        super().__post_init__()

    # ------------------------------------------------------------------ save
    def save(self, directory: str | Path) -> Path:
        """Write the sequence into ``directory`` (created if needed); returns it.

        Existing files of the format are overwritten; an existing ``images/``
        folder is left alone when there are no images (``meta.json`` then says
        ``"images": false`` and the loader ignores it).
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = dict(self.meta)
        meta["images"] = self.images is not None
        (d / "meta.json").write_text(json.dumps(meta, indent=2, allow_nan=False) + "\n")
        (d / "cameras.json").write_text(json.dumps(self.cameras.to_list()) + "\n")
        (d / "cameras_true.json").write_text(json.dumps(self.cameras_true.to_list()) + "\n")
        sil = self.silhouettes.detach().cpu().numpy().astype(bool)
        with open(d / "silhouettes.npz", "wb") as f:
            np.savez_compressed(f, packed=np.packbits(sil, axis=-1),
                                shape=np.array(sil.shape, dtype=np.int64))
        without_truth(self.imu).save(d / "imu.npz")
        if self.validation_imu is not None:
            without_truth(self.validation_imu).save(d / "validation_imu.npz")
        self.ground_truth.save(d / "ground_truth.npz")
        if int(meta["benchmark_version"]) >= 2:
            (d / "start_pose.json").write_text(json.dumps({"pose": self.start_pose.tolist()}) + "\n")
        if self.images is not None:
            self.images.write(d / "images")
        return d

    # ------------------------------------------------------------------ load
    @classmethod
    def load(cls, directory: str | Path) -> SyntheticSequence:
        """Read and validate a sequence directory written by :meth:`save`.

        Raises:
            FormatError: naming the file and field, on a missing file or field,
                a benchmark version other than 1, inconsistent frame/camera/sensor
                counts, wrong shapes or dtypes, or NaN where not allowed.
        """
        d = Path(directory)
        if not d.is_dir():
            raise FormatError(d, "not a sequence directory")
        meta = _check_meta(d / "meta.json")
        T, C = meta["frames"], meta["n_cameras"]
        W, H = meta["image_size"]
        cams = _read_rig(d / "cameras.json", C, W, H)
        cams_true = _read_rig(d / "cameras_true.json", C, W, H)
        p = d / "silhouettes.npz"
        z = read_npz(p)
        shape = _field(p, z, "shape", (4,), "i", finite=False)
        if tuple(shape.tolist()) != (T, C, H, W):
            raise FormatError(p, f"field 'shape' is {tuple(shape.tolist())}, meta.json says "
                                 f"{(T, C, H, W)}")
        packed = _field(p, z, "packed", (T, C, H, (W + 7) // 8), "u")
        sil = torch.from_numpy(np.unpackbits(packed, axis=-1, count=W).astype(bool))
        try:
            rig = IMURig.from_dict(meta["rig"].get("imu"))
        except (ConfigError, AttributeError) as e:
            raise FormatError(d / "meta.json", f"field 'rig.imu': {e}") from None
        imu = _read_imu(d / "imu.npz", T, meta["fps"], rig.names("tracking"))
        val = None
        if rig.validation:
            val = _read_imu(d / "validation_imu.npz", T, meta["fps"], rig.names("validation"))
        gt = GroundTruth.load(d / "ground_truth.npz", T)
        if gt.sensor_names != rig.names("all"):
            raise FormatError(d / "ground_truth.npz",
                              f"field 'sensor_names' is {list(gt.sensor_names)}, meta.json's "
                              f"rig has {list(rig.names('all'))}")
        start = None
        if meta["benchmark_version"] == 1:  # the tracker gets the subject's body (and the truth at 0)
            try:
                skel = thesis31().with_rest_positions(gt.rest_positions, name="thesis31_subject")
            except ShapeError as e:
                raise FormatError(d / "ground_truth.npz", f"field 'rest_positions': {e}") from None
            radius = None
        else:  # version 2: the template body and an approximate start pose only
            skel, radius = thesis31(), None
            p = d / "start_pose.json"
            sp = read_json(p)
            if not isinstance(sp, dict) or "pose" not in sp:
                raise FormatError(p, "must hold {\"pose\": [31 numbers]}")
            start = np.asarray(sp["pose"], dtype=np.float64)
            if start.shape != (skel.pose_dim,) or not np.isfinite(start).all():
                raise FormatError(p, f"field 'pose' must be {skel.pose_dim} finite numbers")
            start = torch.from_numpy(start)
        images = ImageStack.from_dir(d / "images", (T, C, H, W)) if meta["images"] else None
        return cls(cameras=cams, cameras_true=cams_true, silhouettes=sil, images=images, imu=imu,
                   validation_imu=val, ground_truth=gt, fps=float(meta["fps"]), meta=meta,
                   skeleton=skel, rig=rig, path=d, start_pose=start, radius_scale=radius)


def without_truth(imu: IMUData) -> IMUData:
    """The stream as a tracker sees it: ``imu`` without ``truth`` and ``R_BS_true``."""
    return IMUData(imu.quats, imu.accel, imu.fps, imu.names)


def _check_meta(path: Path) -> dict:
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise FormatError(path, "must hold a JSON object")
    for k, typ in _META_FIELDS.items():
        if k not in meta:
            raise FormatError(path, f"missing field {k!r}")
        v = meta[k]
        if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
            raise FormatError(path, f"field {k!r} has the wrong type ({type(v).__name__})")
    if meta["benchmark_version"] not in BENCHMARK_VERSIONS:
        raise FormatError(path, f"field 'benchmark_version' is {meta['benchmark_version']}; "
                                f"this reader knows versions {BENCHMARK_VERSIONS}")
    if meta["suite"] not in SUITES:
        raise FormatError(path, f"field 'suite' must be one of {SUITES}, got {meta['suite']!r}")
    if not (math.isfinite(meta["fps"]) and meta["fps"] > 0):
        raise FormatError(path, f"field 'fps' must be positive, got {meta['fps']}")
    for k in ("frames", "n_cameras"):
        if meta[k] < 1:
            raise FormatError(path, f"field {k!r} must be >= 1, got {meta[k]}")
    size = meta["image_size"]
    if len(size) != 2 or not all(isinstance(s, int) and s > 0 for s in size):
        raise FormatError(path, f"field 'image_size' must be [width, height], got {size}")
    return meta


def _read_rig(path: Path, C: int, W: int, H: int) -> CameraRig:
    rig = CameraRig.from_list(read_json(path), path)
    if len(rig) != C:
        raise FormatError(path, f"has {len(rig)} cameras, meta.json says {C}")
    if set(rig.widths) != {W} or set(rig.heights) != {H}:
        raise FormatError(path, f"camera sizes {list(zip(rig.widths, rig.heights, strict=True))} "
                                f"differ from meta.json's image_size {[W, H]}")
    return rig


def _read_imu(path: Path, T: int, fps: float, names: tuple[str, ...]) -> IMUData:
    if not path.is_file():
        raise FormatError(path, "missing file")
    try:
        imu = IMUData.load(path)
    except FormatError:
        raise
    except PosenetError as e:
        raise FormatError(path, str(e)) from None
    if imu.quats.shape[0] != T:
        raise FormatError(path, f"field 'quats' has {imu.quats.shape[0]} frames, meta.json "
                                f"says {T}")
    if imu.names != names:
        raise FormatError(path, f"field 'names' is {list(imu.names)}, expected {list(names)}")
    if abs(imu.fps - fps) > 1e-9 * fps:
        raise FormatError(path, f"field 'fps' is {imu.fps}, meta.json says {fps}")
    return imu
