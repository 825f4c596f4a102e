"""Interacting simulated annealing: weighting, schedule, resampling, diffusion (Eq. 5.37–5.39)."""

import numpy as np
import pytest
import torch
from scipy import optimize, stats

from posenet_hybrid.errors import ConfigError
from posenet_hybrid.tracking.annealing import (
    AnnealingConfig,
    adaptive_beta,
    anneal,
    diffuse,
    diffusion_covariance,
    effective_sample_size,
    normalized_weights,
    resample,
)


def test_weights_are_a_stable_softmax():
    E = torch.tensor([1000.0, 1001.0, 1003.0, float("nan")], dtype=torch.float64)
    w = normalized_weights(E, 2.0)
    ref = np.exp(-2.0 * np.array([0.0, 1.0, 3.0]))
    assert np.allclose(w[:3].numpy(), ref / ref.sum()) and w[3] == 0


def test_adaptive_beta_hits_the_survival_rate():
    gen = torch.Generator().manual_seed(0)
    E = torch.rand(500, generator=gen, dtype=torch.float64) * 10
    beta = adaptive_beta(E, 0.3)
    assert abs(effective_sample_size(normalized_weights(E, beta)) / 500 - 0.3) < 0.01


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_adaptive_beta_equals_the_root_of_the_ess_equation(dtype):
    """β against scipy's root of ESS(β) = survival · N (brentq on log β, float64), with
    non-finite energies (weight 0) among them."""
    for seed in range(5):
        gen = torch.Generator().manual_seed(10 + seed)
        E = (torch.rand(200, generator=gen, dtype=torch.float64) ** 2 * 7).to(dtype)
        E[:7] = float("inf")
        e = E.double().numpy()
        spread = e[np.isfinite(e)] - e[np.isfinite(e)].min()       # non-finite: weight 0
        n = len(e)

        def ess_gap(log_beta, spread=spread, n=n):
            logw = -np.exp(log_beta) * spread
            w = np.exp(logw - logw.max())
            w /= w.sum()
            return 1.0 / np.square(w).sum() - 0.3 * n

        root = np.exp(optimize.brentq(ess_gap, -30.0, 30.0, xtol=1e-12))
        assert abs(float(adaptive_beta(E, 0.3)) / root - 1) < 1e-3


def test_multinomial_resampling_follows_the_weights():
    gen = torch.Generator().manual_seed(1)
    w = torch.tensor([0.5, 0.3, 0.15, 0.05], dtype=torch.float64)
    counts = torch.zeros(4)
    for _ in range(50):
        counts += torch.bincount(resample(w, "multinomial", gen), minlength=4)
    assert stats.chisquare(counts.numpy(), 50 * 4 * w.numpy()).pvalue > 1e-3


def test_interacting_resampling_keeps_the_best_particle():
    gen = torch.Generator().manual_seed(2)
    w = torch.softmax(torch.randn(100, generator=gen, dtype=torch.float64) * 3, 0)
    best = int(w.argmax())
    for _ in range(20):
        assert resample(w, "interacting", gen)[best] == best


def test_diffusion_covariance_and_samples():
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(300, 3, generator=gen, dtype=torch.float64) @ torch.tensor(
        [[1.0, 0.3, 0.0], [0.0, 0.5, 0.2], [0.0, 0.0, 0.1]], dtype=torch.float64)
    cov = diffusion_covariance(x, alpha=0.5, rho=1e-3)
    ref = 0.5 / 299 * (1e-3 * np.eye(3) + 299 * np.cov(x.numpy().T))
    assert np.allclose(cov.numpy(), ref)
    base = torch.zeros(20000, 3, dtype=torch.float64)
    noise = diffuse(base, cov, gen)
    assert np.allclose(np.cov(noise.numpy().T), cov.numpy(), atol=0.02 * float(cov.max()))


def test_anneal_finds_the_global_minimum_of_a_multimodal_function():
    # Two wells: a shallow broad one near the start and the deep narrow global one.
    def f(p):
        p = np.atleast_2d(p)
        return (-1.0 * np.exp(-((p - [1.0, 1.0]) ** 2).sum(-1) / 0.5)
                - 2.0 * np.exp(-((p - [-1.5, 2.0]) ** 2).sum(-1) / 0.1))

    ref = optimize.brute(lambda p: float(f(p)[0]), ((-3, 3), (-3, 3)), Ns=121, finish=None)

    def cost(x):
        return torch.as_tensor(f(x.numpy())), x

    found = 0
    for seed in range(5):
        gen = torch.Generator().manual_seed(seed)
        # a broad initial distribution over both wells, centred nearer the shallow one
        x0 = torch.tensor([0.5, 1.0], dtype=torch.float64) + 1.5 * torch.randn(
            200, 2, generator=gen, dtype=torch.float64)
        res = anneal(cost, x0, AnnealingConfig(n_layers=15, alpha=0.6), gen)
        found += int(np.linalg.norm(res.estimate.numpy() - ref) < 0.1)
        assert abs(res.weights.sum().item() - 1) < 1e-12
        assert len(res.history) == 15
        betas = [h["beta"] for h in res.history]
        assert all(b1 >= b0 for b0, b1 in zip(betas, betas[1:], strict=False))
    assert found >= 4  # stochastic search: the deep narrow well is found in most runs


def test_config_validation():
    with pytest.raises(ConfigError):
        AnnealingConfig(schedule="linear")
    with pytest.raises(ConfigError):
        AnnealingConfig(n_particles=1)


def test_equal_energies_give_uniform_weights_and_anneal_runs():
    from posenet_hybrid.tracking.annealing import AnnealingConfig, anneal

    E = torch.ones(20, dtype=torch.float64)
    beta = adaptive_beta(E, 0.5)
    w = normalized_weights(E, beta)
    assert torch.isfinite(w).all() and torch.allclose(w, torch.full_like(w, 1 / 20))
    x = torch.randn(20, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    res = anneal(lambda p: (torch.ones(len(p), dtype=p.dtype), p), x,
                 AnnealingConfig(n_particles=20, n_layers=3), torch.Generator().manual_seed(1))
    assert torch.isfinite(res.estimate).all()
