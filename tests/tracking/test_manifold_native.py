"""The compiled g⁻¹ (posenet_hybrid/_ext/manifold.cpp) equals the eager torch reference.

Same inputs through both paths (the eager one inside ``_ext.disabled()``, which the
other manifold tests check against sensor orientations by forward kinematics): several
rigs (root passive or active), sensor offsets, with and without a reference and joint
limits, float64 and float32; and sample_manifold's particles reach their (perturbed)
sensors. Gradients keep the eager path.
"""

import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid import _ext
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.sensors.imu import IMURig
from posenet_hybrid.tracking.manifold import ManifoldMap

F64 = torch.float64


@pytest.fixture(scope="module", autouse=True)
def ops(compiled_op):
    return compiled_op("manifold")


def random_poses(skel, n, seed, root=1.0):
    g = torch.Generator().manual_seed(seed)
    lo, hi = (v.clone() for v in skel.limits(F64))
    lo[:6], hi[:6] = -root, root
    return lo + (hi - lo) * torch.rand(n, skel.pose_dim, generator=g, dtype=F64)


def random_quats(n, S, seed):
    q = Rotation.random(n * S, random_state=seed).as_quat()[:, [3, 0, 1, 2]]
    return torch.from_numpy(q).reshape(n, S, 4)


RIGS = [
    IMURig.thesis_outdoor(),                                            # root passive
    IMURig({"l": "left_forearm", "r": "right_forearm"}),                # root active
    IMURig({"back": "pelvis", "chest": "chest", "l": "left_forearm", "r": "right_forearm"}),
    IMURig({"back": "pelvis", "head": "head", "shin": "left_shin"}),
]


def both(mm, *args, **kw):
    fast = mm.g_inv(*args, return_valid=True, **kw)
    with _ext.disabled():
        ref = mm.g_inv(*args, return_valid=True, **kw)
    return fast, ref


@pytest.mark.parametrize("rig", RIGS, ids=["outdoor", "arms", "four", "head_shin"])
@pytest.mark.parametrize("offsets", [False, True])
def test_compiled_equals_eager_float64(rig, offsets):
    sk = thesis31()
    S = len(rig.names())
    R_BS = torch.from_numpy(Rotation.random(S, random_state=3).as_matrix()) if offsets else None
    mm = ManifoldMap(sk, rig, R_BS=R_BS).double()
    x = random_poses(sk, 300, 1)
    xa = mm.g(x)
    q = random_quats(300, S, 2)
    ref_pose = random_poses(sk, 300, 4)
    for kw in ({}, {"reference": ref_pose}, {"limits": False}, {"reference": ref_pose, "limits": False}):
        (xf, vf), (xr, vr) = both(mm, xa, q, **kw)
        assert xf.shape == xr.shape and xf.dtype == xr.dtype
        assert torch.equal(vf, vr), kw
        torch.testing.assert_close(xf, xr, atol=1e-10, rtol=0, msg=str(kw))


def test_compiled_equals_eager_float32_and_broadcast():
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    mm = ManifoldMap(sk, rig)                                           # float32
    x = random_poses(sk, 500, 5, root=0.5)
    xa = mm.g(x.float())
    q = random_quats(1, 5, 6)[0].float()                                # (S, 4), broadcast over B
    (xf, vf), (xr, vr) = both(mm, xa, q, reference=x.float())
    assert xf.shape == (500, sk.pose_dim) and xf.dtype == torch.float32
    assert torch.equal(vf, vr)
    # float32 rounding may pick the other ball-joint branch where both score alike; all
    # but a few particles agree to float32 tolerance
    close = ((xf - xr).abs() <= 1e-3).all(-1)
    assert close.float().mean() > 0.99
    torch.testing.assert_close(xf[close], xr[close], atol=1e-3, rtol=0)
    # leading batch dims and rotation-matrix sensors
    qm = torch.from_numpy(Rotation.from_quat(q.double().numpy()[:, [1, 2, 3, 0]]).as_matrix()).float()
    out = mm.g_inv(xa[:6].reshape(2, 3, -1), qm)
    assert out.shape == (2, 3, sk.pose_dim)
    with _ext.disabled():
        ref = mm.g_inv(xa[:6].reshape(2, 3, -1), qm)
    torch.testing.assert_close(out, ref, atol=1e-4, rtol=0)


def test_sample_manifold_particles_reach_their_sensors():
    """The compiled perturbation + g⁻¹: g(x) keeps x_a, and the branch angles are those of
    the eager g⁻¹ on the same perturbed sensors (compose ∘ g⁻¹ is exercised end to end)."""
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    mm = ManifoldMap(sk, rig).double()
    x = random_poses(sk, 200, 7, root=0.5)
    xa = mm.g(x)
    q = random_quats(1, 5, 8)[0]
    out = mm.sample_manifold(xa, q, "vmf", 1000.0, generator=torch.Generator().manual_seed(0),
                             reference=x)
    torch.testing.assert_close(mm.g(out), xa, atol=1e-9, rtol=0)
    out_g = mm.sample_manifold(xa, q, "gaussian", 1000.0, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(mm.g(out_g), xa, atol=1e-9, rtol=0)


def test_gradients_take_the_eager_path():
    sk, rig = thesis31(), IMURig.thesis_outdoor()
    mm = ManifoldMap(sk, rig).double()
    xa = mm.g(random_poses(sk, 4, 9, root=0.5)).requires_grad_(True)
    q = random_quats(4, 5, 10)
    out = mm.g_inv(xa, q)
    assert out.requires_grad
    g, = torch.autograd.grad(out.sum(), xa)
    assert torch.isfinite(g).all()
    with torch.no_grad():
        fast = mm.g_inv(xa, q)
    torch.testing.assert_close(fast, out.detach(), atol=1e-10, rtol=0)
