"""Manifold map g / g⁻¹ (Eq. 5.8–5.14) and the sensor-noise model (Eq. 5.33–5.35), checked against
forward kinematics (KinematicChain + imu.sensor_orientations), scipy rotations and
scipy.stats.vonmises_fisher."""

import math

import numpy as np
import pytest
import torch
from scipy import stats
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.skeleton import Dof, Skeleton
from posenet_hybrid.errors import ConfigError, ShapeError
from posenet_hybrid.geometry import quaternion
from posenet_hybrid.geometry.distances import geodesic, quaternion_angle
from posenet_hybrid.sensors.imu import IMURig, estimate_offsets, sensor_orientations
from posenet_hybrid.sensors.vmf import sample_rotation_noise
from posenet_hybrid.tracking.manifold import (
    ManifoldMap,
    perturb_sensors,
    vmf_equivalent_sigma,
)

F64 = torch.float64


@pytest.fixture(scope="module")
def skel():
    return thesis31()


@pytest.fixture(scope="module")
def chain(skel):
    return KinematicChain(skel).double()


@pytest.fixture(scope="module")
def rig():
    return IMURig.thesis_outdoor()


def random_offsets(S, seed):
    return torch.from_numpy(Rotation.random(S, random_state=seed).as_matrix())


def random_poses(skel, n, seed, root=1.0):
    """Poses inside the joint limits, root twist in [−root, root]^6 (|ω| < π)."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = skel.limits(F64)
    lo, hi = lo.clone(), hi.clone()
    lo[:6], hi[:6] = -root, root
    return lo + (hi - lo) * torch.rand(n, skel.pose_dim, generator=g, dtype=F64)


def random_quats(n, S, seed):
    q = Rotation.random(n * S, random_state=seed).as_quat()[:, [3, 0, 1, 2]]
    return torch.from_numpy(q).reshape(n, S, 4)


# --------------------------------------------------------------------------- decomposition
def test_thesis_outdoor_split(skel, rig):
    mm = ManifoldMap(skel, rig)
    assert mm.active_dim == 16 and mm.passive_dim == 15
    assert mm.root_passive
    passive = {skel.joint_names[b.passive_joint] for b in mm.branches}
    assert passive == {"root", "left_shoulder", "right_shoulder", "left_hip", "right_hip"}
    names = set(mm.passive_names)
    for side in ("left", "right"):
        for j in ("shoulder", "hip"):
            assert {f"{side}_{j}_flexion", f"{side}_{j}_abduction", f"{side}_{j}_twist"} <= names
    assert mm.active_names[:3] == ("root_px", "root_py", "root_pz")
    assert set(mm.active_names[3:]) | (names - {"root_wx", "root_wy", "root_wz"}) == set(skel.dof_names)
    assert "spine_flexion" in mm.active_names and "left_elbow_flexion" in mm.active_names


# --------------------------------------------------------------------------- g_inv reaches targets
@pytest.mark.parametrize("with_offsets", [False, True])
def test_g_inv_matches_random_sensor_orientations(skel, chain, rig, with_offsets):
    S = len(rig.names())
    R_BS = random_offsets(S, 11) if with_offsets else torch.eye(3, dtype=F64).expand(S, 3, 3)
    mm = ManifoldMap(skel, rig, R_BS if with_offsets else None).double()
    x_a = mm.g(random_poses(skel, 300, 0))
    q = random_quats(300, S, 1)                           # arbitrary sensor orientations
    x, valid = mm.g_inv(x_a, q, return_valid=True)
    assert valid.all()
    R_pred = sensor_orientations(chain, x, rig, R_BS)
    err = geodesic(R_pred, quaternion.to_matrix(q))
    assert err.max() < 1e-5
    torch.testing.assert_close(mm.g(x), x_a, atol=1e-9, rtol=0)


def test_g_inv_accepts_rotations_and_broadcasts(skel, chain, rig):
    mm = ManifoldMap(skel, rig).double()
    x_a = mm.g(random_poses(skel, 20, 2))
    q = random_quats(1, 5, 3)[0]                          # one frame (S, 4) for all particles
    x1 = mm.g_inv(x_a, q)
    x2 = mm.g_inv(x_a, quaternion.to_matrix(q))
    assert x1.shape == (20, skel.pose_dim)
    torch.testing.assert_close(x1, x2)
    R = sensor_orientations(chain, x1, rig, torch.eye(3, dtype=F64).expand(5, 3, 3))
    assert geodesic(R, quaternion.to_matrix(q)).max() < 1e-5
    # extra leading dims
    x3 = mm.g_inv(x_a.reshape(4, 5, -1), q)
    torch.testing.assert_close(x3.reshape(20, -1), x1)


def test_round_trip_recovers_pose(skel, chain, rig):
    S = len(rig.names())
    R_BS = random_offsets(S, 5)
    mm = ManifoldMap(skel, rig, R_BS).double()
    x = random_poses(skel, 400, 4)
    q = quaternion.from_matrix(sensor_orientations(chain, x, rig, R_BS))
    # with the pose itself as reference the very same pose comes back
    x_ref = mm.g_inv(mm.g(x), q, reference=x)
    torch.testing.assert_close(x_ref, x, atol=1e-9, rtol=0)
    # without reference: possibly the other ball-joint branch, but the same bone rotations
    x_free = mm.g_inv(mm.g(x), q)
    bones = chain.bone_rotations
    assert geodesic(bones(x_free), bones(x)).max() < 1e-8
    torch.testing.assert_close(x_free[:, mm.active_index], x[:, mm.active_index])
    torch.testing.assert_close(mm.root_position(x_free), mm.root_position(x))
    # hips (narrow limits) come back as the true angles: the other branch violates the limits
    hips = [skel.dof_index(f"{s}_hip_{a}") + 6 for s in ("left", "right")
            for a in ("flexion", "abduction", "twist")]
    torch.testing.assert_close(x_free[:, hips], x[:, hips], atol=1e-9, rtol=0)


def test_estimated_offsets_and_first_frame(skel, chain, rig):
    """R_BS from Eq. (5.10) on a first frame, then g⁻¹ on a second frame's measurements."""
    S = len(rig.names())
    R_true = random_offsets(S, 6)
    x = random_poses(skel, 2, 7)
    R_TS = sensor_orientations(chain, x, rig, R_true)
    R_BS = estimate_offsets(R_TS[0], chain.bone_rotations(x[:1])[0, rig.bone_index(skel)])
    torch.testing.assert_close(R_BS, R_true)
    mm = ManifoldMap(skel, rig, R_BS).double()
    x1 = mm.g_inv(mm.g(x[1:]), R_TS[1:], reference=x[1:])
    torch.testing.assert_close(x1, x[1:], atol=1e-9, rtol=0)


