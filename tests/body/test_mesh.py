"""BodyMesh: watertight rigged body surface (thesis §2.3, Eq. 2.50, 2.60).

Geometry is checked with trimesh (watertightness, volume, face normals,
closest points); posing against an independent forward kinematics written here
with scipy rotations (one loop over joints, no KinematicChain).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from posenet_hybrid.body import mesh as mesh_mod
from posenet_hybrid.body.mesh import BodyMesh, SurfaceSamples, part_colors
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton
from posenet_hybrid.errors import FormatError, ShapeError


@pytest.fixture(scope="module")
def skel():
    return thesis31()


@pytest.fixture(scope="module")
def body(skel):
    return BodyMesh(skel).double()


@pytest.fixture(scope="module")
def rest_tm(body):
    return body.to_trimesh()


def scipy_fk(skel, x) -> np.ndarray:
    """Bone transforms ``(n_bones, 4, 4)`` for one pose with zero root translation ``x[:3]``.

    Joint j: ``G_j = G_parent · T(q_j) R_j T(−q_j)`` with ``R_j`` the product of
    its DoF rotations in order; the root rotates about the world origin by
    ``x[3:6]`` (a rotation vector).
    """
    x = np.asarray(x, dtype=np.float64)
    assert np.all(x[:3] == 0)
    rest = skel.rest_positions.numpy()
    G = np.zeros((skel.n_joints, 4, 4))
    root = np.eye(4)
    root[:3, :3] = Rotation.from_rotvec(x[3:6]).as_matrix()
    for j in range(skel.n_joints):
        R = np.eye(3)
        for i, d in enumerate(skel.dofs):
            if d.joint == j:
                R = R @ Rotation.from_rotvec(np.array(d.axis) * x[6 + i]).as_matrix()
        L = np.eye(4)
        L[:3, :3], L[:3, 3] = R, rest[j] - R @ rest[j]
        G[j] = (root if skel.parents[j] < 0 else G[skel.parents[j]]) @ L
    return G[list(skel.bone_joints)]


def apply(G: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", G[..., :3, :3], p) + G[..., :3, 3]


def descendants(skel, bone_name: str) -> set[int]:
    """Bones whose joint is at or below the joint of ``bone_name``."""
    j0 = skel.bone_joints[skel.bone_index(bone_name)]
    return {b for b, j in enumerate(skel.bone_joints) if j0 in skel.ancestors(j)}


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-18), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def bone_segment_distances(skel, p: np.ndarray) -> np.ndarray:
    """Brute force ``(N, n_bones)`` distance to each bone's segments (joint → each child)."""
    rest = skel.rest_positions.numpy()
    out = np.full((len(p), skel.n_bones), np.inf)
    for b, j in enumerate(skel.bone_joints):
        for c in skel.children[j] or (j,):
            out[:, b] = np.minimum(out[:, b], segment_distance(p, rest[j], rest[c]))
    return out


def one_dof_pose(skel, **angles) -> torch.Tensor:
    x = torch.zeros(skel.pose_dim, dtype=torch.float64)
    for name, a in angles.items():
        x[6 + skel.dof_index(name)] = a
    return x


# ------------------------------------------------------------- geometry
def test_watertight_single_component_genus_zero(body, rest_tm):
    assert rest_tm.is_watertight
    assert len(rest_tm.split(only_watertight=False)) == 1
    assert rest_tm.euler_number == 2  # no tunnel: arms and legs are not fused
    assert 3000 <= body.n_vertices <= 8000


def test_volume_and_extent_of_a_175m_human(rest_tm):
    assert 0.05 <= rest_tm.volume <= 0.09
    lo, hi = rest_tm.bounds
    assert abs(lo[2]) < 0.01 and abs(hi[2] - 1.75) < 0.01  # feet on the ground, 1.75 m tall
    assert 0.40 <= hi[1] - lo[1] <= 0.60  # shoulder-to-shoulder with arms down
    assert 0.25 <= hi[0] - lo[0] <= 0.40  # heel/buttocks to toes
    assert np.allclose(hi[1], -lo[1], atol=2e-3)  # left-right symmetric


def test_scales_with_height(rest_tm):
    tm = BodyMesh(thesis31(1.6)).to_trimesh()
    assert tm.is_watertight and len(tm.split(only_watertight=False)) == 1
    assert abs(tm.bounds[1, 2] - 1.6) < 0.01
    assert tm.volume == pytest.approx(rest_tm.volume * (1.6 / 1.75) ** 3, rel=0.01)


