// The 2D-joint fit of the posebit estimator (thesis §6.4, Eq. 6.13–6.14) in one pass per
// (frame, candidate): the orthographic projection of the candidate's joints at every yaw and
// the energy of the detections against them.
//
// The same formulas as the eager torch path (posenet_hybrid/posebits/estimate.py,
// project_hypotheses + chamfer_energy): scale s = h_img / max(max_j z − min_j z, 1e-9);
// at yaw θ the image point of joint j is u_j = s (sin θ x_j + cos θ y_j), v_j = ∓ s z_j,
// each centred on its bounding box, then placed at the detections' box centre c. Energy:
//   unlabelled (Eq. 6.14): Σ_i min_j ‖m_i − P_j‖²,   labelled: Σ_i ‖m_i − P_i‖².
// Only the arithmetic order differs: the eager path expands ‖m − P‖² = ‖m‖² − 2 m·P + ‖P‖²
// (one matrix product over all hypotheses), this kernel sums the squared differences
// directly, so both agree to float rounding. A frame's hypotheses stay in registers and
// small stack arrays instead of a (B, J2, Jm, K·Y) distance tensor.
//
// Op (namespace posenet_hybrid_posebit_fit):
//   fit_energy(P3 (B, K, Jm, 3), yaws (Y,), h_img (B,), center (B, 2), joints2d (B, J2, 2),
//              y_down, labelled) -> [E (B, K, Y), scale (B, K)]
//   float32 or float64 (all inputs of the dtype of P3), Jm ≤ 64.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace {

constexpr int64_t kMaxJoints = 64;
constexpr int kLanes = 8;  // yaws per block

template <typename T>
void fit_kernel(const at::Tensor& P3, const at::Tensor& yaws, const at::Tensor& h_img,
                const at::Tensor& center, const at::Tensor& joints2d, bool y_down, bool labelled,
                at::Tensor& E, at::Tensor& S) {
  const int64_t B = P3.size(0), K = P3.size(1), Jm = P3.size(2), Y = yaws.size(0);
  const int64_t J2 = joints2d.size(1);
  const T* P = P3.data_ptr<T>();
  const T* yw = yaws.data_ptr<T>();
  const T* hi = h_img.data_ptr<T>();
  const T* ce = center.data_ptr<T>();
  const T* m2 = joints2d.data_ptr<T>();
  T* Ep = E.data_ptr<T>();
  T* Sp = S.data_ptr<T>();
  std::vector<T> sn(Y), cs(Y);
  for (int64_t y = 0; y < Y; ++y) {
    sn[y] = std::sin(yw[y]);
    cs[y] = std::cos(yw[y]);
  }
  at::parallel_for(0, B * K, 16, [&](int64_t h0, int64_t h1) {
    T px[kMaxJoints], py[kMaxJoints], v[kMaxJoints], u[kMaxJoints * kLanes];
    std::vector<T> mu(J2), mv(J2);
    for (int64_t h = h0; h < h1; ++h) {
      const int64_t b = h / K;
      const T* p = P + h * Jm * 3;
      T zmin = p[2], zmax = p[2];
      for (int64_t j = 1; j < Jm; ++j) {
        zmin = std::min(zmin, p[3 * j + 2]);
        zmax = std::max(zmax, p[3 * j + 2]);
      }
      const T s = hi[b] / std::max(zmax - zmin, T(1e-9));
      Sp[h] = s;
      T vmin = std::numeric_limits<T>::infinity(), vmax = -vmin;
      for (int64_t j = 0; j < Jm; ++j) {
        px[j] = p[3 * j] * s;
        py[j] = p[3 * j + 1] * s;
        v[j] = y_down ? -(p[3 * j + 2] * s) : p[3 * j + 2] * s;
        vmin = std::min(vmin, v[j]);
        vmax = std::max(vmax, v[j]);
      }
      const T vc = T(0.5) * (vmax + vmin);
      for (int64_t j = 0; j < Jm; ++j) v[j] -= vc;
      // detections relative to the box centre: the model points are centred there
      for (int64_t i = 0; i < J2; ++i) {
        mu[i] = m2[(b * J2 + i) * 2] - ce[2 * b];
        mv[i] = m2[(b * J2 + i) * 2 + 1] - ce[2 * b + 1];
      }
      T* e = Ep + h * Y;
      // yaws in blocks of kLanes: every loop over the lanes is a vertical (vectorisable) op
      for (int64_t y0 = 0; y0 < Y; y0 += kLanes) {
        const int64_t nl = std::min<int64_t>(kLanes, Y - y0);
        T sl[kLanes], cl[kLanes], umin[kLanes], umax[kLanes], uc[kLanes], total[kLanes];
        for (int l = 0; l < kLanes; ++l) {
          const int64_t y = y0 + std::min<int64_t>(l, nl - 1);  // the last block repeats its last yaw
          sl[l] = sn[y];
          cl[l] = cs[y];
          umin[l] = std::numeric_limits<T>::infinity();
          umax[l] = -umin[l];
          total[l] = 0;
        }
        for (int64_t j = 0; j < Jm; ++j) {
          T* uj = u + j * kLanes;
          for (int l = 0; l < kLanes; ++l) {
            uj[l] = sl[l] * px[j] + cl[l] * py[j];
            umin[l] = std::min(umin[l], uj[l]);
            umax[l] = std::max(umax[l], uj[l]);
          }
        }
        for (int l = 0; l < kLanes; ++l) uc[l] = T(0.5) * (umax[l] + umin[l]);
        for (int64_t i = 0; i < J2; ++i) {
          if (labelled) {
            const T* ui = u + i * kLanes;
            const T dv = mv[i] - v[i];
            for (int l = 0; l < kLanes; ++l) {
              const T du = mu[i] - (ui[l] - uc[l]);
              total[l] += du * du + dv * dv;
            }
            continue;
          }
          T best[kLanes], a[kLanes];
          for (int l = 0; l < kLanes; ++l) {
            best[l] = std::numeric_limits<T>::infinity();
            a[l] = mu[i] + uc[l];
          }
          for (int64_t j = 0; j < Jm; ++j) {
            const T* uj = u + j * kLanes;
            const T dv = mv[i] - v[j], dv2 = dv * dv;
            for (int l = 0; l < kLanes; ++l) {
              const T du = a[l] - uj[l];
              const T d = du * du + dv2;
              best[l] = d < best[l] ? d : best[l];
            }
          }
          for (int l = 0; l < kLanes; ++l) total[l] += best[l];
        }
        for (int64_t l = 0; l < nl; ++l) e[y0 + l] = total[l];
      }
    }
  });
}