def test_float32_module(skel, chain, rig):
    R_BS = random_offsets(5, 15)
    mm = ManifoldMap(skel, rig, R_BS)
    # float64 input to a float32 module runs on the float64 constants (no precision lost)
    x = random_poses(skel, 50, 16)
    q = quaternion.from_matrix(sensor_orientations(chain, x, rig, R_BS))
    torch.testing.assert_close(mm.g_inv(mm.g(x), q, reference=x), x, atol=1e-9, rtol=0)
    mm = ManifoldMap(skel, rig)
    x = random_poses(skel, 200, 8)
    q = quaternion.from_matrix(sensor_orientations(chain, x, rig, torch.eye(3, dtype=F64).expand(5, 3, 3)))
    xf = mm.g_inv(mm.g(x.float()), q.float(), reference=x.float())
    assert xf.dtype == torch.float32
    R = sensor_orientations(chain, xf.double(), rig, torch.eye(3, dtype=F64).expand(5, 3, 3))
    assert geodesic(R, quaternion.to_matrix(q)).max() < 1e-4


def test_gradients_finite(skel, rig):
    mm = ManifoldMap(skel, rig).double()
    x_a = mm.g(random_poses(skel, 8, 9)).requires_grad_(True)
    q = random_quats(8, 5, 10).requires_grad_(True)
    x = mm.g_inv(x_a, q)
    x.sum().backward()
    assert torch.isfinite(x_a.grad).all() and torch.isfinite(q.grad).all()
    # at the rest pose with identity sensors (gimbal-free but many zero angles)
    x_a0 = torch.zeros(2, 16, dtype=F64)
    x_a0[:, 2] = skel.rest_positions[0, 2]
    x_a0.requires_grad_(True)
    q0 = quaternion.identity(2, 5, dtype=F64).requires_grad_(True)
    x0 = mm.g_inv(x_a0, q0)
    torch.testing.assert_close(x0, torch.zeros_like(x0), atol=1e-12, rtol=0)
    x0.sum().backward()
    assert torch.isfinite(x_a0.grad).all() and torch.isfinite(q0.grad).all()


