// The adaptive annealing temperature (Deutscher et al.; thesis §5.4.5): the bracket search of
// posenet_hybrid/tracking/annealing.py:adaptive_beta, for float64 energies.
//
// The eager path evaluates the effective sample size ESS(β) = 1 / Σ π_i², π_i ∝ exp(−β ΔE_i), at
// every point of a `grid`-point grid in log β per round (one (grid, N) array) and keeps the
// bracket [log β_k, log β_{k+1}] around the last grid point whose ESS is above the target. ESS
// falls monotonically with β, so that grid point is found here by bisection over the grid
// indices: ~log2(grid) ESS evaluations per round instead of `grid`. The grid is NumPy's
// linspace (j · step + lo, the last point exactly hi) and each ESS is evaluated as the eager
// path does (shift by the maximum, normalise, square, sum), so the bracket is the eager one
// unless an ESS lies within rounding of the target.
//
// Op (namespace posenet_hybrid_annealing):
//   ess_bracket(dE (N,) float64, target, lo, hi, iters, grid) -> float[2] (lo, hi)
// dE: the energies minus their minimum over the energy scale, +inf where not finite (weight 0);
// at least one entry is 0. A bracket of equal ends means the search hit an end of the grid.
#include <ATen/ATen.h>
#include <torch/library.h>

#include <cmath>
#include <limits>
#include <tuple>
#include <vector>

namespace {

// ESS at β = exp(logb) over dE[0..n): 1 / Σ (w_i / Σ w)², w_i = exp(a_i − max a), a_i = −β ΔE_i.
double ess(const double* dE, int64_t n, double logb, std::vector<double>& w) {
  const double b = std::exp(logb);
  double amax = -std::numeric_limits<double>::infinity();
  for (int64_t i = 0; i < n; ++i) {
    w[i] = -(b * dE[i]);
    if (w[i] > amax) amax = w[i];
  }
  double s = 0.0;
  for (int64_t i = 0; i < n; ++i) {
    w[i] = std::exp(w[i] - amax);
    s += w[i];
  }
  double q = 0.0;
  for (int64_t i = 0; i < n; ++i) {
    const double p = w[i] / s;
    q += p * p;
  }
  return 1.0 / q;
}

std::vector<double> ess_bracket(const at::Tensor& dE, double target, double lo, double hi,
                                int64_t iters, int64_t grid) {
  TORCH_CHECK(dE.dim() == 1 && dE.scalar_type() == at::kDouble && dE.is_contiguous(),
              "ess_bracket: dE must be a contiguous (N,) float64 tensor");
  TORCH_CHECK(grid >= 2 && iters >= 1, "ess_bracket: grid >= 2 and iters >= 1");
  const int64_t n = dE.size(0);
  const double* e = dE.data_ptr<double>();
  std::vector<double> w(static_cast<size_t>(n));
  std::vector<double> logb(static_cast<size_t>(grid));
  for (int64_t it = 0; it < iters; ++it) {
    const double step = (hi - lo) / static_cast<double>(grid - 1);   // NumPy's linspace
    for (int64_t j = 0; j < grid; ++j) {
      double y = static_cast<double>(j) * step;
      logb[j] = y + lo;
    }
    logb[grid - 1] = hi;
    // count = #{j : ESS(logb_j) > target} on the (monotone) grid: first j with ESS <= target
    int64_t a = 0, z = grid;                       // ESS > target on [0, a), <= target on [z, grid)
    while (a < z) {
      const int64_t m = a + (z - a) / 2;
      if (ess(e, n, logb[m], w) > target) a = m + 1; else z = m;
    }
    const int64_t k = a - 1;                       // last grid point above the target
    if (k < 0) {
      const double l0 = logb[0];
      return {l0 - (hi - lo), l0};
    }
    if (k >= grid - 1) {
      return {logb[grid - 1], logb[grid - 1]};
    }
    lo = logb[k];
    hi = logb[k + 1];
  }
  return {lo, hi};
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_annealing, m) {
  m.def("ess_bracket(Tensor dE, float target, float lo, float hi, int iters, int grid) -> float[]");
  m.impl("ess_bracket", c10::DispatchKey::CPU, TORCH_FN(ess_bracket));
}
