"""Posebit definitions: the three posebit kinds, batched evaluation and the candidate pool (§6.3.1).

A posebit is a boolean geometric relation between body parts (thesis §6.3.1,
Fig. 6.3). Each posebit computes one scalar *feature* from the 3D joint
positions and compares it with a threshold:

1. ``"distance"`` — parts distance: ``‖p_A − p_B‖ / H`` with ``H`` the body
   size (height of the skeleton's rest pose), so thresholds are fractions of
   the body height and carry over to any subject (the thesis scales all
   MoCap poses to a unit template, §6.5). "Close to" is ``feature < t``,
   "far from" ``feature > t``.
2. ``"angle"`` — articulation angle, radians. With joints ``(A, B, C)`` the
   bend at ``B`` is the angle between the segments ``A→B`` and ``B→C``
   (0 for a straight limb); "bent" is ``bend > α``. With two joints
   ``(A, B)`` the feature is the tilt of ``A→B`` from the world vertical
   (+z): "Is the torso upright?" is ``tilt(root→neck) < α`` (the one
   posebit of Fig. 6.11 that refers to gravity rather than to another part).
3. ``"relative"`` — relative position: the signed distance (over ``H``) of
   joint ``A`` to the plane through joint ``B`` whose normal comes from
   reference points of the body: *left* is the hips line ``right_hip →
   left_hip`` when ``B`` is on the lower body and the shoulders line
   ``right_shoulder → left_shoulder`` when ``B`` is on the upper body (Fig. 6.3
   centres the plane at the shoulder with the normal along chest → shoulder);
   *up* is the torso ``root → neck`` made orthogonal to *left*; *forward* is
   ``left × up``. ``direction`` picks the normal (``left``/``right``,
   ``above``/``below``, ``front``/``behind``); the bit is ``feature > t``,
   with ``t = 0`` the half-space test of the thesis.
4. ``"camera"`` — camera-relative (not in the thesis; issue 15): the bit depends on the
   view, so it tells a pose from its left–right mirror turned by 180°, which unlabelled
   2D joints under an orthographic camera cannot (the mirror ambiguity). ``direction``
   ``"nearer"``: joint ``A`` is closer to the camera than joint ``B`` along the camera's
   viewing axis, feature ``(p_A − p_B)·c / H`` with ``c`` the unit vector towards the
   camera; ``"facing"``: the person faces the camera, feature ``f·c`` (a cosine) with ``f``
   the body's forward axis (``left × up`` of the hips line ``right_hip → left_hip`` and the
   torso ``root → neck``, as for relative posebits), joints ``("left_hip", "right_hip")``.
   The joints are given in the frame of the estimator's camera
   (:mod:`.estimate`: the camera on the +x axis looking along −x, so ``c = +x``) unless
   ``toward_camera`` is passed. :func:`camera_vectors` returns the vectors whose dot
   product with ``c`` is the feature, so the estimator evaluates the bits of every
   (pose, yaw) hypothesis without forward kinematics.

Joint positions use the world frame of :func:`~posenet_hybrid.body.presets.thesis31`
(x forward, y left, z up, metres). :func:`evaluate` is batched: one vectorised
computation per kind, no loop over poses. The questions :func:`make_posebit` writes state
the threshold the bit tests ("far from … (more than 0.25 of the body height apart, about
43 cm)", "bent more than 30° from straight"), so an annotator answers what is computed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..body.skeleton import Skeleton
from ..errors import ShapeError
from ..geometry.vector import safe_norm

KINDS = ("distance", "angle", "relative", "camera")
#: The kinds that depend on the pose alone (the thesis' three): the MoCap classes use these.
BODY_KINDS = ("distance", "angle", "relative")
DIRECTIONS = ("left", "right", "above", "below", "front", "behind")
#: Directions of camera-relative posebits.
CAMERA_DIRECTIONS = ("nearer", "facing")

#: Joints whose relative-position plane takes its *left* axis from the shoulders line
#: (all other anchors use the hips line).
_UPPER = ("chest", "neck", "head", "head_end", "sternoclavicular", "shoulder", "elbow", "wrist",
          "knuckles", "fingers_end")


@dataclass(frozen=True)
class Posebit:
    """One posebit: a boolean question about the pose (§6.3.1).

    Attributes:
        name: unique identifier, e.g. ``"right_wrist_above_hips"``.
        kind: ``"distance"``, ``"angle"``, ``"relative"`` or ``"camera"``.
        joints: joint names: ``(A, B)`` for distance, relative and camera, ``(A, B, C)``
            (bend at ``B``) or ``(A, B)`` (tilt of ``A→B`` from vertical) for angle.
        threshold: distance: fraction of body height; angle: radians; relative and camera
            "nearer": signed offset as a fraction of body height (0 = the plane); camera
            "facing": cosine between the body's forward axis and the direction to the camera.
        greater: the bit is true when the feature is above the threshold (``False``: below;
            e.g. "close to", "upright"). Relative and camera posebits always use ``True``.
        direction: relative posebits: one of :data:`DIRECTIONS`; camera posebits: one of
            :data:`CAMERA_DIRECTIONS`.
        question: the question in plain words, as shown to annotators (§6.6).
    """

    name: str
    kind: str
    joints: tuple[str, ...]
    threshold: float
    greater: bool = True
    direction: str | None = None
    question: str = ""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ShapeError(f"posebit {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}")
        n = len(self.joints)
        if self.kind == "angle" and n not in (2, 3) or self.kind != "angle" and n != 2:
            raise ShapeError(f"posebit {self.name!r}: wrong number of joints ({n}) for {self.kind}")
        if self.kind in ("relative", "camera"):
            allowed = DIRECTIONS if self.kind == "relative" else CAMERA_DIRECTIONS
            if self.direction not in allowed:
                raise ShapeError(f"posebit {self.name!r}: direction must be one of {allowed}")
            if not self.greater:
                raise ShapeError(f"posebit {self.name!r}: {self.kind} posebits use greater=True")
        elif self.direction is not None:
            raise ShapeError(f"posebit {self.name!r}: only relative and camera posebits have a "
                             "direction")
        if not math.isfinite(self.threshold):
            raise ShapeError(f"posebit {self.name!r}: threshold must be finite")


def body_size(skeleton: Skeleton) -> float:
    """Body size ``H`` (m): vertical extent of the rest pose (thesis31 at 1.75 m: 1.73 m)."""
    z = skeleton.rest_positions[:, 2]
    return float(z.max() - z.min())


def _uses_shoulders(anchor: str) -> bool:
    base = anchor.removeprefix("left_").removeprefix("right_")
    return base in _UPPER


def _unit(v: torch.Tensor) -> torch.Tensor:
    return v / safe_norm(v, keepdim=True).clamp_min(1e-12)


def _angle(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Angle between ``(..., 3)`` vectors via atan2(|u×v|, u·v) (finite at 0 and π)."""
    return torch.atan2(safe_norm(torch.cross(u, v, dim=-1)), (u * v).sum(-1))