def test_outward_normals(rest_tm):
    # positive signed volume, and the belly's face normals point forward (+x)
    assert rest_tm.volume > 0
    c = rest_tm.triangles_center
    torso = (np.abs(c[:, 2] - 1.1) < 0.05) & (np.abs(c[:, 1]) < 0.1) & (c[:, 0] > 0.05)
    assert torso.sum() > 10 and np.all(rest_tm.face_normals[torso, 0] > 0)


def test_every_bone_has_vertices_near_its_segments(skel, body):
    v, vb = body.vertices.numpy(), body.vertex_bone.numpy()
    d = bone_segment_distances(skel, v)
    own = d[np.arange(len(v)), vb]
    assert set(vb.tolist()) == set(range(skel.n_bones))
    assert own.max() < 0.16  # torso surface to the spine / hip / clavicle segments
    limbs = [skel.bone_index(f"{s}_{b}") for s in ("left", "right")
             for b in ("thigh", "shin", "upper_arm", "forearm", "hand", "fingers")]
    on_limb = np.isin(vb, limbs)
    assert own[on_limb].max() < 0.10
    # limb vertices go to (almost) the nearest segment
    assert (own - d.min(1))[on_limb].max() < 0.035


def test_face_bone_is_corner_majority(body):
    corner = body.vertex_bone[body.faces].numpy()
    fb = body.face_bone.numpy()
    two_agree = (corner[:, 0] == corner[:, 1]) | (corner[:, 0] == corner[:, 2])
    assert np.all(fb[two_agree] == corner[two_agree, 0])
    rest = corner[:, 1] == corner[:, 2]
    assert np.all(fb[rest] == corner[rest, 1])
    assert np.all((fb[:, None] == corner).any(1))


def test_part_colors_distinct_and_on_vertices(skel, body):
    c = part_colors(skel.n_bones)
    assert c.shape == (skel.n_bones, 3) and c.dtype == np.uint8
    assert len({tuple(r) for r in c.tolist()}) == skel.n_bones
    assert np.array_equal(body.part_colors(), c)
    tm = body.to_trimesh()
    assert np.array_equal(tm.visual.vertex_colors[:, :3], c[body.vertex_bone.numpy()])


def test_shape_factors(skel, rest_tm, body):
    big = BodyMesh(skel, 1.1).to_trimesh()
    assert big.volume > rest_tm.volume * 1.1
    m = BodyMesh(skel, {"left_thigh": 1.2})
    v, vb = m.vertices.numpy(), m.vertex_bone.numpy()
    zmid = np.abs(v[:, 2] - 0.7) < 0.03
    lt = v[zmid & (vb == skel.bone_index("left_thigh"))]
    rt = v[zmid & (vb == skel.bone_index("right_thigh"))]
    assert np.ptp(lt[:, 0]) > 1.15 * np.ptp(rt[:, 0])
    with pytest.raises(ShapeError, match="no bone"):
        BodyMesh(skel, {"tail": 1.0})
    with pytest.raises(ShapeError, match="positive"):
        BodyMesh(skel, -1.0)


def test_build_is_cached_in_memory():
    first = BodyMesh(thesis31())
    info = mesh_mod._build_surface.cache_info()
    again = BodyMesh(thesis31())  # a new but equal skeleton hits the cache
    assert mesh_mod._build_surface.cache_info().hits == info.hits + 1
    assert mesh_mod._build_surface.cache_info().misses == info.misses
    assert torch.equal(first.vertices, again.vertices)
    BodyMesh(thesis31(1.7))  # other rest positions: a new surface
    assert mesh_mod._build_surface.cache_info().misses == info.misses + 1


def test_generic_skeleton_capsules():
    # a Y-shaped 2-D toy: trunk and two arms, names unknown to the anatomy table
    rest = [(0, 0, 0), (0, 0, 0.5), (0, 0.3, 0.8), (0, -0.3, 0.8), (0, 0.5, 0.8)]
    sk = Skeleton(["a", "b", "c", "d", "e"], [-1, 0, 1, 1, 2], rest,
                  [Dof("b_x", 1, (1.0, 0.0, 0.0)), Dof("c_x", 2, (1.0, 0.0, 0.0))])
    m = BodyMesh(sk)
    tm = m.to_trimesh()
    assert tm.is_watertight and len(tm.split(only_watertight=False)) == 1
    v, vb = m.vertices.numpy(), m.vertex_bone.numpy()
    d = bone_segment_distances(sk, v)
    own = d[np.arange(len(v)), vb]
    assert own.max() < 0.06 * 0.8 + 0.03  # max radius + blend swelling + voxel
    # rotating joint c (bone c: c → e) moves exactly its vertices
    x = torch.zeros(sk.pose_dim, dtype=torch.float32)
    x[6 + 1] = 0.8
    moved = (m.posed_vertices(x) - m.vertices).norm(dim=-1) > 1e-5
    assert torch.equal(moved, m.vertex_bone == sk.bone_index("c"))


