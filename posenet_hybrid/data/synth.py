"""Synthetic multi-view + IMU benchmark generator: the ``indoor`` and ``outdoor`` suites.

Stand-ins for the thesis' MPI08 studio recordings (ch. 4, §4.5) and its
outdoor recordings (ch. 5, §5.5), with the settings fixed in
``../shared/BENCHMARK.md`` (version 1):

* motion: real mocap retargeted onto ``thesis31`` (subject's proportions),
  resampled to 40 fps; body :class:`~posenet_hybrid.body.mesh.BodyMesh` with
  the subject's bone lengths, posed with linear blend skinning (Eq. 2.60);
* cameras: :func:`~.rigs.indoor_rig` (8 on a 4 m ring, exact calibration) or
  :func:`~.rigs.outdoor_rig` (4 irregular; the tracker gets
  :func:`~.rigs.perturb_calibration`), centred on the motion's mean ground position;
* silhouettes: exact indoors; outdoors corrupted by :mod:`.noise`;
* IMUs: :func:`~posenet_hybrid.sensors.imu.simulate_imu` with
  ``IMURig.thesis_indoor``/``IMUNoise.indoor`` or
  ``IMURig.thesis_outdoor`` (tracking + validation)/``IMUNoise.outdoor``;
* camera–IMU synchronisation: exact indoors; outdoors the IMU stream lags the
  video by one frame (``imu[t]`` measured at video frame ``t − 1``, recorded as
  ``meta["camera_imu_offset_frames"] = 1``), on top of the 25 ms sensor latency;
* colour images (optional): per-part colours, Lambertian shading, a static
  background per camera; outdoors ±25 % global illumination changes.

:func:`make_sequence` builds one :class:`~.sequence.SyntheticSequence` from a
motion; :func:`synthesize` reads mocap files and writes one sequence each (the
``posenet-hybrid synth`` command, :mod:`posenet_hybrid.cli.synth`).
"""

from __future__ import annotations

import math
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import torch
import trimesh

from ..body.formats import motion_source, read_motion
from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..body.motion import Motion
from ..body.pose import heading, upright_pose
from ..body.presets import is_thesis31, thesis31
from ..body.shape import length_groups, radius_groups, shaped_rest, side_less
from ..body.skeleton import Skeleton
from ..errors import ConfigError, ShapeError
from ..geometry import quaternion, se3
from ..sensors.imu import IMUData, IMUNoise, IMURig, simulate_imu
from .noise import (
    SilhouetteNoise,
    apply_illumination,
    corrupt_silhouettes,
    illumination_gains,
    shadow_polygon,
)
from .render import DEFAULT_AMBIENT, DEFAULT_LIGHT, make_background, render_colour, render_silhouettes
from .rigs import indoor_rig, outdoor_rig, perturb_calibration
from .sequence import (
    BENCHMARK_VERSIONS,
    SUITES,
    GroundTruth,
    ImageStack,
    SyntheticSequence,
    without_truth,
)

__all__ = ["SUITE_SETTINGS", "make_sequence", "read_mocap", "synthesize"]

SUITE_SETTINGS = {
    "indoor": {"camera_imu_offset_frames": 0, "perturb": None, "silhouette_noise": False,
               "illumination": 0.0},
    "outdoor": {"camera_imu_offset_frames": 1, "perturb": {"rot_deg": 0.3, "trans_m": 0.015},
                "silhouette_noise": True, "illumination": 0.25},
}
"""Per-suite settings of BENCHMARK.md that live here (cameras in :mod:`.rigs`, IMU noise in
:class:`~posenet_hybrid.sensors.imu.IMUNoise`, silhouette noise in :mod:`.noise`)."""
_STREAMS = ("rig", "perturb", "imu", "silhouettes", "background", "illumination", "sun", "body", "start")


def _version() -> str:
    try:
        return version("posenet-hybrid")
    except PackageNotFoundError:  # pragma: no cover - source checkout without install
        from .. import __version__

        return __version__


def _seeds(seed: int) -> dict[str, int]:
    """Independent sub-seeds (31-bit ints) of every random stream, from one seed."""
    state = np.random.SeedSequence(int(seed)).generate_state(len(_STREAMS), dtype=np.uint32)
    return {k: int(s) >> 1 for k, s in zip(_STREAMS, state, strict=True)}


