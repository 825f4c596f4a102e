"""Motion prediction: 3rd-order autoregression on the recent estimates (thesis §5.4.4, "Dynamics").

The thesis predicts the next pose from the previous three estimates by a
3rd-order autoregression (with Gaussian-process regression) that gives a
prediction ``x_pred`` and a covariance ``Σ_pred``. Here the regression is
linear (ridge) and acts on frame-to-frame increments, which keeps it exact for
constant-velocity motion: joint-angle increments ``Δθ_t = θ_t − θ_{t−1}`` and
body-frame root increments ``δ_t = log(G_{t−1}⁻¹ G_t)`` (twists, so root
rotations near π are handled on SE(3)) are predicted as
``Δ_t = Σ_{i=1..p} a_i Δ_{t−i}`` with coefficients ``a`` shared by all
dimensions and fit by least squares over a sliding window; the predicted step is
bounded by the largest step in the window, so predictions fed back without
observations cannot grow exponentially. ``Σ_pred`` is the per-dimension variance of the
fit's residuals. Poses are ``(D,)`` vectors in
this package's convention (root twist first).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import ShapeError
from ..geometry import se3


@dataclass
class Prediction:
    """Predicted pose and its uncertainty.

    Attributes:
        mean: ``(D,)`` predicted pose.
        variance: ``(D,)`` per-coordinate variance of the prediction (root twist increment
            coordinates for the first 6, radians² for the joint angles).
        coefficients: ``(p,)`` the autoregression coefficients used.
    """

    mean: torch.Tensor
    variance: torch.Tensor
    coefficients: torch.Tensor


def increments(poses: torch.Tensor) -> torch.Tensor:
    """``(T, D) -> (T−1, D)``: body-frame root twist increments and joint-angle differences."""
    G = se3.exp(poses[:, :6])
    root = se3.log(se3.inverse(G[:-1]) @ G[1:])
    return torch.cat([root, poses[1:, 6:] - poses[:-1, 6:]], dim=1)


def apply_increment(pose: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`increments` for one step: ``(D,), (D,) -> (D,)``."""
    G = se3.exp(pose[:6]) @ se3.exp(delta[:6])
    return torch.cat([se3.log(G), pose[6:] + delta[6:]])


def motion_history(estimates: list[torch.Tensor], window: int = 31) -> torch.Tensor:
    """The estimates ``(T, D)`` a prediction may extrapolate: the last ``window`` tracked frames.

    ``estimates[0]`` is the start pose, which is often only approximate (a user's guess, a
    fitted start): the step from it to the first tracked frame is a correction, not motion, and
    extrapolating it at constant velocity runs the body away. So the start pose is left out
    once a tracked frame exists: ``[x0]`` → ``[x0]``, ``[x0, x1]`` → ``[x1]`` (the prediction
    holds ``x1``), ``[x0, x1, x2, …]`` → ``[x1, x2, …]``.
    """
    if not estimates:
        raise ShapeError("motion_history needs at least the start pose")
    tracked = estimates[1:] if len(estimates) > 1 else estimates
    return torch.stack(tracked[-window:])


def predict(history: torch.Tensor, order: int = 3, window: int = 30, ridge: float = 1e-3
            ) -> Prediction:
    """Predict the next pose from the previous estimates ``(T, D)`` (oldest first).

    With fewer than ``order + 2`` frames the prediction is constant velocity (one
    frame: the same pose), with the mean squared step as its variance (zero for one
    frame; callers put a floor under it). ``ridge`` regularises the coefficients
    toward constant velocity ``a = (1, 0, …)``. Trackers pass :func:`motion_history`,
    which leaves out the start pose so that its correction is never extrapolated.
    """
    if history.dim() != 2 or history.shape[0] == 0:
        raise ShapeError(f"history must be (T, D) with T ≥ 1, got {tuple(history.shape)}")
    T, D = history.shape
    zeros = torch.zeros(D, dtype=history.dtype, device=history.device)
    if T == 1:
        return Prediction(history[0].clone(), zeros, torch.zeros(order, dtype=history.dtype))
    d = increments(history[-(window + 1):])
    prior = torch.zeros(order, dtype=history.dtype, device=history.device)
    prior[0] = 1.0
    if d.shape[0] < order + 1:
        return Prediction(apply_increment(history[-1], d[-1]), d.square().mean(0), prior)
    # rows: Δ_t (all dims) ≈ Σ_i a_i Δ_{t−i}
    n = d.shape[0] - order
    X = torch.stack([d[order - i - 1: order - i - 1 + n] for i in range(order)], dim=-1)  # (n, D, p)
    y = d[order:]  # (n, D)
    A = X.reshape(-1, order)
    b = y.reshape(-1)
    lam = ridge * (A.square().sum() / max(len(A), 1) + 1e-12)
    H = A.T @ A + lam * len(A) * torch.eye(order, dtype=A.dtype, device=A.device)
    a = torch.linalg.solve(H, A.T @ b + lam * len(A) * prior)
    resid = y - (X @ a)
    var = resid.square().mean(0)
    recent = torch.stack([d[-1 - i] for i in range(order)], dim=-1)  # (D, p)
    # Never predict a larger step than the largest one in the window: an explosive fit (to a
    # noisy or lost track) cannot run away, while oscillations keep their AR shape.
    bound = d.abs().amax(0)
    step = torch.maximum(torch.minimum(recent @ a, bound), -bound)
    return Prediction(apply_increment(history[-1], step), var, a)
