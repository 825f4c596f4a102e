"""The compiled temperature search (posenet_hybrid/_ext/annealing.cpp) equals the eager one.

``adaptive_beta`` runs the compiled bisection for float64 energies and the eager NumPy grid
(the reference, checked against scipy's root of the ESS equation in test_annealing.py)
inside ``_ext.disabled()`` or for other dtypes. Both must return the same β: the compiled
search bisects the same grid and evaluates each ESS as the eager path does.
"""

import numpy as np
import pytest
import torch
from scipy import optimize

from posenet_hybrid import _ext
from posenet_hybrid.tracking.annealing import adaptive_beta

F64 = torch.float64


@pytest.fixture(scope="module", autouse=True)
def ops(compiled_op):
    return compiled_op("annealing")


def energy_sets(seed: int, n_sets: int):
    """Energies of the shapes the annealer meets: uniform, heavy-tailed, with non-finite entries,
    ties, a huge range, all equal, a single particle."""
    g = torch.Generator().manual_seed(seed)
    for k in range(n_sets):
        N = int(torch.randint(1, 400, (1,), generator=g))
        E = torch.rand(N, generator=g, dtype=F64)
        kind = k % 7
        if kind == 1:
            E = E ** 8 * 1e4
        elif kind == 2:
            E[torch.rand(N, generator=g) < 0.3] = float("inf")
        elif kind == 3:
            E = torch.round(E * 3)
        elif kind == 4:
            E = torch.exp(30 * E)
        elif kind == 5:
            E[:] = 3.0
        elif kind == 6:
            E[torch.rand(N, generator=g) < 0.5] = float("nan")
        yield E, float(torch.rand((), generator=g)) * 0.98 + 0.01


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_beta_equals_the_eager_grid(seed):
    for E, survival in energy_sets(seed, 700):
        fast = adaptive_beta(E, survival)
        with _ext.disabled():
            ref = adaptive_beta(E, survival)
        assert fast.dtype == ref.dtype == F64
        assert fast.item() == ref.item(), (len(E), survival)


@pytest.mark.parametrize("iters,grid", [(1, 2), (2, 9), (5, 65)])
def test_compiled_beta_equals_the_eager_grid_at_other_resolutions(iters, grid):
    for E, survival in energy_sets(7, 100):
        fast = adaptive_beta(E, survival, iters, grid)
        with _ext.disabled():
            ref = adaptive_beta(E, survival, iters, grid)
        assert fast.item() == ref.item()


def test_compiled_bracket_holds_the_root_of_the_ess_equation(ops):
    """The op's final bracket [lo, hi] in log β contains scipy's root of ESS(β) = target."""
    g = torch.Generator().manual_seed(3)
    for _ in range(20):
        dE = torch.rand(300, generator=g, dtype=F64) ** 3 * 5
        dE = (dE - dE.min()) / (dE - dE.min()).mean()
        target = float(torch.rand((), generator=g)) * 250 + 10
        d = dE.numpy()

        def gap(log_beta, d=d, target=target):
            a = -np.exp(log_beta) * d
            w = np.exp(a - a.max())
            w /= w.sum()
            return 1.0 / np.square(w).sum() - target

        root = optimize.brentq(gap, -12.0, 12.0, xtol=1e-13)
        lo, hi = ops.ess_bracket(dE, target, -12.0, 12.0, 3, 33)
        assert lo <= root <= hi and hi - lo < 24 / 32 ** 3 * 1.0001


def test_compiled_bracket_at_the_ends_of_the_grid(ops):
    """A target above N (no β keeps it) gives the bracket below the grid, one below 1 its top."""
    dE = torch.linspace(0, 2, 50, dtype=F64)
    lo, hi = ops.ess_bracket(dE, 51.0, -12.0, 12.0, 3, 33)
    assert (lo, hi) == (-36.0, -12.0)
    lo, hi = ops.ess_bracket(dE, 0.5, -12.0, 12.0, 3, 33)
    assert lo == hi == 12.0


def test_compiled_bracket_rejects_bad_input(ops):
    with pytest.raises(RuntimeError, match="float64"):
        ops.ess_bracket(torch.zeros(4), 1.0, -12.0, 12.0, 3, 33)
    with pytest.raises(RuntimeError, match="grid"):
        ops.ess_bracket(torch.zeros(4, dtype=F64), 1.0, -12.0, 12.0, 3, 1)
