"""Surface-sample blocks of the silhouette cost (posenet_hybrid.observations.blocks): samples on the
body surface, the blend matrix posing them like pytorch_kinematics / KinematicChain move their bones,
rigid groups by brute force, farthest-point order, blocks of given samples, bad input."""

import numpy as np
import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import se3
from posenet_hybrid.observations.blocks import (
    SampleBlocks,
    blocks_from_samples,
    make_sample_blocks,
    rigid_groups,
)

F64 = torch.float64
SKEL = thesis31()


@pytest.fixture(scope="module")
def body():
    # a coarser marching-cubes grid than the default: the same rigged body, built in a fraction
    return BodyMesh(SKEL, voxel_size=0.03)


def random_poses(skel, n, seed, scale=0.5):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, skel.pose_dim, generator=g, dtype=F64) * scale


def point_face_distances(points: np.ndarray, tri: np.ndarray, k: int = 48
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Exact distances ``(N, k)`` of points to the ``k`` triangles with the nearest centroids and
    those triangles' indices (Ericson's closest point on a triangle; the triangle a point lies on is
    always among the nearest centroids of a fine mesh)."""
    cen = tri.mean(1)
    d2 = ((points[:, None] - cen[None]) ** 2).sum(-1)
    idx = np.argpartition(d2, k, axis=1)[:, :k]
    t = tri[idx]                                                   # (N, k, 3, 3)
    a, b, c = t[:, :, 0], t[:, :, 1], t[:, :, 2]
    p = points[:, None]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2_ = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2_ - d1 * d6, d1 * d4 - d3 * d2_
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v, w = vb / denom, vc / denom
    # inside the face: the projection; otherwise the closest point on one of the three edges
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)
    q = a + v[..., None] * ab + w[..., None] * ac
    face = np.linalg.norm(p - q, axis=-1)

    def seg(x, y):
        e = y - x
        s = np.clip(((p - x) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-30), 0, 1)
        return np.linalg.norm(p - (x + s[..., None] * e), axis=-1)

    edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    return np.where(inside, face, edge), idx


def test_point_face_distances_helper_against_a_hand_computed_triangle():
    tri = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[5.0, 5, 5], [6, 5, 5], [5, 6, 5]]])
    pts = np.array([[0.2, 0.2, 0.3], [2.0, 0.0, 0.0], [-1.0, -1.0, 0.0], [0.6, 0.6, 0.0]])
    d, idx = point_face_distances(pts, tri, k=1)
    assert (idx[:, 0] == 0).all()
    np.testing.assert_allclose(d[:, 0], [0.3, 1.0, np.sqrt(2), np.sqrt(2) * 0.1], atol=1e-12)


def pk_bone_transforms(skel, x):
    """``(B, n_bones, 4, 4)`` bone motions from pytorch_kinematics on the URDF export:
    ``G_b = exp(ξ) T(q_0) T_b T(q_b)^-1`` (see posenet_hybrid.body.urdf)."""
    pk = pytest.importorskip("pytorch_kinematics")
    chain = pk.build_chain_from_urdf(skel.to_urdf().encode()).to(dtype=F64)
    names = chain.get_joint_parameter_names()
    th = x[:, 6:][:, [skel.dof_index(n) for n in names]]
    frames = chain.forward_kinematics(th)
    B = x.shape[0]
    out = torch.empty(B, skel.n_bones, 4, 4, dtype=F64)
    T0 = torch.eye(4, dtype=F64)
    T0[:3, 3] = skel.rest_positions[0]
    root = se3.exp(x[:, :6])
    for b, name in enumerate(skel.bone_names):
        Tq = torch.eye(4, dtype=F64)
        Tq[:3, 3] = -skel.rest_positions[skel.bone_joints[b]]
        out[:, b] = root @ T0 @ frames[name].get_matrix() @ Tq
    return out


def pose_blocks(bl: SampleBlocks, G: torch.Tensor) -> torch.Tensor:
    """Posed samples ``(B, nblk·k, 3)``: each block moves with ``Σ_b blend_b G_b`` (the docstring)."""
    Gb = torch.einsum("nb,pbij->pnij", bl.blend.double(), G[..., :3, :])     # (B, nblk, 3, 4)
    p = bl.offsets.double() + torch.cat([bl.centers[:, None, :3].double(),
                                         torch.zeros_like(bl.centers[:, None, :1].double())], -1)
    return torch.einsum("pnij,nkj->pnki", Gb, p).reshape(G.shape[0], -1, 3)


# --------------------------------------------------------------------------- rigid groups
@pytest.mark.parametrize("which", ["thesis31", "generic"])
def test_rigid_groups_are_exactly_the_bones_that_always_move_together(which):
    if which == "thesis31":
        skel = SKEL
    else:
        g = torch.Generator().manual_seed(8)
        axes = torch.nn.functional.normalize(torch.randn(5, 3, generator=g, dtype=F64), dim=-1)
        dofs = [Dof(f"d{i}", j, tuple(axes[i].tolist())) for i, j in enumerate([1, 1, 3, 5, 5])]
        skel = Skeleton(["r", "a", "b", "c", "e", "f", "g", "h"], [-1, 0, 1, 2, 0, 4, 5, 2],
                        torch.randn(8, 3, generator=g, dtype=F64), dofs)
    groups = rigid_groups(skel)
    assert len(groups) == skel.n_bones
    has_dof = {d.joint for d in skel.dofs}
    for rep in groups:
        assert groups[rep] == rep  # a representative represents itself
        j = skel.bone_joints[rep]
        assert j == 0 or j in has_dof
    G = KinematicChain(skel, F64)(random_poses(skel, 6, 1, scale=0.8))  # (6, nb, 4, 4)
    for a in range(skel.n_bones):
        for b in range(skel.n_bones):
            same = bool(torch.allclose(G[:, a], G[:, b], atol=1e-12))
            assert same == (groups[a] == groups[b]), (skel.bone_names[a], skel.bone_names[b])


def test_thesis31_rigid_groups_by_hand():
    g = rigid_groups(SKEL)
    name = lambda b: SKEL.bone_names[g[SKEL.bone_index(b)]]
    # no DoF at the toe, the knuckles, the head, the hip root, the sternoclavicular joint
    assert name("left_toes") == "left_foot" and name("right_fingers") == "right_hand"
    assert name("head") == "neck" and name("left_hip") == "pelvis"
    # the 3-DoF lower spine drives the abdomen; the chest joint has none: chest and clavicles follow
    assert name("chest") == "abdomen" and name("right_clavicle") == "abdomen"
    assert name("left_shin") == "left_shin" and name("pelvis") == "pelvis"


# --------------------------------------------------------------------------- make_sample_blocks
def test_shapes_dtypes_and_normalisation(body):
    bl = make_sample_blocks(body, 400, 16, skinning=True, generator=1)
    nblk, k, four = bl.offsets.shape
    assert k == 16 and four == 4 and bl.centers.shape == (nblk, 4)
    assert bl.blend.shape == (nblk, SKEL.n_bones) and bl.weights.shape == (nblk * k,)
    assert bl.points().shape == (nblk * k, 3)
    for t in (bl.offsets, bl.centers, bl.blend, bl.weights):
        assert t.dtype == body.vertices.dtype
    assert 0.85 * 400 <= nblk * k <= 1.15 * 400
    assert torch.equal(bl.offsets[..., 3], torch.ones(nblk, k))
    assert torch.equal(bl.centers[:, 3], torch.ones(nblk))
    # offsets are relative to the block centre
    torch.testing.assert_close(bl.offsets[..., :3].mean(1), torch.zeros(nblk, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(bl.weights.sum(), torch.tensor(1.0))
    assert (bl.weights > 0).all() and torch.allclose(bl.weights, bl.weights[0].expand_as(bl.weights))
    assert (bl.blend >= 0).all() and ((bl.blend > 0).sum(1) <= 3).all()
    torch.testing.assert_close(bl.blend.sum(1), torch.ones(nblk))
    moved = bl.to(F64)
    assert moved.offsets.dtype == moved.blend.dtype == moved.weights.dtype == F64


def test_area_weighted_weights_and_block_counts(body):
    eq = make_sample_blocks(body, 300, 20, generator=3)
    aw = make_sample_blocks(body, 300, 20, generator=3, area_weighted=True)
    torch.testing.assert_close(aw.weights.sum(), torch.tensor(1.0))
    assert aw.weights.max() > 2 * aw.weights.min()  # torso samples stand for more area than fingers'
    assert torch.equal(eq.offsets, aw.offsets)  # the same samples, other weights
    # area_power 1 spends blocks in proportion to area: the pelvis/torso get more, the hands fewer
    reps = rigid_groups(SKEL)
    hand = SKEL.bone_index("left_hand")

    def blocks_on(bl, b):
        return int((bl.blend.argmax(1) == b).sum())
    flat = make_sample_blocks(body, 600, 10, generator=3, area_power=1.0, skinning=False)
    sqrt = make_sample_blocks(body, 600, 10, generator=3, area_power=0.5, skinning=False)
    assert blocks_on(sqrt, reps[hand]) > blocks_on(flat, reps[hand])


def test_generator_forms_and_determinism(body):
    a = make_sample_blocks(body, 200, 10, generator=5)
    b = make_sample_blocks(body, 200, 10, generator=torch.Generator().manual_seed(5))
    c = make_sample_blocks(body, 200, 10, generator=6)
    d0 = make_sample_blocks(body, 200, 10, generator=None)
    d1 = make_sample_blocks(body, 200, 10, generator=0)
    assert torch.equal(a.offsets, b.offsets) and torch.equal(a.centers, b.centers)
    assert torch.equal(d0.centers, d1.centers)
    assert a.centers.shape != c.centers.shape or not torch.equal(a.centers, c.centers)


def test_samples_lie_on_the_rest_surface_and_blocks_are_compact(body):
    bl = make_sample_blocks(body, 300, 20, generator=2)
    tri = body.vertices.double()[body.faces].numpy()
    d = point_face_distances(bl.points().double().numpy(), tri)[0].min(1)
    assert d.max() < 1e-5  # on a triangle (float32 rounding)
    assert float(bl.offsets[..., :3].norm(dim=-1).max()) < 0.3  # blocks, not body-wide scatter


def test_samples_come_in_farthest_point_order(body):
    bl = make_sample_blocks(body, 300, 20, generator=4)
    for off in bl.offsets[..., :3].double():
        first = int(off.norm(dim=1).argmax())  # farthest from the block centre first
        order = [first]
        dist = (off - off[first]).norm(dim=1)
        for _ in range(off.shape[0] - 1):
            dist[order] = -1
            i = int(dist.argmax())
            order.append(i)
            dist = torch.minimum(dist, (off - off[i]).norm(dim=1))
        assert order == list(range(off.shape[0]))


def test_rigid_blocks_move_like_pytorch_kinematics_moves_their_faces(body):
    bl = make_sample_blocks(body, 300, 15, skinning=False, generator=7)
    onehot = bl.blend.argmax(1)
    assert torch.equal(bl.blend, torch.nn.functional.one_hot(onehot, SKEL.n_bones).to(bl.blend.dtype))
    pts = bl.points().double()
    tri = body.vertices.double()[body.faces].numpy()
    dist, faces = point_face_distances(pts.numpy(), tri)
    reps = torch.tensor(rigid_groups(SKEL))
    face_bone = body.face_bone.numpy()[faces]                         # (N, k)
    block = np.repeat(onehot.numpy(), bl.offsets.shape[1])
    # each sample lies on a face of its block's rigid group; that face's bone poses it
    ok = (dist < 1e-5) & (reps.numpy()[face_bone] == block[:, None])
    assert ok.any(1).all(), np.nonzero(~ok.any(1))[0]
    bone = face_bone[np.arange(len(pts)), ok.argmax(1)]
    x = random_poses(SKEL, 4, 9)
    got = pose_blocks(bl, pk_bone_transforms(SKEL, x))
    ref = KinematicChain(SKEL, F64).transform_points(x, pts, torch.from_numpy(bone))
    torch.testing.assert_close(got, ref, atol=2e-5, rtol=0)  # float32 blocks, URDF float32 offsets
    assert (got - pts).norm(dim=-1).max() > 0.2  # the poses move the samples a lot


def test_skinned_blocks_stay_on_the_skinned_surface(body):
    bl = make_sample_blocks(body, 400, 16, skinning=True, generator=8)
    reps = set(rigid_groups(SKEL))
    assert set(torch.nonzero(bl.blend.sum(0)).squeeze(1).tolist()) <= reps
    x = random_poses(SKEL, 3, 10, scale=0.3)
    got = pose_blocks(bl, pk_bone_transforms(SKEL, x))
    verts = body.double().posed_vertices(x, skinning=True)
    for b in range(3):
        tri = verts[b][body.faces].numpy()
        d = point_face_distances(got[b].numpy(), tri)[0].min(1)
        # a block blends its main bones only: near, not on, the linear-blend-skinned surface
        assert np.median(d) < 0.005 and d.max() < 0.05, (np.median(d), d.max())


def test_bad_sizes():
    body = BodyMesh(SKEL, voxel_size=0.05)
    for n, k in ((0, 20), (100, 0), (-5, 20)):
        with pytest.raises(ShapeError, match="n and block_size"):
            make_sample_blocks(body, n, k)


# --------------------------------------------------------------------------- blocks_from_samples
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_blocks_of_given_samples(dtype):
    g = torch.Generator().manual_seed(3)
    N, nb, k = 157, 6, 12
    pts = torch.randn(N, 3, generator=g, dtype=dtype)
    bone = torch.randint(0, nb - 1, (N,), generator=g)  # bone nb - 1 gets no sample
    bl = blocks_from_samples(pts, bone, nb, k)
    counts = torch.bincount(bone, minlength=nb)
    nblk = int(sum(-(-int(c) // k) for c in counts if c))
    assert bl.offsets.shape == (nblk, k, 4) and bl.blend.shape == (nblk, nb)
    assert bl.offsets.dtype == dtype
    real = bl.weights > 0
    assert int(real.sum()) == N
    torch.testing.assert_close(bl.weights[real], torch.full((N,), 1 / N, dtype=dtype))
    got = bl.points()[real].double()
    d = torch.cdist(got, pts.double())
    idx = d.argmin(1)
    assert float(d.min(1).values.max()) < 1e-6 and sorted(idx.tolist()) == list(range(N))  # each once
    # every block lies on one bone, the one its blend row names; padding repeats that bone's samples
    blk_of = torch.arange(nblk).repeat_interleave(k)
    assert torch.equal(bl.blend, torch.nn.functional.one_hot(bl.blend.argmax(1), nb).to(dtype))
    assert torch.equal(bone[idx], bl.blend.argmax(1)[blk_of[real]])
    allp = torch.cdist(bl.points().double(), pts.double()).argmin(1)
    assert torch.equal(bone[allp], bl.blend.argmax(1)[blk_of])
    assert bl.blend[:, nb - 1].sum() == 0


def test_blocks_from_integer_points_are_float32_and_shape_errors():
    pts = torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    bl = blocks_from_samples(pts, torch.tensor([0, 0, 1]), 2, 2)
    assert bl.offsets.dtype == torch.float32 and int((bl.weights > 0).sum()) == 3
    with pytest.raises(ShapeError, match="points must be"):
        blocks_from_samples(torch.zeros(4, 2), torch.zeros(4, dtype=torch.long), 2)
    with pytest.raises(ShapeError, match="bone_index"):
        blocks_from_samples(torch.zeros(4, 3), torch.zeros(3, dtype=torch.long), 2)


def test_sample_blocks_normalise_the_weights():
    off = torch.zeros(2, 3, 4)
    off[..., 3] = 1
    off[0, :, 0] = torch.tensor([-0.1, 0.0, 0.1])
    cen = torch.tensor([[1.0, 2.0, 3.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    bl = SampleBlocks(off, cen, torch.eye(2), torch.tensor([1.0, 1.0, 2.0, 0.0, 4.0, 0.0]))
    torch.testing.assert_close(bl.weights, torch.tensor([0.125, 0.125, 0.25, 0.0, 0.5, 0.0]))
    torch.testing.assert_close(bl.points(), torch.tensor([[0.9, 2, 3], [1, 2, 3], [1.1, 2, 3],
                                                          [0, 0, 0], [0, 0, 0], [0, 0, 0]]))