# ---------------------------------------------------------------- posing
def test_zero_pose_is_rest(skel, body):
    x = torch.zeros(3, skel.pose_dim, dtype=torch.float64)
    for skinning in (False, True):
        p = body.posed_vertices(x, skinning=skinning)
        assert p.shape == (3, body.n_vertices, 3)
        assert torch.allclose(p, body.vertices.expand_as(p), atol=1e-12)


def test_root_motion_matches_scipy(skel, body):
    w = np.array([0.4, -1.1, 0.7])
    x = torch.zeros(skel.pose_dim, dtype=torch.float64)
    x[3:6] = torch.tensor(w)
    ref = Rotation.from_rotvec(w).apply(body.vertices.numpy())
    for skinning in (False, True):
        assert np.allclose(body.posed_vertices(x, skinning).numpy(), ref, atol=1e-10)
    x = torch.zeros(skel.pose_dim, dtype=torch.float64)
    x[:3] = torch.tensor([0.3, -0.2, 1.0])
    assert np.allclose(body.posed_vertices(x).numpy(), body.vertices.numpy() + [0.3, -0.2, 1.0])


def test_left_knee_moves_only_bones_below(skel, body):
    theta = 1.1
    x = one_dof_pose(skel, left_knee_flexion=theta)
    p = body.posed_vertices(x).numpy()
    v, vb = body.vertices.numpy(), body.vertex_bone.numpy()
    below = np.isin(vb, list(descendants(skel, "left_shin")))
    assert {skel.bone_names[b] for b in set(vb[below])} == {"left_shin", "left_foot", "left_toes"}
    q = skel.rest_positions[skel.joint_index("left_knee")].numpy()
    R = Rotation.from_rotvec(theta * np.array([0.0, 1.0, 0.0]))
    assert np.allclose(p[below], R.apply(v[below] - q) + q, atol=1e-10)
    assert np.abs(p[~below] - v[~below]).max() < 1e-12


def test_random_pose_rigid_matches_scipy_fk(skel, body):
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(2, skel.pose_dim, generator=gen, dtype=torch.float64) * 0.7
    x[:, :3] = 0
    p = body.posed_vertices(x).numpy()
    v, vb = body.vertices.numpy(), body.vertex_bone.numpy()
    for b in range(2):
        G = scipy_fk(skel, x[b].numpy())
        assert np.allclose(p[b], apply(G[vb], v), atol=1e-10)


def test_lbs_matches_scipy_fk(skel, body):
    x = one_dof_pose(skel, left_hip_flexion=0.9, left_knee_flexion=1.2, spine_flexion=0.3)
    x[3:6] = torch.tensor([0.1, 0.2, -0.3])
    G = scipy_fk(skel, x.numpy())
    W, v = body.skin_weights.numpy(), body.vertices.numpy()
    ref = np.einsum("vb,bij,vj->vi", W, G[:, :3, :3], v) + W @ G[:, :3, 3]
    assert np.allclose(body.posed_vertices(x, skinning=True).numpy(), ref, atol=1e-10)


