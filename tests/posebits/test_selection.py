"""Greedy posebit selection by information gain (§6.3.4, Eq. 6.7–6.11)."""

import math

import numpy as np
import pytest
import torch

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.selection import (
    cluster_variance,
    confusion_from_reliability,
    select_posebits,
)


def two_cluster_set(N=400, seed=0):
    """Poses (N, 3 joints, 3) in two tight clusters 1 m apart; bit 0 = cluster, bit 1 = coin."""
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(N, generator=g) < 0.5
    X = 0.02 * torch.randn(N, 3, 3, generator=g, dtype=torch.float64) + c[:, None, None].double()
    noise = torch.rand(N, generator=g) < 0.5
    return X, torch.stack([c, noise], 1)


def test_cluster_variance_against_numpy():
    g = torch.Generator().manual_seed(1)
    X = torch.randn(50, 6, generator=g, dtype=torch.float64)
    ids = torch.randint(0, 5, (50,), generator=g) * 7  # arbitrary, non-contiguous class codes
    Xn, idn = X.numpy(), ids.numpy()
    want = sum(((Xn[idn == c] - Xn[idn == c].mean(0)) ** 2).sum() for c in np.unique(idn)) / 50
    assert float(cluster_variance(X, ids)) == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("swap", [False, True])
def test_informative_bit_is_picked_before_noise(swap):
    X, bits = two_cluster_set()
    if swap:
        bits = bits.flip(1)
    res = select_posebits(bits, X, torch.tensor([0.85, 0.85]), n_select=2, names=["a", "b"])
    informative = 1 if swap else 0
    assert res.order[0] == informative
    # the cluster split removes nearly all the variance, the coin nothing more
    assert res.clustering_gain[0] > 0.95
    assert abs(float(res.clustering_gain[1])) < 0.01
    assert res.variance[0] > res.variance[1] >= res.variance[2] - 1e-12
    assert torch.allclose(res.gain, res.clustering_gain + 1.0 * res.reliability_gain)
    assert res.names == [["a", "b"][i] for i in res.order]


def test_reliable_bit_preferred_when_both_split_equally():
    """Four clusters on a square: bits along x and y split the poses equally well; the one that
    can be inferred reliably wins (reliability term, Eq. 6.10-6.11)."""
    g = torch.Generator().manual_seed(2)
    N = 800
    bx, by = torch.rand(N, generator=g) < 0.5, torch.rand(N, generator=g) < 0.5
    X = 0.05 * torch.randn(N, 2, generator=g, dtype=torch.float64)
    X[:, 0] += bx.double()
    X[:, 1] += by.double()
    bits = torch.stack([bx, by], 1)
    res = select_posebits(bits, X, torch.tensor([0.6, 0.99]), n_select=2, mu=1.0)
    assert res.order == [1, 0]
    res = select_posebits(bits, X, torch.tensor([0.99, 0.6]), n_select=2, mu=1.0)
    assert res.order == [0, 1]
    assert res.reliability_gain[0] < 0  # any classification error costs
    assert res.kl[0] == 0


