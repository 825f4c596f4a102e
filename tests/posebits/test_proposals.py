"""Pose proposals from the top posebytes (§6.3.3, Eq. 6.4–6.6)."""

import math

import pytest
import torch

from posenet_hybrid.data.procedural import MOTIONS, procedural_motion
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.database import MoCapDatabase, unpack_bits
from posenet_hybrid.posebits.definitions import THESIS_POOL
from posenet_hybrid.posebits.proposals import mixture_weights, proposals, sample
from posenet_hybrid.posebits.ssvm import StructuredSVM

BITS = list(THESIS_POOL[:5])


@pytest.fixture(scope="module")
def db():
    return MoCapDatabase.from_motions([procedural_motion(k, seconds=3.0, fps=20.0) for k in MOTIONS])


def hand_softmax(scores, tau):
    e = [math.exp(s / tau) for s in scores]
    return [v / sum(e) for v in e]


def present_labelings(db, n):
    """The n largest posebyte classes of the database, as (n, m) bool."""
    codes = db.posebytes(BITS)
    classes, counts = torch.unique(codes, return_counts=True)
    top = classes[counts.argsort(descending=True)[:n]]
    return unpack_bits(top, len(BITS))


def test_weights_match_a_hand_softmax(db):
    lab = present_labelings(db, 4)[None].repeat(2, 1, 1)  # (B=2, N=4, m)
    scores = torch.tensor([[2.0, 1.5, 0.3, -1.0], [0.1, 0.0, -0.2, -3.0]])
    K, tau = 5, 0.5
    pr = proposals(lab, scores, db, BITS, N=4, K=K, tau=tau)
    assert pr.poses.shape == (2, 4 * K, db.poses.shape[1])
    assert pr.joints.shape == (2, 4 * K, 30, 3)
    assert torch.allclose(pr.weights.sum(1), torch.ones(2), atol=1e-6)
    med = db.class_medoids(BITS, K)
    for b in range(2):
        pi = hand_softmax(scores[b].tolist(), tau)
        assert torch.allclose(pr.pi[b], torch.tensor(pi, dtype=torch.float64), atol=1e-12)
        for n in range(4):
            row = int(med.rows(pr.posebytes[b, n:n + 1])[0])
            kn = int(med.counts[row])
            w = pr.weights[b, n * K:(n + 1) * K]
            assert torch.allclose(w[:kn], torch.full((kn,), pi[n] / kn), atol=1e-7)
            assert (w[kn:] == 0).all()
            idx = pr.index[b, n * K:n * K + kn]
            assert sorted(idx.tolist()) == sorted(med.medoids[row, :kn].tolist())
            assert torch.equal(pr.poses[b, n * K:n * K + kn], db.poses[idx])
            # the candidates carry the posebyte they were drawn for
            codes = db.posebytes(BITS)[idx]
            assert (codes == pr.posebytes[b, n]).all()
    assert (pr.component == torch.arange(4).repeat_interleave(K)).all()


def test_temperature_limits(db):
    lab = present_labelings(db, 3)[None]
    scores = torch.tensor([[1.0, 0.5, 0.0]])
    hot = mixture_weights(scores, tau=1e6)
    cold = mixture_weights(scores, tau=1e-3)
    assert torch.allclose(hot, torch.full((1, 3), 1 / 3), atol=1e-5)
    assert torch.allclose(cold, torch.tensor([[1.0, 0.0, 0.0]]), atol=1e-6)
    pr = proposals(lab, scores, db, BITS, N=3, K=2, tau=1e-3)
    assert pr.weights[0, :2].sum() == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ShapeError):
        mixture_weights(scores, tau=0.0)


def test_empty_class_falls_back_to_the_nearest_present_class(db):
    codes = db.posebytes(BITS)
    present = set(torch.unique(codes).tolist())
    absent = next(c for c in range(2 ** len(BITS)) if c not in present)
    lab = unpack_bits(torch.tensor([[absent]]), len(BITS))
    pr = proposals(lab, torch.zeros(1, 1), db, BITS, N=1, K=3)
    used = int(pr.posebytes[0, 0])
    assert used in present
    ham = lambda a, b: bin(a ^ b).count("1")
    assert ham(used, absent) == min(ham(c, absent) for c in present)
    assert pr.weights.sum() == pytest.approx(1.0, abs=1e-6)


def test_with_the_structured_svm_top_k(db):
    """The interface of StructuredSVM.top_k feeds proposals directly."""
    m, d = len(BITS), 6
    model = StructuredSVM(n_bits=m, feature_dim=d)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        model.unary_weight.copy_(torch.randn(m, d, generator=g))
    f = torch.randn(3, d, generator=g)
    lab, scores = model.top_k(f, 4)
    pr = proposals(lab, scores, db, BITS)
    assert pr.poses.shape[:2] == (3, 40)
    assert torch.allclose(pr.weights.sum(1), torch.ones(3), atol=1e-6)
    for b in range(3):
        assert torch.allclose(pr.pi[b].float(), torch.tensor(hand_softmax(scores[b].tolist(), 0.5)),
                              atol=1e-5)


def test_sampling_follows_the_weights(db):
    lab = present_labelings(db, 2)[None]
    pr = proposals(lab, torch.tensor([[1.0, 0.0]]), db, BITS, N=2, K=4)
    draws = sample(pr, 20000, torch.Generator().manual_seed(1))
    freq = torch.bincount(draws[0], minlength=8).double() / 20000
    assert torch.allclose(freq, pr.weights[0].double(), atol=0.015)


def test_bad_input(db):
    lab = present_labelings(db, 2)[None]
    with pytest.raises(ShapeError):
        proposals(lab, torch.zeros(1, 3), db, BITS, N=2)
    with pytest.raises(ShapeError):
        proposals(lab, torch.zeros(1, 2), db, BITS, N=3)
    with pytest.raises(ShapeError):
        proposals(lab[..., :3], torch.zeros(1, 2), db, BITS, N=2)
