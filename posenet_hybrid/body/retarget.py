"""Retarget motion of CMU (BVH, ASF/AMC, expmap) and DeepMimic skeletons onto :func:`thesis31`.

Per frame, bone directions and orientations of the source are matched on the
target, top-down through the tree:

1. the pelvis frame from the hip line and the spine direction gives the root
   rotation, the source root position its translation;
2. the chest frame (shoulder line, neck direction) gives the 3 spine angles;
3. every ball joint (hips, shoulders) from the limb's direction and the plane
   in which its hinge (knee, elbow) bends — the frame ``(d, n)`` with ``d``
   the upper segment and ``n = d × d_lower`` — so the twist follows the
   source; the hinge angle from the angle between the segments;
4. ankles, wrists and the neck from the foot, hand and head directions;

all angles clamped to the joint limits (§2.7.1), then a few damped
Gauss-Newton steps on the joint positions (analytic Jacobian, Eq. 2.58,
batched over all frames) polish what the 1-DoF joints could not follow.

The target gets the subject's proportions: rigid offsets inside the pelvis,
chest and feet are taken from the source rest pose, limb segments keep the
thesis31 rest directions (straight down) with the source's lengths.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import ShapeError
from ..geometry import so3
from .kinematics import KinematicChain, root_twist
from .motion import Motion
from .presets import is_thesis31, thesis31
from .skeleton import Skeleton

# Source axes → thesis31 axes (x forward, y left, z up).
_CMU_AXES = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # CMU: x left, y up, z forward
_DEEPMIMIC_AXES = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]  # x forward, y up, z right

# thesis31 joint → source joint name candidates (first present wins), per skeleton family.
_FAMILIES: dict[str, dict] = {
    "cmu_bvh": {
        "axes": _CMU_AXES,
        "detect": (("LeftHip", "LeftKnee"), ()),
        "map": {
            "root": "Hips", "spine": "lowerback", "chest": "Chest2", "neck": "Neck",
            "head": "Head", "head_end": "Head_end",
            **{f"{s}_{t}": f"{S}{n}" for s, S in (("left", "Left"), ("right", "Right"))
               for t, n in (("hip", "Hip"), ("knee", "Knee"), ("ankle", "Ankle"), ("toe", "Toe"),
                            ("toes_end", "Toe_end"), ("sternoclavicular", "Collar"),
                            ("shoulder", "Shoulder"), ("elbow", "Elbow"), ("wrist", "Wrist"))},
            "left_knuckles": "LFingers", "right_knuckles": "RFingers",
            "left_fingers_end": "LFingers_end", "right_fingers_end": "RFingers_end",
        },
    },
    "cmu_asf": {
        "axes": _CMU_AXES,
        "detect": (("lfemur", "ltibia"), ()),
        "map": {
            "root": "root", "spine": "upperback", "chest": "thorax", "neck": "upperneck",
            "head": "head", "head_end": "head_end",
            **{f"{s}_{t}": f"{c}{n}" for s, c in (("left", "l"), ("right", "r"))
               for t, n in (("hip", "femur"), ("knee", "tibia"), ("ankle", "foot"),
                            ("toe", "toes"), ("toes_end", "toes_end"),
                            ("sternoclavicular", "clavicle"), ("shoulder", "humerus"),
                            ("elbow", "radius"), ("wrist", "wrist"), ("knuckles", "fingers"),
                            ("fingers_end", "fingers_end"))},
        },
    },
    "deepmimic": {
        "axes": _DEEPMIMIC_AXES,
        "detect": (("right_knee", "chest"), ("spine",)),
        "map": {
            "root": "root", "spine": "chest", "neck": "neck", "head_end": "neck_end",
            "left_toes_end": "left_ankle_end", "right_toes_end": "right_ankle_end",
            **{f"{s}_{t}": f"{s}_{t}" for s in ("left", "right")
               for t in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")},
        },
    },
}

# Target joints whose offset from the parent is rigid (taken from the source rest pose).
_RIGID = {"spine", "chest", "neck", "head", "head_end", "left_hip", "right_hip", "left_toe",
          "right_toe", "left_toes_end", "right_toes_end", "left_sternoclavicular",
          "right_sternoclavicular", "left_shoulder", "right_shoulder"}


@dataclass
class RetargetResult:
    """Retargeted motion and its fit.

    Attributes:
        motion: the motion on the subject-scaled thesis31 skeleton.
        mapped_joints: thesis31 joint names that had a source counterpart.
        per_frame_error: ``(T,)`` mean joint position error (m) over the mapped joints.
        mean_error: scalar mean of ``per_frame_error`` (m).
    """

    motion: Motion
    mapped_joints: list[str]
    per_frame_error: torch.Tensor
    mean_error: float


def detect_family(skeleton: Skeleton) -> str:
    """Name of the skeleton family (``cmu_bvh``, ``cmu_asf``, ``deepmimic``) by its joint names."""
    names = set(skeleton.joint_names)
    for name, fam in _FAMILIES.items():
        required, excluded = fam["detect"]
        if names.issuperset(required) and not names.intersection(excluded):
            return name
    raise ShapeError(
        f"cannot retarget skeleton {skeleton.name!r}: not a CMU (BVH/ASF/expmap) or DeepMimic "
        f"skeleton (joints: {', '.join(skeleton.joint_names[:8])}, ...)"
    )


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _frame(primary: torch.Tensor, secondary: torch.Tensor, primary_axis: int,
           secondary_axis: int) -> torch.Tensor:
    """Rotation whose column ``primary_axis`` is ``primary`` and column ``secondary_axis`` lies
    in the plane of ``primary`` and ``secondary``: ``(..., 3), (..., 3) -> (..., 3, 3)``."""
    a = _unit(primary)
    b = _unit(secondary - (secondary * a).sum(-1, keepdim=True) * a)
    c = torch.cross(a, b, dim=-1)
    cols = [None, None, None]
    cols[primary_axis], cols[secondary_axis] = a, b
    third = 3 - primary_axis - secondary_axis
    # keep it right-handed: e_p × e_s = ±e_third
    sign = 1.0 if (primary_axis, secondary_axis) in ((0, 1), (1, 2), (2, 0)) else -1.0
    cols[third] = sign * c
    return torch.stack(cols, dim=-1)


def _angle_about(axis: torch.Tensor, v0: torch.Tensor, v1: torch.Tensor) -> torch.Tensor:
    """Signed angle about ``axis`` from ``v0`` to ``v1`` after projecting both on its normal plane."""
    a = _unit(axis)
    p0 = v0 - (v0 * a).sum(-1, keepdim=True) * a
    p1 = v1 - (v1 * a).sum(-1, keepdim=True) * a
    return torch.atan2((a * torch.cross(p0, p1, dim=-1)).sum(-1), (p0 * p1).sum(-1))


def _target_skeleton(src_rest: dict[str, torch.Tensor], base: Skeleton) -> Skeleton:
    """thesis31 with the subject's proportions (see module docstring)."""
    rest = base.rest_positions.clone()
    names = base.joint_names
    out = rest.clone()
    root = src_rest.get("root")
    if root is not None:
        out[0] = root
    for j in range(1, base.n_joints):
        p = base.parents[j]
        name = names[j]
        default = rest[j] - rest[p]
        vec = default
        # nearest mapped ancestor for length/offset reference
        pj = p
        if name in src_rest:
            while pj > 0 and names[pj] not in src_rest:
                pj = base.parents[pj]
            if names[pj] in src_rest:
                src_vec = src_rest[name] - src_rest[names[pj]]
                span = out[p] - out[pj]
                if name in _RIGID or pj != p:
                    vec = src_vec - span
                else:
                    vec = _unit(default) * src_vec.norm()
        elif name.endswith("_hip_root"):
            side = name.split("_")[0]
            hip = src_rest.get(f"{side}_hip")
            if hip is not None and root is not None:
                vec = 0.3 * (hip - root)
        out[j] = out[p] + vec
    return base.with_rest_positions(out, name="thesis31_retargeted")


