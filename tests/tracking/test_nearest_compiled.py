"""The compiled nearest-sample search (posenet_hybrid/_ext/nearest.cpp) of the body fit.

Reference: NumPy brute force in float64 over every (query, point) pair. The kernel computes the
exact float32 (q - p)^2, so the point it returns must be at the float64 minimum distance within
float32 rounding, and it must be the same index as the brute force wherever the two nearest
points are separated by more than that rounding. torch.cdist + argmin (the eager path) agrees
under the same condition.
"""

import numpy as np
import pytest
import torch

F32 = torch.float32


@pytest.fixture(scope="module")
def ops(compiled_op):
    return compiled_op("nearest")


def brute_force(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(G, K, N) float64 squared distances."""
    return ((q[:, :, None, :] - p[:, None, :, :]) ** 2).sum(-1)


@pytest.mark.parametrize("seed,G,K,N", [(0, 1, 1, 1), (1, 3, 700, 123), (2, 5, 257, 1000),
                                        (3, 2, 256, 7), (4, 4, 1, 500)])
def test_nearest_is_the_brute_force_minimum(ops, seed, G, K, N):
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(G, K, 2, generator=g) * torch.tensor([640.0, 480.0])
    p = torch.rand(G, N, 2, generator=g) * torch.tensor([640.0, 480.0])
    idx = ops.nearest(q, p)
    assert idx.shape == (G, K) and idx.dtype == torch.int64
    assert int(idx.min()) >= 0 and int(idx.max()) < N
    D = brute_force(q.double().numpy(), p.double().numpy())
    got = np.take_along_axis(D, idx.numpy()[..., None], -1)[..., 0]
    best = D.min(-1)
    # float32 rounding of a squared distance of up to 640^2 + 480^2 px^2
    assert np.all(got - best <= 1e-6 * np.maximum(best, 1.0) + 1e-4)
    Ds = np.sort(D, -1)
    clear = (Ds[..., 1] - Ds[..., 0] > 1e-2) if N > 1 else np.ones((G, K), bool)
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(idx.numpy()[clear], D.argmin(-1)[clear])
    eager = torch.cdist(q, p).argmin(-1).numpy()
    np.testing.assert_array_equal(idx.numpy()[clear], eager[clear])


def test_ties_take_the_first_index_as_argmin(ops):
    p = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]]])
    q = torch.zeros(1, 3, 2)
    assert ops.nearest(q, p).tolist() == [[0, 0, 0]]
    # a duplicated nearest point later in the list does not win
    q = torch.tensor([[[1.0, 0.1]]])
    assert ops.nearest(q, p).tolist() == [[0]]


def test_nan_points_are_never_nearest(ops):
    p = torch.tensor([[[float("nan"), 0.0], [5.0, 5.0], [0.0, float("nan")]]])
    q = torch.tensor([[[0.0, 0.0], [100.0, 100.0]]])
    assert ops.nearest(q, p).tolist() == [[1, 1]]


def test_non_contiguous_inputs(ops):
    g = torch.Generator().manual_seed(5)
    q = torch.rand(2, 2, 50, generator=g).transpose(1, 2)   # (2, 50, 2), not contiguous
    p = torch.rand(2, 2, 30, generator=g).transpose(1, 2)
    assert not q.is_contiguous()
    np.testing.assert_array_equal(ops.nearest(q, p).numpy(),
                                  ops.nearest(q.contiguous(), p.contiguous()).numpy())


@pytest.mark.parametrize("q,p,msg", [
    (torch.zeros(2, 3, 2), torch.zeros(3, 4, 2), "queries"),
    (torch.zeros(2, 3, 3), torch.zeros(2, 4, 2), "queries"),
    (torch.zeros(2, 3, 2, dtype=torch.float64), torch.zeros(2, 4, 2, dtype=torch.float64), "float32"),
    (torch.zeros(1, 3, 2), torch.zeros(1, 0, 2), "no points"),
])
def test_bad_input_is_an_error(ops, q, p, msg):
    with pytest.raises(RuntimeError, match=msg):
        ops.nearest(q, p)


def test_no_queries_give_an_empty_index(ops):
    assert ops.nearest(torch.zeros(2, 0, 2), torch.zeros(2, 0, 2)).shape == (2, 0)
