"""Rendered person images with posebit labels (thesis §6.7.1): the training and test sets.

From mocap poses (retargeted to thesis31 with the subject's proportions): a
random viewpoint (yaw over the full circle, small pitch), the body mesh shaded
with random per-part colours and a random texture, on a random textured
background; the image is cropped to the person box and resized (default
128 × 64, height × width). Each image is saved with its 2D joints (pixels of
the saved image) and the labels of every posebit of the pool, in the
:mod:`.imageset` format. Train/test splits are made by source file, so test
motions are unseen.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from ..body.kinematics import KinematicChain
from ..body.mesh import BodyMesh
from ..body.motion import Motion
from ..data.render import make_background, render_colour
from ..data.rigs import intrinsics, look_at
from ..errors import ConfigError
from ..geometry.camera import CameraRig, PinholeCamera
from .definitions import THESIS_POOL, Posebit, evaluate
from .imageset import save_image_set


def _texture(rng: np.random.Generator, shape) -> np.ndarray:
    """A smooth random multiplicative texture in ``[0.6, 1.2]``, ``(H, W, 1)``."""
    h, w = shape
    coarse = rng.random((max(h // 8, 2), max(w // 8, 2))).astype(np.float32)
    fine = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    return (0.6 + 0.6 * np.clip(fine, 0, 1))[..., None]


def _camera(centre: np.ndarray, yaw: float, pitch: float, distance: float, size: int
            ) -> PinholeCamera:
    """A square camera at ``distance`` from ``centre`` (yaw about z, pitch above the horizon)."""
    eye = centre + distance * np.array([math.cos(yaw) * math.cos(pitch),
                                        math.sin(yaw) * math.cos(pitch), math.sin(pitch)])
    R, t = look_at(eye, centre)
    return PinholeCamera(intrinsics(0.9 * size * distance / 2.2, (size, size)), R, t, size, size)


#: Bones whose front and back are told apart (front/back cues, issue 15).
_FACE_BONES = ("head", "neck")
_TORSO_BONES = ("pelvis", "abdomen", "chest")


def front_back_colours(mesh: BodyMesh, palette: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(F, 3)`` uint8 face colours with front/back cues, so that "facing the camera" can be
    seen in an image: the head and neck show a skin-coloured face in front and dark hair
    behind; the torso's front is its part colour lightened, its back darkened; a white band
    on the left forearm makes the body's sides distinguishable (asymmetric clothing). Front
    and back are told by the rest pose (the body faces +x): a face is in front when its
    centroid lies ahead of its bone's mean vertex.

    Args:
        mesh: the body mesh (rest vertices, faces, ``face_bone``).
        palette: ``(n_bones, 3)`` uint8 part colours.
        rng: draws the skin and hair tones.
    """
    names = mesh.skeleton.bone_names
    fb = mesh.face_bone.numpy()
    cols = palette[fb].astype(np.float64)
    V = mesh.vertices.detach().double().numpy()
    cen = V[mesh.faces.numpy()].mean(1)  # (F, 3)
    skin = np.array([rng.uniform(150, 235), rng.uniform(110, 180), rng.uniform(80, 150)])
    hair = rng.uniform(15, 70) * np.ones(3)
    for b, name in enumerate(names):
        sel = fb == b
        if not sel.any():
            continue
        x0 = cen[sel, 0].mean()
        front = sel & (cen[:, 0] > x0)
        if name in _FACE_BONES:
            cols[front] = skin
            cols[sel & ~front] = hair
        elif name in _TORSO_BONES:
            cols[front] = np.clip(cols[front] * 0.5 + 127, 0, 255)
            cols[sel & ~front] = cols[sel & ~front] * 0.45
        elif name == "left_forearm":
            z = cen[sel, 2]
            band = sel & (np.abs(cen[:, 2] - 0.5 * (z.min() + z.max())) < 0.25 * (z.max() - z.min()))
            cols[band] = 245
    return np.clip(cols, 0, 255).astype(np.uint8)


