// Nearest projected model sample of every observed silhouette pixel (the image -> model term of
// the body fit's silhouette energy, posenet_hybrid/tracking/bodyfit.py:SilhouetteFitEnergy).
//
// The eager path is torch.cdist(queries, points).argmin(-1), whose distances come from
// |q|^2 + |p|^2 - 2 q.p (a matrix product; ~1e-2 px^2 of cancellation at image coordinates):
// a (G, K, N) tensor per search. Here every distance is the exact (q - p)^2 in float32, one pass
// over the points per block of queries, the queries of a block the vector lanes (branch-free
// compare-and-keep, which GCC vectorises), so nothing of size K x N is stored. The first of
// equal minima wins, as argmin's. A NaN distance is never the nearest (all NaN: index 0).
//
// Op (namespace posenet_hybrid_nearest):
//   nearest(queries (G, K, 2) float32, points (G, N, 2) float32) -> index (G, K) int64
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <vector>

namespace {

constexpr int64_t kBlock = 256;   // queries per pass over the points (their state stays in L1)

at::Tensor nearest(const at::Tensor& queries, const at::Tensor& points) {
  TORCH_CHECK(queries.dim() == 3 && queries.size(2) == 2 && points.dim() == 3 &&
                  points.size(2) == 2 && queries.size(0) == points.size(0),
              "nearest: queries (G, K, 2) and points (G, N, 2)");
  TORCH_CHECK(queries.scalar_type() == at::kFloat && points.scalar_type() == at::kFloat,
              "nearest: float32 inputs");
  TORCH_CHECK(points.size(1) > 0 || queries.size(1) == 0, "nearest: no points to search");
  const at::Tensor q = queries.contiguous(), p = points.contiguous();
  const int64_t G = q.size(0), K = q.size(1), N = p.size(1);
  at::Tensor out = at::zeros({G, K}, q.options().dtype(at::kLong));
  const float* Q = q.data_ptr<float>();
  const float* P = p.data_ptr<float>();
  int64_t* O = out.data_ptr<int64_t>();
  at::parallel_for(0, G, 1, [&](int64_t g0, int64_t g1) {
    std::vector<float> px(N), py(N), qx(kBlock), qy(kBlock), best(kBlock);
    std::vector<int32_t> idx(kBlock);
    for (int64_t g = g0; g < g1; ++g) {
      const float* pg = P + g * N * 2;
      for (int64_t j = 0; j < N; ++j) {
        px[j] = pg[2 * j];
        py[j] = pg[2 * j + 1];
      }
      for (int64_t k0 = 0; k0 < K; k0 += kBlock) {
        const int64_t nk = std::min(kBlock, K - k0);
        const float* qg = Q + (g * K + k0) * 2;
        for (int64_t k = 0; k < nk; ++k) {
          qx[k] = qg[2 * k];
          qy[k] = qg[2 * k + 1];
          best[k] = std::numeric_limits<float>::infinity();
          idx[k] = 0;
        }
        float* __restrict b = best.data();
        int32_t* __restrict ix = idx.data();
        const float* __restrict ax = qx.data();
        const float* __restrict ay = qy.data();
        for (int64_t j = 0; j < N; ++j) {
          const float x = px[j], y = py[j];
          const int32_t jj = static_cast<int32_t>(j);
          for (int64_t k = 0; k < nk; ++k) {
            const float dx = ax[k] - x, dy = ay[k] - y;
            const float d = dx * dx + dy * dy;
            const bool lt = d < b[k];
            b[k] = lt ? d : b[k];
            ix[k] = lt ? jj : ix[k];
          }
        }
        int64_t* og = O + g * K + k0;
        for (int64_t k = 0; k < nk; ++k) og[k] = idx[k];
      }
    }
  });
  return out;
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_nearest, m) {
  m.def("nearest(Tensor queries, Tensor points) -> Tensor");
  m.impl("nearest", c10::DispatchKey::CPU, TORCH_FN(nearest));
}
