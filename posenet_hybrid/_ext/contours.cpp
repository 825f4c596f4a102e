// Contour correspondences of the local tracker (thesis §2.6.1, §4.2): every projected model
// contour point against the image contour points of its camera, in one pass per point.
//
// The rule of the eager torch path (posenet_hybrid/observations/correspondences.py,
// match_contour_points without `mutual`): of the k image points nearest to the model point
// (Euclidean pixel distance; padding points excluded), the nearest one within max_distance whose
// unit normal has a dot product ≥ cos_min with the model point's normal is its match; a model
// point that is not valid, or has no such neighbour, is unmatched (index 0). Only the search
// differs: a running list of the k best per point (by squared distance) among the image points of
// the grid cells around it (CellGrid) instead of a (C, B·K, L) distance tensor and its top-k.
// Equal distances keep the lower image index first.
//
// Op (namespace posenet_hybrid_contours):
//   match(model_uv (B, C, K, 2), model_normals (B, C, K, 2), valid (B, C, K) bool,
//         image_uv (C, L, 2), image_normals (C, L, 2), image_valid (C, L) bool,
//         max_distance, cos_min, k) -> [index (B, C, K) long, matched (B, C, K) bool]
//   posed_contour_scores(G (B, nb, 4, 4), points (N, 3), normals (N, 3), bone (N,) long,
//                        centers (C, 3)) -> [p (B, N, 3), n (B, N, 3), score (B, C, N)]
//     the rigidly posed surface samples p = R_b x + t_b, n = R_b n_0 of bone transforms G
//     (ContourMatcher._rigid) and the occluding-contour score |n · (p − c)| / ‖p − c‖ of every
//     sample in every camera (Eq. 2.74, occluding_contour_score; the distance clamped below at
//     √tiny), in one pass instead of the eager (B, C, N, 3) ray tensor.
//   chain_normals(points (N, 2) float64, lengths (n,) long, weights (2r + 1,) float64) -> (N, 2)
//     outward unit normals of closed pixel chains laid end to end (mask_points._chain_normals):
//     the chain smoothed circularly by the window (index modulo the chain's length), the central
//     difference of the smoothed chain as the tangent (of the raw chain where that is ≤ 1e-3
//     long), turned by 90°; chains of fewer than 3 points get zero normals.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace {

constexpr int64_t kMaxK = 32;

// The valid image points of one camera bucketed in a grid of cells a little larger than
// max_distance: every point within max_distance of a model point lies in the 3 × 3 cells around
// the model point's cell (|Δu|, |Δv| < one cell, so the cell indices differ by at most one).
template <typename T>
struct CellGrid {
  T u0 = 0, v0 = 0, inv = 0;
  int64_t nx = 1, ny = 1;
  std::vector<int64_t> start, order;  // points of cell c: order[start[c] .. start[c + 1])

  void build(const T* uv, const bool* ok, int64_t L, double max_distance) {
    T umin = 0, umax = 0, vmin = 0, vmax = 0;
    bool any = false;
    for (int64_t l = 0; l < L; ++l) {
      if (!ok[l]) continue;
      const T u = uv[2 * l], v = uv[2 * l + 1];
      if (!any) umin = umax = u, vmin = vmax = v, any = true;
      umin = std::min(umin, u), umax = std::max(umax, u);
      vmin = std::min(vmin, v), vmax = std::max(vmax, v);
    }
    // cells of max_distance (1 + 1e-4): a point that passes the final test (a float32 square
    // root of d² <= max_distance, ~1e-7 relative rounding) is less than a cell away
    double cell = max_distance * (1.0 + 1e-4) + 1e-9;
    const double span = std::max(double(umax - umin), double(vmax - vmin));
    if (!(span / cell < 4096.0)) cell = span / 4096.0 + 1e-9;  // a bounded grid for tiny radii
    u0 = umin, v0 = vmin, inv = T(1.0 / cell);
    nx = int64_t(double(umax - umin) / cell) + 1, ny = int64_t(double(vmax - vmin) / cell) + 1;
    start.assign(size_t(nx * ny + 1), 0);
    order.resize(size_t(L));
    std::vector<int64_t> cell_of(size_t(L), -1);
    for (int64_t l = 0; l < L; ++l) {
      if (!ok[l]) continue;
      cell_of[l] = cell_index(uv[2 * l], uv[2 * l + 1]);
      ++start[cell_of[l] + 1];
    }
    for (int64_t c = 0; c < nx * ny; ++c) start[c + 1] += start[c];
    std::vector<int64_t> fill(start.begin(), start.end() - 1);
    for (int64_t l = 0; l < L; ++l)          // ascending l within each cell
      if (cell_of[l] >= 0) order[fill[cell_of[l]]++] = l;
  }
  int64_t cx(T u) const { return std::min<int64_t>(nx - 1, std::max<int64_t>(0, int64_t((u - u0) * inv))); }
  int64_t cy(T v) const { return std::min<int64_t>(ny - 1, std::max<int64_t>(0, int64_t((v - v0) * inv))); }
  int64_t cell_index(T u, T v) const { return cy(v) * nx + cx(u); }
};