def render_sample(mesh: BodyMesh, chain: KinematicChain, pose: torch.Tensor, rng: np.random.Generator,
                  out_size=(128, 64), supersample: int = 2, front_back: bool = True):
    """One image ``(H, W, 3)`` uint8, its 2D joints ``(J, 2)`` and the camera yaw (radians).

    The camera is aimed at the body; its intrinsics are then changed so that the
    projected person box (10 % margin, widened to the output aspect ratio)
    fills the image exactly, the image is rendered at ``supersample`` times the
    output size and reduced by area averaging. ``front_back``: colour the mesh with
    :func:`front_back_colours` (a face, a lighter torso front, a band on the left forearm).
    """
    joints = chain.joint_positions(pose[None])[0]
    centre = joints.mean(0).numpy()
    yaw = float(rng.uniform(0, 2 * math.pi))
    pitch = float(np.radians(rng.uniform(-10, 15)))
    cam = _camera(centre, yaw, pitch, float(rng.uniform(3.5, 5.0)), 256)
    verts = mesh.posed_vertices(pose[None].to(mesh.vertices.dtype))[0].double()
    vuv = CameraRig.from_cameras([cam]).project(verts[None])[0, 0].numpy()
    lo, hi = vuv.min(0), vuv.max(0)
    H, W = out_size
    s = supersample
    cx, cy = (lo + hi) / 2
    h = (hi[1] - lo[1]) * 1.1
    w = max((hi[0] - lo[0]) * 1.1, h * W / H)
    h = max(h, w * H / W)
    # pixel map of the crop: u' = s·W/w (u − cx + w/2), v' = s·H/h (v − cy + h/2)
    A = torch.tensor([[s * W / w, 0, s * W / w * (w / 2 - cx)], [0, s * H / h, s * H / h * (h / 2 - cy)],
                      [0, 0, 1]], dtype=torch.float64)
    K = A @ cam.K.to(torch.float64)
    rig = CameraRig.from_cameras([PinholeCamera(K, cam.R, cam.t, s * W, s * H)])
    palette = rng.integers(30, 256, size=(mesh.skeleton.n_bones, 3)).astype(np.uint8)
    colours = front_back_colours(mesh, palette, rng) if front_back else palette[mesh.face_bone.numpy()]
    bg = make_background((s * W, s * H), seed=int(rng.integers(1 << 31)))[0]
    light = rng.normal(size=3) + np.array([0.0, 0.0, 1.5])
    img = render_colour(verts, mesh.faces, colours, rig, background=bg, light_dir=light,
                        ambient=float(rng.uniform(0.3, 0.6)))[0]
    tex = _texture(rng, img.shape[:2])
    body = np.any(img != bg, axis=-1, keepdims=True)
    img = np.where(body, np.clip(img * tex, 0, 255), img).astype(np.uint8)
    crop = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    # a pixel centre at u' in the large image is at (u' + 0.5)/s − 0.5 in the small one
    j2d = (rig.project(joints[None].to(torch.float64))[0, 0].numpy() + 0.5) / s - 0.5
    return crop, j2d, yaw


def render_posebit_images(motions: Sequence[Motion], out: str | Path,
                          posebits: Sequence[Posebit] = THESIS_POOL, per_motion: int = 100,
                          out_size=(128, 64), seed: int = 0, front_back: bool = True) -> Path:
    """Render ``per_motion`` images of each motion into an :mod:`.imageset` directory.

    Args:
        motions: thesis31 motions (e.g. :func:`~posenet_hybrid.body.retarget.retarget` results).
        out: output directory (``images/``, ``labels.csv``, ``joints2d.npy``, ``meta.json``).
        posebits: the pool whose labels are stored (all of them, for later selection).
        per_motion: images per motion, frames drawn uniformly without replacement.
        out_size: ``(height, width)`` of the saved images.
        seed: seeds frames, viewpoints, colours and backgrounds.
        front_back: front/back cues in the colours (:func:`front_back_colours`).
    """
    if per_motion < 1:
        raise ConfigError(f"per_motion must be ≥ 1, got {per_motion}")
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    files, labels, joints2d, sources, yaws, frame_ids = [], [], [], [], [], []
    bar = tqdm(total=per_motion * len(motions), desc=f"render {out.name}", unit="img")
    for m in motions:
        mesh = BodyMesh(m.skeleton)
        chain = KinematicChain(m.skeleton, torch.float64)
        frames = rng.choice(len(m), size=min(per_motion, len(m)), replace=False)
        J = chain.joint_positions(m.poses[frames])
        bits = evaluate(list(posebits), J, m.skeleton)
        cam = [i for i, p in enumerate(posebits) if p.kind == "camera"]
        for k, f in enumerate(frames):
            img, j2d, yaw = render_sample(mesh, chain, m.poses[int(f)], rng, out_size,
                                          front_back=front_back)
            if cam:  # camera posebits: towards this image's camera, in the ground plane
                toward = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0], dtype=J.dtype)
                bits[k, cam] = evaluate([posebits[i] for i in cam], J[k:k + 1], m.skeleton, toward)[0]
            name = f"images/{len(files):06d}.png"
            cv2.imwrite(str(out / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            files.append(name)
            labels.append(bits[k])
            joints2d.append(torch.from_numpy(j2d))
            sources.append(m.name)
            yaws.append(yaw)
            frame_ids.append(int(f))
            bar.update()
    bar.close()
    meta = {"posebits": [p.name for p in posebits], "sources": sources, "frames": frame_ids,
            "yaw": yaws,
            "frames_per_motion": per_motion, "image_size": list(out_size), "seed": seed,
            "front_back_cues": front_back,
            "joint_names": list(motions[0].skeleton.joint_names) if motions else []}
    save_image_set(out, files, [p.name for p in posebits], torch.stack(labels),
                   torch.stack(joints2d).float(), meta)
    (out / "posebits.json").write_text(json.dumps(
        [{"name": p.name, "kind": p.kind, "joints": list(p.joints), "threshold": p.threshold,
          "greater": p.greater, "direction": p.direction, "question": p.question}
         for p in posebits], indent=1))
    return out