def test_kl_term_by_hand():
    """A classifier that is always wrong: D_1 = mean log p(x|a) / p(x|not a), computed by hand
    with isotropic Gaussians at the class means and the root variance per coordinate."""
    X, bits = two_cluster_set(N=200, seed=3)
    b = bits[:, 0].numpy()
    conf = torch.tensor([[[0.0, 1.0], [1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]])
    res = select_posebits(bits[:, :1].repeat(1, 2), X, conf, n_select=1, mu=0.0)
    assert res.order == [0]  # with µ = 0 both columns split equally; the first wins the tie...
    res = select_posebits(bits[:, :1].repeat(1, 2), X, conf, n_select=1, mu=1.0)
    assert res.order == [1]  # ...and with µ > 0 the always-wrong copy (column 0) loses
    res0 = select_posebits(bits[:, :1], X, conf[:1], n_select=1, mu=1.0)
    Xn = X.reshape(200, -1).numpy()
    F = Xn.shape[1]
    var = ((Xn - Xn.mean(0)) ** 2).sum() / 200 / F
    mu = {c: Xn[b == c].mean(0) for c in (0, 1)}

    def logp(x, c):
        return -0.5 * ((x - mu[c]) ** 2).sum() / var - 0.5 * F * math.log(2 * math.pi * var)

    D = np.mean([logp(Xn[i], int(b[i])) - logp(Xn[i], 1 - int(b[i])) for i in range(200)]) / F
    assert D > 0
    assert float(res0.kl[1]) == pytest.approx(D, rel=1e-9)
    assert float(res0.reliability_gain[0]) == pytest.approx(-D, rel=1e-9)


def test_confusion_and_errors():
    conf = confusion_from_reliability(torch.tensor([0.8, 1.0]), 2)
    assert torch.allclose(conf[0], torch.tensor([[0.8, 0.2], [0.2, 0.8]], dtype=torch.float64))
    counts = torch.tensor([[[8.0, 2.0], [1.0, 3.0]]])
    assert torch.allclose(confusion_from_reliability(counts, 1)[0, 1],
                          torch.tensor([0.25, 0.75], dtype=torch.float64))
    X, bits = two_cluster_set(N=20)
    with pytest.raises(ShapeError):
        select_posebits(bits, X, torch.tensor([0.8]), n_select=1)
    with pytest.raises(ShapeError):
        select_posebits(bits, X, torch.tensor([0.8, 1.2]), n_select=1)
    with pytest.raises(ShapeError):
        select_posebits(bits, X, torch.tensor([0.8, 0.8]), n_select=3)
    with pytest.raises(ShapeError):
        select_posebits(bits, X[:10], torch.tensor([0.8, 0.8]), n_select=1)


@pytest.mark.slow
def test_thesis_pool_ranking_on_real_mocap():
    """On the real mocap (CMU + DeepMimic, 5 fps) with accuracies 0.8, the first five selected
    posebits contain the thesis' top four of Fig. 6.11 (wrists above hips, ankles in front of
    the torso), and the top ten share at least half with the thesis' top ten."""
    import os
    from pathlib import Path

    from posenet_hybrid.posebits.database import MoCapDatabase
    from posenet_hybrid.posebits.definitions import THESIS_POOL

    d = os.environ.get("POSENET_MOCAP_DIR")
    if not d or not Path(d).is_dir():
        pytest.skip("POSENET_MOCAP_DIR is not set to the shared mocap directory")
    db = MoCapDatabase.from_mocap_dir(d, fps=5, progress=False)
    names = [p.name for p in THESIS_POOL]
    res = select_posebits(db.posebits(THESIS_POOL), db.joints, torch.full((30,), 0.8),
                          n_select=10, names=names)
    assert set(names[:4]) <= set(res.names[:5])
    assert len(set(res.names) & set(names[:10])) >= 5
    assert (res.variance[1:] <= res.variance[:-1] + 1e-12).all()


def test_select_by_error_matches_brute_force_on_an_additive_criterion():
    """For an additive error the greedy choice is the exact best subset of every size."""
    import itertools

    from posenet_hybrid.posebits.selection import select_by_error

    g = torch.Generator().manual_seed(0)
    gain = torch.rand(7, generator=g, dtype=torch.float64)
    err = lambda s: 10.0 - float(gain[list(s)].sum())
    res = select_by_error(err, 7, 4)
    short = select_by_error(err, 7, 6, shortlist=2)  # the gains keep their order: still exact
    assert short.order[:4] == res.order
    for k in range(1, 5):
        best = min(itertools.combinations(range(7), k), key=err)
        assert sorted(res.order[:k]) == sorted(best)
        assert float(res.error[k]) == pytest.approx(err(best), abs=1e-12)
    assert float(res.error[0]) == 10.0
