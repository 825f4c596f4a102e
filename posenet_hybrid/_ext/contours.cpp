// Contour correspondences of the local tracker (thesis §2.6.1, §4.2): every projected model
// contour point against the image contour points of its camera, in one pass per point.
//
// The rule of the eager torch path (posenet_hybrid/observations/correspondences.py,
// match_contour_points without `mutual`): of the k image points nearest to the model point
// (Euclidean pixel distance; padding points excluded), the nearest one within max_distance whose
// unit normal has a dot product ≥ cos_min with the model point's normal is its match; a model
// point that is not valid, or has no such neighbour, is unmatched (index 0). Only the search
// differs: a running list of the k best per point instead of a (C, B·K, L) distance tensor and
// its top-k. Equal distances keep the lower image index first.
//
// Op (namespace posenet_hybrid_contours):
//   match(model_uv (B, C, K, 2), model_normals (B, C, K, 2), valid (B, C, K) bool,
//         image_uv (C, L, 2), image_normals (C, L, 2), image_valid (C, L) bool,
//         max_distance, cos_min, k) -> [index (B, C, K) long, matched (B, C, K) bool]
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <cmath>
#include <limits>
#include <vector>

namespace {

constexpr int64_t kMaxK = 32;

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
  at::parallel_for(0, B * C * K, 64, [&](int64_t r0, int64_t r1) {
    T bd[kMaxK];
    int64_t bi[kMaxK];
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t c = (r / K) % C;
      out_i[r] = 0;
      out_m[r] = false;
      if (!V[r]) continue;
      const T u = M[2 * r], v = M[2 * r + 1];
      int64_t n = 0;  // bd/bi: the n ≤ kk nearest so far, ascending (ties: lower index first)
      const T* ic = I + c * L * 2;
      const bool* ivc = IV + c * L;
      for (int64_t l = 0; l < L; ++l) {
        if (!ivc[l]) continue;
        const T du = u - ic[2 * l], dv = v - ic[2 * l + 1];
        const T d = std::sqrt(du * du + dv * dv);
        if (n == kk && !(d < bd[n - 1])) continue;
        int64_t j = n < kk ? n++ : n - 1;
        while (j > 0 && bd[j - 1] > d) {
          bd[j] = bd[j - 1];
          bi[j] = bi[j - 1];
          --j;
        }
        bd[j] = d;
        bi[j] = l;
      }
      const T nu = MN[2 * r], nv = MN[2 * r + 1];
      const T* inc = IN + c * L * 2;
      for (int64_t j = 0; j < n; ++j) {
        if (!(bd[j] <= T(max_distance))) break;  // ascending: no later one is nearer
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

}  // namespace

TORCH_LIBRARY(posenet_hybrid_contours, m) {
  m.def("match(Tensor model_uv, Tensor model_normals, Tensor valid, Tensor image_uv, "
        "Tensor image_normals, Tensor image_valid, float max_distance, float cos_min, int k) "
        "-> Tensor[]");
  m.impl("match", c10::DispatchKey::CPU, TORCH_FN(match));
}
