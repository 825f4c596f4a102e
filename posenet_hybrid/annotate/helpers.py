"""Helper pictures for the annotation questions (thesis §6.6, Fig. 6.8a).

"Helpers shown to workers": for every posebit the annotation page shows the body model
in a pose where the posebit is true and in one where it is false. The poses are
*searched*, not designed: candidates are the built-in procedural motions
(:func:`~posenet_hybrid.data.procedural.procedural_motion`, all of
:data:`~posenet_hybrid.data.procedural.MOTIONS`), random perturbations of them and
random poses inside a shrunk range of the joint limits, all seeded. For each posebit
:func:`~posenet_hybrid.posebits.definitions.evaluate` splits them into true and false;
each side is taken from the poses far from the posebit's decision boundary: their feature
clears the threshold by :data:`MARGIN` (on each side the largest fraction of it that some
candidate clears), so neither picture is a borderline case; among those the pair is the
closest one (RMS joint distance, plus a preference for poses near the rest pose), so the two
pictures contrast mainly in what the question asks.

Each picture shows the pose as a stick figure in two views, projected with
:class:`~posenet_hybrid.geometry.camera.PinholeCamera` s: from the front (the person
faces the viewer, so the person's *left* is on the picture's right) and from the
person's right side (facing right). The head carries a face (a nose pointing where the
person faces, and eyes when they face the viewer), so the figure's front is visible in the
side view. Camera posebits (:data:`~posenet_hybrid.posebits.definitions.CAMERA_POOL`) are
about the view, so their examples are searched among the candidates turned by seeded random
yaws, and their pictures show the camera's own view beside a side view with the camera to the
right (depth order and facing read off directly). The person's left limbs are blue, the right
limbs red, and the joints the
question is about are marked orange (joined by a dashed line for distance posebits).

:func:`mocap_examples` draws MoCap poses of a posebyte class the same way for the
retrieval view (Fig. 6.13).

Pictures are generated once per posebit set and cached on disk
(``<cache>/<digest>/``, the digest hashing the posebit definitions and
:data:`VERSION`), with an ``index.json`` naming the files and the features of the
chosen poses.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import torch

from .._paths import safe_join
from ..errors import FormatError

VERSION = 5
#: Margin by which a chosen pose's feature should clear the threshold: fraction of body
#: height for distance, relative and camera "nearer" posebits, radians for angle posebits
#: (on a side where no candidate clears it, the largest of :data:`MARGIN_STEPS` times it that
#: one clears); camera "facing" (a cosine) uses :data:`MARGIN_FACING`.
MARGIN = {"distance": 0.15, "relative": 0.15, "angle": math.radians(40), "camera": 0.15}
MARGIN_FACING = 0.6  # cosine: turned less than 53° from facing the camera or from facing away
MARGIN_STEPS = (1.0, 0.75, 0.5, 0.25, 0.125, 0.0)
PANEL = (200, 270)  # width, height of one view (pixels)
_SCALE = 105.0  # pixels per metre
_LEFT, _RIGHT, _MID, _MARK = (200, 110, 40), (45, 45, 215), (80, 80, 80), (0, 140, 255)  # BGR


def candidate_poses(skeleton=None, n_random: int = 1500, seed: int = 0) -> torch.Tensor:
    """Candidate poses ``(N, D)`` float64 with the root at its rest pose (no root twist).

    The procedural motions (4 s each at 10 fps), ``n_random`` random perturbations of
    them (Gaussian, σ = 0.35 rad) and ``n_random`` poses drawn uniformly in 60 % of each
    joint's range; all clamped to the limits. Random draws use
    ``torch.Generator().manual_seed(seed)``.
    """
    from ..body.presets import thesis31
    from ..data.procedural import MOTIONS, procedural_motion

    skel = skeleton or thesis31()
    base = torch.cat([procedural_motion(k, seconds=4.0, fps=10.0, skeleton=skel).poses
                      for k in MOTIONS]).to(torch.float64)
    base[:, :6] = 0
    gen = torch.Generator().manual_seed(int(seed))
    lo, hi = skel.limits(torch.float64)
    pick = torch.randint(base.shape[0], (n_random,), generator=gen)
    noisy = base[pick].clone()
    noisy[:, 6:] += 0.35 * torch.randn(n_random, skel.n_dofs, generator=gen, dtype=torch.float64)
    uniform = torch.zeros(n_random, skel.pose_dim, dtype=torch.float64)
    u = torch.rand(n_random, skel.n_dofs, generator=gen, dtype=torch.float64)
    uniform[:, 6:] = 0.6 * (lo[6:] + (hi[6:] - lo[6:]) * u)
    return skel.clamp_to_limits(torch.cat([base, noisy, uniform]))


def find_examples(posebits: Sequence, joints: torch.Tensor, skeleton
                  ) -> list[tuple[int | None, int | None]]:
    """For each posebit the indices ``(yes, no)`` of an illustrating pair of poses.

    Args:
        posebits: ``m`` posebits.
        joints: ``(N, J, 3)`` candidate joint positions (m).
        skeleton: their skeleton.

    Returns:
        ``m`` pairs; an entry is ``None`` where no candidate has that value. The pair
        minimises ``d(yes, no) + ½ (d(yes, rest) + d(no, rest))`` (RMS joint distances)
        over the candidates whose feature clears the threshold by :data:`MARGIN` (on
        each side by the largest of ``MARGIN ·`` :data:`MARGIN_STEPS` that some candidate
        clears): examples far from the decision boundary, not borderline ones.
    """
    from ..posebits.database import pairwise_pose_distance
    from ..posebits.definitions import evaluate, features

    bits = evaluate(list(posebits), joints, skeleton)
    feats = features(list(posebits), joints, skeleton)
    rest = skeleton.rest_positions.to(joints)[None]
    to_rest = pairwise_pose_distance(joints, rest)[:, 0]
    out = []
    for k, p in enumerate(posebits):
        gap = (feats[:, k] - p.threshold).abs()
        margin = MARGIN_FACING if p.direction == "facing" else MARGIN[p.kind]
        sets = []
        for value in (True, False):
            for f in MARGIN_STEPS:
                idx = torch.nonzero((bits[:, k] == value) & (gap >= f * margin)).flatten()
                if idx.numel():
                    break
            sets.append(idx)
        yes, no = sets
        if yes.numel() == 0 or no.numel() == 0:
            out.append((int(yes[0]) if yes.numel() else None, int(no[0]) if no.numel() else None))
            continue
        cost = (pairwise_pose_distance(joints[yes], joints[no])
                + 0.5 * (to_rest[yes][:, None] + to_rest[no][None, :]))
        flat = int(cost.argmin())
        out.append((int(yes[flat // no.numel()]), int(no[flat % no.numel()])))
    return out


def _cameras():
    """Front view (camera on +x looking at −x) and right-side view (camera on −y looking at +y)."""
    from ..geometry.camera import PinholeCamera

    w, h = PANEL
    dist, f = 8.0, _SCALE * 8.0
    K = torch.tensor([[f, 0, w / 2], [0, f, h * 0.535], [0, 0, 1]], dtype=torch.float64)
    target = torch.tensor([0.0, 0.0, 1.08], dtype=torch.float64)
    cams = []
    for forward in (torch.tensor([-1.0, 0, 0]), torch.tensor([0, 1.0, 0])):
        forward = forward.to(torch.float64)
        down = torch.tensor([0, 0, -1.0], dtype=torch.float64)
        right = torch.linalg.cross(down, forward)
        R = torch.stack([right, down, forward])
        C = target - dist * forward
        cams.append(PinholeCamera(K, R, -R @ C, w, h))
    return cams


def _side_colour(name: str):
    return _LEFT if name.startswith("left_") else _RIGHT if name.startswith("right_") else _MID


#: Panel titles of :func:`render_pose`: body posebits (the person faces the first camera) and
#: camera posebits (the first camera is "the camera" of the question).
TITLES = ("front (facing you)", "side (from the right)")
CAMERA_TITLES = ("the camera's view", "side (camera to the right)")


def render_pose(joints: torch.Tensor, skeleton, marked: Sequence[str] = (), line: bool = False,
                titles: Sequence[str] = TITLES) -> np.ndarray:
    """Stick figure of one pose in the front and side views, ``(H, 2W, 3)`` uint8 BGR.

    Args:
        joints: ``(J, 3)`` joint positions (m); drawn with the lowest joint on the ground
            and the root above the origin.
        skeleton: gives names and parents.
        marked: joint names drawn as orange dots.
        line: join the first two marked joints by a dashed line (distance posebits).
        titles: the two panels' captions (:data:`TITLES`, :data:`CAMERA_TITLES`).
    """
    P = joints.detach().to(torch.float64).clone()
    P[:, :2] -= P[0, :2].clone()
    P[:, 2] -= P[:, 2].min()
    w, h = PANEL
    panels = []
    names = skeleton.joint_names
    for cam, title in zip(_cameras(), titles, strict=True):
        img = np.full((h, w, 3), 255, np.uint8)
        uv, z = (t.numpy() for t in cam.project_with_depth(P))
        ground = cam.project(torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64))[0, 1].item()
        cv2.line(img, (0, int(ground)), (w, int(ground)), (205, 205, 205), 2)
        segs = [(j, p) for j, p in enumerate(skeleton.parents)
                if p >= 0 and float((P[j] - P[p]).norm()) > 0.03]
        segs.sort(key=lambda s: -(z[s[0]] + z[s[1]]))  # far first (painter's order)
        for j, p in segs:
            a, b = tuple(np.round(uv[p]).astype(int)), tuple(np.round(uv[j]).astype(int))
            cv2.line(img, a, b, _side_colour(names[j]), 5, cv2.LINE_AA)
        if "head" in names:
            _draw_head(img, cam, P, names)
        idx = [names.index(n) for n in marked if n in names]
        if line and len(idx) >= 2:
            a, b = uv[idx[0]], uv[idx[1]]
            n = max(int(np.linalg.norm(b - a) / 8), 1)
            for s in range(0, n, 2):
                p0, p1 = a + (b - a) * s / n, a + (b - a) * min(s + 1, n) / n
                cv2.line(img, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)),
                         _MARK, 2, cv2.LINE_AA)
        for j in idx:
            c = tuple(np.round(uv[j]).astype(int))
            cv2.circle(img, c, 7, _MARK, -1, cv2.LINE_AA)
            cv2.circle(img, c, 7, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (60, 60, 60), 1,
                    cv2.LINE_AA)
        panels.append(img)
    sep = np.full((h, 2, 3), 220, np.uint8)
    return np.concatenate([panels[0], sep, panels[1]], 1)


def _pt(cam, p: torch.Tensor) -> tuple[np.ndarray, float]:
    uv, z = cam.project_with_depth(p[None])
    return uv[0].numpy(), float(z[0])


def _draw_head(img: np.ndarray, cam, P: torch.Tensor, names: Sequence[str]) -> None:
    """The head as a circle with a face: a nose pointing where the person faces (forward =
    shoulders line × head axis) and, when the face is turned to the camera, two eyes."""
    head = names.index("head")
    end = names.index("head_end") if "head_end" in names else head
    c3 = (P[head] + P[end]) / 2
    axis = P[end] - P[head]
    r3 = max(0.5 * float(axis.norm()), 0.05)
    up = axis / axis.norm().clamp_min(1e-9)
    if "left_shoulder" in names and "right_shoulder" in names:
        left = P[names.index("left_shoulder")] - P[names.index("right_shoulder")]
    else:
        left = torch.tensor([0.0, 1.0, 0.0], dtype=P.dtype)
    left = left - (left @ up) * up
    left = left / left.norm().clamp_min(1e-9)
    fwd = torch.linalg.cross(left, up)
    c, zc = _pt(cam, c3)
    r = max(int(round(np.linalg.norm(_pt(cam, c3 + r3 * up)[0] - c))) + 3, 6)
    ci = tuple(np.round(c).astype(int))
    cv2.circle(img, ci, r, (235, 235, 235), -1, cv2.LINE_AA)
    cv2.circle(img, ci, r, _MID, 3, cv2.LINE_AA)
    tip = _pt(cam, c3 + 2.5 * r3 * fwd - 0.2 * r3 * up)[0]
    base = [_pt(cam, c3 + 0.7 * r3 * fwd + s * r3 * up)[0] for s in (0.45, -0.6)]
    if np.linalg.norm(tip - c) > 0.55 * r:  # the nose sticks out (side views)
        tri = np.round(np.stack([base[0], tip, base[1]])).astype(np.int32)
        cv2.fillConvexPoly(img, tri, _MID, cv2.LINE_AA)
    for s in (1.0, -1.0):  # eyes on the face side, when it is turned to the camera
        e3 = c3 + 0.8 * r3 * fwd + 0.3 * r3 * up + s * 0.42 * r3 * left
        e, ze = _pt(cam, e3)
        if ze < zc:
            cv2.circle(img, tuple(np.round(e).astype(int)), 2, (40, 40, 40), -1, cv2.LINE_AA)
    if float(fwd @ (-_cam_forward(cam))) > 0.7:  # facing the camera: a small nose mark
        cv2.circle(img, tuple(np.round(_pt(cam, c3 + r3 * fwd - 0.25 * r3 * up)[0]).astype(int)),
                   2, _MID, -1, cv2.LINE_AA)


def _cam_forward(cam) -> torch.Tensor:
    """The viewing direction (world) of a camera: the third row of ``R``."""
    return cam.R[2].to(torch.float64)


def posebit_digest(posebits: Sequence, seed: int = 0, n_random: int = 1500) -> str:
    """Cache key: SHA-256 (16 hex digits) of the posebit definitions, the candidate poses
    (``seed``, ``n_random``) and :data:`VERSION`."""
    blob = json.dumps([[asdict(p) for p in posebits], seed, n_random, VERSION, PANEL],
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def helper_pictures(posebits: Sequence, cache_dir: str | Path, seed: int = 0,
                    n_random: int = 1500) -> tuple[Path, dict]:
    """Helper pictures of every posebit, generated on the first call and cached.

    Args:
        posebits: the posebit set.
        cache_dir: the cache folder; the pictures go to ``cache_dir/<digest>/``.
        seed: seed of the random candidate poses (:func:`candidate_poses`).
        n_random: number of random candidates of each kind.

    Returns:
        ``(folder, index)``: ``index[name] = {"yes": file or None, "no": file or None,
        "yes_feature": float, "no_feature": float}``, files relative to ``folder``
        (``<k>_yes.png`` for the ``k``-th posebit).
    """
    from ..body.kinematics import KinematicChain
    from ..body.presets import thesis31
    from ..posebits.definitions import features

    folder = Path(cache_dir) / posebit_digest(posebits, seed, n_random)
    index_path = folder / "index.json"
    if index_path.is_file():
        try:
            index = json.loads(index_path.read_text())
            files = [f for v in index.values() for f in (v["yes"], v["no"]) if f]
            if set(index) == {p.name for p in posebits} and all(
                    safe_join(folder, f, source=index_path).is_file() for f in files):
                return folder, index
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, AttributeError,
                FormatError):
            pass  # a damaged cache (or one naming files outside its folder) is rebuilt
    skel = thesis31()
    x = candidate_poses(skel, n_random, seed)
    J = KinematicChain(skel, dtype=torch.float64).joint_positions(x)
    cam = [k for k, p in enumerate(posebits) if p.kind == "camera"]
    body = [k for k in range(len(posebits)) if k not in cam]
    pairs: list = [None] * len(posebits)
    feats = torch.zeros(J.shape[0], len(posebits), dtype=torch.float64)
    Jc = J
    if cam:  # camera posebits: the candidates turned by seeded yaws about the root's vertical
        yaw = 2 * math.pi * torch.rand(J.shape[0], generator=torch.Generator().manual_seed(seed + 1),
                                       dtype=torch.float64)
        c, s_ = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
        d = J - J[:, :1]
        Jc = J.clone()
        Jc[..., 0] = J[:, :1, 0] + c * d[..., 0] - s_ * d[..., 1]
        Jc[..., 1] = J[:, :1, 1] + s_ * d[..., 0] + c * d[..., 1]
    for ks, JJ in ((body, J), (cam, Jc)):
        if ks:
            sub = [posebits[k] for k in ks]
            for k, pair in zip(ks, find_examples(sub, JJ, skel), strict=True):
                pairs[k] = pair
            feats[:, ks] = features(sub, JJ, skel)
    folder.mkdir(parents=True, exist_ok=True)
    index = {}
    for k, (p, pair) in enumerate(zip(posebits, pairs, strict=True)):
        entry = {}
        for value, i in zip(("yes", "no"), pair, strict=True):
            entry[value], entry[f"{value}_feature"] = None, None
            if i is None:
                continue
            cam_bit = p.kind == "camera"
            marked = () if p.direction == "facing" else p.joints
            img = render_pose((Jc if cam_bit else J)[i], skel, marked, line=p.kind == "distance",
                              titles=CAMERA_TITLES if cam_bit else TITLES)
            name = f"{k}_{value}.png"
            tmp = folder / f".{name}.tmp.png"
            cv2.imwrite(str(tmp), img)
            tmp.replace(folder / name)
            entry[value], entry[f"{value}_feature"] = name, round(float(feats[i, k]), 5)
        index[p.name] = entry
    tmp = folder / ".index.json.tmp"
    tmp.write_text(json.dumps(index, indent=1))
    tmp.replace(index_path)
    return folder, index


def mocap_examples(db, bits: torch.Tensor, classes: Sequence, per_class: int = 6) -> list[dict]:
    """Stick figures of MoCap poses of posebyte classes (Fig. 6.13) for the retrieval view.

    Args:
        db: a :class:`~posenet_hybrid.posebits.database.MoCapDatabase`.
        bits: ``(N, m)`` bool posebits of its poses.
        classes: posebytes, each ``(m,)`` bool.
        per_class: poses drawn per class, evenly spaced over the class in database order.

    Returns:
        per class ``{"rank", "count", "poses": [{"png": data URI, "source", "frame"}]}``.
    """
    import base64

    B = bits.numpy()
    out = []
    for rank, want in enumerate(classes):
        idx = np.nonzero((B == np.asarray(want)).all(1))[0]
        pick = idx[np.unique(np.linspace(0, len(idx) - 1, min(per_class, len(idx))).round()
                             .astype(int))] if len(idx) else idx
        poses = []
        for j in pick:
            png = cv2.imencode(".png", render_pose(db.joints[j], db.skeleton))[1]
            poses.append({"png": "data:image/png;base64," + base64.b64encode(png).decode(),
                          "source": db.sources[int(db.source[j])], "frame": int(db.frame[j])})
        out.append({"rank": rank, "count": int(len(idx)), "poses": poses})
    return out
