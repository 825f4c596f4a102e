"""Named skeleton presets.

:func:`thesis31` is the thesis' body model: 25 bones, 31 DoF = 6 (root twist)
+ 25 joint angles (ch. 4–5): 3 at each hip and shoulder and at the lower spine,
1 at each knee, elbow, ankle and wrist, 2 at the neck. With the five tracking
IMUs of ch. 5 (back, forearms, shins) the IK manifold has 31 − 15 = 16
dimensions.

World frame: x forward, y to the body's left, z up, metres. Rest pose:
standing upright, arms hanging straight down, feet on the ground (z = 0).
Axes are mirrored between the sides so that positive angles mean the same
anatomical motion on both (flexion, abduction, internal twist).
"""

from __future__ import annotations

import functools
import math

from .skeleton import Dof, Skeleton

_D = math.radians


def thesis31(height: float = 1.75) -> Skeleton:
    """The thesis' 25-bone, 31-DoF human body.

    Args:
        height: standing height in metres (to the top of the head); all rest
            positions scale with it.

    Returns:
        A :class:`Skeleton` named ``"thesis31"`` with bones ``pelvis, abdomen,
        chest, neck, head`` and per side (``left_``/``right_``) ``hip, thigh,
        shin, foot, toes, clavicle, upper_arm, forearm, hand, fingers``; end
        sites ``head_end``, ``<side>_toes_end``, ``<side>_fingers_end``.
    """
    s = height / 1.75
    # (joint name, bone name, parent joint name, rest position at 1.75 m)
    layout: list[tuple[str, str, str | None, tuple[float, float, float]]] = [
        ("root", "pelvis", None, (0.0, 0.0, 0.95)),
        ("spine", "abdomen", "root", (0.0, 0.0, 1.05)),
        ("chest", "chest", "spine", (0.0, 0.0, 1.25)),
        ("neck", "neck", "chest", (0.0, 0.0, 1.50)),
        ("head", "head", "neck", (0.0, 0.0, 1.58)),
        ("head_end", "head_end", "head", (0.0, 0.0, 1.75)),
    ]
    for side, sy in (("left", 1.0), ("right", -1.0)):
        layout += [
            (f"{side}_hip_root", f"{side}_hip", "root", (0.0, sy * 0.02, 0.93)),
            (f"{side}_hip", f"{side}_thigh", f"{side}_hip_root", (0.0, sy * 0.09, 0.90)),
            (f"{side}_knee", f"{side}_shin", f"{side}_hip", (0.0, sy * 0.09, 0.49)),
            (f"{side}_ankle", f"{side}_foot", f"{side}_knee", (-0.01, sy * 0.09, 0.08)),
            (f"{side}_toe", f"{side}_toes", f"{side}_ankle", (0.13, sy * 0.09, 0.02)),
            (f"{side}_toes_end", f"{side}_toes_end", f"{side}_toe", (0.20, sy * 0.09, 0.02)),
            (f"{side}_sternoclavicular", f"{side}_clavicle", "chest", (0.0, sy * 0.03, 1.44)),
            (f"{side}_shoulder", f"{side}_upper_arm", f"{side}_sternoclavicular",
             (0.0, sy * 0.20, 1.44)),
            (f"{side}_elbow", f"{side}_forearm", f"{side}_shoulder", (0.0, sy * 0.20, 1.14)),
            (f"{side}_wrist", f"{side}_hand", f"{side}_elbow", (0.0, sy * 0.20, 0.89)),
            (f"{side}_knuckles", f"{side}_fingers", f"{side}_wrist", (0.0, sy * 0.20, 0.80)),
            (f"{side}_fingers_end", f"{side}_fingers_end", f"{side}_knuckles",
             (0.0, sy * 0.20, 0.71)),
        ]
    names = [row[0] for row in layout]
    index = {n: i for i, n in enumerate(names)}
    parents = [-1 if row[2] is None else index[row[2]] for row in layout]
    rest = [tuple(s * c for c in row[3]) for row in layout]
    bones = [row[1] for row in layout]

    dofs: list[Dof] = []

    def add(joint: str, name: str, axis, lo: float, hi: float) -> None:
        dofs.append(Dof(name, index[joint], tuple(float(a) for a in axis), _D(lo), _D(hi)))

    # Lower spine (segment pointing up): flexion (forward bend), lateral bend (to the left),
    # axial twist (to the left).
    add("spine", "spine_flexion", (0, 1, 0), -30, 80)
    add("spine", "spine_lateral", (-1, 0, 0), -40, 40)
    add("spine", "spine_twist", (0, 0, 1), -50, 50)
    for side, sy in (("left", 1.0), ("right", -1.0)):
        # Hip ball joint: flexion (thigh forward), abduction (thigh outward), internal twist.
        add(f"{side}_hip", f"{side}_hip_flexion", (0, -1, 0), -40, 130)
        add(f"{side}_hip", f"{side}_hip_abduction", (sy, 0, 0), -35, 80)
        add(f"{side}_hip", f"{side}_hip_twist", (0, 0, -sy), -60, 60)
        add(f"{side}_knee", f"{side}_knee_flexion", (0, 1, 0), 0, 155)
        add(f"{side}_ankle", f"{side}_ankle_flexion", (0, -1, 0), -55, 40)
    for side, sy in (("left", 1.0), ("right", -1.0)):
        # Shoulder ball joint: flexion (arm forward), abduction (arm outward), internal twist.
        add(f"{side}_shoulder", f"{side}_shoulder_flexion", (0, -1, 0), -70, 185)
        add(f"{side}_shoulder", f"{side}_shoulder_abduction", (sy, 0, 0), -50, 185)
        add(f"{side}_shoulder", f"{side}_shoulder_twist", (0, 0, -sy), -100, 100)
        add(f"{side}_elbow", f"{side}_elbow_flexion", (0, -1, 0), 0, 155)
        add(f"{side}_wrist", f"{side}_wrist_flexion", (0, -1, 0), -80, 80)
    # Neck: flexion (chin to chest), lateral bend (to the left).
    add("neck", "neck_flexion", (0, 1, 0), -60, 70)
    add("neck", "neck_lateral", (-1, 0, 0), -45, 45)
    return Skeleton(names, parents, rest, dofs, bone_names=bones, name="thesis31")


PRESETS = {"thesis31": thesis31}


@functools.lru_cache(maxsize=1)
def _thesis31_layout() -> tuple[tuple[str, ...], tuple[str, ...]]:
    sk = thesis31()
    return sk.joint_names, sk.dof_names


def is_thesis31(skeleton: Skeleton) -> bool:
    """Whether ``skeleton`` is a :func:`thesis31` of any proportions: its joints and DoFs (names,
    in order) are thesis31's, so a pose vector means the same rotations on it (a subject's
    body, a retargeted motion). Its name and rest positions do not matter."""
    names, dofs = _thesis31_layout()
    return skeleton.joint_names == names and skeleton.dof_names == dofs


def get_preset(name: str) -> Skeleton:
    """A preset skeleton by name (``"thesis31"``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise KeyError(f"unknown skeleton preset {name!r}; known: {', '.join(PRESETS)}") from None
