"""Upright poses at a root position and heading, and the heading of a pose (checked with FK and scipy)."""

import math

import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.pose import heading, upright_pose
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.geometry import se3


def test_upright_pose_places_the_root_and_turns_it():
    sk = thesis31(1.6)
    chain = KinematicChain(sk, torch.float64)
    for yaw in (-3.0, -1.0, 0.0, 0.7, math.pi - 1e-3):
        x = upright_pose(sk, torch.tensor([1.0, -2.0, 0.9]), yaw)
        assert torch.allclose(chain.joint_positions(x[None])[0, 0], torch.tensor([1.0, -2.0, 0.9],
                              dtype=torch.float64), atol=1e-12)
        R = se3.exp(x[:6])[:3, :3].numpy()
        ref = Rotation.from_euler("z", yaw).as_matrix()
        assert abs(R - ref).max() < 1e-12
        assert abs(float(heading(x)) - yaw) < 1e-9
        assert (x[6:] == 0).all()


def test_heading_ignores_tilt_and_batches():
    sk = thesis31()
    x = torch.stack([upright_pose(sk, torch.zeros(3), y) for y in (0.3, -2.0)])
    assert torch.allclose(heading(x), torch.tensor([0.3, -2.0], dtype=torch.float64), atol=1e-9)


def test_upright_pose_batches_like_one_at_a_time():
    sk = thesis31()
    g = torch.Generator().manual_seed(0)
    roots = torch.randn(7, 3, generator=g, dtype=torch.float64)
    yaws = torch.linspace(-3.1, 3.1, 7, dtype=torch.float64)
    angles = 0.3 * torch.randn(7, sk.pose_dim - 6, generator=g, dtype=torch.float64)
    x = upright_pose(sk, roots, yaws, angles)
    assert x.shape == (7, sk.pose_dim)
    for i in range(7):
        assert torch.allclose(x[i], upright_pose(sk, roots[i], float(yaws[i]), angles[i]), atol=1e-12)
    assert upright_pose(sk, torch.zeros(3), yaws).shape == (7, sk.pose_dim)   # one root, many yaws
