"""A built-in 2D joint detector for photos: MediaPipe Pose (BlazePose) mapped to thesis31 joints.

MediaPipe 0.10.14's wheel ships the BlazePose person detector and the *full* landmark model
(``model_complexity=1``); the lite (0) and heavy (2) models are downloaded on first use, which
fails offline, so this detector uses the full model and runs without network access. The
package is optional (``bash scripts/setup_env.sh dev`` installs it with ``--no-deps`` so that
its ``opencv-contrib-python`` requirement cannot replace ``opencv-python-headless``) and is
imported only when a detector is made; without it :class:`PoseDetector` raises a
:class:`~posenet_hybrid.errors.ConfigError` that says how to install it.

The 33 BlazePose landmarks (:data:`BLAZEPOSE_LANDMARKS`, MediaPipe's ``PoseLandmark`` order) map
to the thesis31 joints by :data:`THESIS31_FROM_LANDMARKS`: the 12 limb joints (shoulders,
elbows, wrists, hips, knees, ankles) one to one; ``root`` = the hip midpoint, ``head`` = the ear
midpoint, ``neck`` = halfway between the shoulder and the ear midpoints, ``<side>_knuckles`` =
the index/pinky knuckle midpoint, ``<side>_toes_end`` = the foot index (toe tip); joints with
no landmark (spine, chest, clavicles, hip roots, toes, finger tips, head top) are ``None``.
BlazePose's ``left`` is the person's left (as thesis31's ``left_``), so the labels pass through
unchanged (tests/posebits/test_detector.py checks it on a rendered pose with the right arm
raised).

BlazePose follows one person: the one its person detector scores highest. To tell the user
about others, the detector paints the found person's box (grown by 10 %) in the image's mean
colour and looks again: a second person mostly outside that box and at least 0.4 × as tall is
reported in :attr:`JointDetection.others` (``check_others=False`` skips that second pass).

Pixel convention: ``(u, v)`` with pixel centres at integers (as OpenCV and the renderer); a
MediaPipe normalised ``(x, y)`` is ``u = x W − 0.5``, ``v = y H − 0.5``. A joint whose position
lies outside ``[−0.5, W − 0.5] × [−0.5, H − 0.5]`` is *outside the image*: kept in
:attr:`JointDetection.uv` (BlazePose extrapolates every landmark) but reported as ``null`` with
visibility 0 in ``joints2d.json``.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..body.presets import thesis31
from ..errors import ConfigError, FormatError, ShapeError

#: MediaPipe Pose's 33 landmarks in its output order (``mediapipe.solutions.pose.PoseLandmark``).
BLAZEPOSE_LANDMARKS = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_pinky", "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index")

#: The 12 limb joints of the PCK evaluation (thesis31 names).
LIMB_JOINTS = tuple(f"{s}_{j}" for s in ("left", "right")
                    for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))


def _build_map() -> dict[str, tuple[tuple[str, float], ...] | None]:
    out: dict[str, tuple[tuple[str, float], ...] | None] = {}
    for name in thesis31().joint_names:
        out[name] = None
    out["root"] = (("left_hip", 0.5), ("right_hip", 0.5))
    out["head"] = (("left_ear", 0.5), ("right_ear", 0.5))
    out["neck"] = (("left_shoulder", 0.25), ("right_shoulder", 0.25), ("left_ear", 0.25),
                   ("right_ear", 0.25))
    for s in ("left", "right"):
        for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
            out[f"{s}_{j}"] = ((f"{s}_{j}", 1.0),)
        out[f"{s}_knuckles"] = ((f"{s}_index", 0.5), (f"{s}_pinky", 0.5))
        out[f"{s}_toes_end"] = ((f"{s}_foot_index", 1.0),)
    return out


#: thesis31 joint → ``((landmark, weight), ...)`` (weights sum to 1) or ``None`` (no landmark).
THESIS31_FROM_LANDMARKS = _build_map()


def mapping_matrix(joint_names=None) -> np.ndarray:
    """``(J, 33)`` weights: thesis31 joint ``j`` = ``Σ_l W[j, l] · landmark_l``; zero rows are the
    joints without a landmark. ``joint_names`` default: all thesis31 joints in skeleton order."""
    names = list(joint_names or THESIS31_FROM_LANDMARKS)
    W = np.zeros((len(names), len(BLAZEPOSE_LANDMARKS)))
    for i, n in enumerate(names):
        if n not in THESIS31_FROM_LANDMARKS:
            raise ConfigError(f"{n!r} is not a thesis31 joint")
        for lm, w in THESIS31_FROM_LANDMARKS[n] or ():
            W[i, BLAZEPOSE_LANDMARKS.index(lm)] = w
    return W


def landmarks_to_joints(landmarks, visibility=None, joint_names=None) -> tuple[np.ndarray, np.ndarray]:
    """Map ``(..., 33, C)`` landmark coordinates (and ``(..., 33)`` visibilities) to thesis31 joints.

    Returns ``(..., J, C)`` positions (NaN for joints without a landmark) and ``(..., J)``
    visibilities: the smallest visibility of the landmarks a joint is made of (0 without one).
    """
    L = np.asarray(landmarks, dtype=np.float64)
    if L.ndim < 2 or L.shape[-2] != len(BLAZEPOSE_LANDMARKS):
        raise ShapeError(f"landmarks must have shape (..., 33, C), got {L.shape}")
    W = mapping_matrix(joint_names)
    P = np.einsum("jl,...lc->...jc", W, L)
    none = ~(W > 0).any(1)
    P[..., none, :] = np.nan
    vis = np.ones(L.shape[:-1]) if visibility is None else np.asarray(visibility, dtype=np.float64)
    used = np.where(W > 0, vis[..., None, :], np.inf).min(-1)
    used[..., none] = 0.0
    return P, used


@dataclass
class JointDetection:
    """One person found in a photo (:meth:`PoseDetector.detect`).

    Attributes:
        joints: the thesis31 joint names, skeleton order.
        uv: ``(J, 2)`` pixels of the photo (``u`` right, ``v`` down; NaN: no landmark).
        visibility: ``(J,)`` in ``[0, 1]`` (BlazePose's visibility; 0: no landmark).
        inside: ``(J,)`` bool, the joint lies inside the image.
        world: ``(J, 3)`` BlazePose's world landmarks mapped the same way (metres, origin at the
            hip midpoint, MediaPipe's axes: ``x`` image right, ``y`` image down, ``z`` away from
            the camera).
        landmarks: ``(33, 2)`` pixels, ``landmark_visibility`` ``(33,)``, ``world_landmarks``
            ``(33, 3)``: the raw BlazePose output.
        image_size: ``(H, W)`` of the photo.
        box: ``(u0, v0, u1, v1)`` box of the 33 landmarks (pixels).
        others: boxes of further people the second pass found (see the module docstring).
    """

    joints: tuple[str, ...]
    uv: np.ndarray
    visibility: np.ndarray
    inside: np.ndarray
    world: np.ndarray
    landmarks: np.ndarray
    landmark_visibility: np.ndarray
    world_landmarks: np.ndarray
    image_size: tuple[int, int]
    box: tuple[float, float, float, float]
    others: list[tuple[float, float, float, float]] = field(default_factory=list)

    def select(self, names) -> tuple[np.ndarray, np.ndarray]:
        """``(len(names), 2)`` pixels and visibilities of the named joints."""
        idx = [self.joints.index(n) for n in names]
        return self.uv[idx], self.visibility[idx]


class NoPersonFound(FormatError):
    """The detector found no person in the image."""


def _import_mediapipe():
    try:
        os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ start-up chatter
        import mediapipe as mp
        return mp.solutions.pose
    except ImportError as e:
        raise ConfigError(
            "the built-in 2D joint detector needs mediapipe 0.10.14 (not installed: "
            f"{e}). Install it with `bash scripts/setup_env.sh dev`, or by hand: `pip install absl-py "
            "attrs flatbuffers 'protobuf>=4.25.3,<5' matplotlib` then `pip install --no-deps "
            "mediapipe==0.10.14` (--no-deps keeps opencv-python-headless); or pass --joints") from None


def _as_rgb(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8 or min(img.shape[:2]) < 1:
        raise ShapeError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
    return np.ascontiguousarray(img)


class PoseDetector:
    """MediaPipe Pose (BlazePose full, static images) returning thesis31 joints in photo pixels.

    Args:
        min_detection_confidence: BlazePose's person-detector threshold (``[0, 1]``).
        check_others: look for a second person after masking the first (one more inference).

    Use as a context manager or call :meth:`close` to free MediaPipe's graph.
    """

    def __init__(self, min_detection_confidence: float = 0.5, check_others: bool = True):
        if not 0.0 <= float(min_detection_confidence) <= 1.0:
            raise ConfigError(f"min_detection_confidence must be in [0, 1], got {min_detection_confidence}")
        self._mp_pose = _import_mediapipe()
        self.check_others = bool(check_others)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._pose = self._mp_pose.Pose(static_image_mode=True, model_complexity=1,
                                            enable_segmentation=False,
                                            min_detection_confidence=float(min_detection_confidence))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        """Release MediaPipe's graph."""
        if self._pose is not None:
            self._pose.close()
            self._pose = None

    def _run(self, img: np.ndarray):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # protobuf's GetPrototype deprecation, per call
            res = self._pose.process(img)
        if res.pose_landmarks is None:
            return None
        H, W = img.shape[:2]
        lm = np.array([[p.x * W - 0.5, p.y * H - 0.5, p.visibility] for p in res.pose_landmarks.landmark])
        wl = np.array([[p.x, p.y, p.z] for p in res.pose_world_landmarks.landmark])
        return lm[:, :2], lm[:, 2], wl

    def detect(self, image, path=None) -> JointDetection:
        """The most prominent person of ``image`` ``(H, W, 3)`` uint8 RGB (``path``: named in errors).

        Raises:
            NoPersonFound: BlazePose found no person.
        """
        if self._pose is None:
            raise ConfigError("this PoseDetector is closed")
        img = _as_rgb(image)
        H, W = img.shape[:2]
        found = self._run(img)
        if found is None:
            raise NoPersonFound(path, f"no person found in the {W}×{H} image (MediaPipe Pose): "
                                      "use a photo where one person is visible, or pass --joints")
        lm, vis, wl = found
        box = _box(lm, W, H)
        others = []
        if self.check_others:
            grown = _grow(box, 0.1, W, H)
            u0, v0, u1, v1 = (int(round(c)) for c in grown)
            masked = img.copy()
            masked[v0:v1 + 1, u0:u1 + 1] = img.reshape(-1, 3).mean(0).astype(np.uint8)
            second = self._run(masked)
            if second is not None:
                ob = _box(second[0], W, H)
                # a person of its own: mostly outside the first one's box, at least 0.4 × as tall
                # (not a limb of the first person that stuck out of its box)
                if _overlap(ob, grown) < 0.2 and ob[3] - ob[1] >= 0.4 * (box[3] - box[1]):
                    others.append(ob)
        names = tuple(THESIS31_FROM_LANDMARKS)
        uv, v = landmarks_to_joints(lm, vis, names)
        world, _ = landmarks_to_joints(wl, None, names)
        ok = np.isfinite(uv).all(1)
        inside = ok & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
        return JointDetection(names, uv, v, inside, world, lm, vis, wl, (H, W), box, others)


def _box(lm: np.ndarray, W: int, H: int) -> tuple[float, float, float, float]:
    """Box of the landmarks, clipped to the image."""
    lo, hi = lm.min(0), lm.max(0)
    return (float(np.clip(lo[0], 0, W - 1)), float(np.clip(lo[1], 0, H - 1)),
            float(np.clip(hi[0], 0, W - 1)), float(np.clip(hi[1], 0, H - 1)))


def _grow(box, f: float, W: int, H: int):
    u0, v0, u1, v1 = box
    du, dv = f * (u1 - u0) + 2, f * (v1 - v0) + 2
    return max(u0 - du, 0), max(v0 - dv, 0), min(u1 + du, W - 1), min(v1 + dv, H - 1)


def _overlap(a, b) -> float:
    """Share of box ``a``'s area inside box ``b`` (0 for an empty ``a``)."""
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    area = (a[2] - a[0]) * (a[3] - a[1])
    return iw * ih / area if area > 0 else 1.0
