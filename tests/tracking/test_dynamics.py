"""Autoregressive motion prediction: exact on constant velocity, better than holding on real-like motion."""

import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from posenet_hybrid.data.procedural import procedural_motion
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.geometry import se3
from posenet_hybrid.tracking.dynamics import apply_increment, increments, motion_history, predict


def test_constant_velocity_is_predicted_exactly():
    T, D = 12, 31
    t = torch.arange(T, dtype=torch.float64)
    poses = torch.zeros(T, D, dtype=torch.float64)
    poses[:, 6:] = 0.05 * t[:, None] * torch.linspace(-1, 1, D - 6, dtype=torch.float64)
    # root: constant screw motion (rotation about z at 0.1 rad/frame plus a forward drift)
    step = se3.exp(torch.tensor([0.02, 0.0, 0.0, 0.0, 0.0, 0.1], dtype=torch.float64))
    G = torch.eye(4, dtype=torch.float64)
    for k in range(T):
        poses[k, :6] = se3.log(G)
        G = G @ step
    nxt = G  # pose T
    pred = predict(poses)
    assert torch.allclose(pred.mean[6:], 0.05 * T * torch.linspace(-1, 1, D - 6, dtype=torch.float64),
                          atol=1e-6)
    Rp = se3.exp(pred.mean[:6])[:3, :3].numpy()
    assert (Rotation.from_matrix(Rp) * Rotation.from_matrix(nxt[:3, :3].numpy()).inv()).magnitude() < 1e-6
    assert torch.allclose(se3.exp(pred.mean[:6])[:3, 3], nxt[:3, 3], atol=1e-6)


def test_increments_round_trip():
    m = procedural_motion("turning", seconds=1.0)
    d = increments(m.poses)
    x = m.poses[0]
    for k in range(len(d)):
        x = apply_increment(x, d[k])
    assert torch.allclose(se3.exp(x[:6]), se3.exp(m.poses[-1, :6]), atol=1e-9)
    assert torch.allclose(x[6:], m.poses[-1, 6:], atol=1e-9)


def test_ar3_beats_holding_the_last_pose_on_smooth_motion():
    m = procedural_motion("walking", seconds=3.0, fps=40)
    err_ar, err_hold = 0.0, 0.0
    for t in range(20, len(m) - 1):
        p = predict(m.poses[: t + 1])
        err_ar += (p.mean[6:] - m.poses[t + 1, 6:]).square().sum().item()
        err_hold += (m.poses[t, 6:] - m.poses[t + 1, 6:]).square().sum().item()
    assert err_ar < 0.2 * err_hold
    assert math.isfinite(err_ar)


def test_prediction_never_runs_away():
    """A track whose steps grew (e.g. a tracker drifting off) must not give an explosive forecast."""
    T, D = 25, 31
    steps = 0.01 * 1.2 ** torch.arange(T, dtype=torch.float64)  # steps growing by 20 % per frame
    hist = torch.zeros(T, D, dtype=torch.float64)
    hist[:, 6:] = torch.cumsum(steps, 0)[:, None]
    x = hist.clone()
    for _ in range(100):  # predictions fed back, as for a tracker that sees nothing
        x = torch.cat([x, predict(x[-31:]).mean[None]])
    first = (hist[1:, 6:] - hist[:-1, 6:]).abs().max()
    step = (x[1:, 6:] - x[:-1, 6:]).abs().max()
    assert torch.isfinite(x).all() and step <= first + 1e-9  # steps never grow beyond the history


def test_start_up_corrections_are_not_extrapolated():
    """An approximate start corrected by 0.3 m / 0.5 rad on frame 1 must not be predicted to move on
    at that speed: the start pose is left out of the history a prediction extrapolates."""
    D = 31
    start = torch.zeros(D, dtype=torch.float64)
    fixed = start.clone()
    fixed[0], fixed[10] = 0.3, 0.5  # the first frame's correction of the start pose
    moved = fixed.clone()
    moved[10] += 0.01              # then real motion, 0.01 rad per frame
    assert torch.equal(motion_history([start]), start[None])
    p = predict(motion_history([start, fixed]))
    assert torch.equal(p.mean, fixed)                 # held, not extrapolated by the correction
    p = predict(motion_history([start, fixed, moved]))
    assert torch.allclose(p.mean[10], torch.tensor(0.52, dtype=torch.float64))  # the motion only
    assert p.variance[10] > 0.0 and torch.isfinite(p.variance).all()
    with pytest.raises(ShapeError):
        motion_history([])