# --------------------------------------------------------------------------- other rigs
@pytest.mark.parametrize("sensors, expected", [
    ({"l": "left_forearm", "r": "right_forearm"}, {"left_shoulder", "right_shoulder"}),
    ({"back": "pelvis", "chest": "chest", "l": "left_forearm", "r": "right_forearm"},
     {"root", "spine", "left_shoulder", "right_shoulder"}),
    ({"hand": "left_hand"}, {"root"}),
    ({"back": "pelvis", "head": "head", "shin": "left_shin"}, {"root", "spine", "left_hip"}),
])
def test_other_rigs_reach_targets(skel, chain, sensors, expected):
    rig = IMURig(sensors)
    S = len(sensors)
    mm = ManifoldMap(skel, rig).double()
    assert {skel.joint_names[b.passive_joint] for b in mm.branches} == expected
    assert mm.active_dim == skel.pose_dim - 3 * S
    assert mm.root_passive == ("root" in expected)
    x = random_poses(skel, 100, 12)
    q = random_quats(100, S, 13)
    out, valid = mm.g_inv(mm.g(x), q, return_valid=True)
    assert valid.all()
    R = sensor_orientations(chain, out, rig, torch.eye(3, dtype=F64).expand(S, 3, 3))
    assert geodesic(R, quaternion.to_matrix(q)).max() < 1e-5
    torch.testing.assert_close(mm.g(out), mm.g(x), atol=1e-9, rtol=0)
    # round trip on the sensors of x itself
    qx = quaternion.from_matrix(sensor_orientations(chain, x, rig, torch.eye(3, dtype=F64).expand(S, 3, 3)))
    torch.testing.assert_close(mm.g_inv(mm.g(x), qx, reference=x), x, atol=1e-9, rtol=0)


def _small_skeleton(shoulder_axes):
    """root → chest → shoulder (given axes) → elbow (1 DoF)."""
    dofs = [Dof("chest_a", 1, (1.0, 0, 0)), Dof("chest_b", 1, (0, 1.0, 0)), Dof("chest_c", 1, (0, 0, 1.0))]
    dofs += [Dof(f"sh{k}", 2, tuple(a)) for k, a in enumerate(shoulder_axes)]
    dofs += [Dof("elbow", 3, (0, 1.0, 0))]
    return Skeleton(["root", "chest", "shoulder", "elbow", "hand"], [-1, 0, 1, 2, 3],
                    [[0, 0, 1.0], [0, 0, 1.3], [0, 0.2, 1.4], [0, 0.2, 1.1], [0, 0.2, 0.9]], dofs,
                    bone_names=["pelvis", "chest", "upper_arm", "forearm", "hand"])


SMALL_RIG = {"p": "pelvis", "c": "chest", "f": "forearm"}


@pytest.mark.parametrize("skeleton, sensors, needle", [
    (thesis31(), {"a": "left_upper_arm", "b": "left_forearm", "c": "pelvis"}, "left_forearm"),
    (thesis31(), {"a": "left_forearm", "b": "left_hand"}, "left_hand"),
    (thesis31(), {"a": "left_shin", "b": "left_foot"}, "left_foot"),
    (thesis31(), {"a": "pelvis", "b": "chest", "c": "head"}, "head"),
    # a branch whose only multi-DoF joint has 2 DoF (no ball joint)
    (_small_skeleton([(1.0, 0, 0), (0, 1.0, 0)]), SMALL_RIG, "'f'"),
    # three DoFs that are not orthogonal do not count as a ball joint
    (_small_skeleton([(1.0, 0, 0), (0, 1.0, 0), (0, 0.6, 0.8)]), SMALL_RIG, "'f'"),
])
def test_unsupported_rigs_raise_config_error(skeleton, sensors, needle):
    with pytest.raises(ConfigError, match=needle):
        ManifoldMap(skeleton, IMURig(sensors))