def retarget(motion: Motion, target: Skeleton | None = None, refine_steps: int = 5,
             damping: float = 1e-3) -> RetargetResult:
    """Map a CMU or DeepMimic motion onto thesis31 with the subject's proportions.

    Args:
        motion: source motion in metres (read with the right ``scale``; CMU: 0.056444).
        target: template skeleton (default :func:`thesis31`); its joint names must be thesis31's.
        refine_steps: damped Gauss-Newton steps on joint positions after the analytic fit.
        damping: Levenberg-Marquardt damping (relative to the mean diagonal of ``JᵀJ``).

    Returns:
        :class:`RetargetResult` with the ``(T, 31)`` motion and the joint position error left.
    """
    fam = _FAMILIES[detect_family(motion.skeleton)]
    base = target or thesis31()
    M = torch.tensor(fam["axes"], dtype=torch.float64)
    src = motion.skeleton
    src_chain = KinematicChain(src, dtype=torch.float64)
    P = src_chain.joint_positions(motion.poses.to(torch.float64)) @ M.T  # (T, Js, 3)
    rest_src = src.rest_positions @ M.T
    mapping = {t: s for t, s in fam["map"].items() if s in src.joint_names and t in base.joint_names}
    src_rest = {t: rest_src[src.joint_index(s)] for t, s in mapping.items()}
    pos = {t: P[:, src.joint_index(s)] for t, s in mapping.items()}
    skel = _target_skeleton(src_rest, base)
    chain = KinematicChain(skel, dtype=torch.float64)
    T = P.shape[0]
    R0 = skel.rest_positions
    J = {n: i for i, n in enumerate(skel.joint_names)}
    x = torch.zeros(T, skel.pose_dim, dtype=torch.float64)

    def dof(name: str) -> int:
        return 6 + skel.dof_index(name)

    def set_ball(joint: str, R_local: torch.Tensor) -> None:
        names = [d.name for d in skel.dofs if skel.joint_names[d.joint] == joint]
        axes = torch.tensor([skel.dofs[skel.dof_index(n)].axis for n in names], dtype=torch.float64)
        ang = so3.euler_angles(R_local, axes)
        for k, n in enumerate(names):
            x[:, dof(n)] = ang[:, k]

    def bone_R(joint: str) -> torch.Tensor:
        return chain.state(skel.clamp_to_limits(x), axes=False).R[:, J[joint]]

    # 1. root: pelvis frame (hip line = y, spine direction = z).
    up_name = "chest" if "chest" in pos else "spine"
    F = _frame(pos["left_hip"] - pos["right_hip"],
               pos[up_name] - 0.5 * (pos["left_hip"] + pos["right_hip"]), 1, 2)
    F0 = _frame(R0[J["left_hip"]] - R0[J["right_hip"]],
                R0[J[up_name]] - 0.5 * (R0[J["left_hip"]] + R0[J["right_hip"]]), 1, 2)
    R_root = F @ F0.T
    x[:, :6] = root_twist(R_root, pos["root"], R0[0])
    # 2. spine: chest frame (shoulder line = y, neck direction = z).
    top = "neck" if "neck" in pos else "head"
    Fc = _frame(pos["left_shoulder"] - pos["right_shoulder"],
                pos[top] - 0.5 * (pos["left_shoulder"] + pos["right_shoulder"]), 1, 2)
    Fc0 = _frame(R0[J["left_shoulder"]] - R0[J["right_shoulder"]],
                 R0[J[top]] - 0.5 * (R0[J["left_shoulder"]] + R0[J["right_shoulder"]]), 1, 2)
    set_ball("spine", R_root.transpose(-1, -2) @ (Fc @ Fc0.T))
    x[:] = skel.clamp_to_limits(x)
    # 3. hips and shoulders from limb direction + hinge plane; hinges from segment angles.
    limbs = [("hip", "knee", "ankle", "knee_flexion", "root"),
             ("shoulder", "elbow", "wrist", "elbow_flexion", "chest")]
    for side in ("left", "right"):
        for upper, mid, end, hinge, parent in limbs:
            u, m, e = f"{side}_{upper}", f"{side}_{mid}", f"{side}_{end}"
            if not all(k in pos for k in (u, m, e)):
                continue
            axis = torch.tensor(skel.dofs[skel.dof_index(f"{side}_{hinge}")].axis,
                                dtype=torch.float64)
            d = pos[m] - pos[u]
            n = torch.cross(d, pos[e] - pos[m], dim=-1)
            R_par = bone_R(parent)
            # fallback bend plane for straight limbs: the parent's hinge-axis direction
            fallback = (R_par @ axis[:, None])[..., 0]
            weight = (n.norm(dim=-1, keepdim=True) / (d.norm(dim=-1, keepdim=True) ** 2 + 1e-12))
            n = torch.where(weight > 0.05, n, fallback * d.norm(dim=-1, keepdim=True) ** 2)
            d0 = R0[J[m]] - R0[J[u]]
            R_upper = _frame(d, n, 2, 1) @ _frame(d0, axis.expand_as(d0), 2, 1).T
            set_ball(u, R_par.transpose(-1, -2) @ R_upper)
            x[:] = skel.clamp_to_limits(x)
            R_u = bone_R(u)
            x[:, dof(f"{side}_{hinge}")] = _angle_about(
                (R_u @ axis[:, None])[..., 0], d, pos[e] - pos[m])
    x[:] = skel.clamp_to_limits(x)
    # 4. ankles, wrists (1 DoF) and the neck (2 DoF) from foot, hand and head directions.
    for side in ("left", "right"):
        for joint, tip, name in (("ankle", "toe", "ankle_flexion"),
                                 ("wrist", "knuckles", "wrist_flexion")):
            a, b = f"{side}_{joint}", f"{side}_{tip}"
            if a not in pos or b not in pos:
                continue
            axis = torch.tensor(skel.dofs[skel.dof_index(f"{side}_{name}")].axis,
                                dtype=torch.float64)
            R_par = bone_R(skel.joint_names[skel.parents[J[a]]])
            v = (R_par.transpose(-1, -2) @ (pos[b] - pos[a])[..., None])[..., 0]
            x[:, dof(f"{side}_{name}")] = _angle_about(axis.expand_as(v), R0[J[b]] - R0[J[a]], v)
    head_tip = "head_end" if "head_end" in pos else ("head" if "head" in pos else None)
    if head_tip is not None and "neck" in pos:
        R_par = bone_R("chest")
        dloc = _unit((R_par.transpose(-1, -2) @ (pos[head_tip] - pos["neck"])[..., None])[..., 0])
        # R_flex(a) R_lat(b) e_z = (cos b sin a, sin b, cos b cos a) for axes +y, −x
        x[:, dof("neck_lateral")] = torch.atan2(dloc[:, 1], dloc[:, [0, 2]].norm(dim=-1))
        x[:, dof("neck_flexion")] = torch.atan2(dloc[:, 0], dloc[:, 2])
    x = skel.clamp_to_limits(x)
    # 5. damped Gauss-Newton on the mapped joint positions (all frames at once).
    idx = torch.tensor([J[t] for t in mapping])
    target_pos = torch.stack([pos[t] for t in mapping], dim=1)  # (T, K, 3)
    pts = R0[idx]
    bone = torch.tensor([skel.joint_bone[i] for i in idx.tolist()])
    for _ in range(refine_steps):
        r = (chain.transform_points(x, pts, bone) - target_pos).reshape(T, -1)
        Jm = chain.pose_jacobian(x, pts, bone).reshape(T, -1, skel.pose_dim)
        H = Jm.transpose(1, 2) @ Jm
        lam = damping * H.diagonal(dim1=1, dim2=2).mean(-1)
        H = H + lam[:, None, None] * torch.eye(skel.pose_dim, dtype=torch.float64)
        dx = -torch.linalg.solve(H, (Jm.transpose(1, 2) @ r[..., None]))[..., 0]
        x_new = skel.clamp_to_limits(chain.retract(x, dx))
        r_new = (chain.transform_points(x_new, pts, bone) - target_pos).reshape(T, -1)
        better = (r_new.square().sum(-1) < r.square().sum(-1))[:, None]
        x = torch.where(better, x_new, x)
    err = (chain.transform_points(x, pts, bone) - target_pos).norm(dim=-1).mean(-1)
    out = Motion(skel, x, fps=motion.fps, name=motion.name)
    return RetargetResult(out, list(mapping), err, float(err.mean()))


def to_thesis31(motion: Motion) -> Motion:
    """``motion`` on thesis31: as it is if its skeleton already is one (:func:`is_thesis31`), else
    the motion of :func:`retarget` (the subject's proportions)."""
    return motion if is_thesis31(motion.skeleton) else retarget(motion).motion