def test_skin_weights(skel, body):
    W, vb, v = body.skin_weights.numpy(), body.vertex_bone.numpy(), body.vertices.numpy()
    assert W.shape == (body.n_vertices, skel.n_bones)
    assert np.all(W >= 0) and np.allclose(W.sum(1), 1, atol=1e-12)
    # support: the vertex's bone and its neighbours in the tree
    nb = {b: {b} for b in range(skel.n_bones)}
    for b, j in enumerate(skel.bone_joints):
        if j != 0:
            q = skel.joint_bone[skel.parents[j]]
            nb[b].add(q)
            nb[q].add(b)
    for i in range(0, len(v), 7):
        assert set(np.flatnonzero(W[i] > 0)) <= nb[vb[i]]
    # smooth falloff: blended at the knee, rigid at mid-thigh and mid-shin
    thigh, shin = skel.bone_index("left_thigh"), skel.bone_index("left_shin")
    leg = np.isin(vb, [thigh, shin])
    knee_z = skel.rest_positions[skel.joint_index("left_knee"), 2].item()
    at_knee = leg & (np.abs(v[:, 2] - knee_z) < 0.01)
    assert at_knee.sum() > 10
    assert np.all((W[at_knee, thigh] > 0.25) & (W[at_knee, shin] > 0.25))
    mid_thigh = (vb == thigh) & (np.abs(v[:, 2] - 0.7) < 0.03)
    mid_shin = (vb == shin) & (np.abs(v[:, 2] - 0.3) < 0.03)
    assert np.all(W[mid_thigh, thigh] > 0.99) and np.all(W[mid_shin, shin] > 0.99)
    # weights vary smoothly along the leg: neighbouring vertices differ little
    e = body.to_trimesh().edges_unique
    e = e[leg[e[:, 0]] & leg[e[:, 1]]]
    assert np.abs(W[e[:, 0]] - W[e[:, 1]]).max() < 0.5


def test_pose_dtype_and_batch(skel):
    m = BodyMesh(skel)
    x = torch.zeros(2, 3, skel.pose_dim, requires_grad=True)
    p = m.posed_vertices(x, skinning=True)
    assert p.shape == (2, 3, m.n_vertices, 3) and p.dtype == torch.float32
    p.square().sum().backward()
    assert torch.isfinite(x.grad).all()
    with pytest.raises(ShapeError):
        m.posed_vertices(torch.zeros(5))


# --------------------------------------------------------------- samples
def test_surface_samples_lie_on_the_mesh(body, rest_tm):
    s = body.surface_samples(4000, generator=torch.Generator().manual_seed(0))
    assert isinstance(s, SurfaceSamples)
    pts, nrm, fi = s.points.numpy(), s.normals.numpy(), s.face_index.numpy()
    assert pts.shape == (4000, 3) and s.bone_index.shape == (4000,)
    on_face = trimesh.triangles.closest_point(rest_tm.triangles[fi], pts)
    assert np.abs(on_face - pts).max() < 1e-12
    # brute force: the nearest point of the whole mesh is at distance ≈ 0
    sub = pts[:25]
    tri = np.repeat(rest_tm.triangles[None], len(sub), 0).reshape(-1, 3, 3)
    cp = trimesh.triangles.closest_point(tri, np.repeat(sub, len(rest_tm.faces), 0))
    dist = np.linalg.norm(cp - np.repeat(sub, len(rest_tm.faces), 0), axis=1)
    assert dist.reshape(len(sub), -1).min(1).max() < 1e-12
    assert np.allclose(nrm, rest_tm.face_normals[fi], atol=1e-9)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1)
    bary = trimesh.triangles.points_to_barycentric(rest_tm.triangles[fi], pts)
    corner = rest_tm.faces[fi, bary.argmax(1)]
    assert np.array_equal(s.bone_index.numpy(), body.vertex_bone.numpy()[corner])


def test_surface_samples_area_weighted_and_deterministic(skel, body, rest_tm):
    n = 40000
    s = body.surface_samples(n, generator=7)
    again = body.surface_samples(n, generator=torch.Generator().manual_seed(7))
    assert torch.equal(s.points, again.points)
    assert not torch.equal(s.points, body.surface_samples(n, generator=8).points)
    fb = body.face_bone.numpy()
    area = np.bincount(fb, weights=rest_tm.area_faces, minlength=skel.n_bones)
    expect = area / area.sum()
    got = np.bincount(fb[s.face_index.numpy()], minlength=skel.n_bones) / n
    sd = np.sqrt(expect * (1 - expect) / n)
    assert np.all(np.abs(got - expect) < 5 * sd + 1e-9)