def _prepare_motion(motion: Motion, fps: float, need: int | None) -> tuple[Motion, float | None]:
    """thesis31 motion at ``fps`` (retargeted if needed); only the first ``need`` frames matter."""
    if need is not None:  # cut the source first: retargeting is the slow step
        n_src = int(math.ceil((need - 1) * motion.fps / fps)) + 2
        motion = motion.slice(0, n_src)
    err = None
    if not is_thesis31(motion.skeleton):
        from ..body.retarget import retarget

        res = retarget(motion)
        motion, err = res.motion, res.mean_error
    if abs(motion.fps - fps) > 1e-6 * fps:
        motion = motion.resample(fps)
    return Motion(motion.skeleton, motion.poses.to(torch.float64), motion.fps, motion.name), err


def _posed_vertices(mesh: BodyMesh, x: torch.Tensor, skinning: bool, batch: int = 64
                    ) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([mesh.posed_vertices(x[s:s + batch], skinning=skinning)
                          for s in range(0, len(x), batch)])


def _visibility(rig, verts: torch.Tensor, batch: int = 32) -> list[float]:
    """Per camera: share of frames in which every vertex is in front of it and inside the image."""
    ok = []
    with torch.no_grad():
        for s in range(0, len(verts), batch):
            ok.append(rig.visible(verts[s:s + batch].to(rig.K.dtype)).all(-1))
    return torch.cat(ok).double().mean(0).tolist()


def subject_body(skeleton: Skeleton, seed: int) -> tuple[Skeleton, dict[str, float], dict]:
    """The subject body of benchmark version 2 (BENCHMARK.md), drawn from ``seed``.

    ``skeleton`` (the template ``thesis31()`` in version 2, so that the subject differs from
    the template the tracker is given by these factors only) with its height scaled by
    U(0.92, 1.08), each bone length further by U(0.95, 1.05) and each body part's radii by
    U(0.75, 1.30), the same on the left and right side; the draws are a
    :class:`~posenet_hybrid.body.shape.BodyShape`.

    Returns:
        ``(skeleton, radius factors {bone: f} for BodyMesh, the draws as a JSON-ready dict)``.
    """
    rng = np.random.default_rng(int(seed))
    s = float(rng.uniform(0.92, 1.08))
    lengths = {g: float(rng.uniform(0.95, 1.05)) for g in length_groups(skeleton)}
    radii = {g: float(rng.uniform(0.75, 1.30)) for g in radius_groups(skeleton)}
    f = torch.tensor([1.0] + [lengths[side_less(n)] for n in skeleton.joint_names[1:]], dtype=torch.float64)
    rest = shaped_rest(skeleton.rest_positions.double(), skeleton.parents,
                       torch.tensor(s, dtype=torch.float64), f)
    sk = skeleton.with_rest_positions(rest, name="thesis31_subject")
    return sk, {b: radii[side_less(b)] for b in sk.bone_names}, {"height_scale": s, "lengths": lengths,
                                                                   "radii": radii}


def rebase_root(poses: torch.Tensor, old: Skeleton, new: Skeleton) -> torch.Tensor:
    """Poses ``(T, D)`` of ``old`` re-expressed for the skeleton ``new``: the same joint angles and
    root orientation, the root joint where it was, moved up or down by the difference of the two
    skeletons' rest root heights above their lowest joint (so the feet stay on the ground)."""
    G = se3.exp(poses[:, :6].double())
    R = G[:, :3, :3]
    q_old, q_new = old.rest_positions[0].double(), new.rest_positions[0].double()
    lift = float((q_new[2] - new.rest_positions[:, 2].min()) - (q_old[2] - old.rest_positions[:, 2].min()))
    G[:, :3, 3] = G[:, :3, 3] + R @ (q_old - q_new) + torch.tensor([0.0, 0.0, lift], dtype=torch.float64)
    out = poses.clone().double()
    out[:, :6] = se3.log(G)
    return out.to(poses.dtype)