def test_small_skeleton_with_ball_joint_works():
    sk = _small_skeleton([(1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)])
    rig = IMURig({"p": "pelvis", "c": "chest", "f": "forearm"})
    mm = ManifoldMap(sk, rig).double()
    assert mm.active_dim == sk.pose_dim - 9
    ch = KinematicChain(sk).double()
    x_a = torch.randn(50, mm.active_dim, dtype=F64, generator=torch.Generator().manual_seed(0))
    q = random_quats(50, 3, 14)
    out = mm.g_inv(x_a, q)
    R = sensor_orientations(ch, out, rig, torch.eye(3, dtype=F64).expand(3, 3, 3))
    assert geodesic(R, quaternion.to_matrix(q)).max() < 1e-5


def test_bad_inputs(skel, rig):
    with pytest.raises(ConfigError, match="same bone"):
        ManifoldMap(skel, IMURig({"a": "left_shin", "b": "left_shin"}))
    with pytest.raises(ConfigError):
        ManifoldMap(skel, IMURig({"a": "no_such_bone"}))
    with pytest.raises(ShapeError):
        ManifoldMap(skel, rig, torch.eye(3).expand(4, 3, 3))
    mm = ManifoldMap(skel, rig)
    with pytest.raises(ShapeError):
        mm.g_inv(torch.zeros(3, 15), quaternion.identity(3, 5))
    with pytest.raises(ShapeError):
        mm.g_inv(torch.zeros(3, 16), quaternion.identity(3, 4))
    with pytest.raises(ShapeError):
        mm.g(torch.zeros(3, 30))


# --------------------------------------------------------------------------- sensor noise
def test_perturb_sensors_vmf_angle_distribution_vs_scipy():
    kappa, N = 1000.0, 20000
    q = random_quats(1, 5, 20)[0]
    g = torch.Generator().manual_seed(0)
    qt = perturb_sensors(q, N, "vmf", kappa, g)
    assert qt.shape == (N, 5, 4)
    # noise q_w = q⁻¹ ∘ q̃ (Eq. 5.34): its angle is distributed like scipy's vMF about the identity
    qw = quaternion.multiply(quaternion.conjugate(q), qt)
    ours = (2 * torch.atan2(qw[..., 1:].norm(dim=-1), qw[..., 0].abs())).flatten().numpy()
    ref = stats.vonmises_fisher(np.array([1.0, 0, 0, 0]), kappa).rvs(N, random_state=1)
    theirs = 2 * np.arctan2(np.linalg.norm(ref[:, 1:], axis=1), np.abs(ref[:, 0]))
    assert stats.ks_2samp(ours[::5], theirs).pvalue > 1e-3
    # the rotation axis of the noise is isotropic
    axis = qw[..., 1:] / qw[..., 1:].norm(dim=-1, keepdim=True)
    assert axis.reshape(-1, 3).mean(0).abs().max() < 0.03
    # Eq. (5.34) multiplies on the right: q̃ = q ∘ q_w with q_w the vMF draws of the same seed
    q_w = sample_rotation_noise(N * 5, kappa, torch.Generator().manual_seed(0), dtype=F64)
    expected = quaternion.multiply(q, q_w.reshape(N, 5, 4))
    assert quaternion_angle(qt, expected).max() < 1e-6
    assert quaternion_angle(qt, quaternion.multiply(q_w.reshape(N, 5, 4), q)).max() > 0.1
    # reproducible with the same seed, others unchanged
    torch.testing.assert_close(perturb_sensors(q, N, "vmf", kappa, torch.Generator().manual_seed(0)), qt)
    for model in ("none", "gaussian"):
        out = perturb_sensors(q, 7, model)
        assert out.shape == (7, 5, 4)
        torch.testing.assert_close(out, q.expand(7, 5, 4))


def test_perturb_sensors_errors():
    q = quaternion.identity(5)
    with pytest.raises(ConfigError):
        perturb_sensors(q, 3, "uniform")
    with pytest.raises(ShapeError):
        perturb_sensors(q, None)
    with pytest.raises(ShapeError):
        perturb_sensors(q.expand(4, 5, 4), 3)
    assert perturb_sensors(q.expand(4, 5, 4), None, "vmf", 100.0, torch.Generator()).shape == (4, 5, 4)
    with pytest.raises(ConfigError):
        vmf_equivalent_sigma(-1.0)


