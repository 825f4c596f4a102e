"""Body shape: the differentiable shape model poses like the package FK on the shaped skeleton (itself
checked against pytorch_kinematics), moves samples onto the shaped mesh, and keeps gradients finite."""

import math

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.body.mesh import BodyMesh
from posenet_hybrid.body.presets import thesis31
from posenet_hybrid.body.shape import BodyShape, ShapeModel, length_groups, radius_groups, shaped_rest
from posenet_hybrid.errors import ShapeError


@pytest.fixture(scope="module")
def samples():
    return BodyMesh(thesis31()).surface_samples(1500, 0)


def _random_model(samples, seed, len_sd=0.04, rad_sd=0.1):
    g = torch.Generator().manual_seed(seed)
    m = ShapeModel(samples)
    with torch.no_grad():
        m.log_scale.fill_(math.log(0.95))
        m.log_lengths.copy_(len_sd * torch.randn(len(m.lgroups), generator=g, dtype=torch.float64))
        m.log_radii.copy_(rad_sd * torch.randn(len(m.rgroups), generator=g, dtype=torch.float64))
    return m


def test_shaped_rest_by_hand():
    t = thesis31()
    f = torch.ones(t.n_joints, dtype=torch.float64)
    knee = t.joint_index("left_knee")
    f[knee] = 1.1
    rest = shaped_rest(t.rest_positions.double(), t.parents, torch.tensor(0.9, dtype=torch.float64), f)
    q0 = t.rest_positions.double()
    hip = t.parents[knee]
    assert torch.allclose(rest[0], 0.9 * q0[0])
    assert torch.allclose(rest[knee] - rest[hip], 0.9 * 1.1 * (q0[knee] - q0[hip]))
    ankle = t.joint_index("left_ankle")  # children move with the lengthened thigh
    assert torch.allclose(rest[ankle] - rest[knee], 0.9 * (q0[ankle] - q0[knee]))


def test_posed_equals_fk_of_the_shaped_skeleton(samples):
    m = _random_model(samples, 1)
    sk = m.shape().skeleton()
    assert torch.allclose(sk.rest_positions.double(), m.rest().detach(), atol=1e-12)
    x = 0.4 * torch.randn(5, 31, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    q, p = m.posed(x)
    chain = KinematicChain(sk, torch.float64)
    assert torch.allclose(q, chain.joint_positions(x), atol=1e-10)
    ref = chain.transform_points(x, m.points().detach(), samples.bone_index)
    assert torch.allclose(p, ref, atol=1e-10)
    q2, p2, R = m.posed_with_rotations(x)   # the bones' rotations of the same FK
    assert torch.equal(q2, q) and torch.equal(p2, p)
    assert torch.allclose(R, chain.bone_rotations(x), atol=1e-12)


def test_samples_lie_on_the_shaped_mesh(samples):
    """Moved template samples lie on (or inside) BodyMesh(shaped skeleton, radius factors)."""
    m = _random_model(samples, 3, rad_sd=0.08)
    sh = m.shape()
    body = sh.body()
    dense = body.surface_samples(120_000, 1).points.float()
    pts = m.points().detach().float()
    d = torch.cat([torch.cdist(c, dense).min(1).values for c in pts.split(500)])
    assert float(d.median()) < 0.006 and float((d < 0.025).double().mean()) > 0.85
    # the unshaped template samples are clearly farther from it
    d0 = torch.cat([torch.cdist(c, dense).min(1).values for c in samples.points.float().split(500)])
    assert float(d0.median()) > 2 * float(d.median())


def test_gradients_are_finite(samples):
    m = ShapeModel(samples)
    x = torch.zeros(2, 31, dtype=torch.float64, requires_grad=True)
    _, p = m.posed(x)
    p.square().sum().backward()
    for t in (x.grad, m.log_scale.grad, m.log_lengths.grad, m.log_radii.grad):
        assert t is not None and torch.isfinite(t).all()
    assert float(m.log_radii.grad.abs().sum()) > 0 and float(m.log_lengths.grad.abs().sum()) > 0


def test_body_shape_round_trip_and_errors():
    t = thesis31()
    sh = BodyShape(1.05, {"knee": 1.02, "elbow": 0.97}, {"thigh": 1.2, "chest": 0.9})
    back = BodyShape.from_dict(sh.to_dict())
    assert back == sh and sh.height == pytest.approx(1.8375)
    assert sh.errors(sh) == {"bone_length_percent": 0.0, "radius_percent": 0.0, "height_percent": 0.0}
    e = BodyShape().errors(sh)
    assert e["height_percent"] == pytest.approx(100 * (1 - 1 / 1.05))
    assert e["radius_percent"] == pytest.approx(100 * (0.2 / 1.2 + 0.1 / 0.9) / len(radius_groups(t)))
    f = sh.mesh_factors()
    assert f["left_thigh"] == f["right_thigh"] == 1.2 and f["pelvis"] == 1.0
    assert set(length_groups(t)) >= {"knee", "elbow", "spine"} and "left_knee" not in length_groups(t)
    near = BodyShape.from_skeleton(sh.skeleton(), f)
    assert near.radii["thigh"] == pytest.approx(1.2)
    assert near.lengths["knee"] == pytest.approx(1.05 * 1.02)  # height folded into the lengths


@pytest.mark.parametrize("kw, match", [
    ({"height_scale": 0.0}, "height_scale"), ({"lengths": {"shin": 1.0}}, "unknown group"),
    ({"radii": {"thigh": -1.0}}, "positive"), ({"radii": {"thigh": float("nan")}}, "positive"),
])
def test_bad_shapes(kw, match):
    with pytest.raises(ShapeError, match=match):
        BodyShape(**kw)