def approximate_start(x0: torch.Tensor, root_position: torch.Tensor, seed: int) -> torch.Tensor:
    """The start pose of benchmark version 2: the neutral upright template pose (all joint angles 0)
    at the true root position moved by N(0, 10 cm) in x, y and N(0, 5 cm) in z, turned from the true
    heading of ``x0`` by U(−30°, 30°), no root tilt (BENCHMARK.md)."""
    rng = np.random.default_rng(int(seed))
    dp = torch.tensor(rng.normal(0.0, [0.10, 0.10, 0.05]), dtype=torch.float64)
    dyaw = math.radians(float(rng.uniform(-30.0, 30.0)))
    return upright_pose(thesis31(), root_position.double() + dp, float(heading(x0.double())) + dyaw)


def make_sequence(motion: Motion, suite: str = "indoor", seed: int = 0, frames: int | None = None,
                  fps: float = 40.0, images: bool = False, source: str | None = None,
                  skinning: bool = True, version: int = 1,
                  image_size: tuple[int, int] = (320, 240)) -> SyntheticSequence:
    """One synthetic benchmark sequence of ``motion`` (BENCHMARK.md, version 1 or 2).

    Args:
        motion: any :class:`Motion` the retargeter knows (CMU BVH/ASF/expmap,
            DeepMimic) or a ``thesis31`` motion (used as is), metres.
        suite: ``"indoor"`` (MPI08-like, ch. 4) or ``"outdoor"`` (ch. 5).
        seed: every random choice (rig, calibration error, IMU noise and
            mounting, silhouette noise, background, illumination) derives from it.
        frames: number of video frames (default: all the motion allows).
        fps: video and IMU rate (BENCHMARK.md: 40).
        images: also render colour images (rendered lazily, frame by frame, when read).
        source: the source file, for ``meta.json`` (default: the motion's name).
        skinning: pose the mesh with linear blend skinning (Eq. 2.60) instead of rigidly.
        version: 1 (the tracker gets the subject's body and the true first pose) or 2 (it gets
            the template body and an approximate start pose; the subject's body is drawn from
            the seed, :func:`subject_body`, and stored with the ground truth).
        image_size: ``(width, height)`` pixels of every camera (focal lengths scaled with the
            width). The benchmark's is 320×240; another size is not a benchmark suite (its
            silhouette noise stays in pixels of that size) and serves speed measurements.

    Returns:
        A :class:`SyntheticSequence` (``save`` writes it to disk).

    Raises:
        ConfigError: unknown suite, ``fps <= 0`` or ``frames < 1``.
        ShapeError: the motion is too short for ``frames`` (plus the IMU offset).
    """
    if suite not in SUITES:
        raise ConfigError(f"suite must be one of {SUITES}, got {suite!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    if frames is not None and (not isinstance(frames, int) or frames < 1):
        raise ConfigError(f"frames must be a positive integer or None, got {frames!r}")
    if version not in BENCHMARK_VERSIONS:
        raise ConfigError(f"version must be one of {BENCHMARK_VERSIONS}, got {version!r}")
    if not (isinstance(image_size, (tuple, list)) and len(image_size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 16 for v in image_size)):
        raise ConfigError(f"image_size must be (width, height) ints >= 16, got {image_size!r}")
    image_size = tuple(image_size)
    cfg = SUITE_SETTINGS[suite]
    seeds = _seeds(seed)
    off = cfg["camera_imu_offset_frames"]
    motion, retarget_err = _prepare_motion(motion, float(fps), None if frames is None
                                           else frames + off + 1)
    T = len(motion) - off if frames is None else frames
    if T < 1 or len(motion) < T + off:
        raise ShapeError(f"motion {motion.name!r} has {len(motion)} frames at {fps} fps; "
                         f"{T} frames + {off} IMU offset frame(s) needed")
    skel = motion.skeleton
    radius, subject = None, None
    if version == 2:  # the subject: the template with its own height, bone lengths, part radii
        old = skel
        skel, radius, subject = subject_body(thesis31(), seeds["body"])
        motion = Motion(skel, rebase_root(motion.poses, old, skel), motion.fps, motion.name)
    x = motion.poses[off:T + off]  # video clock: video frame t is motion frame t + off
    chain = KinematicChain(skel).double()
    with torch.no_grad():
        joints = chain.joint_positions(x)
        bone_R = chain.bone_rotations(x)

    # ---- cameras, centred on the mean ground position, aimed at mid-height
    rest = skel.rest_positions
    height = float(rest[:, 2].max() - rest[:, 2].min())
    ground = float(joints[..., 2].amin(-1).median())
    cx, cy = joints[:, 0, :2].mean(0).tolist()
    centre = (cx, cy, ground)
    if suite == "indoor":
        rig_true = indoor_rig(image_size, seed=seeds["rig"], centre=centre, aim_height=height / 2)
        cams = rig_true
    else:
        rig_true = outdoor_rig(seed=seeds["rig"], image_size=image_size, centre=centre,
                               aim_height=height / 2, body_height=height)
        cams = perturb_calibration(rig_true, **cfg["perturb"], generator=seeds["perturb"])
    C, W, H = len(rig_true), rig_true.widths[0], rig_true.heights[0]

    # ---- IMUs: simulated on the IMU clock (video frame t − off), truth on the video clock
    imu_rig = IMURig.thesis_indoor() if suite == "indoor" else IMURig.thesis_outdoor()
    noise = (IMUNoise.indoor if suite == "indoor" else IMUNoise.outdoor)(seed=seeds["imu"])
    # simulated with the next frame too where the motion has one (so sample T − 1 still
    # gets a central second difference), then cut to the T samples of the IMU clock
    full = simulate_imu(Motion(skel, motion.poses[:T + 1], fps, motion.name), imu_rig, noise,
                        chain=chain)
    sim = IMUData(full.quats[:T], full.accel[:T], full.fps, full.names, full.R_BS_true,
                  full.truth[:T])
    idx = imu_rig.bone_index(skel, "all")
    sensor_quats = quaternion.from_matrix(bone_R[:, idx] @ sim.R_BS_true)
    # the streams as the tracker gets them (and as they load from disk): no truth, no mounting
    imu = without_truth(sim.select(imu_rig.names("tracking")))
    val = without_truth(sim.select(imu_rig.names("validation"))) if imu_rig.validation else None
    gt = GroundTruth(x.clone(), joints, bone_R, sensor_quats, imu_rig.names("all"),
                     sim.R_BS_true.clone(), rest.clone(),
                     None if radius is None else torch.tensor([radius[b] for b in skel.bone_names],
                                                              dtype=torch.float64))

    # ---- body, silhouettes
    mesh = BodyMesh(skel, shape=radius)
    closed = bool(trimesh.Trimesh(mesh.vertices.numpy(), mesh.faces.numpy(),
                                  process=False).is_watertight)
    verts = _posed_vertices(mesh, x.to(mesh.vertices.dtype), skinning)
    sil = render_silhouettes(verts, mesh.faces, rig_true, cull_backfaces=closed)
    visibility = _visibility(rig_true, verts)
    sil_meta = None
    if cfg["silhouette_noise"]:
        rng = np.random.default_rng(seeds["sun"])
        sun = float(rng.uniform(0, 2 * math.pi))
        feet = joints[:, [skel.joint_index(n) for n in ("left_ankle", "right_ankle", "left_toe",
                                                        "right_toe")]].mean(1)
        shadows = shadow_polygon(feet, rig_true, sun, ground=ground)
        ncfg = SilhouetteNoise()
        sil, report = corrupt_silhouettes(sil, seeds["silhouettes"], ncfg, shadows)
        sil_meta = {**ncfg.to_dict(), **report.summary(), "sun_azimuth": sun}

    # ---- colour images, rendered when read
    stack, gains = None, None
    if images:
        bg = make_background((W, H), seeds["background"], C)
        colours = mesh.part_colors()[mesh.face_bone.numpy()]
        faces = mesh.faces
        if cfg["illumination"] > 0:
            gains = illumination_gains(T, fps, seeds["illumination"], cfg["illumination"])

        def frame(t: int) -> np.ndarray:
            img = render_colour(verts[t], faces, colours, rig_true, bg,
                                cull_backfaces=closed)
            return img if gains is None else apply_illumination(img[None], gains[t:t + 1])[0]

        stack = ImageStack(frame, (T, C, H, W))

    meta = {
        "benchmark_version": int(version), "suite": suite, "fps": float(fps), "frames": T,
        "seed": int(seed), "source": str(source if source is not None else motion.name),
        "image_size": [W, H], "n_cameras": C, "camera_imu_offset_frames": off,
        "camera_imu_offset_note": "imu[t] was measured at video frame t - offset",
        "rig": {"imu": imu_rig.to_dict(),
                "cameras": {"kind": suite, "centre": [cx, cy, ground], "aim_height": height / 2,
                            "seed": seeds["rig"]}},
        "calibration_error": cfg["perturb"], "imu_noise": noise.to_dict(),
        "silhouette_noise": sil_meta,
        "illumination_gains": None if gains is None else [round(float(g), 6) for g in gains],
        "render": {"light_dir": list(DEFAULT_LIGHT), "ambient": DEFAULT_AMBIENT},
        "body": {"height": height, "skinning": bool(skinning), "n_vertices": mesh.n_vertices,
                 "n_faces": mesh.n_faces, "watertight": closed, "given": version == 1,
                 **({"subject": subject} if subject is not None else {})},
        "start_pose": "exact" if version == 1 else "approximate",
        "retarget_error_m": retarget_err, "body_fully_visible": visibility,
        "images": stack is not None, "generator": f"posenet_hybrid {_version()}",
        "seeds": seeds,
    }
    start = None if version == 1 else approximate_start(x[0], joints[0, 0], seeds["start"])
    given = thesis31().with_rest_positions(rest, name="thesis31_subject") if version == 1 else thesis31()
    return SyntheticSequence(cameras=cams, cameras_true=rig_true, silhouettes=sil, images=stack,
                             imu=imu, validation_imu=val, ground_truth=gt, fps=float(fps), meta=meta,
                             skeleton=given, rig=imu_rig, start_pose=start,
                             name=f"{suite}_{motion.name}" + ("_v2" if version == 2 else ""))


# --------------------------------------------------------------------------- files
def read_mocap(path: str | Path) -> Motion:
    """Read a mocap file of ``../shared/data/mocap`` by its extension and location (metres):
    :func:`posenet_hybrid.body.formats.read_motion` (CMU scale, skeleton file found next to it,
    leading glitch frames dropped).

    Raises:
        FormatError: missing file, unknown format, no skeleton file beside it, or a
            malformed file (from the reader).
    """
    return read_motion(path)


def synthesize(paths, suite: str, out_dir: str | Path, fps: float = 40.0,
               frames: int | None = None, seed: int = 0, images: bool = False,
               progress: bool = True, version: int = 1) -> list[Path]:
    """Write one sequence per mocap file to ``out_dir/<suite>_<file stem>`` (BENCHMARK.md).

    File ``i`` gets seed ``seed + i`` (stored in its ``meta.json``); names that
    would collide get the parent folder's name added.

    Args:
        paths: mocap files (see :func:`read_mocap`).
        suite: ``"indoor"`` or ``"outdoor"``.
        out_dir: output folder (created).
        fps, frames, images, version: see :func:`make_sequence`.
        seed: base seed.
        progress: show a tqdm progress bar.

    Returns:
        The sequence directories, in input order.
    """
    from tqdm import tqdm

    if suite not in SUITES:
        raise ConfigError(f"suite must be one of {SUITES}, got {suite!r}")
    paths = [Path(p) for p in ([paths] if isinstance(paths, (str, Path)) else paths)]
    if not paths:
        raise ConfigError("synthesize needs at least one mocap file")
    for p in paths:  # fail before the first (slow) sequence, not in the middle of the run
        motion_source(p)
    out_dir = Path(out_dir)
    names: list[str] = []
    for p in paths:
        n = f"{suite}_{p.stem}" if sum(q.stem == p.stem for q in paths) == 1 else (
            f"{suite}_{p.parent.name}_{p.stem}")
        base, k = n, 1
        while n in names:
            k += 1
            n = f"{base}_{k}"
        names.append(n)
    out = []
    for i, (p, n) in enumerate(tqdm(list(zip(paths, names, strict=True)), desc=f"synth {suite}",
                                    unit="seq", disable=not progress)):
        seq = make_sequence(read_mocap(p), suite, seed=seed + i, frames=frames, fps=fps,
                            images=images, source=str(p), version=version)
        out.append(seq.save(out_dir / n))
    return out