def test_vmf_equivalent_sigma_matches_tangent_spread():
    """Per-component std of the rotation vector of vMF noise ≈ 2/√κ (scipy samples)."""
    kappa = 1000.0
    ref = stats.vonmises_fisher(np.array([1.0, 0, 0, 0]), kappa).rvs(40000, random_state=2)
    rotvec = Rotation.from_quat(ref[:, [1, 2, 3, 0]]).as_rotvec()
    assert rotvec.std(0) == pytest.approx([vmf_equivalent_sigma(kappa)] * 3, rel=0.03)


def test_sample_manifold_models(skel, chain, rig):
    mm = ManifoldMap(skel, rig).double()
    B, kappa = 4000, 1000.0
    x_true = random_poses(skel, 1, 21)
    q = quaternion.from_matrix(sensor_orientations(chain, x_true, rig,
                                                   torch.eye(3, dtype=F64).expand(5, 3, 3)))[0]
    x_a = mm.g(x_true).expand(B, -1)
    eye = torch.eye(3, dtype=F64).expand(5, 3, 3)

    # vMF: the samples satisfy the perturbed measurements exactly (same seed → same q̃)
    xs = mm.sample_manifold(x_a, q, "vmf", kappa, generator=torch.Generator().manual_seed(3),
                            reference=x_true)
    qt = perturb_sensors(q, B, "vmf", kappa, torch.Generator().manual_seed(3))
    R = sensor_orientations(chain, xs, rig, eye)
    assert geodesic(R, quaternion.to_matrix(qt)).max() < 1e-5
    torch.testing.assert_close(mm.g(xs), x_a, atol=1e-9, rtol=0)
    # the bone orientations deviate from the measurement like vMF noise (mean angle, scipy)
    dev = quaternion_angle(quaternion.from_matrix(R), q).flatten().numpy()
    ref = stats.vonmises_fisher(np.array([1.0, 0, 0, 0]), kappa).rvs(20000, random_state=4)
    ref_angle = 2 * np.arctan2(np.linalg.norm(ref[:, 1:], axis=1), np.abs(ref[:, 0]))
    assert dev.mean() == pytest.approx(ref_angle.mean(), rel=0.03)

    # none: g⁻¹ of the measurements
    x0 = mm.sample_manifold(x_a, q, "none", reference=x_true)
    torch.testing.assert_close(x0, x_true.expand(B, -1), atol=1e-9, rtol=0)

    # gaussian: N(0, σ²) on the passive parameters, active ones (root position included) untouched
    sigma = 0.05
    xg = mm.sample_manifold(x_a, q, "gaussian", sigma=sigma,
                            generator=torch.Generator().manual_seed(5), reference=x_true)
    torch.testing.assert_close(mm.g(xg), x_a, atol=1e-9, rtol=0)
    d = mm.passive(xg) - mm.passive(x_true)
    assert d.std(0).numpy() == pytest.approx([sigma] * 15, rel=0.06)
    assert d.mean(0).abs().max() < 4 * sigma / math.sqrt(B)
    # default σ is the vMF-equivalent one
    xg2 = mm.sample_manifold(x_a, q, "gaussian", kappa=kappa, generator=torch.Generator().manual_seed(6),
                             reference=x_true)
    d2 = mm.passive(xg2) - mm.passive(x_true)
    assert d2.std() == pytest.approx(vmf_equivalent_sigma(kappa), rel=0.05)
    with pytest.raises(ShapeError):
        mm.sample_manifold(x_a[0], q)


def test_compose_inverts_g_and_passive(skel, rig):
    mm = ManifoldMap(skel, rig).double()
    x = random_poses(skel, 50, 30)
    torch.testing.assert_close(mm.compose(mm.g(x), mm.passive(x)), x, atol=1e-10, rtol=0)
    mm2 = ManifoldMap(skel, IMURig({"l": "left_forearm", "r": "right_forearm"})).double()
    torch.testing.assert_close(mm2.compose(mm2.g(x), mm2.passive(x)), x, atol=1e-10, rtol=0)