def _check(posebits: Sequence[Posebit], joints: torch.Tensor, skeleton: Skeleton) -> None:
    if joints.dim() != 3 or joints.shape[-1] != 3 or joints.shape[1] != skeleton.n_joints:
        raise ShapeError(f"joints must have shape (B, {skeleton.n_joints}, 3) for skeleton "
                         f"{skeleton.name!r}, got {tuple(joints.shape)}")
    names = [p.name for p in posebits]
    if len(set(names)) != len(names):
        raise ShapeError("posebit names must be unique")
    for p in posebits:
        for j in p.joints:
            if j not in skeleton.joint_names:
                raise ShapeError(f"posebit {p.name!r}: no joint {j!r} in skeleton {skeleton.name!r}")


def is_camera(posebit: Posebit) -> bool:
    """Whether ``posebit`` is camera-relative (its value depends on the view)."""
    return posebit.kind == "camera"


def camera_vectors(posebits: Sequence[Posebit], joints: torch.Tensor, skeleton: Skeleton
                   ) -> torch.Tensor:
    """``(B, m, 3)`` vectors ``v_i`` of camera posebits: the feature is ``v_i · c`` for the unit
    vector ``c`` towards the camera (``"nearer"``: ``(p_A − p_B) / H``, ``"facing"``: the
    body's forward axis; see the module docstring).

    Args:
        posebits: ``m`` posebits, all of kind ``"camera"``.
        joints: ``(B, J, 3)`` joint positions (m).
        skeleton: joint names and body size.
    """
    _check(posebits, joints, skeleton)
    bad = [p.name for p in posebits if not is_camera(p)]
    if bad:
        raise ShapeError(f"camera_vectors needs camera posebits, got {bad}")
    B, m = joints.shape[0], len(posebits)
    out = joints.new_zeros(B, m, 3)
    H = body_size(skeleton)
    idx = skeleton.joint_index
    near = [i for i, p in enumerate(posebits) if p.direction == "nearer"]
    if near:
        a = torch.tensor([idx(posebits[i].joints[0]) for i in near], device=joints.device)
        b = torch.tensor([idx(posebits[i].joints[1]) for i in near], device=joints.device)
        out[:, near] = (joints[:, a] - joints[:, b]) / H
    face = [i for i, p in enumerate(posebits) if p.direction == "facing"]
    if face:
        P = joints
        fwd = []
        for i in face:
            lj, rj = posebits[i].joints
            left = _unit(P[:, idx(lj)] - P[:, idx(rj)])
            t = P[:, idx("neck")] - P[:, idx("root")]
            up = _unit(t - (t * left).sum(-1, keepdim=True) * left)
            fwd.append(torch.cross(left, up, dim=-1))
        out[:, face] = torch.stack(fwd, 1)
    return out


