"""Camera-relative posebits (issue 15): depth order and facing against an explicit camera,
per-(pose, yaw) evaluation in the estimator, and the mirror ambiguity they break."""

import math

import numpy as np
import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.definitions import (
    CAMERA_POOL,
    FULL_POOL,
    Posebit,
    camera_vectors,
    evaluate,
    features,
)
from posenet_hybrid.posebits.estimate import (
    camera_log_prior,
    chamfer_energy,
    estimate_pose,
    project_hypotheses,
    rotate_yaw,
)
from posenet_hybrid.posebits.render import _camera

SKEL = thesis31()
CHAIN = KinematicChain(SKEL, dtype=torch.float64)
NAMES = list(SKEL.joint_names)


def random_poses(n, seed):
    g = torch.Generator().manual_seed(seed)
    x = 0.6 * (torch.rand(n, SKEL.pose_dim, generator=g, dtype=torch.float64) - 0.5)
    x[:, :3] = 0.0
    x[:, 5] = 2 * math.pi * torch.rand(n, generator=g, dtype=torch.float64)  # any heading
    return x


def test_pool_names_and_questions():
    assert len(CAMERA_POOL) == 9 and len(FULL_POOL) == 39
    assert len({p.name for p in FULL_POOL}) == 39
    assert CAMERA_POOL[0].name == "facing_camera"
    assert CAMERA_POOL[1].question == "Is the left wrist closer to the camera than the hips?"
    with pytest.raises(ShapeError):
        Posebit("x", "camera", ("left_wrist", "root"), 0.0, True, "left")
    with pytest.raises(ShapeError):
        camera_vectors([FULL_POOL[0]], CHAIN.joint_positions(random_poses(1, 0)), SKEL)


@pytest.mark.parametrize("azimuth", [0.3, 2.0, 4.4])
def test_nearer_bits_against_an_explicit_pinhole_camera(azimuth):
    """Depth in a look-at camera (p_c = R p + t, z = depth) decides "closer to the camera"."""
    P = CHAIN.joint_positions(random_poses(20, 1))
    bits = [p for p in CAMERA_POOL if p.direction == "nearer"]
    got = evaluate(bits, P, SKEL, toward_camera=torch.tensor(
        [math.cos(azimuth), math.sin(azimuth), 0.0], dtype=torch.float64))
    for b in range(P.shape[0]):
        cam = _camera(P[b].mean(0).numpy(), azimuth, 0.0, 4.0, 256)
        R, t = cam.R.numpy(), cam.t.numpy()
        depth = P[b].numpy() @ R.T + t  # camera coordinates; column 2 is the depth
        for i, p in enumerate(bits):
            za, zb = depth[NAMES.index(p.joints[0]), 2], depth[NAMES.index(p.joints[1]), 2]
            assert bool(got[b, i]) == (za < zb)


def test_facing_against_hand_computed_dot_products():
    P = CHAIN.joint_positions(random_poses(30, 2)).numpy()
    c = np.array([math.cos(1.1), math.sin(1.1), 0.0])
    f = features([CAMERA_POOL[0]], torch.from_numpy(P), SKEL, torch.from_numpy(c))[:, 0].numpy()
    for b in range(P.shape[0]):
        left = P[b, NAMES.index("left_hip")] - P[b, NAMES.index("right_hip")]
        left /= np.linalg.norm(left)
        up = P[b, NAMES.index("neck")] - P[b, NAMES.index("root")]
        up -= up.dot(left) * left
        up /= np.linalg.norm(up)
        assert f[b] == pytest.approx(np.cross(left, up).dot(c), abs=1e-12)
    # the rest pose faces +x: the estimator's camera sees it from the front
    rest = CHAIN.joint_positions(torch.zeros(1, SKEL.pose_dim, dtype=torch.float64))
    assert bool(evaluate([CAMERA_POOL[0]], rest, SKEL)[0, 0])


