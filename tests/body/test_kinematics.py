"""KinematicChain: FK against pytorch_kinematics and an independent per-joint loop; analytic vs
autograd vs finite-difference Jacobians (Eq. 2.58, 4.15–4.17)."""

import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import se3


@pytest.fixture(scope="module")
def skel():
    return thesis31()


@pytest.fixture(scope="module")
def chain(skel):
    return KinematicChain(skel).double()


def random_pose(skel, B, gen, scale=0.6):
    x = torch.randn(B, skel.pose_dim, generator=gen, dtype=torch.float64) * scale
    return x


def reference_fk(skel, x):
    """Independent FK: loop over joints with scipy rotations, G_j = G_parent T(q) R T(-q)."""
    import numpy as np

    x = x.numpy()
    B = x.shape[0]
    out = np.zeros((B, skel.n_joints, 4, 4))
    rest = skel.rest_positions.numpy()
    for b in range(B):
        G_root = se3.exp(torch.tensor(x[b, :6])).numpy()
        for j in range(skel.n_joints):
            R = np.eye(3)
            for i, d in enumerate(skel.dofs):
                if d.joint == j:
                    R = R @ Rotation.from_rotvec(np.array(d.axis) * x[b, 6 + i]).as_matrix()
            L = np.eye(4)
            L[:3, :3] = R
            L[:3, 3] = rest[j] - R @ rest[j]
            parent = G_root if skel.parents[j] < 0 else out[b, skel.parents[j]]
            out[b, j] = parent @ L
    return torch.tensor(out)


def test_zero_pose_is_rest(skel, chain):
    x = torch.zeros(2, skel.pose_dim, dtype=torch.float64)
    G = chain(x)
    assert torch.allclose(G, torch.eye(4, dtype=torch.float64).expand_as(G))
    assert torch.allclose(chain.joint_positions(x), skel.rest_positions.expand(2, -1, -1))


def test_fk_matches_independent_loop(skel, chain):
    gen = torch.Generator().manual_seed(1)
    x = random_pose(skel, 5, gen)
    ref = reference_fk(skel, x)
    G = chain(x)
    bone_joints = list(skel.bone_joints)
    assert torch.allclose(G, ref[:, bone_joints], atol=1e-12)
    pos = chain.joint_positions(x)
    ref_pos = torch.einsum("bjik,jk->bji", ref[..., :3, :3], skel.rest_positions) + ref[..., :3, 3]
    assert torch.allclose(pos, ref_pos, atol=1e-12)


def test_fk_matches_pytorch_kinematics(skel, chain):
    pk = pytest.importorskip("pytorch_kinematics")
    pchain = pk.build_chain_from_urdf(skel.to_urdf().encode()).to(dtype=torch.float64)
    names = pchain.get_joint_parameter_names()
    assert sorted(names) == sorted(skel.dof_names)
    perm = [skel.dof_index(n) for n in names]
    gen = torch.Generator().manual_seed(2)
    th = torch.randn(7, skel.n_dofs, generator=gen, dtype=torch.float64)
    frames = pchain.forward_kinematics(th[:, perm])
    x = torch.cat([torch.zeros(7, 6, dtype=torch.float64), th], 1)
    G = chain(x)
    T0 = torch.eye(4, dtype=torch.float64)
    T0[:3, 3] = -skel.rest_positions[0]
    for b, name in enumerate(skel.bone_names):
        Tq = torch.eye(4, dtype=torch.float64)
        Tq[:3, 3] = skel.rest_positions[skel.bone_joints[b]]
        # pytorch_kinematics parses URDF offsets in float32 (~3e-8 m error)
        assert torch.allclose(T0 @ G[:, b] @ Tq, frames[name].get_matrix(), atol=1e-6), name


def test_leading_batch_dims_and_float32(skel):
    chain32 = KinematicChain(skel)
    gen = torch.Generator().manual_seed(3)
    x = random_pose(skel, 6, gen).float().reshape(2, 3, -1)
    G = chain32(x)
    assert G.shape == (2, 3, skel.n_bones, 4, 4) and G.dtype == torch.float32
    ref = KinematicChain(skel).double()(x.double().reshape(6, -1)).reshape(2, 3, -1, 4, 4)
    assert torch.allclose(G.double(), ref, atol=1e-5)


def test_bad_pose_shape(chain):
    with pytest.raises(ShapeError, match="pose must have shape"):
        chain(torch.zeros(3, 5, dtype=torch.float64))