def features(posebits: Sequence[Posebit], joints: torch.Tensor, skeleton: Skeleton,
             toward_camera: torch.Tensor | None = None) -> torch.Tensor:
    """Continuous posebit features ``(B, m)`` of poses ``joints`` ``(B, J, 3)`` (§6.3.1).

    Distance, relative and camera "nearer" features are fractions of the body size
    :func:`body_size`; angle features are radians, camera "facing" a cosine (see the
    module docstring). One vectorised computation per kind, no loop over the batch.

    Args:
        posebits: ``m`` posebits.
        joints: ``(B, J, 3)`` joint positions (m) in the skeleton's joint order.
        skeleton: gives the joint names and the body size.
        toward_camera: camera posebits only: ``(3,)`` or ``(B, 3)`` unit vector from the person
            towards the camera in the frame of ``joints`` (default ``+x``, the estimator's
            camera, :mod:`.estimate`).

    Returns:
        ``(B, m)`` features in the dtype of ``joints``.
    """
    _check(posebits, joints, skeleton)
    B, dev = joints.shape[0], joints.device
    out = joints.new_zeros(B, len(posebits))
    H = body_size(skeleton)
    idx = skeleton.joint_index

    def select(kind, n=None):
        cols = [i for i, p in enumerate(posebits) if p.kind == kind and (n is None or len(p.joints) == n)]
        return cols, [posebits[i] for i in cols]

    def gather(bits, k):
        return joints[:, torch.tensor([idx(p.joints[k]) for p in bits], device=dev)]

    cols, bits = select("distance")
    if cols:
        out[:, cols] = safe_norm(gather(bits, 0) - gather(bits, 1)) / H
    cols, bits = select("angle", 3)
    if cols:
        a, b, c = gather(bits, 0), gather(bits, 1), gather(bits, 2)
        out[:, cols] = _angle(b - a, c - b)
    cols, bits = select("angle", 2)
    if cols:
        up = joints.new_tensor([0.0, 0.0, 1.0]).expand(B, len(cols), 3)
        out[:, cols] = _angle(gather(bits, 1) - gather(bits, 0), up)
    cols, bits = select("relative")
    if cols:
        P = joints
        hips = P[:, idx("left_hip")] - P[:, idx("right_hip")]
        shoulders = P[:, idx("left_shoulder")] - P[:, idx("right_shoulder")]
        torso = P[:, idx("neck")] - P[:, idx("root")]
        upper = torch.tensor([_uses_shoulders(p.joints[1]) for p in bits], device=dev)
        left = _unit(torch.where(upper[None, :, None], shoulders[:, None], hips[:, None]))
        t = torso[:, None].expand_as(left)
        up = _unit(t - (t * left).sum(-1, keepdim=True) * left)
        forward = torch.cross(left, up, dim=-1)
        # DIRECTIONS pairs (left, right), (above, below), (front, behind): axis and sign
        code = [DIRECTIONS.index(p.direction) for p in bits]
        which = torch.tensor([c // 2 for c in code], device=dev)
        sign = joints.new_tensor([-1.0 if c % 2 else 1.0 for c in code])
        normal = torch.stack([left, up, forward], dim=2)  # (B, m_r, 3 axes, 3)
        normal = normal[:, torch.arange(len(cols), device=dev), which]  # (B, m_r, 3)
        d = ((gather(bits, 0) - gather(bits, 1)) * normal).sum(-1)
        out[:, cols] = sign * d / H
    cols, bits = select("camera")
    if cols:
        c = joints.new_tensor([1.0, 0.0, 0.0]) if toward_camera is None else toward_camera.to(joints)
        if c.shape not in ((3,), (B, 3)):
            raise ShapeError(f"toward_camera must have shape (3,) or ({B}, 3), got {tuple(c.shape)}")
        c = _unit(c).expand(B, 3)
        out[:, cols] = (camera_vectors(bits, joints, skeleton) * c[:, None]).sum(-1)
    return out


def evaluate(posebits: Sequence[Posebit], joints: torch.Tensor, skeleton: Skeleton,
             toward_camera: torch.Tensor | None = None) -> torch.Tensor:
    """Posebits ``(B, m)`` bool of poses ``joints`` ``(B, J, 3)`` (§6.3.1, Fig. 6.3).

    Bit ``i`` is ``features[:, i] > threshold_i`` (``<`` when ``greater`` is false);
    see :func:`features` (``toward_camera``: the camera of camera posebits).
    """
    f = features(posebits, joints, skeleton, toward_camera)
    t = f.new_tensor([p.threshold for p in posebits])
    g = torch.tensor([p.greater for p in posebits], dtype=torch.bool, device=f.device)
    return torch.where(g, f > t, f < t)


# --------------------------------------------------------------------------- wording
def _part(joint: str) -> str:
    """``"right_wrist"`` → ``"right wrist"``; ``"root"`` → ``"hips"``; ``"spine"`` → ``"torso"``."""
    return {"root": "hips", "spine": "torso"}.get(joint, joint.replace("_", " "))


_REL_WORDS = {"left": "to the left of", "right": "to the right of", "above": "above",
              "below": "below", "front": "in front of", "behind": "behind"}
_OPPOSITE = {"left": "to the right of it", "right": "to the left of it", "above": "below it",
             "below": "above it", "front": "behind it", "behind": "in front of it"}


#: Height (m) of the person the distances in questions are given for: thesis31 at 1.75 m has
#: the body size H = 1.73 m (:func:`body_size`), so 0.10 H reads "about 17 cm".
QUESTION_HEIGHT_M = 1.73


def _fraction(t: float) -> str:
    """``0.25`` → ``"0.25"``, ``0.1`` → ``"0.10"``, ``0.3174`` → ``"0.32"`` (of the body height)."""
    return f"{t:.2f}"


def _question(kind: str, joints: tuple[str, ...], greater: bool, direction: str | None,
              threshold: float) -> str:
    """The question shown to annotators; it states the threshold the bit actually tests.

    Distances are fractions of the body height with their length on a 1.75 m person
    (:data:`QUESTION_HEIGHT_M`), angles in degrees "from straight" or "of vertical".
    """
    a = _part(joints[0])
    verb = "Are" if a == "hips" else "Is"
    if kind == "camera":
        if direction == "facing":
            base = "Is the person facing the camera (the front of the hips turned towards it"
            if abs(threshold) < 1e-9:
                return base + ")?"
            deg = round(math.degrees(math.acos(max(-1.0, min(1.0, threshold)))))
            return base + f", less than {deg}° away from facing it)?"
        base = f"{verb} the {a} closer to the camera than the {_part(joints[1])}"
        if abs(threshold) < 1e-9:
            return base + "?"
        cm = round(100 * abs(threshold) * QUESTION_HEIGHT_M)
        return base + (f", by more than {cm} cm?" if threshold > 0
                       else f", or less than {cm} cm farther away?")
    if kind == "distance":
        cm = round(100 * threshold * QUESTION_HEIGHT_M)
        if greater:
            return (f"{verb} the {a} far from the {_part(joints[1])} (more than "
                    f"{_fraction(threshold)} of the body height apart, about {cm} cm)?")
        return (f"{verb} the {a} close to the {_part(joints[1])} (less than "
                f"{_fraction(threshold)} of the body height apart, about {cm} cm)?")
    if kind == "relative":
        base = f"{verb} the {a} {_REL_WORDS[direction]} the {_part(joints[1])}"
        if abs(threshold) < 1e-9:
            return base + "?"
        cm = round(100 * abs(threshold) * QUESTION_HEIGHT_M)
        return base + (f", by more than {cm} cm?" if threshold > 0
                       else f", or less than {cm} cm {_OPPOSITE[direction]}?")
    deg = round(math.degrees(threshold))
    if len(joints) == 2:
        what = "torso" if joints == ("root", "neck") else f"{a} to {_part(joints[1])} segment"
        return (f"Is the {what} upright (within {deg}° of vertical)?" if not greater
                else f"Is the {what} tilted more than {deg}° from vertical?")
    return (f"Is the {_part(joints[1])} bent more than {deg}° from straight?" if greater
            else f"Is the {_part(joints[1])} straight (bent less than {deg}° from straight)?")


def describe_feature(posebit: Posebit, value: float) -> str:
    """A feature value of ``posebit`` in the words of its question, e.g. ``"0.36 of the body
    height apart (about 62 cm)"``, ``"bent 64° from straight"``, ``"26 cm in front of the
    torso"`` (the helper pictures' captions; distances on a 1.75 m person)."""
    cm = round(100 * abs(value) * QUESTION_HEIGHT_M)
    if posebit.kind == "distance":
        return f"{value:.2f} of the body height apart (about {cm} cm)"
    if posebit.kind == "angle":
        deg = round(math.degrees(value))
        return f"{deg}° from vertical" if len(posebit.joints) == 2 else f"bent {deg}° from straight"
    if posebit.kind == "camera":
        if posebit.direction == "facing":
            deg = round(math.degrees(math.acos(max(-1.0, min(1.0, value)))))
            return f"turned {deg}° away from facing the camera"
        word = "closer to" if value >= 0 else "farther from"
        return f"{_part(posebit.joints[0])} {cm} cm {word} the camera than the {_part(posebit.joints[1])}"
    d = posebit.direction
    word = _REL_WORDS[d] if value >= 0 else _REL_WORDS[DIRECTIONS[DIRECTIONS.index(d) ^ 1]]
    return f"{_part(posebit.joints[0])} {cm} cm {word} the {_part(posebit.joints[1])}"


def make_posebit(kind: str, joints: Sequence[str], threshold: float = 0.0, greater: bool = True,
                 direction: str | None = None, name: str | None = None) -> Posebit:
    """A :class:`Posebit` with an automatic name and question.

    Args:
        kind, joints, threshold, greater, direction: see :class:`Posebit`.
        name: defaults to e.g. ``"right_wrist_above_hips"``, ``"left_knee_bent"``,
            ``"left_ankle_far_from_right_ankle"``.
    """
    joints = tuple(joints)
    if name is None:
        part = lambda j: _part(j).replace(" ", "_")
        if kind == "distance":
            name = f"{part(joints[0])}_{'far_from' if greater else 'close_to'}_{part(joints[1])}"
        elif kind == "relative":
            rel = {"left": "left_of", "right": "right_of", "front": "front_of"}.get(direction, direction)
            name = f"{part(joints[0])}_{rel}_{part(joints[1])}"
        elif kind == "camera":
            name = ("facing_camera" if direction == "facing"
                    else f"{part(joints[0])}_nearer_camera_than_{part(joints[1])}")
        elif len(joints) == 3:
            name = f"{part(joints[1])}_{'bent' if greater else 'straight'}"
        else:
            seg = "torso" if joints == ("root", "neck") else f"{part(joints[0])}_{part(joints[1])}"
            name = f"{seg}_{'tilted' if greater else 'upright'}"
    return Posebit(name, kind, joints, float(threshold), greater, direction,
                   _question(kind, joints, greater, direction, threshold))


# ----------------------------------------------------------------------- thesis pool
def _thesis_pool() -> tuple[Posebit, ...]:
    """The 30 posebits of Fig. 6.11 in the thesis' ranking order.

    Thesis words → thesis31 joints: "hips" → ``root``, "torso" → ``spine``, "hip right" →
    ``right_hip``, "chest" → ``chest``. The thesis gives no numeric thresholds; ours are
    (fractions of body height H / degrees): close 0.10 H (wrist–chest 0.15 H), far 0.25 H
    between the ankles and 0.50 H between the wrists, knees bent > 30°, elbows bent > 45°,
    torso upright within 30° of vertical, relative positions by the sign (t = 0).
    """
    D = math.radians
    L, R = "left", "right"

    def rel(a, direction, b, name):
        return make_posebit("relative", (a, b), 0.0, True, direction, name)

    def dist(a, b, greater, t, name):
        return make_posebit("distance", (a, b), t, greater, None, name)

    def bent(side, joint, deg):
        chain = {"knee": ("hip", "knee", "ankle"), "elbow": ("shoulder", "elbow", "wrist")}[joint]
        return make_posebit("angle", tuple(f"{side}_{j}" for j in chain), D(deg), True, None,
                            f"{side}_{joint}_bent")

    return (
        rel("right_wrist", "above", "root", "right_wrist_above_hips"),
        rel("right_ankle", "front", "spine", "right_ankle_front_of_torso"),
        rel("left_ankle", "front", "spine", "left_ankle_front_of_torso"),
        rel("left_wrist", "above", "root", "left_wrist_above_hips"),
        rel("right_wrist", "above", "neck", "right_wrist_above_neck"),
        rel("left_ankle", "left", "left_hip", "left_ankle_left_of_left_hip"),
        rel("left_wrist", "left", "left_shoulder", "left_wrist_left_of_left_shoulder"),
        rel("right_wrist", "right", "right_shoulder", "right_wrist_right_of_right_shoulder"),
        bent(R, "knee", 30),
        rel("right_ankle", "right", "right_hip", "right_ankle_right_of_right_hip"),
        dist("left_ankle", "right_ankle", True, 0.25, "left_ankle_far_from_right_ankle"),
        bent(L, "knee", 30),
        rel("right_wrist", "front", "spine", "right_wrist_front_of_torso"),
        bent(L, "elbow", 45),
        rel("right_ankle", "front", "left_ankle", "right_ankle_front_of_left_ankle"),
        dist("left_wrist", "right_wrist", True, 0.50, "left_wrist_far_from_right_wrist"),
        rel("right_elbow", "right", "right_shoulder", "right_elbow_right_of_right_shoulder"),
        dist("right_wrist", "right_hip", False, 0.10, "right_wrist_close_to_right_hip"),
        dist("left_ankle", "right_ankle", False, 0.10, "left_ankle_close_to_right_ankle"),
        rel("left_elbow", "left", "left_shoulder", "left_elbow_left_of_left_shoulder"),
        make_posebit("angle", ("root", "neck"), D(30), False, None, "torso_upright"),
        bent(R, "elbow", 45),
        rel("left_wrist", "front", "spine", "left_wrist_front_of_torso"),
        dist("left_wrist", "left_hip", False, 0.10, "left_wrist_close_to_left_hip"),
        dist("left_wrist", "chest", False, 0.15, "left_wrist_close_to_chest"),
        rel("right_wrist", "left", "right_shoulder", "right_wrist_left_of_right_shoulder"),
        dist("left_wrist", "right_wrist", False, 0.10, "left_wrist_close_to_right_wrist"),
        dist("right_wrist", "chest", False, 0.15, "right_wrist_close_to_chest"),
        rel("left_wrist", "right", "left_shoulder", "left_wrist_right_of_left_shoulder"),
        rel("left_wrist", "above", "neck", "left_wrist_above_neck"),
    )


#: The thesis' pool of 30 posebits (Fig. 6.11), ranked as the thesis' selection ranked them.
THESIS_POOL: tuple[Posebit, ...] = _thesis_pool()


def _camera_pool() -> tuple[Posebit, ...]:
    """The 9 camera-relative posebits of issue 15: facing the camera, and for each side's
    wrist, elbow, ankle and knee "closer to the camera than the pelvis" (``root``)."""
    out = [make_posebit("camera", ("left_hip", "right_hip"), 0.0, True, "facing")]
    out += [make_posebit("camera", (f"{s}_{j}", "root"), 0.0, True, "nearer")
            for j in ("wrist", "elbow", "ankle", "knee") for s in ("left", "right")]
    return tuple(out)


#: Camera-relative posebits (not in the thesis): they break the mirror ambiguity of unlabelled
#: 2D joints; they are evaluated per (pose, yaw) hypothesis (:func:`camera_vectors`).
CAMERA_POOL: tuple[Posebit, ...] = _camera_pool()
#: The thesis' 30 posebits followed by the 9 camera posebits.
FULL_POOL: tuple[Posebit, ...] = THESIS_POOL + CAMERA_POOL


def by_name(names: Sequence[str], pool: Sequence[Posebit] = FULL_POOL) -> list[Posebit]:
    """The posebits of ``pool`` with the given names, in the order of ``names``."""
    table = {p.name: p for p in pool}
    missing = [n for n in names if n not in table]
    if missing:
        raise KeyError(f"unknown posebit(s) {missing}; known: {', '.join(table)}")
    return [table[n] for n in names]


# ------------------------------------------------------------------ generated pool
#: Joints a generated distance or relative posebit may refer to (end effectors and limb joints).
POOL_JOINTS = ("head", "neck", "chest", "root", "spine") + tuple(
    f"{s}_{j}" for s in ("left", "right") for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"))
#: Articulations a generated angle posebit may test: ``(A, B, C)`` bend at ``B``, or a tilt.
POOL_ANGLES = tuple(
    (f"{s}_{a}", f"{s}_{b}", f"{s}_{c}") for s in ("left", "right")
    for a, b, c in (("hip", "knee", "ankle"), ("shoulder", "elbow", "wrist"))
) + tuple(("neck", f"{s}_hip", f"{s}_knee") for s in ("left", "right")) + (("root", "neck"),)


def generate_pool(n: int = 30, seed: int = 0, joints: torch.Tensor | None = None,
                  skeleton: Skeleton | None = None, min_balance: float = 0.1,
                  max_tries: int = 10000) -> list[Posebit]:
    """Draw ``n`` distinct random posebit candidates (§6.3.1: "we automatically generate a
    random set of 30 posebits").

    Each candidate picks one of the three body kinds (:data:`BODY_KINDS`) uniformly, then joints
    (from :data:`POOL_JOINTS` /
    :data:`POOL_ANGLES`) and, for relative posebits, a direction. With a MoCap
    database (``joints``) distance and angle thresholds are the median feature over the
    database, so those bits are balanced; relative posebits keep the thesis' sign test
    (threshold 0) and candidates true on fewer than ``min_balance`` or more than
    ``1 − min_balance`` of the poses are rejected, as are features with an interquartile
    range below 1e-4 (joints of one rigid segment). Without a database, distance
    thresholds are the rest-pose distance, angle thresholds 30°.

    Args:
        n: pool size.
        seed: seed of the ``torch.Generator`` that draws the candidates.
        joints: optional ``(N, J, 3)`` MoCap joint positions (e.g. ``MoCapDatabase.joints``).
        skeleton: skeleton of ``joints`` (default :func:`thesis31`).
        min_balance: smallest accepted fraction of true (and of false) bits.
        max_tries: give up (ShapeError) after this many draws.

    Returns:
        ``n`` posebits with unique names and distinct definitions.
    """
    from ..body.presets import thesis31

    skel = skeleton or thesis31()
    gen = torch.Generator().manual_seed(int(seed))
    pick = lambda k: int(torch.randint(k, (1,), generator=gen))
    rest = skel.rest_positions[None].to(torch.float64)
    out: list[Posebit] = []
    seen: set[tuple] = set()
    for _ in range(max_tries):
        if len(out) == n:
            break
        kind = BODY_KINDS[pick(3)]
        direction, greater = None, True
        if kind == "angle":
            js = POOL_ANGLES[pick(len(POOL_ANGLES))]
            greater = len(js) == 3
        else:
            a = pick(len(POOL_JOINTS))
            b = pick(len(POOL_JOINTS) - 1)
            js = (POOL_JOINTS[a], POOL_JOINTS[b + (b >= a)])
            if kind == "relative":
                direction = DIRECTIONS[pick(6)]
            else:
                greater = bool(pick(2))
                js = tuple(sorted(js))
        # left/right (above/below, front/behind) of the same pair are complements: one key
        key = (kind, js, None if direction is None else DIRECTIONS.index(direction) // 2)
        if key in seen:
            continue
        probe = Posebit("probe", kind, js, 0.0, True, direction)
        if joints is not None:
            f = features([probe], joints, skel)[:, 0].double()
            t = 0.0 if kind == "relative" else float(f.median())
            frac = float(((f > t) if greater else (f < t)).double().mean())
            spread = float(f.quantile(0.75) - f.quantile(0.25))
            if not (min_balance <= frac <= 1 - min_balance and spread > 1e-4):
                continue  # unbalanced, or (nearly) constant: e.g. joints of one rigid bone chain
        else:
            t = 0.0 if kind == "relative" else (
                math.radians(30) if kind == "angle" else float(features([probe], rest, skel)[0, 0]))
        bit = make_posebit(kind, js, t, greater, direction)
        if bit.name in {p.name for p in out}:
            continue
        seen.add(key)
        out.append(bit)
    if len(out) < n:
        raise ShapeError(f"could only draw {len(out)} of {n} distinct balanced posebits")
    return out

