"""URDF export (posenet_hybrid.body.urdf): the XML against the skeleton, and every link frame that
pytorch_kinematics computes from it against this package's forward kinematics and scipy rotations."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton
from posenet_hybrid.body.urdf import link_names, to_urdf
from posenet_hybrid.errors import PosenetError

pk = pytest.importorskip("pytorch_kinematics")

F64 = torch.float64
PK_ATOL = 1e-6  # pytorch_kinematics parses URDF numbers in float32 (~3e-8 m / rad)


def _generic_skeleton() -> Skeleton:
    """Random unit axes, finite and unbounded limits, a rigid joint inside a chain, two end sites,
    names that need XML escaping."""
    g = np.random.default_rng(4)
    axes = g.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    names = ["root", "a<1>", 'b"q"', "c&d", "e", "tip", "tip2"]
    parents = [-1, 0, 1, 2, 3, 4, 1]
    rest = g.normal(size=(7, 3)) * 0.3
    dofs = [Dof("a_x", 1, tuple(axes[0]), -1.0, 0.5), Dof("a_y", 1, tuple(axes[1])),
            Dof("a_z", 1, tuple(axes[2]), -0.25, 2.0),
            # joint 2 ('b"q"') is rigid: a fixed joint between two moving ones
            Dof("c&d_bend", 3, tuple(axes[3]), -math.pi, math.pi),
            Dof("e_1", 4, tuple(axes[4])), Dof("e_2", 4, tuple(axes[5]), 0.0, 1.0)]
    return Skeleton(names, parents, rest, dofs, name="gen<eric>")


SKELETONS = {"thesis31": thesis31, "thesis31_small": lambda: thesis31(1.52), "generic": _generic_skeleton}


def _dof_groups(skel):
    by_joint = {}
    for i, d in enumerate(skel.dofs):
        by_joint.setdefault(d.joint, []).append(i)
    return by_joint


def _expected_links(skel):
    """Link name -> (joint index, number of that joint's DoFs applied at the link frame)."""
    by_joint = _dof_groups(skel)
    out = {}
    for j in range(skel.n_joints):
        name = skel.joint_names[j] if skel.is_end_site[j] else skel.bone_names[skel.joint_bone[j]]
        dofs = by_joint.get(j, [])
        for k, i in enumerate(dofs[:-1]):
            out[f"{skel.dofs[i].name}__link"] = (j, k + 1)
        out[name] = (j, len(dofs))
    return out


def _reference_link_frames(skel, theta: np.ndarray) -> dict[str, np.ndarray]:
    """Independent FK of the URDF layout: link frames (4x4, relative to the root joint) by scipy
    rotations about each DoF's world axis, parent to child, joint by joint."""
    by_joint = _dof_groups(skel)
    rest = skel.rest_positions.numpy()
    G = [None] * skel.n_joints  # world motion of each joint's frame (rest world -> posed world)
    frames = {}
    q0 = rest[0]
    for j in range(skel.n_joints):
        p = skel.parents[j]
        Gp = np.eye(4) if p < 0 else G[p]
        R = np.eye(3)
        partial = []
        for i in by_joint.get(j, []):
            R = R @ Rotation.from_rotvec(np.asarray(skel.dofs[i].axis) * theta[i]).as_matrix()
            partial.append(R.copy())
        L = np.eye(4)
        L[:3, :3] = R
        L[:3, 3] = rest[j] - R @ rest[j]
        G[j] = Gp @ L

        def frame(Rk, Gp=Gp, j=j):  # link frame: at the joint's posed position, axes rotated by Rk
            T = np.eye(4)
            T[:3, :3] = Gp[:3, :3] @ Rk
            T[:3, 3] = Gp[:3, :3] @ rest[j] + Gp[:3, 3] - q0
            return T

        for k, i in enumerate(by_joint.get(j, [])[:-1]):
            frames[f"{skel.dofs[i].name}__link"] = frame(partial[k])
        name = skel.joint_names[j] if skel.is_end_site[j] else skel.bone_names[skel.joint_bone[j]]
        frames[name] = frame(R)
    return frames


@pytest.mark.parametrize("which", sorted(SKELETONS))
def test_xml_declares_every_link_and_joint_of_the_skeleton(which):
    skel = SKELETONS[which]()
    root = ET.fromstring(to_urdf(skel))
    assert root.tag == "robot" and root.get("name") == skel.name
    links = [e.get("name") for e in root.iter("link")]
    assert len(links) == len(set(links))
    assert set(links) == set(_expected_links(skel))
    joints = {e.get("name"): e for e in root.iter("joint")}
    moving = {n: e for n, e in joints.items() if e.get("type") != "fixed"}
    assert sorted(moving) == sorted(skel.dof_names)
    rest = skel.rest_positions.tolist()
    by_joint = _dof_groups(skel)
    for i, d in enumerate(skel.dofs):
        e = moving[d.name]
        finite = math.isfinite(d.lower) and math.isfinite(d.upper)
        assert e.get("type") == ("revolute" if finite else "continuous"), d.name
        axis = [float(v) for v in e.find("axis").get("xyz").split()]
        assert axis == [float(a) for a in d.axis]  # 17 significant digits: exact
        lim = e.find("limit")
        if finite:
            assert (float(lim.get("lower")), float(lim.get("upper"))) == (d.lower, d.upper)
        else:
            assert lim is None
        xyz = [float(v) for v in e.find("origin").get("xyz").split()]
        first = by_joint[d.joint][0] == i
        want = [a - b for a, b in zip(rest[d.joint], rest[skel.parents[d.joint]], strict=True)] \
            if first else [0.0, 0.0, 0.0]
        assert xyz == want, d.name
    # joints without DoFs (rigid bones, end sites) hang on fixed joints named after them
    fixed = {n for n, e in joints.items() if e.get("type") == "fixed"}
    want_fixed = {f"{skel.joint_names[j] if skel.is_end_site[j] else skel.bone_names[skel.joint_bone[j]]}"
                  f"__fixed" for j in range(1, skel.n_joints) if j not in by_joint}
    assert fixed == want_fixed
    # the tree: each link is the child of exactly one joint, except the base link (the root bone)
    children = [e.find("child").get("link") for e in joints.values()]
    assert len(children) == len(set(children)) == len(links) - 1
    assert set(links) - set(children) == {skel.bone_names[skel.joint_bone[0]]}


def test_link_names_are_bone_names_and_end_site_names():
    skel = thesis31()
    names = link_names(skel)
    assert len(names) == skel.n_joints
    for j, n in enumerate(names):
        if skel.is_end_site[j]:
            assert n == skel.joint_names[j]
        else:
            assert n == skel.bone_names[skel.joint_bone[j]]
    assert [names[j] for j in skel.bone_joints] == list(skel.bone_names)
    assert skel.to_urdf() == to_urdf(skel)


@pytest.mark.parametrize("which", sorted(SKELETONS))
def test_pytorch_kinematics_link_frames_match_scipy_and_kinematic_chain(which):
    skel = SKELETONS[which]()
    chain = pk.build_chain_from_urdf(to_urdf(skel).encode()).to(dtype=F64)
    names = chain.get_joint_parameter_names()
    assert sorted(names) == sorted(skel.dof_names)
    perm = [skel.dof_index(n) for n in names]
    g = torch.Generator().manual_seed(11)
    th = torch.randn(5, skel.n_dofs, generator=g, dtype=F64)
    th[0] = 0  # the rest pose: every link frame is a pure translation to its joint
    frames = chain.forward_kinematics(th[:, perm])
    expected = _expected_links(skel)
    assert set(expected) <= set(frames)
    kc = KinematicChain(skel, F64)
    G = kc(torch.cat([torch.zeros(5, 6, dtype=F64), th], 1))  # (5, n_bones, 4, 4)
    T0 = torch.eye(4, dtype=F64)
    T0[:3, 3] = -skel.rest_positions[0]
    for b in range(5):
        ref = _reference_link_frames(skel, th[b].numpy())
        for name, (j, _) in expected.items():
            got = frames[name].get_matrix()[b]
            torch.testing.assert_close(got, torch.from_numpy(ref[name]), atol=PK_ATOL, rtol=0,
                                       msg=f"{which}: link {name!r}, pose {b}")
            if name in skel.bone_names or skel.is_end_site[j]:
                # T_b = T(q_0)^-1 G_b T(q_b) with G_b the motion of the link's bone (module docstring)
                Tq = torch.eye(4, dtype=F64)
                Tq[:3, 3] = skel.rest_positions[j]
                torch.testing.assert_close(got, T0 @ G[b, skel.joint_bone[j]] @ Tq, atol=PK_ATOL,
                                           rtol=0, msg=f"{which}: link {name!r}, pose {b}")
    lo, hi = chain.get_joint_limits()
    for n, lo_i, hi_i in zip(names, lo, hi, strict=True):
        d = skel.dofs[skel.dof_index(n)]
        if math.isfinite(d.lower) and math.isfinite(d.upper):
            assert (lo_i, hi_i) == pytest.approx((d.lower, d.upper), abs=1e-7), n


def test_rest_pose_link_frames_sit_at_the_joints():
    skel = thesis31()
    chain = pk.build_chain_from_urdf(to_urdf(skel).encode()).to(dtype=F64)
    frames = chain.forward_kinematics(torch.zeros(1, skel.n_dofs, dtype=F64))
    q0 = skel.rest_positions[0]
    for j, name in enumerate(link_names(skel)):
        m = frames[name].get_matrix()[0]
        torch.testing.assert_close(m[:3, :3], torch.eye(3, dtype=F64), atol=1e-12, rtol=0)
        torch.testing.assert_close(m[:3, 3], skel.rest_positions[j] - q0, atol=PK_ATOL, rtol=0)


def test_a_dof_on_the_root_joint_is_exported_or_refused():
    """A DoF on joint 0 rotates the whole body about the root joint (KinematicChain applies it);
    the export must not drop it silently: either every DoF is a URDF joint, or a clear error."""
    skel = Skeleton(["r", "a", "b"], [-1, 0, 1], [[0, 0, 1], [0, 0, 0.5], [0, 0, 0]],
                    [Dof("r_yaw", 0, (0, 0, 1)), Dof("a_x", 1, (1, 0, 0))])
    try:
        text = to_urdf(skel)
    except PosenetError:
        return  # refused with a clear error: fine
    moving = [e.get("name") for e in ET.fromstring(text).iter("joint") if e.get("type") != "fixed"]
    assert sorted(moving) == sorted(skel.dof_names), "DoF 'r_yaw' of the root joint was dropped"