def _points(skel, gen, N=40):
    pts = torch.randn(N, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor(
        [0.0, 0.0, 1.0], dtype=torch.float64)
    bone = torch.randint(0, skel.n_bones, (N,), generator=gen)
    return pts, bone


def _finite_difference(chain, x, fn, eps=1e-6):
    cols = []
    for k in range(x.shape[-1]):
        d = torch.zeros_like(x)
        d[:, k] = eps
        cols.append((fn(chain.retract(x, d)) - fn(chain.retract(x, -d))) / (2 * eps))
    return torch.stack(cols, dim=-1)


def test_pose_jacobian_analytic_autograd_fd(skel, chain):
    gen = torch.Generator().manual_seed(4)
    x = random_pose(skel, 3, gen)
    pts, bone = _points(skel, gen)
    Ja = chain.pose_jacobian(x, pts, bone)
    assert Ja.shape == (3, len(pts), 3, skel.pose_dim)
    for mode in ("jacfwd", "jacrev"):
        Jg = chain.pose_jacobian_autograd(x, pts, bone, mode=mode)
        assert torch.allclose(Ja, Jg, rtol=1e-8, atol=1e-12)
    Jn = _finite_difference(chain, x, lambda y: chain.transform_points(y, pts, bone))
    rel = (Ja - Jn).norm() / Ja.norm()
    assert rel < 1e-8


def test_orientation_jacobian_analytic_autograd_fd(skel, chain):
    gen = torch.Generator().manual_seed(5)
    x = random_pose(skel, 3, gen)
    bones = torch.tensor([skel.bone_index(n) for n in
                          ("pelvis", "left_shin", "right_forearm", "neck", "left_hand")])
    Ja = chain.orientation_jacobian(x, bones)
    Jg = chain.orientation_jacobian_autograd(x, bones)
    assert torch.allclose(Ja, Jg, rtol=1e-8, atol=1e-12)
    R0 = chain.bone_rotations(x)[:, bones]

    def omega(y):
        R = chain.bone_rotations(y)[:, bones]
        return torch.tensor(
            Rotation.from_matrix((R @ R0.transpose(-1, -2)).reshape(-1, 3, 3).numpy()).as_rotvec()
        ).reshape(R.shape[:-1])

    Jn = _finite_difference(chain, x, omega)
    assert (Ja - Jn).norm() / Ja.norm() < 1e-8


def test_jacobian_zero_for_non_ancestors(skel, chain):
    x = torch.zeros(1, skel.pose_dim, dtype=torch.float64)
    b = skel.bone_index("left_shin")
    J = chain.pose_jacobian(x, torch.tensor([[0.0, 0.09, 0.3]], dtype=torch.float64),
                            torch.tensor([b]))
    for i, name in enumerate(skel.dof_names):
        if name.startswith(("right_", "spine", "neck", "left_shoulder", "left_elbow")):
            assert J[0, 0, :, 6 + i].abs().max() == 0, name
    assert J[0, 0, :, 6 + skel.dof_index("left_knee_flexion")].abs().max() > 0


def test_retract_composes_root_on_the_left(skel, chain):
    gen = torch.Generator().manual_seed(6)
    x = random_pose(skel, 4, gen)
    dx = random_pose(skel, 4, gen, scale=0.1)
    y = chain.retract(x, dx)
    assert torch.allclose(se3.exp(y[:, :6]), se3.exp(dx[:, :6]) @ se3.exp(x[:, :6]), atol=1e-12)
    assert torch.allclose(y[:, 6:], x[:, 6:] + dx[:, 6:])


def test_gradients_finite_at_zero_pose(skel):
    chain = KinematicChain(skel)
    x = torch.zeros(2, skel.pose_dim, requires_grad=True)
    chain.joint_positions(x).sum().backward()
    assert torch.isfinite(x.grad).all()


# ---------------------------------------------------------------- particles-last layout
def test_batch_last_layout_matches_forward():
    """bone_transforms_batch_last (the silhouette cost's layout) is forward() transposed."""
    sk = thesis31()
    chain = KinematicChain(sk).double()
    x = torch.randn(7, sk.pose_dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    x[0] = 0                                            # zero root rotation: small-angle branch
    x[1, 3:6] = torch.tensor([3.0, 0.5, -1.0])          # large root rotation
    G = chain.bone_transforms_batch_last(x)             # (nb, 3, 4, B)
    torch.testing.assert_close(G.permute(3, 0, 1, 2), chain(x)[:, :, :3], atol=1e-12, rtol=0)


def test_batch_last_layout_generic_skeleton():
    """Random axes, a DoF on the root, a rigid joint inside a chain, an end site."""
    from posenet_hybrid.body.skeleton import Dof, Skeleton

    g = torch.Generator().manual_seed(8)
    axes = torch.nn.functional.normalize(torch.randn(7, 3, generator=g, dtype=torch.float64), dim=-1)
    dofs = [Dof(f"d{i}", j, tuple(axes[i].tolist())) for i, j in
            enumerate([0, 1, 1, 3, 4, 4, 4])]
    sk = Skeleton(["r", "a", "b", "c", "d", "e"], [-1, 0, 1, 2, 0, 4],
                  torch.randn(6, 3, generator=g, dtype=torch.float64), dofs)
    x = torch.randn(4, sk.pose_dim, generator=g, dtype=torch.float64)
    chain = KinematicChain(sk).double()
    G = chain.bone_transforms_batch_last(x)
    torch.testing.assert_close(G.permute(3, 0, 1, 2), chain(x)[:, :, :3], atol=1e-12, rtol=0)
    assert sk.rigid_anchors == (0, 1, 1, 3, 4, 4)


def test_batch_last_layout_gradients_match_forward():
    sk = thesis31()
    chain = KinematicChain(sk).double()
    x = (torch.randn(3, sk.pose_dim, dtype=torch.float64) * 0.4).requires_grad_(True)
    w = torch.randn(sk.n_bones, 3, 4, 3, dtype=torch.float64)
    g1, = torch.autograd.grad((chain.bone_transforms_batch_last(x) * w).sum(), x)
    g2, = torch.autograd.grad((chain(x)[:, :, :3].permute(1, 2, 3, 0) * w).sum(), x)
    torch.testing.assert_close(g1, g2, atol=1e-10, rtol=1e-10)


def test_float32_constants_are_rounded_from_float64(skel):
    """A float32 chain holds the float64 constants rounded once, as .float() of a float64 chain."""
    a, b = KinematicChain(skel, torch.float32), KinematicChain(skel, torch.float64).float()
    for name, buf in a.named_buffers():
        assert torch.equal(buf, dict(b.named_buffers())[name]), name
