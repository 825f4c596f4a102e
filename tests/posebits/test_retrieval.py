"""Image retrieval by the top-2 posebytes (§6.8, Fig. 6.15), against brute force."""

import pytest
import torch

from posenet_hybrid.errors import ShapeError
from posenet_hybrid.posebits.retrieval import retrieve


def brute_force(scores, labels, k, n_top):
    """Sort posebyte scores by hand, then scan the database once per top posebyte."""
    N, m = labels.shape
    codes = [sum(int(labels[i, b]) << b for b in range(m)) for i in range(N)]
    out = []
    for row in scores.tolist():
        order = sorted(range(len(row)), key=lambda a: (-row[a], a))[:n_top]
        hits = [(r, i) for r, a in enumerate(order) for i in range(N) if codes[i] == a]
        seen, idx, rank = set(), [], []
        for r, i in hits:
            if i not in seen:
                seen.add(i)
                idx.append(i)
                rank.append(r)
        out.append((idx[:k] + [-1] * (k - len(idx[:k])), rank[:k] + [-1] * (k - len(rank[:k])),
                    len(idx)))
    return out


@pytest.mark.parametrize("k,n_top", [(5, 2), (40, 2), (10, 1), (7, 3)])
def test_against_brute_force(k, n_top):
    g = torch.Generator().manual_seed(k + n_top)
    N, m, B = 150, 4, 6
    labels = torch.rand(N, m, generator=g) < torch.tensor([0.5, 0.3, 0.7, 0.5])
    scores = torch.randn(B, 2 ** m, generator=g)
    res = retrieve(scores, labels, k, n_top=n_top)
    for b, (idx, rank, n) in enumerate(brute_force(scores, labels, k, n_top)):
        assert res.index[b].tolist() == idx
        assert res.rank[b].tolist() == rank
        assert int(res.n_matches[b]) == n
        assert res.mask[b].tolist() == [i >= 0 for i in idx]


def test_top_k_pair_input_gives_the_same_result():
    g = torch.Generator().manual_seed(0)
    N, m = 80, 3
    labels = torch.rand(N, m, generator=g) < 0.5
    scores = torch.randn(4, 2 ** m, generator=g)
    order = scores.argsort(1, descending=True)[:, :3]
    lab = ((order[..., None] >> torch.arange(m)) & 1).bool()  # (B, 3, m)
    a = retrieve(scores, labels, 12)
    b = retrieve((lab, torch.gather(scores, 1, order)), labels, 12)
    assert torch.equal(a.index, b.index) and torch.equal(a.posebytes, b.posebytes)


def test_bad_input():
    labels = torch.zeros(5, 3, dtype=torch.bool)
    with pytest.raises(ShapeError):
        retrieve(torch.zeros(2, 7), labels, 3)
    with pytest.raises(ShapeError):
        retrieve(torch.zeros(2, 8), labels, 0)
