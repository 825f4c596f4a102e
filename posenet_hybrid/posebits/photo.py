"""3D pose from a whole photo: detect the 2D joints, crop the person, estimate, project back.

``posenet-hybrid estimate --image PHOTO`` without ``--joints`` runs :func:`estimate_photo`:

1. :class:`~.detector.PoseDetector` finds the person's thesis31 joints in the photo's pixels;
2. :func:`person_crop` cuts the person box (the 33 landmarks, grown to the head top and feet
   and widened to the model's aspect ratio; parts outside the photo are edge-replicated) and
   resizes it to the model's crop size (area averaging, as the training renderer);
3. the posebit proposals of the crop (:meth:`~.model.PosebitModel.top_k`,
   :meth:`~.model.PosebitModel.proposals`) fitted to the 15 detector joints in crop pixels
   (BlazePose's positions of joints outside the photo are its extrapolations). The detector
   labels its joints, so by default the fit uses the labels (:func:`estimate_labelled`: Eq. 6.13
   with ``e(m_i|x) = ‖m_i − Proj(F(x; j_i))‖``, joint ``i`` against the model's joint ``i``, the
   same orthographic camera, yaws and weights): a pose and its turned mirror no longer fit
   equally well. ``labelled=False`` runs :meth:`~.model.PosebitModel.estimate`, the thesis'
   unlabelled Eq. 6.14 (each point against its nearest model joint);
4. the estimated pose is projected by the fitted orthographic camera (:func:`fitted_projection`)
   and mapped back to photo pixels.

:func:`write_joints2d_json` writes ``joints2d.json``: ``{"joints": [thesis31 names], "detected":
[[u, v] or null, ...], "visibility": [...], "projected": [[u, v], ...]}`` in photo pixels
(``null``, visibility 0: a joint without a landmark or outside the image).

:func:`render_photo` makes test photos with known 2D and 3D joints: the body mesh in clothes-like
colours (skin, shirt, trousers, shoes, hair and a painted face, so that front and back differ)
on a textured background, seen from a given yaw relative to the person's facing direction.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..errors import ShapeError
from .detector import JointDetection
from .estimate import DETECTOR_JOINTS


@dataclass
class CropMap:
    """Photo ↔ crop pixels: ``u' = (u + 0.5 − e_u) s_u − 0.5`` (``e``: the box's left/top edge,
    photo pixels; ``s``: crop pixels per photo pixel), the same for ``v``."""

    edge: tuple[float, float]
    scale: tuple[float, float]

    def to_crop(self, uv) -> np.ndarray:
        """``(..., 2)`` photo pixels → crop pixels."""
        uv = np.asarray(uv, dtype=np.float64)
        return (uv + 0.5 - np.asarray(self.edge)) * np.asarray(self.scale) - 0.5

    def to_photo(self, uv) -> np.ndarray:
        """``(..., 2)`` crop pixels → photo pixels."""
        uv = np.asarray(uv, dtype=np.float64)
        return (uv + 0.5) / np.asarray(self.scale) + np.asarray(self.edge) - 0.5


def person_box(det: JointDetection, aspect: float, margin: float = 0.1) -> tuple[int, int, int, int]:
    """Integer pixel-edge box ``(e_u0, e_v0, e_u1, e_v1)`` of the person, ``width/height = aspect``.

    The box of the 33 landmarks, raised at the top by 0.6 × the ear-to-shoulder height (the head
    top lies above the ears), grown by ``margin`` of its height and width on every side and
    widened (or heightened) about its centre to ``aspect``. It may extend past the photo.
    """
    lm = det.landmarks
    lo, hi = lm.min(0), lm.max(0)
    ear = lm[[7, 8]].mean(0)
    sho = lm[[11, 12]].mean(0)
    lo[1] = min(lo[1], ear[1] - 0.6 * abs(sho[1] - ear[1]))
    h = (hi[1] - lo[1]) * (1 + 2 * margin)
    w = (hi[0] - lo[0]) * (1 + 2 * margin)
    w = max(w, h * aspect, 2.0)
    h = max(h, w / aspect, 2.0)
    c = 0.5 * (lo + hi) + 0.5  # pixel-edge coordinates
    e0 = (int(math.floor(c[0] - w / 2)), int(math.floor(c[1] - h / 2)))
    return e0[0], e0[1], e0[0] + int(math.ceil(w)), e0[1] + int(math.ceil(h))


def person_crop(image, det: JointDetection, size=(128, 64)) -> tuple[np.ndarray, CropMap]:
    """The person ``(H, W, 3)`` uint8 crop of ``size = (H, W)`` and its :class:`CropMap`."""
    img = np.asarray(image)
    H, W = int(size[0]), int(size[1])
    u0, v0, u1, v1 = person_box(det, W / H)
    ih, iw = img.shape[:2]
    pad = max(0, -u0, -v0, u1 - iw, v1 - ih)
    if pad:
        img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
    patch = img[v0 + pad:v1 + pad, u0 + pad:u1 + pad]
    crop = cv2.resize(patch, (W, H), interpolation=cv2.INTER_AREA if patch.shape[0] > H else cv2.INTER_LINEAR)
    return np.ascontiguousarray(crop), CropMap((float(u0), float(v0)), (W / (u1 - u0), H / (v1 - v0)))


def fitted_projection(joints3d, joints2d, fit_index) -> torch.Tensor:
    """All joints of an estimate projected by the orthographic camera the fit used (§6.4, §6.7.3).

    The camera of :func:`~.estimate.estimate_pose` / :func:`~.estimate.project_hypotheses`: image
    ``u`` = ``s · y``, ``v`` = ``−s · z`` of the yaw-applied pose, ``s`` = the 2D joints' height
    over the fitted joints' vertical extent, the fitted joints' projected box centred on the 2D
    joints' box.

    Args:
        joints3d: ``(J, 3)`` joints of the estimated pose (metres, yaw applied, root at the origin).
        joints2d: ``(J2, 2)`` the 2D joints the fit used (pixels).
        fit_index: the ``J2``-or-other number of joints of ``joints3d`` the fit projected.

    Returns:
        ``(J, 2)`` pixels.
    """
    P = torch.as_tensor(joints3d, dtype=torch.float64)
    m = torch.as_tensor(np.asarray(joints2d), dtype=torch.float64)
    if P.dim() != 2 or P.shape[-1] != 3 or m.dim() != 2 or m.shape[-1] != 2:
        raise ShapeError(f"need joints3d (J, 3) and joints2d (J2, 2), got {tuple(P.shape)}, {tuple(m.shape)}")
    idx = list(fit_index)
    lo, hi = m.amin(0), m.amax(0)
    z = P[idx, 2]
    s = (hi[1] - lo[1]) / (z.amax() - z.amin()).clamp_min(1e-9)
    uv = torch.stack([s * P[:, 1], -s * P[:, 2]], -1)
    f = uv[idx]
    return uv - 0.5 * (f.amax(0) + f.amin(0)) + 0.5 * (lo + hi)


@dataclass
class PhotoEstimate:
    """Result of :func:`estimate_photo`: the :class:`~.detector.JointDetection` (photo pixels), the
    model's crop and :class:`CropMap`, its :class:`~.model.PosebitEstimate` and ``projected``
    ``(J, 2)`` photo pixels of every thesis31 joint of the estimate (skeleton order)."""

    detection: JointDetection
    crop: np.ndarray
    crop_map: CropMap
    estimate: object
    projected: np.ndarray


def estimate_labelled(model, crop, joints2d, pipeline: str | None = None):
    """The posebit estimate of one person crop from *labelled* 2D joints (module docstring, step 3):
    :meth:`~.model.PosebitModel.estimate` with ``labelled=True`` (``Σ_i ‖m_i − P_i‖²`` joint by
    joint; the classifiers' 2D-joint features stay unlabelled).

    Args:
        model: a :class:`~.model.PosebitModel`.
        crop: ``(H, W, 3)`` uint8 RGB person crop of ``model.image_size``.
        joints2d: ``(15, 2)`` pixels of the crop, the :data:`~.estimate.DETECTOR_JOINTS` in order.
        pipeline: ``"soft"`` or ``"gated"`` (default: the model's).

    Returns:
        a :class:`~.model.PosebitEstimate` of one image (``B = 1``).
    """
    j = torch.as_tensor(np.asarray(joints2d), dtype=torch.float32)
    if j.shape != (len(DETECTOR_JOINTS), 2) or not bool(torch.isfinite(j).all()):
        raise ShapeError(f"joints2d must be {len(DETECTOR_JOINTS)} finite (u, v) pairs, got {tuple(j.shape)}")
    return model.estimate(torch.as_tensor(np.asarray(crop))[None], j[None], pipeline=pipeline, labelled=True)


def estimate_photo(model, image, detector, path=None, labelled: bool = True,
                   pipeline: str | None = None) -> PhotoEstimate:
    """Detect, crop, estimate and project back (module docstring) for one ``(H, W, 3)`` uint8 photo.

    Args:
        model: a :class:`~.model.PosebitModel`.
        image: the photo, RGB.
        detector: a :class:`~.detector.PoseDetector`.
        path: named in error messages.
        labelled: fit with the detector's joint labels (:func:`estimate_labelled`); ``False``:
            the unlabelled Eq. 6.14 of :meth:`~.model.PosebitModel.estimate`.
        pipeline: ``"soft"`` or ``"gated"`` (default: the model's).
    """
    img = np.asarray(image)
    det = detector.detect(img, path)
    crop, cmap = person_crop(img, det, model.image_size)
    j15, _ = det.select(DETECTOR_JOINTS)
    j15c = cmap.to_crop(j15)
    if labelled:
        est = estimate_labelled(model, crop, j15c, pipeline)
    else:
        est = model.estimate(torch.from_numpy(crop)[None], torch.from_numpy(j15c).float()[None],
                             pipeline=pipeline)
    return PhotoEstimate(det, crop, cmap, est, project_estimate(model, est, j15c, cmap, det.joints))


def project_estimate(model, est, joints2d, crop_map: CropMap, names) -> np.ndarray:
    """``(len(names), 2)`` photo pixels of the named joints of image 0 of ``est`` (a
    :class:`~.model.PosebitEstimate` fitted to ``joints2d``, the ``(15, 2)`` detector joints in crop
    pixels) under the fit's camera (:func:`fitted_projection`), mapped through ``crop_map``."""
    from ..body.kinematics import KinematicChain

    skel = model.database.skeleton
    P = KinematicChain(skel, torch.float64).joint_positions(est.pose[:1].double())[0]
    fit = [skel.joint_index(j) for j in DETECTOR_JOINTS]
    proj = fitted_projection(P, np.asarray(joints2d, dtype=np.float32).astype(np.float64), fit).numpy()
    by_name = dict(zip(skel.joint_names, crop_map.to_photo(proj), strict=True))
    return np.stack([by_name[n] for n in names])


def joints2d_dict(det: JointDetection, projected=None) -> dict:
    """The ``joints2d.json`` object (module docstring) of a detection and ``(J, 2)`` projections."""
    detected, vis = [], []
    for i in range(len(det.joints)):
        ok = bool(det.inside[i]) and bool(np.isfinite(det.uv[i]).all())
        detected.append([round(float(c), 2) for c in det.uv[i]] if ok else None)
        vis.append(round(float(det.visibility[i]), 4) if ok else 0.0)
    out = {"joints": list(det.joints), "units": "pixels of the photo (u right, v down, pixel centres "
                                                "at integers)",
           "image_size": [int(det.image_size[0]), int(det.image_size[1])],
           "detected": detected, "visibility": vis}
    if projected is not None:
        out["projected"] = [[round(float(c), 2) for c in p] for p in np.asarray(projected)]
    out["detector"] = "mediapipe 0.10.14 pose (BlazePose full), one person"
    out["other_people"] = [[round(c, 1) for c in b] for b in det.others]
    return out


def write_joints2d_json(path: str | Path, det: JointDetection, projected=None) -> Path:
    """Write :func:`joints2d_dict` to ``path``; returns it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(joints2d_dict(det, projected), indent=1))
    return path


# --------------------------------------------------------------------------- test photos
_SKIN, _SHIRT, _TROUSERS, _SHOES, _HAIR, _FEATURE = ((224, 172, 140), (40, 90, 170), (60, 60, 70),
                                                    (30, 25, 20), (50, 35, 25), (90, 40, 40))


def _clothes(mesh, rng: np.random.Generator) -> np.ndarray:
    """``(F, 3)`` uint8 face colours: skin (head, neck, hands), shirt, trousers, shoes, hair on the
    back and top of the head, dark eyes and mouth on its front (+x of the rest pose)."""
    names = mesh.skeleton.bone_names
    jitter = lambda c: np.clip(np.asarray(c) + rng.integers(-25, 26, 3), 0, 255)
    col = {"skin": jitter(_SKIN), "shirt": rng.integers(20, 230, 3), "trousers": rng.integers(20, 160, 3),
           "shoes": jitter(_SHOES)}
    part = []
    for n in names:
        b = n.split("_", 1)[-1]
        part.append("skin" if b in ("neck", "head", "hand", "fingers") else
                    "shoes" if b in ("foot", "toes") else
                    "trousers" if b in ("pelvis", "hip", "thigh", "shin") else "shirt")
    fb = mesh.face_bone.numpy()
    out = np.stack([col[part[b]] for b in fb]).astype(np.uint8)
    head = fb == names.index("head")
    c = mesh.vertices[mesh.faces].mean(1).double().numpy()
    ch = c[head]
    lo, hi = ch.min(0), ch.max(0)
    x, y, z = ((ch - lo) / np.maximum(hi - lo, 1e-9)).T
    y = y - 0.5
    hair = (x < 0.45) & (z > 0.35) | (z > 0.85)
    eyes = (x > 0.7) & (np.abs(np.abs(y) - 0.17) < 0.07) & (np.abs(z - 0.62) < 0.05)
    mouth = (x > 0.7) & (np.abs(y) < 0.1) & (np.abs(z - 0.3) < 0.03)
    hc = out[head]
    hc[hair] = _HAIR
    hc[eyes | mouth] = _FEATURE
    out[head] = hc
    return out


def render_photo(mesh, chain, pose, view_yaw: float, size=(480, 360), pitch: float = 0.0,
                 distance: float = 4.5, fill: float = 0.8, seed: int = 0):
    """A test photo of ``pose`` (thesis31 vector ``(D,)``) seen ``view_yaw`` rad from its front.

    The camera circles the person at ``distance`` m and ``pitch`` rad above the horizon, looking
    at the joints' mean; ``view_yaw = 0`` is in front of the person (its facing direction: the
    right→left hip axis × up), ``π/2`` on its left. Focal length: a 1.8 m person fills ``fill``
    of the image height.

    Returns:
        ``(H, W, 3)`` uint8 RGB, ``(J, 2)`` pixels of the joints, ``(J, 3)`` joints in the
        camera frame (OpenCV axes: x right, y down, z forward; metres).
    """
    from ..data.render import make_background, render_colour
    from ..data.rigs import intrinsics, look_at
    from ..geometry.camera import CameraRig, PinholeCamera

    rng = np.random.default_rng(seed)
    H, W = int(size[0]), int(size[1])
    pose = torch.as_tensor(pose, dtype=torch.float64)
    J = chain.joint_positions(pose[None])[0]
    sk = mesh.skeleton
    left = J[sk.joint_index("left_hip")] - J[sk.joint_index("right_hip")]
    fwd = torch.linalg.cross(left, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    a = math.atan2(float(fwd[1]), float(fwd[0])) + view_yaw
    centre = J.mean(0).numpy()
    eye = centre + distance * np.array([math.cos(a) * math.cos(pitch), math.sin(a) * math.cos(pitch),
                                        math.sin(pitch)])
    R, t = look_at(eye, centre)
    cam = PinholeCamera(intrinsics(fill * H * distance / 1.8, (W, H)), R, t, W, H)
    rig = CameraRig.from_cameras([cam])
    verts = mesh.posed_vertices(pose[None].to(mesh.vertices.dtype))[0].double()
    bg = make_background((W, H), seed=int(rng.integers(1 << 31)))[0]
    light = rng.normal(size=3) * 0.5 + np.array([math.cos(a), math.sin(a), 1.5])
    img = render_colour(verts, mesh.faces, _clothes(mesh, rng), rig, background=bg, light_dir=light,
                        ambient=float(rng.uniform(0.35, 0.55)))[0]
    uv = rig.project(J[None])[0, 0].numpy()
    cam_pts = (J @ R.T.double() + t.double()).numpy()
    return img, uv, cam_pts
