"""The soft prior over the whole database (issue 15): normalisation, the hard-gate limit,
Gumbel top-M sampling, mirrored database copies and min-distance subsampling."""

import itertools
import math

import pytest
import torch

from posenet_hybrid.body.kinematics import KinematicChain
from posenet_hybrid.data.procedural import MOTIONS, procedural_motion
from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.database import MoCapDatabase, _mirror_names, mirror_poses
from posenet_hybrid.posebits.definitions import THESIS_POOL
from posenet_hybrid.posebits.proposals import proposals, soft_prior, soft_proposals

BITS = list(THESIS_POOL[:5])


@pytest.fixture(scope="module")
def db():
    return MoCapDatabase.from_motions([procedural_motion(k, seconds=3.0, fps=20.0) for k in MOTIONS])


def test_soft_prior_is_normalised_and_equals_a_product_loop(db):
    bits = db.posebits(BITS)
    g = torch.Generator().manual_seed(0)
    prob = torch.rand(3, len(BITS), generator=g, dtype=torch.float64)
    lq = soft_prior(prob, bits)
    assert torch.allclose(torch.logsumexp(lq, 1), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    for b in range(3):
        raw = torch.tensor([math.prod(float(prob[b, i]) if bits[n, i] else 1 - float(prob[b, i])
                                      for i in range(len(BITS))) for n in range(len(db))],
                           dtype=torch.float64)
        assert torch.allclose(lq[b].exp(), raw / raw.sum(), rtol=1e-10)


def test_hard_probabilities_are_the_gate_of_eq_6_4(db):
    """p ∈ {0, 1}: Q is uniform on the poses of the named posebyte (the thesis' gated Q with
    N = 1 and every class member a code pose), and ~0 elsewhere."""
    bits = db.posebits(BITS)
    codes, counts = torch.unique(db.posebytes(BITS), return_counts=True)
    big = codes[counts.argmax()]
    want = torch.tensor([[bool(int(big) >> i & 1) for i in range(len(BITS))]])
    lq = soft_prior(want.double(), bits)
    member = (bits == want).all(1)
    q = lq[0].exp()
    assert torch.allclose(q[member], torch.full((int(member.sum()),), 1.0 / int(member.sum()),
                                                dtype=torch.float64), rtol=1e-5)
    assert float(q[~member].max()) < 1e-5
    K = int(member.sum())
    gated = proposals(want[:, None], torch.zeros(1, 1), db, BITS, N=1, K=K)
    assert sorted(gated.index[0].tolist()) == sorted(torch.nonzero(member).flatten().tolist())
    assert torch.allclose(gated.weights[0].double(), q[gated.index[0]], rtol=1e-5)
    # soft proposals with a budget of K draw exactly those poses
    sp = soft_proposals(want.double(), db, BITS, M=K, bits=bits)
    assert sorted(sp.index[0].tolist()) == sorted(gated.index[0].tolist())


def test_gumbel_top_m_follows_q(db):
    """Drawing M = 1 repeatedly picks pose n with frequency Q(n)."""
    bits = db.posebits(BITS[:2])
    prob = torch.tensor([[0.9, 0.3]], dtype=torch.float64)
    q = soft_prior(prob, bits)[0].exp()
    cls = [(bits == torch.tensor(c)).all(1) for c in itertools.product([False, True], repeat=2)]
    hits = torch.zeros(4)
    for s in range(600):
        i = int(soft_proposals(prob, db, BITS[:2], M=1, seed=s, bits=bits).index[0, 0])
        hits += torch.tensor([float(c[i]) for c in cls])
    for c, h in zip(cls, hits, strict=True):
        assert abs(float(h) / 600 - float(q[c].sum())) < 0.06
    sp = soft_proposals(prob, db, BITS[:2], M=30, bits=bits)
    assert len(set(sp.index[0].tolist())) == 30  # without replacement
    assert torch.allclose(sp.weights[0].double(), q[sp.index[0]] / q[sp.index[0]].sum(), rtol=1e-5)
    with pytest.raises(ShapeError):
        soft_proposals(prob, db, BITS[:2], M=len(db) + 1)


def test_mirrored_copies_are_the_reflected_joints(db):
    m = db.with_mirrors()
    assert len(m) == 2 * len(db)
    jm = _mirror_names(db.skeleton.joint_names)
    want = db.joints[:, jm] * torch.tensor([1.0, -1.0, 1.0])
    assert torch.allclose(m.joints[len(db):], want, atol=1e-5)
    chain = KinematicChain(db.skeleton, dtype=torch.float64)
    P = chain.joint_positions(m.poses[len(db):].double())
    assert torch.allclose(P.float(), want, atol=1e-4)
    # mirroring twice is the identity (float64 poses: the database stores float32, whose root
    # is 1e-8 m off the origin and would be re-normalised)
    x = mirror_poses(db.poses.double(), db.skeleton)
    twice = mirror_poses(mirror_poses(x, db.skeleton), db.skeleton)
    assert torch.allclose(chain.joint_positions(twice), chain.joint_positions(x), atol=1e-9)


def test_min_distance_subsample_against_brute_force(db):
    d = 0.08
    sub = db.subsample(d)
    X = db.joints.reshape(len(db), -1).double()
    J = db.joints.shape[1]
    keep = []
    for i in range(len(db)):
        if all(float((X[i] - X[k]).norm()) / math.sqrt(J) >= d for k in keep):
            keep.append(i)
    assert torch.equal(sub.joints, db.joints[keep])
