"""Error measures against scipy rotations and hand computations."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.evaluation.metrics import bone_orientation_errors, d_ang, d_quat, mpjpe, tau


def test_d_ang_is_the_relative_rotation_angle():
    r1, r2 = Rotation.random(500, random_state=0), Rotation.random(500, random_state=1)
    q1 = torch.tensor(r1.as_quat(scalar_first=True))
    q2 = torch.tensor(r2.as_quat(scalar_first=True))
    ref = np.degrees((r1 * r2.inv()).magnitude())
    assert np.allclose(d_ang(q1, q2).numpy(), ref, atol=1e-9)
    assert np.allclose(d_ang(q1, -q2).numpy(), ref, atol=1e-9)  # sign invariant
    assert np.allclose(d_quat(q1[:, None], q2[:, None]).item(), ref.mean())


def test_tau_and_mpjpe():
    e = torch.tensor([[10.0, 50.0], [5.0, 5.0], [46.0, 0.0], [1.0, 2.0]])
    assert tau(e, 45).item() == 50.0
    a = torch.zeros(2, 3, 3)
    b = a.clone()
    b[..., 0] = 0.003
    assert abs(mpjpe(a, b).item() - 3.0) < 1e-6
    with pytest.raises(ShapeError):
        tau(e[0])


def test_bone_orientation_errors_match_scipy():
    s = thesis31()
    chain = KinematicChain(s, torch.float64)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(6, s.pose_dim, generator=gen, dtype=torch.float64) * 0.4
    y = x + torch.randn(x.shape, generator=gen, dtype=torch.float64) * 0.05
    bones = torch.tensor([s.bone_index("left_shin"), s.bone_index("neck")])
    e = bone_orientation_errors(chain, y, x, bones)
    Rx, Ry = chain.bone_rotations(x)[:, bones], chain.bone_rotations(y)[:, bones]
    ref = np.degrees(Rotation.from_matrix((Rx @ Ry.transpose(-1, -2)).reshape(-1, 3, 3).numpy())
                     .magnitude()).reshape(6, 2)
    assert np.allclose(e.numpy(), ref, atol=1e-8)