template <typename T>
void match_kernel(const at::Tensor& muv, const at::Tensor& mn, const at::Tensor& valid,
                  const at::Tensor& iuv, const at::Tensor& in, const at::Tensor& ivalid,
                  double max_distance, double cos_min, int64_t k, at::Tensor& index,
                  at::Tensor& matched) {
  const int64_t B = muv.size(0), C = muv.size(1), K = muv.size(2), L = iuv.size(1);
  const T* M = muv.data_ptr<T>();
  const T* MN = mn.data_ptr<T>();
  const bool* V = valid.data_ptr<bool>();
  const T* I = iuv.data_ptr<T>();
  const T* IN = in.data_ptr<T>();
  const bool* IV = ivalid.data_ptr<bool>();
  int64_t* out_i = index.data_ptr<int64_t>();
  bool* out_m = matched.data_ptr<bool>();
  const int64_t kk = std::min(k, L);
  // Only image points within max_distance can be a match, and the k nearest of those are the
  // within-max_distance prefix of the k nearest of all: searching the 3 × 3 cells around a model
  // point gives the eager rule's match. The prefilter d² <= max_distance² (1 + 1e-5) keeps every
  // point the final test sqrt(d²) <= max_distance accepts (in float32 too).
  std::vector<CellGrid<T>> grids(static_cast<size_t>(C));
  for (int64_t c = 0; c < C; ++c) grids[c].build(I + c * L * 2, IV + c * L, L, max_distance);
  const T d2max = T(max_distance * max_distance * (1.0 + 1e-5));
  at::parallel_for(0, B * C * K, 64, [&](int64_t r0, int64_t r1) {
    T bd[kMaxK];
    int64_t bi[kMaxK];
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t c = (r / K) % C;
      out_i[r] = 0;
      out_m[r] = false;
      if (!V[r]) continue;
      const T u = M[2 * r], v = M[2 * r + 1];
      int64_t n = 0;  // bd/bi: the n ≤ kk nearest so far, ascending by (d², index)
      const T* ic = I + c * L * 2;
      const CellGrid<T>& gr = grids[c];
      // the model point's cell, unclamped: a point far outside the grid meets no cell
      const T fx = (u - gr.u0) * gr.inv, fy = (v - gr.v0) * gr.inv;
      if (!(fx > T(-2) && fy > T(-2) && fx < T(gr.nx + 1) && fy < T(gr.ny + 1))) continue;
      const int64_t ix = int64_t(std::floor(fx)), iy = int64_t(std::floor(fy));
      for (int64_t y = std::max<int64_t>(0, iy - 1); y <= std::min<int64_t>(gr.ny - 1, iy + 1); ++y) {
        for (int64_t x = std::max<int64_t>(0, ix - 1); x <= std::min<int64_t>(gr.nx - 1, ix + 1); ++x) {
          const int64_t cell = y * gr.nx + x;
          for (int64_t o = gr.start[cell]; o < gr.start[cell + 1]; ++o) {
            const int64_t l = gr.order[o];
            const T du = u - ic[2 * l], dv = v - ic[2 * l + 1];
            const T d = du * du + dv * dv;  // squared: the same order, no square root per pair
            if (!(d <= d2max)) continue;
            if (n == kk && !(d < bd[n - 1] || (d == bd[n - 1] && l < bi[n - 1]))) continue;
            int64_t j = n < kk ? n++ : n - 1;
            while (j > 0 && (bd[j - 1] > d || (bd[j - 1] == d && bi[j - 1] > l))) {
              bd[j] = bd[j - 1];
              bi[j] = bi[j - 1];
              --j;
            }
            bd[j] = d;
            bi[j] = l;
          }
        }
      }
      const T nu = MN[2 * r], nv = MN[2 * r + 1];
      const T* inc = IN + c * L * 2;
      for (int64_t j = 0; j < n; ++j) {
        if (!(std::sqrt(bd[j]) <= T(max_distance))) break;  // ascending: no later one is nearer
        const int64_t l = bi[j];
        if (inc[2 * l] * nu + inc[2 * l + 1] * nv >= T(cos_min)) {
          out_i[r] = l;
          out_m[r] = true;
          break;
        }
      }
    }
  });
}

