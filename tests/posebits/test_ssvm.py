"""Structural SVM over posebytes (thesis §6.3.2, Eqs. 6.1–6.3 and the QP below them).

References: brute-force oracles written here with plain Python loops over every
labeling (``itertools.product``) in numpy float64 for scores, inference,
loss-augmented inference (slack and margin rescaling) and the primal objective;
a hand count of co-occurrences; ``scipy.optimize.minimize`` (SLSQP) for the
working-set QP of the cutting-plane solver.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from posenet_hybrid.errors import ConfigError, FormatError, ShapeError
from posenet_hybrid.posebits import ssvm
from posenet_hybrid.posebits.ssvm import StructuredSVM

F64 = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _random_model(m, d, seed, rescaling="slack", pairwise=True, loss="hamming"):
    g = _gen(seed)
    model = StructuredSVM(m, d, C=1.0, rescaling=rescaling, pairwise=pairwise, loss=loss, dtype=F64)
    # a skewed random label matrix so that the co-occurrence histograms are not flat
    p = torch.rand(m, generator=g, dtype=F64) * 0.8 + 0.1
    model.set_prior(torch.rand(40, m, generator=g, dtype=F64) < p)
    model.unary_weight.copy_(torch.randn(m, d, generator=g, dtype=F64))
    model.pairwise_weight.copy_(torch.randn(model.pairwise_weight.shape, generator=g, dtype=F64))
    f = torch.randn(7, d, generator=g, dtype=F64)
    y = torch.rand(7, m, generator=g, dtype=F64) < 0.5
    return model, f, y


# --------------------------------------------------------------------------- brute force
def _labelings(m):
    """Every labeling as (index Σ y_i 2^i, bool tuple), by plain enumeration."""
    return [(sum(b << i for i, b in enumerate(lab)), lab) for lab in itertools.product((0, 1), repeat=m)]


def _brute_score(model, f, lab):
    """G(r, a) of Eq. (6.3) from its definition, numpy float64."""
    m = model.n_bits
    W = model.unary_weight.numpy()
    a = 2 * np.array(lab, dtype=float) - 1
    s = float(sum(a[i] * (W[i] @ f) for i in range(m)))
    psi = model.prior_table.numpy()
    pair = [psi[p, lab[i], lab[k]] for p, (i, k) in enumerate(itertools.combinations(range(m), 2))]
    beta = model.pairwise_weight.numpy()
    if model.pairwise_mode == "pair":
        s += float(np.dot(beta, pair))
    elif model.pairwise_mode == "global" and pair:
        s += float(beta[0] * sum(pair))
    return s


def _brute_loss(model, y, lab):
    diff = sum(int(u) != int(v) for u, v in zip(y, lab, strict=True))
    return float(diff) if model.loss_name == "hamming" else float(diff > 0)


def _brute_violation(model, f, y, lab):
    """Slack-rescaled Δ(1 + G(a) − G(y)) or margin-rescaled Δ + G(a) − G(y)."""
    margin = _brute_score(model, f, lab) - _brute_score(model, f, tuple(int(v) for v in y))
    loss = _brute_loss(model, y, lab)
    return loss * (1 + margin) if model.rescaling == "slack" else loss + margin


def _brute_primal(model, F, Y):
    w = model.weight_vector().numpy()
    xi = [max(_brute_violation(model, f, y, lab) for _, lab in _labelings(model.n_bits))
          for f, y in zip(F.double().numpy(), Y.numpy(), strict=True)]
    return 0.5 * float(w @ w) + model.C * float(np.mean(xi))


# --------------------------------------------------------------------------- tables and prior
@pytest.mark.parametrize("m", [1, 3, 6])
def test_labeling_tables(m):
    table = ssvm.all_labelings(m)
    for t, lab in _labelings(m):
        assert table[t].tolist() == [bool(b) for b in lab]
    assert torch.equal(ssvm.labels_to_index(table), torch.arange(1 << m))
    assert torch.equal(ssvm.index_to_labels(torch.arange(1 << m), m), table)
    assert ssvm.bit_pairs(m).tolist() == [list(p) for p in itertools.combinations(range(m), 2)]


def test_prior_equals_hand_count():
    rng = np.random.default_rng(3)
    labels = rng.random((23, 5)) < np.array([0.2, 0.5, 0.7, 0.9, 0.4])
    labels[:, 4] = labels[:, 1]                        # a perfectly correlated pair
    model = StructuredSVM(5, 3, prior=torch.from_numpy(labels), dtype=F64)
    freq = model.prior_frequencies.numpy()
    psi = model.prior_table.numpy()
    for p, (i, k) in enumerate(itertools.combinations(range(5), 2)):
        hist = np.zeros((2, 2))
        for row in labels:
            hist[int(row[i]), int(row[k])] += 1
        hist /= len(labels)
        np.testing.assert_allclose(freq[p], hist, atol=1e-12)
        np.testing.assert_allclose(psi[p], (hist - hist.mean()) / hist.std(), atol=1e-12)
    assert bool(model.has_prior)


def test_flat_histogram_gives_zero_potential():
    labels = torch.tensor([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=torch.bool)
    freq = ssvm.cooccurrence_frequencies(labels, F64)
    assert torch.allclose(freq, torch.full((1, 2, 2), 0.25, dtype=F64))
    psi = ssvm.normalise_cooccurrence(freq)
    assert torch.equal(psi, torch.zeros_like(psi))


def test_row_max_matches_torch_max_with_ties():
    g = _gen(0)
    for K in (2, 256, 1024, 16384):
        S = torch.randint(0, 3, (9, K), generator=g).float()      # many ties
        val, idx = ssvm._row_max(S)
        ref = S.max(1)
        assert torch.equal(val, ref.values)
        assert torch.equal(idx, S.argmax(1))                       # first maximum


# --------------------------------------------------------------------------- inference
@pytest.mark.parametrize("m", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("rescaling", ["slack", "margin"])
@pytest.mark.parametrize("pairwise", [True, "global"])
def test_inference_matches_brute_force(m, rescaling, pairwise):
    model, f, y = _random_model(m, 4, seed=10 * m + len(rescaling), rescaling=rescaling,
                                pairwise=pairwise)
    scores = model.decision_scores(f).numpy()
    pred = model.predict(f)
    aug, val = model.loss_augmented_inference(f, y, return_value=True)
    for b in range(len(f)):
        fb = f[b].numpy()
        brute = {t: _brute_score(model, fb, lab) for t, lab in _labelings(m)}
        np.testing.assert_allclose(scores[b], [brute[t] for t in range(1 << m)], rtol=1e-12, atol=1e-12)
        best = max(brute, key=brute.get)
        assert pred[b].tolist() == [bool(v) for v in ssvm.index_to_labels(torch.tensor(best), m)]
        viol = {t: _brute_violation(model, fb, y[b].tolist(), lab) for t, lab in _labelings(m)}
        worst = max(viol, key=viol.get)
        assert ssvm.labels_to_index(aug[b]).item() == worst
        assert val[b].item() == pytest.approx(viol[worst], rel=1e-12, abs=1e-12)
        assert val[b].item() >= 0.0


@pytest.mark.parametrize("m", [2, 5])
def test_zero_one_loss_augmented_inference(m):
    model, f, y = _random_model(m, 3, seed=7, loss="zero_one")
    aug, val = model.loss_augmented_inference(f, y, return_value=True)
    for b in range(len(f)):
        viol = {t: _brute_violation(model, f[b].numpy(), y[b].tolist(), lab) for t, lab in _labelings(m)}
        worst = max(viol, key=viol.get)
        assert ssvm.labels_to_index(aug[b]).item() == worst
        assert val[b].item() == pytest.approx(viol[worst], rel=1e-12, abs=1e-12)


def test_joint_feature_inner_product_is_the_score():
    model, f, y = _random_model(4, 5, seed=2)
    phi = model.joint_feature(f, y)
    assert phi.shape == (7, model.joint_dim)
    w = model.weight_vector()
    for b in range(len(f)):
        lab = tuple(int(v) for v in y[b])
        assert float(phi[b] @ w) == pytest.approx(_brute_score(model, f[b].numpy(), lab), rel=1e-12)
        a = 2 * y[b].double() - 1                                   # unary block vec(a rᵀ)
        assert torch.allclose(phi[b, :20].view(4, 5), a[:, None] * f[b][None, :])


@pytest.mark.parametrize("m", [3, 6])
def test_top_k_sorted_and_first_is_predict(m):
    model, f, _ = _random_model(m, 4, seed=5)
    n = min(5, 1 << m)
    labels, scores = model.top_k(f, n)
    assert labels.shape == (7, n, m) and scores.shape == (7, n)
    assert torch.all(scores[:, 1:] <= scores[:, :-1])
    assert torch.equal(labels[:, 0], model.predict(f))
    for b in range(len(f)):
        brute = sorted((_brute_score(model, f[b].numpy(), lab) for _, lab in _labelings(m)), reverse=True)
        np.testing.assert_allclose(scores[b].numpy(), brute[:n], rtol=1e-12)
        for j in range(n):
            lab = tuple(int(v) for v in labels[b, j])
            assert _brute_score(model, f[b].numpy(), lab) == pytest.approx(scores[b, j].item(), rel=1e-12)


def test_leading_dims_are_batched():
    model, f, y = _random_model(3, 4, seed=4)
    f3 = f[:6].reshape(2, 3, 4)
    assert torch.equal(model.predict(f3), model.predict(f[:6]).reshape(2, 3, 3))
    assert model.decision_scores(f3).shape == (2, 3, 8)
    labels, scores = model.top_k(f3, 2)
    assert labels.shape == (2, 3, 2, 3) and scores.shape == (2, 3, 2)
    aug = model.loss_augmented_inference(f3, y[:6].reshape(2, 3, 3))
    assert torch.equal(aug, model.loss_augmented_inference(f[:6], y[:6]).reshape(2, 3, 3))


# --------------------------------------------------------------------------- training
def _separable(n, d, m, seed, margin=0.5):
    """Features and labels of a random linear teacher, keeping examples with |w_iᵀ r| ≥ margin."""
    g = _gen(seed)
    W = torch.randn(m, d, generator=g, dtype=F64)
    F = torch.randn(20 * n, d, generator=g, dtype=F64)
    Z = F @ W.T
    keep = torch.nonzero(Z.abs().amin(1) >= margin)[:n, 0]
    assert len(keep) == n
    return F[keep], Z[keep] > 0


@pytest.mark.parametrize("rescaling,solver", [("slack", "auto"), ("margin", "auto"),
                                              ("margin", "cutting_plane")])
def test_separable_data_reaches_zero_training_error(rescaling, solver):
    F, Y = _separable(60, 5, 3, seed=1)
    model = StructuredSVM(3, 5, C=100.0, rescaling=rescaling, solver=solver, dtype=F64)
    tol = 1e-3
    model.fit(F, Y, max_iter=3000, tol=tol, generator=_gen(0), progress=False)
    hist = model.history
    assert model.score(F, Y) == (1.0, 1.0)
    assert hist[-1]["train_error"] == 0.0 and hist[-1]["exact_error"] == 0.0
    # duality gap: weak duality, monotone dual, final gap below tol·C, gap shrinks
    primal = np.array([h["primal"] for h in hist])
    dual = np.array([h["dual"] for h in hist])
    gap = np.array([h["gap"] for h in hist])
    np.testing.assert_allclose(gap, primal - dual)
    assert np.all(primal >= dual - 1e-9 * np.abs(primal).max())
    assert np.all(np.diff(dual) >= -1e-9 * np.abs(dual).max())
    assert gap[-1] <= tol * model.C and gap[-1] == gap.min() and gap[-1] < gap[0]
    assert [h["iteration"] for h in hist] == list(range(len(hist)))


@pytest.mark.parametrize("rescaling", ["slack", "margin"])
@pytest.mark.parametrize("pairwise", [True, False])
def test_reported_primal_equals_brute_force(rescaling, pairwise):
    g = _gen(11)
    F = torch.randn(25, 3, generator=g, dtype=F64)
    Y = torch.rand(25, 4, generator=g, dtype=F64) < 0.5        # not separable
    model = StructuredSVM(4, 3, C=2.0, rescaling=rescaling, pairwise=pairwise, dtype=F64)
    model.fit(F, Y, max_iter=40, tol=1e-4, generator=g, progress=False)
    assert len(model.history) >= 2
    brute = _brute_primal(model, F, Y)
    assert model.history[-1]["primal"] == pytest.approx(brute, rel=1e-10)
    assert model.primal_objective(F, Y) == pytest.approx(brute, rel=1e-10)
    assert model.history[-1]["dual"] <= brute + 1e-9
    # history[0] is w = 0: ξ_i = max Δ = m (both rescalings) and dual 0
    assert model.history[0]["primal"] == pytest.approx(model.C * 4) and model.history[0]["dual"] == 0.0


def test_float32_default_training():
    F, Y = _separable(40, 4, 3, seed=2)
    model = StructuredSVM(3, 4, C=50.0)
    model.fit(F.float(), Y, max_iter=500, tol=1e-2, progress=False)
    assert model.unary_weight.dtype == torch.float32
    assert model.score(F.float(), Y).exact_match == 1.0


def _scipy_qp(G, h, C):
    """max hᵀα − ½αᵀGα, α ≥ 0, Σα ≤ C by SLSQP (numpy)."""
    K = len(h)
    res = minimize(lambda a: -(h @ a - 0.5 * a @ G @ a), np.full(K, C / (2 * K)), method="SLSQP",
                   jac=lambda a: -(h - G @ a), bounds=[(0, None)] * K,
                   constraints=[{"type": "ineq", "fun": lambda a: C - a.sum()}],
                   options={"ftol": 1e-14, "maxiter": 1000})
    return -res.fun


def test_simplex_qp_against_scipy():
    g = _gen(9)
    for K, C in [(1, 1.0), (6, 0.5), (15, 10.0)]:
        X = torch.randn(K, 4, generator=g, dtype=F64)               # rank ≤ 4: singular G for K > 4
        G, h = X @ X.T, torch.rand(K, generator=g, dtype=F64)
        alpha = ssvm._simplex_qp(G, h, torch.zeros(K, dtype=F64), C, 1e-10)
        value = float(h @ alpha - 0.5 * alpha @ G @ alpha)
        assert torch.all(alpha >= 0) and float(alpha.sum()) <= C * (1 + 1e-12)
        assert value >= _scipy_qp(G.numpy(), h.numpy(), C) - 1e-9
        grad = h - G @ alpha
        assert C * max(float(grad.max()), 0.0) - float(alpha @ grad) <= 1e-9   # Frank-Wolfe gap


# --------------------------------------------------------------------------- persistence and errors
def test_save_load_round_trip(tmp_path):
    F, Y = _separable(30, 4, 3, seed=3)
    model = StructuredSVM(3, 4, C=10.0, rescaling="margin", pairwise="global")
    model.fit(F.float(), Y, max_iter=20, progress=False)
    path = tmp_path / "ssvm.pt"
    model.save(path)
    raw = torch.load(path, weights_only=True)
    assert raw["config"]["pairwise"] == "global"
    loaded = StructuredSVM.load(path)
    assert loaded.config() == model.config()
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v)
    assert torch.equal(loaded._pair_feat, model._pair_feat)
    assert torch.equal(loaded.decision_scores(F.float()), model.decision_scores(F.float()))
    assert loaded.history == model.history
    fresh = StructuredSVM(3, 4, pairwise="global")
    fresh.load_state_dict(model.state_dict())
    assert torch.equal(fresh.predict(F.float()), model.predict(F.float()))
    (tmp_path / "bad.pt").write_text("not a model")
    with pytest.raises(FormatError):
        StructuredSVM.load(tmp_path / "bad.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(FormatError):
        StructuredSVM.load(tmp_path / "other.pt")


def test_bad_input_raises():
    model, f, y = _random_model(3, 4, seed=0)
    with pytest.raises(ShapeError):
        model.predict(torch.zeros(2, 5, dtype=F64))
    with pytest.raises(ShapeError):
        model.predict(torch.zeros(2, 4, dtype=torch.long))
    with pytest.raises(ShapeError):
        model.predict(torch.tensor([[0.0, float("nan"), 0.0, 0.0]]))
    with pytest.raises(ShapeError):
        model.loss_augmented_inference(f, y[:, :2])
    with pytest.raises(ShapeError):
        model.loss_augmented_inference(f, y[:3])
    with pytest.raises(ShapeError):
        model.joint_feature(f, y.double())                         # labels must be bool / 0-1 ints
    with pytest.raises(ShapeError):
        model.joint_feature(f, torch.full((7, 3), 2))
    with pytest.raises(ShapeError):
        model.top_k(f, 9)
    with pytest.raises(ShapeError):
        model.fit(f, y[:5], progress=False)
    with pytest.raises(ShapeError):
        model.fit(f[None], y[None], progress=False)
    with pytest.raises(ShapeError):
        model.set_prior(torch.zeros(5, 4, dtype=torch.bool))
    with pytest.raises(ShapeError):
        ssvm.cooccurrence_frequencies(torch.zeros(0, 3, dtype=torch.bool))
    for kwargs in (dict(n_bits=15), dict(n_bits=0), dict(C=0.0), dict(loss="l2"), dict(rescaling="x"),
                   dict(pairwise="both"), dict(solver="bcfw", rescaling="slack")):
        with pytest.raises(ConfigError):
            StructuredSVM(**{"n_bits": 3, "feature_dim": 4, **kwargs})