def test_camera_prior_per_yaw_equals_evaluating_the_rotated_pose():
    x = random_poses(4, 3)
    x[:, 3:6] = 0.0  # yaw-free candidates
    P = CHAIN.joint_positions(x)
    V = camera_vectors(list(CAMERA_POOL), P, SKEL)[None]  # (1, K, 9, 3)
    # off the multiples of 90°, where the facing feature of a zero-yaw root is exactly 0 (a tie)
    yaws = 0.1 + torch.linspace(0, 2 * math.pi, 13, dtype=torch.float64)[:-1]
    prob = torch.full((1, 9), 0.8, dtype=torch.float64)
    lp = camera_log_prior(V, list(CAMERA_POOL), prob, yaws)
    for k in range(4):
        for y, th in enumerate(yaws):
            Q = CHAIN.joint_positions(rotate_yaw(x[k:k + 1], th.reshape(1)))
            bits = evaluate(list(CAMERA_POOL), Q, SKEL)[0]
            want = float((bits.double() * math.log(0.8) + (~bits).double() * math.log(0.2)).sum())
            assert float(lp[0, k, y]) == pytest.approx(want, abs=1e-9)


def mirror(P):
    """Left–right mirror of joints (N, J, 3): reflect y → −y and swap the left/right labels."""
    swap = [NAMES.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_"))
            for n in NAMES]
    Q = P[:, swap].clone()
    Q[..., 1] = -Q[..., 1]
    return Q


def test_mirror_turned_by_180_degrees_looks_the_same_and_flips_facing():
    x = random_poses(10, 4)
    x[:, 3:6] = 0.0
    P = CHAIN.joint_positions(x)
    P = P - P[:, :1]
    c, s = -1.0, 0.0  # Rz(pi)
    Rz = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)
    M = mirror(P) @ Rz.T
    # identical unlabelled orthographic views: zero chamfer energy both ways
    h, ctr = torch.full((10,), 100.0, dtype=torch.float64), torch.zeros(10, 2, dtype=torch.float64)
    uv, _ = project_hypotheses(P[:, None], torch.zeros(1, dtype=torch.float64), h, ctr)
    uvm, _ = project_hypotheses(M[:, None], torch.zeros(1, dtype=torch.float64), h, ctr)
    # (the expanded form ‖m‖² + ‖P‖² − 2 m·P cancels to ~1e-12 px² at 100 px)
    assert float(chamfer_energy(uv[:, 0, 0], uvm).abs().max()) < 1e-9
    fa, fm = (features([CAMERA_POOL[0]], Z, SKEL)[:, 0] for Z in (P, M))
    assert torch.allclose(fm, -fa, atol=1e-12)
    assert torch.equal(evaluate([CAMERA_POOL[0]], M, SKEL), ~evaluate([CAMERA_POOL[0]], P, SKEL))
    # depth bits: the mirror's right wrist is as near as the original's left wrist is far
    near = {p.name: p for p in CAMERA_POOL}
    lw = features([near["left_wrist_nearer_camera_than_hips"]], P, SKEL)[:, 0]
    rw_m = features([near["right_wrist_nearer_camera_than_hips"]], M, SKEL)[:, 0]
    assert torch.allclose(rw_m, -lw, atol=1e-12)


def test_true_camera_bits_resolve_the_mirror_in_the_estimator():
    """The estimator alone cannot tell a pose from its 180°-turned mirror; hard camera bits can."""
    x = random_poses(1, 5)
    x[:, 3:6] = 0.0
    P = CHAIN.joint_positions(x)
    P = P - P[:, :1]
    Rz = torch.tensor([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1]], dtype=torch.float64)
    cand = torch.cat([P, mirror(P) @ Rz.T])  # the pose and its turned mirror, both candidates
    h, ctr = torch.full((1,), 100.0, dtype=torch.float64), torch.zeros(1, 2, dtype=torch.float64)
    uv, _ = project_hypotheses(P[None], torch.zeros(1, dtype=torch.float64), h, ctr)
    z = uv[:, 0, 0]
    truth = evaluate(list(CAMERA_POOL), P, SKEL).double()
    V = camera_vectors(list(CAMERA_POOL), cand, SKEL)[None]
    for order in ((0, 1), (1, 0)):  # whichever comes first, the true one wins
        c = cand[list(order)][None]
        est = estimate_pose(z, torch.zeros(1, 2, SKEL.pose_dim, dtype=torch.float64),
                            torch.full((1, 2), 0.5, dtype=torch.float64), n_yaw=4,
                            candidate_joints=c, camera_posebits=list(CAMERA_POOL),
                            camera_vectors=V[:, list(order)], camera_prob=truth)
        assert order[int(est.candidate[0])] == 0 and int(est.yaw_index[0]) == 0
