"""Metrics of the posebits evaluation (issue 15): Procrustes alignment against scipy and a
hand computation, Platt scaling against a direct log-loss minimisation."""

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.spatial import procrustes
from scipy.spatial.transform import Rotation

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.evaluation import (
    platt_fit,
    platt_prob,
    procrustes_align,
    procrustes_errors_mm,
)


def test_procrustes_against_scipy():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(6, 15, 3))
    est = np.stack([1.3 * Rotation.random(random_state=i).apply(t) + rng.normal(size=3)
                    + 0.05 * rng.normal(size=(15, 3)) for i, t in enumerate(true)])
    got = procrustes_align(torch.from_numpy(est), torch.from_numpy(true)).numpy()
    err = procrustes_errors_mm(torch.from_numpy(est), torch.from_numpy(true)).numpy()
    for b in range(6):
        m1, m2, _ = procrustes(true[b], est[b])  # both standardised; m2 aligned onto m1
        c = true[b] - true[b].mean(0)
        want = m2 * np.linalg.norm(c) + true[b].mean(0)
        assert np.allclose(got[b], want, atol=1e-9)
        assert err[b] == pytest.approx(1000 * np.linalg.norm(want - true[b], axis=1).mean(), rel=1e-9)


def test_procrustes_hand_cases():
    true = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]]], dtype=torch.float64)
    R = torch.from_numpy(Rotation.from_euler("zyx", [0.4, -0.3, 1.2]).as_matrix())
    est = 0.5 * true @ R.T + torch.tensor([3.0, -1.0, 2.0], dtype=torch.float64)
    assert float(procrustes_errors_mm(est, true)[0]) < 1e-9  # a similarity transform is undone
    mirror = true * torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)
    assert float(procrustes_errors_mm(mirror, true)[0]) > 100  # a mirror image is not
    with pytest.raises(ShapeError):
        procrustes_align(true, true[:, :3])


def test_platt_fit_minimises_the_log_loss():
    g = torch.Generator().manual_seed(0)
    s = torch.randn(400, 2, generator=g, dtype=torch.float64)
    y = torch.rand(400, 2, generator=g, dtype=torch.float64) < torch.sigmoid(2.0 * s - 0.5)
    ab = platt_fit(s, y, reg=0.0)
    for j in range(2):
        def loss(w, j=j):
            z = w[0] * s[:, j].numpy() + w[1]
            return float(np.mean(np.logaddexp(0, z) - y[:, j].numpy() * z))
        ref = minimize(loss, np.array([1.0, 0.0]), method="Nelder-Mead",
                       options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 5000}).x
        assert np.allclose(ab[j].numpy(), ref, atol=1e-4)
    p = platt_prob(s, ab)
    assert torch.allclose(p[:, 0], torch.sigmoid(ab[0, 0] * s[:, 0] + ab[0, 1]))
    # separable data stays finite thanks to the ridge
    sep = platt_fit(s[:, :1], s[:, :1] > 0)
    assert torch.isfinite(sep).all() and math.isfinite(float(platt_prob(s[:1, :1], sep)))
