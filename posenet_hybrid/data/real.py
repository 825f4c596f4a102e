"""Tracking a user's own recording: the on-disk layout, its loader and a worked example.

One folder per recording (``C`` calibrated cameras, ``T`` video frames, IMUs optional)::

    cameras.json          list of {name?, K (3x3 px), R (3x3), t (3, m), width, height, dist?},
                          or {"units": "m" | "cm" | "mm", "cameras": [that list]}
      or calibration/     one file per camera: OpenCV FileStorage (<name>.yml|.yaml|.xml) or
                          Caltech/Bouguet toolbox (<name>.m, Calib_Results_<name>.m; mm)
    silhouettes/<name>/*.png|bmp|jpg|jpeg|tif|tiff    binary masks, one per frame (natural
                          order, one format per folder; optional clean-up: clean_masks)
      or images/<name>/*.png|jpg      raw frames + background/<name>.png (background subtraction)
    imu.json + imu.csv    optional: the sensor table (fps, bone and role of each sensor)
                          and the samples (frame or time_s, sensor, qw, qx, qy, qz[, ax, ay, az])
    start_pose.npy | start_pose.json | start_pose.bvh      the pose at frame 0
    body.json             optional: the subject's height, bone lengths or rest positions

The details of each part and their checks are in :mod:`.real_cameras` (and
:mod:`.real_bouguet`), :mod:`.real_frames`, :mod:`.real_imu` and :mod:`.real_body`;
:mod:`.real_checks` checks them against each other (masks empty in every frame or all
foreground, a start pose that does not project onto the silhouettes, a camera inside the
person). A one-frame recording (``T = 1``) is a still image. Conventions as in the
rest of the package: OpenCV world→camera cameras ``p_c = R p_w + t`` (metres,
pixels), the calibration's world frame is the tracker's (z up, as thesis31),
quaternions (w, x, y, z), radians.

:func:`load_real_sequence` returns a :class:`RealSequence` with the attributes the
trackers read (a :class:`~.types.Sequence`: ``skeleton``, ``cameras``, ``rig``,
``silhouettes``, ``imu``, ``fps``, ``start_pose``; no ground truth). :func:`load_sequence`
reads either kind of folder (``meta.json``: a synthetic benchmark sequence).
:func:`write_real_example` writes a small recording in this layout from a
procedural synthetic sequence; :func:`export_real` writes any
:class:`~.sequence.SyntheticSequence` in it; ``posenet-hybrid example-recording DIR``
runs :func:`write_real_example` from the shell (:mod:`posenet_hybrid.cli.real_example`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError, FormatError
from ..sensors.imu import IMUData
from .real_body import (
    START_POSE_FILES,
    read_body,
    read_radius_scale,
    read_start_pose,
    start_pose_is_exact,
    write_body_json,
)
from .real_cameras import (
    CALIBRATION_DIR,
    CameraCalibration,
    read_calibration,
    write_cameras_json,
    write_opencv_calibration,
)
from .real_checks import check_recording
from .real_frames import (
    MASK_FORMATS,
    BackgroundSettings,
    MaskCleanup,
    frame_size,
    list_frames,
    read_silhouettes,
    write_masks,
)
from .real_imu import read_imu_csv, read_imu_table, write_imu_files
from .sequence import SyntheticSequence
from .types import Sequence

__all__ = ["RealSequence", "load_real_sequence", "load_sequence", "sequence_kind",
           "find_sequences", "export_real", "write_real_example", "BackgroundSettings",
           "MaskCleanup"]


@dataclass(kw_only=True)
class RealSequence(Sequence):
    """A user's recording: a :class:`Sequence` (no ground truth) plus its calibration details.

    Attributes (besides those of :class:`Sequence`):
        cameras: the calibration (:class:`CameraRig`, float32), ``C`` cameras.
        silhouettes: ``(T, C, H, W)`` bool masks (undistorted where a camera has distortion).
        images: :class:`ImageStack` of the raw (undistorted) colour frames, or None.
        imu: tracking sensors (:class:`IMUData`: ``quats (T, S, 4)`` (w, x, y, z) ``R_TS``,
            NaN rows for dropouts; ``accel (T, S, 3)`` m/s², NaN where not recorded), or None.
        validation_imu: validation sensors, same layout, or None (the evaluation compares the
            tracked body with them, ``evaluation.runner``).
        start_pose: ``(D,)`` float64 pose of frame 0 from ``start_pose.*``.
        camera_names: ``C`` names (the frame folders).
        distortion: per camera the OpenCV distortion coefficients that were removed, or None.
    """

    camera_names: tuple[str, ...] = ()
    distortion: tuple[np.ndarray | None, ...] = ()


def _frame_sizes(d: Path) -> dict[str, tuple[int, int]]:
    """``{camera name: (width, height)}`` of the first frame in each frame folder (for OpenCV
    calibration files without an image size)."""
    out = {}
    for sub, exts in (("silhouettes", MASK_FORMATS), ("images", (".png", ".jpg", ".jpeg"))):
        root = d / sub
        if root.is_dir():
            for cam in sorted(p for p in root.iterdir() if p.is_dir()):
                try:
                    out.setdefault(cam.name, frame_size(list_frames(cam, exts)[0]))
                except FormatError:
                    continue
    return out


def load_real_sequence(directory: str | Path, *, fps: float | None = None, bvh_frame: int = 0,
                       bvh_scale: float = 1.0, background: BackgroundSettings | None = None,
                       clean_masks: bool | MaskCleanup = False) -> RealSequence:
    """Read and validate a recording folder (layout in the module docstring).

    Args:
        directory: the recording.
        fps: video frame rate; needed only without ``imu.json`` (which holds it) and must
            agree with it otherwise.
        bvh_frame: frame of ``start_pose.bvh`` used as the start pose.
        bvh_scale: metres per BVH unit (retargeted non-thesis31 BVH files; CMU: 0.056444).
        background: settings of the background subtraction of ``images/``.
        clean_masks: remove speckles and fill small holes of the masks (True: the defaults of
            :class:`~.real_frames.MaskCleanup`, or a MaskCleanup); off by default.

    Returns:
        A :class:`RealSequence`.

    Raises:
        FormatError: naming the file, the camera/sensor/line/field and what was expected,
            for every missing or malformed part, and for the consistency checks of
            :mod:`.real_checks` (empty or all-foreground masks, a start pose that does not
            project onto the silhouettes, a camera inside the person).
    """
    d = Path(directory)
    if not d.is_dir():
        raise FormatError(d, "not a recording folder")
    calib: CameraCalibration = read_calibration(d, _frame_sizes(d))
    sil, images, source = read_silhouettes(d, calib, background, clean_masks)
    T = sil.shape[0]
    skeleton = read_body(d, bvh_scale)
    has_start = any((d / n).is_file() for n in START_POSE_FILES)
    start = read_start_pose(d, skeleton, bvh_frame, bvh_scale) if has_start else None
    imu = val = rig = None
    meta = {"kind": "real", "calibration": calib.source.name, "silhouettes": source,
            "camera_imu_offset_frames": 0, "frames": T, "n_cameras": len(calib.names),
            "image_size": [calib.rig.widths[0], calib.rig.heights[0]],
            "body": {"skinning": True, "given": (d / "body.json").is_file()},
            "start_pose": ("exact" if start_pose_is_exact(d) else "approximate") if has_start else "none"}
    if (d / "imu.json").is_file() or (d / "imu.csv").is_file():
        table = read_imu_table(d / "imu.json", skeleton)
        if fps is not None and abs(fps - table.fps) > 1e-9 * table.fps:
            raise FormatError(d / "imu.json", f"field 'fps' is {table.fps}, but fps={fps} was given")
        imu, val = read_imu_csv(d / "imu.csv", table, T)
        rig, fps = table.rig, table.fps
        meta["camera_imu_offset_frames"] = table.camera_imu_offset_frames
    elif fps is None:
        raise ConfigError(f"{d}: no imu.json to take the frame rate from; pass fps= "
                          f"(posenet-hybrid track --fps)")
    elif not (np.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps must be positive, got {fps}")
    meta["fps"] = float(fps)
    meta["clean_masks"] = bool(clean_masks)
    check_recording(d, calib, sil, source, skeleton, start)
    return RealSequence(cameras=calib.rig, silhouettes=sil, images=images, imu=imu,
                        validation_imu=val, rig=rig, skeleton=skeleton, start_pose=start,
                        fps=float(fps), camera_names=calib.names, distortion=calib.dist, meta=meta,
                        path=d, radius_scale=read_radius_scale(d))


def sequence_kind(directory: str | Path) -> str | None:
    """``"synthetic"`` (``meta.json``), ``"real"`` (``cameras.json`` or ``calibration/``) or None."""
    d = Path(directory)
    if (d / "meta.json").is_file():
        return "synthetic"
    if (d / "cameras.json").is_file() or (d / CALIBRATION_DIR).is_dir():
        return "real"
    return None


def load_sequence(directory: str | Path, **kwargs) -> SyntheticSequence | RealSequence:
    """A synthetic benchmark sequence or a recording, by what the folder holds.

    ``kwargs`` go to :func:`load_real_sequence` (ignored for synthetic sequences).
    """
    kind = sequence_kind(directory)
    if kind == "synthetic":
        return SyntheticSequence.load(directory)
    if kind == "real":
        return load_real_sequence(directory, **kwargs)
    raise FormatError(directory, "not a sequence folder: expected meta.json (synthetic) or "
                                 "cameras.json / calibration/ (a recording)")


def find_sequences(paths) -> list[Path]:
    """Sequence folders of ``paths``: each is a sequence, or a folder whose sub-folders are.

    A folder that is neither is a FormatError; sub-folders are taken in sorted order.
    """
    out: list[Path] = []
    for p in map(Path, paths):
        if sequence_kind(p) is not None:
            out.append(p)
            continue
        if not p.is_dir():
            raise FormatError(p, "no such sequence folder")
        subs = sorted(s for s in p.iterdir() if s.is_dir() and sequence_kind(s) is not None)
        if not subs:
            raise FormatError(p, "is neither a sequence (meta.json, cameras.json or calibration/) "
                                 "nor a folder of sequences")
        out += subs
    return out


# --------------------------------------------------------------------------- writing
def export_real(seq: SyntheticSequence, directory: str | Path, *, images: bool = False,
                calibration: str = "json", imu_column: str = "frame", start_pose: str = "json",
                frames: int | None = None) -> Path:
    """Write a synthetic sequence in the recording layout (what a user would hand in).

    Cameras are the calibration given to the tracker (``seq.cameras``), the IMU
    streams the tracker's (no truth), the start pose the one the sequence gives the
    tracker (``seq.start_pose``; the truth of frame 0 in benchmark version 1) and
    the body the subject's rest positions.

    Args:
        seq: the source sequence.
        directory: output folder (created).
        images: write ``images/`` + ``background/`` (the sequence must have images; the
            backgrounds are re-rendered from the sequence's seed) instead of ``silhouettes/``.
        calibration: ``"json"`` (``cameras.json``) or ``"opencv"`` (``calibration/*.yml``).
        imu_column: ``"frame"`` or ``"time_s"`` in ``imu.csv``.
        start_pose: ``"json"``, ``"npy"`` or ``"bvh"``.
        frames: write only the first ``frames`` frames.
    """
    if calibration not in ("json", "opencv") or start_pose not in ("json", "npy", "bvh"):
        raise ConfigError("calibration must be 'json' or 'opencv', start_pose 'json', 'npy' or 'bvh'")
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    T = seq.n_frames if frames is None else min(int(frames), seq.n_frames)
    names = [f"cam{i:02d}" for i in range(seq.n_cameras)]
    if calibration == "json":
        write_cameras_json(d / "cameras.json", seq.cameras, names)
    else:
        write_opencv_calibration(d / CALIBRATION_DIR, seq.cameras, names)
    if images:
        if seq.images is None:
            raise ConfigError("export_real(images=True) needs a sequence made with images=True")
        from .render import make_background

        W, H = seq.meta["image_size"]
        bg = make_background((W, H), seq.meta["seeds"]["background"], seq.n_cameras)
        import cv2

        (d / "background").mkdir(exist_ok=True)
        for c, n in enumerate(names):
            (d / "images" / n).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(d / "background" / f"{n}.png"), np.ascontiguousarray(bg[c][..., ::-1]))
        for t in range(T):
            frame = seq.images[t]
            for c, n in enumerate(names):
                cv2.imwrite(str(d / "images" / n / f"{t:06d}.png"),
                            np.ascontiguousarray(frame[c][..., ::-1]))
    else:
        write_masks(d / "silhouettes", seq.silhouettes[:T], names)
    cut = lambda s: None if s is None else IMUData(s.quats[:T], s.accel[:T], s.fps, s.names)
    write_imu_files(d, cut(seq.imu), cut(seq.validation_imu), seq.rig, seq.fps, imu_column,
                    camera_imu_offset_frames=seq.camera_imu_offset)
    write_body_json(d / "body.json", seq.skeleton)
    x0 = seq.start_pose
    if start_pose == "json":
        exact = {"exact": True} if seq.meta.get("start_pose") == "exact" else {}
        (d / "start_pose.json").write_text(json.dumps({"pose": x0.tolist(), **exact}) + "\n")
    elif start_pose == "npy":
        np.save(d / "start_pose.npy", x0.numpy())
    else:
        from ..body.formats import write_bvh
        from ..body.motion import Motion

        write_bvh(Motion(seq.skeleton, x0[None], fps=seq.fps, name="start"), d / "start_pose.bvh")
    return d


def write_real_example(directory: str | Path, *, motion: str = "walking", frames: int = 12,
                       suite: str = "indoor", seed: int = 0, images: bool = False,
                       calibration: str = "json", imu_column: str = "frame",
                       start_pose: str = "json") -> SyntheticSequence:
    """Write a small worked example of the recording layout and return its source sequence.

    A procedural ``motion`` (:data:`~.procedural.MOTIONS`) rendered as a synthetic
    ``suite`` sequence (:func:`~.synth.make_sequence`, 40 fps) of ``frames`` frames,
    exported with :func:`export_real` (see it for the other arguments). Compare what
    :func:`load_real_sequence` reads with the returned sequence's arrays; its colour
    images are rendered when read, so ``export_real(seq, other, images=True)`` can
    write the raw-image variant of the same recording.
    """
    from .procedural import procedural_motion
    from .synth import make_sequence

    if not (isinstance(frames, int) and frames >= 1):
        raise ConfigError(f"frames must be a positive integer, got {frames!r}")
    fps = 40.0
    seq = make_sequence(procedural_motion(motion, (frames + 2) / fps, fps), suite, seed=seed,
                        frames=frames, fps=fps, images=True, source=f"procedural:{motion}")
    export_real(seq, directory, images=images, calibration=calibration, imu_column=imu_column,
                start_pose=start_pose)
    return seq