std::vector<at::Tensor> match(const at::Tensor& model_uv, const at::Tensor& model_normals,
                              const at::Tensor& valid, const at::Tensor& image_uv,
                              const at::Tensor& image_normals, const at::Tensor& image_valid,
                              double max_distance, double cos_min, int64_t k) {
  TORCH_CHECK(model_uv.dim() == 4 && model_uv.size(3) == 2, "match: model_uv must be (B, C, K, 2)");
  TORCH_CHECK(model_normals.sizes() == model_uv.sizes(), "match: model_normals must be (B, C, K, 2)");
  const int64_t B = model_uv.size(0), C = model_uv.size(1), K = model_uv.size(2);
  TORCH_CHECK(valid.numel() == B * C * K, "match: valid must be (B, C, K)");
  TORCH_CHECK(image_uv.dim() == 3 && image_uv.size(0) == C && image_uv.size(2) == 2,
              "match: image_uv must be (C, L, 2)");
  TORCH_CHECK(image_normals.sizes() == image_uv.sizes(), "match: image_normals must be (C, L, 2)");
  TORCH_CHECK(image_valid.numel() == C * image_uv.size(1), "match: image_valid must be (C, L)");
  TORCH_CHECK(k >= 1 && k <= kMaxK, "match: 1 ≤ k ≤ 32");
  auto st = model_uv.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble, "match: float32 or float64");
  auto c = [&](const at::Tensor& t) { return t.to(st).contiguous(); };
  auto b = [](const at::Tensor& t) { return t.to(at::kBool).contiguous(); };
  at::Tensor mu = c(model_uv), mn = c(model_normals), iu = c(image_uv), in = c(image_normals);
  at::Tensor v = b(valid), iv = b(image_valid);
  auto index = at::zeros({B, C, K}, model_uv.options().dtype(at::kLong));
  auto matched = at::zeros({B, C, K}, model_uv.options().dtype(at::kBool));
  if (image_uv.size(1) == 0) return {index, matched};
  AT_DISPATCH_FLOATING_TYPES(st, "match", [&] {
    match_kernel<scalar_t>(mu, mn, v, iu, in, iv, max_distance, cos_min, k, index, matched);
  });
  return {index, matched};
}

template <typename T>
void posed_scores_kernel(const at::Tensor& G, const at::Tensor& pts, const at::Tensor& nrm,
                         const at::Tensor& bone, const at::Tensor& centers, at::Tensor& P,
                         at::Tensor& Nn, at::Tensor& S) {
  const int64_t B = G.size(0), nb = G.size(1), N = pts.size(0), C = centers.size(0);
  const T* g = G.data_ptr<T>();
  const T* x0 = pts.data_ptr<T>();
  const T* n0 = nrm.data_ptr<T>();
  const int64_t* bi = bone.data_ptr<int64_t>();
  const T* cc = centers.data_ptr<T>();
  T* po = P.data_ptr<T>();
  T* no = Nn.data_ptr<T>();
  T* so = S.data_ptr<T>();
  const T floor = std::sqrt(std::numeric_limits<T>::min());
  at::parallel_for(0, B * N, 256, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / N, i = r % N;
      const T* Gb = g + (b * nb + bi[i]) * 16;
      const T* x = x0 + 3 * i;
      const T* n = n0 + 3 * i;
      T p[3], q[3];
      for (int k = 0; k < 3; ++k) {
        p[k] = Gb[4 * k] * x[0] + Gb[4 * k + 1] * x[1] + Gb[4 * k + 2] * x[2] + Gb[4 * k + 3];
        q[k] = Gb[4 * k] * n[0] + Gb[4 * k + 1] * n[1] + Gb[4 * k + 2] * n[2];
        po[3 * r + k] = p[k];
        no[3 * r + k] = q[k];
      }
      for (int64_t c = 0; c < C; ++c) {
        const T rx = p[0] - cc[3 * c], ry = p[1] - cc[3 * c + 1], rz = p[2] - cc[3 * c + 2];
        const T d = std::max(std::sqrt(rx * rx + ry * ry + rz * rz), floor);
        so[(b * C + c) * N + i] = std::abs(q[0] * rx + q[1] * ry + q[2] * rz) / d;
      }
    }
  });
}

