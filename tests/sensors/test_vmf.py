"""von Mises-Fisher distribution (thesis §5.4.3, Eq. 5.33–5.35) against scipy.

References: ``scipy.stats.vonmises_fisher`` (log-density, entropy, samples),
``scipy.special.ive`` (Bessel functions), ``scipy.integrate.quad`` (mean
rotation angle), ``scipy.spatial.transform.Rotation`` (quaternion angles and
composition), two-sample Kolmogorov-Smirnov tests for distributions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import special, stats
from scipy.integrate import quad
from scipy.spatial.transform import Rotation
from scipy.stats import vonmises_fisher  # needs scipy >= 1.11 (the project pins >= 1.12)

from posenet_hybrid import _ext
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.sensors import vmf
from posenet_hybrid.sensors.vmf import VonMisesFisher

KAPPAS = [0.5, 10.0, 1000.0, 1e5]


def _unit(rng, p, n=None):
    v = rng.normal(size=(p,) if n is None else (n, p))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _angle_to(x, mu):
    """Geodesic angle of the rows of ``x`` to ``mu`` (numpy, accurate near 0)."""
    c = x @ mu
    s = np.linalg.norm(x - c[:, None] * mu, axis=1)
    return np.arctan2(s, c)


def _gen(seed):
    return torch.Generator().manual_seed(seed)


@pytest.fixture(params=["compiled", "eager"])
def sampler(request, compiled_op):
    """Run a sampling test on the compiled sampler (posenet_hybrid/_ext/vmf.cpp, used for
    one κ and one μ with p ≤ 4) and on the eager torch reference (``_ext.disabled()``)."""
    if request.param == "eager":
        with _ext.disabled():
            yield "eager"
        return
    compiled_op("vmf")
    yield "compiled"


# ----------------------------------------------------------------------------- densities
@pytest.mark.parametrize("p", [3, 4])
@pytest.mark.parametrize("kappa", KAPPAS)
def test_log_prob_matches_scipy(p, kappa):
    rng = np.random.default_rng(int(kappa) + p)
    mu = _unit(rng, p)
    ref = vonmises_fisher(mu, kappa)
    # points spread over the sphere and points where the density lives
    x = np.concatenate([_unit(rng, p, 200), ref.rvs(200, random_state=rng)])
    ours = VonMisesFisher(torch.from_numpy(mu), kappa).log_prob(torch.from_numpy(x))
    assert ours.dtype == torch.float64
    np.testing.assert_allclose(ours.numpy(), ref.logpdf(x), rtol=1e-10, atol=1e-9)


@pytest.mark.parametrize("p", [2, 5, 7, 10])
@pytest.mark.parametrize("kappa", [1e-3, 0.5, 30.0, 49.9, 50.1, 1000.0, 1e5])
def test_log_prob_other_dimensions_matches_scipy(p, kappa):
    rng = np.random.default_rng(p)
    mu = _unit(rng, p)
    ref = vonmises_fisher(mu, kappa)
    x = np.concatenate([_unit(rng, p, 50), ref.rvs(50, random_state=rng)])
    ours = VonMisesFisher(torch.from_numpy(mu), kappa).log_prob(torch.from_numpy(x))
    np.testing.assert_allclose(ours.numpy(), ref.logpdf(x), rtol=1e-10, atol=1e-9)


def test_log_prob_float32_matches_scipy_on_the_same_points():
    rng = np.random.default_rng(7)
    mu32 = torch.from_numpy(_unit(rng, 4)).float()
    mu64 = mu32.double() / mu32.double().norm()
    for kappa in KAPPAS:
        ref = vonmises_fisher(mu64.numpy(), kappa)
        x32 = torch.from_numpy(ref.rvs(100, random_state=rng)).float()
        ours = VonMisesFisher(mu32, kappa).log_prob(x32)
        assert ours.dtype == torch.float32
        # scipy at exactly the float32 points (unit to ~1e-7) and the renormalised μ
        np.testing.assert_allclose(ours.double().numpy(), ref.logpdf(x32.double().numpy()),
                                   rtol=1e-6, atol=1e-6)


def test_log_ive_matches_scipy():
    x = np.concatenate([np.logspace(-3, 5, 200), [49.999, 50.0, 50.001]])
    for nu in [0.0, 0.5, 1.0, 1.5, 2.5, 4.0, 9.5, 30.0, 49.5, 80.0]:
        ref = special.ive(nu, x)
        ok = ref > 1e-250  # scipy underflows for large ν and tiny x
        ours = vmf.log_ive(nu, torch.from_numpy(x)).numpy()
        assert np.all(np.isfinite(ours))
        np.testing.assert_allclose(ours[ok], np.log(ref[ok]), rtol=1e-12, atol=1e-11)


@pytest.mark.parametrize("p", [2, 3, 4, 5, 10])
def test_mean_resultant_length_and_normaliser_gradient(p):
    kappa = torch.logspace(-3, 5, 33, dtype=torch.float64)
    k = kappa.numpy()
    a_ref = special.ive(p / 2, k) / special.ive(p / 2 - 1, k)
    np.testing.assert_allclose(vmf.mean_resultant_length(p, kappa).numpy(), a_ref, rtol=1e-10)
    # d/dκ log C_p(κ) = −A_p(κ): autograd through the torch-native Bessel functions
    kg = kappa.clone().requires_grad_()
    vmf.log_normalizer(p, kg).sum().backward()
    np.testing.assert_allclose(kg.grad.numpy(), -a_ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("p", [3, 4])
def test_entropy_and_mean_match_scipy(p):
    rng = np.random.default_rng(p)
    mu = _unit(rng, p)
    for kappa in [1e-3, *KAPPAS]:
        d = VonMisesFisher(torch.from_numpy(mu), kappa)
        ref = vonmises_fisher(mu, kappa)
        np.testing.assert_allclose(d.entropy().item(), ref.entropy(), rtol=1e-9, atol=1e-10)
        a = special.ive(p / 2, kappa) / special.ive(p / 2 - 1, kappa)
        np.testing.assert_allclose(d.mean.numpy(), a * mu, rtol=1e-10, atol=1e-15)


def test_log_prob_gradients_match_finite_differences():
    rng = np.random.default_rng(3)
    for p in (3, 4, 5):
        mu = torch.from_numpy(_unit(rng, p))
        x = torch.from_numpy(_unit(rng, p, 4)).requires_grad_()
        for kappa in (0.5, 80.0):
            k = torch.tensor(kappa, dtype=torch.float64, requires_grad=True)
            assert torch.autograd.gradcheck(
                lambda x, k, mu=mu: VonMisesFisher(mu, k).log_prob(x), (x, k))


# ----------------------------------------------------------------------------- sampling
@pytest.mark.parametrize("p", [3, 4])
@pytest.mark.parametrize("kappa", [1e-3, 0.5, 10.0, 1000.0, 10000.0, 1e5])
@pytest.mark.usefixtures("sampler")
def test_sample_angle_distribution_matches_scipy(p, kappa):
    rng = np.random.default_rng(11 + p)
    mu = _unit(rng, p)
    ours = VonMisesFisher(torch.from_numpy(mu), kappa).sample(20000, generator=_gen(5)).numpy()
    theirs = vonmises_fisher(mu, kappa).rvs(20000, random_state=rng)
    assert stats.ks_2samp(_angle_to(ours, mu), _angle_to(theirs, mu)).pvalue > 1e-3
    # mean resultant length: ours vs A_p(κ) and vs scipy's samples (5 standard errors)
    a = special.ive(p / 2, kappa) / special.ive(p / 2 - 1, kappa)
    c_ours = 1 - 0.5 * np.sum((ours - mu) ** 2, axis=1)      # μᵀx, accurate near 1
    c_theirs = 1 - 0.5 * np.sum((theirs - mu) ** 2, axis=1)
    se = c_ours.std() / math.sqrt(len(c_ours))
    assert abs(c_ours.mean() - a) < 5 * se
    assert abs(c_ours.mean() - c_theirs.mean()) < 5 * math.sqrt(2) * se


@pytest.mark.parametrize("p", [2, 5, 10])
@pytest.mark.usefixtures("sampler")
def test_sample_other_dimensions_match_scipy(p):
    rng = np.random.default_rng(p)
    mu = _unit(rng, p)
    for kappa in (0.5, 50.0, 1e4):
        ours = VonMisesFisher(torch.from_numpy(mu), kappa).sample(10000, generator=_gen(p))
        theirs = vonmises_fisher(mu, kappa).rvs(10000, random_state=rng)
        ours = ours.numpy()
        assert stats.ks_2samp(_angle_to(ours, mu), _angle_to(theirs, mu)).pvalue > 1e-3
        if p == 2:  # the side of μ is a fair coin
            side = np.sign(ours @ np.array([-mu[1], mu[0]]))
            assert abs(side.mean()) < 5 / math.sqrt(len(side))


@pytest.mark.parametrize("p", [3, 4])
def test_per_sample_kappa_path_matches_scipy(p):
    """One κ per sample (a batch of 20,000 distributions) takes the per-sample rejection path."""
    rng = np.random.default_rng(20 + p)
    mu = _unit(rng, p)
    kappa = torch.full((20000,), 1000.0, dtype=torch.float64)
    ours = VonMisesFisher(torch.from_numpy(mu), kappa).sample(generator=_gen(4)).numpy()
    assert ours.shape == (20000, p)
    theirs = vonmises_fisher(mu, 1000.0).rvs(20000, random_state=rng)
    assert stats.ks_2samp(_angle_to(ours, mu), _angle_to(theirs, mu)).pvalue > 1e-3
    # and a batch of different κ keeps each sample with its own κ
    kappa = torch.tensor([1.0, 1e4]).repeat(10000)
    x = VonMisesFisher(torch.from_numpy(mu).float(), kappa).sample(generator=_gen(5)).double()
    angle = _angle_to(x.numpy(), mu)
    for k, a in ((1.0, angle[0::2]), (1e4, angle[1::2])):
        ref = _angle_to(vonmises_fisher(mu, k).rvs(10000, random_state=rng), mu)
        assert stats.ks_2samp(a, ref).pvalue > 1e-3


def _exact_cdf_of_one_minus_w(p, kappa, s):
    """CDF of ``s = 1 − μᵀx`` under vMF_p(κ) at ``s`` (numpy): the density of ``w = μᵀx`` is
    ∝ exp(κw)(1 − w²)^((p−3)/2) (Mardia & Jupp 9.3.9); in s, ∝ exp(−κs)(s(2 − s))^((p−3)/2),
    integrated numerically on [0, min(2, 60/κ)] (the mass beyond is < e^−60)."""
    top = min(2.0, 60.0 / kappa)
    grid = np.linspace(0.0, top, 200001)
    dens = np.exp(-kappa * grid) * (grid * (2 - grid)) ** ((p - 3) / 2)
    from scipy.integrate import cumulative_trapezoid
    cdf = cumulative_trapezoid(dens, grid, initial=0.0)
    return np.interp(s, grid, cdf / cdf[-1])


@pytest.mark.usefixtures("sampler")
@pytest.mark.parametrize("p,kappa", [(3, 1000.0), (4, 1000.0), (4, 10.0), (4, 1e5)])
def test_cosine_matches_the_exact_marginal(p, kappa):
    """One-sample KS of 1 − μᵀx against the exact vMF marginal, not against another sampler."""
    mu = np.zeros(p)
    mu[1] = 1.0
    x = VonMisesFisher(torch.from_numpy(mu), kappa).sample(20000, generator=_gen(30)).numpy()
    s = 0.5 * np.sum((x - mu) ** 2, axis=1)                  # 1 − μᵀx, accurate near 0
    assert stats.kstest(s, lambda v: _exact_cdf_of_one_minus_w(p, kappa, v)).pvalue > 1e-3


def test_compiled_and_eager_samplers_agree():
    """Both paths draw the same distribution: KS between them and the mean resultant length
    within 5 standard errors of each other (the spread measured from the samples)."""
    if _ext.load("vmf") is None:
        pytest.skip("no C++ compiler for the compiled sampler (the eager one is tested)")
    mu = torch.tensor([0.5, -0.5, 0.5, 0.5], dtype=torch.float64)
    fast = VonMisesFisher(mu, 1000.0).sample(40000, generator=_gen(31)).numpy()
    with _ext.disabled():
        ref = VonMisesFisher(mu, 1000.0).sample(40000, generator=_gen(31)).numpy()
    m = mu.numpy()
    assert stats.ks_2samp(_angle_to(fast, m), _angle_to(ref, m)).pvalue > 1e-3
    cf, cr = 1 - 0.5 * np.sum((fast - m) ** 2, 1), 1 - 0.5 * np.sum((ref - m) ** 2, 1)
    se = math.hypot(cf.std(), cr.std()) / math.sqrt(len(cf))
    assert abs(cf.mean() - cr.mean()) < 5 * se
    # the tangent directions of both: the same uniform law on the sphere ⊥ μ
    for k in range(4):
        assert stats.ks_2samp(fast[:, k], ref[:, k]).pvalue > 1e-3


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("n", [1, 7, 256, 1001])
def test_compiled_samples_about_mu_are_the_householder_image_of_those_about_e1(dtype, n):
    """The compiled sampler draws about e1 and maps by H (H e1 = μ): with the same seed, the samples
    about μ equal H times the samples about e1, H formed here in NumPy (float64), block tails
    (n not a multiple of 4 or of the 256-sample block) included."""
    if _ext.load("vmf") is None:
        pytest.skip("no C++ compiler for the compiled sampler (the eager one is tested)")
    mu = torch.tensor([0.1, -0.7, 0.7, 0.1], dtype=torch.float64)
    mu = mu / mu.norm()
    about_mu = VonMisesFisher(mu.to(dtype), 1000.0).sample(n, generator=_gen(5)).double().numpy()
    e1 = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=dtype)
    about_e1 = VonMisesFisher(e1, 1000.0).sample(n, generator=_gen(5)).double().numpy()
    v = np.array([1.0, 0, 0, 0]) - mu.numpy()
    H = np.eye(4) - np.outer(v, v) / (0.5 * v @ v)
    np.testing.assert_allclose(about_mu, about_e1 @ H.T, rtol=0,
                               atol=1e-14 if dtype == torch.float64 else 2e-7)


def test_compiled_sampler_keeps_subnormals():
    """The sampler is built with -ffast-math at compile time only: loading it must not switch on
    flush-to-zero / denormals-are-zero for the process (crtfastmath)."""
    if _ext.load("vmf") is None:
        pytest.skip("no C++ compiler for the compiled sampler (the eager one is tested)")
    VonMisesFisher(torch.tensor([1.0, 0.0, 0.0, 0.0]), 10.0).sample(10, generator=_gen(0))
    assert (torch.tensor([1e-310], dtype=torch.float64) * 1.0).item() > 0
    assert float(np.float64(1e-310) * np.float64(1.0)) > 0


@pytest.mark.usefixtures("sampler")
def test_ks_check_has_power():
    """The KS comparison above does tell κ = 1000 from κ = 1150."""
    mu = np.array([1.0, 0.0, 0.0, 0.0])
    ours = VonMisesFisher(torch.from_numpy(mu), 1000.0).sample(20000, generator=_gen(1)).numpy()
    theirs = vonmises_fisher(mu, 1150.0).rvs(20000, random_state=np.random.default_rng(1))
    assert stats.ks_2samp(_angle_to(ours, mu), _angle_to(theirs, mu)).pvalue < 1e-6


@pytest.mark.usefixtures("sampler")
def test_tangent_directions_are_uniform():
    """The direction of x − (μᵀx)μ is uniform on the sphere orthogonal to μ."""
    mu = np.array([0.0, 0.0, 1.0])
    x = VonMisesFisher(torch.from_numpy(mu), 1000.0).sample(20000, generator=_gen(2)).numpy()
    azimuth = np.arctan2(x[:, 1], x[:, 0])
    assert stats.kstest(azimuth, stats.uniform(-np.pi, 2 * np.pi).cdf).pvalue > 1e-3


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("p", [2, 3, 4, 6])
@pytest.mark.usefixtures("sampler")
def test_samples_are_unit_and_keep_dtype(dtype, p):
    mu = torch.from_numpy(_unit(np.random.default_rng(p), p)).to(dtype)
    for kappa in (1e-3, 1.0, 1e5):
        x = VonMisesFisher(mu, kappa).sample((50, 40), generator=_gen(0))
        assert x.shape == (50, 40, p) and x.dtype == dtype
        tol = 1e-12 if dtype == torch.float64 else 1e-6
        assert torch.all((x.double().norm(dim=-1) - 1).abs() < tol)


@pytest.mark.usefixtures("sampler")
def test_float32_samples_match_scipy_at_high_kappa():
    mu = np.array([0.5, 0.5, 0.5, 0.5])
    ours = VonMisesFisher(torch.tensor(mu, dtype=torch.float32), 1e5).sample(
        20000, generator=_gen(3)).double().numpy()
    theirs = vonmises_fisher(mu, 1e5).rvs(20000, random_state=np.random.default_rng(3))
    assert stats.ks_2samp(_angle_to(ours, mu), _angle_to(theirs, mu)).pvalue > 1e-3


def test_batched_mu_and_kappa():
    rng = np.random.default_rng(4)
    p = 4
    mu = _unit(rng, p, 6).reshape(2, 3, p)
    kappa = np.array([[1.0, 10.0, 100.0], [1000.0, 1e4, 1e5]])
    d = VonMisesFisher(torch.from_numpy(mu), torch.from_numpy(kappa))
    assert d.batch_shape == (2, 3)
    x = d.sample((4000,), generator=_gen(9))
    assert x.shape == (4000, 2, 3, p)
    for i in range(2):
        for j in range(3):
            ref = vonmises_fisher(mu[i, j], kappa[i, j])
            theirs = ref.rvs(4000, random_state=rng)
            xs = x[:, i, j].numpy()
            assert stats.ks_2samp(_angle_to(xs, mu[i, j]),
                                  _angle_to(theirs, mu[i, j])).pvalue > 1e-3
    # log_prob broadcasts the batch
    lp = d.log_prob(x[:5])
    assert lp.shape == (5, 2, 3)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(
                lp[:, i, j].numpy(),
                vonmises_fisher(mu[i, j], kappa[i, j]).logpdf(x[:5, i, j].numpy()),
                rtol=1e-10, atol=1e-9)
    # κ broadcast over the batch and a scalar κ with batched μ
    assert VonMisesFisher(torch.from_numpy(mu), torch.tensor([1.0, 2.0, 3.0])).sample(
        2, generator=_gen(0)).shape == (2, 2, 3, p)
    assert VonMisesFisher(torch.from_numpy(mu), 5.0).sample(generator=_gen(0)).shape == (2, 3, p)
    assert VonMisesFisher(torch.from_numpy(mu), 5.0).sample(0).shape == (0, 2, 3, p)


@pytest.mark.usefixtures("sampler")
def test_mu_at_the_poles():
    """H = I for μ = e1 and a proper reflection for μ = −e1."""
    for sign in (1.0, -1.0):
        mu = np.array([sign, 0.0, 0.0, 0.0])
        ours = VonMisesFisher(torch.from_numpy(mu), 10.0).sample(20000, generator=_gen(8)).numpy()
        theirs = vonmises_fisher(mu, 10.0).rvs(20000, random_state=np.random.default_rng(8))
        assert stats.ks_2samp(_angle_to(ours, mu), _angle_to(theirs, mu)).pvalue > 1e-3


@pytest.mark.usefixtures("sampler")
def test_seeded_generator_is_deterministic():
    d = VonMisesFisher(torch.tensor([0.0, 1.0, 0.0]), 50.0)
    a = d.sample(1000, generator=_gen(42))
    b = d.sample(1000, generator=_gen(42))
    assert torch.equal(a, b)
    g = _gen(42)
    first, second = d.sample(1000, generator=g), d.sample(1000, generator=g)
    assert torch.equal(first, a) and not torch.equal(first, second)
    assert not torch.equal(a, d.sample(1000, generator=_gen(43)))


def test_nearly_unit_mu_is_renormalised():
    mu = torch.tensor([1.0 + 5e-5, 0.0, 0.0], dtype=torch.float64)
    d = VonMisesFisher(mu, 3.0)
    assert abs(d.mu.norm().item() - 1) < 1e-15


@pytest.mark.parametrize("mu,kappa", [
    (torch.zeros(4), 1.0),                               # zero μ
    (torch.tensor([2.0, 0.0, 0.0]), 1.0),                # not a unit vector
    (torch.tensor([float("nan"), 0.0, 0.0]), 1.0),
    (torch.tensor([1.0]), 1.0),                          # p = 1
    (torch.tensor(1.0), 1.0),                            # no p axis
    (torch.tensor([1, 0, 0]), 1.0),                      # integer μ
    (torch.tensor([1.0, 0.0, 0.0]), 0.0),                # κ = 0
    (torch.tensor([1.0, 0.0, 0.0]), -2.0),
    (torch.tensor([1.0, 0.0, 0.0]), float("nan")),
    (torch.tensor([1.0, 0.0, 0.0]), float("inf")),
    (torch.tensor([1.0, 0.0, 0.0]), "big"),
    (torch.tensor([[1.0, 0.0, 0.0]] * 2), torch.ones(3)),  # κ does not broadcast
])
def test_bad_parameters_raise(mu, kappa):
    with pytest.raises(ShapeError):
        VonMisesFisher(mu, kappa)


def test_bad_arguments_raise():
    d = VonMisesFisher(torch.tensor([[1.0, 0.0, 0.0]] * 2), 1.0)
    with pytest.raises(ShapeError):
        d.log_prob(torch.tensor([1.0, 0.0, 0.0, 0.0]))       # wrong p
    with pytest.raises(ShapeError):
        d.log_prob(torch.tensor([2.0, 0.0, 0.0]))            # off the sphere
    with pytest.raises(ShapeError):
        d.log_prob(torch.tensor([[1.0, 0.0, 0.0]] * 3))      # batch does not broadcast
    with pytest.raises(ShapeError):
        d.sample((-1,))
    with pytest.raises(ShapeError):
        vmf.log_normalizer(1, 2.0)
    with pytest.raises(ShapeError):
        vmf.mean_resultant_length(3, torch.tensor([1.0, 0.0]))
    with pytest.raises(ShapeError):
        vmf.sample_rotation_noise(-3, 10.0)
    with pytest.raises(ShapeError):
        vmf.sample_rotation_noise(3, 0.0)


# ----------------------------------------------------------------------------- quaternion noise
def _mean_rotation_angle(kappa):
    """E[θ] for q ~ vMF(identity, κ) on S³: the angle φ = acos(w) to μ has density
    ∝ exp(κ cos φ) sin²φ and the rotation angle is θ = 2·min(φ, π − φ)."""
    f = lambda phi: np.exp(kappa * (np.cos(phi) - 1)) * np.sin(phi) ** 2
    brk = [min(1.0, 20 / math.sqrt(kappa))]
    z = quad(f, 0, np.pi, points=brk, limit=200)[0]
    m = quad(lambda phi: 2 * min(phi, np.pi - phi) * f(phi), 0, np.pi, points=brk, limit=200)[0]
    return m / z


@pytest.mark.parametrize("kappa,spec_deg", [(10000.0, 1.8), (1000.0, 5.8)])
@pytest.mark.usefixtures("sampler")
def test_rotation_noise_mean_angle_matches_benchmark_spec(kappa, spec_deg):
    """BENCHMARK.md: κ = 10,000 → mean IMU orientation error ≈ 1.8°, κ = 1,000 → ≈ 5.8°."""
    analytic = math.degrees(_mean_rotation_angle(kappa))
    assert abs(analytic - spec_deg) <= 0.2                 # the spec's numbers are right
    q = vmf.sample_rotation_noise(20000, kappa, generator=_gen(6))
    assert q.shape == (20000, 4) and q.dtype == torch.float32
    assert torch.all(q[:, 0] >= 0)
    assert torch.all((q.double().norm(dim=-1) - 1).abs() < 1e-6)
    theta = np.degrees(vmf.angle_of_quaternion_noise(q.double()).numpy())
    assert abs(theta.mean() - spec_deg) <= 0.2
    assert abs(theta.mean() - analytic) < 5 * theta.std() / math.sqrt(len(theta))
    # the rotation axis is uniform on S² (Archimedes: its z-coordinate is uniform)
    axis = q[:, 1:].double() / q[:, 1:].double().norm(dim=-1, keepdim=True)
    assert stats.kstest(axis[:, 2].numpy(), stats.uniform(-1, 2).cdf).pvalue > 1e-3


def test_angle_of_quaternion_noise_matches_scipy():
    rng = np.random.default_rng(12)
    q = _unit(rng, 4, 500)
    q[:10] = [1.0, 0.0, 0.0, 0.0]
    theta = vmf.angle_of_quaternion_noise(torch.from_numpy(q)).numpy()
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).magnitude()   # scipy is (x, y, z, w)
    np.testing.assert_allclose(theta, ref, atol=1e-12)
    np.testing.assert_allclose(np.cos(theta / 2), np.abs(q[:, 0]), atol=1e-12)  # Eq. 5.35
    qt = torch.from_numpy(q[:20]).requires_grad_()
    vmf.angle_of_quaternion_noise(qt).sum().backward()
    assert torch.all(torch.isfinite(qt.grad))


@pytest.mark.usefixtures("sampler")
def test_perturb_quaternions_composes_on_the_right():
    """Eq. (5.34): q̃ = q ∘ q_w, so R(q̃) = R(q) R(q_w), with the noise of sample_rotation_noise."""
    rng = np.random.default_rng(13)
    q = torch.from_numpy(_unit(rng, 4, 24)).reshape(2, 12, 4)
    noisy = vmf.perturb_quaternions(q, 1000.0, generator=_gen(21))
    noise = vmf.sample_rotation_noise(24, 1000.0, generator=_gen(21), dtype=torch.float64)
    assert noisy.shape == q.shape and noisy.dtype == q.dtype and torch.all(noisy[..., 0] >= 0)
    xyzw = lambda t: t.reshape(-1, 4).numpy()[:, [1, 2, 3, 0]]
    expected = Rotation.from_quat(xyzw(q)) * Rotation.from_quat(xyzw(noise))
    got = Rotation.from_quat(xyzw(noisy))
    assert np.all((expected.inv() * got).magnitude() < 1e-9)


@pytest.mark.usefixtures("sampler")
def test_perturbation_angle_distribution():
    rng = np.random.default_rng(14)
    q = torch.from_numpy(_unit(rng, 4, 20000))
    noisy = vmf.perturb_quaternions(q, 1000.0, generator=_gen(22))
    xyzw = lambda t: t.numpy()[:, [1, 2, 3, 0]]
    angle = (Rotation.from_quat(xyzw(q)).inv() * Rotation.from_quat(xyzw(noisy))).magnitude()
    ref = _mean_rotation_angle(1000.0)
    assert abs(angle.mean() - ref) < 5 * angle.std() / math.sqrt(len(angle))