std::vector<at::Tensor> fit_energy(const at::Tensor& P3, const at::Tensor& yaws,
                                   const at::Tensor& h_img, const at::Tensor& center,
                                   const at::Tensor& joints2d, bool y_down, bool labelled) {
  TORCH_CHECK(P3.dim() == 4 && P3.size(3) == 3, "fit_energy: P3 must be (B, K, Jm, 3)");
  const int64_t B = P3.size(0), K = P3.size(1), Jm = P3.size(2);
  TORCH_CHECK(Jm >= 1 && Jm <= kMaxJoints, "fit_energy: 1 to 64 model joints, got ", Jm);
  TORCH_CHECK(yaws.dim() == 1, "fit_energy: yaws must be (Y,)");
  TORCH_CHECK(joints2d.dim() == 3 && joints2d.size(0) == B && joints2d.size(2) == 2,
              "fit_energy: joints2d must be (B, J2, 2)");
  TORCH_CHECK(h_img.numel() == B && center.numel() == 2 * B, "fit_energy: h_img (B,), center (B, 2)");
  TORCH_CHECK(!labelled || joints2d.size(1) == Jm, "fit_energy: a labelled fit needs J2 = Jm");
  auto st = P3.scalar_type();
  TORCH_CHECK(st == at::kFloat || st == at::kDouble, "fit_energy: float32 or float64");
  auto c = [&](const at::Tensor& t) { return t.to(st).contiguous(); };
  at::Tensor Pc = c(P3), yc = c(yaws), hc = c(h_img), cc = c(center), mc = c(joints2d);
  at::Tensor E = at::empty({B, K, yaws.size(0)}, P3.options());
  at::Tensor S = at::empty({B, K}, P3.options());
  AT_DISPATCH_FLOATING_TYPES(st, "fit_energy", [&] {
    fit_kernel<scalar_t>(Pc, yc, hc, cc, mc, y_down, labelled, E, S);
  });
  return {E, S};
}

}  // namespace

TORCH_LIBRARY(posenet_hybrid_posebit_fit, m) {
  m.def("fit_energy(Tensor P3, Tensor yaws, Tensor h_img, Tensor center, Tensor joints2d, "
        "bool y_down, bool labelled) -> Tensor[]");
  m.impl("fit_energy", c10::DispatchKey::CPU, TORCH_FN(fit_energy));
}