std::vector<at::Tensor> posed_contour_scores(const at::Tensor& G, const at::Tensor& points,
                                             const at::Tensor& normals, const at::Tensor& bone,
                                             const at::Tensor& centers) {
  TORCH_CHECK(G.dim() == 4 && G.size(2) == 4 && G.size(3) == 4, "posed_contour_scores: G (B, nb, 4, 4)");
  TORCH_CHECK(points.dim() == 2 && points.size(1) == 3 && normals.sizes() == points.sizes(),
              "posed_contour_scores: points, normals (N, 3)");
  TORCH_CHECK(bone.numel() == points.size(0), "posed_contour_scores: bone (N,)");
  TORCH_CHECK(centers.dim() == 2 && centers.size(1) == 3, "posed_contour_scores: centers (C, 3)");
  auto st = G.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble, "posed_contour_scores: float32 or float64");
  auto c = [&](const at::Tensor& t) { return t.to(st).contiguous(); };
  at::Tensor Gc = c(G), pc = c(points), nc = c(normals), cc = c(centers);
  at::Tensor bc = bone.to(at::kLong).contiguous();
  TORCH_CHECK(bc.numel() == 0 || (bc.min().item<int64_t>() >= 0 && bc.max().item<int64_t>() < G.size(1)),
              "posed_contour_scores: bone index out of range");
  const int64_t B = G.size(0), N = points.size(0), C = centers.size(0);
  auto P = at::empty({B, N, 3}, G.options());
  auto Nn = at::empty({B, N, 3}, G.options());
  auto S = at::empty({B, C, N}, G.options());
  AT_DISPATCH_FLOATING_TYPES(st, "posed_contour_scores", [&] {
    posed_scores_kernel<scalar_t>(Gc, pc, nc, bc, cc, P, Nn, S);
  });
  return {P, Nn, S};
}

at::Tensor chain_normals(const at::Tensor& points, const at::Tensor& lengths,
                         const at::Tensor& weights) {
  TORCH_CHECK(points.dim() == 2 && points.size(1) == 2 && points.scalar_type() == at::kDouble,
              "chain_normals: points (N, 2) float64");
  TORCH_CHECK(lengths.dim() == 1 && weights.dim() == 1 && weights.size(0) % 2 == 1 &&
              weights.scalar_type() == at::kDouble, "chain_normals: lengths (n,), weights (2r + 1,) float64");
  at::Tensor pc = points.contiguous(), wc = weights.contiguous();
  at::Tensor lc = lengths.to(at::kLong).contiguous();
  const int64_t N = pc.size(0), nch = lc.size(0), r = (wc.size(0) - 1) / 2;
  const int64_t* len = lc.data_ptr<int64_t>();
  int64_t total = 0;
  for (int64_t i = 0; i < nch; ++i) {
    TORCH_CHECK(len[i] >= 1, "chain_normals: every chain needs a point");
    total += len[i];
  }
  TORCH_CHECK(total == N, "chain_normals: the lengths must sum to N");
  const double* P = pc.data_ptr<double>();
  const double* w = wc.data_ptr<double>();
  auto out = at::zeros({N, 2}, pc.options());
  double* O = out.data_ptr<double>();
  std::vector<double> sm;
  int64_t s0 = 0;
  for (int64_t ch = 0; ch < nch; s0 += len[ch], ++ch) {
    const int64_t L = len[ch];
    if (L < 3) continue;
    const double* c = P + 2 * s0;
    sm.assign(static_cast<size_t>(2 * L), 0.0);
    for (int64_t i = 0; i < L; ++i) {
      double sx = 0, sy = 0;
      for (int64_t o = -r; o <= r; ++o) {
        int64_t j = (i + o) % L;
        if (j < 0) j += L;
        sx += w[o + r] * c[2 * j];
        sy += w[o + r] * c[2 * j + 1];
      }
      sm[2 * i] = sx, sm[2 * i + 1] = sy;
    }
    for (int64_t i = 0; i < L; ++i) {
      const int64_t a = (i + 1) % L, b = (i + L - 1) % L;
      double tx = sm[2 * a] - sm[2 * b], ty = sm[2 * a + 1] - sm[2 * b + 1];
      if (!(std::sqrt(tx * tx + ty * ty) > 1e-3)) {          // a cusp: the raw chain's tangent
        tx = c[2 * a] - c[2 * b], ty = c[2 * a + 1] - c[2 * b + 1];
      }
      const double nx = -ty, ny = tx, nn = std::sqrt(nx * nx + ny * ny);
      if (nn > 0) O[2 * (s0 + i)] = nx / nn, O[2 * (s0 + i) + 1] = ny / nn;
    }
  }
  return out;
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_contours, m) {
  m.def("match(Tensor model_uv, Tensor model_normals, Tensor valid, Tensor image_uv, "
        "Tensor image_normals, Tensor image_valid, float max_distance, float cos_min, int k) "
        "-> Tensor[]");
  m.impl("match", c10::DispatchKey::CPU, TORCH_FN(match));
  m.def("posed_contour_scores(Tensor G, Tensor points, Tensor normals, Tensor bone, "
        "Tensor centers) -> Tensor[]");
  m.impl("posed_contour_scores", c10::DispatchKey::CPU, TORCH_FN(posed_contour_scores));
  m.def("chain_normals(Tensor points, Tensor lengths, Tensor weights) -> Tensor");
  m.impl("chain_normals", c10::DispatchKey::CPU, TORCH_FN(chain_normals));
}
