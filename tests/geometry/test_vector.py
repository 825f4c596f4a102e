"""Tests of posenet_hybrid.geometry.vector: finite-gradient norms and component kernels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from posenet_hybrid.geometry import vector

DTYPES = [torch.float32, torch.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_dot_and_cross_components_match_numpy(dtype):
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    ta, tb = torch.tensor(a, dtype=dtype), torch.tensor(b, dtype=dtype)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    d = vector.dot_components(ta.unbind(-1), tb.unbind(-1))
    np.testing.assert_allclose(d.double().numpy(), (a * b).sum(-1), atol=tol)
    c = torch.stack(vector.cross_components(ta.unbind(-1), tb.unbind(-1)), -1)
    np.testing.assert_allclose(c.double().numpy(), np.cross(a, b), atol=tol)


def test_components_broadcast():
    a = (torch.tensor(1.0), torch.tensor(0.0), torch.tensor(0.0))           # one vector
    b = tuple(torch.eye(3)[:, k] for k in range(3))                          # three vectors
    c = torch.stack(vector.cross_components(a, b), -1)
    torch.testing.assert_close(c, torch.tensor([[0.0, 0, 0], [0, 0, 1], [0, -1, 0]]))


@pytest.mark.parametrize("dtype", DTYPES)
def test_safe_norm_value_and_gradient_at_zero(dtype):
    v = torch.tensor([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]], dtype=dtype, requires_grad=True)
    n = vector.safe_norm(v)
    torch.testing.assert_close(n.detach(), torch.tensor([5.0, 0.0], dtype=dtype))
    n.sum().backward()
    assert torch.isfinite(v.grad).all()
    torch.testing.assert_close(v.grad[1], torch.zeros(3, dtype=dtype))
    assert vector.eps_for(v) == (1e-12 if dtype == torch.float64 else 1e-6)