def test_posed_samples_rotate_normals(skel, body):
    s = body.surface_samples(3000, generator=1)
    w = np.array([0.2, 0.9, -0.4])
    x = torch.zeros(2, skel.pose_dim, dtype=torch.float64)
    x[0, 3:6] = torch.tensor(w)
    theta = 0.8
    x[1, 6 + skel.dof_index("left_knee_flexion")] = theta
    p, n = body.pose_samples(s, x)
    assert p.shape == n.shape == (2, 3000, 3)
    assert torch.allclose(n.norm(dim=-1), torch.ones(2, 3000, dtype=torch.float64))
    R = Rotation.from_rotvec(w)
    assert np.allclose(p[0].numpy(), R.apply(s.points.numpy()), atol=1e-10)
    assert np.allclose(n[0].numpy(), R.apply(s.normals.numpy()), atol=1e-10)
    below = np.isin(s.bone_index.numpy(), list(descendants(skel, "left_shin")))
    Rk = Rotation.from_rotvec(theta * np.array([0.0, 1.0, 0.0]))
    assert below.sum() > 50
    assert np.allclose(n[1].numpy()[below], Rk.apply(s.normals.numpy()[below]), atol=1e-10)
    assert np.abs(n[1].numpy()[~below] - s.normals.numpy()[~below]).max() < 1e-12
    # skinned samples: convex blend of the bone transforms, normals renormalised
    ps, ns = body.pose_samples(s, x, skinning=True)
    assert torch.allclose(ns.norm(dim=-1), torch.ones(2, 3000, dtype=torch.float64))
    assert torch.allclose(ps[0], p[0], atol=1e-10)  # rigid root motion: blend is exact


# ------------------------------------------------------------ export / io
@pytest.mark.parametrize("ext", ["ply", "obj", "glb"])
def test_export_round_trip(skel, body, tmp_path, ext):
    x = one_dof_pose(skel, left_shoulder_flexion=1.2, right_knee_flexion=0.7)
    path = body.export(x, tmp_path / f"posed.{ext}")
    back = trimesh.load(path, force="mesh", process=False)
    assert len(back.vertices) == body.n_vertices and len(back.faces) == body.n_faces
    posed = body.posed_vertices(x).numpy()
    assert np.allclose(np.asarray(back.vertices), posed, atol=1e-5)


def test_export_errors(skel, body, tmp_path):
    with pytest.raises(FormatError, match="unknown mesh format"):
        body.export(None, tmp_path / "mesh.xyz")
    with pytest.raises(ShapeError):
        body.export(torch.zeros(2, skel.pose_dim), tmp_path / "two.ply")


def test_from_file_round_trip(skel, body, tmp_path):
    path = body.export(None, tmp_path / "rest.ply")
    W = body.skin_weights.numpy()
    m = BodyMesh.from_file(path, skel, weights=W)
    assert np.allclose(m.vertices.numpy(), body.vertices.numpy(), atol=1e-6)
    assert np.array_equal(m.faces.numpy(), body.faces.numpy())
    assert np.allclose(m.skin_weights.numpy(), W, atol=1e-6)
    np.save(tmp_path / "w.npy", 3.0 * W)  # rows are normalised
    m2 = BodyMesh.from_file(path, skel, weights=tmp_path / "w.npy")
    assert np.allclose(m2.skin_weights.numpy(), W, atol=1e-6)
    assert np.array_equal(m2.vertex_bone.numpy(), W.argmax(1))
    # no weights: nearest bone segment, smooth weights over the tree neighbours
    m3 = BodyMesh.from_file(path, skel)
    d = bone_segment_distances(skel, m3.vertices.double().numpy())
    assert np.array_equal(m3.vertex_bone.numpy(), d.argmin(1))
    assert np.allclose(m3.skin_weights.sum(1).numpy(), 1, atol=1e-6)


def test_from_file_errors(skel, body, tmp_path):
    path = body.export(None, tmp_path / "rest.ply")
    with pytest.raises(FormatError, match="no such mesh file"):
        BodyMesh.from_file(tmp_path / "missing.ply", skel)
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat nonsense\n\x00\x01")
    with pytest.raises(FormatError):
        BodyMesh.from_file(bad, skel)
    with pytest.raises(ShapeError, match="must have shape"):
        BodyMesh.from_file(path, skel, weights=np.ones((body.n_vertices, 3)))
    with pytest.raises(ShapeError, match="non-negative"):
        BodyMesh.from_file(path, skel, weights=-np.ones((body.n_vertices, skel.n_bones)))
    with pytest.raises(ShapeError, match="sum to zero"):
        BodyMesh.from_file(path, skel, weights=np.zeros((body.n_vertices, skel.n_bones)))
    junk = tmp_path / "w.npy"
    junk.write_text("not numpy")
    with pytest.raises(FormatError, match="npy"):
        BodyMesh.from_file(path, skel, weights=junk)
