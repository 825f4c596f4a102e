"""Skeleton validation, thesis31 layout (25 bones, 31 DoF), limits, URDF export, Motion resampling."""

import dataclasses
import math

import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.motion import Motion
from posenet_hybrid.body.presets import get_preset, thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import se3


def test_thesis31_counts_and_names():
    s = thesis31()
    assert s.n_bones == 25
    assert s.pose_dim == 31 and s.n_dofs == 25
    for side in ("left", "right"):
        for bone in ("thigh", "shin", "foot", "upper_arm", "forearm", "hand"):
            s.bone_index(f"{side}_{bone}")
    for bone in ("pelvis", "chest", "neck", "head"):
        s.bone_index(bone)
    # 3 DoF at hips, shoulders and lower spine; 1 at knees, elbows, ankles, wrists; 2 at the neck.
    per_joint = {}
    for d in s.dofs:
        per_joint[s.joint_names[d.joint]] = per_joint.get(s.joint_names[d.joint], 0) + 1
    assert per_joint["left_hip"] == per_joint["right_shoulder"] == per_joint["spine"] == 3
    assert per_joint["left_knee"] == per_joint["right_elbow"] == 1
    assert per_joint["neck"] == 2
    # ball joints have orthonormal axes through one point
    for joint in ("left_hip", "right_hip", "left_shoulder", "right_shoulder", "spine"):
        axes = torch.tensor([d.axis for d in s.dofs if s.joint_names[d.joint] == joint])
        assert torch.allclose(axes @ axes.T, torch.eye(3), atol=1e-12)
    assert abs(float(s.rest_positions[:, 2].max()) - 1.75) < 1e-9
    assert s.is_end_site[s.joint_index("head_end")]
    assert s.joint_bone[s.joint_index("head_end")] == s.bone_index("head")


def test_thesis31_height_scaling_and_preset_lookup():
    assert torch.allclose(thesis31(1.5).rest_positions, thesis31().rest_positions * (1.5 / 1.75))
    assert get_preset("thesis31").n_bones == 25
    with pytest.raises(KeyError, match="unknown skeleton preset"):
        get_preset("nope")


def test_limits_and_clamp():
    s = thesis31()
    lo, hi = s.limits()
    assert torch.isinf(lo[:6]).all() and torch.isinf(hi[:6]).all()
    knee = 6 + s.dof_index("left_knee_flexion")
    assert lo[knee] == 0 and math.isclose(float(hi[knee]), math.radians(155))
    x = torch.full((2, 31), 10.0, dtype=torch.float64)
    c = s.clamp_to_limits(x)
    assert (c[:, :6] == 10).all() and (c[:, 6:] <= hi[6:]).all()
    assert torch.equal(c[:, 6:], hi[6:].expand(2, -1))
    assert torch.equal(s.clamp_to_limits(-x)[:, 6:], lo[6:].expand(2, -1))
    assert s.clamp_to_limits(x.float()).dtype == torch.float32
    # the clamp follows a new set of DoFs (its limit vectors are cached per dofs tuple)
    s.dofs = tuple(dataclasses.replace(d, upper=0.5) if d.name == "left_knee_flexion" else d
                   for d in s.dofs)
    assert float(s.clamp_to_limits(x)[0, knee]) == 0.5


def test_validation_errors():
    rest = [[0, 0, 0], [0, 0, 1]]
    with pytest.raises(ShapeError, match="parent"):
        Skeleton(["a", "b"], [-1, 1], rest, [])
    with pytest.raises(ShapeError, match="unit vector"):
        Skeleton(["a", "b"], [-1, 0], rest, [Dof("d", 1, (0, 0, 2))])
    with pytest.raises(ShapeError, match="rest_positions"):
        Skeleton(["a", "b"], [-1, 0], [[0, 0, 0]], [])
    with pytest.raises(ShapeError, match="consecutive"):
        Skeleton(["a", "b", "c"], [-1, 0, 1], rest + [[0, 0, 2]],
                 [Dof("d1", 1, (1, 0, 0)), Dof("d2", 2, (1, 0, 0)), Dof("d3", 1, (0, 1, 0))])
    with pytest.raises(KeyError, match="no bone"):
        thesis31().bone_index("tail")


def test_urdf_is_wellformed_and_names_follow_skeleton():
    import xml.etree.ElementTree as ET

    s = thesis31()
    root = ET.fromstring(s.to_urdf())
    links = {e.get("name") for e in root.iter("link")}
    assert set(s.bone_names) <= links
    moving = [e.get("name") for e in root.iter("joint") if e.get("type") != "fixed"]
    assert sorted(moving) == sorted(s.dof_names)


def test_motion_resample_against_scipy():
    s = thesis31()
    gen = torch.Generator().manual_seed(0)
    T = 7
    x = torch.randn(T, s.pose_dim, generator=gen, dtype=torch.float64) * 0.4
    m = Motion(s, x, fps=120.0, name="m")
    r = m.resample(40.0)
    assert len(r) == 3 and r.fps == 40.0
    # frames 0, 3, 6 of the source coincide with the resampled ones
    assert torch.allclose(r.poses, x[[0, 3, 6]], atol=1e-10)
    r2 = m.resample(240.0)
    # root rotation halfway between frames 0 and 1: scipy Slerp of the root rotations
    G = se3.exp(x[:2, :6])
    slerp = Slerp([0, 1], Rotation.from_matrix(G[:, :3, :3].numpy()))
    Gh = se3.exp(r2.poses[1, :6])
    assert torch.allclose(Gh[:3, :3], torch.tensor(slerp(0.5).as_matrix()), atol=1e-10)
    assert torch.allclose(r2.poses[1, 6:], 0.5 * (x[0, 6:] + x[1, 6:]))
    with pytest.raises(ShapeError):
        Motion(s, torch.zeros(3, 5), fps=30)


def test_motion_joint_positions_match_chain():
    s = thesis31()
    x = torch.randn(4, s.pose_dim, dtype=torch.float64) * 0.3
    m = Motion(s, x, fps=40)
    chain = KinematicChain(s, dtype=torch.float64)
    assert torch.allclose(m.joint_positions(), chain.joint_positions(x))


@pytest.mark.parametrize("dof, joint, axis, sign", [
    ("spine_flexion", "head_end", 0, 1), ("neck_flexion", "head_end", 0, 1),
    ("spine_lateral", "head_end", 1, 1), ("neck_lateral", "head_end", 1, 1),
    ("left_hip_flexion", "left_ankle", 0, 1), ("right_hip_flexion", "right_ankle", 0, 1),
    ("left_shoulder_flexion", "left_wrist", 0, 1), ("left_knee_flexion", "left_ankle", 0, -1),
    ("left_elbow_flexion", "left_wrist", 0, 1), ("left_hip_abduction", "left_ankle", 1, 1),
    ("right_hip_abduction", "right_ankle", 1, -1), ("left_shoulder_abduction", "left_wrist", 1, 1),
    ("right_shoulder_abduction", "right_wrist", 1, -1),
])
def test_positive_angles_mean_the_anatomical_motion(dof, joint, axis, sign):
    """Flexion moves forward (+x; the knee bends backward), abduction outward, lateral bend left."""
    s = thesis31()
    x = torch.zeros(2, s.pose_dim, dtype=torch.float64)
    x[1, 6 + s.dof_index(dof)] = 0.5
    p = KinematicChain(s, torch.float64).joint_positions(x)[:, s.joint_index(joint)]
    assert sign * (p[1, axis] - p[0, axis]) > 0.02
